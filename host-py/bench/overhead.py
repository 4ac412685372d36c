#!/usr/bin/env python3
"""What VLA-Corrector costs beside a LeRobot policy, measured interleaved in one run.

For a tiny random LeRobot policy (built offline, ``vla_corrector.lerobot.tiny``) and a random corrector
on its latents, each round times, in a rotating order:

- ``stock``: the stock LeRobot call, ``policy.predict_action_chunk(preprocessor(obs))``;
- ``adapter``: the same call through the adapter, unguided (``predict_chunk(obs)``);
- ``guided``: a guided replan, ``Guide.start(corrector, guidance)`` + ``predict_chunk(obs, guide)``
  (the corrector's forward and input gradient at every denoising step);
- ``step``: one executor step that makes no policy call: the latents ``Z_t`` from the policy's vision
  path, the monitor step (score, detector, corrector prediction) and the bookkeeping.

It prints the median of the per-round ratios to ``stock`` with their interquartile range, the CPU line
first, and the step cost per executed action at horizon H (``step / (stock / H)``).

    .venv/bin/python host-py/bench/overhead.py [--policy smolvla] [--rounds 30]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

os.environ.setdefault("HF_HUB_OFFLINE", "1")
REPO = Path(__file__).resolve().parents[2]


def cpu_line() -> str:
    sys.path.insert(0, str(REPO / "fixtures"))
    from machine import cpu_line as line  # the fixtures' CPU description, shared by every benchmark

    return line()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", choices=("smolvla", "pi05", "pi0", "xvla"), default="smolvla")
    ap.add_argument("--rounds", type=int, default=30, help="interleaved rounds (default 30)")
    ap.add_argument("--chunk", type=int, default=50, help="chunk size C (default 50)")
    ap.add_argument("--denoise-steps", type=int, default=10, help="flow-matching steps N (default 10)")
    ap.add_argument("--horizon", type=int, default=10, help="H for the per-action figure (default 10)")
    ap.add_argument("--widths", default="256,256,256", help="corrector block widths (default 256,256,256)")
    ap.add_argument("--image", type=int, default=64, help="square camera size (default 64)")
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    import vla_corrector as vc
    from vla_corrector.lerobot import adapt, tiny_pi0, tiny_pi05, tiny_smolvla, tiny_xvla
    from vla_corrector.model import CorrectorNet

    torch.set_num_threads(1)
    print(cpu_line())
    print(f"torch {torch.__version__}, 1 thread; vla_corrector corrector on 1 thread")
    builders = {"smolvla": tiny_smolvla, "pi05": tiny_pi05, "pi0": tiny_pi0, "xvla": tiny_xvla}
    image = (3, args.image, args.image)
    if args.policy in ("pi05", "pi0"):
        image = (3, 28 * max(1, args.image // 28), 28 * max(1, args.image // 28))
    work = Path(tempfile.mkdtemp(prefix="vlac-overhead-"))
    tiny = builders[args.policy](image_shape=image, chunk_size=args.chunk, num_steps=args.denoise_steps, workdir=work)
    policy = adapt(tiny.policy, tiny.preprocessor, tiny.postprocessor)
    gen = torch.Generator().manual_seed(0)
    obs = {"observation.images.cam": torch.rand(image, generator=gen), "observation.state": torch.zeros(4),
           "task": "pick the cube"}
    z = policy.latents(obs)
    widths = [int(w) for w in args.widths.split(",")]
    CorrectorNet(token_dim=z.shape[1], action_dim=4, action_embed_dim=64, widths=widths).save(work / "c", k_step=5)
    corrector = vc.Corrector.load(work / "c")
    print(f"policy tiny {args.policy}: image {image}, latents (L, D) = {z.shape}, chunk {args.chunk}, "
          f"{args.denoise_steps} denoising steps; corrector D {z.shape[1]}, widths {widths}")
    guidance = {"latent": z, "target": np.random.default_rng(0).standard_normal(z.shape).astype(np.float32)}
    # A monitor that never interrupts (floor above any score): every executor step is the plain one.
    executor = vc.AdaptiveHorizonExecutor(policy, horizon=args.chunk, corrector=corrector,
                                          config=vc.DetectorConfig(floor=2.5))

    def stock() -> None:
        with torch.no_grad():
            tiny.policy.predict_action_chunk(tiny.preprocessor(dict(obs)))

    def adapter() -> None:
        policy.predict_chunk(obs)

    def guided() -> None:
        policy.predict_chunk(obs, vc.Guide.start(corrector, guidance))

    def step() -> None:
        while executor.queue_left == 0:  # refill outside the timing: this measures steps without a call
            executor.select_action(obs)
        executor.select_action(obs)

    cases: dict[str, Callable[[], Any]] = {"stock": stock, "adapter": adapter, "guided": guided, "step": step}
    for fn in cases.values():  # warm up
        fn()
    times: dict[str, list[float]] = {k: [] for k in cases}
    names = list(cases)
    for r in range(args.rounds):
        for name in names[r % len(names):] + names[: r % len(names)]:
            began = time.perf_counter()
            cases[name]()
            times[name].append(time.perf_counter() - began)

    stock_t = np.array(times["stock"])
    print(f"\n{args.rounds} interleaved rounds; median ms (IQR), and the median of per-round ratios to stock (IQR)")
    print(f"{'':10}{'ms':>10}{'IQR':>16}{'x stock':>10}{'IQR':>16}")
    for name in names:
        t = np.array(times[name])
        ratio = t / stock_t
        q = np.percentile(t * 1e3, [25, 75])
        rq = np.percentile(ratio, [25, 75])
        print(f"{name:10}{np.median(t) * 1e3:10.2f}{f'{q[0]:.2f}-{q[1]:.2f}':>16}{np.median(ratio):10.3f}"
              f"{f'{rq[0]:.3f}-{rq[1]:.3f}':>16}")
    trace = executor.trace.to_numpy()
    plain = trace[trace["calls"] == 0]
    per_action = np.median(np.array(times["step"]) / (stock_t / args.horizon))
    print(f"\nexecutor step without a call: latents {np.median(plain['latent_ms']):.2f} ms, monitor "
          f"{np.median(plain['monitor_ms']):.3f} ms (medians over {len(plain)} steps)")
    print(f"per executed action at H = {args.horizon}: the step costs {per_action:.3f} x the stock call's "
          f"share (stock / H)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
