#!/usr/bin/env python3
"""Generate host-can's forward-kinematics vectors from AgileX's piper_sdk 0.6.2 (no bus needed).

For both of piper_sdk's DH tables (``dh_is_offset`` 1, the default, and 0) and a deterministic set of
joint configurations (radians: zero, each joint at each of its limits, the limit corners of J2/J3/J5,
seeded random configurations inside the limits and over +-pi on every joint, and configurations at
the Euler singularity), piper_sdk's own ``C_PiperForwardKinematics.CalFK`` gives the pose of every
link 1..6 as ``[x, y, z]`` mm and ``[rx, ry, rz]`` degrees. ``tests/kinematics.rs`` checks host-can's
FK against them to 1e-6.

Usage: gen_fk_vectors.py [OUT]  (default: fk_vectors.json beside this script). Deterministic output.
"""
import json
import math
import random
import sys
from pathlib import Path

import piper_sdk
from piper_sdk.kinematics.piper_fk import C_PiperForwardKinematics

# The SDK's joint limits, degrees (piper_sdk's C_PiperParamManager).
LIMITS_DEG = [(-150, 150), (0, 180), (-170, 0), (-100, 100), (-70, 70), (-120, 120)]


def configurations():
    rad = math.radians
    out = [[0.0] * 6]
    for j, (lo, hi) in enumerate(LIMITS_DEG):
        for v in (lo, hi):
            q = [0.0] * 6
            q[j] = rad(v)
            out.append(q)
    for a in LIMITS_DEG[1]:
        for b in LIMITS_DEG[2]:
            for c in LIMITS_DEG[4]:
                out.append([rad(10), rad(a), rad(b), rad(-20), rad(c), rad(30)])
    rng = random.Random(20260510)
    for _ in range(150):
        out.append([rad(rng.uniform(lo, hi)) for lo, hi in LIMITS_DEG])
    for _ in range(50):
        out.append([rng.uniform(-math.pi, math.pi) for _ in range(6)])
    # Link 6's X axis along -Z / +Z of the base (pitch +-90): the SDK's singular branch of its Euler
    # angles (taken within about 0.8 degrees). J3 + J5 swing the flange in one plane: a 0.1-degree
    # search of J5 with J3 at 0 and at -170 finds both.
    fk = C_PiperForwardKinematics(1)
    for j3, target in ((0.0, 90.0), (-170.0, -90.0)):
        c = min(range(-700, 701), key=lambda c: abs(fk.CalFK([0.0, 0.0, rad(j3), 0.0, rad(c / 10), 0.0])[5][4] - target))
        for j1, j6 in ((0.0, 0.0), (0.7, 0.0), (0.7, 0.5)):
            out.append([j1, 0.0, rad(j3), 0.0, rad(c / 10), j6])
    return out


def main():
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("fk_vectors.json")
    cases = []
    for offset in (1, 0):
        fk = C_PiperForwardKinematics(offset)
        for q in configurations():
            links = fk.CalFK(list(q))
            cases.append({"dh_is_offset": offset, "joints_rad": q, "links": links})
    doc = {
        "generator": "host-can/tests/piper_sdk/gen_fk_vectors.py",
        "piper_sdk": getattr(piper_sdk, "__version__", None) or _version(),
        "units": "joints_rad: radians; links: 6 x [x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg] from CalFK",
        "cases": cases,
    }
    # One case per line: diffs stay readable.
    head = json.dumps({k: v for k, v in doc.items() if k != "cases"}, sort_keys=True)[:-1]
    lines = ",\n".join(json.dumps(c, sort_keys=True, separators=(",", ":")) for c in cases)
    out.write_text(head + ', "cases": [\n' + lines + "\n]}\n")


def _version():
    from importlib.metadata import version

    return version("piper_sdk")


if __name__ == "__main__":
    main()
