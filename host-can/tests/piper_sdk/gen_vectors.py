#!/usr/bin/env python3
"""Generate host-can's PiPER frame vectors from AgileX's piper_sdk 0.6.2 (no bus needed).

Every message both piper_sdk and host-can support, both directions:
  * "encode": fields -> piper_sdk's C_PiperParserV2.EncodeMessage -> frame; where piper_sdk can also
    decode that id, its DecodeMessage of the frame too ("sdk_decode").
  * "encode_rejected": fields host-can must refuse, with what piper_sdk does with them (raises, or
    accepts and encodes: its parser has no joint limits, its interface clamps silently).
  * "decode": a frame (edge and seeded random bytes) -> piper_sdk's DecodeMessage fields.
Fields use host-can's names and wire integers (0.001 degree, 0.001 mm, 0.001 N*m, ...).

Usage: gen_vectors.py [OUT]  (default: vectors.json beside this script). Deterministic output.
"""
import json
import random
import sys
from pathlib import Path

import can
import piper_sdk
from piper_sdk.piper_msgs.msg_v2 import (
    ArmMsgGripperCtrl,
    ArmMsgJointCtrl,
    ArmMsgMotionCtrl_1,
    ArmMsgMotionCtrl_2,
    ArmMsgMotionCtrlCartesian,
    ArmMsgMotorEnableDisableConfig,
    ArmMsgType,
    PiperMessage,
)
from piper_sdk.protocol.protocol_v2 import C_PiperParserV2
from importlib.metadata import version

P = C_PiperParserV2()
I32 = (-(2**31), 2**31 - 1)
LIMITS = {1: (-150000, 150000), 2: (0, 180000), 3: (-170000, 0), 4: (-100000, 100000),
          5: (-70000, 70000), 6: (-120000, 120000)}


def frame_of(msg):
    f = can.Message()
    if not P.EncodeMessage(msg, f):
        raise RuntimeError("piper_sdk does not encode this message")
    return f.arbitration_id, bytes(f.data)


def sdk_decode(can_id, data):
    msg = PiperMessage()
    ok = P.DecodeMessage(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), msg)
    return msg if ok else None


def v(x):
    return int(getattr(x, "value", x))


def decoded_fields(can_id, msg):
    """host-can field names for what piper_sdk decoded."""
    if can_id == 0x151:
        m = msg.arm_motion_ctrl_2
        return {"ctrl_mode": v(m.ctrl_mode), "move_mode": v(m.move_mode), "speed_percent": v(m.move_spd_rate_ctrl),
                "mit_mode": v(m.mit_mode), "residence_time_s": v(m.residence_time)}
    if 0x155 <= can_id <= 0x157:
        j = msg.arm_joint_ctrl
        a, b = [(j.joint_1, j.joint_2), (j.joint_3, j.joint_4), (j.joint_5, j.joint_6)][can_id - 0x155]
        return {"first": a, "second": b}
    if can_id == 0x159:
        g = msg.arm_gripper_ctrl
        return {"stroke": g.grippers_angle, "effort": g.grippers_effort, "code": g.status_code,
                "set_zero": g.set_zero}
    if can_id == 0x2A1:
        s = msg.arm_status_msgs
        e = s.err_status
        return {"ctrl_mode": v(s.ctrl_mode), "arm_status": v(s.arm_status), "mode_feedback": v(s.mode_feed),
                "teach_status": v(s.teach_status), "motion_status": v(s.motion_status),
                "trajectory_num": s.trajectory_num, "errors": s.err_code,
                "angle_limit": [e.joint_1_angle_limit, e.joint_2_angle_limit, e.joint_3_angle_limit,
                                e.joint_4_angle_limit, e.joint_5_angle_limit, e.joint_6_angle_limit],
                "communication": [e.communication_status_joint_1, e.communication_status_joint_2,
                                  e.communication_status_joint_3, e.communication_status_joint_4,
                                  e.communication_status_joint_5, e.communication_status_joint_6]}
    if 0x2A2 <= can_id <= 0x2A4:
        p = msg.arm_end_pose
        return dict(zip(["a", "b"], [(p.X_axis, p.Y_axis), (p.Z_axis, p.RX_axis), (p.RY_axis, p.RZ_axis)][can_id - 0x2A2]))
    if 0x2A5 <= can_id <= 0x2A7:
        j = msg.arm_joint_feedback
        a, b = [(j.joint_1, j.joint_2), (j.joint_3, j.joint_4), (j.joint_5, j.joint_6)][can_id - 0x2A5]
        return {"first": a, "second": b}
    if can_id == 0x2A8:
        g = msg.gripper_feedback
        fs = g.foc_status
        return {"stroke": g.grippers_angle, "effort": g.grippers_effort, "status": g.status_code,
                "status_bits": [fs.voltage_too_low, fs.motor_overheating, fs.driver_overcurrent,
                                fs.driver_overheating, fs.sensor_status, fs.driver_error_status,
                                fs.driver_enable_status, fs.homing_status]}
    if 0x251 <= can_id <= 0x256:
        h = getattr(msg, f"arm_high_spd_feedback_{can_id - 0x250}")
        return {"speed": h.motor_speed, "current": h.current, "position_raw": h.pos,
                "estimated_torque": h.cal_effort()}
    if 0x261 <= can_id <= 0x266:
        lo = getattr(msg, f"arm_low_spd_feedback_{can_id - 0x260}")
        fs = lo.foc_status
        return {"voltage": lo.vol, "driver_temp": lo.foc_temp, "motor_temp": lo.motor_temp,
                "status": lo.foc_status_code, "bus_current": lo.bus_current,
                "status_bits": [fs.voltage_too_low, fs.motor_overheating, fs.driver_overcurrent,
                                fs.driver_overheating, fs.collision_status, fs.driver_error_status,
                                fs.driver_enable_status, fs.stall_status]}
    raise KeyError(hex(can_id))


