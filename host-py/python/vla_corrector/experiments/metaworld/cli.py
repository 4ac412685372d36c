"""Command line of the MetaWorld pipeline: ``python -m vla_corrector.experiments.metaworld STAGE``.

Stages: ``collect`` (scripted experts into a LeRobotDataset), ``train-policy``, ``extract``,
``train-corrector``, ``eval``, ``report`` (each runs the ones before it, cached), plus ``expert-check``
(expert success per task, the measurement behind ``tasks.DEFAULT_TASKS``), ``bench``, ``fit`` (the
policy from its own demonstrations' initial states; ``report`` runs it too), ``tune`` (a
detector preset from the tuning seeds), ``ship`` (a run's models into the package) and ``demo`` (the
shipped models against open loop on one task).  Each finished stage is cached in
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
from pathlib import Path
from typing import Any

from vla_corrector.experiments.metaworld.tasks import DEFAULT_TASKS, resolve_tasks

__all__ = ["add_arguments", "run", "main", "add_cli", "build_parser"]

_HELP = "MetaWorld reproduction pipeline: cached stages"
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
    from vla_corrector.experiments.metaworld.env import STATE_LAYOUTS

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
    p.add_argument("--state", choices=tuple(STATE_LAYOUTS), default="agent_pos",
                   help="observation.state: 'agent_pos' (LeRobot's hand xyz + gripper) or 'object_goal' (also the "
                   "main object's and the goal's xyz, which a 64-px frame barely shows); evaluation reads the "
                   "layout from the trained policy [agent_pos]")
    p.add_argument("--mesh-faces", type=int, default=None,
                   help="render every mesh with at most about this many faces (the physics keeps the full meshes; "
                   "1000: a 64 px frame in 10.8 ms instead of 23.1 on llvmpipe on an Intel Xeon 2.0 GHz; `vlac metaworld bench` "
                   "times it here); every later stage renders as the dataset was "
                   "[full meshes]")
    p.add_argument("--recovery-demos", type=float, default=0.0, metavar="SHARE",
                   help="share of each task's expert attempts with one disturbance of the suite (object moved at "
                   "the grasp, goal moved after it, the task's kinds in turn), so the policy sees the expert "
                   "recover; tasks without a disturbance get none [0]")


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

    res = c.run_collect(args.workdir, _collect_config(args), force=args.force, progress=not args.no_progress)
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


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _names(text: str) -> tuple[str, ...]:
    from vla_corrector.experiments.metaworld.disturb import KINDS

    names = () if text.strip() == "none" else tuple(x.strip() for x in text.split(",") if x.strip())
    unknown = [n for n in names if n not in KINDS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown disturbance(s) {unknown}: expected 'none' or some of {KINDS}")
    return names


def _pipeline_args(p: argparse.ArgumentParser, *, eval_args: bool) -> None:
    """The options of every stage after ``collect``: the collection's (they name its run), the policy's,
    the corrector's and, for ``eval`` / ``report``, the sweep's. Defaults are the experiment's."""
    from vla_corrector.experiments.metaworld.pipeline import CorrectorParams, EvalParams, PolicyParams

    _collect_args(p)
    pp, cp, ep = PolicyParams(), CorrectorParams(), EvalParams()
    g = p.add_argument_group("policy (train-policy)")
    g.add_argument("--chunk-size", type=int, default=pp.chunk_size, help=f"policy chunk size C [{pp.chunk_size}]")
    g.add_argument("--denoise-steps", type=int, default=pp.num_steps, help=f"flow-matching steps N [{pp.num_steps}]")
    g.add_argument("--width", type=int, default=pp.text_width, help=f"tiny VLM width, the latents' D [{pp.text_width}]")
    g.add_argument("--patch-size", type=int, default=pp.patch_size,
                   help=f"vision patch size in pixels; (image size / patch)^2 image tokens, so a larger frame with a "
                   f"patch as much larger keeps the token count (96 px and 12, 128 px and 16) [{pp.patch_size}]")
    g.add_argument("--policy-steps", type=int, default=pp.steps, help=f"optimizer steps [{pp.steps}]")
    g.add_argument("--policy-batch", type=int, default=pp.batch_size, help=f"batch size [{pp.batch_size}]")
    g.add_argument("--policy-lr", type=float, default=pp.lr, help=f"peak learning rate [{pp.lr}]")
    g.add_argument("--train-vlm", action="store_true",
                   help="train the tiny VLM (vision tower, connector, text layers) with the action expert; "
                   "without it only the expert learns, on the random VLM's features (SmolVLA's default)")
    g.add_argument("--scene-head", type=float, default=pp.scene_weight, metavar="WEIGHT",
                   help="train an auxiliary linear head that reads the object's and the goal's xyz from the image "
                   "tokens, with this weight on its loss, so the latents the monitor watches show the scene "
                   "(needs --train-vlm and --state object_goal; 0: none) [0]")
    g = p.add_argument_group("corrector (train-corrector)")
    g.add_argument("--k", type=int, default=cp.k, help=f"prediction interval k [{cp.k}]")
    g.add_argument("--corrector-widths", type=_ints, default=cp.widths,
                   help=f"block widths [{','.join(map(str, cp.widths))}]")
    g.add_argument("--corrector-epochs", type=int, default=cp.epochs, help=f"epochs [{cp.epochs}]")
    g.add_argument("--corrector-rollouts", type=int, default=cp.rollouts,
                   help="the policy's own open-loop episodes per task (rollout seeds) added to the demonstrations "
                   f"as training data (the rollouts stage; 0: none) [{cp.rollouts}]")
    if eval_args:
        g = p.add_argument_group("sweep (eval)")
        g.add_argument("--horizons", type=_ints, default=ep.horizons,
                       help=f"action horizons H [{','.join(map(str, ep.horizons))}]")
        g.add_argument("--eval-episodes", type=int, default=ep.episodes,
                       help=f"paired episodes per task, horizon and variant [{ep.episodes}]")
        g.add_argument("--block", type=int, default=ep.block, help=f"episodes per cell (a unit of work) [{ep.block}]")
        g.add_argument("--etas", type=_floats, default=ep.etas,
                       help=f"OGG strengths; the first at every horizon, all at --eta-horizon [{ep.etas}]")
        g.add_argument("--eta-horizon", type=int, default=ep.eta_horizon, help=f"the eta sweep's horizon [{ep.eta_horizon}]")
        g.add_argument("--preset", default=ep.preset,
                       help=f"detector preset: paper, reference_eval or a JSON file of DetectorConfig keywords [{ep.preset}]")
        g.add_argument("--episode-length", type=int, default=ep.episode_length, help=f"eval steps per episode [{ep.episode_length}]")
        g.add_argument("--disturbances", type=_names, default=ep.disturbances,
                       help=f"the disturbance suite's disturbances, or 'none' [{','.join(ep.disturbances)}]")
        g.add_argument("--disturbance-tasks", default=",".join(ep.disturbance_tasks),
                       help=f"the disturbance suite's tasks (those of --tasks among them run) [{','.join(ep.disturbance_tasks)}]")
        g.add_argument("--disturbance-horizons", type=_ints, default=ep.disturbance_horizons,
                       help=f"the disturbance suite's horizons [{','.join(map(str, ep.disturbance_horizons))}]")
        g.add_argument("--seed-offset", type=_count0, default=ep.seed_offset,
                       help="first evaluation seed: EVAL_SEEDS.start + this (another block of held-out seeds) "
                       f"[{ep.seed_offset}]")
        g.add_argument("--oracle", action="store_true",
                       help="also run the oracle-trigger variants (an Interrupt exactly at the disturbance, detector "
                       "muted; plain and guided) on the disturbance suite's cells")
        _episode_args(g, ep.full_length, ep.shift, ep.near, ep.moved)
        _worker_args(g)
    if eval_args:
        p.add_argument("--docs", default=None, help="also copy results.md and the plots into this folder (e.g. docs)")
    p.add_argument("--smoke", action="store_true",
                   help="the CI smoke pipeline (one task, tiny sizes; overrides the sizes above)")


