#!/usr/bin/env python3
"""piper_sdk 0.6.2's documented first program, run against host-can's ``piper-emulator`` over python-can's
``udp_multicast``. Run ONLY inside the loopback-only network namespace the Rust test makes
(``tests/piper_sdk_emulator_netns.rs``): it refuses otherwise.

The sequence is piper_sdk's own (its ``demo/V2/piper_ctrl_enable.py``, ``piper_ctrl_joint.py``,
``piper_ctrl_gripper.py``, ``piper_read_low_msg.py``, ``piper_ctrl_disable.py``), with one change:
``CreateCanBus(GROUP, bustype="udp_multicast")`` instead of ``can0``. What each step does on a real arm,
per piper_sdk's source, and what is checked here:

  1. ``ConnectPort()``, then ``while not piper.EnablePiper(): time.sleep(0.01)``. ``EnablePiper()`` reads
     ``GetArmEnableStatus()`` (bit 6 "driver enable status" of byte 5 of each low-speed driver frame
     0x261-0x266, ``ArmMsgFeedbackLowSpd``), sends 0x471 (motor 7, enable) and returns whether all six
     were enabled: on an arm it returns True after a few tries. Checked: True within 500 tries, and
     ``GetArmEnableStatus()`` all True.
  2. ``MotionCtrl_2(0x01, 0x01, 100, 0x00)`` (0x151: CAN command mode, MOVE J, 100 %), ``JointCtrl`` and
     ``GripperCtrl(50000, 1000, 0x01, 0)`` every 5 ms as ``piper_ctrl_joint.py`` does. Checked: 0x2A1
     reports CAN command mode + MOVE J, the joints (0x2A5-0x2A7) reach the target within 0.01 degree,
     the gripper (0x2A8) reaches 50 mm and reports itself enabled.
  3. Reading, as ``piper_read_*.py`` do: ``GetArmJointMsgs()``, ``GetArmEndPoseMsgs()`` (0x2A2-0x2A4, equal
     to piper_sdk's own ``GetFK`` of the joint feedback within 0.0015 mm / degree),
     ``GetArmLowSpdInfoMsgs()``: voltage 24.0 V, temperatures, bus current, every enable bit set; 0x261
     every 25 ms (40 Hz: the median gap of the kernel's receive times, 22..28 ms).
  4. What the firmware refuses (piper_sdk's ``ArmMsgMotionCtrl_2`` and ``ArmMsgGripperCtrl`` raise
     ``ValueError`` before sending these, so they go raw through a second python-can bus, as another
     tool on the bus could send them): 0x151 with control mode 0x02 (teaching), move mode 0x07, speed
     101 %: the mode in 0x2A1 stays; a valid raw 0x151 (MOVE P) then shows the raw path works.
     ``GripperCtrl(80000, ...)`` (80 mm: piper_sdk sends it, its gripper limit being off by default)
     and a raw effort of 5.001 N*m: the gripper stays and 0x2A8 reports ``driver_error_status`` until
     ``GripperCtrl(..., 0x03, 0)`` (enable and clear errors); ``GripperCtrl(0, 1000, 0x00, 0)`` (disable):
     ``driver_enable_status`` drops.
  5. ``while piper.DisablePiper(): time.sleep(0.01)``: ``DisablePiper()`` reads the same enable bits,
     sends 0x471 (motor 7, disable) and returns whether any was still enabled: False once all six report
     disabled. Checked: it ends within 500 tries, ``GetArmEnableStatus()`` all False, and joint targets
     no longer move the arm. (A real arm's cut motors may let it fall; the emulator has no gravity.)
  6. The emulator's bus-fault behaviour, which is NOT a real CAN controller's (host-can/README.md, "The
     emulator"): an error frame from any peer that reports error-passive (class 0x004, data[1] 0x20)
     changes nothing; one that reports bus-off (class 0x040) makes the emulator's transport refuse every
     send (the joint feedback stops); one that reports "restarted" (class 0x100) lets it send again.
Prints one JSON line with the measurements; exits non-zero with the failed check on stderr.
"""
import json
import time

import can
from sdk_common import GROUP, PORT, TARGET_MDEG, check, code, connect, wait_for

TRIES = 500


