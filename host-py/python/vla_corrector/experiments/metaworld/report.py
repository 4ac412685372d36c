"""The ``report`` stage: tables, plots and ``results.md`` from a finished ``eval`` run.

Per (horizon, variant, eta), over every task's paired episodes (and per task in ``per_task.csv``):
success rate, mean policy calls, guided calls, interrupts, success per call ``succ / calls``, the
efficiency gain against open loop at the same horizon ``(succ / calls) / (succ_base / calls_base) - 1``
(undefined when the baseline never succeeds), the recovery rate (docs/design.md, section 8: the share of interrupts
followed within 10 steps by ``e < T_off``), the mean realized horizon, and the median time of a plain
and of a guided policy call. Since every episode runs its full length, the same metrics are also given
with each episode's calls counted up to its success (:func:`calls_until_success`), as the paper counts.
A diagnosis (:func:`diagnose`) says what changes the outcome: paired outcome flips, the open loop's
success per horizon, interrupts after the success, the policy's loss and its fit to its training data.

Plots: ``pareto.png`` (success against calls per horizon, the paper's figure), ``efficiency_gain.png``,
``scores.png`` (the smoothed score ``e_t`` over the episode, successful against failed episodes),
``interrupts_phase.png`` (where in the episode interrupts fall), ``eta_sweep.png`` and, with the
disturbance suite, ``disturbances.png`` (success per horizon and variant under each disturbance).
``results.md`` has the tables beside the paper's numbers (docs/design.md, section 9), the machine and each stage's
wall time, all read from the runs: nothing typed by hand.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
import shutil
import warnings
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vla_corrector.experiments.metaworld.disturb import DETECTION_STEPS
from vla_corrector.experiments.metaworld.env import STATE_NAMES
from vla_corrector.experiments.metaworld.evaluate import ALL_VARIANTS, VARIANTS, trace_key
from vla_corrector.experiments.metaworld.detection import MONITORED, detection_summary
from vla_corrector.experiments.metaworld.paired import paired_rows
from vla_corrector.experiments.metaworld.sections import detection_section, limits_section, oracle_section, paired_section
from vla_corrector.experiments.metaworld.stages import StageResult, cpu_model, run_stage

__all__ = ["aggregate", "markdown_table", "run_report", "tune_run", "PAPER"]

#: docs/design.md, section 9: the paper's MetaWorld numbers (pi0.5, chunk 50): H -> (base succ %, base calls,
#: corrected succ %, corrected calls); and the H = 50 ablation.
PAPER: dict[str, Any] = {
    "sweep": {10: (64.50, 20.41, 72.40, 17.64), 30: (56.10, 7.97, 63.50, 7.92), 50: (48.72, 5.15, 58.70, 4.98)},
    "ablation_h50": {"open_loop": 48.70, "truncation": 60.35, "truncation_ogg": 64.35},
}

Group = tuple[int, str, float | None]



def _mean(values: Iterable[float | None]) -> float | None:
    xs = [float(v) for v in values if v is not None]
    return sum(xs) / len(xs) if xs else None


def _median(values: Iterable[float | None]) -> float | None:
    xs = [float(v) for v in values if v is not None]
    return float(np.median(xs)) if xs else None


def calls_until_success(episode: Mapping[str, Any], traces: Mapping[str, Any]) -> int:
    """The policy calls an episode made before its success (``success_step`` counts steps from 1, so the
    calls of steps ``0 .. success_step - 1``), all of them when it never succeeds: the count of an
    episode that ends at its success, as the paper's tables count. ``KeyError`` without its trace."""
    if not episode["success"]:
        return int(episode["calls"])
    key = trace_key(episode, "calls")
    if key not in traces:
        raise KeyError(f"no calls trace for {key}")
    return int(np.sum(traces[key][: episode["success_step"]]))


