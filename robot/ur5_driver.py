"""The ur_rtde driver of a real UR5: control (RTDE 30004 + the uploaded control script), receive and
dashboard (29999) clients, the servoJ stream loop, the watchdog keep-alive and stop handling.

:class:`URDriver` runs in whatever process creates it.  The product runs it in a process of its own
(``robot.ur5.UR5Arm``, so that no thread of the console can delay a servoJ); ``flinglab bench robot``
also runs it inside the calling process, to show what that costs.  Both use this one class.

How a checked fling cycle runs (paper, "Motion Primitives and Pipeline"; the paper does not say how the
motion reaches the robot, so these are this driver's choices):

- MOVE segments (the reset) go out as an asynchronous ``moveJ`` to the segment's last sample at its
  speed/acceleration; the driver then polls once per control period, so a stop request or a fault is
  seen within one period while the arm moves on its own.
- Consecutive STREAM segments (shakes, fling) are one ``servoJ`` stream: one sample per control period
  on a fixed schedule, locked half a period after the controller's state packages (:class:`_Ticks`),
  ``servoStop`` only where the stream ends, since the fling segments chain at non-zero speed.
- Before every command the driver reads the controller's state (all local reads of the last RTDE
  package): a protective or emergency stop ends the cycle with that failure code and nothing more is
  sent; a lost connection or a control script that no longer runs gives ``CONNECTION_LOST`` with its
  :class:`LostCause`; speed scaling below 100 % during a stream (speed slider, reduced mode) stops the
  stream and gives ``SPEED_SCALING``, since the garment would not see the planned fling.
- A stop request (:class:`StopFlag`, from any thread or process) is seen at the next control period:
  the stream sends no further sample and calls ``servoStop`` (a move gets ``stopJ``).  A request made
  while no cycle runs is kept, and the next cycle returns ``STOPPED`` without sending anything: a stop
  is never lost to a race.  A driver given ``parent_pid`` treats the death of that process as a stop.
- The RTDE watchdog (``setWatchdog``) stops the control script when the command register is not
  updated for 1/``watchdog_min_hz`` s.  Each servoJ updates it; during moves and while idle the driver
  kicks it (idle: a keep-alive thread), so only a stalled or dead driver trips it.  The driver keeps
  the longest silence between its own updates since the watchdog was armed: a script that stopped after
  a silence longer than the watchdog allows was stopped by the watchdog, otherwise by someone else
  (the pendant, the dashboard, another program).
- ur_rtde's control client reconnects on its own after a drop and would resend the command; the
  receive client does not, so the driver checks both before each command and reports the drop.
- Every ur_rtde command (servoJ and kickWatchdog too) first loops, without sleeping and sending
  nothing, until the control script's state register reads "ready"; after a regular command
  (servoStop, stopJ, moveJ, setWatchdog) that is the controller's next cycle after ur_rtde cleared it.
  ur_rtde's receive client cannot read that register, so the driver reads it on an RTDE connection of
  its own (:class:`ScriptState`) and sleeps until it reads ready before it calls any command: the
  driver's core is never taken by that loop, and a controller that does not become ready ends the cycle
  (``CONNECTION_LOST``, unresponsive) instead of holding the driver inside it.
"""

from __future__ import annotations

import contextlib
import enum
import gc
import math
import multiprocessing
import os
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from core.protocols import FailureCode
from robot.arm import ArmResult, CheckedPlan, Segment, SegmentKind
from robot.safety import SafetyChecker

# safety_status_bits (UR's RTDE guide)
_PROTECTIVE_STOPPED = 1 << 2
_SAFEGUARD_STOPPED = 1 << 4
_EMERGENCY_STOPPED = (1 << 5) | (1 << 6) | (1 << 7)  # system, robot, any
# robot_status_bits
_PROGRAM_RUNNING = 1 << 1
# the control script's state register (output_int_register_0), and runtime_state
_SCRIPT_READY, _SCRIPT_DONE = 1, 2
_RUNTIME_STOPPED = 1
PROTECTIVE_STOP_MIN_WAIT_S = 5.0  # UR refuses to unlock a protective stop earlier
_SCALING_TOL = 1e-3


class URConnectionError(RuntimeError):
    """The UR controller could not be reached, or the driver is not connected."""


class RecoveryError(RuntimeError):
    """The guided protective-stop recovery could not be completed (the message says why)."""


class LostCause(enum.StrEnum):
    """Why a cycle ended with ``CONNECTION_LOST`` (what the console tells the operator)."""

    WATCHDOG = "watchdog"  # the control script stopped after the driver fell silent too long
    PROGRAM_STOPPED = "program_stopped"  # the control script stopped while the driver kept it fed
    NETWORK = "network"  # a socket to the controller dropped, or the controller cannot be reached
    DRIVER_EXITED = "driver_exited"  # the driver's own process died
    UNRESPONSIVE = "unresponsive"  # the controller refused a command or a move never arrived


