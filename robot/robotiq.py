"""A Robotiq 2F-85 / 2F-140 / Hand-E through the Robotiq URCap's ASCII socket on the UR controller
(port 63352): one ``GET VAR`` or ``SET VAR value [VAR value ...]`` per line, answered ``VAR value`` or
``ack``.  Variables (Robotiq's register names): ACT activate, GTO go to, POS requested position (SET)
or actual position (GET), PRE the echo of the requested position, SPE speed, FOR force (0-255 each),
STA activation status (3 = active), OBJ object detection, FLT fault code.

Object detection (OBJ): 0 fingers moving, 1 stopped by contact while opening, 2 stopped by contact
while closing (the garment is pinched), 3 at the requested position: no object, or the object was
lost — after a slip the fingers go on closing to the requested position, so a lost garment reads 3.

Why not a library: pyrobotiqgripper (3.3) talks Modbus RTU/TCP to the gripper itself (pymodbus,
pyserial), not the URCap socket.  pyRobotiqUR (0.2) speaks this protocol but reads each reply with one
``recv(1024)`` (no line framing), keeps a dead socket after a drop (every later call fails until the
object is rebuilt) and waits for activation and for the end of a motion without a deadline, so a
dropped socket or a faulted gripper hangs the caller.  This client frames replies by line, has a
timeout on every reply and a deadline on every wait, reports faults in words, and after a drop
reconnects on the next call.

Activation moves the fingers (the gripper opens fully to find its stroke), so the client activates only
at connect and only a gripper that is not active yet; it never re-activates on its own after a
reconnect — a gripper that needs it reads ``activated=False`` and the executor refuses to move.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from dataclasses import dataclass

from robot.gripper import POSITION_CLOSED, GripperError, GripperState

ROBOTIQ_PORT = 63352

STA_ACTIVE = 3
OBJ_MOVING, OBJ_CONTACT_OPENING, OBJ_CONTACT_CLOSING, OBJ_AT_POSITION = 0, 1, 2, 3

# gFLT (Robotiq 2F-85/140 and Hand-E manuals, section 4.8).  0x05-0x07: minor, cleared by the next
# valid command; 0x08 and above: major, cleared only by a reset and re-activation.
FAULTS = {
    0x05: "action delayed: the activation must complete first",
    0x07: "the activation bit must be set before a motion",
    0x08: "maximum operating temperature exceeded (>= 85 C); let it cool below 80 C",
    0x09: "no communication for at least 1 s",
    0x0A: "under the minimum operating voltage",
    0x0B: "automatic release in progress",
    0x0C: "internal processor fault",
    0x0D: "activation fault: check for interference or another error",
    0x0E: "overcurrent triggered",
    0x0F: "automatic release completed",
}


def fault_text(code: int) -> str:
    """The fault in words, "" for 0."""
    if code == 0:
        return ""
    return f"0x{code:02X} {FAULTS.get(code, 'unknown fault code')}"


@dataclass(frozen=True)
class RobotiqModel:
    name: str
    stroke_mm: float  # finger opening at position 0


MODELS = {"2f-85": RobotiqModel("2F-85", 85.0), "2f-140": RobotiqModel("2F-140", 140.0),
          "hand-e": RobotiqModel("Hand-E", 50.0)}


@dataclass(frozen=True)
class RobotiqConfig:
    """How the client talks to the URCap and how hard the fingers pinch."""

    model: str = "2f-85"
    port: int = ROBOTIQ_PORT
    timeout_s: float = 2.0  # connecting, and each reply
    move_timeout_s: float = 5.0  # an open or close must end within this (2F-140 at low speed: ~2 s)
    activate_timeout_s: float = 10.0  # activation sweeps the whole stroke
    poll_s: float = 0.02
    speed: int = 255  # 0-255
    force: int = 150  # 0-255; enough to hold a garment through a 3 rad/s fling

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"Robotiq model {self.model!r} is not one of {', '.join(MODELS)}")
        if not 0 < self.port < 65536:
            raise ValueError(f"port must be 1-65535, got {self.port!r}")
        for name in ("timeout_s", "move_timeout_s", "activate_timeout_s", "poll_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RobotiqConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("speed", "force"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 0 <= value <= 255):
                raise ValueError(f"RobotiqConfig.{name} must be a whole number 0-255, got {value!r}")


class RobotiqGripper:
    """``robot.gripper.Gripper`` over the URCap socket of the UR controller at ``host``."""

    controllable = True

    def __init__(self, host: str, config: RobotiqConfig | None = None, *, connect: bool = True) -> None:
        if not isinstance(host, str) or not host:
            raise ValueError(f"host must be the UR controller's address, got {host!r}")
        self.host = host
        self.config = config or RobotiqConfig()
        self.model = MODELS[self.config.model]
        self._sock: socket.socket | None = None
        self._buf = bytearray()
        self._lock = threading.Lock()  # one request/reply at a time (console and robot threads)
        if connect:
            self.connect()

    @property
    def name(self) -> str:
        return f"Robotiq {self.model.name} at {self.host}:{self.config.port}"

    # -- connection ---------------------------------------------------------------------------------
    def connect(self) -> None:
        """Connect, and activate the gripper if it is not active yet (this moves the fingers)."""
        with self._lock:
            if self._sock is None:
                self._open_socket()
        if self._get("STA") != STA_ACTIVE:
            self.activate()

    def _open_socket(self) -> None:
        try:
            self._sock = socket.create_connection((self.host, self.config.port), self.config.timeout_s)
        except OSError as exc:
            raise GripperError(f"{self.name}: cannot connect ({exc}); is the Robotiq URCap installed and "
                               "the gripper enabled in the installation?") from exc
        self._sock.settimeout(self.config.timeout_s)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf.clear()

    def disconnect(self) -> None:
        with self._lock:
            self._drop()

    def _drop(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        self._sock = None
        self._buf.clear()

    def _request(self, line: str) -> str:
        """Send one line, return the reply line.  A socket found dead is replaced once (the URCap may
        have restarted); a reply that does not come in ``timeout_s`` is an error at once."""
        with self._lock:
            for attempt in (0, 1):
                fresh = self._sock is None
                if fresh:
                    self._open_socket()
                try:
                    self._sock.sendall(line.encode("ascii") + b"\n")
                    return self._read_line()
                except TimeoutError as exc:
                    self._drop()
                    raise GripperError(f"{self.name}: no reply to {line!r} within {self.config.timeout_s} s"
                                       ) from exc
                except (ConnectionError, OSError) as exc:
                    self._drop()
                    if fresh or attempt:
                        raise GripperError(f"{self.name}: connection lost during {line!r} ({exc})") from exc
        raise AssertionError("unreachable")

    def _read_line(self) -> str:
        while b"\n" not in self._buf:
            data = self._sock.recv(4096)
            if not data:
                raise ConnectionError("the controller closed the connection")
            self._buf += data
        line, _, rest = bytes(self._buf).partition(b"\n")
        self._buf[:] = rest
        return line.decode("ascii", errors="replace").strip()

    def _get(self, var: str) -> int:
        reply = self._request(f"GET {var}")
        parts = reply.split()
        if len(parts) != 2 or parts[0] != var:
            raise GripperError(f"{self.name}: unexpected reply {reply!r} to GET {var}")
        try:
            return int(parts[1])
        except ValueError:
            raise GripperError(f"{self.name}: unexpected reply {reply!r} to GET {var}") from None

    def _set(self, **values: int) -> None:
        line = "SET " + " ".join(f"{k} {int(v)}" for k, v in values.items())
        reply = self._request(line)
        if reply != "ack":
            raise GripperError(f"{self.name}: {line!r} refused (reply {reply!r})")

    # -- the Gripper interface ----------------------------------------------------------------------
    def state(self) -> GripperState:
        sta, obj, flt, pos = (self._get(v) for v in ("STA", "OBJ", "FLT", "POS"))
        active = sta == STA_ACTIVE
        return GripperState(position=pos, object_held=active and obj == OBJ_CONTACT_CLOSING,
                            moving=active and obj == OBJ_MOVING, fault=fault_text(flt), activated=active,
                            opening_mm=self.model.stroke_mm * (1.0 - pos / POSITION_CLOSED))

    def open(self) -> GripperState:
        return self._move(0)

    def close(self) -> GripperState:
        return self._move(POSITION_CLOSED)

    def activate(self) -> None:
        """Reset and activate (clears a major fault).  The fingers sweep their stroke: whatever they
        hold falls."""
        self._set(ACT=0)
        self._set(ACT=1)
        deadline = time.monotonic() + self.config.activate_timeout_s
        while True:
            sta, flt = self._get("STA"), self._get("FLT")
            if sta == STA_ACTIVE:
                return
            if flt >= 0x08:
                raise GripperError(f"{self.name}: activation failed: {fault_text(flt)}")
            if time.monotonic() > deadline:
                raise GripperError(f"{self.name}: not active {self.config.activate_timeout_s} s after "
                                   f"activation (STA {sta})")
            time.sleep(self.config.poll_s)

    def _move(self, target: int) -> GripperState:
        flt = self._get("FLT")
        if flt >= 0x08:  # a minor fault is cleared by the next valid command; a major one is not
            raise GripperError(f"{self.name}: faulted ({fault_text(flt)}); re-activate it (this opens the "
                               "fingers) or power-cycle the gripper")
        if self._get("STA") != STA_ACTIVE:
            raise GripperError(f"{self.name}: not activated; activate it from the URCap or reconnect")
        c = self.config
        self._set(POS=target, SPE=c.speed, FOR=c.force, GTO=1)
        deadline = time.monotonic() + c.move_timeout_s
        while self._get("PRE") != target:  # the gripper has taken the new request
            self._check_deadline(deadline, "take the request")
            time.sleep(c.poll_s)
        while True:
            state = self.state()
            if state.fault:
                raise GripperError(f"{self.name}: fault while moving: {state.fault}")
            if not state.moving:
                return state
            self._check_deadline(deadline, "stop moving")
            time.sleep(c.poll_s)

    def _check_deadline(self, deadline: float, what: str) -> None:
        if time.monotonic() > deadline:
            raise GripperError(f"{self.name}: the fingers did not {what} within "
                               f"{self.config.move_timeout_s} s")
