"""The real UR5 behind :class:`robot.arm.Arm`, driven through ``ur_rtde`` (RTDE 30004, dashboard 29999,
script 30003).

How a checked fling cycle runs (paper, "Motion Primitives and Pipeline"; the paper does not say how the
motion reaches the robot, so these are this driver's choices):

- MOVE segments (the reset) go out as an asynchronous ``moveJ`` to the segment's last sample at its
  speed/acceleration; the driver then polls once per control period, so a stop request or a fault is
  seen within one period while the arm moves on its own.
- Consecutive STREAM segments (shakes, fling) are one ``servoJ`` stream: one sample per control period
  (``initPeriod``/``waitPeriod``), ``servoStop`` only where the stream ends, since the fling segments
  chain at non-zero speed.
- Before every command the driver reads the controller's state (all local reads of the last RTDE
  package): a protective or emergency stop ends the cycle with that failure code and nothing more is
  sent; a lost connection or a control script that no longer runs (watchdog expired, stopped from the
  pendant) gives ``CONNECTION_LOST``; speed scaling below 100 % during a stream (speed slider, reduced
  mode) stops the stream and gives ``SPEED_SCALING``, since the garment would not see the planned fling.
- A stop request (any thread) is seen at the next control period: the stream sends no further sample
  and calls ``servoStop`` (a move gets ``stopJ``).  A request made while no cycle runs is kept, and the
  next cycle returns ``STOPPED`` without sending anything: a stop is never lost to a race.
- The RTDE watchdog (``setWatchdog``) stops the control script when the command register is not
  updated for 1/``watchdog_min_hz`` s.  Each servoJ updates it; during moves and while idle the driver
  kicks it (idle: a keep-alive thread), so only a stalled or dead driver trips it.
- ur_rtde's control client reconnects on its own after a drop and would resend the command; the
  receive client does not, so the driver checks both before each command and reports the drop.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
from collections.abc import Callable
from datetime import timedelta

import numpy as np

from core.protocols import FailureCode
from robot.arm import ArmResult, CheckedPlan, Segment, SegmentKind
from robot.config import SafetyLimits
from robot.safety import SafetyChecker

# safety_status_bits (UR's RTDE guide)
_PROTECTIVE_STOPPED = 1 << 2
_SAFEGUARD_STOPPED = 1 << 4
_EMERGENCY_STOPPED = (1 << 5) | (1 << 6) | (1 << 7)  # system, robot, any
# robot_status_bits
_PROGRAM_RUNNING = 1 << 1
PROTECTIVE_STOP_MIN_WAIT_S = 5.0  # UR refuses to unlock a protective stop earlier
_SCALING_TOL = 1e-3


class URConnectionError(RuntimeError):
    """The UR controller could not be reached, or the driver is not connected."""


class RecoveryError(RuntimeError):
    """The guided protective-stop recovery could not be completed (the message says why)."""


class _Abort(Exception):
    """Ends a cycle with a failure code (internal to :meth:`UR5Arm.execute`)."""

    def __init__(self, code: FailureCode, message: str) -> None:
        super().__init__(message)
        self.code = code


class UR5Arm:
    """A UR5 (CB3, 125 Hz) or UR5e (e-Series, 500 Hz) through ur_rtde.

    ``frequency_hz``: the control rate; None takes it from the controller's PolyScope version, as
    ur_rtde does.  ``lookahead_time_s`` (0.03-0.2) and ``gain`` (100-2000) go to every servoJ.
    ``checker`` must be the limits the plans were checked with (default ``SafetyLimits()``).
    """

    def __init__(self, host: str, *, frequency_hz: float | None = None, lookahead_time_s: float = 0.1,
                 gain: float = 300.0, watchdog_min_hz: float | None = 10.0,
                 checker: SafetyChecker | None = None,
                 protective_stop_wait_s: float = PROTECTIVE_STOP_MIN_WAIT_S, stop_decel_rad_s2: float = 10.0,
                 connect: bool = True) -> None:
        if not isinstance(host, str) or not host:
            raise ValueError(f"host must be the UR controller's address, got {host!r}")
        if frequency_hz is not None and not (0 < frequency_hz <= 500):
            raise ValueError(f"frequency_hz must be in (0, 500] Hz, got {frequency_hz!r}")
        if not 0.03 <= lookahead_time_s <= 0.2:
            raise ValueError(f"lookahead_time_s must be in [0.03, 0.2] s (ur_rtde servoJ), "
                             f"got {lookahead_time_s!r}")
        if not 100 <= gain <= 2000:
            raise ValueError(f"gain must be in [100, 2000] (ur_rtde servoJ), got {gain!r}")
        if watchdog_min_hz is not None and not watchdog_min_hz > 0:
            raise ValueError(f"watchdog_min_hz must be positive or None, got {watchdog_min_hz!r}")
        if not protective_stop_wait_s >= PROTECTIVE_STOP_MIN_WAIT_S:
            raise ValueError(f"protective_stop_wait_s must be >= {PROTECTIVE_STOP_MIN_WAIT_S} s (UR refuses "
                             f"an earlier unlock), got {protective_stop_wait_s!r}")
        if not stop_decel_rad_s2 > 0:
            raise ValueError(f"stop_decel_rad_s2 must be positive, got {stop_decel_rad_s2!r}")
        self.host = host
        self.frequency_hz = frequency_hz
        self.lookahead_time_s = float(lookahead_time_s)
        self.gain = float(gain)
        self.watchdog_min_hz = watchdog_min_hz
        self.checker = checker if checker is not None else SafetyChecker(SafetyLimits())
        self.protective_stop_wait_s = float(protective_stop_wait_s)
        self.stop_decel_rad_s2 = float(stop_decel_rad_s2)
        self._control = None
        self._receive = None
        self._dashboard = None
        self._period_s: float | None = None
        self._lock = threading.Lock()  # one user of the ur_rtde clients at a time
        self._stop = threading.Event()
        self._closed = threading.Event()
        self._keepalive: threading.Thread | None = None
        self._protective_since: float | None = None
        self.last_stream_send_times_s: list[float] = []  # time.monotonic() of each servoJ of the last cycle
        if connect:
            self.connect()

    # ---- connection -------------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the control (uploads the control script), receive and dashboard clients."""
        import dashboard_client
        import rtde_control
        import rtde_receive

        with self._lock:
            freq = float(self.frequency_hz) if self.frequency_hz is not None else -1.0
            try:
                self._control = rtde_control.RTDEControlInterface(self.host, freq)
                self._receive = rtde_receive.RTDEReceiveInterface(self.host, freq)
                self._dashboard = dashboard_client.DashboardClient(self.host)
                self._dashboard.connect()
                self._period_s = 1.0 / self.frequency_hz if self.frequency_hz else self._controller_period_s()
                self._arm_watchdog()
            except RuntimeError as e:
                self._drop_clients()
                raise URConnectionError(f"cannot connect to the UR controller at {self.host}: {e}") from e
        self._closed.clear()
        if self.watchdog_min_hz is not None and (self._keepalive is None or not self._keepalive.is_alive()):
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
        if self.watchdog_min_hz is not None and not self._control.setWatchdog(float(self.watchdog_min_hz)):
            raise URConnectionError(f"the controller at {self.host} did not accept setWatchdog")

    def _keep_alive(self) -> None:
        """Feed the watchdog while no cycle runs; a running cycle feeds it itself (and holds the lock)."""
        interval = 0.25 / self.watchdog_min_hz
        while not self._closed.wait(interval):
            if not self._lock.acquire(blocking=False):
                continue
            try:
                c, r = self._control, self._receive
                running = r is not None and r.isConnected() and r.getRobotStatus() & _PROGRAM_RUNNING
                if c is not None and running:
                    c.kickWatchdog()
            finally:
                self._lock.release()

    def _drop_clients(self) -> None:
        # ur_rtde's destructors disconnect; an explicit disconnect() as well would only repeat that.
        self._control = self._receive = None
        if self._dashboard is not None:
            with contextlib.suppress(RuntimeError):
                self._dashboard.disconnect()
        self._dashboard = None

    def reconnect(self) -> None:
        """Drop every client and connect afresh (after ``CONNECTION_LOST``); re-uploads the script."""
        with self._lock:
            self._drop_clients()
        self.connect()

    def close(self) -> None:
        self._closed.set()
        if self._keepalive is not None:
            self._keepalive.join(2.0)
        with self._lock:
            self._drop_clients()

    # ---- the Arm protocol -------------------------------------------------------------------------
    @property
    def control_period_s(self) -> float:
        if self._period_s is None:
            raise URConnectionError(f"not connected to {self.host}")
        return self._period_s

    def joint_positions_rad(self) -> np.ndarray:
        r = self._receive
        if r is None or not r.isConnected():
            raise URConnectionError(f"no RTDE connection to {self.host}; call reconnect()")
        return np.asarray(r.getActualQ(), dtype=float)

    def request_stop(self) -> None:
        self._stop.set()

    def execute(self, checked: CheckedPlan) -> ArmResult:
        if not isinstance(checked, CheckedPlan):
            return ArmResult(FailureCode.SAFETY_REJECTED, f"UR5Arm runs only plans approved by the safety "
                             f"checker (CheckedPlan), got {type(checked).__name__}; nothing was sent")
        if not self._lock.acquire(blocking=False):
            return ArmResult(FailureCode.SAFETY_REJECTED,
                             "another cycle is running on this arm; nothing was sent")
        durations: dict[str, float] = {}
        done = 0
        switch = sys.getswitchinterval()
        try:
            self._preflight(checked)
            # Other Python threads must hand the GIL back well within a control period.
            sys.setswitchinterval(min(switch, self._period_s / 4))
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
            return ArmResult(a.code, str(a), done, durations)
        finally:
            sys.setswitchinterval(switch)
            self._lock.release()
        return ArmResult(None, "", done, durations)

    def _preflight(self, checked: CheckedPlan) -> None:
        if self._stop.is_set():
            self._stop.clear()
            raise _Abort(FailureCode.STOPPED, "stop requested before the cycle started; nothing was sent")
        if self._control is None:
            raise _Abort(FailureCode.CONNECTION_LOST, f"not connected to {self.host}; call reconnect()")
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
        if not (r.isConnected() and c.isConnected()):
            raise _Abort(FailureCode.CONNECTION_LOST, f"lost the RTDE connection to {self.host}")
        bits = r.getSafetyStatusBits()
        if bits & _EMERGENCY_STOPPED:
            raise _Abort(FailureCode.EMERGENCY_STOP, f"emergency stop (safety status bits {bits:#x})")
        if bits & (_PROTECTIVE_STOPPED | _SAFEGUARD_STOPPED):
            kind = "protective stop" if bits & _PROTECTIVE_STOPPED else "safeguard stop"
            raise _Abort(FailureCode.PROTECTIVE_STOP, f"{kind} (safety status bits {bits:#x})")
        if not r.getRobotStatus() & _PROGRAM_RUNNING:
            raise _Abort(FailureCode.CONNECTION_LOST, "the control script is not running on the controller "
                         "(watchdog expired, or stopped from the pendant); call reconnect()")
        if streaming:
            scaling = r.getSpeedScalingCombined()
            if scaling < 1.0 - _SCALING_TOL:
                raise _Abort(FailureCode.SPEED_SCALING, f"speed scaling {scaling:.0%} is below 100 % (speed "
                             "slider or reduced mode): the fling would not be the planned one")

    def _take_stop(self) -> bool:
        if self._stop.is_set():
            self._stop.clear()
            return True
        return False

    def _stream(self, segments: list[Segment], durations: dict[str, float]) -> None:
        """One servoJ per period on a fixed schedule (sample k at t0 + k dt: waitPeriod from the loop's
        own start would add the loop's overhead to every period and stretch the fling); after a hiccup
        of more than a period the schedule restarts from now rather than bursting samples to catch up."""
        c = self._control
        dt, la, gain = self._period_s, self.lookahead_time_s, self.gain
        step = timedelta(seconds=dt)
        sends = self.last_stream_send_times_s = []
        t_start = c.initPeriod()
        for seg in segments:
            t_seg = time.monotonic()
            rows = seg.trajectory.q_rad.tolist()
            for k, q in enumerate(rows):
                if self._take_stop():
                    c.servoStop(self.stop_decel_rad_s2)
                    raise _Abort(FailureCode.STOPPED, f"stopped by request in {seg.name} after {k} of "
                                 f"{len(rows)} samples")
                try:
                    self._check_state(streaming=True)
                except _Abort as a:
                    if a.code is FailureCode.SPEED_SCALING:
                        c.servoStop(self.stop_decel_rad_s2)  # the arm still follows the stream: halt it
                    raise _Abort(a.code, f"{a} in {seg.name} at sample {k} of {len(rows)}") from None
                if not c.servoJ(q, 0.0, 0.0, dt, la, gain):
                    self._check_state(streaming=True)
                    raise _Abort(FailureCode.CONNECTION_LOST, f"the controller refused servoJ in {seg.name}")
                sends.append(time.monotonic())
                c.waitPeriod(t_start)
                t_start += step
                now = c.initPeriod()
                if now - t_start > step:
                    t_start = now
            durations[seg.name] = time.monotonic() - t_seg
        c.servoStop(self.stop_decel_rad_s2)

    def _move(self, seg: Segment) -> None:
        c, r = self._control, self._receive
        target = seg.trajectory.end_rad.tolist()
        self._check_state(streaming=False)
        if not c.moveJ(target, seg.move_speed_rad_s, seg.move_accel_rad_s2, True):
            self._check_state(streaming=False)
            raise _Abort(FailureCode.CONNECTION_LOST, f"the controller refused moveJ for {seg.name}")
        tol = self.checker.limits.continuity_tol_rad
        # The plan's duration uses the same speed and acceleration (plus a jerk limit, so it is no shorter
        # than the UR's move); allow for speed scaling, which may slow a reset.
        budget_s = 2.0 * seg.trajectory.duration_s + 1.0
        elapsed_s = 0.0
        while True:
            t_start = c.initPeriod()
            if self._take_stop():
                c.stopJ(self.stop_decel_rad_s2, False)
                raise _Abort(FailureCode.STOPPED, f"stopped by request during {seg.name}")
            self._check_state(streaming=False)
            arrived = max(abs(a - b) for a, b in zip(r.getActualQ(), target, strict=True)) <= tol
            if arrived and not c.getAsyncOperationProgressEx().isAsyncOperationRunning():
                return
            elapsed_s += self._period_s * max(r.getSpeedScalingCombined(), 0.05)
            if elapsed_s > budget_s:
                c.stopJ(self.stop_decel_rad_s2, False)
                raise _Abort(FailureCode.CONNECTION_LOST, f"{seg.name}: moveJ did not arrive within "
                             f"{budget_s:.1f} s of scaled time; stopped")
            if self.watchdog_min_hz is not None:
                c.kickWatchdog()
            c.waitPeriod(t_start)

    # ---- guided recovery --------------------------------------------------------------------------
    def recover_protective_stop(self, confirm: Callable[[str], bool] | None = None) -> str:
        """Unlock a protective stop and reload the control script, as UR prescribes.

        A person must have checked the cell: ``confirm(question)`` asks them (False aborts); with
        ``confirm=None`` the caller states that it asked already (the console's Recover button).
        Waits until ``protective_stop_wait_s`` (>= 5 s) have passed since the stop, then dashboard
        ``close safety popup`` + ``unlock protective stop``, then ``reuploadScript``.  Returns what it
        did; raises :class:`RecoveryError` naming the step that failed.
        """
        with self._lock:
            r, c, db = self._receive, self._control, self._dashboard
            if r is None or not r.isConnected():
                raise RecoveryError(f"not connected to {self.host}: reconnect() first")
            bits = r.getSafetyStatusBits()
            if bits & _EMERGENCY_STOPPED:
                raise RecoveryError("the arm is emergency-stopped: release the e-stop and power the arm on "
                                    "at the pendant; this recovery only handles protective stops")
            if not bits & _PROTECTIVE_STOPPED:
                self._protective_since = None
                return "no protective stop to recover from"
            since = self._protective_since if self._protective_since is not None else time.monotonic()
            self._protective_since = since
            question = ("The arm is protective-stopped. Find the cause (collision, garment caught, person "
                        "in the cell), clear the workspace, then confirm to unlock and reload the control "
                        "script.")
            if confirm is not None and not confirm(question):
                raise RecoveryError("the operator did not confirm the recovery; the arm stays stopped")
            wait_s = since + self.protective_stop_wait_s - time.monotonic()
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


def _wait_for(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
