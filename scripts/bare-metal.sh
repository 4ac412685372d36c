#!/usr/bin/env bash
# The core on bare metal (thumbv7em-none-eabihf, Cortex-M4F):
#   1. the core and the C ABI crate build for the target with -D warnings;
#   2. the firmware in tests/bare-metal links with its panic-never handler (no panic path reachable from
#      what it runs), and a live control shows that the check does catch a reachable panic;
#   3. the firmware runs on QEMU's mps2-an386 board with -icount shift=0: it checks the detector and the
#      monitor against the host bit for bit and prints their cost per step in instructions.
# Installs what it needs when missing: the rustup target, and qemu-system-arm through apt-get (as root).
set -euo pipefail
cd "$(dirname "$0")/.."

target=thumbv7em-none-eabihf
symbol=vla_bare_metal_error_a_panic_path_is_reachable

echo "== Rust target $target"
if ! command -v rustup >/dev/null; then
  echo "error: rustup is not installed, so the target $target cannot be added; install Rust through rustup" >&2
  exit 1
fi
if ! rustup target add "$target"; then
  echo "error: 'rustup target add $target' failed (see above): the target's standard library could not be" \
    "installed for $(rustc --version)" >&2
  exit 1
fi

echo "== QEMU (qemu-system-arm)"
if ! command -v qemu-system-arm >/dev/null; then
  if [[ $(id -u) -ne 0 ]] || ! command -v apt-get >/dev/null; then
    echo "error: qemu-system-arm is missing and cannot be installed here (needs root and apt-get);" \
      "install the package qemu-system-arm" >&2
    exit 1
  fi
  echo "qemu-system-arm is missing: running 'apt-get update' and 'apt-get install -y qemu-system-arm'"
  apt-get update
  DEBIAN_FRONTEND=noninteractive apt-get install -y qemu-system-arm
fi
qemu-system-arm --version | head -n 1

# A target directory of its own: these builds use other RUSTFLAGS than the workspace's host builds.
echo "== vla-corrector-core and vla-corrector-ffi for $target, -D warnings"
RUSTFLAGS="-D warnings" cargo build --locked -p vla-corrector-core --target "$target" --target-dir target/thumbv7em
RUSTFLAGS="-D warnings" cargo build --locked -p vla-corrector-ffi --release --target "$target" \
  --target-dir target/thumbv7em

cd tests/bare-metal
echo "== Firmware (tests/bare-metal), release, feature panic-never: links only if no panic is reachable"
RUSTFLAGS="-D warnings" cargo build --locked --release --features panic-never

echo "== Firmware on QEMU mps2-an386 (Cortex-M4F), -icount shift=0"
# The runner is .cargo/config.toml's; QEMU exits with the firmware's semihosting status. `timeout` signals
# its whole process group, QEMU included.
RUSTFLAGS="-D warnings" timeout 300 cargo run --locked --release --features panic-never

echo "== Live control: the same build with overflow checks in the firmware's own code must fail to link"
# Writes nothing that the run above used: a failed link leaves cargo's fingerprint of the good build.
if control=$(RUSTFLAGS="-D warnings" cargo rustc --locked --release --features panic-never -- -C overflow-checks=on 2>&1); then
  echo "error: the firmware linked although overflow checks make panics reachable: the panic-never check" \
    "does not work" >&2
  exit 1
fi
if ! grep -q "undefined symbol: $symbol" <<<"$control"; then
  echo "$control" >&2
  echo "error: the control build failed, but not on the undefined symbol $symbol" >&2
  exit 1
fi
echo "ok: the link fails on the undefined symbol $symbol"
