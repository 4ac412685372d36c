"""The ``tune`` stage's calibration on hand-made score streams (no episodes run here; the smoke pipeline
in ``test_metaworld_pipeline.py`` runs the stage itself)."""

from __future__ import annotations

import numpy as np
import pytest

import vla_corrector as vc
from vla_corrector.experiments.metaworld.disturb import DETECTION_STEPS
from vla_corrector.experiments.metaworld.evaluate import config_from_dict
from vla_corrector.experiments.metaworld.tune import (
    FLOOR_QUANTILES,
    LAMBDAS_ON,
    OBSERVE_FLOOR,
    PATIENCES,
    RATE_STEPS,
    WINDOWS,
    Stream,
    TuneParams,
    assess,
    choose,
    config_to_dict,
    first_interrupt,
    replay_interrupts,
    _interrupt_steps,
    without_stale_retrigger,
)

LAG = 10  # undefined scores before the first lagged latent (t < k)


def smoothed_stream(scores: np.ndarray, jump: int | None) -> Stream:
    """``scores`` with ``LAG`` undefined steps first, smoothed as the base preset does (docs/design.md
    section 3)."""
    scores = scores.copy()
    scores[:LAG] = np.nan
    alpha = vc.DetectorConfig.reference_eval().ewma_alpha
    smoothed, e = np.full(len(scores), np.nan), None
    for t in range(LAG, len(scores)):
        e = scores[t] if e is None else alpha * scores[t] + (1 - alpha) * e
        smoothed[t] = e
    return Stream(scores, smoothed, jump)


def stream(levels: list[tuple[int, float]], jump: int | None, length: int = 300) -> Stream:
    """``levels``: (from step, score) pieces."""
    scores = np.full(length, np.nan)
    for start, value in levels:
        scores[start:] = value
    return smoothed_stream(scores, jump)


def base_options(**changes: object) -> dict[str, object]:
    return config_to_dict(vc.DetectorConfig.reference_eval()) | {"floor": 0.5} | changes


def test_assess_counts_alarms_on_undisturbed_steps_and_detections_after_the_jump():
    streams = [
        stream([(0, 0.3)], None),  # quiet all along: 300 steps at risk, no alarm
        stream([(0, 0.3), (100, 1.5)], 100),  # detected at the jump (the jump rule): 100 steps at risk
        stream([(0, 0.3), (50, 1.5)], 200),  # an alarm at 50, before its jump: 51 steps, not detected
        stream([(0, 0.3)], 100),  # the score never responds: 100 steps, not detected
        stream([(0, 0.3), (100 + DETECTION_STEPS + 5, 1.5)], 100),  # too late: 100 steps, not detected
    ]
    c = assess(base_options(), streams)
    assert (c.alarms, c.steps_at_risk, c.detected, c.disturbed) == (1, 300 + 100 + 51 + 100 + 100, 1, 4)
    assert c.rate == pytest.approx(RATE_STEPS / 651)
    # the first Interrupts that the counts come from
    config = config_from_dict(base_options())
    assert [first_interrupt(config, s.scores) for s in streams] == [None, 100, 50, None, 100 + DETECTION_STEPS + 5]
    # the observe-only floor: no Interrupt, whatever the scores
    observe = config_from_dict(base_options(floor=OBSERVE_FLOOR))
    assert replay_interrupts(observe, [s.scores for s in streams]) == [0] * 5
    assert replay_interrupts(observe, [np.tile([0.0, 2.0], 150)]) == [0]


def test_choose_takes_the_most_detections_within_the_budget():
    rng = np.random.default_rng(7)
    streams = []
    for i in range(6):
        noise = 0.25 + 0.1 * rng.standard_normal(300)
        jump = None if i < 3 else 120 + 10 * i
        if jump is not None:
            noise[jump:] += rng.uniform(0.1, 0.6)  # disturbances of several strengths
        streams.append(smoothed_stream(noise, jump))
    base = vc.DetectorConfig.reference_eval()
    budget = 1.0
    chosen, candidates, calibration, moving = choose(base, streams, budget, k=LAG)
    assert calibration == "disturbances"
    assert len(candidates) == len(FLOOR_QUANTILES) * len(WINDOWS) * len(LAMBDAS_ON) * len(PATIENCES)
    within = [c for c in candidates if c.rate <= budget]
    assert within, "the grid has a candidate within the budget"
    best = max(c.detected for c in within)
    assert chosen.rate <= budget and chosen.detected == best
    assert chosen.rate == min(c.rate for c in within if c.detected == best)
    assert chosen == assess(chosen.options, streams)  # what it reports is what it replays
    assert moving is None  # no motion quantiles: no motion-floor candidate
    # without a disturbed stream only the floor is tuned: the lowest within the budget
    quiet = [Stream(s.scores, s.smoothed, None) for s in streams[:3]]
    chosen, candidates, calibration, moving = choose(base, quiet, budget, k=LAG)
    assert calibration == "floor within the alarm budget"
    assert len(candidates) == len(FLOOR_QUANTILES)
    assert all(set(c.options) == set(config_to_dict(base)) and c.options["motion_floor"] is None for c in candidates)
    assert {k: v for k, v in chosen.options.items() if k != "floor"} == \
        {k: v for k, v in without_stale_retrigger(config_to_dict(base), LAG).items() if k != "floor"}
    floors = [c.options["floor"] for c in candidates]
    assert floors == sorted(floors)
    first_within = next((c for c in candidates if c.rate <= budget), candidates[-1])
    assert chosen == first_within