def _count0(text: str) -> int:
    """An integer >= 0 (argparse type)."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def _count1(text: str) -> int:
    """An integer >= 1 (argparse type)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _metres(text: str) -> float:
    """A finite distance > 0 in metres (argparse type)."""
    value = float(text)
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a distance > 0 in metres, got {text}")
    return value


def _episode_args(g: Any, full_length: bool, shift: float, near: float, moved: float) -> None:
    """How episodes end and the disturbance suite's magnitude and phase thresholds."""
    g.add_argument("--full-length", action="store_true", default=full_length,
                   help="run every episode its full length (default: it ends at the success, as MetaWorld and the "
                   "paper count)")
    g.add_argument("--jump-min", type=_metres, default=shift,
                   help=f"the disturbances' least jump of the object or goal in the table plane, metres [{shift}]")
    g.add_argument("--phase-near", type=_metres, default=near,
                   help=f"finger-centre to object distance of the disturbances' phases ('about to grasp', "
                   f"'holding'), metres [{near}]")
    g.add_argument("--phase-moved", type=_metres, default=moved,
                   help=f"object displacement that counts as 'has it' for goal-after-grasp, metres [{moved}]")


def _worker_args(g: Any) -> None:
    g.add_argument("--workers", type=_count1, default=2, help="local worker processes [2]")
    g.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="run the cells on the Ray cluster at ADDRESS ('local': start one here; a cluster: "
                   "`ray start --head` prints its address)")