def summarize(episodes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The metrics of one group of episodes (see the module doc; ``calls_to_success`` when the episodes
    carry :func:`calls_until_success`)."""
    n = len(episodes)
    succ = sum(bool(e["success"]) for e in episodes) / n
    calls = sum(e["calls"] for e in episodes) / n
    interrupts = sum(e["interrupts"] for e in episodes)
    recovered = sum(e["recoveries"] for e in episodes)
    horizons = [h for e in episodes for h in e["realized_horizons"]]
    to_success = _mean(e.get("calls_to_success") for e in episodes)
    return {
        "episodes": n,
        "success_rate": succ,
        "mean_calls": calls,
        "mean_guided_calls": sum(e["guided_calls"] for e in episodes) / n,
        "mean_interrupts": interrupts / n,
        "success_per_call": succ / calls if calls else None,
        "recovery_rate": recovered / interrupts if interrupts else None,
        "mean_realized_horizon": _mean(horizons),
        "ms_per_call": _median(e["ms_per_call"] for e in episodes),
        "ms_per_guided_call": _median(e["ms_per_guided_call"] for e in episodes),
        "wall_s": sum(e["wall_s"] for e in episodes),
        "mean_calls_to_success": to_success,
        "success_per_call_to_success": succ / to_success if to_success else None,
    }


def aggregate(episodes: Sequence[Mapping[str, Any]], by_task: bool = False) -> list[dict[str, Any]]:
    """One row per (disturbance, horizon, variant, eta) (and task when ``by_task``), with the efficiency
    gain against the open loop of the same disturbance, horizon (and task)."""
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = defaultdict(list)
    for e in episodes:
        key = (e.get("disturbance") or "", e["task"] if by_task else "all", e["horizon"], e["variant"], e["eta"])
        groups[key].append(e)
    rows = []
    order = {v: i for i, v in enumerate(ALL_VARIANTS)}
    for (dist, task, horizon, variant, eta), eps in sorted(
            groups.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2], order[kv[0][3]], kv[0][4] or 0)):
        rows.append({"disturbance": dist or None, "task": task, "horizon": horizon, "variant": variant, "eta": eta}
                    | summarize(eps) | {"disturbed_share": sum(e.get("disturbed_at") is not None for e in eps) / len(eps)})
    for row in rows:
        base = next((r for r in rows if r["task"] == row["task"] and r["horizon"] == row["horizon"]
                     and r["disturbance"] == row["disturbance"] and r["variant"] == "open_loop"), None)
        for spc_key, gain_key in (("success_per_call", "efficiency_gain"),
                                  ("success_per_call_to_success", "efficiency_gain_to_success")):
            spc, base_spc = row[spc_key], base[spc_key] if base else None
            row[gain_key] = spc / base_spc - 1 if spc is not None and base_spc else None
    return rows


def _fmt(v: Any, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        return f"{100 * v:.1f}" if pct else f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows of :func:`aggregate` as a markdown table (one line per row)."""
    head = ("| H | variant | eta | episodes | success % | calls | guided calls | interrupts | success/call | "
            "efficiency gain | recovery % | realized H | ms/call | ms/guided call |")
    lines = [head, "|" + "---|" * 14]
    for r in rows:
        lines.append(
            f"| {r['horizon']} | {r['variant']} | {_fmt(r['eta'])} | {r['episodes']} | {_fmt(r['success_rate'], True)} | "
            f"{_fmt(r['mean_calls'])} | {_fmt(r['mean_guided_calls'])} | {_fmt(r['mean_interrupts'])} | "
            f"{_fmt(r['success_per_call'])} | {_fmt(r['efficiency_gain'])} | {_fmt(r['recovery_rate'], True)} | "
            f"{_fmt(r['mean_realized_horizon'])} | {_fmt(r['ms_per_call'])} | {_fmt(r['ms_per_guided_call'])} |"
        )
    return "\n".join(lines)


def to_success_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows of :func:`aggregate` with calls counted to each episode's success (one line per row)."""
    lines = ["| H | variant | eta | episodes | success % | calls to success | success/call | efficiency gain |",
             "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r['horizon']} | {r['variant']} | {_fmt(r['eta'])} | {r['episodes']} | "
                     f"{_fmt(r['success_rate'], True)} | {_fmt(r['mean_calls_to_success'])} | "
                     f"{_fmt(r['success_per_call_to_success'])} | {_fmt(r['efficiency_gain_to_success'])} |")
    return "\n".join(lines)


def _plots(rows: Sequence[Mapping[str, Any]], episodes: Sequence[Mapping[str, Any]], traces: Any, out: Path,
           eta_horizon: int, episode_length: int) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    def save(fig: Figure, name: str) -> None:
        FigureCanvasAgg(fig)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)

    main = [r for r in rows if r["variant"] != "truncation_ogg" or r["eta"] == min(
        (x["eta"] for x in rows if x["variant"] == "truncation_ogg"), key=lambda e: abs(e - 1.0), default=None)]
    fig = Figure(figsize=(6, 4.2))
    ax = fig.add_subplot()
    for variant, marker in (("open_loop", "o"), ("truncation", "s"), ("truncation_ogg", "^")):
        pts = sorted((r["mean_calls"], r["success_rate"], r["horizon"]) for r in main if r["variant"] == variant)
        if pts:
            ax.plot([p[0] for p in pts], [100 * p[1] for p in pts], marker=marker, label=variant)
            for x, y, h in pts:
                ax.annotate(f"H{h}", (x, 100 * y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("policy calls per episode")
    ax.set_ylabel("success %")
    ax.set_title("success against policy calls, per horizon")
    ax.legend()
    save(fig, "pareto.png")

    fig = Figure(figsize=(6, 3.8))
    ax = fig.add_subplot()
    horizons = sorted({r["horizon"] for r in main})
    for i, variant in enumerate(("truncation", "truncation_ogg")):
        vals = [next((r["efficiency_gain"] for r in main if r["variant"] == variant and r["horizon"] == h), None)
                for h in horizons]
        ax.bar([j + 0.38 * i for j in range(len(horizons))], [0.0 if v is None else v for v in vals], width=0.36,
               label=variant)
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks([j + 0.19 for j in range(len(horizons))], [f"H{h}" for h in horizons])
    ax.set_ylabel("efficiency gain vs open loop")
    ax.legend()
    save(fig, "efficiency_gain.png")

    fig = Figure(figsize=(6, 3.8))
    ax = fig.add_subplot()
    for success, color in ((True, "tab:green"), (False, "tab:red")):
        curves = []
        for e in episodes:
            if e["variant"] == "open_loop" or bool(e["success"]) != success:
                continue
            key = trace_key(e, "smoothed")
            if key in traces:
                curves.append(traces[key][:episode_length])
        if curves:
            length = min(len(c) for c in curves)
            stack = np.vstack([c[:length] for c in curves])
            with warnings.catch_warnings():  # steps before the first defined score are all NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(stack, axis=0)
            ax.plot(mean, color=color, label=f"{'successful' if success else 'failed'} ({len(curves)})")
    ax.set_xlabel("step")
    ax.set_ylabel("mean smoothed score e_t")
    ax.legend()
    save(fig, "scores.png")

    fig = Figure(figsize=(6, 3.6))
    ax = fig.add_subplot()
    steps = []
    for e in episodes:
        key = trace_key(e, "interrupt")
        if e["variant"] != "open_loop" and key in traces:
            steps.extend(np.flatnonzero(traces[key]).tolist())
    ax.hist(np.asarray(steps, dtype=float) / episode_length, bins=20, range=(0, 1))
    ax.set_xlabel("episode phase (interrupt step / episode length)")
    ax.set_ylabel("interrupts")
    save(fig, "interrupts_phase.png")

    fig = Figure(figsize=(6, 3.6))
    ax = fig.add_subplot()
    sweep = sorted((r["eta"], r["success_rate"], r["mean_calls"]) for r in rows
                   if r["variant"] == "truncation_ogg" and r["horizon"] == eta_horizon)
    if sweep:
        ax.semilogx([s[0] for s in sweep], [100 * s[1] for s in sweep], marker="o")
    ax.set_xlabel("OGG eta")
    ax.set_ylabel(f"success % at H = {eta_horizon}")
    save(fig, "eta_sweep.png")


def _per_task_table(per_task: Sequence[Mapping[str, Any]]) -> str:
    """Success % per task (rows) and horizon x variant (columns), undisturbed episodes."""
    from vla_corrector.experiments.metaworld.tasks import DIFFICULTY_TO_TASKS, split_of

    rows = [r for r in per_task if r["disturbance"] is None and (r["variant"] != "truncation_ogg" or r["eta"] == 1.0)]
    cols = sorted({(r["horizon"], r["variant"]) for r in rows}, key=lambda c: (c[0], VARIANTS.index(c[1])))
    short = {"open_loop": "OL", "truncation": "T", "truncation_ogg": "T+OGG"}
    lines = ["| task | split | " + " | ".join(f"H{h} {short[v]}" for h, v in cols) + " |", "|" + "---|" * (len(cols) + 2)]
    for task in sorted({r["task"] for r in rows}, key=lambda t: (list(DIFFICULTY_TO_TASKS).index(split_of(t)), t)):
        cells = {(r["horizon"], r["variant"]): r["success_rate"] for r in rows if r["task"] == task}
        lines.append(f"| {task} | {split_of(task)} | " + " | ".join(_fmt(cells.get(c), True) for c in cols) + " |")
    return "\n".join(lines)


def tune_run(preset: str) -> dict[str, Any] | None:
    """The ``done.json`` record of the ``tune`` run that wrote the preset file ``preset``, or ``None``
    (a preset name, or a file of another origin)."""
    done = Path(preset).parent / "done.json"
    if Path(preset).name != "preset.json" or not done.is_file():
        return None
    record: dict[str, Any] = json.loads(done.read_text())
    return record if record.get("stage") == "tune" else None


def _preset_line(episodes: Sequence[Mapping[str, Any]]) -> str:
    """The monitored episodes' preset(s): a name, or a file with its floor and, when a ``tune`` run
    wrote it, what the calibration measured."""
    presets = sorted({str(e["preset"]) for e in episodes if e.get("preset")})
    parts = []
    for preset in presets:
        path = Path(preset)
        if not path.is_file():
            parts.append(f"`{preset}`")
            continue
        floor = json.loads(path.read_text()).get("floor")
        text = f"`{path.name}` (floor {floor:.3f}"
        record = tune_run(preset)
        summary = record["summary"] if record else {}
        if "chosen" in summary:
            chosen, base = summary["chosen"], summary["base"]
            changed = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                                for k, v in summary["options"].items() if k != "floor") or "the base's"
            text += (f"; other options changed: {changed}. `vlac metaworld tune` chose it ({summary['calibration']}) "
                     f"on {summary['episodes']} observe-only tuning episodes: on them it detects "
                     f"{chosen['detected']} of {chosen['disturbed']} disturbances within {DETECTION_STEPS} steps, "
                     f"at {chosen['rate']:.2f} Interrupts per 300 undisturbed steps (budget {summary['budget']:g}); "
                     f"the base preset {base['detected']} at {base['rate']:.2f}. Its run: `{path.parent}`, which "
                     "`report --docs DIR` copies into `DIR/tune/`)")
        else:
            text += "; `vlac metaworld tune`, its data in `tune/` beside the docs copy of this file)"
        parts.append(text)
    return ", ".join(parts) or "none (open loop only)"


def _cell_times(eval_dir: Path) -> str:
    """A line on the sweep's cells: how many, their summed wall time, how many an earlier run left."""
    path = eval_dir / "cells.json"
    if not path.is_file():
        return ""
    cells = json.loads(path.read_text())
    total = sum(float(c.get("seconds", 0.0)) for c in cells)
    reused = sum(bool(c.get("reused")) for c in cells)
    return (f"The sweep's {len(cells)} cells took {total:.0f} s of worker time in all ({total / 3600:.2f} h; each "
            f"cell runs in one process on one core); {reused} of them were stored by an earlier run and reused, so "
            "the eval stage's own wall time above leaves them out.")


def _disturbed_share(rows: Sequence[Mapping[str, Any]], kind: str) -> str:
    picked = [r for r in rows if r["disturbance"] == kind]
    n = sum(r["episodes"] for r in picked)
    fired = sum(r["disturbed_share"] * r["episodes"] for r in picked)
    return f"{round(fired)} of {n}"


def _disturbance_plot(rows: Sequence[Mapping[str, Any]], out: Path) -> None:
    """``disturbances.png``: success per horizon and variant, one panel per disturbance."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    kinds = sorted({r["disturbance"] for r in rows})
    fig = Figure(figsize=(5.2 * len(kinds), 3.8))
    FigureCanvasAgg(fig)
    for k, kind in enumerate(kinds):
        ax = fig.add_subplot(1, len(kinds), k + 1)
        horizons = sorted({r["horizon"] for r in rows if r["disturbance"] == kind})
        for i, variant in enumerate(VARIANTS):
            vals = [next((100 * r["success_rate"] for r in rows if r["disturbance"] == kind and r["horizon"] == h
                          and r["variant"] == variant), 0.0) for h in horizons]
            ax.bar([j + 0.27 * i for j in range(len(horizons))], vals, width=0.25, label=variant)
        ax.set_xticks([j + 0.27 for j in range(len(horizons))], [f"H{h}" for h in horizons])
        ax.set_ylabel("success %")
        ax.set_title(kind)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "disturbances.png", dpi=110)


def diagnose(episodes: Sequence[Mapping[str, Any]], traces: Mapping[str, Any],
             policy_loss: Sequence[float] | None = None, fit: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Why monitoring changes the outcome or not, from the paired episodes.

    * ``pairs``: monitored episodes whose open-loop twin (same disturbance, task, horizon and seed)
      exists; ``gained`` / ``lost``: those that succeed where the twin fails / fail where it succeeds;
      ``same_success_step``: both succeed at the same step (the runs agree up to the success).
    * ``open_loop_by_horizon``: the open loop's success rate per horizon, undisturbed: the fixed-horizon
      trade-off that truncation draws on (fresher chunks must succeed more often for a truncation to help).
    * ``interrupts_after_success``: of the monitored successful episodes' interrupts, the share that
      fall after the success step (they cannot change the outcome).
    * ``policy_loss_tail``: the mean training loss over the last and the previous tenth of training;
      a loss still falling says the policy is under-trained.
    * ``fit``: ``fit.json`` of the ``fit`` stage (the policy, open loop, from its own demonstrations'
      initial states), passed through.
    * ``detection``: over the disturbed episodes whose own detector runs (:data:`~.detection.MONITORED`;
      not the oracle trigger's), how many get an Interrupt within
      :data:`DETECTION_STEPS` steps of the jump, the median delay of the first Interrupt after it, how
      many get none after it, and the median smoothed score ``e_t`` over the ``DETECTION_STEPS`` steps
      before and after the jump (does the score respond at all?).
    """
    twins = {(e.get("disturbance"), e["task"], e["horizon"], e["seed"]): e
             for e in episodes if e["variant"] == "open_loop"}
    pairs = gained = lost = same_step = 0
    for e in episodes:
        twin = twins.get((e.get("disturbance"), e["task"], e["horizon"], e["seed"]))
        if e["variant"] == "open_loop" or twin is None:
            continue
        pairs += 1
        gained += bool(e["success"]) and not twin["success"]
        lost += bool(twin["success"]) and not e["success"]
        same_step += bool(e["success"]) and e["success_step"] == twin["success_step"]
    by_horizon: dict[int, list[bool]] = defaultdict(list)
    for e in episodes:
        if e["variant"] == "open_loop" and e.get("disturbance") is None:
            by_horizon[e["horizon"]].append(bool(e["success"]))
    after = total = 0
    for e in episodes:
        key = trace_key(e, "interrupt")
        if e["variant"] == "open_loop" or not e["success"] or key not in traces:
            continue
        steps = np.flatnonzero(traces[key])
        total += len(steps)
        after += int(np.count_nonzero(steps >= e["success_step"]))
    delays: list[int] = []
    never = 0
    before: list[float] = []
    after_jump: list[float] = []
    for e in episodes:
        key = trace_key(e, "interrupt")
        jump = e.get("disturbed_at")
        # only a detector's own Interrupts detect (the oracle trigger's is placed at the jump)
        if e["variant"] not in MONITORED or jump is None or key not in traces:
            continue
        steps = np.flatnonzero(traces[key])
        later = steps[steps >= jump]
        if later.size:
            delays.append(int(later[0] - jump))
        else:
            never += 1
        smoothed = np.asarray(traces.get(trace_key(e, "smoothed"), []), dtype=np.float64)
        before.extend(smoothed[max(0, jump - DETECTION_STEPS):jump].tolist())
        after_jump.extend(smoothed[jump:jump + DETECTION_STEPS].tolist())
    detection = None
    if delays or never:
        detection = {"episodes": len(delays) + never, "within": sum(d <= DETECTION_STEPS for d in delays),
                     "median_delay": _median(delays), "never": never,
                     "score_before": _median(x for x in before if math.isfinite(x)),
                     "score_after": _median(x for x in after_jump if math.isfinite(x))}
    tail = None
    if policy_loss is not None and len(policy_loss) >= 20:
        tenth = len(policy_loss) // 10
        tail = (float(np.mean(policy_loss[-tenth:])), float(np.mean(policy_loss[-2 * tenth:-tenth])))
    return {
        "pairs": pairs, "gained": gained, "lost": lost, "same_success_step": same_step,
        "open_loop_by_horizon": {h: sum(v) / len(v) for h, v in sorted(by_horizon.items())},
        "interrupts_in_successes": total,
        "interrupts_after_success": after / total if total else None,
        "policy_loss_tail": tail,
        "fit": dict(fit) if fit is not None else None,
        "detection": detection,
    }


def _diagnosis_text(d: Mapping[str, Any]) -> str:
    """The findings of :func:`diagnose` as sentences with their numbers."""
    lines = [f"- **Paired outcomes.** Of {d['pairs']} monitored episodes (truncation or truncation + OGG) with an "
             f"open-loop twin (same task, horizon, disturbance and initial state), {d['gained']} succeed where the twin "
             f"fails and {d['lost']} fail where it succeeds; {d['same_success_step']} succeed at the very step the "
             "twin does, so the two runs agree up to the success."]
    ol = d["open_loop_by_horizon"]
    if ol:
        shares = ", ".join(f"H{h} {100 * v:.1f}%" for h, v in ol.items())
        lines.append(f"- **The fixed-horizon trade-off.** Open-loop success by horizon (undisturbed): {shares}. "
                     "Truncation can only make the executed chunks fresher; it helps where fresher chunks succeed "
                     "more often (the paper's pi0.5: H10 64.5% against H50 48.7%). "
                     + ("Here the shortest horizon is not 5 points above the longest, so this policy's failures "
                        "are not stale chunks." if ol[min(ol)] - ol[max(ol)] < 0.05 else
                        "Here the shortest horizon does better, so there is staleness to remove."))
    det = d["detection"]
    if det is not None:
        delay = "-" if det["median_delay"] is None else f"{det['median_delay']:.0f}"
        level = ("" if det["score_before"] is None or det["score_after"] is None else
                 f" The smoothed score does move: its median is {det['score_before']:.3f} over the "
                 f"{DETECTION_STEPS} steps before the jump and {det['score_after']:.3f} over the {DETECTION_STEPS} "
                 "after; an Interrupt needs it above the threshold, whose floor is the preset's.")
        lines.append(f"- **Detecting the disturbances.** Of {det['episodes']} disturbed monitored episodes, "
                     f"{det['within']} get an Interrupt within {DETECTION_STEPS} steps of the jump; the first "
                     f"Interrupt after it comes a median {delay} steps later, and {det['never']} get none." + level)
    if d["interrupts_after_success"] is not None:
        lines.append(f"- **When interrupts fire.** {100 * d['interrupts_after_success']:.0f}% of the "
                     f"{d['interrupts_in_successes']} interrupts in successful monitored episodes come after the "
                     "success step (the episodes run their full length), where they cannot change the outcome.")
    if d["policy_loss_tail"] is not None:
        last, prev = d["policy_loss_tail"]
        lines.append(f"- **The policy.** Its flow-matching loss over the last tenth of training is {last:.3f}, "
                     f"against {prev:.3f} over the tenth before ({100 * (prev - last) / prev:.1f}% lower): "
                     + ("still falling, so more training steps would make a stronger policy."
                        if prev - last > 0.01 * prev else "flat, so more steps alone would not help."))
    if d["fit"] is not None:
        tasks = d["fit"]["tasks"]
        n = sum(len(t["seeds"]) for t in tasks.values())
        wins = sum(t["successes"] for t in tasks.values())
        each = ", ".join(f"{task} {t['successes']}/{len(t['seeds'])}" for task, t in sorted(tasks.items()))
        lines.append(f"- **Its training data.** From the initial states of its own demonstrations (where the scripted "
                     f"expert succeeded), the policy, open loop at H{d['fit']['horizon']}, succeeds in {wins} of {n} "
                     f"episodes ({100 * wins / n:.0f}%: {each}; the `fit` stage). "
                     + ("Below half: it has not learned its training data (under-fitted), so the fix is the "
                        "policy, not the monitor." if wins < n / 2 else
                        "It reproduces most of its training data; where it fails on the evaluation seeds, it does "
                        "not generalize."))
    return "\n".join(lines)


def _write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def build_report(eval_dir: Path, out: Path, stage_times: Mapping[str, Any], command: str, eta_horizon: int,
                 episode_length: int, policy_loss: Sequence[float] | None = None,
                 fit: Mapping[str, Any] | None = None, state: str = "agent_pos") -> dict[str, Any]:
    """Writes ``summary.csv``, ``per_task.csv``, ``summary.json``, the plots and ``results.md`` to ``out``
    (``policy_loss``: the policy's training loss per step, ``fit``: the ``fit`` stage's ``fit.json``;
    both for the diagnosis; ``state``: the policy's state layout, :data:`~.env.STATE_LAYOUTS`)."""
    episodes = [json.loads(line) for line in (eval_dir / "episodes.jsonl").read_text().splitlines() if line.strip()]
    if not episodes:
        raise ValueError(f"{eval_dir}: no episodes")
    with np.load(eval_dir / "traces.npz") as npz:
        traces = {k: npz[k] for k in npz.files}
    for e in episodes:
        e["calls_to_success"] = calls_until_success(e, traces)
    all_rows = aggregate(episodes)
    per_task = aggregate(episodes, by_task=True)
    diagnosis = diagnose(episodes, traces, policy_loss, fit)
    paired = paired_rows(episodes)
    detection = detection_summary(episodes, traces)
    _write_csv(out / "summary.csv", all_rows)
    if paired:
        _write_csv(out / "paired.csv", paired)
    _write_csv(out / "per_task.csv", per_task)
    (out / "summary.json").write_text(json.dumps({"rows": all_rows, "per_task": per_task, "stages": stage_times,
                                                  "diagnosis": diagnosis, "paired": paired,
                                                  "detection": {k: v for k, v in detection.items() if k != "samples"}},
                                                 indent=1, default=str))
    rows = [r for r in all_rows if r["disturbance"] is None]
    disturbed = [r for r in all_rows if r["disturbance"] is not None]
    plain = [e for e in episodes if e.get("disturbance") is None]
    _plots(rows, plain, traces, out, eta_horizon, episode_length)
    if disturbed:
        _disturbance_plot(disturbed, out)
    tasks = sorted({e["task"] for e in episodes})
    paper = "\n".join(f"| {h} | {b:.2f} | {bc:.2f} | {c:.2f} | {cc:.2f} |" for h, (b, bc, c, cc) in PAPER["sweep"].items())
    times = "\n".join(f"| {name} | {t.get('wall_time_s', '-')} | {str(t.get('machine', '-')).replace(' | ', ', ')} |"
                      for name, t in stage_times.items())
    text = f"""# MetaWorld results

Produced by `{command}` (the `report` stage of `vla_corrector.experiments.metaworld`); every number
below is read from that run's files. Tasks: {', '.join(tasks)}; {len(episodes)} episodes; the policy's
state: `{state}` ({', '.join(STATE_NAMES[state])}) beside the corner2 frame. Report written
{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on {cpu_model()} ({os.cpu_count()} CPUs); the detector
preset: {_preset_line(episodes)}.

## Sweep (all tasks pooled)

{markdown_table(rows)}

`success/call` is success rate / mean calls; the efficiency gain is against open loop at the same
horizon, `(succ/calls) / (succ_base/calls_base) - 1` (`-` when the baseline never succeeds); recovery is
the share of interrupts followed within 10 steps by `e < T_off`.

Episodes end at the success unless the sweep ran them full length (`--full-length`); then the calls
above include those made after it. The same episodes with each one's calls counted up to its success:

{to_success_table(rows)}

## What changes the outcome here

{_diagnosis_text(diagnosis)}

## Paired comparisons against open loop

{paired_section(episodes, paired)}

## Detection

{detection_section(episodes, traces, out, detection)}

## The paper's numbers (docs/design.md, section 9: pi0.5 on MetaWorld, chunk 50)

| H | base succ % | base calls | corrected succ % | corrected calls |
|---|---|---|---|---|
{paper}

Ablation at H = 50: open loop {PAPER['ablation_h50']['open_loop']}, truncation only
{PAPER['ablation_h50']['truncation']}, truncation + OGG {PAPER['ablation_h50']['truncation_ogg']}.

## Plots

![success against calls](pareto.png) ![efficiency gain](efficiency_gain.png)
![scores](scores.png) ![interrupts over the episode](interrupts_phase.png) ![eta sweep](eta_sweep.png)

## Stages

| stage | wall time (s) | machine |
|---|---|---|
{times}

{_cell_times(eval_dir)}

## Success per task (%; OL open loop, T truncation, T+OGG truncation + OGG)

{_per_task_table(per_task)}

Every metric per task: `per_task.csv`.
"""
    if disturbed:
        kinds = sorted({r["disturbance"] for r in disturbed})
        dtasks = sorted({e["task"] for e in episodes if e.get("disturbance")})
        sections = "\n\n".join(f"### {kind}\n\n{markdown_table([r for r in disturbed if r['disturbance'] == kind])}\n\n"
                                f"Disturbed episodes (the phase was reached and the jump made): "
                                f"{_disturbed_share(disturbed, kind)}" for kind in kinds)
        text += f"""
## Disturbance suite

Tasks: {', '.join(dtasks)}; the same paired seeds as the sweep. Each episode is disturbed once, when its
own execution reaches the phase (`object-at-grasp`: the object jumps when the gripper is about to grasp
it; `goal-after-grasp`: the goal jumps once the object is held or pushed; `vla_corrector.experiments.metaworld.disturb`).

{sections}

![disturbance suite](disturbances.png)

### Upper bound: the oracle trigger

{oracle_section(episodes, paired) or 'Not run (the sweep\'s `--oracle` is off).'}

{limits_section(paired, detection)}
"""
    (out / "results.md").write_text(text)
    return {"rows": len(rows), "episodes": len(episodes), "tasks": tasks}


def run_report(workdir: str | Path, cfg: Any, *, workers: int = 2, ray_address: str | None = None,
               progress: bool = True, force: bool = False, docs: str | Path | None = None,
               command: str = "vlac metaworld report") -> StageResult:
    """The cached ``report`` stage (runs ``eval`` and everything before it first); with ``docs``, the
    results are also copied there (``docs/results.md`` and its plots)."""
    from vla_corrector.experiments.metaworld.collect import run_collect
    from vla_corrector.experiments.metaworld.fit import run_fit
    from vla_corrector.experiments.metaworld.pipeline import run_eval, run_extract, run_train_corrector, run_train_policy

    workdir = Path(workdir)
    evaluated = run_eval(workdir, cfg, workers=workers, ray_address=ray_address, progress=progress)
    # The runs this report reads (cached: lookups), not the stages' latest runs, which may be another
    # configuration's in a shared work directory.
    runs = {"collect": run_collect(workdir, cfg.collect, progress=progress),
            "train-policy": run_train_policy(workdir, cfg, progress=progress),
            "extract": run_extract(workdir, cfg, progress=progress),
            "train-corrector": run_train_corrector(workdir, cfg, progress=progress), "eval": evaluated}
    if cfg.corrector.rollouts:
        from vla_corrector.experiments.metaworld.rollouts import run_rollouts

        runs["rollouts"] = run_rollouts(workdir, cfg, progress=progress)
    runs["fit"] = run_fit(workdir, cfg, workers=workers, ray_address=ray_address, progress=progress)
    fit = json.loads((runs["fit"].path / "fit.json").read_text())
    history = runs["train-policy"].path / "history.json"
    policy_loss = [float(v) for v in json.loads(history.read_text())["loss"]] if history.is_file() else None
    stage_times = {stage: {"wall_time_s": run.done["wall_time_s"], "machine": run.done["machine"]}
                   for stage, run in runs.items()}
    tuned = tune_run(cfg.eval.preset)
    if tuned is not None:
        stage_times["tune"] = {"wall_time_s": tuned["wall_time_s"], "machine": tuned["machine"]}

    def work(out: Path) -> dict[str, Any]:
        return build_report(evaluated.path, out, stage_times, command, cfg.eval.eta_horizon, cfg.eval.episode_length,
                            policy_loss, fit, cfg.collect.state)

    # version 2: the diagnosis section and the `fit` stage; 3: a tune run's preset described, its time listed;
    # 4: the policy's state layout named; 5: paired statistics, detection metrics, the oracle bound.
    result = run_stage(workdir, "report", {"command": command}, work, upstream={"eval": evaluated, "fit": runs["fit"]},
                       version="5", force=force)
    if docs is not None:
        target = Path(docs)
        copy_report(result.path, target)
        tuned = tune_run(cfg.eval.preset)
        if tuned is not None:
            _copy_tune_run(Path(cfg.eval.preset).parent, tuned, target / "tune")
    return result


def copy_report(run: Path, target: Path) -> None:
    """A report run's ``results.md``, plots, tables and JSON into ``target`` (``docs/...``), without the
    run's bookkeeping (``done.json``, ``cells.json``)."""
    target.mkdir(parents=True, exist_ok=True)
    for path in run.iterdir():
        if path.suffix in (".md", ".png", ".csv", ".json") and path.name not in ("done.json", "cells.json"):
            shutil.copy2(path, target / path.name)


def _copy_tune_run(run: Path, record: Mapping[str, Any], target: Path) -> None:
    """The ``tune`` run the preset came from into ``target`` (``docs/tune``): its preset, candidates,
    plot and data, and ``summary.json`` (its command, time, machine and summary); replaces what is there."""
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    for name in ("preset.json", "candidates.json", "tune.png", "tune_data.npz"):
        if (run / name).is_file():
            shutil.copy2(run / name, target / name)
    keep = {"command": " ".join(record.get("argv", [])), "finished": record.get("finished"),
            "machine": record.get("machine"), "wall_time_s": record.get("wall_time_s"),
            "summary": record.get("summary"), "key": record.get("key")}
    (target / "summary.json").write_text(json.dumps(keep, indent=1, sort_keys=True) + "\n")