SDK_DECODES_COMMAND = {0x151, 0x155, 0x156, 0x157, 0x159}


def build(name, f):
    """(can_id, PiperMessage) for host-can message `name` with fields `f`."""
    if name == "motion_ctrl_1":
        return PiperMessage(type_=ArmMsgType.PiperMsgMotionCtrl_1, arm_motion_ctrl_1=ArmMsgMotionCtrl_1(
            f["emergency_stop"], f["track_ctrl"], f["teach_ctrl"]))
    if name == "mode_ctrl":
        return PiperMessage(type_=ArmMsgType.PiperMsgMotionCtrl_2, arm_motion_ctrl_2=ArmMsgMotionCtrl_2(
            f["ctrl_mode"], f["move_mode"], f["speed_percent"], f["mit_mode"], f["residence_time_s"],
            f["installation"]))
    if name.startswith("end_pose_target_"):
        part = int(name[-1])
        c = ArmMsgMotionCtrlCartesian()
        keys = [("X_axis", "Y_axis"), ("Z_axis", "RX_axis"), ("RY_axis", "RZ_axis")][part]
        setattr(c, keys[0], f["a"])
        setattr(c, keys[1], f["b"])
        t = [ArmMsgType.PiperMsgMotionCtrlCartesian_1, ArmMsgType.PiperMsgMotionCtrlCartesian_2,
             ArmMsgType.PiperMsgMotionCtrlCartesian_3][part]
        return PiperMessage(type_=t, arm_motion_ctrl_cartesian=c)
    if name.startswith("joint_target_"):
        part = int(name[-1])
        j = ArmMsgJointCtrl()
        setattr(j, f"joint_{2 * part + 1}", f["first"])
        setattr(j, f"joint_{2 * part + 2}", f["second"])
        t = [ArmMsgType.PiperMsgJointCtrl_12, ArmMsgType.PiperMsgJointCtrl_34, ArmMsgType.PiperMsgJointCtrl_56][part]
        return PiperMessage(type_=t, arm_joint_ctrl=j)
    if name == "gripper_ctrl":
        return PiperMessage(type_=ArmMsgType.PiperMsgGripperCtrl, arm_gripper_ctrl=ArmMsgGripperCtrl(
            f["stroke"], f["effort"], f["code"], f["set_zero"]))
    if name == "motor_enable":
        return PiperMessage(type_=ArmMsgType.PiperMsgMotorEnableDisableConfig,
                            arm_motor_enable=ArmMsgMotorEnableDisableConfig(f["motor"], f["flag"]))
    raise KeyError(name)


