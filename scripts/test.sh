#!/usr/bin/env bash
# The whole test suite, as CI runs it:
#   1. the Python references' own tests (numpy monitor, torch corrector),
#   2. the committed golden files are byte for byte what the references generate,
#   3. every Rust test: unit, golden replays, property tests (PROPTEST_CASES, default 10,000 each),
#      and the C ABI end to end (header, allocator-free static library, C replay program).
# It first makes sure the pinned Python requirements are installed (a no-op when they are).
set -euo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-python3}

echo "== Python requirements (fixtures/requirements*.txt)"
"$py" -m pip install --quiet --disable-pip-version-check -r fixtures/requirements.txt -r fixtures/requirements-torch.txt

echo "== Python references"
"$py" -m pytest -q fixtures

echo "== Golden files are what the references generate"
"$py" fixtures/gen_golden.py --check
"$py" fixtures/gen_corrector_golden.py --check

echo "== Rust workspace"
cargo test --workspace --locked
echo "== Rust core with std and faer: the safetensors loader, the end-to-end LVM, the faer backend"
cargo test -p vla-corrector-core --features faer --locked \
  --test corrector_golden --test corrector_props --test corrector_loader --test lvm