def _collect_config(args: argparse.Namespace) -> Any:
    """The ``CollectConfig`` of the options :func:`_collect_args` adds (every stage has them)."""
    from vla_corrector.experiments.metaworld import collect as c

    return c.CollectConfig(tasks=resolve_tasks(args.tasks), episodes=args.episodes, image_size=args.image_size,
                           max_steps=args.max_steps, tail_steps=args.tail_steps, seed_base=args.seed_base,
                           keep_failures=args.keep_failures, msaa_samples=args.msaa, state=args.state,
                           mesh_faces=args.mesh_faces, recovery_share=args.recovery_demos)


def _pipeline_config(args: argparse.Namespace) -> Any:
    from dataclasses import replace

    from vla_corrector.experiments.metaworld.pipeline import (
        CorrectorParams,
        EvalParams,
        PipelineConfig,
        PolicyParams,
        smoke_config,
        with_tasks,
    )

    if args.smoke:
        cfg = smoke_config()
        return with_tasks(cfg, resolve_tasks(args.tasks)) if args.tasks != "default" else cfg
    collect = _collect_config(args)
    policy = PolicyParams(chunk_size=args.chunk_size, num_steps=args.denoise_steps, vision_width=args.width,
                          text_width=args.width, patch_size=args.patch_size, steps=args.policy_steps,
                          batch_size=args.policy_batch, lr=args.policy_lr, train_vlm=args.train_vlm,
                          scene_weight=args.scene_head)
    corrector = CorrectorParams(k=args.k, widths=tuple(args.corrector_widths), epochs=args.corrector_epochs,
                                rollouts=args.corrector_rollouts)
    cfg = PipelineConfig(collect=collect, policy=policy, corrector=corrector)
    if hasattr(args, "horizons"):
        cfg = replace(cfg, eval=EvalParams(horizons=tuple(args.horizons), episodes=args.eval_episodes, block=args.block,
                                           etas=tuple(args.etas), eta_horizon=args.eta_horizon, preset=args.preset,
                                           episode_length=args.episode_length,
                                           disturbances=tuple(args.disturbances),
                                           disturbance_horizons=tuple(args.disturbance_horizons),
                                           disturbance_tasks=resolve_tasks(args.disturbance_tasks),
                                           seed_offset=args.seed_offset, oracle=args.oracle,
                                           full_length=args.full_length, shift=args.jump_min, near=args.phase_near,
                                           moved=args.phase_moved))
    return cfg


def _command_line() -> str:
    """This process's command line as a user would type it (for the report's provenance)."""
    prog = "python -m vla_corrector.experiments.metaworld" if sys.argv[0].endswith("__main__.py") else Path(sys.argv[0]).name
    return " ".join([prog, *sys.argv[1:]])


