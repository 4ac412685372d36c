"""Do the policy's image tokens carry the scene? A linear probe of the latents, and their response to a jump.

The corrector can only predict what the latents ``Z_t`` carry, and the monitor can only see a moved
goal or object if ``Z_t`` changes with it. This stage measures both on the scripted expert's episodes
from held-out seeds (:data:`~.collect.HELDOUT_SEEDS`, from :attr:`ProbeParams.seed_offset`), through
the policy's own vision path (``adapter.latents``):

- **What the tokens encode.** Ridge regressions from ``vec(Z_t)`` (standardized) to the hand's
  (``tcp_center``), the object's and the goal's xyz, per task, with the ridge ``alpha`` chosen by an
  inner cross-validation and the ``R^2`` from an outer one, both grouped by episode (no episode is in
  a fold's training and test data): ``R^2 = 1 - SS_res / SS_tot`` per coordinate, averaged over x, y, z.
  Also the goal and the object from ``Z_0`` alone (one frame per seed at reset, where the hand is the
  same in every episode, so only the scene can explain ``Z``).
- **How far a jump moves Z.** Every :attr:`ProbeParams.jump_every` steps, the relative change
  ``|Z' - Z_t| / |Z_t|`` when the goal (or the object, in tasks with a free one) were
  :attr:`ProbeParams.jump` metres away towards the middle of its sampling box (rendered with
  :meth:`~.env.MetaWorldEnv.frame_if`, the episode untouched), against a normal step
  ``|Z_{t+1} - Z_t| / |Z_t|``; medians over the samples.

``vlac metaworld heldout`` runs it for the models it evaluates (``probe.json``, a report section).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from vla_corrector.experiments.metaworld.collect import HELDOUT_SEEDS
from vla_corrector.experiments.metaworld.stages import StageResult, run_stage

__all__ = ["ProbeParams", "SMOKE", "grouped_ridge_r2", "probe_task", "run_probe", "probe_section"]

F64 = npt.NDArray[np.float64]

#: What the probe regresses, in report order.
TARGETS = ("hand", "object", "goal")


@dataclass(frozen=True)
class ProbeParams:
    """The probe's episodes and regressions (every field is in its stage key).

    Attributes:
        episodes: expert episodes per task (sampled every ``stride`` steps up to ``max_steps``).
        reset_episodes: seeds per task whose reset frame alone gives the ``Z_0`` regressions.
        seed_offset: the first seed is ``HELDOUT_SEEDS.start + seed_offset`` (away from the held-out
            evaluation's own seeds).
        stride, max_steps: the sampled steps of an episode.
        jump: the counterfactual jump, metres; ``jump_every``: steps between two jump samples.
        folds: outer and inner cross-validation folds (grouped by episode).
        alphas: the ridge penalties the inner cross-validation chooses from.
    """

    episodes: int = 20
    reset_episodes: int = 60
    seed_offset: int = 500_000
    stride: int = 5
    max_steps: int = 150
    jump: float = 0.10
    jump_every: int = 25
    folds: int = 5
    alphas: tuple[float, ...] = (1e-1, 1.0, 1e1, 1e2, 1e3, 1e4, 1e5)

    def __post_init__(self) -> None:
        if min(self.episodes, self.reset_episodes) < self.folds or self.folds < 2:
            raise ValueError(f"episodes / reset_episodes: expected >= folds >= 2, got {self.episodes} / "
                             f"{self.reset_episodes} with {self.folds} folds")
        if self.stride < 1 or self.jump_every < 1 or self.max_steps < 2 or not self.jump > 0:
            raise ValueError("stride, jump_every >= 1, max_steps >= 2 and jump > 0 expected")
        HELDOUT_SEEDS.seeds(max(self.episodes, self.reset_episodes), self.seed_offset)


#: CI's smoke probe: a few short episodes.
SMOKE = ProbeParams(episodes=3, reset_episodes=3, stride=5, max_steps=20, jump_every=10, folds=3)


# ----------------------------------------------------------------------------------------- ridge


def _ridge_predict(x_train: F64, y_train: F64, x_test: F64, alphas: Sequence[float]) -> list[F64]:
    """Per alpha, ridge predictions for ``x_test`` from ``x`` standardized on the training part, in the
    dual form (``N << L*D`` samples): ``y_hat = m_y + X_test X^T Q diag(1 / (lambda + alpha)) Q^T (y - m_y)``
    with ``X X^T = Q diag(lambda) Q^T``, one eigendecomposition of the ``N x N`` Gram matrix for all alphas."""
    mx, sx = x_train.mean(0), x_train.std(0)
    sx = np.where(sx > 0, sx, 1.0)
    a, b = (x_train - mx) / sx, (x_test - mx) / sx
    my = y_train.mean(0)
    lam, q = np.linalg.eigh(a @ a.T)
    lam = np.clip(lam, 0.0, None)
    qty = q.T @ (y_train - my)
    cross = b @ a.T @ q
    return [np.asarray(cross @ (qty / (lam + alpha)[:, None]) + my, dtype=np.float64) for alpha in alphas]


def _folds(groups: npt.NDArray[np.int64], folds: int) -> list[npt.NDArray[np.bool_]]:
    """Test masks of ``folds`` folds: the distinct groups in sorted order, dealt round robin."""
    ids = np.unique(groups)
    return [np.isin(groups, ids[i::folds]) for i in range(min(folds, len(ids)))]


def _r2(y: F64, pred: F64) -> float:
    """``R^2`` per column, averaged; a column without variance counts as 0."""
    ss_tot = ((y - y.mean(0)) ** 2).sum(0)
    ss_res = ((y - pred) ** 2).sum(0)
    return float(np.mean(np.where(ss_tot > 0, 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, 1.0), 0.0)))


def grouped_ridge_r2(x: F64, y: F64, groups: npt.NDArray[np.int64], folds: int, alphas: Sequence[float]) -> float:
    """Out-of-fold ``R^2`` of ridge from ``x`` to ``y`` (columns averaged): outer folds by group; in
    each, ``alpha`` minimizes the inner grouped cross-validation's squared error on the training part."""
    pred = np.empty_like(y)
    for test in _folds(groups, folds):
        xt, yt, gt = x[~test], y[~test], groups[~test]
        inner = np.zeros(len(alphas))
        for itest in _folds(gt, folds):
            preds = _ridge_predict(xt[~itest], yt[~itest], xt[itest], alphas)
            inner += [float(((p - yt[itest]) ** 2).sum()) for p in preds]
        pred[test] = _ridge_predict(xt, yt, x[test], [alphas[int(np.argmin(inner))]])[0]
    return _r2(y, pred)


# ----------------------------------------------------------------------------------------- sampling


def _toward_middle(pos: F64, low: F64, high: F64, dist: float) -> F64:
    """``pos`` moved ``dist`` in the table plane towards the middle of the box (``+x`` at the middle)."""
    d = (np.asarray(low, np.float64) + np.asarray(high, np.float64))[:2] / 2 - pos[:2]
    n = float(np.linalg.norm(d))
    unit = d / n if n > 1e-9 else np.array([1.0, 0.0])
    out = pos.copy()
    out[:2] += dist * unit
    return out


def probe_task(adapter: Any, task: str, params: ProbeParams, *, image_size: int, mesh_faces: int | None,
               state: str) -> dict[str, Any]:
    """The samples of one task: ``z`` (``(N, L*D)``), ``hand``/``object``/``goal`` (``(N, 3)``),
    ``episode`` (``(N,)``), ``z0``/``object0``/``goal0`` of the reset frames, and the relative latent
    changes ``step``, ``goal_jump`` and (with a free object) ``object_jump``."""
    from vla_corrector.experiments.metaworld.disturb import TASKS_OF, place_goal, place_object
    from vla_corrector.experiments.metaworld.env import IMAGE_KEY, STATE_KEY, EnvConfig, MetaWorldEnv

    free_object = task in TASKS_OF["object-at-grasp"]
    env = MetaWorldEnv(EnvConfig(task, image_size=image_size, episode_length=params.max_steps + 1,
                                 mesh_faces=mesh_faces, state=state))

    def z_of(obs: Mapping[str, Any], frame: npt.NDArray[np.uint8] | None = None) -> F64:
        if frame is None:
            return np.asarray(adapter.latents(obs), np.float64).ravel()
        image = np.ascontiguousarray(frame.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)
        raw = {STATE_KEY: obs[STATE_KEY], "task": obs["task"], IMAGE_KEY: image}
        return np.asarray(adapter.latents(raw), np.float64).ravel()

    out: dict[str, list[Any]] = {k: [] for k in ("z", "hand", "object", "goal", "episode", "z0", "object0", "goal0",
                                                 "step", "goal_jump", "object_jump")}
    try:
        for i, seed in enumerate(HELDOUT_SEEDS.seeds(params.reset_episodes, params.seed_offset)):
            obs, _ = env.reset(seed)
            ph = env.phase()
            out["z0"].append(z_of(obs))
            out["object0"].append(ph.obj_pos)
            out["goal0"].append(ph.goal_pos)
            if i >= params.episodes:
                continue
            for t in range(params.max_steps):
                ph = env.phase()
                sampled = t % params.stride == 0
                jump = t % params.jump_every == 0
                if sampled or jump:
                    z = z_of(obs)
                if sampled:
                    out["z"].append(z)
                    out["hand"].append(ph.tcp_center)
                    out["object"].append(ph.obj_pos)
                    out["goal"].append(ph.goal_pos)
                    out["episode"].append(i)
                if jump:
                    inner = env.inner
                    space = inner._random_reset_space
                    goal = _toward_middle(ph.goal_pos, space.low[3:], space.high[3:], params.jump)
                    norm = float(np.linalg.norm(z)) or 1.0
                    moved = z_of(obs, env.frame_if(partial(place_goal, task=task, pos=goal)))
                    out["goal_jump"].append(float(np.linalg.norm(moved - z)) / norm)
                    if free_object:
                        obj = _toward_middle(ph.obj_pos, space.low[:3], space.high[:3], params.jump)
                        moved = z_of(obs, env.frame_if(partial(place_object, pos=obj)))
                        out["object_jump"].append(float(np.linalg.norm(moved - z)) / norm)
                obs, _, _, truncated, _ = env.step(env.expert_action())
                if jump:
                    out["step"].append(float(np.linalg.norm(z_of(obs) - z)) / norm)
                if truncated:
                    break
    finally:
        env.close()
    arrays = {k: np.asarray(v, np.float64) for k, v in out.items()}
    arrays["episode"] = arrays["episode"].astype(np.int64)
    return arrays


def summarize(samples: Mapping[str, Any], params: ProbeParams) -> dict[str, Any]:
    """The task's ``R^2`` values and median relative changes from :func:`probe_task`'s samples."""
    groups = samples["episode"]
    row: dict[str, Any] = {f"r2_{t}": grouped_ridge_r2(samples["z"], samples[t], groups, params.folds, params.alphas)
                           for t in TARGETS}
    seeds = np.arange(len(samples["z0"]), dtype=np.int64)
    for t in ("object", "goal"):
        row[f"r2_{t}_at_reset"] = grouped_ridge_r2(samples["z0"], samples[f"{t}0"], seeds, params.folds, params.alphas)
    for k in ("step", "goal_jump", "object_jump"):
        row[f"dz_{k}"] = float(np.median(samples[k])) if len(samples[k]) else None
    row["samples"] = int(len(samples["z"]))
    return row


def run_probe(workdir: str | Path, models: Any, params: ProbeParams, tasks: Sequence[str], *,
              upstream: Mapping[str, Any], force: bool = False) -> StageResult:
    """The cached ``probe`` stage for ``models`` (:class:`~.demo.Shipped`): ``probe.json`` with a row per
    task and their mean."""
    import torch

    from vla_corrector.experiments.metaworld.evaluate import _Loaded, policy_state_layout

    prov = models.provenance

    def work(out: Path) -> dict[str, Any]:
        torch.set_num_threads(1)
        _, adapter, _ = _Loaded.get(str(models.root / "policy"), "")
        rows = {}
        for task in tasks:
            samples = probe_task(adapter, task, params, image_size=int(prov["image_size"]),
                                 mesh_faces=prov.get("mesh_faces"), state=policy_state_layout(adapter))
            rows[task] = summarize(samples, params)
        keys = [k for k in next(iter(rows.values())) if k != "samples"]
        mean = {k: float(np.mean([r[k] for r in rows.values() if r[k] is not None])) for k in keys}
        result = {"params": asdict(params), "tasks": rows, "mean": mean}
        (out / "probe.json").write_text(json.dumps(result, indent=1) + "\n")
        return {"mean": mean}

    return run_stage(workdir, "probe", {"params": asdict(params), "tasks": list(tasks)}, work, upstream=dict(upstream),
                     force=force)


def probe_section(probe: Mapping[str, Any]) -> str:
    """The report section of a ``probe.json``."""
    p = probe["params"]

    def f(v: Any) -> str:
        return "-" if v is None else f"{v:.3f}"

    lines = [
        "## What the latents carry (the probe)",
        "",
        f"Ridge from the policy's image tokens `Z_t` to each position, on {p['episodes']} scripted-expert episodes per "
        f"task (every {p['stride']} steps up to {p['max_steps']}; held-out seeds from offset {p['seed_offset']}), "
        f"R^2 out of {p['folds']} folds grouped by episode (alpha by an inner cross-validation); `at reset`: from "
        f"`Z_0` of {p['reset_episodes']} reset frames, where the hand is the same in every episode. "
        f"`|dZ|/|Z|`: the median relative change of `Z` in one normal step and if the goal / object were "
        f"{100 * p['jump']:.0f} cm away (every {p['jump_every']} steps).",
        "",
        "| task | R^2 hand | R^2 object | R^2 goal | R^2 object at reset | R^2 goal at reset | dZ step | dZ goal jump | dZ object jump |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for task, r in [*probe["tasks"].items(), ("mean", probe["mean"])]:
        lines.append(f"| {task} | {f(r['r2_hand'])} | {f(r['r2_object'])} | {f(r['r2_goal'])} | "
                     f"{f(r['r2_object_at_reset'])} | {f(r['r2_goal_at_reset'])} | {f(r['dz_step'])} | "
                     f"{f(r['dz_goal_jump'])} | {f(r.get('dz_object_jump'))} |")
    return "\n".join(lines) + "\n"
