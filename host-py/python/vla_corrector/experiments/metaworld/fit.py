"""The ``fit`` stage: the trained policy, open loop, from initial states of its own demonstrations.

The sweep measures the policy on evaluation seeds it never saw. This stage asks the question before
that one: does the policy reproduce its training data? Each task's first ``episodes`` demonstration
seeds whose scripted expert succeeded (``collect``'s ``episodes.jsonl``, ``kept``) are run open loop at
the policy's chunk length, full-length episodes, with the policy noise of those seeds. A policy that
fails from its own demonstrations' initial states is under-fitted: no monitor turns its replans into
successes, and the fix is more training (or capacity), not a detector setting. ``report`` puts the
result beside the sweep's diagnosis.

Output: ``fit.json`` (per task: the seeds, successes and success steps) and a summary with the success
rate over all tasks.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from vla_corrector.experiments.metaworld.evaluate import EvalCell, raise_on_failures, run_cells
from vla_corrector.experiments.metaworld.stages import StageResult, run_stage

__all__ = ["FitParams", "demo_seeds", "run_fit"]


@dataclass(frozen=True)
class FitParams:
    """``fit``: ``episodes`` demonstration initial states per task (at most the task's kept demos)."""

    episodes: int = 5

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes: expected >= 1, got {self.episodes}")


def demo_seeds(collect_dir: Path, tasks: tuple[str, ...], n: int) -> dict[str, tuple[int, ...]]:
    """The first ``n`` seeds per task whose expert episode was kept (succeeded), from ``collect``'s
    ``episodes.jsonl``; ``ValueError`` when a task has none."""
    kept: dict[str, list[int]] = {task: [] for task in tasks}
    for line in (collect_dir / "episodes.jsonl").read_text().splitlines():
        if line.strip():
            record = json.loads(line)
            if record.get("kept") and record["task"] in kept:
                kept[record["task"]].append(int(record["seed"]))
    missing = [task for task, seeds in kept.items() if not seeds]
    if missing:
        raise ValueError(f"{collect_dir}: no kept demonstration for {', '.join(missing)}")
    return {task: tuple(seeds[:n]) for task, seeds in kept.items()}


def run_fit(workdir: str | Path, cfg: Any, params: FitParams = FitParams(), *, workers: int = 2,
            ray_address: str | None = None, progress: bool = True, force: bool = False) -> StageResult:
    """The cached ``fit`` stage (after ``train-policy``): ``fit.json``."""
    from vla_corrector.experiments.metaworld.collect import run_collect
    from vla_corrector.experiments.metaworld.pipeline import run_train_policy

    workdir = Path(workdir)
    collect = run_collect(workdir, cfg.collect, progress=progress)
    policy = run_train_policy(workdir, cfg, progress=progress)
    horizon = cfg.policy.chunk_size

    def work(out: Path) -> dict[str, Any]:
        seeds = demo_seeds(collect.path, cfg.collect.tasks, params.episodes)
        cells = [EvalCell(task=task, horizon=horizon, variant="open_loop", seeds=task_seeds,
                          policy_dir=str(policy.path), corrector_dir="", preset=None,
                          **cfg.cell_env())
                 for task, task_seeds in seeds.items()]
        began = time.perf_counter()
        results = run_cells(cells, workers=workers, ray_address=ray_address, progress=progress)
        raise_on_failures(results, "fit")
        per_task = {r.cell.task: {"seeds": [e["seed"] for e in r.episodes],
                                  "successes": sum(bool(e["success"]) for e in r.episodes),
                                  "success_steps": [e["success_step"] for e in r.episodes]} for r in results}
        (out / "fit.json").write_text(json.dumps({"horizon": horizon, "tasks": per_task}, indent=1) + "\n")
        episodes = sum(len(r.episodes) for r in results)
        successes = sum(bool(e["success"]) for r in results for e in r.episodes)
        return {"horizon": horizon, "episodes": episodes, "successes": successes,
                "success_rate": successes / episodes, "seconds": time.perf_counter() - began}

    inputs = asdict(params) | {"horizon": horizon, "episode_length": cfg.eval.episode_length}
    return run_stage(workdir, "fit", inputs, work, upstream={"collect": collect, "train-policy": policy}, force=force)
