"""A loopback UR controller emulator for rehearsing and testing the ur_rtde driver without a robot.

RTDE on 30004, dashboard on 29999, script on 30003 and the Robotiq URCap's gripper socket on 63352 of
one 127.0.0.0/8 address; it follows the
register handshake of ur_rtde's control script (``robot.emulator.controller``), integrates the
commanded joints, records what it received and injects faults (``robot.emulator.testing``).
"""

from __future__ import annotations

import sys


def serve_forever(host: str = "127.0.0.1", controller: str = "cb3") -> int:
    """Run the emulator in the foreground until Ctrl-C (``flinglab emulate-ur --host``)."""
    # Imported here so that ``python -m robot.emulator.server`` does not find it imported already.
    from robot.emulator.server import EmulatorServer, ask_for_realtime, check_loopback

    try:
        server = EmulatorServer(check_loopback(host), controller, record_limit=1000)  # nobody reads it
    except (OSError, ValueError) as e:
        print(f"flinglab emulate-ur: {e}", file=sys.stderr)
        return 2
    hz = round(1.0 / server.model.period_s)
    scheduling = ask_for_realtime()
    print(f"UR controller emulator ({controller}, {hz} Hz) on {server.host}: RTDE 30004, dashboard 29999, "
          f"script 30003, Robotiq gripper 63352; {scheduling}. Ctrl-C stops it.", flush=True)
    try:
        server.serve()
    except KeyboardInterrupt:
        server.close()
    return 0