def test_choose_needs_a_defined_undisturbed_score():
    empty = Stream(np.full(50, np.nan), np.full(50, np.nan), None)
    with pytest.raises(RuntimeError, match="no defined score"):
        choose(vc.DetectorConfig.reference_eval(), [empty], 1.0, k=LAG)


def test_the_hard_rule_is_off_where_it_could_only_fire_on_stale_evidence():
    base = base_options()  # reference_eval: cooldown 10, hard_retrigger (0.08, 3)
    assert base["cooldown"] == 10 and base["hard_retrigger"] == [0.08, 3]
    assert without_stale_retrigger(base, 10)["hard_retrigger"] is None  # cooldown <= k
    assert without_stale_retrigger(base, 10) == base | {"hard_retrigger": None}
    assert without_stale_retrigger(base, 5) == base  # cooldown > k: its later steps see the new chunk
    off = base | {"hard_retrigger": None}
    assert without_stale_retrigger(off, 10) == off
    # What it prevents: a score that stays high for as long as the lag keeps the cut chunk in it.
    # With the hard rule, one Interrupt every 3 steps; without it, one, and the next only after the
    # cooldown and a fresh patience count.
    high = stream([(LAG, 0.2), (100, 2.0), (130, 0.2)], None)
    config = config_from_dict(base)
    steps = list(_interrupt_steps(config, high.scores))
    assert np.diff(steps[:4]).tolist() == [3, 3, 3]
    calm = list(_interrupt_steps(config_from_dict(off), high.scores))
    assert len(calm) < len(steps) and all(b - a > base["cooldown"] for a, b in zip(calm, calm[1:]))
    # and every candidate that choose() replays has it off (the replay cannot see after a first Interrupt)
    streams = [stream([(LAG, 0.2)], None), stream([(LAG, 0.2), (150, 1.0)], 150)]
    _, candidates, _, _ = choose(vc.DetectorConfig.reference_eval(), streams, 1.0, k=LAG)
    assert all(c.options["hard_retrigger"] is None for c in candidates)
    _, candidates, _, _ = choose(vc.DetectorConfig.reference_eval(), streams, 1.0, k=5)
    assert all(c.options["hard_retrigger"] == [0.08, 3] for c in candidates)



def test_a_motion_floor_leaves_still_steps_unscored_and_is_chosen_apart():
    """Stillness: the score is high while the arm stands still (both norms tiny); a disturbance moves
    the latents. Without a motion floor the still stretch alarms; with one below the moving steps'
    norms it cannot, and the jump is still detected."""
    rng = np.random.default_rng(3)
    streams = []
    for i in range(8):
        scores = 0.2 + 0.05 * rng.standard_normal(300)
        motion = np.full(300, 1.0) + 0.1 * rng.standard_normal(300)
        scores[200:260], motion[200:260] = 1.6, 0.01  # the arm stands still
        jump = None if i < 4 else 120
        if jump is not None:
            scores[jump:jump + 30] += 1.0  # and the jump moves the latents (motion stays high)
        s = smoothed_stream(scores, jump)
        streams.append(Stream(s.scores, s.smoothed, jump, motion))
    still = streams[0]
    np.testing.assert_array_equal(still.scores_with(None), still.scores)
    assert np.isnan(still.scores_with(0.1)[200:260]).all() and not np.isnan(still.scores_with(0.1)[LAG:200]).any()
    config = config_from_dict(base_options())
    assert first_interrupt(config, still.scores) is not None  # the paper's score alarms on stillness
    assert first_interrupt(config, still.scores_with(0.1)) is None
    base = vc.DetectorConfig.reference_eval()
    chosen, candidates, _, moving = choose(base, streams, 0.5, k=LAG, motion_quantiles=(0.1, 0.2))
    assert len(candidates) == 3 * len(FLOOR_QUANTILES) * len(WINDOWS) * len(LAMBDAS_ON) * len(PATIENCES)
    assert chosen.options["motion_floor"] is None and moving is not None
    assert 0.01 < moving.options["motion_floor"] < 1.0
    assert moving.rate <= 0.5 and moving.detected == 4 and moving.detected > chosen.detected
    assert moving == assess(moving.options, streams)
    with pytest.raises(ValueError, match="norms"):
        Stream(still.scores, still.smoothed, None).scores_with(0.1)
    with pytest.raises(ValueError, match="quantiles"):
        TuneParams(motion_quantiles=(1.0,))


def test_the_detection_window_is_the_calibrations_target():
    late = stream([(0, 0.3), (100 + 15, 1.5)], 100)  # an Interrupt 15 steps after the jump
    assert assess(base_options(), [late]).detected == 1  # within the default 25 steps
    assert assess(base_options(), [late], within=10).detected == 0
    with pytest.raises(ValueError, match="within"):
        TuneParams(within=0)
