"""CDR test vectors for the vla_corrector_msgs messages, serialized by rosbags (independent of the Rust code).

rosbags parses the package's own .msg files (host-ros/msg/msg/*.msg) and serializes every value with
`serialize_cdr` (little-endian CDR with the 4-byte encapsulation header 00 01 00 00, as rosidl, Fast-DDS
and Cyclone DDS produce). Every float is written as its bit pattern (f32 as a u32, f64 as a u64) so that
NaN payloads, -0.0 and subnormals survive JSON. Each vector is also deserialized again by rosbags and
compared, so the file holds nothing rosbags cannot read back.

`malformed` holds bytes derived from those vectors that the node must refuse (each with the error
kind it must give) or accept (with the value it must give): a parameter-list or XCDR2 encapsulation
header in front of a plain CDR body, a string without its NUL, with a NUL inside, of length 0, and
bytes after the message (up to 3 are an RTPS payload's padding). `rosbags` says what rosbags'
own `deserialize_cdr` does with the same bytes, for comparison.

    python gen_cdr_vectors.py OUT.json        # write
    python gen_cdr_vectors.py --check FILE    # exit 1 unless FILE is byte for byte what this generates
"""

from __future__ import annotations

import json
import struct
import sys
from importlib.metadata import version
from pathlib import Path
from typing import Any, Optional

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

PKG = "vla_corrector_msgs"
MSG_DIR = Path(__file__).resolve().parent.parent / "msg" / "msg"
NAMES = ["LatentFrame", "ExecutedAction", "StepReport", "InterruptEvent", "EpisodeReset"]

I32_MIN, I32_MAX, U32_MAX, U64_MAX = -(2**31), 2**31 - 1, 2**32 - 1, 2**64 - 1

# Special f32 bit patterns: +0, -0, 1, -1, min subnormal, max subnormal, min normal, max, +inf, -inf,
# quiet NaN, negative quiet NaN, NaN with payload, pi.
F32_SPECIAL = [0x00000000, 0x80000000, 0x3F800000, 0xBF800000, 0x00000001, 0x007FFFFF, 0x00800000,
               0x7F7FFFFF, 0x7F800000, 0xFF800000, 0x7FC00000, 0xFFC00000, 0x7FC00123, 0x40490FDB]
# Special f64 bit patterns: +0, -0, 1, min subnormal, max, +inf, -inf, quiet NaN, NaN with payload.
F64_SPECIAL = [0x0000000000000000, 0x8000000000000000, 0x3FF0000000000000, 0x0000000000000001,
               0x7FEFFFFFFFFFFFFF, 0x7FF0000000000000, 0xFFF0000000000000, 0x7FF8000000000000,
               0x7FF8000000000ABC]

FRAME_IDS = ["", "a", "ab", "abc", "abcd", "camera_optical_frame", "x" * 300, "カメラ/手首 🤖", "tab\tnew\nline"]
STAMPS = [(0, 0), (1, 2), (1_700_000_000, 999_999_999), (I32_MIN, 0), (I32_MAX, U32_MAX), (-1, 500)]


def typestore() -> Any:
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name in NAMES:
        types.update(get_types_from_msg((MSG_DIR / f"{name}.msg").read_text(), f"{PKG}/msg/{name}"))
    store.register(types)
    return store


def f64(bits: int) -> float:
    return float(struct.unpack("<d", struct.pack("<Q", bits))[0])


def f32_array(bits: list[int]) -> np.ndarray:
    return np.array(bits, dtype=np.uint32).view(np.float32)


