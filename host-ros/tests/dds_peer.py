"""An independent DDS peer of the vla-corrector-ros node, written with Python `cyclonedds` (Eclipse
Cyclone DDS, not the node's RustDDS) and ROS 2 naming: topics `rt/<name>`, types
`vla_corrector_msgs::msg::dds_::<Name>_` declared here as `IdlStruct`s from the `.msg` files.

    python dds_peer.py episode --corrector DIR --tokens L   # two episodes against the reference
    python dds_peer.py flood --tokens L --dim D --action A --count N [--best-effort]
    python dds_peer.py undecodable --tokens L --dim D --action A --steps N
    python dds_peer.py make-corrector OUT --token-dim D --action-dim A --widths 64 [...]
    python dds_peer.py echo                                 # the transport floor of the benchmark
    python dds_peer.py bench --node-bin BIN --work DIR       # host-ros/bench/run.sh calls this

`episode` publishes latents and executed actions of a simulated world, two episodes with an
`EpisodeReset` between them (the second restarts its clock) and a few invalid inputs in between,
receives the node's reports and interrupt events, and checks them against the fixtures' Python
reference: `fixtures/monitor_ref.py` (numpy detector and monitor) with `fixtures/corrector_ref.py`
(torch corrector) as its predictor. It prints a JSON summary and exits 1 on any difference.

`flood` writes N steps back to back (pre-serialized CDR, so that Python is not the bottleneck), then
one last step after a pause, and prints how many samples it wrote per topic.

`undecodable` writes N good steps (reliable) and, between them, on both input topics, samples the
node must refuse as undecodable: a parameter-list (`PL_CDR_LE`) or an undefined (`7f 7f`)
encapsulation identifier in front of a good body, a body cut short, a `frame_id` without its NUL,
8 bytes after the message. It prints how many samples it wrote per topic and how many of them
were undecodable.

Run it only inside a loopback-only network namespace (host-ros/tests/common): DDS discovery is
multicast.
"""

import argparse
import json
import math
import os
import platform
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
from cyclonedds._clayer import ddspy_take, ddspy_write
from cyclonedds.core import InstanceState, Policy, Qos, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int32, sequence, uint8, uint32, uint64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
ANY = SampleState.Any | ViewState.Any | InstanceState.Any


# ---- the messages, as rmw names them -------------------------------------------------------------

@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class LatentFrame(IdlStruct, typename="vla_corrector_msgs::msg::dds_::LatentFrame_"):
    header: Header
    tokens: uint32
    dim: uint32
    data: sequence[float32]


@dataclass
class ExecutedAction(IdlStruct, typename="vla_corrector_msgs::msg::dds_::ExecutedAction_"):
    header: Header
    data: sequence[float32]


@dataclass
class StepReport(IdlStruct, typename="vla_corrector_msgs::msg::dds_::StepReport_"):
    header: Header
    score: float64
    smoothed: float64
    t_on: float64
    t_off: float64
    counter: uint32
    state: uint8
    event: uint8
    step: uint64
    score_status: uint8


@dataclass
class InterruptEvent(IdlStruct, typename="vla_corrector_msgs::msg::dds_::InterruptEvent_"):
    header: Header
    step: uint64
    tokens: uint32
    dim: uint32
    target: sequence[float32]
    latent: sequence[float32]


@dataclass
class EpisodeReset(IdlStruct, typename="vla_corrector_msgs::msg::dds_::EpisodeReset_"):
    header: Header


STATES = {"warmup": 0, "normal": 1, "alert": 2}
EVENTS = {"none": 0, "interrupt": 1, "recovered": 2}
SCORE_DEFINED = 0


class Peer:
    """One participant with the node's five topics (as the node's defaults name them)."""

    def __init__(self, best_effort: bool = False, depth: int = 16) -> None:
        self.dp = DomainParticipant(0)
        reliability = (Policy.Reliability.BestEffort if best_effort
                       else Policy.Reliability.Reliable(duration(seconds=1)))
        self.qos = Qos(reliability, Policy.History.KeepLast(depth), Policy.Durability.Volatile)
        self.topics: dict[str, Topic] = {}

    def topic(self, name: str, ty: type) -> Topic:
        if name not in self.topics:
            self.topics[name] = Topic(self.dp, f"rt/vla_corrector/{name}", ty, qos=self.qos)
        return self.topics[name]

    def writer(self, name: str, ty: type) -> DataWriter:
        return DataWriter(self.dp, self.topic(name, ty), qos=self.qos)

    def reader(self, name: str, ty: type) -> DataReader:
        return DataReader(self.dp, self.topic(name, ty), qos=self.qos)


