# Sourced by scripts/test.sh and scripts/metaworld-demo.sh: the project's own virtual environment.
# Creates .venv with Python 3.12 (for LeRobot) if it is missing, never touching the system interpreter,
# and sets $py to its python. Tried in order: $PYTHON, pyenv's 3.12.1, python3.12 on PATH.
venv=.venv
if [ ! -x "$venv/bin/python" ]; then
  py312=""
  for candidate in "${PYTHON:-}" "$(pyenv root 2>/dev/null)/versions/3.12.1/bin/python3.12" python3.12; do
    if [ -n "$candidate" ] && command -v "$candidate" >/dev/null 2>&1; then py312=$candidate; break; fi
  done
  if [ -z "$py312" ]; then
    echo "error: no Python 3.12 found (tried \$PYTHON, pyenv's 3.12.1, python3.12 on PATH)" >&2
    exit 1
  fi
  echo "== Creating $venv with $py312"
  "$py312" -m venv "$venv"
fi
py=$venv/bin/python
