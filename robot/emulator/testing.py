"""Test fixture: the UR controller emulator in its own process (ur_rtde's constructors hold the GIL, so
the server cannot share the client's process), driven through JSON lines on the child's stdin/stdout.

    with EmulatorProcess("127.0.0.5", controller="e-series") as emu:
        ...  # connect ur_rtde / UR5Arm to 127.0.0.5
        emu.inject("protective_stop")
        rec = emu.received()  # commands, servo targets (with arrival times), scripts, dashboard, events

The RTDE ports are fixed, so each emulator needs its own loopback address; ``host=None`` picks a
free one in 127.1.0.0/16 (``.host`` says which), so tests can run side by side.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import select
import socket
import subprocess
import sys
import threading
import time

from robot.emulator.server import RTDE_PORT, check_loopback


class EmulatorError(RuntimeError):
    """The emulator process did not start, died, or refused a request."""


class EmulatorProcess:
    """Context manager around one emulator process on ``host`` (a 127.0.0.0/8 address)."""

    def __init__(self, host: str | None = None, controller: str = "cb3", *, unlock_delay_s: float = 5.0,
                 q0_rad: tuple[float, ...] | None = None, gripper_object: bool = False,
                 start_timeout_s: float = 15.0, realtime: bool = True) -> None:
        self.host = check_loopback(host) if host is not None else _free_loopback_host()
        if controller not in ("cb3", "e-series"):
            raise ValueError(f"controller must be 'cb3' or 'e-series', got {controller!r}")
        self.controller = controller
        # SCHED_FIFO (where allowed), below the UR5 driver's: a controller's own CPU (server.ask_for_realtime)
        self.realtime = realtime
        self._options = {"unlock_delay_s": unlock_delay_s, "q0_rad": q0_rad, "gripper_object": gripper_object}
        self._start_timeout_s = start_timeout_s
        self._proc = None
        self._lock = threading.Lock()
        self.period_s: float | None = None

    def __enter__(self) -> EmulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        options = {k: v for k, v in self._options.items() if v is not None}
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "robot.emulator.server", "--host", self.host,
             "--controller", self.controller, "--options", json.dumps(options),
             *(["--realtime"] if self.realtime else [])],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=_repo_root(), bufsize=0)
        self._buf = bytearray()
        try:
            status, info = self._read_reply(self._start_timeout_s)
        except EmulatorError as e:
            self.stop()
            raise EmulatorError(f"emulator on {self.host} did not start: {e}") from None
        if status != "ready":
            self.stop()
            raise EmulatorError(f"emulator on {self.host} failed to start: {info}")
        self.period_s = info["period_s"]

    def _read_reply(self, timeout_s: float) -> list:
        fd = self._proc.stdout.fileno()
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise EmulatorError(f"no answer within {timeout_s} s")
            data = os.read(fd, 1 << 20)
            if not data:
                raise EmulatorError(f"the emulator process exited (code {self._proc.poll()})")
            self._buf += data
        line, _, rest = bytes(self._buf).partition(b"\n")
        self._buf = bytearray(rest)
        return json.loads(line)

    def _call(self, op: str, *args, timeout_s: float = 10.0, **kwargs):
        if self._proc is None:
            raise EmulatorError("emulator is not running")
        with self._lock:
            try:
                self._proc.stdin.write(json.dumps([op, args, kwargs]).encode() + b"\n")
                status, value = self._read_reply(timeout_s)
            except (BrokenPipeError, OSError) as e:
                raise EmulatorError(f"emulator on {self.host} is gone ({e})") from e
        if status != "ok":
            raise EmulatorError(f"emulator on {self.host} refused {op!r}: {value}")
        return value

    def inject(self, kind: str, **kw) -> None:
        """``protective_stop``, ``emergency_stop``, ``release_emergency_stop``, ``drop_connection``
        (``refuse_s``: refuse new connections that long), ``speed_scaling`` (``value`` in [0, 1]),
        ``late_cycles`` (``count``, ``delay_s``), ``stop_program``; the gripper's: ``gripper_object``
        (``present``: an object between the jaws or not, ``contact_position``), ``gripper_fault``
        (``code``, a Robotiq gFLT such as 0x0E), ``drop_gripper`` (``refuse_s``)."""
        self._call("inject", kind, **kw)

    def received(self) -> dict:
        return self._call("received")

    def counts(self) -> dict:
        """How many entries each part of the record holds (cheap to poll, unlike ``received``)."""
        return self._call("counts")

    def state(self) -> dict:
        return self._call("state")

    def clear(self) -> None:
        self._call("clear")

    def stop(self) -> None:
        if self._proc is None:
            return
        with contextlib.suppress(EmulatorError):
            self._call("stop", timeout_s=3.0)
        for stream in (self._proc.stdin, self._proc.stdout):
            with contextlib.suppress(OSError):
                stream.close()
        try:
            self._proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(2.0)
        self._proc = None


def _free_loopback_host() -> str:
    """A random 127.1.x.y whose RTDE port is free now (another process may still take it first)."""
    rng = random.Random()
    for _ in range(50):
        host = f"127.1.{rng.randrange(256)}.{rng.randrange(1, 255)}"
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, RTDE_PORT))
            except OSError:
                continue
        return host
    raise EmulatorError("found no free loopback address for the emulator in 127.1.0.0/16")


def _repo_root() -> str:
    return os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
