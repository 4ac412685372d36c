#!/usr/bin/env python3
"""python-can side of host-can's udp_multicast interop test; run ONLY inside the loopback-only network
namespace the Rust test makes (tests/udp_multicast_netns.rs).

Protocol on stdout, one line each:
  1. "ready piper=0|1" once the bus is open.
  2. A JSON list [[id, data_hex, is_extended_id, dlc, is_error_frame], ...] of every frame received
     until the 0x7FF "END" frame (own frames included, which python-can does not filter: the Rust side
     sends nothing after END, so none can appear here).
Then it sends, in order: every received frame back with its data reversed, a 29-bit frame, an error
frame reporting bus-off (class 0x40), one reporting a restart (0x100), a remote frame, piper_sdk's
own encoding of a J1/J2 target of 10 and 45 degrees (when piper_sdk is installed), and "END".
"""
import json
import sys
import time

import can

GROUP, PORT = "239.74.163.2", 43113


def main():
    try:
        from piper_sdk.piper_msgs.msg_v2 import ArmMsgJointCtrl, ArmMsgType, PiperMessage
        from piper_sdk.protocol.protocol_v2 import C_PiperParserV2
        piper = True
    except ImportError:
        piper = False
    bus = can.Bus(interface="udp_multicast", channel=GROUP, port=PORT)
    try:
        print(f"ready piper={int(piper)}", flush=True)
        got = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            m = bus.recv(0.2)
            if m is None:
                continue
            if m.arbitration_id == 0x7FF and bytes(m.data) == b"END":
                break
            got.append(m)
        else:
            print("timeout waiting for END", file=sys.stderr)
            sys.exit(2)
        print(json.dumps([[m.arbitration_id, bytes(m.data).hex(), m.is_extended_id, m.dlc, m.is_error_frame]
                          for m in got]), flush=True)
        for m in got:
            bus.send(can.Message(arbitration_id=m.arbitration_id, data=bytes(reversed(m.data)), is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x1ABCDE, data=b"\x01", is_extended_id=True))
        bus.send(can.Message(arbitration_id=0x040, data=bytes(8), is_error_frame=True, is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x100, data=bytes(8), is_error_frame=True, is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=0, is_extended_id=False))
        if piper:
            msg = PiperMessage(type_=ArmMsgType.PiperMsgJointCtrl_12, arm_joint_ctrl=ArmMsgJointCtrl(10000, 45000))
            frame = can.Message(is_extended_id=False)
            C_PiperParserV2().EncodeMessage(msg, frame)
            bus.send(can.Message(arbitration_id=frame.arbitration_id, data=bytes(frame.data), is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x7FF, data=b"END", is_extended_id=False))
    finally:
        bus.shutdown()


if __name__ == "__main__":
    main()
