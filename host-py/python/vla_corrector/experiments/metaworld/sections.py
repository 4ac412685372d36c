"""The report's evidence sections, shared by ``report`` (the pipeline's sweep) and ``report --shipped``
(the held-out evaluation of the shipped models): paired statistics against open loop
(:mod:`.paired`), detection metrics with their plots (:mod:`.detection`) and the oracle-trigger upper
bound. Each returns markdown; the plots are written next to it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vla_corrector.experiments.metaworld.detection import (
    FAST,
    MONITORED,
    detection_summary,
    detection_table,
    roc_curve,
)
from vla_corrector.experiments.metaworld.disturb import DETECTION_STEPS
from vla_corrector.experiments.metaworld.evaluate import ORACLE_VARIANTS
from vla_corrector.experiments.metaworld.paired import paired_rows, paired_table, variant_label

__all__ = ["paired_section", "detection_section", "oracle_section", "limits_section"]


def paired_section(episodes: Sequence[Mapping[str, Any]], rows: Sequence[Mapping[str, Any]] | None = None) -> str:
    """Every variant against open loop, pair by pair (:func:`~.paired.paired_rows`)."""
    rows = paired_rows(episodes) if rows is None else rows
    if not rows:
        return "No variant has open-loop twins here, so there is no paired comparison."
    return (paired_table(rows) + "\n\nA pair is one seed of one task, horizon and disturbance run by the variant and "
            "by open loop from the same initial state. *Wins* / *losses*: pairs only the variant / only open loop "
            "solves; *p*: the exact two-sided sign test of wins against losses; *diff*: the success difference in "
            "points with its 95 % paired-bootstrap interval (10,000 resamples of the pairs); the efficiency gain "
            "`(succ/calls) / (succ_OL/calls_OL) - 1` (calls to the success: episodes end there) with its interval "
            "over the same resamples.")


def _plot_detection(summary: Mapping[str, Any], out: Path) -> list[str]:
    """``roc.png`` and ``score_hist.png`` from the samples of :func:`~.detection.detection_summary`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = []
    samples = summary["samples"]
    if any(s["positives"] and s["negatives"] for s in samples.values()):
        fig = Figure(figsize=(4.6, 4.2))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        for variant, s in samples.items():
            if s["positives"] and s["negatives"]:
                fpr, tpr = roc_curve(s["positives"], s["negatives"])
                auc = summary["roc"][variant]["auroc"]
                ax.plot(fpr, tpr, label=f"{variant} (AUROC {auc:.2f})")
        ax.plot([0, 1], [0, 1], color="0.6", lw=0.8, linestyle="--")
        ax.set_xlabel("undisturbed steps over the threshold (FPR)")
        ax.set_ylabel(f"steps <= {DETECTION_STEPS} after a jump over it (TPR)")
        ax.set_title("ROC of the smoothed score e_t")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "roc.png", dpi=110)
        names.append("roc.png")
    s = samples.get("truncation") or next(iter(samples.values()), None)
    if s is not None and (s["raw_success"] or s["raw_failure"]):
        fig = Figure(figsize=(5.2, 3.6))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        bins = [0.05 * i for i in range(41)]
        for key, label, color in (("raw_success", "successful", "tab:green"), ("raw_failure", "failed", "tab:red")):
            if s[key]:
                ax.hist(s[key], bins=bins, density=True, alpha=0.5, color=color, label=f"{label} ({len(s[key])} steps)")
        ax.set_xlabel("E_t = 1 - cos(dZ_hat, dZ), steps before the success")
        ax.set_ylabel("density")
        ax.set_title("E_t in undisturbed episodes")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "score_hist.png", dpi=110)
        names.append("score_hist.png")
    return names


