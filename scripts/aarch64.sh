#!/usr/bin/env bash
# The core on aarch64 Linux (a Jetson's Cortex-A78AE, a Raspberry Pi's A76), under QEMU user-mode
# emulation:
#   1. the core's tests (unit tests, the golden replays, every kernel path forced, NEON among them, and
#      the property tests at PROPTEST_CASES=$VLAC_AARCH64_PROPTEST_CASES, default 64) cross-compiled
#      for aarch64-unknown-linux-gnu and run by qemu-aarch64 as cargo's runner (.cargo/config.toml);
#   2. the C ABI static library built for aarch64, README's C example compiled with the cross compiler,
#      linked with it and run under qemu-aarch64 (its interrupts only at steps 80..95, as on x86);
#   3. with --insns: instructions per matrix product, NEON and portable, counted by a QEMU plugin
#      (scripts/qemu-insns.c) on the insns bench (`cargo bench --bench insns`): one run with one
#      repetition and one with three, half the difference.
# Adds the rustup target when missing, and never removes or upgrades a system package. The cross
# toolchain (aarch64-linux-gnu-gcc, its libc) and qemu-aarch64 are used when on PATH; when they are
# missing, the runs are skipped with a one-line reason, unless CI=true or VLAC_INSTALL_SYSTEM=1 asks
# for them:
#   - as root, when apt's plan (printed first) for `apt-get install --no-install-recommends --no-remove`
#     of Debian's qemu-user, gcc-aarch64-linux-gnu and libc6-dev-arm64-cross only adds packages, that runs;
#   - otherwise (not root, or apt would upgrade or remove a package) the same packages are downloaded
#     with `apt-get download` and unpacked under target/aarch64 (about 270 MB), where wrappers run them
#     (the libc's linker scripts pointed at the unpacked copy): nothing is installed.
set -euo pipefail
cd "$(dirname "$0")/.."

target=aarch64-unknown-linux-gnu
packages=(qemu-user gcc-aarch64-linux-gnu libc6-dev-arm64-cross)
private=target/aarch64
insns=false
for arg in "$@"; do
  case $arg in
    --insns) insns=true ;;
    *)
      echo "usage: scripts/aarch64.sh [--insns]" >&2
      exit 2
      ;;
  esac
done

source scripts/lib/system-packages.sh

