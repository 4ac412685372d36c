"""Command line of the MetaWorld pipeline: ``python -m vla_corrector.experiments.metaworld STAGE``.

Stages so far: ``collect`` (scripted experts into a LeRobotDataset) and ``expert-check`` (expert
success per task, the measurement behind ``tasks.DEFAULT_TASKS``).  Each finished stage is cached in
``<workdir>/<stage>/<key>/``: rerunning it with the same inputs prints ``cached`` and does nothing.

To mount it as ``vlac metaworld STAGE`` (in ``vla_corrector/cli.py``)::

    from vla_corrector.experiments.metaworld.cli import add_cli
    add_cli(register)      # registers Command("metaworld", ...) with vlac's registry
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

from vla_corrector.experiments.metaworld.tasks import DEFAULT_TASKS, resolve_tasks

__all__ = ["add_arguments", "run", "main", "add_cli", "build_parser"]

_HELP = "MetaWorld reproduction pipeline (issue 8): cached stages"
_DESCRIPTION = __doc__.split("\n\n")[0] + "\n\n" + __doc__.split("\n\n")[1]


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workdir", required=True, help="pipeline work directory (stage outputs and caches)")
    p.add_argument(
        "--tasks",
        default="default",
        help="comma-separated task names (with or without -v3), split names (easy, medium, hard, "
        f"very_hard), 'default' ({len(DEFAULT_TASKS)} tasks: 2 per split) or 'all' [default]",
    )
    p.add_argument("--force", action="store_true", help="rerun even if a finished run is cached")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _collect_args(p: argparse.ArgumentParser) -> None:
    from vla_corrector.experiments.metaworld import collect as c

    _common(p)
    p.add_argument("--episodes", type=int, default=50, help="saved expert episodes per task [50]")
    p.add_argument("--image-size", type=int, default=64, help="corner2 frame size in pixels [64]")
    p.add_argument("--max-steps", type=int, default=300, help="longest recorded episode [300]")
    p.add_argument(
        "--tail-steps", type=int, default=50,
        help="steps recorded after the expert's first success (one chunk) [50]",
    )
    p.add_argument(
        "--seed-base", type=int, default=c.COLLECT_SEEDS.start,
        help=f"first demo seed; must stay in the collection range "
        f"[{c.COLLECT_SEEDS.start}, {c.COLLECT_SEEDS.stop}) (evaluation uses "
        f"[{c.EVAL_SEEDS.start}, {c.EVAL_SEEDS.stop}), tuning [{c.TUNE_SEEDS.start}, {c.TUNE_SEEDS.stop})) [0]",
    )
    p.add_argument("--keep-failures", action="store_true", help="also save episodes the expert failed")
    p.add_argument("--msaa", type=int, default=0, help="anti-aliasing samples (MuJoCo default 4; slow on llvmpipe) [0]")


def _expert_args(p: argparse.ArgumentParser) -> None:
    _common(p)
    p.add_argument("--episodes", type=int, default=10, help="seeds per task [10]")
    p.add_argument("--episode-length", type=int, default=300, help="steps per episode, no early stop [300]")
    p.add_argument("--seed-base", type=int, default=0, help="first seed (collection range) [0]")


def _bench_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="pick-place-v3", help="task to render [pick-place-v3]")
    p.add_argument("--image-size", type=int, default=64, help="frame size [64]")
    p.add_argument("--frames", type=int, default=100, help="frames per setting [100]")


def _run_bench(args: argparse.Namespace) -> int:
    from vla_corrector.experiments.metaworld.env import benchmark

    print(json.dumps(benchmark(resolve_tasks(args.task)[0], args.image_size, args.frames), indent=2))
    return 0


def _run_collect(args: argparse.Namespace) -> int:
    from vla_corrector.experiments.metaworld import collect as c

    cfg = c.CollectConfig(
        tasks=resolve_tasks(args.tasks),
        episodes=args.episodes,
        image_size=args.image_size,
        max_steps=args.max_steps,
        tail_steps=args.tail_steps,
        seed_base=args.seed_base,
        keep_failures=args.keep_failures,
        msaa_samples=args.msaa,
    )
    res = c.run_collect(args.workdir, cfg, force=args.force, progress=not args.no_progress)
    s = res.summary
    print(f"collect: {s['episodes']} episodes, {s['frames']} frames, {s['wall_time_s']} s "
          f"({s['frames_per_s']} frames/s) -> {res.path / 'dataset'}")
    print(f"{'task':32s} {'split':9s} {'expert':>9s} {'kept':>5s} {'frames':>7s} {'succ@':>6s} {'clip%':>6s}")
    for task, t in s["tasks"].items():
        ms = t["mean_success_step"]
        print(f"{task:32s} {t['split']:9s} {t.get('successes', t['kept']):>4d}/{t['attempts']:<4d} {t['kept']:>5d} "
              f"{t['frames']:>7d} {ms if ms is None else round(ms):>6} {100 * t['clipped_step_share']:>5.1f}")
    return 0


def _run_expert(args: argparse.Namespace) -> int:
    from vla_corrector.experiments.metaworld import collect as c

    res = c.run_expert_check(
        args.workdir, resolve_tasks(args.tasks), args.episodes, args.episode_length, args.seed_base,
        force=args.force, progress=not args.no_progress,
    )
    print(f"{'task':32s} {'split':9s} {'success':>8s} {'median step':>12s}")
    for task, t in res.summary["tasks"].items():
        steps = sorted(x for x in t["success_steps"] if x is not None)
        med = steps[len(steps) // 2] if steps else None
        print(f"{task:32s} {t['split']:9s} {t.get('successes', t['kept']):>4d}/{t['episodes']:<3d} {med!s:>12s}")
    print(json.dumps({"physics_steps_per_s": res.summary["physics_steps_per_s"], "path": str(res.path)}))
    return 0


_STAGES: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]] = {
    "collect": ("scripted experts into a LeRobotDataset (corner2 PNG frames, agent_pos, actions, task text)",
                _collect_args, _run_collect),
    "expert-check": ("expert success per task over collection seeds (full-length, no rendering)",
                     _expert_args, _run_expert),
    "bench": ("ms per frame with / without shadows+reflections and MSAA, physics steps/s (not cached)",
              _bench_args, _run_bench),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the stage sub-commands to ``parser`` (``args.mw_stage`` names the chosen one)."""
    sub = parser.add_subparsers(title="stages", metavar="STAGE", dest="mw_stage")
    for name, (help_, add, _) in _STAGES.items():
        p = sub.add_parser(name, help=help_, description=help_)
        add(p)


def run(args: argparse.Namespace) -> int:
    """Run the stage chosen in ``args`` (parsed by a parser built with :func:`add_arguments`)."""
    stage = getattr(args, "mw_stage", None)
    if stage is None:
        print("metaworld: choose a stage: " + ", ".join(_STAGES) + " (--help for details)", file=sys.stderr)
        return 2
    try:
        return _STAGES[stage][2](args)
    except ValueError as exc:
        print(f"metaworld {stage}: error: {exc}", file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    """The stand-alone parser of ``python -m vla_corrector.experiments.metaworld``."""
    parser = argparse.ArgumentParser(
        prog="python -m vla_corrector.experiments.metaworld",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(None if argv is None else list(argv))
    try:
        return run(args)
    except KeyboardInterrupt:
        print("metaworld: interrupted (the unfinished stage reruns next time)", file=sys.stderr)
        return 130


def add_cli(register: Callable[[Any], Any]) -> Any:
    """Register ``vlac metaworld`` with vlac's registry (``vla_corrector.cli.register``)."""
    from vla_corrector.cli import Command

    return register(Command(name="metaworld", help=_HELP, add_arguments=add_arguments, run=run,
                            description=_DESCRIPTION))
