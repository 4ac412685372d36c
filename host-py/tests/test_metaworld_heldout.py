"""``vlac metaworld heldout --smoke``: the shipped models' held-out report end to end at smoke size
(every variant, both disturbances, the oracle-trigger and oracle-latent bounds, every statistic), and
the oracle-latent monitor's pieces."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="the held-out report needs metaworld (requirements-lerobot.txt)")
pytest.importorskip("lerobot", reason="the held-out report needs lerobot 0.6.1")

from vla_corrector.experiments.metaworld.demo import Shipped  # noqa: E402
from vla_corrector.experiments.metaworld.env import EnvConfig, MetaWorldEnv, rendering_available  # noqa: E402
from vla_corrector.experiments.metaworld.heldout import SMOKE  # noqa: E402
from vla_corrector.experiments.metaworld.oracle_latent import (  # noqa: E402
    PRIVILEGED_DIM,
    action_normalizer,
    privileged_latent,
)

if not rendering_available()[0]:
    pytest.skip(f"no OpenGL context for MetaWorld: {rendering_available()[1]}", allow_module_level=True)


def test_the_smoke_report_has_every_variant_statistic_and_bound(tmp_path):
    vlac = shutil.which("vlac", path=str(Path(sys.executable).parent))
    assert vlac is not None
    env = os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "TMPDIR": str(tmp_path)}
    out = subprocess.run([vlac, "metaworld", "heldout", "--smoke", "--workdir", str(tmp_path / "w"),
                          "--docs", str(tmp_path / "docs")], env=env, capture_output=True, text=True, timeout=1800)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Traceback" not in out.stdout + out.stderr
    docs = tmp_path / "docs"
    text = (docs / "results.md").read_text()
    for section in ("## What limits the gain", "## Paired comparisons against open loop", "## Upper bound: the oracle trigger",
                    "## Detection", "- **Oracle latent**: the corrector on privileged state",
                    "## What the latents carry (the probe)"):
        assert section in text, section
    for name in ("paired.csv", "summary.csv", "summary.json", "roc.png", "score_hist.png", "probe.json"):
        assert (docs / name).is_file(), name
    summary = json.loads((docs / "summary.json").read_text())
    variants = {(r["disturbance"], r["variant"]) for r in summary["rows"]}
    monitored = ("truncation", "truncation_ogg", "oracle_latent")
    assert variants == {(None, v) for v in ("open_loop", *monitored)} | {
        (d, v) for d in SMOKE.disturbances for v in ("open_loop", *monitored, "oracle_trigger", "oracle_trigger_ogg")}
    assert all(r["episodes"] == SMOKE.episodes for r in summary["rows"])
    assert all(p["pairs"] == SMOKE.episodes for p in summary["paired"])
    assert {r["variant"] for r in summary["detection"]["rows"]} == set(monitored)
    probe = json.loads((docs / "probe.json").read_text())
    assert set(probe["tasks"]) == set(SMOKE.tasks) and set(probe["mean"]) >= {"r2_hand", "r2_object", "r2_goal"}
    # the comparison command reads the report back
    compared = subprocess.run([vlac, "metaworld", "compare", str(docs), "--names", "smoke", "--out",
                               str(tmp_path / "compare.md")], env=env, capture_output=True, text=True, timeout=120)
    assert compared.returncode == 0, compared.stderr[-3000:]
    table = (tmp_path / "compare.md").read_text()
    assert "| smoke | undisturbed |" in table and "| smoke | object-at-grasp | push-v3 |" in table
    assert "oracle latent | oracle trigger |" in table and "| smoke | oracle_latent |" in table  # the latent bound
    seeds = {json.loads(line)["seed"] for line in (next((tmp_path / "w" / "heldout").glob("*/episodes.jsonl")))
             .read_text().splitlines()}
    assert seeds == {4_000_000, 4_000_001}


def test_the_privileged_latent_and_the_action_normalization():
    env = MetaWorldEnv(EnvConfig("push-v3", render=False, episode_length=20))
    try:
        env.reset(7)
        z = privileged_latent(env)
        phase = env.phase()
        assert z.shape == (1, PRIVILEGED_DIM) and z.dtype == np.float32
        np.testing.assert_array_equal(z[0, 6:], phase.goal_pos.astype(np.float32))
    finally:
        env.close()
    # the normalization is the inverse of the adapter's to_env (the policy's MEAN_STD postprocessor)
    from vla_corrector.experiments.metaworld.evaluate import _Loaded

    root = Shipped.load().root
    _, adapter, _ = _Loaded.get(str(root / "policy"), "")
    mean, std = action_normalizer(root / "policy")
    a = np.array([0.3, -0.5, 0.9, -1.0], np.float32)
    np.testing.assert_allclose(adapter.to_env((a - mean) / std), a, rtol=1e-6, atol=1e-6)


def test_a_cell_in_two_orders_gives_the_same_episodes():
    """Every episode is a pure function of (task, seed, variant, horizon): the same two seeds of a
    monitored cell, in one worker, in both orders, give the same traces bit for bit."""
    from vla_corrector.experiments.metaworld.evaluate import TRACE_COLUMNS, EvalCell, run_cell

    models = Shipped.load()
    prov = models.provenance

    def cell(seeds):
        return EvalCell(task="push-v3", horizon=50, variant="truncation", seeds=seeds,
                        policy_dir=str(models.root / "policy"), corrector_dir=str(models.root / "corrector"),
                        preset=models.preset, image_size=int(prov["image_size"]), episode_length=60,
                        mesh_faces=prov.get("mesh_faces"), disturbance="goal-after-grasp", full_length=True)

    forward = run_cell(cell((4_000_003, 4_000_004)))
    backward = run_cell(cell((4_000_004, 4_000_003)))
    for i, j in ((0, 1), (1, 0)):
        a, b = forward.episodes[i], backward.episodes[j]
        assert {k: v for k, v in a.items() if k not in ("wall_s", "ms_per_call", "ms_per_guided_call")} == {
            k: v for k, v in b.items() if k not in ("wall_s", "ms_per_call", "ms_per_guided_call")}
        for column in TRACE_COLUMNS:
            np.testing.assert_array_equal(forward.traces[i][column], backward.traces[j][column], err_msg=column)