def wait_matched(writers: list[DataWriter], readers: list[DataReader], timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if all(w.get_matched_subscriptions() for w in writers) and all(r.get_matched_publications() for r in readers):
            return
        time.sleep(0.05)
    raise SystemExit(f"no DDS match with the node within {timeout} s")


def stamp_of(ns: int) -> Time:
    return Time(ns // 1_000_000_000, ns % 1_000_000_000)


def collect(readers: dict[str, DataReader], want: Callable[[dict[str, list]], bool], timeout: float) -> dict[str, list]:
    """Takes samples from every reader until `want(got)` or `timeout` seconds."""
    got: dict[str, list] = {k: [] for k in readers}
    end = time.monotonic() + timeout
    while time.monotonic() < end and not want(got):
        idle = True
        for k, r in readers.items():
            for s in r.take(N=256):
                got[k].append(s)
                idle = False
        if idle:
            time.sleep(0.002)
    return got


# ---- the reference -------------------------------------------------------------------------------

def reference_predictor(corrector: Path) -> tuple[dict, Callable[[np.ndarray, np.ndarray], np.ndarray]]:
    """The torch reference corrector in `corrector` as a `monitor_ref` predictor (f32)."""
    sys.path.insert(0, str(FIXTURES))
    import torch
    import corrector_ref

    torch.set_num_threads(1)
    cfg = json.loads((corrector / "config.json").read_text())
    model = corrector_ref.model_from_config(cfg)
    model.load_state_dict(corrector_ref.read_safetensors(corrector / "model.safetensors"))
    model.eval()

    def predict(z: np.ndarray, a: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model(torch.from_numpy(z.astype(np.float32)), torch.from_numpy(a.astype(np.float32))).numpy()

    return cfg, predict


def near_ties(r: Any, cfg: Any, tie: float) -> list[str]:
    """Comparisons of this reference step that lie within `tie`: a float difference could flip them."""
    if r.E is None or r.over is None:
        return []
    out = []
    checks = [("T_on + margin", r.e, r.t_on + cfg.trigger_margin), ("T_off", r.e, r.t_off),
              ("jump", r.jump, cfg.jump_trigger)]
    if cfg.hard_retrigger is not None:
        checks.append(("T_on + hard margin", r.e, r.t_on + cfg.hard_retrigger[0]))
    for name, x, t in checks:
        if math.isfinite(t) and abs(x - t) < tie:
            out.append(f"{name}: {x} vs {t}")
    return out


def same(x: float, y: float, tol: float) -> bool:
    return (math.isnan(x) and math.isnan(y)) or abs(x - y) <= tol


def episode(args: argparse.Namespace) -> int:
    sys.path.insert(0, str(FIXTURES))
    import monitor_ref as ref

    cfg, predict = reference_predictor(Path(args.corrector))
    L, D, A, k = args.tokens, cfg["token_dim"], cfg["action_dim"], cfg["k_step"]
    det = ref.DetectorConfig.reference_eval()
    monitor = ref.Monitor(k, L, D, A, det, predict)

    # The simulated world follows the corrector's own prediction (a small score) except in a
    # disturbance window, where it moves against it (a score near 2: an Interrupt).
    plan = []  # (kind, message, expected report or None)
    rng = np.random.default_rng(args.seed)
    expected: list[tuple[Any, Any]] = []
    problems: list[str] = []
    for ep, (start_ns, steps, disturb) in enumerate([(100 * 10**9, args.steps, (60, 75)),
                                                      (1 * 10**9, args.steps, (50, 62))]):
        if ep > 0:
            monitor.reset()
            plan.append(("reset", EpisodeReset(Header(stamp_of(0), f"episode-{ep}")), None))
        z = rng.standard_normal((L, D)).astype(np.float32)
        for t in range(steps):
            h = Header(stamp_of(start_ns + t * 50_000_000), f"camera{ep}")
            a = np.sin(0.1 * t + np.arange(A)).astype(np.float32)
            if t == 30:  # a NaN latent and a wrong-size action: dropped, no report
                plan.append(("latent", LatentFrame(h, L, D, [math.nan] * (L * D)), None))
                plan.append(("action", ExecutedAction(h, [0.0] * (A + 1)), None))
            plan.append(("action", ExecutedAction(h, a.tolist()), None))
            out = monitor.step(z, a)
            plan.append(("latent", LatentFrame(h, L, D, z.ravel().tolist()), out))
            expected.append((out, h))
            problems += [f"episode {ep} step {t}: near tie {x}" for x in near_ties(out.report, det, 1e-6)]
            sign = -1.0 if disturb[0] <= t < disturb[1] else 1.0
            dz = predict(z, a).astype(np.float32)
            z = (z + sign * dz + 0.02 * rng.standard_normal((L, D)).astype(np.float32)).astype(np.float32)
        if not any(o.report.event == ref.INTERRUPT for o, _ in expected[-steps:]):
            problems.append(f"episode {ep}: the reference fires no Interrupt (scenario)")
    if problems:
        print(json.dumps({"scenario_problems": problems}))
        return 2

    peer = Peer(depth=64)
    writers = {"latent": peer.writer("latents", LatentFrame), "action": peer.writer("actions", ExecutedAction),
               "reset": peer.writer("reset", EpisodeReset)}
    readers = {"reports": peer.reader("reports", StepReport), "interrupts": peer.reader("interrupts", InterruptEvent)}
    wait_matched(list(writers.values()), list(readers.values()), args.timeout)
    got: dict[str, list] = {"reports": [], "interrupts": []}
    for kind, msg, _ in plan:
        writers[kind].write(msg)
        if kind == "reset":
            time.sleep(0.5)  # the new episode's clock restarts: let the reset arrive first
        else:
            time.sleep(1.0 / args.rate / 2)
        for key, r in readers.items():
            got[key] += r.take(N=64)
    n_int = sum(o.guidance is not None for o, _ in expected)
    more = collect(readers, lambda g: len(g["reports"]) + len(got["reports"]) >= len(expected)
                   and len(g["interrupts"]) + len(got["interrupts"]) >= n_int, args.timeout)
    reports, interrupts = got["reports"] + more["reports"], got["interrupts"] + more["interrupts"]

    errors: list[str] = []
    if len(reports) != len(expected):
        errors.append(f"{len(reports)} reports, {len(expected)} expected")
    max_err = 0.0
    want_interrupts = []
    for i, (rep, (out, h)) in enumerate(zip(reports, expected)):
        r = out.report
        step = i % args.steps
        score = math.nan if r.E is None else r.E
        smoothed = r.e if r.e is not None else math.nan
        exact = (rep.step, rep.state, rep.event, rep.counter, rep.header.stamp, rep.header.frame_id,
                 rep.score_status == SCORE_DEFINED)
        want = (step, STATES[r.state], EVENTS[r.event], r.c, h.stamp, h.frame_id, r.E is not None)
        if exact != want:
            errors.append(f"report {i}: (step, state, event, counter, stamp, frame, defined) {exact} != {want}")
        for name, x, y in [("score", rep.score, score), ("smoothed", rep.smoothed, smoothed),
                           ("t_on", rep.t_on, r.t_on), ("t_off", rep.t_off, r.t_off)]:
            if not same(x, y, args.tol):
                errors.append(f"report {i}: {name} {x} != {y}")
            elif not math.isnan(x) and math.isfinite(y):
                max_err = max(max_err, abs(x - y))
        if out.guidance is not None:
            want_interrupts.append((step, h, out.guidance.target, monitor_latent(plan, h)))
    if len(interrupts) != len(want_interrupts):
        errors.append(f"{len(interrupts)} interrupt events, {len(want_interrupts)} expected")
    for ie, (step, h, target, latent) in zip(interrupts, want_interrupts):
        tgt = np.asarray(ie.target, dtype=np.float32)
        if (ie.step, ie.header.stamp, ie.tokens, ie.dim) != (step, h.stamp, L, D):
            errors.append(f"interrupt at step {ie.step}: header or size differ from step {step}")
        elif not np.allclose(tgt, target.ravel(), rtol=1e-4, atol=1e-5):
            errors.append(f"interrupt at step {step}: target differs by {np.abs(tgt - target.ravel()).max()}")
        elif np.asarray(ie.latent, dtype=np.float32).tobytes() != latent:
            errors.append(f"interrupt at step {step}: the latent is not Z_t")
    print(json.dumps({"reports": len(reports), "expected": len(expected), "interrupts": len(interrupts),
                      "episodes": 2, "max_abs_err": max_err, "errors": errors[:20]}))
    return 1 if errors else 0


def monitor_latent(plan: list, h: Header) -> bytes:
    """The valid latent published with header `h`, as f32 bytes."""
    for kind, msg, out in plan:
        if kind == "latent" and out is not None and msg.header == h:
            return np.asarray(msg.data, dtype=np.float32).tobytes()
    raise KeyError(h)


# ---- raw CDR: pre-serialized samples whose stamp is patched -------------------------------------

class RawStamped:
    """A serialized message (encapsulation header, then `header.stamp` at bytes 4..12) to write with
    new stamps without serializing its payload again."""

    def __init__(self, sample: Any) -> None:
        self.buf = bytearray(sample.serialize())
        self.buf += b"\0" * (-len(self.buf) % 4)

    def write(self, writer: DataWriter, ns: int) -> None:
        struct.pack_into("<iI", self.buf, 4, ns // 1_000_000_000, ns % 1_000_000_000)
        ret = ddspy_write(writer._ref, bytes(self.buf))
        if ret < 0:
            raise RuntimeError(f"DDS write failed: {ret}")


def take_raw(reader: DataReader, n: int = 64) -> list[bytes]:
    ret = ddspy_take(reader._ref, ANY, n)
    if isinstance(ret, int):
        raise RuntimeError(f"DDS take failed: {ret}")
    return [data for data, info in ret if info.valid_data]


def raw_stamp_ns(data: bytes) -> int:
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    return sec * 1_000_000_000 + nanosec


def flood(args: argparse.Namespace) -> int:
    peer = Peer(best_effort=args.best_effort, depth=args.depth)
    lw, aw = peer.writer("latents", LatentFrame), peer.writer("actions", ExecutedAction)
    wait_matched([lw, aw], [], args.timeout)
    h = Header(stamp_of(0), "flood")
    latent = RawStamped(LatentFrame(h, args.tokens, args.dim, [0.25] * (args.tokens * args.dim)))
    action = RawStamped(ExecutedAction(h, [0.5] * args.action))
    base = 1_000 * 10**9
    start = time.monotonic()
    for t in range(args.count):
        ns = base + t * 1_000_000
        action.write(aw, ns)
        latent.write(lw, ns)
    burst = time.monotonic() - start
    time.sleep(args.pause)
    ns = base + args.count * 1_000_000  # the last step, after the flood: every gap lies before it
    action.write(aw, ns)
    latent.write(lw, ns)
    if not args.best_effort:
        lw.wait_for_acks(duration(seconds=args.timeout))
        aw.wait_for_acks(duration(seconds=args.timeout))
    time.sleep(1.0)
    print(json.dumps({"latents": args.count + 1, "actions": args.count + 1, "burst_s": burst}))
    return 0


def spoiled(good: bytes) -> list[bytes]:
    """Undecodable variants of the serialized message `good` whose frame_id is "ab" (encapsulation
    header 4 bytes, stamp 8, then the frame's length at byte 12)."""
    no_nul = bytearray(good)
    struct.pack_into("<I", no_nul, 12, 2)  # length 2: "ab" without its NUL (the NUL byte is now padding)
    return [b"\x00\x03" + good[2:], b"\x7f\x7f" + good[2:], good[: len(good) // 2], bytes(no_nul),
            good + b"\0" * 8]


@dataclass
class LatentBytes(IdlStruct, typename="vla_corrector_msgs::msg::dds_::LatentFrame_"):
    """Any payload of at least one byte under LatentFrame's DDS type name: Cyclone DDS checks what a
    writer writes against the writer's type, so the spoiled samples go through writers of this type
    (a participant of their own), which lets every byte through."""
    first: array[uint8, 1]


@dataclass
class ActionBytes(IdlStruct, typename="vla_corrector_msgs::msg::dds_::ExecutedAction_"):
    """As `LatentBytes`, for ExecutedAction."""
    first: array[uint8, 1]


def undecodable(args: argparse.Namespace) -> int:
    peer, spoiler = Peer(), Peer()
    lw, aw = peer.writer("latents", LatentFrame), peer.writer("actions", ExecutedAction)
    junk_writers = {"latents": spoiler.writer("latents", LatentBytes), "actions": spoiler.writer("actions", ActionBytes)}
    wait_matched([lw, aw, *junk_writers.values()], [], args.timeout)
    written = {"latents": 0, "actions": 0}
    bad = {"latents": 0, "actions": 0}
    h = Header(stamp_of(0), "ab")
    latent = RawStamped(LatentFrame(h, args.tokens, args.dim, [0.25] * (args.tokens * args.dim)))
    action = RawStamped(ExecutedAction(h, [0.5] * args.action))
    base = 1_000 * 10**9
    rng = np.random.default_rng(5)
    for t in range(args.steps):
        ns = base + t * 10_000_000
        struct.pack_into("<" + "f" * (args.tokens * args.dim), latent.buf, 32,  # data after "ab\0", L, D, length
                         *rng.standard_normal(args.tokens * args.dim).astype(np.float32))
        for name, writer, raw in (("actions", aw, action), ("latents", lw, latent)):
            raw.write(writer, ns)
            written[name] += 1
            if t % 4 == 1:
                junk = spoiled(bytes(raw.buf))[(t // 4) % 5]
                ret = ddspy_write(junk_writers[name]._ref, junk)
                if ret < 0:
                    raise RuntimeError(f"DDS write failed: {ret}")
                written[name] += 1
                bad[name] += 1
        time.sleep(1.0 / args.rate)
    for w in [lw, aw, *junk_writers.values()]:
        w.wait_for_acks(duration(seconds=args.timeout))
    time.sleep(0.5)
    print(json.dumps({"written": written, "undecodable": bad}))
    return 0


def make_corrector(args: argparse.Namespace) -> int:
    """A random corrector folder (config.json + model.safetensors) from the torch reference."""
    sys.path.insert(0, str(FIXTURES))
    import torch
    import corrector_ref

    cfg = {"token_dim": args.token_dim, "action_dim": args.action_dim, "action_embed_dim": args.action_embed_dim,
           "widths": args.widths, "k_step": args.k_step, "layer_norm_eps": 1e-5}
    model = corrector_ref.model_from_config(cfg)
    corrector_ref.init_for_fixtures(model, torch.Generator().manual_seed(args.seed))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(corrector_ref.config_json_text(cfg))
    corrector_ref.write_safetensors(out / "model.safetensors", corrector_ref.state_dict_f32(model))
    return 0


# ---- benchmark -----------------------------------------------------------------------------------

def echo(args: argparse.Namespace) -> int:
    """The transport floor: a report (with the latent's stamp) for every latent, taken and written
    as raw CDR by Python cyclonedds; actions are taken and discarded, as the node takes them."""
    peer = Peer(depth=args.depth)
    lr, ar = peer.reader("latents", LatentFrame), peer.reader("actions", ExecutedAction)
    report = RawStamped(StepReport(Header(stamp_of(0), ""), 0.0, 0.0, 0.0, 0.0, 0, 1, 0, 0, 0))
    rw = peer.writer("reports", StepReport)
    ws = WaitSet(peer.dp)
    ws.attach(ReadCondition(lr, ANY))
    ws.attach(ReadCondition(ar, ANY))
    print("ready", flush=True)
    end = time.monotonic() + args.timeout
    while time.monotonic() < end:
        ws.wait(duration(milliseconds=50))
        for data in take_raw(lr):
            report.write(rw, raw_stamp_ns(data))
        take_raw(ar)
    return 0


class Driver:
    """Publishes latents and actions (raw, pre-serialized) and times each report's arrival."""

    def __init__(self, tokens: int, dim: int, action: int, depth: int) -> None:
        self.peer = Peer(depth=depth)
        self.lw = self.peer.writer("latents", LatentFrame)
        self.aw = self.peer.writer("actions", ExecutedAction)
        self.rr = self.peer.reader("reports", StepReport)
        h = Header(stamp_of(0), "bench")
        rng = np.random.default_rng(1)
        self.latent = RawStamped(LatentFrame(h, tokens, dim, rng.standard_normal(tokens * dim).astype(np.float32).tolist()))
        self.action = RawStamped(ExecutedAction(h, [0.1] * action))
        self.sent: dict[int, float] = {}
        self.latency: dict[int, float] = {}
        self.lock = threading.Lock()
        self.stop = False
        self.next_ns = 10**12
        self.thread = threading.Thread(target=self._receive, daemon=True)
        self.thread.start()

    def _receive(self) -> None:
        ws = WaitSet(self.peer.dp)
        ws.attach(ReadCondition(self.rr, ANY))
        while not self.stop:
            ws.wait(duration(milliseconds=20))
            now = time.perf_counter()
            for data in take_raw(self.rr):
                ns = raw_stamp_ns(data)
                with self.lock:
                    if ns in self.sent:
                        self.latency[ns] = now - self.sent[ns]

    def publish(self) -> int:
        ns = self.next_ns
        self.next_ns += 1_000_000
        self.action.write(self.aw, ns)
        with self.lock:
            self.sent[ns] = time.perf_counter()
        self.latent.write(self.lw, ns)
        return ns

    def wait_for(self, stamps: list[int], timeout: float) -> int:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                n = sum(s in self.latency for s in stamps)
            if n == len(stamps):
                return n
            time.sleep(0.002)
        with self.lock:
            return sum(s in self.latency for s in stamps)

    def ping_pong(self, count: int, timeout: float) -> list[float]:
        """`count` steps one at a time: each latent after the previous report arrived."""
        out = []
        for _ in range(count):
            ns = self.publish()
            if self.wait_for([ns], timeout) == 1:
                out.append(self.latency[ns])
        return out

    def at_rate(self, rate: float, count: int, timeout: float) -> tuple[int, float]:
        """`count` steps at `rate` Hz open loop: reports received, the rate achieved."""
        stamps = []
        start = time.perf_counter()
        for i in range(count):
            due = start + i / rate
            while (d := due - time.perf_counter()) > 0:
                time.sleep(min(d, 0.001))
            stamps.append(self.publish())
        achieved = count / max(time.perf_counter() - start, 1e-9) if count > 1 else rate
        return self.wait_for(stamps, timeout), achieved

    def close(self) -> None:
        self.stop = True
        self.thread.join()


def bench_one(kind: str, tokens: int, dim: int, args: argparse.Namespace, work: Path) -> dict:
    action = 8
    corrector = work / f"corrector_d{dim}"
    if not (corrector / "config.json").exists():
        make_corrector(argparse.Namespace(out=str(corrector), token_dim=dim, action_dim=action, action_embed_dim=16,
                                          widths=[64], k_step=1, seed=3))
    log = open(work / f"{kind}_{tokens}x{dim}.log", "w")
    if kind == "node":
        params = work / f"params_{tokens}x{dim}.yaml"
        params.write_text(f"corrector: {corrector}\ntokens: {tokens}\nqos: {{depth: {args.depth}}}\n")
        cmd = [args.node_bin, "run", "--params", str(params)]
    else:
        cmd = [sys.executable, __file__, "echo", "--depth", str(args.depth), "--timeout", "3600"]
    env = dict(os.environ, RUST_LOG="warn")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log, env=env)
    driver = Driver(tokens, dim, action, args.depth)
    try:
        wait_matched([driver.lw, driver.aw], [driver.rr], 30)
        time.sleep(0.5)
        driver.ping_pong(5, 10)  # warm-up
        lat = driver.ping_pong(args.count, 10)
        p = np.percentile(np.asarray(lat) * 1e3, [50, 99]) if lat else [math.nan, math.nan]
        held, limit = 0.0, "none of the rates tried failed"
        for rate in args.rates:
            n = max(20, int(rate * args.seconds))
            got, achieved = driver.at_rate(rate, n, 10 + 2 * n / rate)
            print(f"#   {kind} {tokens}x{dim}: {rate:g}/s x {n}: {got}/{n} reports, sent at {achieved:.0f}/s",
                  file=sys.stderr, flush=True)
            if got < n:
                limit = f"{n - got} of {n} reports missing at {rate:g}/s"
                break
            if achieved < 0.95 * rate:
                limit = f"the Python sender reached only {achieved:.0f}/s of {rate:g}/s"
                break
            held = rate
        return {"kind": kind, "size": f"{tokens}x{dim}", "n": len(lat), "lost_pings": args.count - len(lat),
                "p50": p[0], "p99": p[1], "max": max(lat) * 1e3 if lat else math.nan, "held": held, "limit": limit}
    finally:
        driver.close()
        proc.terminate()
        proc.wait(timeout=30)
        log.close()


def bench(args: argparse.Namespace) -> int:
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    sys.path.insert(0, str(FIXTURES))
    from machine import cpu_line  # the fixtures' CPU line, as the other benchmarks print it

    print(f"{cpu_line()}, Python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.2f} at start")
    print(f"latency: {args.count} steps one at a time (each latent after the previous report); "
          f"rate: open loop at {', '.join(f'{r:g}' for r in args.rates)} steps/s, {args.seconds} s each, "
          f"until a report is missing; corrector widths [64], A 8, k 1; QoS reliable, depth {args.depth}")
    rows = []
    for size in args.sizes:
        tokens, dim = (int(x) for x in size.split("x"))
        for kind in ("node", "floor"):
            rows.append(bench_one(kind, tokens, dim, args, work))
    print("| L x D | path | p50 ms | p99 ms | max ms | highest rate without loss (steps/s) | next rate tried |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        name = "node (RustDDS, monitor)" if r["kind"] == "node" else "floor: Python cyclonedds echo"
        print(f"| {r['size']} | {name} | {r['p50']:.2f} | {r['p99']:.2f} | {r['max']:.2f} | {r['held']:g} | "
              f"{r['limit']} |")
    for r in rows:
        if r["lost_pings"]:
            print(f"{r['size']} {r['kind']}: {r['lost_pings']} of {args.count} single steps got no report within 10 s")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    for size in args.sizes:
        node, floor = (next(r for r in rows if r["size"] == size and r["kind"] == k) for k in ("node", "floor"))
        print(f"ratio node / floor at {size}: p50 {node['p50'] / floor['p50']:.2f}, "
              f"p99 {node['p99'] / floor['p99']:.2f}, rate {node['held'] / max(floor['held'], 1e-9):.2f}")
    return 0


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    e = sub.add_parser("episode")
    e.add_argument("--corrector", required=True)
    e.add_argument("--tokens", type=int, default=4)
    e.add_argument("--steps", type=int, default=120)
    e.add_argument("--rate", type=float, default=100.0)
    e.add_argument("--seed", type=int, default=11)
    e.add_argument("--tol", type=float, default=1e-5)
    e.add_argument("--timeout", type=float, default=20.0)
    f = sub.add_parser("flood")
    f.add_argument("--tokens", type=int, required=True)
    f.add_argument("--dim", type=int, required=True)
    f.add_argument("--action", type=int, required=True)
    f.add_argument("--count", type=int, default=1000)
    f.add_argument("--depth", type=int, default=16)
    f.add_argument("--pause", type=float, default=3.0)
    f.add_argument("--best-effort", action="store_true")
    f.add_argument("--timeout", type=float, default=20.0)
    u = sub.add_parser("undecodable")
    u.add_argument("--tokens", type=int, required=True)
    u.add_argument("--dim", type=int, required=True)
    u.add_argument("--action", type=int, required=True)
    u.add_argument("--steps", type=int, default=40)
    u.add_argument("--rate", type=float, default=200.0)
    u.add_argument("--timeout", type=float, default=20.0)
    m = sub.add_parser("make-corrector")
    m.add_argument("out")
    m.add_argument("--token-dim", type=int, required=True)
    m.add_argument("--action-dim", type=int, required=True)
    m.add_argument("--action-embed-dim", type=int, default=16)
    m.add_argument("--widths", type=int, nargs="+", required=True)
    m.add_argument("--k-step", type=int, default=1)
    m.add_argument("--seed", type=int, default=3)
    c = sub.add_parser("echo")
    c.add_argument("--depth", type=int, default=16)
    c.add_argument("--timeout", type=float, default=600.0)
    b = sub.add_parser("bench")
    b.add_argument("--node-bin", required=True)
    b.add_argument("--work", required=True)
    b.add_argument("--sizes", nargs="+", default=["1x512", "256x2048"])
    b.add_argument("--count", type=int, default=200)
    b.add_argument("--rates", type=float, nargs="+", default=[10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000])
    b.add_argument("--seconds", type=float, default=2.0)
    b.add_argument("--depth", type=int, default=16)
    args = ap.parse_args(argv)
    return {"episode": episode, "flood": flood, "undecodable": undecodable, "make-corrector": make_corrector,
            "echo": echo,
            "bench": bench}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