def detection_section(episodes: Sequence[Mapping[str, Any]], traces: Mapping[str, Any], out: Path,
                      summary: Mapping[str, Any] | None = None) -> str:
    """Detection metrics (:func:`~.detection.detection_summary`) as tables and plots."""
    summary = detection_summary(episodes, traces) if summary is None else summary
    if not summary["rows"]:
        return "No monitored episodes (truncation or truncation + OGG) here."
    plots = _plot_detection(summary, out)
    images = " ".join(f"![{name[:-4]}]({name})" for name in plots)
    return (detection_table(summary) + f"\n\nDetected: an Interrupt at most {FAST} (or {DETECTION_STEPS}) steps after "
            "the step the jump came before; the delay is that of the first Interrupt at or after it. A false alarm is "
            "an Interrupt in an undisturbed episode before its success. The AUROC treats the smoothed score `e_t` as "
            f"a detector: positives are the steps up to {DETECTION_STEPS} after a jump, negatives every undisturbed "
            "step before the success (0.5: no better than chance). *Near the object* / *near the goal*: the share of "
            "Interrupts with the fingers (the object) within 5 cm of the object (the goal).\n\n" + images)


def oracle_section(episodes: Sequence[Mapping[str, Any]], rows: Sequence[Mapping[str, Any]]) -> str:
    """The oracle-trigger bound: per disturbed (task, horizon, disturbance), open loop undisturbed and
    disturbed, the detector's variants and the oracle's, and the share of the open-loop loss won back."""
    oracle = [r for r in rows if r["variant"] in ORACLE_VARIANTS and r["disturbance"]]
    if not oracle:
        return ""
    plain = {(e["task"], e["horizon"], e["seed"]): bool(e["success"]) for e in episodes
             if e["variant"] == "open_loop" and not e.get("disturbance")}
    lines = ["| task | H | disturbance | OL undisturbed % | OL disturbed % | loss, points | variant | success % | "
             "wins / losses | won back [95 % CI] |", "|" + "---|" * 10]
    for r in rows:
        if not r["disturbance"] or r["variant"] not in (*MONITORED, *ORACLE_VARIANTS) or r["task"] == "all":
            continue
        seeds = [e["seed"] for e in episodes if e["task"] == r["task"] and e["horizon"] == r["horizon"]
                 and e.get("disturbance") == r["disturbance"] and e["variant"] == "open_loop"]
        undisturbed = [plain[(r["task"], r["horizon"], s)] for s in seeds if (r["task"], r["horizon"], s) in plain]
        base = 100 * np.mean(undisturbed) if undisturbed else None
        loss = None if base is None else base - 100 * r["baseline"]
        if loss is not None and loss > 0:
            back = (f"{100 * r['diff'] / loss * 100:.0f} % [{100 * r['diff_lo'] / loss * 100:.0f}, "
                    f"{100 * r['diff_hi'] / loss * 100:.0f}]")
        else:
            back = "- (no loss)"
        lines.append(f"| {r['task'].removesuffix('-v3')} | {r['horizon']} | {r['disturbance']} | "
                     f"{'-' if base is None else f'{base:.1f}'} | {100 * r['baseline']:.1f} | "
                     f"{'-' if loss is None else f'{loss:.1f}'} | {variant_label(r)} | {100 * r['success']:.1f} | "
                     f"{r['wins']} / {r['losses']} | {back} |")
    return ("\n".join(lines) + "\n\nThe oracle variants mute the detector and interrupt exactly when the disturbance "
            "happens (the replan sees the first observation after the jump), so they bound what truncation can win "
            "with perfect detection. *Loss*: what the disturbance costs open loop on the same seeds; *won back*: the "
            "paired success difference against disturbed open loop as a share of that loss (its interval from the "
            "paired bootstrap of the difference).")


