#!/usr/bin/env bash
# The main command: VLA-Corrector against the open-loop baseline on one MetaWorld task, with the tiny
# SmolVLA and corrector shipped in the package, on the CPU. Prints the table.
#   scripts/metaworld-demo.sh                                   # the shipped task, 4 episodes per variant
#   scripts/metaworld-demo.sh --task pick-place --episodes 10   # any `vlac metaworld demo` option
# First run: creates .venv (Python 3.12), installs the pinned LeRobot stack and builds the package
# (a few minutes); later runs start at once. Nothing is downloaded at run time.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/venv.sh   # .venv (Python 3.12) and $py

stamp=$venv/.vlac-demo-installed
if [ ! -f "$stamp" ] || [ -n "$(find host-py -newer "$stamp" -not -path '*/__pycache__*' -print -quit)" ]; then
  echo "== Installing the pinned LeRobot stack and vla_corrector into $venv (first run: a few minutes)"
  start=$SECONDS
  touch "$stamp.new"  # before the build: a source edited during it is newer and triggers the next install
  "$py" -m pip install --quiet --disable-pip-version-check -r host-py/requirements-lerobot.txt
  "$py" -m pip install --quiet --disable-pip-version-check ./host-py
  mv "$stamp.new" "$stamp"
  echo "   installed in $((SECONDS - start)) s"
fi
export MUJOCO_GL=${MUJOCO_GL:-egl}
exec "$venv/bin/vlac" metaworld demo "$@"