# Unpacks the packages under $private (sp_unpack) with wrappers for qemu-aarch64 and the cross gcc in
# $private/bin; glibc's libc.so and libm.so, linker scripts that name /usr/aarch64-linux-gnu/lib/...
# absolutely, are rewritten to name the unpacked copy.
unpack_private() {
  local root script
  sp_unpack "$private" "${packages[@]}"
  sp_wrapper "$private" qemu-aarch64
  sp_wrapper "$private" aarch64-linux-gnu-gcc
  root=$(cd "$private/root" && pwd)
  for script in "$root"/usr/aarch64-linux-gnu/lib/*.so; do
    if [[ -f $script && ! -L $script ]] && grep -q 'GROUP' "$script" 2>/dev/null; then
      sed -i "s| /usr/aarch64-linux-gnu/| $root/usr/aarch64-linux-gnu/|g" "$script"
    fi
  done
}

# The tools are there when both commands run and the cross libc is where QEMU is told to look.
have_tools() {
  command -v qemu-aarch64 >/dev/null && command -v aarch64-linux-gnu-gcc >/dev/null && [[ -d $sysroot/lib ]]
}

# Finds the tools (on PATH, or unpacked by an earlier run) and puts them on PATH. When they are missing:
# provides them if CI=true or VLAC_INSTALL_SYSTEM=1 (system-wide as root when apt only adds packages,
# else unpacked under $private); otherwise sets skip to the reason.
provide_tools() {
  sysroot=/usr/aarch64-linux-gnu
  if have_tools; then
    return
  fi
  if [[ -x $private/bin/qemu-aarch64 ]]; then
    PATH=$(cd "$private/bin" && pwd):$PATH
    sysroot=$(cd "$private/root/usr/aarch64-linux-gnu" && pwd)
    if have_tools; then
      return
    fi
  fi
  if [[ ${CI:-} != true && ${VLAC_INSTALL_SYSTEM:-} != 1 ]]; then
    skip="qemu-aarch64 or the aarch64 cross toolchain is not installed; VLAC_INSTALL_SYSTEM=1 provides them"
    return
  fi
  if ! command -v apt-get >/dev/null; then
    skip="qemu-aarch64 or the aarch64 cross toolchain is not installed and there is no apt-get to provide them"
    return
  fi
  if [[ $(id -u) -eq 0 ]]; then
    echo "qemu-aarch64 or the cross toolchain is missing: apt-get update, then apt's plan"
    apt-get update
    if sp_install_adding_only "${packages[@]}" && have_tools; then
      return
    fi
  fi
  unpack_private
  PATH=$(cd "$private/bin" && pwd):$PATH
  sysroot=$(cd "$private/root/usr/aarch64-linux-gnu" && pwd)
}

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

echo "== qemu-aarch64 and the cross toolchain (gcc-aarch64-linux-gnu)"
skip=
provide_tools
if [[ -n $skip ]]; then
  echo "skip: the aarch64 tests under QEMU ($skip)"
  exit 0
fi
qemu-aarch64 --version | head -n 1
aarch64-linux-gnu-gcc --version | head -n 1
# The linker and the runner of .cargo/config.toml, with the sysroot found above.
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L $sysroot"

cases=${VLAC_AARCH64_PROPTEST_CASES:-64}
echo "== vla-corrector-core's tests for $target under qemu-aarch64 (PROPTEST_CASES=$cases)"
PROPTEST_CASES=$cases cargo test --locked -p vla-corrector-core --features std --target "$target" --lib --tests

echo "== vla-corrector-ffi for $target, and README's C example under qemu-aarch64"
cargo build --locked --release -p vla-corrector-ffi --target "$target"
work=target/$target/readme-c
mkdir -p "$work"
# The C block after README's <!-- readme-c-example --> marker, as tests/c_abi.rs extracts it for x86.
awk '/<!-- readme-c-example -->/ { found = 1 } found && /^```c$/ { inside = 1; next }
     inside && /^```$/ { exit } inside { print }' README.md >"$work/readme_example.c"
if [[ ! -s $work/readme_example.c ]]; then
  echo "error: README.md has no C block after <!-- readme-c-example -->" >&2
  exit 1
fi
aarch64-linux-gnu-gcc -std=c11 -Wall -Wextra -Werror -I core/ffi/include "$work/readme_example.c" \
  "target/$target/release/libvla_corrector.a" -lm -o "$work/readme_example"
qemu-aarch64 -L "$sysroot" "$work/readme_example" >"$work/out.txt"
steps=$(sed -n 's/^step \([0-9]*\): interrupt.*/\1/p' "$work/out.txt")
if [[ -z $steps ]]; then
  echo "error: README's C example printed no interrupt under qemu-aarch64:" >&2
  cat "$work/out.txt" >&2
  exit 1
fi
for t in $steps; do
  if ((t < 80 || t > 95)); then
    echo "error: README's C example interrupted at step $t, outside 80..95, under qemu-aarch64:" >&2
    cat "$work/out.txt" >&2
    exit 1
  fi
done
echo "README's C example on aarch64: interrupts at steps" $steps

if ! $insns; then
  exit 0
fi
echo "== Instructions per product under qemu-aarch64 (plugin scripts/qemu-insns.c; insns bench, release)"
cc -shared -fPIC -O2 -Wall -Wextra -Werror -o "target/$target/qemu-insns.so" scripts/qemu-insns.c
exe=$(cargo bench --locked -q -p vla-corrector-core --bench insns --target "$target" --no-run \
  --message-format=json | sed -n 's/.*"executable":"\([^"]*insns[^"]*\)".*/\1/p' | tail -n 1)
# The instructions qemu-aarch64 executed for the whole process: the plugin's one line on exit.
count() {
  VLA_KERNEL=$1 qemu-aarch64 -L "$sysroot" -plugin "target/$target/qemu-insns.so" -d plugin "$exe" "$2" "$3" "$4" 2>&1 >/dev/null |
    sed -n 's/^insns: //p'
}
echo "| product | m x n x k | multiply-adds | NEON instructions | per multiply-add | portable instructions | per multiply-add | portable / NEON |"
echo "|---|---|---|---|---|---|---|---|"
for product in "nt 1x1024x1024" "nn 1x1024x1024" "nt 16x256x256" "nn 16x256x256" "nt 64x2048x2048" "nn 64x2048x2048"; do
  read -r what shape <<<"$product"
  IFS=x read -r m n k <<<"$shape"
  fmas=$((m * n * k))
  row="| $what | $shape | $fmas"
  declare -A per=()
  for kernel in neon portable; do
    one=$(count "$kernel" "$what" "$shape" 1)
    three=$(count "$kernel" "$what" "$shape" 3)
    per[$kernel]=$(((three - one) / 2))
    row+=" | ${per[$kernel]} | $(awk -v i="${per[$kernel]}" -v f="$fmas" 'BEGIN { printf "%.3f", i / f }')"
  done
  echo "$row | $(awk -v p="${per[portable]}" -v q="${per[neon]}" 'BEGIN { printf "%.2fx", p / q }') |"
done
