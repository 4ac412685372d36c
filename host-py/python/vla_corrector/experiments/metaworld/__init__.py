"""The MetaWorld reproduction pipeline: ``python -m vla_corrector.experiments.metaworld``.

Modules (import them directly; this package imports nothing heavy):

* :mod:`.tasks`: difficulty splits, task texts, the default task set;
* :mod:`.env`: :class:`~.env.MetaWorldEnv`, the seeded corner2 task environment;
* :mod:`.stages`: on-disk stage caching (fingerprinted inputs, ``done.json``, atomic rename);
* :mod:`.collect`: the ``collect`` stage (scripted experts into a LeRobotDataset) and the seed scheme;
* :mod:`.evaluate`: evaluation cells (every variant, the oracle-trigger and oracle-latent bounds);
* :mod:`.paired`, :mod:`.detection`, :mod:`.sections`: paired statistics, detection metrics and the
  report sections made of them;
* :mod:`.heldout`: ``heldout``, the shipped models' report on held-out seeds;
* :mod:`.oracle_latent`: the monitor on privileged state and its corrector;
* :mod:`.cli`: the argparse front end (``add_cli`` for ``vlac metaworld``).
"""

import os as _os

# Rendering backend: must be set before mujoco is imported anywhere.
_os.environ.setdefault("MUJOCO_GL", "egl")
