"""``vlac metaworld demo``: VLA-Corrector against the open-loop baseline on one task, out of the box.

The package ships a trained tiny SmolVLA and its corrector (:data:`SHIPPED`, written by
:func:`ship` from a finished pipeline run), with the detector preset that run was evaluated with.
The demo runs paired episodes (held-out seeds, :data:`~.collect.HELDOUT_SEEDS`: the same initial
states for every variant, none seen by any stage that made or chose the models) of open loop,
truncation and truncation + OGG at one horizon, in local worker processes; episodes end at the
success. It prints the table of the ``report`` stage, the paired comparisons with open loop (wins,
losses, 95 % intervals) and a last line saying what those intervals support::

    vlac metaworld demo                        # the shipped default task, 20 paired episodes per variant
    vlac metaworld demo --task pick-place --episodes 10 --horizon 30

Nothing is downloaded: the policy's tiny VLM is rebuilt offline from ``spec.json``.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from vla_corrector.experiments.metaworld.collect import HELDOUT_SEEDS
from vla_corrector.experiments.metaworld.evaluate import EvalCell, raise_on_failures, run_cells
from vla_corrector.experiments.metaworld.heldout import HeldoutParams, heldout_cells
from vla_corrector.experiments.metaworld.paired import paired_rows, paired_table
from vla_corrector.experiments.metaworld.report import aggregate, markdown_table
from vla_corrector.experiments.metaworld.tasks import resolve_tasks

__all__ = ["SHIPPED", "DEMO_EPISODES", "Shipped", "ship", "demo_cells", "run_demo", "verdict"]

#: Where the shipped models live inside the package.
SHIPPED = Path(__file__).parent / "shipped"

#: The file name of the preset with a motion floor, beside ``preset.json`` (``tune`` writes both).
MOTION_PRESET: Final = "preset_motion.json"


@dataclass(frozen=True)
class Shipped:
    """The shipped models and how they were made (``provenance.json``).

    Attributes:
        root: the folder (``policy/``, ``corrector/``, ``preset.json`` or a preset name, ``provenance.json``).
        provenance: the pipeline run it came from: stage keys, parameters, the default task and horizon.
    """

    root: Path
    provenance: dict[str, Any]

    @classmethod
    def load(cls, root: Path = SHIPPED) -> Shipped:
        """The shipped models at ``root``; ``FileNotFoundError`` naming what is missing."""
        for name in ("policy/policy.safetensors", "policy/spec.json", "policy/stats.json",
                     "corrector/model.safetensors", "corrector/config.json", "provenance.json"):
            if not (root / name).is_file():
                raise FileNotFoundError(f"{root / name}: the shipped models are incomplete (reinstall the package)")
        return cls(root, json.loads((root / "provenance.json").read_text()))

    @property
    def motion_preset(self) -> str | None:
        """The preset with a motion floor (``tune``'s ``preset_motion.json``, the motion variants'),
        or ``None`` where the models have none."""
        path = self.root / MOTION_PRESET
        return str(path) if path.is_file() else None

    @property
    def preset(self) -> str:
        """The detector preset: a preset name or the path of the shipped ``preset.json``."""
        name = str(self.provenance["preset"])
        return str(self.root / "preset.json") if name == "preset.json" else name


def ship(policy_dir: Path, corrector_dir: Path, provenance: dict[str, Any], preset: str | Path,
         root: Path = SHIPPED) -> Path:
    """Copies a trained policy and corrector (and the preset, when it is a file) into ``root`` with
    ``provenance.json``; what is already there is replaced."""
    if root.exists():
        shutil.rmtree(root)
    (root / "policy").mkdir(parents=True)
    (root / "corrector").mkdir()
    for name in ("policy.safetensors", "spec.json", "stats.json"):
        shutil.copy2(policy_dir / name, root / "policy" / name)
    for name in ("model.safetensors", "config.json"):
        shutil.copy2(corrector_dir / name, root / "corrector" / name)
    preset_name = str(preset)
    if Path(preset).is_file():
        shutil.copy2(preset, root / "preset.json")
        preset_name = "preset.json"
        motion = Path(preset).with_name(MOTION_PRESET)
        if motion.is_file():
            shutil.copy2(motion, root / MOTION_PRESET)
    (root / "provenance.json").write_text(json.dumps(provenance | {"preset": preset_name}, indent=1) + "\n")
    return root


#: Paired episodes per variant of the demo: enough that one seed cannot carry the comparison.
DEMO_EPISODES: Final = 20


def demo_cells(models: Shipped, task: str, episodes: int, horizon: int, seed_offset: int = 0) -> list[EvalCell]:
    """The demo's cells: the held-out report's undisturbed cells of one task and horizon
    (:func:`~.heldout.heldout_cells`), one per episode, checked
    before any work: ``ValueError`` for ``episodes < 1`` or a horizon outside ``1 ..`` the shipped
    policy's chunk size."""
    if episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {episodes}")
    chunk = int(json.loads((models.root / "policy" / "spec.json").read_text())["chunk_size"])
    if not 1 <= horizon <= chunk:
        raise ValueError(f"horizon: expected 1 to {chunk} (the shipped policy's chunk size), got {horizon}")
    params = HeldoutParams(tasks=(task,), horizons=(horizon,), episodes=episodes, seed_offset=seed_offset,
                           disturbances=(), oracle=False, oracle_latent=False, block=1,
                           episode_length=int(models.provenance["episode_length"]))
    return heldout_cells(models, params)


