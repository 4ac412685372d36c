"""``vlac metaworld compare``: several held-out reports side by side, one row per model candidate.

Each report folder is what ``vlac metaworld heldout --docs DIR`` writes (``summary.json``, and
``probe.json`` where the probe ran). The table gives, per candidate and against the bar of the
detection issue (held-out seeds, H as run, paired with open loop):

- what its latents carry (the probe: ``R^2`` of the object and the goal from ``Z``, and a 10 cm goal /
  object jump's change of ``Z`` as a share of a normal step's);
- undisturbed: open-loop success, truncation's paired difference with its 95 % interval, and its
  efficiency gain (calls to the success);
- per disturbance: open-loop success, each monitored variant's, the oracle latent's (the same detector
  on privileged state) and the oracle trigger's paired difference (points, 95 % interval, wins / losses);
- detection: disturbed episodes detected within 10 steps and false alarms per undisturbed episode, for
  each monitored variant that ran and the oracle latent (how close the latents' detection comes to the
  privileged state's).

Every number is read from the reports; nothing is recomputed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from vla_corrector.experiments.metaworld.detection import MONITORED as DETECTED
from vla_corrector.experiments.metaworld.evaluate import ORACLE_LATENT

__all__ = ["load_report", "compare_markdown", "run_compare"]

#: The monitored variants whose own detector runs on the policy's latents, in table order.
MONITORED = tuple(v for v in DETECTED if v != ORACLE_LATENT)


def load_report(folder: Path) -> dict[str, Any]:
    """``summary.json`` (and ``probe.json``) of a held-out report folder; ``FileNotFoundError`` when
    the folder is not one."""
    path = folder / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not a held-out report (vlac metaworld heldout --docs writes it)")
    out: dict[str, Any] = json.loads(path.read_text())
    probe = folder / "probe.json"
    out["probe"] = json.loads(probe.read_text()) if probe.is_file() else None
    models = folder / "provenance.json"
    out["models"] = json.loads(models.read_text()) if models.is_file() else {}
    return out


def _tasks(report: Mapping[str, Any]) -> list[str]:
    return sorted({p["task"] for p in report["paired"] if p["task"] != "all"})


def _pooled(report: Mapping[str, Any], disturbance: str | None, variant: str,
            task: str = "all") -> Mapping[str, Any] | None:
    """The paired row of ``variant`` (OGG at eta 1) under ``disturbance`` for ``task``; ``"all"`` is the
    pooled row, or the one task's where a report has a single task (it has no pooled row then)."""
    if task == "all" and len(_tasks(report)) == 1:
        task = _tasks(report)[0]
    return next((p for p in report["paired"] if p["task"] == task and p["disturbance"] == disturbance
                 and p["variant"] == variant and p["eta"] in (None, 1.0)), None)


def _ol(report: Mapping[str, Any], disturbance: str | None) -> float | None:
    row = next((r for r in report["rows"] if r["task"] == "all" and r["disturbance"] == disturbance
                and r["variant"] == "open_loop"), None)
    return None if row is None else 100 * row["success_rate"]


def _diff(p: Mapping[str, Any] | None) -> str:
    if p is None:
        return "-"
    return (f"{100 * p['diff']:+.1f} [{100 * p['diff_lo']:+.1f}, {100 * p['diff_hi']:+.1f}] "
            f"({p['wins']}/{p['losses']})")


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def _detection(report: Mapping[str, Any], variant: str) -> str:
    rows = [r for r in report["detection"]["rows"] if r["variant"] == variant]
    disturbed = [r for r in rows if r["disturbance"]]
    quiet = next((r for r in rows if not r["disturbance"]), None)
    if not rows:
        return "-"
    n = sum(r["disturbed"] for r in disturbed)
    fast = sum(r["within_fast"] for r in disturbed)
    share = f"{100 * fast / n:.0f} % ({fast}/{n})" if n else "-"
    fa = "-" if quiet is None else f"{quiet['false_alarms']:.2f}"
    return f"{share}, {fa} FA"


