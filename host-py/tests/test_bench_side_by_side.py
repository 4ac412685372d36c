"""The README's corrector benchmark runs end to end (a small shape, few rounds, no FMA probe) and its
table and JSON hold what they claim: one row per operation, per-round ratios equal torch / Rust, and
the weight bytes behind its bandwidth column are the model's own matrices."""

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
    # Weights GB/s in column 10; no probe, so no share of the read bandwidth.
    assert all(float(r.split("|")[10]) > 0 and r.split("|")[11].strip() == "-" for r in rows)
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


def test_weight_bytes_count_the_models_matrices():
    import importlib.util

    spec = importlib.util.spec_from_file_location("side_by_side", ROOT / "fixtures" / "bench_corrector_side_by_side.py")
    sbs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sbs)
    for _, D, widths in sbs.SHAPES + [(2, 24, [32, 48, 16])]:
        model = sbs.TorchCorrector(D, sbs.A, sbs.EA, widths)
        matrices = [p for p in model.parameters() if p.dim() == 2]
        assert sbs.weight_floats(D, widths) == sum(p.numel() for p in matrices)
        latent = model.in_proj.weight[:, :D].numel()
        total = 4 * sum(p.numel() for p in matrices)
        assert sbs.weight_bytes("fwd", D, widths) == total
        assert sbs.weight_bytes("fwd+grad", D, widths) == 2 * total - 4 * latent
        assert sbs.weight_bytes("replan10", D, widths) == 4 * latent + 20 * (total - 4 * latent)
