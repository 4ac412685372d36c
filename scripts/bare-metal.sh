#!/usr/bin/env bash
# The core on bare metal (thumbv7em-none-eabihf, Cortex-M4F; thumbv8m.main-none-eabihf, Cortex-M33):
#   1. the core and the C ABI crate build for both targets with -D warnings;
#   2. the firmware in tests/bare-metal links with its panic-never handler (no panic path reachable from
#      what it runs), and a live control shows that the check does catch a reachable panic;
#   3. the firmware runs on QEMU's mps2-an386 board with -icount shift=0: it checks the detector, the
#      monitor and the score against the host bit for bit and prints their cost per step in instructions;
#   4. the same with the feature `score-f32`: the monitor on the compensated-f32 score (panic-never too);
#   5. the firmware with the feature `corrector`, panic-never too (no panic reachable from the corrector's
#      layers, guided calls and portable kernels either), runs the golden corrector cases of the torch
#      reference on QEMU, bit for bit against the host's portable kernel;
#   6. the same firmware (detector, score, monitor and golden correctors, panic-never) built for
#      thumbv8m.main-none-eabihf runs on QEMU's mps2-an505 board (Cortex-M33), bit for bit against the host;
#   7. the same on QEMU's mps3-an547 board (Cortex-M55: Armv8.1-M runs thumbv8m.main code), linked for
#      its memory (the firmware's feature mps3-an547).
# Adds the rustup targets when missing, and never removes or upgrades a system package. QEMU
# (qemu-system-arm) is used when on PATH; when it is missing, the QEMU runs are skipped with a one-line
# reason each (the builds and link checks still run), unless CI=true or VLAC_INSTALL_SYSTEM=1 asks for it:
#   - as root, when apt's plan (printed first) for
#     `apt-get install --no-install-recommends --no-remove qemu-system-arm` only adds packages, that runs;
#   - otherwise (not root, or apt would upgrade or remove a package: on Debian 12 with backports'
#     qemu-utils it removes qemu-utils) the same packages are downloaded with `apt-get download` and
#     unpacked under target/qemu (about 80 MB), where a wrapper runs them: nothing is installed.
set -euo pipefail
cd "$(dirname "$0")/.."

target=thumbv7em-none-eabihf
v8m=thumbv8m.main-none-eabihf
symbol=vla_bare_metal_error_a_panic_path_is_reachable
qemu_dir=target/qemu

source scripts/lib/system-packages.sh

# Finds qemu-system-arm (on PATH, or unpacked by an earlier run) and puts it on PATH. When it is missing:
# provides it if CI=true or VLAC_INSTALL_SYSTEM=1 (system-wide as root when apt only adds packages, else
# unpacked under $qemu_dir); otherwise sets qemu_skip to the reason.
provide_qemu() {
  if ! command -v qemu-system-arm >/dev/null && [[ -x $qemu_dir/bin/qemu-system-arm ]]; then
    PATH=$(cd "$qemu_dir/bin" && pwd):$PATH
  fi
  if command -v qemu-system-arm >/dev/null; then
    return
  fi
  if [[ ${CI:-} != true && ${VLAC_INSTALL_SYSTEM:-} != 1 ]]; then
    qemu_skip="qemu-system-arm is not installed; VLAC_INSTALL_SYSTEM=1 provides it"
    return
  fi
  if ! command -v apt-get >/dev/null; then
    qemu_skip="qemu-system-arm is not installed and there is no apt-get to provide it"
    return
  fi
  if [[ $(id -u) -eq 0 ]]; then
    echo "qemu-system-arm is missing: apt-get update, then apt's plan"
    apt-get update
    if sp_install_adding_only qemu-system-arm; then
      return
    fi
  fi
  sp_unpack "$qemu_dir" qemu-system-arm
  sp_wrapper "$qemu_dir" qemu-system-arm
  PATH=$(cd "$qemu_dir/bin" && pwd):$PATH
}

echo "== Rust targets $target and $v8m"
if ! command -v rustup >/dev/null; then
  echo "error: rustup is not installed, so the targets $target and $v8m cannot be added; install Rust" \
    "through rustup" >&2
  exit 1
