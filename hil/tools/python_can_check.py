#!/usr/bin/env python3
"""Interoperability check: python-can's `slcan` interface talks to `hilbench emulate`.

    python3 hil/tools/python_can_check.py HOST:PORT

Connects with python-can (`interface="slcan"`, `channel="socket://HOST:PORT"`), which sends its
own open sequence (`C`, `S6`, an empty line, `O` twice), and reads frames for a second. It passes when
the emulator's arm status report (ids 0x180-0x186, sent at 100 Hz whether or not a controller
runs) comes through decoded by python-can: every id of the report, classic 8-byte frames.
"""
import sys
import time

import can


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    bus = can.Bus(interface="slcan", channel=f"socket://{sys.argv[1]}", bitrate=500000, sleep_after_open=0.2)
    try:
        seen = {}
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            msg = bus.recv(timeout=0.1)
            if msg is None:
                continue
            seen[msg.arbitration_id] = seen.get(msg.arbitration_id, 0) + 1
            if msg.arbitration_id in range(0x180, 0x187) and msg.dlc != 8:
                print(f"python-can: id 0x{msg.arbitration_id:03x} has DLC {msg.dlc}, expected 8")
                return 1
    finally:
        bus.shutdown()
    report = ", ".join(f"0x{i:03x}: {n}" for i, n in sorted(seen.items()))
    print(f"python-can received {sum(seen.values())} frames ({report})")
    missing = [i for i in range(0x180, 0x187) if seen.get(i, 0) < 50]
    if missing:
        print("python-can: too few arm status frames on " + ", ".join(f"0x{i:03x}" for i in missing))
        return 1
    print("python-can interop: PASS")
    return 0


if __name__ == "__main__":
    sys.exit(main())