def limits_section(rows: Sequence[Mapping[str, Any]], detection: Mapping[str, Any]) -> str:
    """Which of detection, the latents or the policy's recovery limits the gain, read from the numbers:
    the pooled oracle-trigger difference (does a perfect trigger help?), the detection rate and the
    AUROC (does the monitor see the jump?)."""
    pooled = [r for r in rows if r["task"] == "all" and r["disturbance"]] or [r for r in rows if r["disturbance"]]
    oracle = [r for r in pooled if r["variant"] == "oracle_trigger"]
    trunc = [r for r in pooled if r["variant"] == "truncation"]
    if not oracle:
        return ""
    out = []
    for o in oracle:
        t = next((x for x in trunc if x["disturbance"] == o["disturbance"] and x["horizon"] == o["horizon"]), None)
        det = next((x for x in detection["rows"] if x["disturbance"] == o["disturbance"]
                    and x["variant"] == "truncation"), None)
        rate = None if det is None or not det["disturbed"] else det["within"] / det["disturbed"]
        if o["diff_hi"] < 0:
            verdict = ("a perfect trigger loses: replanning at the jump hurts this policy, so its replan, not "
                       "detection, limits the gain here")
        elif o["diff_lo"] <= 0:
            verdict = (f"even a perfect trigger wins nothing the pairs can tell from zero (at most "
                       f"{100 * o['diff_hi']:+.1f} points): the policy's replan, not detection, limits the gain here")
        elif t is not None and t["diff_lo"] > 0:
            verdict = f"the detector's truncation already gains {100 * t['diff']:+.1f} points of it"
        else:
            verdict = ("a perfect trigger gains, the detector's truncation does not"
                       + ("" if t is None else f" ({100 * t['diff']:+.1f} points)") + ": detection limits the gain")
        out.append(f"- **{o['disturbance']}, H{o['horizon']}** ({o['pairs']} pairs): oracle trigger "
                   f"{100 * o['diff']:+.1f} points [{100 * o['diff_lo']:+.1f}, {100 * o['diff_hi']:+.1f}] over open "
                   f"loop ({o['wins']} won / {o['losses']} lost)"
                   + ("" if rate is None else f"; the detector catches {100 * rate:.0f} % of the jumps within "
                      f"{DETECTION_STEPS} steps") + f": {verdict}.")
    out.extend(_latent_lines(detection))
    return "\n".join(out)


def _latent_lines(detection: Mapping[str, Any]) -> list[str]:
    """The latents' share of the limit: the policy's latents against privileged state, through the same
    detector (AUROC of ``e_t`` and detections within ``DETECTION_STEPS``)."""
    def rate(variant: str) -> str:
        rows = [r for r in detection["rows"] if r["variant"] == variant and r["disturbance"]]
        n = sum(r["disturbed"] for r in rows)
        return "-" if not n else f"{100 * sum(r['within'] for r in rows) / n:.0f} %"

    def alarms(variant: str) -> str:
        rows = [r for r in detection["rows"] if r["variant"] == variant and not r["disturbance"]]
        return "-" if not rows or rows[0]["false_alarms"] is None else f"{rows[0]['false_alarms']:.2f}"

    image = detection["roc"].get("truncation", {})
    oracle = detection["roc"].get("oracle_latent", {})
    if image.get("auroc") is None:
        return []

    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    def seen(roc: Mapping[str, Any], variant: str) -> str:
        return (f"AUROC {f(roc['auroc'])} against undisturbed steps and {f(roc['local_auroc'])} against the "
                f"{DETECTION_STEPS} steps before the jump (median e_t {f(roc['median_before'])} before, "
                f"{f(roc['median_after'])} after, {f(roc['median_undisturbed'])} in undisturbed episodes); "
                f"{rate(variant)} of the jumps detected within {DETECTION_STEPS} steps, {alarms(variant)} false "
                "alarms per undisturbed episode")

    lines = [f"- **The latents.** On the policy's image tokens: {seen(image, 'truncation')}."]
    if oracle.get("auroc") is not None:
        lines.append(f"- **Privileged state** (the oracle latent, the same detector): {seen(oracle, 'oracle_latent')}.")
        lines.append("- **The score.** "
                     + ("A jump raises the score within its episode" if (image["local_auroc"] or 0) > 0.6 else
                        "A jump barely moves the score within its episode")
                     + (", more so on privileged state" if (oracle["local_auroc"] or 0) > (image["local_auroc"] or 0)
                        + 0.1 else "")
                     + ("; but undisturbed episodes score higher still (AUROC below 0.5): a failing episode stands "
                        "still for most of its steps, and the score is high whenever the arm is still, so no "
                        "threshold separates a jump from stillness. The score, not only the latents, limits "
                        "detection." if image["auroc"] < 0.5 else "."))
    return lines