def _print_done(res: Any) -> None:
    print(f"{res.stage}: {'cached' if res.cached else 'done'} -> {res.path}")
    print(json.dumps(res.summary, indent=1, default=str))


def _run_pipeline_stage(name: str) -> Callable[[argparse.Namespace], int]:
    def run_it(args: argparse.Namespace) -> int:
        from vla_corrector.experiments.metaworld import pipeline as pl

        cfg = _pipeline_config(args)
        progress = not args.no_progress
        if name == "train-policy":
            res = pl.run_train_policy(args.workdir, cfg, progress=progress, force=args.force)
        elif name == "extract":
            res = pl.run_extract(args.workdir, cfg, progress=progress, force=args.force)
        elif name == "train-corrector":
            res = pl.run_train_corrector(args.workdir, cfg, progress=progress, force=args.force)
        elif name == "eval":
            res = pl.run_eval(args.workdir, cfg, workers=args.workers, ray_address=args.ray, progress=progress,
                              force=args.force)
        else:
            from vla_corrector.experiments.metaworld.report import run_report

            res = run_report(args.workdir, cfg, workers=args.workers, ray_address=args.ray, progress=progress,
                             force=args.force, docs=args.docs, command=_command_line())
        _print_done(res)
        return 0

    return run_it


def _tune_args(p: argparse.ArgumentParser) -> None:
    from vla_corrector.experiments.metaworld.tune import TuneParams

    _pipeline_args(p, eval_args=True)
    t = TuneParams()
    g = p.add_argument_group("tune")
    g.add_argument("--tune-horizon", type=int, default=t.horizon, help=f"horizon of the tuning episodes [{t.horizon}]")
    g.add_argument("--tune-episodes", type=int, default=t.episodes,
                   help=f"undisturbed tuning episodes per task [{t.episodes}]")
    g.add_argument("--tune-disturbed-episodes", type=int, default=t.disturbed_episodes,
                   help=f"disturbed tuning episodes per task and disturbance it has [{t.disturbed_episodes}]")
    g.add_argument("--tune-budget", type=float, default=t.budget,
                   help=f"Interrupts per 300 undisturbed steps the tuned detector may give [{t.budget}]")
    g.add_argument("--tune-within", type=int, default=t.within, metavar="STEPS",
                   help=f"an Interrupt at most this many steps after a jump detects it (what the choice maximizes) "
                   f"[{t.within}]")
    g.add_argument("--tune-motion", type=_floats, default=t.motion_quantiles, metavar="QUANTILES",
                   help="also tune a motion floor (no score where both |Z_t - Z_t-k| and |dZ_hat| are below it), "
                   "the candidates at these quantiles of the larger norm on undisturbed steps, and write "
                   "preset_motion.json beside preset.json [none]")


def _run_tune(args: argparse.Namespace) -> int:
    from vla_corrector.experiments.metaworld.tune import TuneParams, run_tune

    cfg = _pipeline_config(args)
    params = TuneParams(horizon=args.tune_horizon, episodes=args.tune_episodes,
                        disturbed_episodes=args.tune_disturbed_episodes, budget=args.tune_budget, base=cfg.eval.preset,
                        motion_quantiles=tuple(args.tune_motion), within=args.tune_within)
    res = run_tune(args.workdir, cfg, params, workers=args.workers, progress=not args.no_progress, force=args.force)
    _print_done(res)
    print(f"preset: {res.path / 'preset.json'}  (use it with --preset)")
    return 0


def _fit_args(p: argparse.ArgumentParser) -> None:
    from vla_corrector.experiments.metaworld.fit import FitParams

    _pipeline_args(p, eval_args=True)
    g = p.add_argument_group("fit")
    g.add_argument("--fit-episodes", type=int, default=FitParams().episodes,
                   help=f"demonstration initial states per task [{FitParams().episodes}]")