fi
for t in "$target" "$v8m"; do
  if ! rustup target add "$t"; then
    echo "error: 'rustup target add $t' failed (see above): the target's standard library could not be" \
      "installed for $(rustc --version)" >&2
    exit 1
  fi
done

echo "== QEMU (qemu-system-arm)"
# Why the firmware cannot run on QEMU here, when it cannot; the builds and the link checks run anyway.
qemu_skip=
provide_qemu
if [[ -z $qemu_skip ]]; then
  qemu-system-arm --version | head -n 1
fi

# A target directory of each target's own: these builds use other RUSTFLAGS than the workspace's host
# builds.
for t in "$target" "$v8m"; do
  echo "== vla-corrector-core and vla-corrector-ffi for $t, -D warnings"
  dir=target/${t%%-*}
  RUSTFLAGS="-D warnings" cargo build --locked -p vla-corrector-core --target "$t" --target-dir "$dir"
  RUSTFLAGS="-D warnings" cargo build --locked -p vla-corrector-ffi --release --target "$t" --target-dir "$dir"
done

cd tests/bare-metal
echo "== Firmware (tests/bare-metal), release, feature panic-never: links only if no panic is reachable"
RUSTFLAGS="-D warnings" cargo build --locked --release --features panic-never

echo "== Firmware on QEMU mps2-an386 (Cortex-M4F), -icount shift=0"
# The runner is .cargo/config.toml's; QEMU exits with the firmware's semihosting status. `timeout` signals
# its whole process group, QEMU included.
if [[ -n $qemu_skip ]]; then
  echo "skip: the firmware run on QEMU ($qemu_skip)"
else
  RUSTFLAGS="-D warnings" timeout 300 cargo run --locked --release --features panic-never
fi

echo "== Firmware with the feature score-f32 (the monitor on the compensated-f32 score), panic-never, on QEMU"
if [[ -n $qemu_skip ]]; then
  RUSTFLAGS="-D warnings" cargo build --locked --release --features panic-never,score-f32
  echo "skip: the score-f32 run on QEMU ($qemu_skip)"
else
  RUSTFLAGS="-D warnings" timeout 300 cargo run --locked --release --features panic-never,score-f32
fi

echo "== Firmware with the golden correctors (feature corrector), panic-never, on QEMU mps2-an386"
if [[ -n $qemu_skip ]]; then
  RUSTFLAGS="-D warnings" cargo build --locked --release --features panic-never,corrector
  echo "skip: the corrector run on QEMU ($qemu_skip)"
else
  RUSTFLAGS="-D warnings" timeout 300 cargo run --locked --release --features panic-never,corrector
fi

echo "== Firmware for $v8m with the golden correctors, panic-never, on QEMU mps2-an505 (Cortex-M33)"
if [[ -n $qemu_skip ]]; then
  RUSTFLAGS="-D warnings" cargo build --locked --release --features panic-never,corrector --target "$v8m"
  echo "skip: the $v8m run on QEMU ($qemu_skip)"
else
  RUSTFLAGS="-D warnings" timeout 300 cargo run --locked --release --features panic-never,corrector --target "$v8m"
fi

echo "== The same firmware for $v8m on QEMU mps3-an547 (Cortex-M55), panic-never"
# A target directory of its own (another memory map). QEMU is started here, with the runner's options
# on this board: cargo would append a runner given here to .cargo/config.toml's, not replace it.
RUSTFLAGS="-D warnings" cargo build --locked --release --features panic-never,corrector,mps3-an547 \
  --target "$v8m" --target-dir target/an547
if [[ -n $qemu_skip ]]; then
  echo "skip: the Cortex-M55 run on QEMU ($qemu_skip)"
else
  timeout 300 qemu-system-arm -machine mps3-an547 -cpu cortex-m55 -nographic -monitor none -serial none \
    -semihosting-config enable=on,target=native -icount shift=0 -kernel "target/an547/$v8m/release/vla-corrector-bare-metal"
fi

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
