"""``python -m vla_corrector.experiments.metaworld STAGE ...`` (see :mod:`.cli`)."""

import sys

from vla_corrector.experiments.metaworld.cli import main

sys.exit(main())
