"""The README's main command at smoke size: ``vlac metaworld demo`` with the models shipped in the
package, one task, two paired episodes on held-out seeds, all three variants, printed as the report's
table with the paired statistics and the verdict line, and no traceback anywhere in the output."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("metaworld", reason="the demo needs metaworld (requirements-lerobot.txt)")
pytest.importorskip("lerobot", reason="the demo needs lerobot 0.6.1")

from vla_corrector.experiments.metaworld.demo import SHIPPED, Shipped  # noqa: E402
from vla_corrector.experiments.metaworld.env import rendering_available  # noqa: E402

if not rendering_available()[0]:
    pytest.skip(f"no OpenGL context for MetaWorld: {rendering_available()[1]}", allow_module_level=True)


def test_the_shipped_models_are_complete_and_small() -> None:
    shipped = Shipped.load()
    assert shipped.root == SHIPPED
    size = sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file())
    assert size < 10 * 2**20, f"the shipped models take {size / 2**20:.1f} MiB"
    assert shipped.provenance["task"].endswith("-v3") and shipped.provenance["horizon"] >= 1


def test_the_main_command_prints_the_three_variants(tmp_path: Path) -> None:
    vlac = shutil.which("vlac", path=str(Path(sys.executable).parent))
    assert vlac is not None, "the package installs the vlac command"
    env = os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "TMPDIR": str(tmp_path)}
    out = subprocess.run([vlac, "metaworld", "demo", "--episodes", "2", "--no-progress"], env=env,
                         capture_output=True, text=True, timeout=1200)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = re.findall(r"^\| (\d+) \| (open_loop|truncation|truncation_ogg) \| [^|]+ \| (\d+) \|", out.stdout, re.M)
    assert [(v, n) for _, v, n in rows] == [("open_loop", "2"), ("truncation", "2"), ("truncation_ogg", "2")]
    assert f"H = {Shipped.load().provenance['horizon']}" in out.stdout
    assert "held-out seeds 4000000..4000001" in out.stdout and "Paired against open loop" in out.stdout
    last = out.stdout.rstrip().splitlines()[-1]
    assert last.startswith("Verdict (95 % paired intervals): the shipped models gain ") and "truncation_ogg " in last
    assert "Traceback" not in out.stdout + out.stderr, out.stderr[-3000:]
