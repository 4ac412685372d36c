#!/usr/bin/env python3
"""AgileX's own piper_sdk 0.6.2 (``C_PiperInterface_V2``) reading and commanding host-can's Rust arm
emulator (``piper-emulator``) over python-can's ``udp_multicast``. Run ONLY inside the loopback-only
network namespace the Rust test makes (``tests/piper_sdk_emulator_netns.rs``): it refuses otherwise.

The SDK is used as a PiPER user would, with one change: ``CreateCanBus(GROUP, bustype="udp_multicast")``
instead of its hard-coded socketcan. Steps, each checked against what the emulator must report:
  1. feedback arrives: joints at the emulator's start pose, status standby, no error bits;
  2. ``EnableArm(7)`` + ``ModeCtrl(0x01, 0x01, 50, 0x00)``: status CAN command mode, MOVE J;
  3. ``JointCtrl`` streamed at 100 Hz to a target: joint feedback settles on it (first order, tau
     50 ms: within 0.01 degree after 1 s), motion status "reached", and the arm's end pose
     (0x2A2-0x2A4, which the emulator computes with host-can's FK) matches the SDK's own ``GetFK``;
  4. a J5 target of 80 degrees (outside +-70; the SDK sends it unclamped): ignored, and the status
     reports J5's angle-limit bit until a valid target arrives;
  5. ``GripperCtrl``: the gripper feedback follows;
  6. ``EmergencyStop(0x01)``: status "emergency stop", targets ignored; ``EmergencyStop(0x02)`` resumes;
  7. command-to-feedback latency: time from ``JointCtrl`` of a new J1 target to the first joint
     feedback that moved (20 steps).
Prints one JSON line with the measurements; exits non-zero with the failed check on stderr.
"""
import json
import statistics
import time

from sdk_common import TARGET_MDEG, check, code, connect, wait_for

START_DEG = [0.0, 30.0, -45.0, 0.0, 15.0, 0.0]  # piper-emulator's default start pose


