"""What host-can's piper_sdk scripts (``sdk_drive.py``, ``sdk_quickstart.py``) share: the checks, and
opening piper_sdk's ``C_PiperInterface_V2`` on python-can's ``udp_multicast`` (the one change to a PiPER
user's program: ``CreateCanBus(GROUP, bustype="udp_multicast")`` instead of ``can0``), only inside a
loopback-only network namespace."""
import os
import sys
import time

GROUP, PORT = "239.74.163.2", 43113
TARGET_MDEG = [10000, 40000, -30000, 5000, 20000, -15000]  # inside every joint's limits


def code(v):
    """The byte of a piper_sdk enum value (or the value itself)."""
    return getattr(v, "value", v)


def check(ok, what):
    """Exits 1 with ``FAILED: what`` on stderr unless ``ok``."""
    if not ok:
        print(f"FAILED: {what}", file=sys.stderr, flush=True)
        sys.exit(1)


def wait_for(pred, timeout, what, period=0.005):
    """Polls ``pred`` every ``period`` s until true; fails the check after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(period)
    check(False, f"{what} (waited {timeout} s)")


def connect():
    """piper_sdk's interface on the emulator's group, connected (its read thread running)."""
    check(sorted(os.listdir("/sys/class/net")) == ["lo"], "not inside a loopback-only network namespace")
    from piper_sdk import C_PiperInterface_V2

    piper = C_PiperInterface_V2(GROUP, judge_flag=False, can_auto_init=False)
    piper.CreateCanBus(GROUP, bustype="udp_multicast", judge_flag=False)
    piper.ConnectPort()
    return piper
