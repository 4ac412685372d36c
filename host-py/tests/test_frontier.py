"""``vlac metaworld frontier`` on a hand-made tune stage: the in-sample bound of the detector family
(no episodes run here; the smoke pipeline in ``test_metaworld_pipeline.py`` runs it on a real tune stage)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import vla_corrector as vc
from vla_corrector.experiments.metaworld.cli import main
from vla_corrector.experiments.metaworld.frontier import FrontierGrid, frontier_table, load_streams, run_frontier
from vla_corrector.experiments.metaworld.tune import config_to_dict

JUMP = 120
SPIKE = 2  # steps of the score's spike after a jump: too short for a smoothed score and a counter of 5


def write_tune_stage(root, *, preset: dict[str, object], disturbed: int = 4, quiet: int = 4):
    """A tune stage's folder: ``preset.json`` and ``tune_data.npz`` of noisy streams, the disturbed ones
    with a ``SPIKE``-step spike to 1.0 at ``JUMP``."""
    rng = np.random.default_rng(7)
    scores, jumps = [], []
    for i in range(disturbed + quiet):
        s = rng.uniform(0.15, 0.25, 300)
        s[:10] = np.nan
        if i < disturbed:
            s[JUMP:JUMP + SPIKE] = 1.0
        scores.append(s)
        jumps.append(JUMP if i < disturbed else -1)
    score = np.array(scores)
    alpha = preset["ewma_alpha"]
    smoothed = np.full_like(score, np.nan)
    for i, s in enumerate(score):
        e = None
        for t in range(10, 300):
            e = s[t] if e is None else alpha * s[t] + (1 - alpha) * e
            smoothed[i, t] = e
    root.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(root / "tune_data.npz", score=score, smoothed=smoothed, motion=np.full_like(score, 50.0),
                        steps=np.full(len(score), 300), jump=np.array(jumps))
    (root / "preset.json").write_text(json.dumps(preset))
    return root


def slow_preset() -> dict[str, object]:
    return config_to_dict(vc.DetectorConfig.reference_eval()) | {"jump_trigger": None, "floor": 0.45}


GRID = FrontierGrid(floor_quantiles=(0.9,), windows=(15,), lambdas_on=(3.0,), patiences=(1, 5), ewma_alphas=(0.35, 1.0),
                    jump_triggers=(None,), motion_quantiles=(0.5,))


def test_the_frontier_finds_the_fast_detector_the_tuned_preset_is_not(tmp_path):
    tune = write_tune_stage(tmp_path / "tune", preset=slow_preset())
    result = run_frontier(tune, within=10, budgets=(0.5, 2.0), g=GRID, progress=False)
    assert result["candidates"] == GRID.size == 8 and result["streams"] == 8 and result["disturbed"] == 4
    tuned = result["presets"]["preset.json"]
    assert (tuned["detected"], tuned["alarms"]) == (0, 0)  # a 2-step spike through alpha 0.35 and patience 5
    for row in result["frontier"]:
        best = row["best"]
        assert (best["detected"], best["alarms"]) == (4, 0)
        # A counter of 1 catches the spike through either smoothing; the first of equals in grid order wins.
        assert (best["options"]["patience"], best["options"]["ewma_alpha"], best["options"]["motion_floor"]) == (1, 0.35, None)
    table = frontier_table(result)
    assert "| 0.5 | 4 / 4 (100 %) | 0.00 |" in table and "| the tuned `preset.json` | 0 / 4 (0 %) |" in table
    json.dumps(result)  # JSON-able as the CLI writes it


def test_a_detection_must_come_within_the_window(tmp_path):
    tune = write_tune_stage(tmp_path / "tune", preset=slow_preset() | {"min_scores": 200, "warmup_threshold": 10.0})
    # The warm-up lasts past the spike, so nothing can be detected at all.
    result = run_frontier(tune, within=10, budgets=(2.0,), g=GRID, progress=False)
    assert result["frontier"][0]["best"]["detected"] == 0


def test_bad_tune_folders_and_options_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a finished tune stage"):
        run_frontier(tmp_path, g=GRID, progress=False)
    tune = write_tune_stage(tmp_path / "tune", preset=slow_preset())
    data = dict(np.load(tune / "tune_data.npz"))
    np.savez_compressed(tune / "tune_data.npz", **(data | {"steps": data["steps"] + 1}))
    with pytest.raises(ValueError, match="inconsistent arrays"):
        load_streams(tune)
    with pytest.raises(ValueError, match="within"):
        run_frontier(tune, within=0, g=GRID, progress=False)
    with pytest.raises(ValueError, match="budgets"):
        run_frontier(tune, budgets=(float("nan"),), g=GRID, progress=False)
    with pytest.raises(ValueError, match="at least one value"):
        FrontierGrid(patiences=())


def test_the_cli_prints_the_table_and_writes_it(tmp_path, capsys):
    tune = write_tune_stage(tmp_path / "tune", preset=slow_preset())
    out = tmp_path / "out"
    assert main(["frontier", "--tune", str(tune), "--smoke", "--within", "10", "--budgets", "0.5,2", "--out", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "best of the family: detected within 10 steps" in printed
    written = json.loads((out / "frontier.json").read_text())
    assert [r["budget"] for r in written["frontier"]] == [0.5, 2.0] and "command" in written
    assert (out / "frontier.md").read_text().endswith(printed)
    assert main(["frontier", "--tune", str(tmp_path / "missing"), "--smoke", "--no-progress"]) == 2