def main():
    piper = connect()
    piper.EnableFkCal()
    joints = lambda: piper.GetArmJointMsgs().joint_state  # noqa: E731
    mdeg = lambda: [getattr(joints(), f"joint_{i}") for i in range(1, 7)]  # noqa: E731
    status = lambda: piper.GetArmStatus().arm_status  # noqa: E731
    out = {}
    try:
        # 1. Feedback.
        wait_for(lambda: piper.GetArmJointMsgs().time_stamp > 0 and piper.GetArmStatus().time_stamp > 0, 5,
                 "joint and status feedback")
        time.sleep(0.1)
        check(mdeg() == [round(d * 1000) for d in START_DEG], f"start pose {mdeg()}")
        check(code(status().ctrl_mode) == 0x00, f"standby at power-up, got {status().ctrl_mode}")
        check(status().err_code == 0, f"no error bits, got {status().err_code:#x}")
        # 2. Enable + mode.
        piper.EnableArm(7)
        piper.ModeCtrl(0x01, 0x01, 50, 0x00)
        wait_for(lambda: code(status().ctrl_mode) == 0x01 and code(status().mode_feed) == 0x01, 2,
                 "CAN command mode + MOVE J in the status")
        # 3. Joint targets, streamed as SDK users do.
        t0 = time.monotonic()
        trace = []
        while time.monotonic() - t0 < 1.2:
            piper.JointCtrl(*TARGET_MDEG)
            trace.append((time.monotonic() - t0, mdeg()[0]))
            time.sleep(0.01)
        final = mdeg()
        err = max(abs(a - b) for a, b in zip(final, TARGET_MDEG))
        check(err <= 10, f"joints settled on the target within 0.01 degree: {final} vs {TARGET_MDEG}")
        # First order towards the target: J1 never moves away, never overshoots.
        j1 = [v for _, v in trace]
        check(all(b >= a for a, b in zip(j1, j1[1:])) and max(j1) <= TARGET_MDEG[0], f"J1 monotone {j1[:8]}...")
        # About 63 % of the way one time constant (50 ms) after the first move.
        moved = next(t for t, v in trace if v > 0)
        at_tau = next(v for t, v in trace if t >= moved + 0.05)
        check(0.35 <= at_tau / TARGET_MDEG[0] <= 0.9, f"J1 at one time constant: {at_tau} of {TARGET_MDEG[0]}")
        wait_for(lambda: code(status().motion_status) == 0x00, 1, "motion status 'reached'")
        # End pose feedback (emulator: host-can's FK) against piper_sdk's own FK of the joint feedback.
        time.sleep(0.05)
        ep = piper.GetArmEndPoseMsgs().end_pose
        sdk_fk = piper.GetFK("feedback")[5]
        ours = [ep.X_axis / 1000, ep.Y_axis / 1000, ep.Z_axis / 1000, ep.RX_axis / 1000, ep.RY_axis / 1000,
                ep.RZ_axis / 1000]
        fk_err = max(abs(a - b) for a, b in zip(ours, sdk_fk))
        check(fk_err <= 0.0015, f"end pose feedback {ours} vs piper_sdk GetFK {sdk_fk}")
        out["end_pose_mm_deg"] = ours
        out["end_pose_vs_sdk_fk_max_error"] = fk_err
        # 4. Outside J5's limits: the SDK sends it, the arm refuses and says so.
        bad = list(TARGET_MDEG)
        bad[4] = 80000
        piper.JointCtrl(*bad)
        wait_for(lambda: status().err_status.joint_5_angle_limit, 1, "J5 angle-limit bit after an 80 degree target")
        time.sleep(0.05)
        check(abs(mdeg()[4] - TARGET_MDEG[4]) <= 10, f"J5 stayed at {mdeg()[4]}")
        piper.JointCtrl(*TARGET_MDEG)
        wait_for(lambda: not status().err_status.joint_5_angle_limit, 1, "the limit bit clears on a valid target")
        # 5. Gripper.
        piper.GripperCtrl(30000, 1000, 0x01, 0)
        wait_for(lambda: abs(piper.GetArmGripperMsgs().gripper_state.grippers_angle - 30000) <= 10, 2,
                 "gripper at 30 mm")
        # 6. Emergency stop and resume.
        piper.EmergencyStop(0x01)
        wait_for(lambda: code(status().arm_status) == 0x01, 1, "status 'emergency stop'")
        held = mdeg()
        for _ in range(20):
            piper.JointCtrl(0, 30000, -45000, 0, 15000, 0)
            time.sleep(0.01)
        check(mdeg() == held, f"targets ignored in emergency stop: {mdeg()} vs {held}")
        piper.EmergencyStop(0x02)
        wait_for(lambda: code(status().arm_status) == 0x00, 10, "status normal after resume")
        # 7. Command-to-feedback latency: a new J1 target each step, time to the first moved feedback.
        lat = []
        for k in range(20):
            target = TARGET_MDEG[0] + (2000 if k % 2 == 0 else -2000)
            rest = TARGET_MDEG[1:]
            # At rest first: the same J1 over 30 ms (the first-order approach ends in 0.001-degree steps).
            before = None
            while before != joints().joint_1:
                before = joints().joint_1
                time.sleep(0.03)
            sent = time.perf_counter()
            piper.JointCtrl(target, *rest)
            while joints().joint_1 == before:
                # A functional bound, not a speed claim: the latency itself is measured and printed.
                if time.perf_counter() - sent > 10:
                    check(False, "no feedback moved within 10 s of a command")
                time.sleep(0.0001)
            lat.append((time.perf_counter() - sent) * 1e3)
            wait_for(lambda: abs(joints().joint_1 - target) <= 5, 10, "J1 settled")
        lat.sort()
        out["command_to_feedback_ms"] = {"p50": statistics.median(lat), "max": lat[-1], "min": lat[0], "n": len(lat)}
        out["joints_mdeg"] = mdeg()
        out["can_fps"] = piper.GetCanFps()
        print(json.dumps(out), flush=True)
    finally:
        piper.DisconnectPort()


if __name__ == "__main__":
    main()