class Gen:
    def __init__(self) -> None:
        self.store = typestore()
        self.rng = np.random.default_rng(20240909)
        self.vectors: list[dict[str, Any]] = []

    def header(self, i: int) -> tuple[Any, dict[str, Any]]:
        sec, nanosec = STAMPS[i % len(STAMPS)]
        frame_id = FRAME_IDS[i % len(FRAME_IDS)]
        t = self.store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        h = self.store.types["std_msgs/msg/Header"](stamp=t, frame_id=frame_id)
        return h, {"sec": sec, "nanosec": nanosec, "frame_id": frame_id}

    def floats(self, i: int) -> list[int]:
        kind = i % 5
        if kind == 0:
            return []
        if kind == 1:
            return [F32_SPECIAL[i % len(F32_SPECIAL)]]
        if kind == 2:
            return list(F32_SPECIAL)
        n = int(self.rng.integers(2, 40)) if kind == 3 else 1024
        values = self.rng.standard_normal(n).astype(np.float32)
        return [int(b) for b in values.view(np.uint32)]

    def add(self, name: str, case: str, msg: Any, value: dict[str, Any]) -> None:
        typename = f"{PKG}/msg/{name}"
        cdr = bytes(self.store.serialize_cdr(msg, typename))
        back = self.store.deserialize_cdr(cdr, typename)
        assert bytes(self.store.serialize_cdr(back, typename)) == cdr, (name, case)
        self.vectors.append({"type": name, "case": case, "value": value, "cdr": cdr.hex()})

    def run(self) -> dict[str, Any]:
        types = self.store.types
        for i in range(12):
            h, hv = self.header(i)
            bits = self.floats(i)
            tokens, dim = [(0, 0), (1, 1), (1, len(bits)), (U32_MAX, U32_MAX)][i % 4]
            msg = types[f"{PKG}/msg/LatentFrame"](header=h, tokens=tokens, dim=dim, data=f32_array(bits))
            self.add("LatentFrame", f"lf{i}", msg, {"header": hv, "tokens": tokens, "dim": dim, "data": bits})
        for i in range(10):
            h, hv = self.header(i + 3)
            bits = self.floats(i + 1)
            msg = types[f"{PKG}/msg/ExecutedAction"](header=h, data=f32_array(bits))
            self.add("ExecutedAction", f"ea{i}", msg, {"header": hv, "data": bits})
        for i in range(len(F64_SPECIAL) + 6):
            h, hv = self.header(i)
            if i < len(F64_SPECIAL):
                d = [F64_SPECIAL[(i + j) % len(F64_SPECIAL)] for j in range(4)]
            else:
                d = [int(b) for b in self.rng.uniform(0, 2, 4).view(np.uint64)]
            counter = [0, 1, 5, U32_MAX][i % 4]
            state, event, status = i % 3, (i + 1) % 3, i % 5
            step = [0, 1, 123_456_789, U64_MAX, 2**63][i % 5]
            msg = types[f"{PKG}/msg/StepReport"](
                header=h, score=f64(d[0]), smoothed=f64(d[1]), t_on=f64(d[2]), t_off=f64(d[3]),
                counter=counter, state=state, event=event, step=step, score_status=status)
            value = {"header": hv, "score": d[0], "smoothed": d[1], "t_on": d[2], "t_off": d[3],
                     "counter": counter, "state": state, "event": event, "step": step, "score_status": status}
            self.add("StepReport", f"sr{i}", msg, value)
        for i in range(10):
            h, hv = self.header(i + 1)
            target, latent = self.floats(i), self.floats(i + 2)
            tokens, dim = [(0, 0), (2, 3), (U32_MAX, 1), (1, U32_MAX)][i % 4]
            step = [0, 7, U64_MAX][i % 3]
            msg = types[f"{PKG}/msg/InterruptEvent"](
                header=h, step=step, tokens=tokens, dim=dim, target=f32_array(target), latent=f32_array(latent))
            value = {"header": hv, "step": step, "tokens": tokens, "dim": dim, "target": target, "latent": latent}
            self.add("InterruptEvent", f"ie{i}", msg, value)
        for i in range(12):
            h, hv = self.header(i + 2)
            self.add("EpisodeReset", f"er{i}", types[f"{PKG}/msg/EpisodeReset"](header=h), {"header": hv})
        return {"generator": "host-ros/tests/gen_cdr_vectors.py", "rosbags": version("rosbags"),
                "vectors": self.vectors, "malformed": self.malformed()}

    def malformed(self) -> list[dict[str, Any]]:
        """Bytes the node refuses (`expect` = the error kind) or accepts (`expect` = "ok", `value`)."""
        out: list[dict[str, Any]] = []
        typename = f"{PKG}/msg/ExecutedAction"

        def add(case: str, cdr: bytes, expect: str, value: Optional[dict[str, Any]] = None) -> None:
            try:
                self.store.deserialize_cdr(cdr, typename)
                rosbags = "accepts"
            except Exception as e:  # noqa: BLE001 - recorded, not handled
                rosbags = f"refuses ({type(e).__name__})"
            out.append({"type": "ExecutedAction", "case": case, "cdr": cdr.hex(), "expect": expect,
                        "value": value, "rosbags": rosbags})

        good_value = {"header": {"sec": 1, "nanosec": 2, "frame_id": "ab"}, "data": [0x3F800000]}
        t = self.store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=2)
        h = self.store.types["std_msgs/msg/Header"](stamp=t, frame_id="ab")
        msg = self.store.types[typename](header=h, data=f32_array([0x3F800000]))
        good = bytes(self.store.serialize_cdr(msg, typename))
        for name, ident in [("pl_cdr_le", b"\x00\x03"), ("pl_cdr_be", b"\x00\x02"), ("xcdr2_le", b"\x00\x07"),
                            ("cdr2_le", b"\x00\x11"), ("unknown", b"\x7f\x7f")]:
            add(f"encapsulation_{name}", ident + good[2:], "encapsulation")

        def with_frame(raw: bytes) -> bytes:
            """The message with frame_id's bytes as given (length = len(raw)), padded as CDR aligns."""
            body = struct.pack("<iII", 1, 2, len(raw)) + raw
            body += b"\0" * (-len(body) % 4)
            return good[:4] + body + struct.pack("<If", 1, 1.0)

        add("frame_id_without_nul", with_frame(b"ab"), "body")
        add("frame_id_nul_inside", with_frame(b"a\0b\0"), "body")
        add("frame_id_length_0", with_frame(b""), "body")
        add("frame_id_with_nul", with_frame(b"ab\0"), "ok", good_value)
        for n in (1, 3):
            add(f"trailing_{n}_padding", good + b"\0" * n, "ok", good_value)
        for n in (4, 8):
            add(f"trailing_{n}", good + b"\0" * n, "trailing")
        return out


def render() -> str:
    return json.dumps(Gen().run(), ensure_ascii=False, indent=None, separators=(",", ":")) + "\n"


def main(argv: list[str]) -> int:
    if len(argv) == 3 and argv[1] == "--check":
        same = Path(argv[2]).read_text(encoding="utf-8") == render()
        print("identical" if same else f"{argv[2]} differs from what rosbags generates now")
        return 0 if same else 1
    if len(argv) == 2:
        Path(argv[1]).write_text(render(), encoding="utf-8")
        return 0
    print(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
