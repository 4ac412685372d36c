#!/usr/bin/env bash
# The whole test suite, as CI runs it (`.ci/run` calls this script):
#   1. the Python references' own tests (numpy monitor, torch corrector), in the project's own
#      virtual environment (.venv, Python 3.12 from pyenv; created and filled here, never the system's),
#   2. the Python package vla_corrector (host-py/) installed into that environment and its tests,
#      the committed golden files are byte for byte what the references generate,
#   3. formatting, and the workspace with every feature built and linted with warnings as errors,
#   4. every Rust test: unit, golden replays, property tests (PROPTEST_CASES, default 10,000 each),
#      README examples, the C ABI end to end (header, allocator- and panic-free static library,
#      C replay program, README's C example),
#   5. the core and the C ABI for a bare-metal target, and a firmware run on QEMU (scripts/bare-metal.sh;
#      skipped, saying so, when qemu-system-arm is missing, unless CI=true or VLAC_INSTALL_SYSTEM=1 asks
#      the script to provide it: it never removes or upgrades a system package),
#   6. the core's tests cross-compiled for aarch64-unknown-linux-gnu and run under qemu-aarch64, the C
#      ABI library for aarch64 and README's C example under the emulator (scripts/aarch64.sh; skipped,
#      saying so, without qemu-user and the cross toolchain unless CI=true or VLAC_INSTALL_SYSTEM=1,
#      the same way).
set -euo pipefail
cd "$(dirname "$0")/.."

source scripts/venv.sh   # .venv (Python 3.12) and $py

# Each section header carries the time since the start, so a slow CI run shows where it went.
suite_start=$SECONDS
section() { echo "== [$((SECONDS - suite_start)) s] $*"; }

section "Python requirements into $venv (fixtures/, host-py/requirements-lerobot.txt, host-can/ and host-ros/requirements-test.txt)"
# One resolution for all of them: lerobot 0.6.1 caps numpy and torch, the references follow its pins.
start=$SECONDS
"$py" -m pip install --quiet --disable-pip-version-check \
  -r fixtures/requirements.txt -r fixtures/requirements-torch.txt -r host-py/requirements-lerobot.txt \
  -r host-can/requirements-test.txt -r host-ros/requirements-test.txt
echo "   installed in $((SECONDS - start)) s"

section "Python references"
"$py" -m pytest -q fixtures

section "Python package vla_corrector (host-py): pip install into $venv, pytest"
host-py/test.sh "$py"

section "Golden files are what the references generate"
"$py" fixtures/gen_golden.py --check
"$py" fixtures/gen_corrector_golden.py --check
"$py" fixtures/gen_score_golden.py --check

section "Formatting (rustfmt.toml)"
cargo fmt --all -- --check

section "Every feature builds; clippy with warnings as errors"
cargo build --workspace --all-features --locked
cargo clippy --workspace --all-targets --all-features --locked -- -D warnings

section "Rust workspace"
cargo test --workspace --locked
section "Rust core with std and faer: the safetensors loader, the end-to-end LVM, the faer backend, doctests"
# The corrector properties again, now with the faer kernel among the choices: 1,000 cases each here
# (10,000 ran above), which keeps the suite within its time budget.
PROPTEST_CASES=1000 cargo test -p vla-corrector-core --features faer --locked \
  --test corrector_golden --test corrector_props --test corrector_loader --test lvm
cargo test -p vla-corrector-core --features faer --locked --doc
# The monitor on the compensated-f32 score: every golden monitor trace's decisions, the bound.
cargo test -p vla-corrector-core --features score-f32 --locked --test golden --test score_f32

section "Bare metal (thumbv7em-none-eabihf, thumbv8m.main-none-eabihf)"
scripts/bare-metal.sh
section "aarch64 under QEMU user-mode emulation: the core's tests, the C ABI, README's C example"
scripts/aarch64.sh
section "done"