def main():
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("vectors.json")
    rng = random.Random(20240610)
    vectors = []

    def encode(name, fields):
        can_id, data = frame_of(build(name, fields))
        vec = {"kind": "encode", "msg": name, "fields": fields, "id": can_id, "data": data.hex()}
        if can_id in SDK_DECODES_COMMAND:
            vec["sdk_decode"] = decoded_fields(can_id, sdk_decode(can_id, data))
        vectors.append(vec)

    def rejected(name, fields, reason):
        try:
            can_id, data = frame_of(build(name, fields))
            sdk = {"sdk": "accepted", "sdk_data": data.hex()}
        except (ValueError, OverflowError) as e:
            sdk = {"sdk": type(e).__name__}
        vectors.append({"kind": "encode_rejected", "msg": name, "fields": fields, "reason": reason, **sdk})

    def decode(can_id, data):
        msg = sdk_decode(can_id, data)
        vectors.append({"kind": "decode", "id": can_id, "data": data.hex(), "sdk": decoded_fields(can_id, msg)})

    # 0x150
    for es, tr, te in [(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 8, 0), (0, 0, 7), (2, 5, 3), (0, 1, 1)]:
        encode("motion_ctrl_1", {"emergency_stop": es, "track_ctrl": tr, "teach_ctrl": te})
    for es, tr, te in [(3, 0, 0), (0xFF, 0, 0), (0, 9, 0), (0, 0, 8)]:
        rejected("motion_ctrl_1", {"emergency_stop": es, "track_ctrl": tr, "teach_ctrl": te}, "invalid_code")
    # 0x151
    base = {"ctrl_mode": 1, "move_mode": 1, "speed_percent": 50, "mit_mode": 0, "residence_time_s": 0, "installation": 0}
    for ch in [{}, {"speed_percent": 0}, {"speed_percent": 100}, {"ctrl_mode": 0, "move_mode": 0},
               {"ctrl_mode": 7, "move_mode": 5, "mit_mode": 0xFF, "residence_time_s": 255, "installation": 3},
               {"ctrl_mode": 3, "move_mode": 2, "mit_mode": 0xAD, "residence_time_s": 254, "installation": 1},
               {"ctrl_mode": 4, "move_mode": 3, "installation": 2}, {"move_mode": 4, "mit_mode": 0xAD}]:
        encode("mode_ctrl", {**base, **ch})
    for ch, why in [({"ctrl_mode": 2}, "invalid_code"), ({"ctrl_mode": 5}, "invalid_code"),
                    ({"ctrl_mode": 8}, "invalid_code"), ({"move_mode": 6}, "invalid_code"),
                    ({"speed_percent": 101}, "out_of_range"), ({"speed_percent": 255}, "out_of_range"),
                    ({"mit_mode": 1}, "invalid_code"), ({"installation": 4}, "invalid_code")]:
        rejected("mode_ctrl", {**base, **ch}, why)
    # 0x152-0x154
    edge = [0, 1, -1, I32[0], I32[1], 123456, -654321]
    for part in range(3):
        for a, b in [(0, 0), (I32[1], I32[0]), (I32[0], I32[1]), (-1, 1)] + [(rng.randint(*I32), rng.randint(*I32)) for _ in range(4)]:
            encode(f"end_pose_target_{part}", {"a": a, "b": b})
        rejected(f"end_pose_target_{part}", {"a": I32[1] + 1, "b": 0}, "int32_overflow")
        rejected(f"end_pose_target_{part}", {"a": 0, "b": I32[0] - 1}, "int32_overflow")
    # 0x155-0x157
    for part in range(3):
        ja, jb = 2 * part + 1, 2 * part + 2
        (amin, amax), (bmin, bmax) = LIMITS[ja], LIMITS[jb]
        for a, b in [(amin, bmin), (amax, bmax), (max(amin, 0) if amin <= 0 <= amax else amin, bmin if not bmin <= 0 <= bmax else 0),
                     ((amin + amax) // 2, (bmin + bmax) // 2)] + [(rng.randint(amin, amax), rng.randint(bmin, bmax)) for _ in range(4)]:
            encode(f"joint_target_{part}", {"first": a, "second": b})
        for a, b in [(amin - 1, bmin), (amax + 1, bmin), (amin, bmin - 1), (amin, bmax + 1), (I32[1], bmin), (amin, I32[0])]:
            rejected(f"joint_target_{part}", {"first": a, "second": b}, "joint_limit")
        rejected(f"joint_target_{part}", {"first": I32[1] + 1, "second": bmin}, "int32_overflow")
    # 0x159
    for s, e, c, z in [(0, 0, 0, 0), (70000, 5000, 1, 0xAE), (35000, 1000, 3, 0), (1, 1, 2, 0), (69999, 4999, 1, 0)]:
        encode("gripper_ctrl", {"stroke": s, "effort": e, "code": c, "set_zero": z})
    for s, e, c, z, why in [(70001, 0, 1, 0, "out_of_range"), (-1, 0, 1, 0, "out_of_range"),
                            (I32[1], 0, 1, 0, "out_of_range"), (0, 5001, 1, 0, "out_of_range"),
                            (0, -1, 1, 0, "out_of_range"), (0, 0, 4, 0, "invalid_code"), (0, 0, 1, 1, "invalid_code")]:
        rejected("gripper_ctrl", {"stroke": s, "effort": e, "code": c, "set_zero": z}, why)
    # 0x471
    for m in [1, 2, 3, 4, 5, 6, 7, 0xFF]:
        for fl in [1, 2]:
            encode("motor_enable", {"motor": m, "flag": fl})
    for m, fl in [(0, 2), (8, 2), (0xFE, 1), (7, 0), (7, 3)]:
        rejected("motor_enable", {"motor": m, "flag": fl}, "invalid_code")

    # Decode: the commands piper_sdk decodes, and every feedback frame.
    fixed = [bytes(8), bytes([0xFF] * 8), bytes([0x80, 0, 0, 0, 0x7F, 0xFF, 0xFF, 0xFF]),
             bytes([0x7F, 0xFF, 0xFF, 0xFF, 0x80, 0, 0, 0]), bytes(range(1, 9))]
    ids = (sorted(SDK_DECODES_COMMAND) + list(range(0x2A1, 0x2A9)) + list(range(0x251, 0x257))
           + list(range(0x261, 0x267)))
    for can_id in ids:
        for data in fixed + [bytes(rng.randrange(256) for _ in range(8)) for _ in range(6)]:
            decode(can_id, data)
    # Status codes one by one (named, unknown) and every error bit alone.
    for b in [0, 1, 2, 5, 7, 8, 0x0F, 0x10, 0xFE]:
        decode(0x2A1, bytes([b, b, b, b, b, b, 0, 0]))
    for bit in range(16):
        decode(0x2A1, bytes(6) + (1 << bit).to_bytes(2, "big"))
    for bit in range(8):
        decode(0x2A8, bytes(6) + bytes([1 << bit, 0]))
        decode(0x261 + bit % 6, bytes(5) + bytes([1 << bit, 0, 0]))

    doc = {
        "generator": "host-can/tests/piper_sdk/gen_vectors.py",
        "piper_sdk": version("piper_sdk"),
        "python_can": can.__version__,
        "units": "wire integers: 0.001 degree, 0.001 mm, 0.001 N*m, 0.001 rad/s, 0.001 A",
        "both_support": {
            "encode": ["0x150", "0x151", "0x152", "0x153", "0x154", "0x155", "0x156", "0x157", "0x159", "0x471"],
            "decode": ["0x151", "0x155", "0x156", "0x157", "0x159", "0x2A1", "0x2A2", "0x2A3", "0x2A4",
                       "0x2A5", "0x2A6", "0x2A7", "0x2A8", "0x251", "0x252", "0x253", "0x254", "0x255", "0x256",
                       "0x261", "0x262", "0x263", "0x264", "0x265", "0x266"],
        },
        "only_host_can": {
            "decode": ["0x150", "0x152", "0x153", "0x154", "0x471"],
            "encode": ["0x2A1", "0x2A2", "0x2A3", "0x2A4", "0x2A5", "0x2A6", "0x2A7", "0x2A8",
                       "0x251", "0x252", "0x253", "0x254", "0x255", "0x256",
                       "0x261", "0x262", "0x263", "0x264", "0x265", "0x266"],
        },
        "only_piper_sdk": ["0x121 light", "0x158 circular pattern", "0x15A-0x15F MIT joint control",
                           "0x422 CAN update silent mode",
                           "0x470 master/slave", "0x472 motor limit query", "0x473 motor limit feedback",
                           "0x474 motor limit set", "0x475 joint config", "0x476 instruction response",
                           "0x477 parameter query/set", "0x478 end velocity/acc feedback", "0x479 end velocity/acc set",
                           "0x47A/0x47B crash protection", "0x47C max acc feedback", "0x47D/0x47E gripper/teach pendant",
                           "0x481-0x486 joint velocity/acc feedback", "0x4AF firmware"],
        "vectors": vectors,
    }
    out.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    print(f"{len(vectors)} vectors -> {out}")


if __name__ == "__main__":
    main()
