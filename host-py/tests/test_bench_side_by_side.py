"""The README's corrector benchmark runs end to end (a small shape, few rounds, no FMA probe) and its
table and JSON hold what they claim: one row per operation, per-round ratios equal torch / Rust."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_interleaved_benchmark_smoke(tmp_path):
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(ROOT / "fixtures" / "bench_corrector_side_by_side.py"), "--quick", "--rounds", "3",
           "--shapes", "16x256", "--no-peak", "--json", str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("cpu: ")
    rows = [line for line in run.stdout.splitlines() if line.startswith("| 16x256 ")]
    assert [r.split("|")[3].strip() for r in rows] == ["fwd", "fwd+grad", "replan10"]
    data = json.loads(out.read_text())
    assert data["kernel"] in ("avx512", "avx2", "portable") and data["rounds"] == 3
    for row in data["rows"]:
        assert len(row["rust_ms"]) == len(row["torch_ms"]) == len(row["ratios"]) == 3
        for r, t, q in zip(row["rust_ms"], row["torch_ms"], row["ratios"]):
            assert r > 0 and t > 0 and abs(q - t / r) < 1e-9 * q


def test_interleaved_benchmark_refuses_unknown_shapes():
    cmd = [sys.executable, str(ROOT / "fixtures" / "bench_corrector_side_by_side.py"), "--shapes", "3x3", "--no-peak"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert run.returncode != 0 and "is not one of" in run.stderr