def _run_fit(args: argparse.Namespace) -> int:
    from vla_corrector.experiments.metaworld.fit import FitParams, run_fit

    res = run_fit(args.workdir, _pipeline_config(args), FitParams(episodes=args.fit_episodes), workers=args.workers,
                  ray_address=args.ray, progress=not args.no_progress, force=args.force)
    _print_done(res)
    return 0


def _task_name(text: str) -> str:
    """One MetaWorld task name (argparse type): ``push`` or ``push-v3``."""
    try:
        tasks = resolve_tasks(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from e
    if len(tasks) != 1:
        raise argparse.ArgumentTypeError(f"expected one task, got {text!r} ({len(tasks)} tasks)")
    return tasks[0]


def _demo_args(p: argparse.ArgumentParser) -> None:
    from vla_corrector.experiments.metaworld.demo import DEMO_EPISODES

    p.add_argument("--task", type=_task_name, default=None, help="task (default: the shipped models' task)")
    p.add_argument("--episodes", type=_count1, default=DEMO_EPISODES,
                   help=f"paired episodes per variant (held-out seeds) [{DEMO_EPISODES}]")
    p.add_argument("--horizon", type=_count1, default=None,
                   help="action horizon H, at most the shipped policy's chunk size (default: the shipped one)")
    p.add_argument("--seed-offset", type=_count0, default=0,
                   help="first seed: HELDOUT_SEEDS.start + this (another block of held-out seeds) [0]")
    p.add_argument("--workers", type=_count1, default=2, help="local worker processes [2]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (also off when not on a terminal)")


def _run_demo(args: argparse.Namespace) -> int:
    from vla_corrector.experiments.metaworld.demo import main_demo

    return main_demo(args.task, args.episodes, args.horizon, args.workers, _progress(args), args.seed_offset)


def _progress(args: argparse.Namespace) -> bool:
    """Progress bars only on a terminal, and not with ``--no-progress``."""
    return not args.no_progress and sys.stderr.isatty()


def _heldout_args(p: argparse.ArgumentParser) -> None:
    from vla_corrector.experiments.metaworld.heldout import HeldoutParams

    h = HeldoutParams()
    p.add_argument("--workdir", required=True, help="work directory (finished cells are kept and reused)")
    p.add_argument("--tasks", default=",".join(t.removesuffix("-v3") for t in h.tasks),
                   help=f"comma-separated tasks [{','.join(h.tasks)}]")
    p.add_argument("--horizons", type=_ints, default=h.horizons, help=f"action horizons H [{','.join(map(str, h.horizons))}]")
    p.add_argument("--episodes", type=_count1, default=h.episodes,
                   help=f"paired episodes per task, horizon, disturbance and variant [{h.episodes}]")
    p.add_argument("--seed-offset", type=_count0, default=h.seed_offset,
                   help=f"first seed: HELDOUT_SEEDS.start + this [{h.seed_offset}]")
    p.add_argument("--disturbances", type=_names, default=h.disturbances,
                   help=f"the suite's disturbances, or 'none' [{','.join(h.disturbances)}]")
    p.add_argument("--no-oracle", action="store_true", help="leave out the oracle-trigger variants")
    p.add_argument("--variants", type=lambda t: tuple(x.strip() for x in t.split(",") if x.strip()),
                   default=h.variants,
                   help=f"the ablation's variants; the motion-floor and oracle-trigger ones follow them (their "
                   f"OGG variants only with truncation_ogg) [{','.join(h.variants)}]")
    p.add_argument("--no-oracle-latent", action="store_true",
                   help="leave out the oracle-latent variant (the monitor on privileged state)")
    p.add_argument("--no-probe", action="store_true", help="leave out the latent probe (what Z carries)")
    p.add_argument("--no-motion", action="store_true",
                   help="leave out the motion-floor variants (run where the models have preset_motion.json)")
    p.add_argument("--etas", type=_floats, default=h.etas,
                   help="OGG strengths besides the models' own, for truncation + OGG on the disturbed cells "
                   "(the eta sweep) [none]")
    p.add_argument("--models", default=None,
                   help="a folder of models as `ship --to` writes it (policy/, corrector/, preset, provenance.json) "
                   "[the shipped ones]")
    p.add_argument("--block", type=_count1, default=h.block, help=f"episodes per cell (a unit of work) [{h.block}]")
    p.add_argument("--episode-length", type=_count1, default=h.episode_length,
                   help=f"the most steps of an episode [{h.episode_length}]")
    _episode_args(p, h.full_length, h.shift, h.near, h.moved)
    _worker_args(p)
    p.add_argument("--docs", default=None, help="also copy results.md, the tables and plots into this folder")
    p.add_argument("--smoke", action="store_true", help="the CI smoke run (one task, 2 pairs, 60-step episodes)")
    p.add_argument("--force", action="store_true", help="rerun even if a finished run is cached")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (also off when not on a terminal)")


def _run_heldout(args: argparse.Namespace) -> int:
    from vla_corrector.experiments.metaworld.demo import Shipped
    from vla_corrector.experiments.metaworld.heldout import SMOKE, HeldoutParams, run_heldout

    params = SMOKE if args.smoke else HeldoutParams(
        tasks=resolve_tasks(args.tasks), horizons=tuple(args.horizons), episodes=args.episodes,
        seed_offset=args.seed_offset, disturbances=tuple(args.disturbances), oracle=not args.no_oracle,
        oracle_latent=not args.no_oracle_latent, probe=None if args.no_probe else HeldoutParams().probe, motion=not args.no_motion,
        etas=tuple(args.etas), variants=tuple(args.variants),
        block=args.block, episode_length=args.episode_length, full_length=args.full_length, shift=args.jump_min,
        near=args.phase_near, moved=args.phase_moved)
    models = None if args.models is None else Shipped.load(Path(args.models))
    res = run_heldout(args.workdir, params, workers=args.workers, ray_address=args.ray, progress=_progress(args),
                      force=args.force, docs=args.docs, command=_command_line(), models=models)
    print(f"heldout: {'cached' if res.cached else 'done'} -> {res.path / 'results.md'}")
    return 0


def _compare_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("reports", nargs="+", help="held-out report folders (what `heldout --docs DIR` writes)")
    p.add_argument("--names", type=lambda t: tuple(x.strip() for x in t.split(",")), default=None,
                   help="comma-separated candidate names, one per folder [the folder names]")
    p.add_argument("--out", default=None, help="also write the tables to this markdown file")


def _run_compare(args: argparse.Namespace) -> int:
    from vla_corrector.experiments.metaworld.compare import run_compare

    folders = [Path(f) for f in args.reports]
    names = args.names or tuple(f.name for f in folders)
    print(run_compare(folders, names, None if args.out is None else Path(args.out), _command_line()), end="")
    return 0


def _frontier_args(p: argparse.ArgumentParser) -> None:
    from vla_corrector.experiments.metaworld.frontier import BUDGETS

    p.add_argument("--tune", required=True, help="a finished tune stage's folder (<workdir>/tune/<key>)")
    p.add_argument("--within", type=_count1, default=10,
                   help="steps after a jump within which an Interrupt detects it [10]")
    p.add_argument("--budgets", type=_floats, default=BUDGETS,
                   help=f"alarm budgets, Interrupts per 300 undisturbed steps [{','.join(map(str, BUDGETS))}]")
    p.add_argument("--out", default=None, help="also write frontier.json and frontier.md into this folder")
    p.add_argument("--smoke", action="store_true", help="the CI smoke grid (2 candidates per motion floor)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (also off when not on a terminal)")


def _run_frontier(args: argparse.Namespace) -> int:
    from vla_corrector.experiments.metaworld.frontier import SMOKE, frontier_table, run_frontier

    result = run_frontier(Path(args.tune), within=args.within, budgets=tuple(args.budgets),
                          g=SMOKE if args.smoke else None, progress=_progress(args))
    table = frontier_table(result)
    print(table, end="")
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "frontier.json").write_text(json.dumps(result | {"command": _command_line()}, indent=1) + "\n")
        (out / "frontier.md").write_text(f"Produced by `{_command_line()}`.\n\n" + table)
    return 0


