"""``vlac metaworld demo``: VLA-Corrector against the open-loop baseline on one task, out of the box.

The package ships a trained tiny SmolVLA and its corrector (:data:`SHIPPED`, written by
:func:`ship` from a finished pipeline run), with the detector preset that run was evaluated with.
The demo runs paired episodes (the evaluation seeds, the same initial states for every variant) of
open loop, truncation and truncation + OGG at one horizon, in local worker processes, and prints the
table of the ``report`` stage::

    vlac metaworld demo                        # the shipped default task, 4 episodes per variant
    vlac metaworld demo --task pick-place --episodes 10 --horizon 30

Nothing is downloaded: the policy's tiny VLM is rebuilt offline from ``spec.json``.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vla_corrector.experiments.metaworld.collect import EVAL_SEEDS
from vla_corrector.experiments.metaworld.evaluate import VARIANTS, EvalCell, raise_on_failures, run_cells
from vla_corrector.experiments.metaworld.report import aggregate, markdown_table
from vla_corrector.experiments.metaworld.tasks import resolve_tasks

__all__ = ["SHIPPED", "Shipped", "ship", "run_demo"]

#: Where the shipped models live inside the package.
SHIPPED = Path(__file__).parent / "shipped"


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
    (root / "provenance.json").write_text(json.dumps(provenance | {"preset": preset_name}, indent=1) + "\n")
    return root


def run_demo(
    task: str | None = None,
    episodes: int = 4,
    horizon: int | None = None,
    *,
    workers: int = 2,
    progress: bool = True,
    shipped: Shipped | None = None,
) -> list[dict[str, Any]]:
    """Runs the three variants on ``task`` (default: the shipped one) for ``episodes`` paired episodes at
    ``horizon`` and returns the report's rows (one per variant)."""
    models = shipped or Shipped.load()
    prov = models.provenance
    name = resolve_tasks(task)[0] if task else str(prov["task"])
    h = int(horizon if horizon is not None else prov["horizon"])
    if episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {episodes}")
    seeds = tuple(EVAL_SEEDS.seeds(episodes, 0))
    cells = [EvalCell(task=name, horizon=h, variant=v, seeds=(s,), policy_dir=str(models.root / "policy"),
                      corrector_dir=str(models.root / "corrector"), preset=None if v == "open_loop" else models.preset,
                      eta=float(prov["eta"]),
                      image_size=int(prov["image_size"]), episode_length=int(prov["episode_length"]),
                      mesh_faces=prov.get("mesh_faces"))
             for v in VARIANTS for s in seeds]
    results = run_cells(cells, workers=workers, progress=progress)
    raise_on_failures(results, "demo", "episode")
    return aggregate([e for r in results for e in r.episodes])


def main_demo(task: str | None, episodes: int, horizon: int | None, workers: int, progress: bool) -> int:
    """The ``demo`` stage's command: runs :func:`run_demo` and prints the table."""
    models = Shipped.load()
    prov = models.provenance
    began = time.perf_counter()
    name = resolve_tasks(task)[0] if task else str(prov["task"])
    rows = run_demo(name, episodes, horizon, workers=workers, progress=progress, shipped=models)
    print(f"\nVLA-Corrector vs open loop on {name} at H = {rows[0]['horizon']}: "
          f"{episodes} paired episode(s) per variant, {prov['episode_length']} steps each, "
          f"detector {Path(models.preset).name}, eta {prov['eta']} ({time.perf_counter() - began:.0f} s)\n")
    print(markdown_table(rows))
    run = ", ".join(f"{stage} {key}" for stage, key in prov.get("run", {}).items()) or "unknown"
    print(f"\nShipped policy and corrector: {models.root} (from the pipeline run {run}; the full sweep: "
          "docs/results.md)")
    return 0