@dataclass(frozen=True)
class URSettings:
    """How to drive one controller.  ``frequency_hz``: the control rate; None takes it from the
    controller's PolyScope version, as ur_rtde does.  ``lookahead_time_s`` (0.03-0.2) and ``gain``
    (100-2000) go to every servoJ.  ``watchdog_min_hz``: the RTDE watchdog (None: not armed).
    ``realtime``: the driver process asks for real-time scheduling and a core of its own."""

    host: str
    frequency_hz: float | None = None
    lookahead_time_s: float = 0.1
    gain: float = 300.0
    watchdog_min_hz: float | None = 10.0
    protective_stop_wait_s: float = PROTECTIVE_STOP_MIN_WAIT_S
    stop_decel_rad_s2: float = 10.0
    realtime: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host:
            raise ValueError(f"host must be the UR controller's address, got {self.host!r}")
        if self.frequency_hz is not None and not (0 < self.frequency_hz <= 500):
            raise ValueError(f"frequency_hz must be in (0, 500] Hz, got {self.frequency_hz!r}")
        if not 0.03 <= self.lookahead_time_s <= 0.2:
            raise ValueError(f"lookahead_time_s must be in [0.03, 0.2] s (ur_rtde servoJ), "
                             f"got {self.lookahead_time_s!r}")
        if not 100 <= self.gain <= 2000:
            raise ValueError(f"gain must be in [100, 2000] (ur_rtde servoJ), got {self.gain!r}")
        if self.watchdog_min_hz is not None and not self.watchdog_min_hz > 0:
            raise ValueError(f"watchdog_min_hz must be positive or None, got {self.watchdog_min_hz!r}")
        if not self.protective_stop_wait_s >= PROTECTIVE_STOP_MIN_WAIT_S:
            raise ValueError(f"protective_stop_wait_s must be >= {PROTECTIVE_STOP_MIN_WAIT_S} s (UR refuses "
                             f"an earlier unlock), got {self.protective_stop_wait_s!r}")
        if not self.stop_decel_rad_s2 > 0:
            raise ValueError(f"stop_decel_rad_s2 must be positive, got {self.stop_decel_rad_s2!r}")

    @property
    def watchdog_period_s(self) -> float:
        return 1.0 / self.watchdog_min_hz if self.watchdog_min_hz is not None else math.inf


class StopFlag:
    """A stop request shared by threads or processes without a lock or a queue (two int64 in shared
    memory): requesters only advance ``requested``, the driver only copies it into ``taken``; a request
    is pending while the two differ, so none is lost to a race and requests made before the driver
    looks count as one."""

    def __init__(self, shared=None) -> None:
        self.shared = shared if shared is not None else multiprocessing.get_context("spawn").RawArray("q", 2)

    def request(self) -> None:
        self.shared[0] += 1

    def take(self) -> bool:
        requested = self.shared[0]
        if requested != self.shared[1]:
            self.shared[1] = requested
            return True
        return False


