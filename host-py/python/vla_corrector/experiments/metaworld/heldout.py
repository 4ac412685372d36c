"""``vlac metaworld heldout``: the held-out evaluation of the shipped models (or of ``--models DIR``).

The shipped policy, corrector and detector preset (:mod:`.demo`) were chosen on the pipeline sweep's
evaluation seeds, so their honest numbers come from seeds nothing saw: :data:`~.collect.HELDOUT_SEEDS`
(from ``--seed-offset``). Per task and disturbance (undisturbed, ``object-at-grasp``,
``goal-after-grasp``) at each horizon: open loop, truncation, truncation + OGG and, on the disturbed
cells, the two oracle-trigger bounds; paired episodes ending at the success. ``results.md`` has the
outcome tables, the paired statistics, the detection metrics, the oracle bound, what limits the
gain (:mod:`.sections`) and what the latents carry (:mod:`.probe`), every number read from the run::

    vlac metaworld heldout --workdir /tmp/heldout --docs docs/heldout          # the full run
    vlac metaworld heldout --smoke --workdir /tmp/heldout-smoke                 # CI's smoke
    vlac metaworld heldout --models DIR --workdir /tmp/h2                      # models `ship --to DIR` wrote

Finished cells are kept in ``<workdir>/heldout-cells/``, so an interrupted run resumes.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from vla_corrector.experiments.metaworld.collect import HELDOUT_SEEDS
from vla_corrector.experiments.metaworld.disturb import KINDS, TASKS_OF
from vla_corrector.experiments.metaworld.probe import SMOKE as PROBE_SMOKE
from vla_corrector.experiments.metaworld.probe import ProbeParams
from vla_corrector.experiments.metaworld.evaluate import (
    ALL_VARIANTS,
    GUIDED_VARIANTS,
    MOTION_VARIANTS,
    ORACLE_LATENT,
    ORACLE_VARIANTS,
    VARIANTS,
    EvalCell,
    run_cached_cells,
)

__all__ = ["HeldoutParams", "SMOKE", "heldout_cells", "at_own_eta", "run_heldout"]

#: The tasks of the held-out run: the three whose objects the disturbance suite can move.
TASKS = ("push-wall-v3", "push-v3", "pick-place-v3")


@dataclass(frozen=True)
class HeldoutParams:
    """What the held-out run evaluates (every field is in its stage key).

    Attributes:
        tasks: MetaWorld tasks.
        horizons: action horizons ``H``.
        episodes: paired episodes per (task, horizon, disturbance, variant).
        seed_offset: the first seed is ``HELDOUT_SEEDS.start + seed_offset``.
        disturbances: the suite's kinds run on every task that has them (besides undisturbed).
        oracle: also run the oracle-trigger variants on the disturbed cells.
        oracle_latent: also run the oracle-latent variant (the monitor on privileged state, a corrector
            trained on it: :mod:`.oracle_latent`) on every cell; ``oracle_episodes`` expert episodes per
            task and ``oracle_epochs`` epochs train it.
        block: episodes per cell (a unit of work).
        episode_length: the most steps of an episode (it ends at the success unless ``full_length``).
        full_length: run every episode ``episode_length`` steps.
        shift, near, moved: the disturbances' least jump and phase thresholds, metres.
    """

    tasks: tuple[str, ...] = TASKS
    horizons: tuple[int, ...] = (50,)
    episodes: int = 30
    seed_offset: int = 0
    disturbances: tuple[str, ...] = KINDS
    oracle: bool = True
    oracle_latent: bool = True
    oracle_episodes: int = 40
    oracle_epochs: int = 40
    block: int = 5
    episode_length: int = 300
    full_length: bool = False
    shift: float = 0.05
    near: float = 0.05
    moved: float = 0.02
    variants: tuple[str, ...] = VARIANTS
    #: The latent probe (:mod:`.probe`) run on the models and given a section; ``None``: none.
    probe: ProbeParams | None = field(default_factory=ProbeParams)
    #: Also run the motion-floor variants (:data:`~.evaluate.MOTION_VARIANTS`) where the models have a
    #: preset with a motion floor (``preset_motion.json``).
    motion: bool = True
    #: OGG strengths besides the models' own for ``truncation_ogg`` on the disturbed cells (the eta
    #: sweep that says whether OGG adds over truncation at another strength); empty: none.
    etas: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.block < 1:
            raise ValueError(f"episodes / block: expected >= 1, got {self.episodes} / {self.block}")
        if any(not eta > 0 for eta in self.etas):
            raise ValueError(f"etas: expected OGG strengths > 0, got {self.etas}")
        if not self.variants or any(v not in VARIANTS for v in self.variants):
            raise ValueError(f"variants: expected some of {VARIANTS}, got {self.variants}")
        for kind in self.disturbances:
            if kind not in KINDS:
                raise ValueError(f"disturbances: expected kinds of {KINDS}, got {kind!r}")
        HELDOUT_SEEDS.seeds(self.episodes, self.seed_offset)  # ValueError when they leave the range


#: CI's smoke run: one task, 2 pairs, both disturbances with the oracle, short episodes.
SMOKE = HeldoutParams(tasks=("push-v3",), horizons=(50,), episodes=2, block=2, episode_length=60, oracle_episodes=4,
                      oracle_epochs=2, probe=PROBE_SMOKE)


def heldout_cells(models: Any, params: HeldoutParams, oracle_corrector: Path | None = None) -> list[EvalCell]:
    """The cells of ``params`` on the shipped ``models`` (:class:`~.demo.Shipped`); the oracle-latent
    ones (with ``params.oracle_latent``) need the ``oracle_corrector`` folder."""
    if params.oracle_latent and oracle_corrector is None:
        raise ValueError("oracle_corrector: the oracle-latent cells need the corrector trained on privileged state")
    prov = models.provenance
    seeds = HELDOUT_SEEDS.seeds(params.episodes, params.seed_offset)
    blocks = [tuple(seeds[i:i + params.block]) for i in range(0, len(seeds), params.block)]
    runs: list[tuple[str, int, str, str | None]] = []
    # The motion-floor and oracle-trigger variants mirror the monitored ones run: OGG's only with OGG.
    mirror = dict(zip(("truncation", "truncation_ogg"), MOTION_VARIANTS, strict=True))
    motion = (tuple(mirror[v] for v in params.variants if v in mirror)
              if params.motion and models.motion_preset is not None else ())
    guided = "truncation_ogg" in params.variants
    oracle = tuple(v for v in ORACLE_VARIANTS if guided or v not in GUIDED_VARIANTS) if params.oracle else ()
    for task in params.tasks:
        for horizon in params.horizons:
            latent = (ORACLE_LATENT,) if params.oracle_latent else ()
            runs += [(task, horizon, v, None) for v in (*params.variants, *motion, *latent)]
            for kind in params.disturbances:
                if task in TASKS_OF[kind]:
                    runs += [(task, horizon, v, kind) for v in (*params.variants, *motion, *latent, *oracle)]
    own = float(prov["eta"])
    sweep = [(task, h, "truncation_ogg", kind, eta) for task, h, v, kind in runs if v == "truncation_ogg" and kind
             for eta in params.etas if eta != own]
    runs_eta = [(task, h, v, kind, own) for task, h, v, kind in runs] + sweep
    corrector = {v: str(models.root / "corrector") for v in ALL_VARIANTS} | {ORACLE_LATENT: str(oracle_corrector)}
    preset = {v: models.motion_preset if v in MOTION_VARIANTS else models.preset for v in ALL_VARIANTS}
    return [EvalCell(task=task, horizon=h, variant=v, seeds=block, policy_dir=str(models.root / "policy"),
                     corrector_dir=corrector[v], preset=None if v == "open_loop" else preset[v],
                     eta=eta, image_size=int(prov["image_size"]), episode_length=params.episode_length,
                     mesh_faces=prov.get("mesh_faces"), disturbance=kind, full_length=params.full_length,
                     shift=params.shift, near=params.near, moved=params.moved)
            for task, h, v, kind, eta in runs_eta for block in blocks]


def at_own_eta(episodes: Sequence[Mapping[str, Any]], own: float) -> list[Mapping[str, Any]]:
    """The ``episodes`` without an OGG strength (``eta`` None) or at the models' own ``own``: the eta
    sweep's other strengths replay the same seeds, so the detection metrics count each seed once."""
    return [e for e in episodes if e.get("eta") is None or e["eta"] == own]