def run_demo(
    task: str | None = None,
    episodes: int = DEMO_EPISODES,
    horizon: int | None = None,
    *,
    workers: int = 2,
    progress: bool = True,
    shipped: Shipped | None = None,
    seed_offset: int = 0,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Runs the three variants on ``task`` (default: the shipped one) for ``episodes`` paired episodes on
    held-out seeds at ``horizon``; returns the report's rows (one per variant) and the paired
    comparisons against open loop (:func:`~.paired.paired_rows`)."""
    models = shipped or Shipped.load()
    prov = models.provenance
    name = resolve_tasks(task)[0] if task else str(prov["task"])
    h = int(horizon if horizon is not None else prov["horizon"])
    cells = demo_cells(models, name, episodes, h, seed_offset)
    if workers < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    results = run_cells(cells, workers=workers, progress=progress)
    raise_on_failures(results, "demo", "episode")
    runs = [e for r in results for e in r.episodes]
    return aggregate(runs), paired_rows(runs, by_task=False)


def verdict(paired: Sequence[Mapping[str, Any]]) -> str:
    """The demo's last line: what the paired intervals support, per variant; it starts by saying so
    when no variant gains success with its whole interval above 0."""
    parts = []
    for r in paired:
        gain = ("" if r["gain"] is None or r["gain_lo"] is None else
                f", efficiency gain {r['gain']:+.3f} [{r['gain_lo']:+.3f}, {r['gain_hi']:+.3f}]")
        parts.append(f"{r['variant']} {100 * r['diff']:+.1f} points [{100 * r['diff_lo']:+.1f}, "
                     f"{100 * r['diff_hi']:+.1f}] ({r['wins']} won / {r['losses']} lost){gain}")
    gains = any(r["diff_lo"] > 0 for r in paired)
    lead = "the shipped models gain success here" if gains else "the shipped models gain nothing here"
    return f"Verdict (95 % paired intervals): {lead}: " + "; ".join(parts) + "."


def main_demo(task: str | None, episodes: int, horizon: int | None, workers: int, progress: bool,
              seed_offset: int = 0) -> int:
    """The ``demo`` stage's command: runs :func:`run_demo` and prints the table, the paired statistics
    and a last line that says whether the shipped models gain anything here."""
    models = Shipped.load()
    prov = models.provenance
    began = time.perf_counter()
    name = resolve_tasks(task)[0] if task else str(prov["task"])
    rows, paired = run_demo(name, episodes, horizon, workers=workers, progress=progress, shipped=models,
                            seed_offset=seed_offset)
    first = HELDOUT_SEEDS.start + seed_offset
    print(f"\nVLA-Corrector vs open loop on {name} at H = {rows[0]['horizon']}: {episodes} paired episode(s) per "
          f"variant on held-out seeds {first}..{first + episodes - 1}, ending at the success (at most "
          f"{prov['episode_length']} steps), detector {Path(models.preset).name}, eta {prov['eta']} "
          f"({time.perf_counter() - began:.0f} s)\n")
    print(markdown_table(rows))
    print("\nPaired against open loop (the same seeds):\n")
    print(paired_table(paired))
    run = ", ".join(f"{stage} {key}" for stage, key in prov.get("run", {}).items()) or "unknown"
    print(f"\nShipped policy and corrector: {models.root} (from the pipeline run {run}; held-out evaluation: "
          "docs/heldout/results.md)")
    print(verdict(paired))
    return 0