def _ship_args(p: argparse.ArgumentParser) -> None:
    _pipeline_args(p, eval_args=True)
    p.add_argument("--demo-task", required=True, help="the demo's default task")
    p.add_argument("--demo-horizon", type=int, required=True, help="the demo's default horizon")
    p.add_argument("--to", default=None, help="target folder [the package's shipped/]")


def _run_ship(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from vla_corrector.experiments.metaworld import demo
    from vla_corrector.experiments.metaworld import pipeline as pl

    cfg = _pipeline_config(args)
    policy = pl.run_train_policy(args.workdir, cfg, progress=not args.no_progress)
    corrector = pl.run_train_corrector(args.workdir, cfg, progress=not args.no_progress)
    provenance = {"task": resolve_tasks(args.demo_task)[0], "horizon": args.demo_horizon, "eta": cfg.eval.etas[0],
                  "image_size": cfg.collect.image_size, "episode_length": cfg.eval.episode_length,
                  "mesh_faces": cfg.collect.mesh_faces, "run": {"train-policy": policy.key, "train-corrector": corrector.key},
                  "summary": {"train-policy": policy.summary, "train-corrector": corrector.summary},
                  "config": asdict(cfg), "command": _command_line()}
    root = demo.ship(policy.path, corrector.path, provenance, cfg.eval.preset,
                     Path(args.to) if args.to else demo.SHIPPED)
    print(f"ship: {root}")
    return 0


_STAGES: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]] = {
    "collect": ("scripted experts into a LeRobotDataset (corner2 PNG frames, the state, actions, task text)",
                _collect_args, _run_collect),
    "expert-check": ("expert success per task over collection seeds (full-length, no rendering)",
                     _expert_args, _run_expert),
    "bench": ("ms per frame with / without shadows+reflections and MSAA and at three mesh details, interleaved; "
              "physics steps/s (not cached)",
              _bench_args, _run_bench),
    "train-policy": ("a tiny SmolVLA (chunk 50) trained from scratch on the demos (runs collect first)",
                     lambda p: _pipeline_args(p, eval_args=False), _run_pipeline_stage("train-policy")),
    "extract": ("demo frames through the frozen policy's vision path: latent episodes for the corrector",
                lambda p: _pipeline_args(p, eval_args=False), _run_pipeline_stage("extract")),
    "train-corrector": ("the corrector M(Z_t, a_t) -> Z_{t+k} - Z_t on the extracted latents",
                        lambda p: _pipeline_args(p, eval_args=False), _run_pipeline_stage("train-corrector")),
    "eval": ("the sweep: open loop / truncation / truncation + OGG per task and horizon, paired seeds",
             lambda p: _pipeline_args(p, eval_args=True), _run_pipeline_stage("eval")),
    "report": ("tables, plots and docs/results.md from the sweep (runs everything before it)",
               lambda p: _pipeline_args(p, eval_args=True), _run_pipeline_stage("report")),
    "fit": ("the trained policy, open loop, from its own demonstrations' initial states: under-fitted or not",
            _fit_args, _run_fit),
    "tune": ("a detector preset for this setting: the options that detect the most disturbances within an "
             "alarm budget, on tuning-seed episodes",
             _tune_args, _run_tune),
    "demo": ("VLA-Corrector vs open loop on one task with the shipped policy and corrector, paired episodes on "
             "held-out seeds (prints the table and the paired statistics)", _demo_args, _run_demo),
    "heldout": ("the report of the shipped models (or --models DIR) on held-out seeds: paired statistics, detection metrics and the "
                "oracle-trigger bound, per task and disturbance (docs/heldout)", _heldout_args, _run_heldout),
    "ship": ("copy a pipeline run's policy and corrector into the package as the demo's defaults",
             _ship_args, _run_ship),
    "frontier": ("the most disturbances any detector of a wide grid catches within N steps per alarm budget, "
                 "replayed on a finished tune stage's streams (in sample: an optimistic bound)",
                 _frontier_args, _run_frontier),
    "compare": ("held-out reports of several model candidates side by side: probe, paired outcomes, oracle "
                "bound, efficiency and detection", _compare_args, _run_compare),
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
    except (ValueError, FileNotFoundError) as exc:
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