def _models_key(models: Any) -> str:
    """A fingerprint of the shipped files (so other models are another run)."""
    digest = hashlib.sha256()
    for path in sorted(p for p in Path(models.root).rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(models.root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def run_heldout(workdir: str | Path, params: HeldoutParams, *, workers: int = 2, ray_address: str | None = None,
                progress: bool = True, force: bool = False, docs: str | Path | None = None,
                command: str = "vlac metaworld report --shipped", models: Any = None) -> Any:
    """The cached ``heldout`` stage: runs the cells (resuming), writes ``results.md``, ``paired.csv``,
    ``summary.json`` and the plots; with ``docs``, copies them there."""
    from vla_corrector.experiments.metaworld.demo import Shipped
    from vla_corrector.experiments.metaworld.stages import run_stage

    models = models or Shipped.load()
    workdir = Path(workdir)
    key = _models_key(models)

    oracle = None
    if params.oracle_latent:
        from vla_corrector.experiments.metaworld.oracle_latent import OracleParams, run_oracle_corrector

        k = int(json.loads((models.root / "corrector" / "config.json").read_text())["k_step"])
        oracle = run_oracle_corrector(workdir, params.tasks, models.root / "policy", k,
                                      OracleParams(episodes=params.oracle_episodes, epochs=params.oracle_epochs),
                                      progress=progress)

    probed = None
    if params.probe is not None:
        from vla_corrector.experiments.metaworld.probe import run_probe

        probed = run_probe(workdir, models, params.probe, params.tasks, upstream={"models": key})

    def work(out: Path) -> dict[str, Any]:
        cells = heldout_cells(models, params, None if oracle is None else oracle.path)
        began = time.perf_counter()
        ran = run_cached_cells(cells, workdir / "heldout-cells", [key], out, workers=workers,
                               ray_address=ray_address, progress=progress, stage="heldout")
        seconds = time.perf_counter() - began
        probe = None if probed is None else json.loads((probed.path / "probe.json").read_text())
        if probe is not None:
            (out / "probe.json").write_text(json.dumps(probe, indent=1) + "\n")
        (out / "provenance.json").write_text(json.dumps(models.provenance, indent=1) + "\n")
        build_heldout_report(out, params, models, command, seconds, None if oracle is None else oracle.summary, probe)
        return ran | {"seconds": seconds}

    upstream: dict[str, Any] = ({"models": key} | ({} if oracle is None else {"oracle-corrector": oracle})
                                | ({} if probed is None else {"probe": probed}))
    result = run_stage(workdir, "heldout", asdict(params), work, upstream=upstream, force=force)
    if docs is not None:
        from vla_corrector.experiments.metaworld.report import copy_report

        copy_report(result.path, Path(docs))
    return result


def build_heldout_report(out: Path, params: HeldoutParams, models: Any, command: str, seconds: float,
                         oracle: Mapping[str, Any] | None = None, probe: Mapping[str, Any] | None = None) -> None:
    """``results.md`` and its data from the run in ``out`` (``episodes.jsonl``, ``traces.npz``)."""
    import numpy as np

    from vla_corrector.experiments.metaworld.demo import SHIPPED
    from vla_corrector.experiments.metaworld.detection import detection_summary
    from vla_corrector.experiments.metaworld.probe import probe_section
    from vla_corrector.experiments.metaworld.paired import paired_rows
    from vla_corrector.experiments.metaworld.report import _cell_times, _write_csv, aggregate, markdown_table
    from vla_corrector.experiments.metaworld.sections import (
        detection_section,
        limits_section,
        oracle_section,
        paired_section,
    )
    from vla_corrector.experiments.metaworld.stages import cpu_model

    episodes = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines() if line.strip()]
    with np.load(out / "traces.npz") as npz:
        traces = {k: npz[k] for k in npz.files}
    rows = aggregate(episodes)
    paired = paired_rows(episodes)
    own = float(models.provenance["eta"])
    detected = at_own_eta(episodes, own)
    detection = detection_summary(detected, traces)
    sweep_note = (f"OGG at the models' own eta ({own:g}) only: the sweep's other strengths rerun the same seeds.\n\n"
                  if len(detected) < len(episodes) else "")
    _write_csv(out / "summary.csv", aggregate(episodes, by_task=True))
    _write_csv(out / "paired.csv", paired)
    (out / "summary.json").write_text(json.dumps(
        {"params": asdict(params), "rows": rows, "paired": paired,
         "detection": {k: v for k, v in detection.items() if k != "samples"}}, indent=1, default=str))
    prov = models.provenance
    seeds = HELDOUT_SEEDS.seeds(params.episodes, params.seed_offset)
    outcome = "\n\n".join(
        f"### {kind or 'undisturbed'}\n\n" + markdown_table([r for r in rows if (r["disturbance"] or "") == kind])
        for kind in ("", *params.disturbances) if any((r["disturbance"] or "") == kind for r in rows))
    limits = limits_section(paired, detection)
    shipped = Path(models.root).resolve() == SHIPPED.resolve()
    which = "the shipped models" if shipped else f"the models of `{models.root}`"
    probe_text = probe_section(probe) if probe is not None else ""
    text = f"""# Held-out evaluation of {which}

Produced by `{command}` in {seconds:.0f} s of wall time on {cpu_model()} ({os.cpu_count()} CPUs), written
{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; every number below is read from that run. {_cell_times(out)}

- **Models**: {which}: a tiny SmolVLA, corrector and detector preset (`{Path(models.preset).name}`), from the
  pipeline run {', '.join(f'{k} `{v}`' for k, v in prov.get('run', {}).items())}, eta {prov['eta']}.
- **Seeds**: {len(seeds)} held-out seeds per cell, {seeds[0]} to {seeds[-1]} (`HELDOUT_SEEDS`, offset
  {params.seed_offset}): no stage trained, tuned, selected or shipped on them.
- **Episodes** {'run their full length' if params.full_length else 'end at the success'}, at most
  {params.episode_length} steps; calls are counted to the success.
- **Disturbances**: {', '.join(params.disturbances) or 'none'}, each once per episode at its task phase
  (least jump {params.shift} m, near {params.near} m, moved {params.moved} m).
- **Oracle latent**: {_oracle_line(oracle)}

## What limits the gain

{limits or 'No oracle cells in this run.'}

## Paired comparisons against open loop

{paired_section(episodes, paired)}

## Outcomes (all tasks pooled per disturbance)

{outcome}

## Upper bound: the oracle trigger

{oracle_section(episodes, paired) or 'Not run (`oracle` off).'}

## Detection

{sweep_note}{detection_section(episodes, traces, out, detection)}

{probe_text}
Every metric per task: `summary.csv`; every paired comparison: `paired.csv`.
"""
    (out / "results.md").write_text(text)


def _oracle_line(summary: Mapping[str, Any] | None) -> str:
    """What the oracle-latent corrector was trained on and how well it predicts."""
    if summary is None:
        return "not run."
    cos = summary.get("best_val_cos")
    return (f"the corrector on privileged state (finger, object and goal positions) trained on "
            f"{summary['frames']} scripted-expert frames of the collection seeds, validation cosine "
            f"{'-' if cos is None else f'{cos:.3f}'} (held-out episodes) against {summary['initial_val_cos']:.3f} "
            "before training.")
