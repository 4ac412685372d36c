"""scripts/bare-metal.sh never removes or upgrades a system package (issue 23, section 2).

The script runs in a scratch copy of the repository with stand-ins for every program that would touch
the system or build (rustup, cargo, apt-get, dpkg-deb, id, timeout): each records how it was called, so
the tests read what the script would have done. Nothing here needs root, the network or QEMU.
"""

from __future__ import annotations

import shutil
import subprocess
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "bare-metal.sh"

# The real programs the script may use, linked into the scratch PATH; qemu-system-arm is never among them.
TOOLS = ("bash", "env", "grep", "sed", "awk", "head", "mkdir", "rm", "chmod", "cat", "find", "sort",
         "paste", "dirname", "tr")

# apt's simulated plans: new packages only; a removal (Debian 12 with backports' qemu-utils); an upgrade.
CLEAN_PLAN = """\
Inst libfdt1 (1.6.1-4+b1 Debian:12.15/oldstable [amd64])
Inst qemu-system-arm (1:7.2+dfsg-7+deb12u18+b3 Debian:12.15/oldstable [amd64])
Conf libfdt1 (1.6.1-4+b1 Debian:12.15/oldstable [amd64])
"""
REMOVING_PLAN = "Remv qemu-utils [1:10.0.2+ds-2+deb13u1~bpo12+1]\n" + CLEAN_PLAN
UPGRADING_PLAN = "Inst libgbm1 [22.3.6-1+deb12u1] (22.3.6-1+deb12u2 Debian:12.15/oldstable [amd64])\n" + CLEAN_PLAN

STUBS = {
    "rustup": "exit 0",
    "timeout": 'shift; exec "$@"',
    "id": 'echo "$STUB_UID"',
    # The live control's build must fail on the panic-never symbol; every other cargo call succeeds.
    "cargo": textwrap.dedent("""\
        echo "cargo $*" >>"$STUB_LOG"
        if [ "$1" = rustc ]; then
          echo "undefined symbol: vla_bare_metal_error_a_panic_path_is_reachable"; exit 1
        fi"""),
    "apt-get": textwrap.dedent("""\
        echo "apt-get $*" >>"$STUB_LOG"
        case "$1" in
          -s) cat "$STUB_PLAN" ;;
          download) shift; for p in "$@"; do : >"${p%%=*}.deb"; done ;;
          install) printf '#!/bin/sh\\necho "QEMU emulator version 7.2 (stub)"\\n' >"$STUB_BIN/qemu-system-arm"
                   chmod +x "$STUB_BIN/qemu-system-arm" ;;
        esac"""),
    # Unpacks a qemu-system-arm that prints its version, and a library beside it.
    "dpkg-deb": textwrap.dedent("""\
        echo "dpkg-deb $*" >>"$STUB_LOG"
        mkdir -p "$3/usr/bin" "$3/usr/lib/stub-linux-gnu"
        : >"$3/usr/lib/stub-linux-gnu/libfdt.so.1"
        printf '#!/bin/sh\\necho "QEMU emulator version 7.2 (unpacked stub)"\\n' >"$3/usr/bin/qemu-system-arm"
        chmod +x "$3/usr/bin/qemu-system-arm\""""),
}


def scratch(tmp_path: Path) -> None:
    """A scratch repository holding the script, and a bin directory of real tools and stand-ins."""
    repo = tmp_path / "repo"
    if repo.exists():
        return
    (repo / "scripts").mkdir(parents=True)
    (repo / "tests" / "bare-metal").mkdir(parents=True)
    shutil.copy2(SCRIPT, repo / "scripts" / "bare-metal.sh")
    shutil.copytree(ROOT / "scripts" / "lib", repo / "scripts" / "lib")  # the apt helpers it sources
    stub_bin = tmp_path / "bin"
    stub_bin.mkdir()
    for tool in TOOLS:
        found = shutil.which(tool)
        assert found is not None, tool
        (stub_bin / tool).symlink_to(found)
    for name, body in STUBS.items():
        (stub_bin / name).write_text("#!/bin/sh\n" + body + "\n")
        (stub_bin / name).chmod(0o755)


def run_script(tmp_path: Path, *, plan: str = CLEAN_PLAN, uid: int = 0,
               env: dict[str, str] | None = None) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    """Runs the scratch copy of bare-metal.sh; returns the process and the calls the stand-ins recorded."""
    scratch(tmp_path)
    stub_bin = tmp_path / "bin"
    (tmp_path / "plan").write_text(plan)
    log = tmp_path / "log"
    log.write_text("")
    full_env = {"PATH": str(stub_bin), "STUB_BIN": str(stub_bin), "STUB_LOG": str(log),
                "STUB_PLAN": str(tmp_path / "plan"), "STUB_UID": str(uid), **(env or {})}
    proc = subprocess.run([str(stub_bin / "bash"), str(tmp_path / "repo" / "scripts" / "bare-metal.sh")],
                          env=full_env, capture_output=True, text=True, timeout=60)
    return proc, log.read_text().splitlines()