def compare_markdown(reports: Sequence[tuple[str, Mapping[str, Any]]]) -> str:
    """The comparison tables of ``(name, report)`` pairs (:func:`load_report`)."""
    kinds = sorted({p["disturbance"] for _, r in reports for p in r["paired"] if p["disturbance"]})
    lines = ["### What the latents carry (probe means over the tasks)", "",
             "| candidate | R^2 object | R^2 goal | R^2 goal at reset | goal jump / step | object jump / step |",
             "|---|---|---|---|---|---|"]
    for name, r in reports:
        m = (r["probe"] or {}).get("mean")
        if m is None:
            lines.append(f"| {name} | - | - | - | - | - |")
            continue
        step = m["dz_step"] or float("nan")
        lines.append(f"| {name} | {m['r2_object']:.3f} | {m['r2_goal']:.3f} | {m['r2_goal_at_reset']:.3f} | "
                     f"{m['dz_goal_jump'] / step:.2f} | "
                     f"{'-' if m.get('dz_object_jump') is None else format(m['dz_object_jump'] / step, '.2f')} |")
    lines += ["", "### The corrector (validation cosine, episodes held out of its training)", "",
              "| candidate | demonstrations | the policy's rollouts |", "|---|---|---|"]
    for name, r in reports:
        c = r["models"].get("summary", {}).get("train-corrector", {})
        demo, roll = c.get("val_demos_cos", c.get("best_val_cos")), c.get("val_rollouts_cos")
        rollouts = "-" if roll is None else f"{roll:.3f} ({c['val_rollouts_episodes']} episodes)"
        lines.append(f"| {name} | {'-' if demo is None else f'{demo:.3f}'} | {rollouts} |")
    lines += ["", "### Outcomes (success points, paired differences with open loop: 95 % interval, wins/losses)", "",
              "| candidate | condition | open loop % | truncation | truncation + OGG | motion floor | "
              "motion floor + OGG | oracle latent | oracle trigger |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports:
        for kind in (None, *kinds):
            trigger = _pooled(r, kind, "oracle_trigger") if kind else None
            cells = [_diff(_pooled(r, kind, v)) for v in (*MONITORED, ORACLE_LATENT)]
            lines.append(f"| {name} | {kind or 'undisturbed'} | {_pct(_ol(r, kind))} | {' | '.join(cells)} | "
                         f"{_diff(trigger) if kind else '-'} |")
    lines += ["", "### Per task under the disturbances (the bar: +15 points on at least two tasks)", "",
              "| candidate | condition | task | truncation | truncation + OGG | motion floor | motion floor + OGG | "
              "oracle latent | oracle trigger |", "|---|---|---|---|---|---|---|---|---|"]
    for name, r in reports:
        tasks = _tasks(r)
        for kind in kinds:
            for task in tasks:
                cells = [_diff(_pooled(r, kind, v, task)) for v in (*MONITORED, ORACLE_LATENT, "oracle_trigger")]
                if any(c != "-" for c in cells):
                    lines.append(f"| {name} | {kind} | {task} | {' | '.join(cells)} |")
    lines += ["", "### Efficiency gain undisturbed (calls to the success, 95 % interval) and detection "
              "(disturbed episodes detected within 10 steps; false alarms per undisturbed episode)", "",
              "| candidate | variant | efficiency gain | detection |", "|---|---|---|---|"]
    for name, r in reports:
        for v in (*MONITORED, ORACLE_LATENT):
            p = _pooled(r, None, v)
            if p is None:
                continue
            gain = f"{p['gain']:+.3f} [{p['gain_lo']:+.3f}, {p['gain_hi']:+.3f}]"
            lines.append(f"| {name} | {v} | {gain} | {_detection(r, v)} |")
    return "\n".join(lines) + "\n"


def run_compare(folders: Sequence[Path], names: Sequence[str], out: Path | None, command: str) -> str:
    """The comparison of the report ``folders`` (named ``names``), written to ``out`` when given."""
    if len(folders) != len(names):
        raise ValueError(f"names: expected one per report folder ({len(folders)}), got {len(names)}")
    reports = [(n, load_report(Path(f))) for n, f in zip(names, folders, strict=True)]
    text = (f"# Model candidates on held-out seeds\n\nProduced by `{command}` from the held-out reports "
            f"{', '.join(f'`{f}`' for f in folders)}; every number is read from them.\n\n"
            + compare_markdown(reports))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    return text
