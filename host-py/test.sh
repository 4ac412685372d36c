#!/usr/bin/env bash
# Builds and installs the Python package vla_corrector (host-py/) into the virtual environment of the
# Python given as $1, then runs its tests:
#   host-py/test.sh /work/main/.venv/bin/python
# The environment needs numpy >= 2 and pytest (torch, when present, is tested too); the test tools of
# requirements-test.txt (mypy) are installed first. pip fetches maturin (pinned in pyproject.toml) into an
# isolated build environment. Cargo's target directory is $CARGO_TARGET_DIR when set.
set -euo pipefail

if [[ $# -ne 1 ]]; then
    echo "usage: $0 PYTHON   (a virtual environment's python with numpy and pytest)" >&2
    exit 2
fi
python=$1
# Never into a system interpreter: only a virtual environment's python (its prefix is not the base one).
if ! "$python" -c 'import sys; sys.exit(sys.prefix == sys.base_prefix)'; then
    echo "error: $python is not the python of a virtual environment; refusing to pip-install into it" >&2
    exit 2
fi
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
cd "$here/.."

"$python" -m pip install --quiet --disable-pip-version-check -r "$here/requirements-test.txt"
start=$SECONDS
"$python" -m pip install --quiet --disable-pip-version-check "$here"
echo "host-py: installed vla_corrector in $((SECONDS - start)) s"
# The sources (host-py/python) are not on sys.path from the workspace root: the installed package is tested.
"$python" -m pytest -q -p no:cacheprovider "$here/tests"