def installs(calls: list[str]) -> list[str]:
    """The apt-get calls that change the system (anything but a simulation or a download)."""
    return [c for c in calls if c.startswith("apt-get") and not c.startswith(("apt-get -s", "apt-get download"))
            and c != "apt-get update"]


def test_without_opt_in_nothing_is_installed_and_qemu_is_skipped(tmp_path: Path) -> None:
    proc, calls = run_script(tmp_path, env={"CI": "", "VLAC_INSTALL_SYSTEM": ""})
    assert proc.returncode == 0, proc.stderr
    assert not [c for c in calls if c.startswith("apt-get")]
    skips = [line for line in proc.stdout.splitlines() if line.startswith("skip:")]
    assert skips == [f"skip: the {run} run on QEMU (qemu-system-arm is not installed; VLAC_INSTALL_SYSTEM=1 provides it)"
                     for run in ("firmware", "score-f32", "corrector", "thumbv8m.main-none-eabihf", "Cortex-M55")]
    # The builds for both targets and the link checks still run; the firmware runs do not.
    assert any("--target thumbv7em-none-eabihf" in c for c in calls)
    assert any("--target thumbv8m.main-none-eabihf" in c and "panic-never,corrector" in c for c in calls)
    assert any(c.startswith("cargo rustc") for c in calls)
    assert not any(c.startswith("cargo run") for c in calls)


@pytest.mark.parametrize("opt_in", [{"CI": "true"}, {"VLAC_INSTALL_SYSTEM": "1"}])
def test_opt_in_prints_the_plan_and_installs_without_recommends_or_removals(
        tmp_path: Path, opt_in: dict[str, str]) -> None:
    proc, calls = run_script(tmp_path, env=opt_in)
    assert proc.returncode == 0, proc.stderr
    assert installs(calls) == ["apt-get install -y --no-install-recommends --no-remove qemu-system-arm"]
    # The plan is printed before the install.
    assert "  Inst qemu-system-arm (1:7.2" in proc.stdout
    assert calls.index("apt-get -s install --no-install-recommends qemu-system-arm") < calls.index(installs(calls)[0])
    assert any(c.startswith("cargo run") for c in calls)


@pytest.mark.parametrize(("plan", "change", "downloads"), [
    (REMOVING_PLAN, "Remv qemu-utils", ""),
    (UPGRADING_PLAN, "Inst libgbm1 [", "libgbm1=22.3.6-1+deb12u2 "),
])
def test_a_plan_that_changes_installed_packages_is_refused_and_a_private_copy_runs(
        tmp_path: Path, plan: str, change: str, downloads: str) -> None:
    proc, calls = run_script(tmp_path, plan=plan, env={"VLAC_INSTALL_SYSTEM": "1"})
    assert proc.returncode == 0, proc.stderr
    assert installs(calls) == []
    assert "refusing to install qemu-system-arm system-wide" in proc.stdout
    assert f"  {change}" in proc.stdout
    # Only the packages apt would add are downloaded, then unpacked under target/qemu and run from there.
    assert f"apt-get download {downloads}libfdt1=1.6.1-4+b1 qemu-system-arm=1:7.2+dfsg-7+deb12u18+b3" in calls
    assert "QEMU emulator version 7.2 (unpacked stub)" in proc.stdout
    wrapper = (tmp_path / "repo" / "target" / "qemu" / "bin" / "qemu-system-arm").read_text()
    assert "usr/lib/stub-linux-gnu" in wrapper
    assert any(c.startswith("cargo run") for c in calls)


def test_not_root_unpacks_a_private_copy(tmp_path: Path) -> None:
    proc, calls = run_script(tmp_path, uid=1000, env={"CI": "true"})
    assert proc.returncode == 0, proc.stderr
    assert installs(calls) == [] and "apt-get update" not in calls
    assert "QEMU emulator version 7.2 (unpacked stub)" in proc.stdout


def test_an_earlier_private_copy_is_used_without_opt_in(tmp_path: Path) -> None:
    run_script(tmp_path, uid=1000, env={"CI": "true"})
    proc, calls = run_script(tmp_path, uid=1000)
    assert proc.returncode == 0, proc.stderr
    assert not [c for c in calls if c.startswith("apt-get")]
    assert "QEMU emulator version 7.2 (unpacked stub)" in proc.stdout
    assert "skip:" not in proc.stdout