def main():
    piper = connect()
    raw = can.Bus(interface="udp_multicast", channel=GROUP, port=PORT)

    def send_raw(can_id, data, error=False):
        raw.send(can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False, is_error_frame=error))

    status = lambda: piper.GetArmStatus().arm_status  # noqa: E731
    joints = lambda: piper.GetArmJointMsgs().joint_state  # noqa: E731
    mdeg = lambda: [getattr(joints(), f"joint_{i}") for i in range(1, 7)]  # noqa: E731
    gripper = lambda: piper.GetArmGripperMsgs().gripper_state  # noqa: E731
    out = {}
    try:
        # 1. The enable loop of piper_ctrl_enable.py, bounded.
        time.sleep(0.1)
        tries = 0
        while not piper.EnablePiper():
            tries += 1
            check(tries < TRIES, f"EnablePiper() still False after {TRIES} tries: {piper.GetArmEnableStatus()}")
            time.sleep(0.01)
        out["enable_piper_tries"] = tries
        check(piper.GetArmEnableStatus() == [True] * 6, f"GetArmEnableStatus {piper.GetArmEnableStatus()}")
        # 2. piper_ctrl_joint.py's loop: MotionCtrl_2 + JointCtrl + GripperCtrl every 5 ms.
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            piper.MotionCtrl_2(0x01, 0x01, 100, 0x00)
            piper.JointCtrl(*TARGET_MDEG)
            piper.GripperCtrl(50000, 1000, 0x01, 0)
            time.sleep(0.005)
        st = status()
        check(code(st.ctrl_mode) == 0x01 and code(st.mode_feed) == 0x01, f"CAN command + MOVE J, got {st}")
        # Functional bounds (a busy machine slows every process here), not speed claims.
        wait_for(lambda: max(abs(a - b) for a, b in zip(mdeg(), TARGET_MDEG)) <= 10, 5,
                 f"joints at the target within 0.01 degree: {mdeg()} vs {TARGET_MDEG}")
        wait_for(lambda: abs(gripper().grippers_angle - 50000) <= 10, 5, "gripper at 50 mm")
        g = gripper()
        check(g.foc_status.driver_enable_status and not g.foc_status.driver_error_status, f"gripper status {g}")
        # 3. Read joints, end pose, low-speed driver feedback.
        piper.EnableFkCal()
        time.sleep(0.1)
        ep = piper.GetArmEndPoseMsgs().end_pose
        ours = [ep.X_axis / 1000, ep.Y_axis / 1000, ep.Z_axis / 1000, ep.RX_axis / 1000, ep.RY_axis / 1000,
                ep.RZ_axis / 1000]
        fk_err = max(abs(a - b) for a, b in zip(ours, piper.GetFK("feedback")[5]))
        check(fk_err <= 0.0015, f"end pose {ours} vs piper_sdk GetFK")
        out["end_pose_vs_sdk_fk_max_error"] = fk_err
        time.sleep(0.5)  # piper_sdk's rate estimate settles
        low = piper.GetArmLowSpdInfoMsgs()
        motors = [getattr(low, f"motor_{i}") for i in range(1, 7)]
        for i, m in enumerate(motors, 1):
            check(m.can_id == 0x260 + i, f"motor_{i} came from {m.can_id:#x}")
            check(m.vol == 240 and m.foc_temp == 30 and m.motor_temp == 30 and m.bus_current == 200,
                  f"motor_{i} readings {m}")
            check(m.foc_status.driver_enable_status and not m.foc_status.driver_error_status, f"motor_{i} {m}")
        # The rate, from the kernel's receive times of 0x261 on the second bus (piper_sdk's own estimate,
        # ``Hz``, counts what its Python reader got through, which falls behind when the machine is busy).
        while raw.recv(0) is not None:
            pass
        stamps, deadline = [], time.monotonic() + 1.0
        while time.monotonic() < deadline:
            m = raw.recv(0.05)
            if m is not None and m.arbitration_id == 0x261:
                stamps.append(m.timestamp)
        gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
        check(len(gaps) >= 10, f"0x261 frames in 1 s: {len(stamps)}")
        period_ms = 1000 * gaps[len(gaps) // 2]
        check(22 <= period_ms <= 28, f"low-speed feedback every 25 ms (40 Hz): median {period_ms:.1f} ms")
        out["low_speed_period_ms_median"] = period_ms
        out["low_speed_hz_piper_sdk"] = low.Hz  # printed, not checked
        out["can_fps"] = piper.GetCanFps()  # all frames/s as piper_sdk counts them (printed, not checked)
        # 4. What the firmware refuses.
        for ctrl, move, speed in [(0x02, 0x01, 50), (0x01, 0x07, 50), (0x01, 0x01, 101)]:
            send_raw(0x151, [ctrl, move, speed, 0, 0, 0, 0, 0])
            time.sleep(0.05)
            st = status()
            check(code(st.ctrl_mode) == 0x01 and code(st.mode_feed) == 0x01,
                  f"0x151 ({ctrl:#x}, {move:#x}, {speed}) refused: status {st}")
        send_raw(0x151, [0x01, 0x00, 50, 0, 0, 0, 0, 0])
        wait_for(lambda: code(status().mode_feed) == 0x00, 1, "a valid raw 0x151 (MOVE P) is taken")
        piper.MotionCtrl_2(0x01, 0x01, 100, 0x00)
        wait_for(lambda: code(status().mode_feed) == 0x01, 1, "back to MOVE J")
        piper.GripperCtrl(80000, 1000, 0x01, 0)
        wait_for(lambda: gripper().foc_status.driver_error_status, 1, "driver error after an 80 mm stroke")
        time.sleep(0.2)
        check(abs(gripper().grippers_angle - 50000) <= 10, f"gripper stayed, got {gripper().grippers_angle}")
        piper.GripperCtrl(50000, 1000, 0x03, 0)
        wait_for(lambda: not gripper().foc_status.driver_error_status, 1, "0x03 clears the gripper error")
        send_raw(0x159, list((20000).to_bytes(4, "big")) + list((5001).to_bytes(2, "big")) + [0x01, 0x00])
        wait_for(lambda: gripper().foc_status.driver_error_status, 1, "driver error after a 5.001 N*m effort")
        time.sleep(0.2)
        check(abs(gripper().grippers_angle - 50000) <= 10, f"gripper stayed, got {gripper().grippers_angle}")
        piper.GripperCtrl(0, 1000, 0x00, 0)
        wait_for(lambda: not gripper().foc_status.driver_enable_status, 1, "GripperCtrl 0x00 disables the gripper")
        # 5. piper_ctrl_disable.py's loop, bounded.
        tries = 0
        while piper.DisablePiper():
            tries += 1
            check(tries < TRIES, f"DisablePiper() still True after {TRIES} tries: {piper.GetArmEnableStatus()}")
            time.sleep(0.01)
        out["disable_piper_tries"] = tries
        check(piper.GetArmEnableStatus() == [False] * 6, f"GetArmEnableStatus {piper.GetArmEnableStatus()}")
        held = mdeg()
        for _ in range(40):
            piper.JointCtrl(0, 30000, -45000, 0, 15000, 0)
            time.sleep(0.005)
        check(mdeg() == held, f"disabled motors ignore targets: {mdeg()} vs {held}")
        # 6. Bus faults as the emulator models them. piper_sdk's time_stamp is the kernel's receive time
        # (python-can's SO_TIMESTAMPNS, wall clock), so a backlog in piper_sdk's reader does not blur it.
        stamp = lambda: piper.GetArmJointMsgs().time_stamp  # noqa: E731
        sent = time.time()
        send_raw(0x004, [0, 0x20, 0, 0, 0, 0, 0, 0], error=True)
        wait_for(lambda: stamp() > sent + 0.1, 2, "feedback goes on after a peer's error-passive report")
        sent = time.time()
        send_raw(0x040, bytes(8), error=True)
        time.sleep(0.5)
        # Frames already on their way when the emulator took the error frame (it steps every 1 ms).
        check(stamp() < sent + 0.1, f"no feedback after a peer's bus-off report: {stamp() - sent:.3f} s after it")
        sent = time.time()
        send_raw(0x100, bytes(8), error=True)
        wait_for(lambda: stamp() > sent, 2, "feedback again after a 'restarted' report")
        print(json.dumps(out), flush=True)
    finally:
        raw.shutdown()
        piper.DisconnectPort()


if __name__ == "__main__":
    main()