class ScriptState:
    """The control script's state register (``output_int_register_0``: 1 ready for a command, 2 done
    with one), read from the controller's RTDE stream on a connection of this driver's own, one package
    per controller cycle, by a thread that sleeps in ``recv`` between them.

    After a regular command the register reads "done" until the controller's first cycle after ur_rtde
    has cleared the command; ``expect_done()`` before such a command makes :meth:`wait_ready` wait for
    that "done" and the "ready" after it, so that a package from before the command does not count."""

    _PROTOCOL = 2
    _FIELDS = "timestamp,output_int_register_0,runtime_state"
    _DATA = struct.Struct(">BdiI")  # recipe id, timestamp, state register, runtime_state

    def __init__(self, host: str, period_s: float, timeout_s: float = 5.0) -> None:
        self.host = host
        self._cond = threading.Condition()
        self.state = 0  # the register as last read
        self.ready = False  # it reads ready, and not from before a regular command the driver sent
        self.package_s: float | None = None  # time.monotonic() of the latest package: the controller's cycle
        self.connected = True
        self._need_done = False
        self._sock = socket.create_connection((host, 30004), timeout=timeout_s)
        try:
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._request(ord("V"), self._PROTOCOL.to_bytes(2, "big"))
            reply = self._request(ord("O"), struct.pack(">d", 1.0 / period_s) + self._FIELDS.encode())
            if not reply or reply[0] == 0 or b"NOT_FOUND" in reply:
                raise URConnectionError(f"the controller at {host} refused the RTDE outputs "
                                        f"{self._FIELDS} ({reply[1:].decode(errors='replace')})")
            self._recipe = reply[0]
            if self._request(ord("S"), b"")[:1] != b"\x01":
                raise URConnectionError(f"the controller at {host} did not start the RTDE stream")
        except (OSError, URConnectionError):
            self._sock.close()
            raise
        self._sock.settimeout(None)
        self._thread = threading.Thread(target=self._run, name=f"ur5-script-state-{host}", daemon=True)
        self._thread.start()

    def _request(self, kind: int, payload: bytes) -> bytes:
        """Send one control message and return the payload of its answer (text messages skipped)."""
        self._sock.sendall(struct.pack(">HB", 3 + len(payload), kind) + payload)
        while True:
            size, answer = struct.unpack(">HB", self._read_exactly(3))
            body = self._read_exactly(size - 3)
            if answer == kind:
                return body

    def _read_exactly(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self._sock.recv(n - len(data))
            if not chunk:
                raise OSError("the controller closed the RTDE connection")
            data += chunk
        return data

    def _run(self) -> None:
        buf = bytearray()
        try:
            while True:
                chunk = self._sock.recv(65536)
                if not chunk:
                    break
                buf += chunk
                while len(buf) >= 3:
                    size, kind = struct.unpack_from(">HB", buf)
                    if size < 3 or len(buf) < size:
                        break
                    if kind == ord("U") and size - 3 == self._DATA.size:
                        self._update(self._DATA.unpack_from(buf, 3))
                    del buf[:size]
        except OSError:
            pass
        with self._cond:
            self.connected = self.ready = False
            self._cond.notify_all()

    def _update(self, package: tuple) -> None:
        recipe, _timestamp, state, runtime = package
        if recipe != self._recipe:
            return
        self.package_s = time.monotonic()
        with self._cond:
            self.state = state
            if state == _SCRIPT_DONE or runtime == _RUNTIME_STOPPED:
                self._need_done = False  # (a stopped script starts afresh, ready)
            self.ready = state == _SCRIPT_READY and not self._need_done and runtime != _RUNTIME_STOPPED
            if self.ready:
                self._cond.notify_all()

    def expect_done(self) -> None:
        """A regular command is about to be sent: "ready" counts again only after its "done"."""
        with self._cond:
            self._need_done = True
            self.ready = False

    def wait_ready(self, timeout_s: float) -> bool:
        """Sleep until the script reads ready (True), the connection drops or ``timeout_s`` passes."""
        if self.ready:
            return True
        with self._cond:
            self._cond.wait_for(lambda: self.ready or not self.connected, timeout_s)
            return self.ready

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        self._sock.close()
        self._thread.join(2.0)


class _Abort(Exception):
    """Ends a cycle with a failure code (internal to :meth:`URDriver.execute`)."""

    def __init__(self, code: FailureCode, message: str, cause: LostCause | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.cause = cause


class URArmBase:
    """What the driver and its process's proxy (``robot.ur5.UR5Arm``) share: the settings, the stop
    flag, and the parts of the Arm protocol that are answered without the controller."""

    def __init__(self, settings: URSettings, stop: StopFlag | None = None) -> None:
        self.settings = settings
        self.host = settings.host
        self._stop = stop if stop is not None else StopFlag()
        self._period_s: float | None = None  # known once connected
        self.lost_cause: LostCause | None = None  # of the last CONNECTION_LOST
        self.last_stream_send_times_s: list[float] = []  # time.monotonic() of each servoJ of the last cycle

    @property
    def control_period_s(self) -> float:
        if self._period_s is None:
            raise URConnectionError(f"not connected to {self.host}")
        return self._period_s

    def request_stop(self) -> None:
        self._stop.request()


class URDriver(URArmBase):
    """A UR5 (CB3, 125 Hz) or UR5e (e-Series, 500 Hz) through ur_rtde, in the calling process; an
    :class:`robot.arm.Arm`.  ``checker`` must have the limits the plans were checked with."""

    def __init__(self, settings: URSettings, checker: SafetyChecker, *, stop: StopFlag | None = None,
                 parent_pid: int | None = None, connect: bool = True) -> None:
        super().__init__(settings, stop)
        self.checker = checker
        self._parent_pid = parent_pid
        self._control = None
        self._receive = None
        self._dashboard = None
        self._script: ScriptState | None = None
        self._lock = threading.Lock()  # one user of the ur_rtde clients at a time
        self._cycle = threading.Lock()  # one cycle at a time (a second is refused, not queued)
        self._closed = threading.Event()
        self._keepalive: threading.Thread | None = None
        self._protective_since: float | None = None
        self._last_fed_s = time.monotonic()  # the driver's last update of the command register
        self._longest_silence_s = 0.0  # ... and the longest gap between two, since the watchdog was armed
        self._seen_stopped = False  # the driver saw the control script stopped (since it was started)
        if connect:
            self.connect()

    # ---- connection -------------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the control (uploads the control script), receive and dashboard clients; arm the
        watchdog."""
        import dashboard_client
        import rtde_control
        import rtde_receive

        s = self.settings
        with self._lock:
            freq = float(s.frequency_hz) if s.frequency_hz is not None else -1.0
            threads_before = _thread_ids()
            try:
                self._control = rtde_control.RTDEControlInterface(self.host, freq)
                self._receive = rtde_receive.RTDEReceiveInterface(self.host, freq)
                _lift_new_threads(threads_before)
                self._dashboard = dashboard_client.DashboardClient(self.host)
                self._dashboard.connect()
                self._period_s = 1.0 / s.frequency_hz if s.frequency_hz else self._controller_period_s()
                self._script = ScriptState(self.host, self._period_s)
                self._arm_watchdog()
            except (RuntimeError, OSError) as e:
                self._drop_clients()
                raise URConnectionError(f"cannot connect to the UR controller at {self.host}: {e}") from e
        self._closed.clear()
        if s.watchdog_min_hz is not None and (self._keepalive is None or not self._keepalive.is_alive()):
            self._keepalive = threading.Thread(target=self._keep_alive, name=f"ur5-keepalive-{self.host}",
                                               daemon=True)
            self._keepalive.start()

    def _controller_period_s(self) -> float:
        """0.002 s from PolyScope 5 (e-Series) on, 0.008 s before (CB3): the rule ur_rtde applies."""
        version = self._dashboard.polyscopeVersion().strip()
        try:
            major = int(version.split(".")[0])
        except ValueError:
            raise URConnectionError(f"unexpected PolyScope version {version!r} from {self.host}") from None
        return 0.002 if major >= 5 else 0.008

    def _arm_watchdog(self) -> None:
        hz = self.settings.watchdog_min_hz
        if hz is not None:
            if not self._script.wait_ready(5.0):
                raise URConnectionError(f"the control script at {self.host} did not report ready")
            self._script.expect_done()
            if not self._control.setWatchdog(float(hz)):
                raise URConnectionError(f"the controller at {self.host} did not accept setWatchdog")
        self._last_fed_s = time.monotonic()
        self._longest_silence_s = 0.0
        self._seen_stopped = False

    def _fed(self, now_s: float) -> None:
        """The command register was just updated (a servoJ, a kick, a move)."""
        silence = now_s - self._last_fed_s
        if silence > self._longest_silence_s:
            self._longest_silence_s = silence
        self._last_fed_s = now_s

    def _saw_script_stopped(self) -> None:
        """The first sight of a stopped script closes the last silence: a driver that stalled and woke
        to find the script stopped counts the stall."""
        if not self._seen_stopped:
            self._seen_stopped = True
            self._longest_silence_s = max(self._longest_silence_s, time.monotonic() - self._last_fed_s)

    def _keep_alive(self) -> None:
        """Feed the watchdog while no cycle runs; a running cycle feeds it itself (and holds the lock).
        A kick waits (sleeping, without the lock) until the script reads ready; one that is not ready
        by the next interval is left out rather than spun in ur_rtde."""
        interval = 0.25 / self.settings.watchdog_min_hz
        while not self._closed.wait(interval):
            script = self._script
            if script is not None and not script.ready:
                script.wait_ready(interval)  # (a script that stopped stays unready: it is seen below)
            if script is None or not self._lock.acquire(blocking=False):
                continue
            try:
                c, r = self._control, self._receive
                if r is None or not r.isConnected() or c is None or script is not self._script:
                    continue
                if r.getRobotStatus() & _PROGRAM_RUNNING:
                    if script.ready:  # (a cycle may have sent a regular command since the wait)
                        c.kickWatchdog()
                        self._fed(time.monotonic())
                else:
                    self._saw_script_stopped()
            finally:
                # No reference may outlive the lock: the last one destroys a client, and ur_rtde's
                # destructor sleeps 0.5 s; here that would starve the watchdog after a reconnect.
                c = r = script = None
                self._lock.release()

    def _drop_clients(self) -> None:
        if self._script is not None:
            self._script.close()
            self._script = None
        # ur_rtde's destructors disconnect; an explicit disconnect() as well would only repeat that.
        self._control = self._receive = None
        if self._dashboard is not None:
            with contextlib.suppress(RuntimeError):
                self._dashboard.disconnect()
        self._dashboard = None
        # A client can outlive its last name in a reference cycle (an aborted cycle's traceback holds
        # the stream's frame); destroyed later, its disconnect would stop the script a reconnect started.
        gc.collect()

    def reconnect(self) -> None:
        """Drop every client and connect afresh (after ``CONNECTION_LOST``): re-uploads the control
        script and re-arms the watchdog."""
        with self._lock:
            self._drop_clients()
        self.connect()
        self.lost_cause = None

    def close(self) -> None:
        self._closed.set()
        if self._keepalive is not None:
            self._keepalive.join(2.0)
        with self._lock:
            self._drop_clients()

    # ---- the Arm protocol (control_period_s, request_stop: URArmBase) ------------------------------
    def joint_positions_rad(self) -> np.ndarray:
        # No client in a local of a frame that raises: a caller keeping the traceback would keep the
        # client, and its destructor (0.5 s, holding the GIL) would run whenever the caller lets go.
        if self._receive is None or not self._receive.isConnected():
            self.lost_cause = LostCause.NETWORK
            raise URConnectionError(f"no RTDE connection to {self.host}; reconnect first")
        return np.asarray(self._receive.getActualQ(), dtype=float)

    def speed_scaling(self) -> float:
        """The controller's combined speed scaling as the driver last read it (speed slider times reduced
        mode; 1.0 = full speed): below 1 a cycle is refused or its stream stopped (``SPEED_SCALING``)."""
        if self._receive is None or not self._receive.isConnected():  # (no client in a local: see above)
            self.lost_cause = LostCause.NETWORK
            raise URConnectionError(f"no RTDE connection to {self.host}; reconnect first")
        return float(self._receive.getSpeedScalingCombined())

    def execute(self, checked: CheckedPlan) -> ArmResult:
        if not isinstance(checked, CheckedPlan):
            return ArmResult(FailureCode.SAFETY_REJECTED, f"the UR5 driver runs only plans approved by the "
                             f"safety checker (CheckedPlan), got {type(checked).__name__}; nothing was sent")
        if not self._cycle.acquire(blocking=False):
            return ArmResult(FailureCode.SAFETY_REJECTED,
                             "another cycle is running on this arm; nothing was sent")
        self._lock.acquire()  # the keep-alive holds it for a kick at most (or a recovery, seconds)
        durations: dict[str, float] = {}
        done = 0
        switch = sys.getswitchinterval()
        gc_was_enabled = gc.isenabled()
        self.last_stream_send_times_s = []
        try:
            self._preflight(checked)
            # Other Python threads must hand the GIL back well within a control period, and no
            # collection of the whole heap may stop the loop for milliseconds (the cycle allocates
            # little; what it leaves is collected afterwards).
            sys.setswitchinterval(min(switch, self._period_s / 4))
            gc.disable()
            segments = checked.plan.segments
            i = 0
            while i < len(segments):
                j = i + 1
                if segments[i].kind is SegmentKind.STREAM:
                    while j < len(segments) and segments[j].kind is SegmentKind.STREAM:
                        j += 1
                    self._stream(segments[i:j], durations)
                else:
                    t0 = time.monotonic()
                    self._move(segments[i])
                    durations[segments[i].name] = time.monotonic() - t0
                i = done = j
        except _Abort as a:
            if a.code is FailureCode.PROTECTIVE_STOP and self._protective_since is None:
                self._protective_since = time.monotonic()
            if a.code is FailureCode.CONNECTION_LOST:
                self.lost_cause = a.cause or LostCause.UNRESPONSIVE
            return ArmResult(a.code, str(a), done, durations)
        finally:
            if gc_was_enabled:
                gc.enable()
            sys.setswitchinterval(switch)
            self._lock.release()
            self._cycle.release()
        return ArmResult(None, "", done, durations)

    def _preflight(self, checked: CheckedPlan) -> None:
        if self._take_stop():
            raise _Abort(FailureCode.STOPPED, "stop requested before the cycle started; nothing was sent")
        if self._control is None:
            raise _Abort(FailureCode.CONNECTION_LOST, f"not connected to the controller at {self.host} "
                         "(the last connection attempt failed); reconnect first; nothing was sent",
                         self.lost_cause or LostCause.NETWORK)
        dt = checked.plan.dt_s
        if not math.isclose(dt, self._period_s, rel_tol=1e-9):
            raise _Abort(FailureCode.SAFETY_REJECTED,
                         f"the plan is sampled every {dt} s but this controller runs every "
                         f"{self._period_s} s (plan with MotionConfig(control_period_s="
                         "arm.control_period_s)); nothing was sent")
        self._check_state(streaming=True)
        try:
            self.checker.check_start(checked, self._receive.getActualQ())
        except ValueError as e:
            raise _Abort(FailureCode.SAFETY_REJECTED, f"{e}; nothing was sent") from None

    def _check_state(self, streaming: bool) -> None:
        """Raise :class:`_Abort` for anything that must end the cycle (local reads, nothing sent)."""
        c, r = self._control, self._receive
        if not (r.isConnected() and c.isConnected() and self._script.connected):
            raise _Abort(FailureCode.CONNECTION_LOST, f"the network connection to the controller at "
                         f"{self.host} dropped", LostCause.NETWORK)
        bits = r.getSafetyStatusBits()
        if bits & _EMERGENCY_STOPPED:
            raise _Abort(FailureCode.EMERGENCY_STOP, f"emergency stop (safety status bits {bits:#x})")
        if bits & (_PROTECTIVE_STOPPED | _SAFEGUARD_STOPPED):
            kind = "protective stop" if bits & _PROTECTIVE_STOPPED else "safeguard stop"
            raise _Abort(FailureCode.PROTECTIVE_STOP, f"{kind} (safety status bits {bits:#x})")
        if not r.getRobotStatus() & _PROGRAM_RUNNING:
            raise self._script_stopped()
        if streaming:
            scaling = r.getSpeedScalingCombined()
            if scaling < 1.0 - _SCALING_TOL:
                raise _Abort(FailureCode.SPEED_SCALING, f"speed scaling {scaling:.0%} is below 100 % (speed "
                             "slider or reduced mode): the fling would not be the planned one")

    def _script_stopped(self) -> _Abort:
        self._saw_script_stopped()
        silence_ms, limit_ms = self._longest_silence_s * 1e3, self.settings.watchdog_period_s * 1e3
        if self._longest_silence_s > self.settings.watchdog_period_s:
            return _Abort(FailureCode.CONNECTION_LOST, f"the control script stopped on the controller: its "
                          f"watchdog expired (the driver went {silence_ms:.0f} ms without an update, the "
                          f"watchdog allows {limit_ms:.0f} ms)", LostCause.WATCHDOG)
        return _Abort(FailureCode.CONNECTION_LOST, "the control script was stopped on the controller "
                      "(from the pendant, the dashboard or another program; the driver kept its watchdog "
                      f"fed, longest silence {silence_ms:.0f} ms)", LostCause.PROGRAM_STOPPED)

    def _take_stop(self) -> bool:
        """A stop request, or the death of the process that drives this one (``parent_pid``)."""
        return self._stop.take() or (self._parent_pid is not None and os.getppid() != self._parent_pid)

    def _await_ready(self, what: str) -> None:
        """Sleep until the control script reads ready for ``what`` (a ur_rtde command spins until it
        does); the controller's state is checked every period meanwhile, and a script that is not ready
        within a watchdog period (1 s without one) ends the cycle."""
        script = self._script
        if script.ready:
            return
        deadline = time.monotonic() + min(self.settings.watchdog_period_s, 1.0)
        while not script.wait_ready(self._period_s):
            self._check_state(streaming=False)  # a fault, a drop or a stopped script says so
            if time.monotonic() > deadline:
                raise _Abort(FailureCode.CONNECTION_LOST, f"the control script on {self.host} did not become "
                             f"ready for {what} (its state register reads {script.state})",
                             LostCause.UNRESPONSIVE)

    def _regular(self, what: str, command: Callable, *args) -> bool:
        """A command the script runs once and answers "done" to (servoStop, stopJ, moveJ)."""
        self._await_ready(what)
        self._script.expect_done()
        return command(*args)

    def _stream(self, segments: list[Segment], durations: dict[str, float]) -> None:
        """One servoJ per period on a fixed schedule (:class:`_Ticks`), half a period away from the
        controller's state packages."""
        c, script = self._control, self._script
        s = self.settings
        dt, la, gain = self._period_s, s.lookahead_time_s, s.gain
        sends = self.last_stream_send_times_s
        # Every segment's samples as lists before the first one goes out: converted at its boundary, a
        # segment's first sample went out 0.4-3.4 ms late in every cycle (~300 kB of new objects, ~90
        # page faults, inside one period).
        all_rows = [seg.trajectory.q_rad.tolist() for seg in segments]
        self._await_ready("servoJ")  # (after a move the script reads "done" until its next cycle)
        tick = _Ticks(dt, lambda: script.package_s)
        for seg, rows in zip(segments, all_rows, strict=True):
            t_seg = time.monotonic()
            for k, q in enumerate(rows):
                try:
                    self._check_state(streaming=True)
                except _Abort as a:
                    if a.code is FailureCode.SPEED_SCALING:  # the arm still follows the stream: halt it
                        self._regular("servoStop", c.servoStop, s.stop_decel_rad_s2)
                    raise _Abort(a.code, f"{a} in {seg.name} at sample {k} of {len(rows)}", a.cause) from None
                # The stop flag last, right before the sample: a request that came while the state was
                # read sends nothing more either.
                if self._take_stop():
                    self._regular("servoStop", c.servoStop, s.stop_decel_rad_s2)
                    raise _Abort(FailureCode.STOPPED, f"stopped by request in {seg.name} after {k} of "
                                 f"{len(rows)} samples")
                if not script.ready:  # (servoJ leaves it ready; if not, sleep here, never spin in ur_rtde)
                    self._await_ready("servoJ")
                if not c.servoJ(q, 0.0, 0.0, dt, la, gain):
                    self._check_state(streaming=True)
                    raise _Abort(FailureCode.CONNECTION_LOST, f"the controller refused servoJ in {seg.name}",
                                 LostCause.UNRESPONSIVE)
                now = time.monotonic()
                sends.append(now)
                self._fed(now)
                tick.wait()
            durations[seg.name] = time.monotonic() - t_seg
        self._regular("servoStop", c.servoStop, s.stop_decel_rad_s2)

    def _move(self, seg: Segment) -> None:
        c, r = self._control, self._receive
        decel = self.settings.stop_decel_rad_s2
        target = seg.trajectory.end_rad.tolist()
        self._check_state(streaming=False)
        if not self._regular("moveJ", c.moveJ, target, seg.move_speed_rad_s, seg.move_accel_rad_s2, True):
            self._check_state(streaming=False)
            raise _Abort(FailureCode.CONNECTION_LOST, f"the controller refused moveJ for {seg.name}",
                         LostCause.UNRESPONSIVE)
        self._fed(time.monotonic())
        tol = self.checker.limits.continuity_tol_rad
        # The plan's duration uses the same speed and acceleration (plus a jerk limit, so it is no shorter
        # than the UR's move); allow for speed scaling, which may slow a reset.
        budget_s = 2.0 * seg.trajectory.duration_s + 1.0
        elapsed_s = 0.0
        tick = _Ticks(self._period_s)
        while True:
            if self._take_stop():
                self._regular("stopJ", c.stopJ, decel, False)
                raise _Abort(FailureCode.STOPPED, f"stopped by request during {seg.name}")
            self._check_state(streaming=False)
            arrived = max(abs(a - b) for a, b in zip(r.getActualQ(), target, strict=True)) <= tol
            if arrived and not c.getAsyncOperationProgressEx().isAsyncOperationRunning():
                return
            elapsed_s += self._period_s * max(r.getSpeedScalingCombined(), 0.05)
            if elapsed_s > budget_s:
                self._regular("stopJ", c.stopJ, decel, False)
                raise _Abort(FailureCode.CONNECTION_LOST, f"{seg.name}: moveJ did not arrive within "
                             f"{budget_s:.1f} s of scaled time; stopped", LostCause.UNRESPONSIVE)
            if self.settings.watchdog_min_hz is not None:
                self._await_ready("kickWatchdog")
                c.kickWatchdog()
                self._fed(time.monotonic())
            tick.wait()

    # ---- guided recovery --------------------------------------------------------------------------
    def recovery_question(self) -> str | None:
        """What to ask the operator before :meth:`recover_protective_stop`; None where there is no
        protective stop.  Raises :class:`RecoveryError` where this recovery cannot help."""
        if self._receive is None or not self._receive.isConnected():  # (no client in a local: see above)
            raise RecoveryError(f"not connected to {self.host}: reconnect first")
        bits = self._receive.getSafetyStatusBits()
        if bits & _EMERGENCY_STOPPED:
            raise RecoveryError("the arm is emergency-stopped: release the e-stop and power the arm on "
                                "at the pendant; this recovery only handles protective stops")
        if not bits & _PROTECTIVE_STOPPED:
            self._protective_since = None
            return None
        if self._protective_since is None:  # first seen now: UR's wait counts from here
            self._protective_since = time.monotonic()
        return ("The arm is protective-stopped. Find the cause (collision, garment caught, person in the "
                "cell), clear the workspace, then confirm to unlock and reload the control script.")

    def recover_protective_stop(self, confirm: Callable[[str], bool] | None = None) -> str:
        """Unlock a protective stop and reload the control script, as UR prescribes.

        A person must have checked the cell: ``confirm(question)`` asks them (False aborts); with
        ``confirm=None`` the caller states that it asked already (the console's Recover button).
        Waits until ``protective_stop_wait_s`` (>= 5 s) have passed since the stop, then dashboard
        ``close safety popup`` + ``unlock protective stop``, then ``reuploadScript``.  Returns what it
        did; raises :class:`RecoveryError` naming the step that failed.
        """
        with self._lock:
            c, r, db = self._control, self._receive, self._dashboard
            question = self.recovery_question()
            if question is None:
                return "no protective stop to recover from"
            if confirm is not None and not confirm(question):
                raise RecoveryError("the operator did not confirm the recovery; the arm stays stopped")
            since = self._protective_since
            wait_s = since + self.settings.protective_stop_wait_s - time.monotonic()
            if wait_s > 0:
                time.sleep(wait_s)
            try:
                db.closeSafetyPopup()
                db.unlockProtectiveStop()
            except RuntimeError as e:
                raise RecoveryError(f"the dashboard refused to unlock the protective stop: {e}") from e
            if not _wait_for(lambda: not r.isProtectiveStopped(), 3.0):
                raise RecoveryError("the controller still reports a protective stop after the unlock")
            if not c.reuploadScript() or not _wait_for(c.isProgramRunning, 5.0):
                raise RecoveryError("the control script did not start again after the unlock")
            self._arm_watchdog()
            self._protective_since = None
        return "protective stop unlocked and control script reloaded; the arm is ready"


class _Ticks:
    """A fixed schedule, one tick every ``period_s`` (tick k at t0 + k dt: waiting a period from each
    loop's start would add the loop's own time to every period and stretch the fling).  After a hiccup
    of more than a period the schedule restarts from now rather than bursting to catch up.  It sleeps to
    the tick instead of spinning as ur_rtde's ``waitPeriod`` does for its last millisecond: under
    real-time scheduling the timer wakes the thread on time, and a spinning real-time thread would
    starve everything else on its core (and hold the GIL in-process).

    ``package_s`` (the time of the controller's latest state package, or None) locks the ticks half a
    period after the packages.  Each package wakes ur_rtde's two receive threads, which run above the
    stream loop on its core, and the driver's own reader: a tick that fell among them went out
    0.1-0.3 ms late, unevenly.  Free-running, the schedule keeps whatever phase it starts with against
    the controller's clock (or drifts through it slowly), so whole runs had their sent-interval p99 at
    2.45 ms where others had 2.07 ms.  The first tick is half a period after a package; each later one
    moves by 1/64 of its phase error, at most a thousandth of a period, so a controller whose clock
    drifts or restarts is followed without a jump in the stream, and the reader's own wake-up jitter
    (tens of microseconds, the packages' stamps) does not become the stream's: with 1/8 and 1/50 the
    schedule itself moved by up to 25 us in 1 % of the ticks."""

    _GAIN, _MAX_STEP = 1 / 64, 1 / 1000

    def __init__(self, period_s: float, package_s: Callable[[], float | None] | None = None) -> None:
        self.period_s = period_s
        self._package_s = package_s
        now = time.monotonic()
        error = self._phase_error(now)
        if error is None:
            self.due_s = now + period_s
            return
        start = now + error % period_s  # the next point half a period after a package
        time.sleep(start - now)
        self.due_s = start + period_s

    def _phase_error(self, due_s: float) -> float | None:
        """From ``due_s`` to the nearest point half a period after a package, in [-period/2, period/2)."""
        package = self._package_s() if self._package_s is not None else None
        if package is None:
            return None
        half = 0.5 * self.period_s
        return (package + half - due_s + half) % self.period_s - half

    def wait(self) -> None:
        error = self._phase_error(self.due_s)
        if error is not None:
            step = self._MAX_STEP * self.period_s
            self.due_s += min(step, max(-step, self._GAIN * error))
        delay = self.due_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif -delay > self.period_s:
            self.due_s = time.monotonic()
        self.due_s += self.period_s


def _thread_ids() -> set[str]:
    try:
        return set(os.listdir("/proc/self/task"))
    except OSError:
        return set()


def _lift_new_threads(before: set[str]) -> None:
    """Under SCHED_FIFO, put ur_rtde's receive threads (started since ``before``) one priority above
    the calling thread, on its core.  Every ur_rtde command (servoJ and kickWatchdog too) first spins,
    sending nothing and without sleeping, until the receive thread has stored the control script's
    "ready"; at equal real-time priority on one core the spinner would never let it run.  Not on another
    core either (tried: each receive thread polls its socket every 100 us, ~15 % of a core here): a
    spinner there takes the state's lock again and again, and a kick spun 83 ms on the CPU, the state
    never updated, until the watchdog expired.  Here the receiver preempts the spinner and gets it."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return
        param = os.sched_param(os.sched_getparam(0).sched_priority + 1)
        for tid in _thread_ids() - before:
            with contextlib.suppress(OSError):  # a thread that ended meanwhile
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, param)
    except (OSError, AttributeError):
        pass  # no real-time scheduling here: nothing to lift


def _wait_for(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
