"""The real UR5 behind :class:`robot.arm.Arm`: the ur_rtde driver (``robot.ur5_driver.URDriver``) in a
process of its own, so that nothing the console does (Textual, the camera, vision, SQLite, numba
compiling the twin) can hold the GIL across a servoJ or let the RTDE watchdog expire.

The process boundary (this module's choices; the paper does not say how motion reaches the robot):

- :class:`UR5Arm` starts the driver process with the ``spawn`` start method (a fresh interpreter: the
  console holds threads, ur_rtde clients and numba state that must never be forked) and keeps the
  ``Arm`` interface.  Requests go down one pipe and are answered in order: ``execute`` sends the whole
  ``CheckedPlan`` pickled (``flinglab bench robot`` measured one pickled array of the samples against
  shared memory: the pickle was quicker, and both are milliseconds next to a cycle of seconds), and the
  reply carries the ``ArmResult`` with its durations, the send time of every servoJ and, after
  ``CONNECTION_LOST``, its :class:`~robot.ur5_driver.LostCause`.
- The safety check stays in the caller; only approved plans can be pickled (``robot.safety``), and the
  driver process re-runs ``check_start`` against the joints it reads before it sends anything.
- A stop request is a :class:`~robot.ur5_driver.StopFlag` in shared memory, read by the stream loop
  before every sample: it is never queued behind a plan.
- Dies safe.  The driver watches its parent: while idle it waits on the pipe at most a quarter of a
  watchdog period at a time, and the stream and move loops look at ``getppid`` every control period;
  if the parent is gone it halts the arm (``servoStop``/``stopJ``), closes its clients and exits.  If
  the driver dies, the reply pipe closes: the cycle ends with ``CONNECTION_LOST``
  (``LostCause.DRIVER_EXITED``) and :meth:`UR5Arm.reconnect` starts a new driver process.
- Real time: the driver process asks for ``SCHED_FIFO`` and pins itself to one core (where there is
  more than one), one that no other UR driver process on the machine is pinned to while there is
  such a core; where the OS refuses it runs normally.  :attr:`UR5Arm.realtime` says what it got, and
  it is logged on the ``robot.ur5`` logger.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
import types
from collections.abc import Callable
from multiprocessing import resource_tracker

import numpy as np

from core.protocols import FailureCode
from robot.arm import ArmResult, CheckedPlan
from robot.config import SafetyLimits
from robot.safety import SafetyChecker, is_approved
from robot.ur5_driver import (
    PROTECTIVE_STOP_MIN_WAIT_S,
    LostCause,
    RecoveryError,
    StopFlag,
    URArmBase,
    URConnectionError,
    URDriver,
    URSettings,
)

__all__ = ["PROTECTIVE_STOP_MIN_WAIT_S", "LostCause", "RecoveryError", "UR5Arm", "URConnectionError",
           "URDriver", "URSettings"]

log = logging.getLogger("robot.ur5")
_CTX = multiprocessing.get_context("spawn")
RT_PRIORITY = 20  # SCHED_FIFO priority of the driver process (1-99); above every normal process
_START_TIMEOUT_S = 60.0  # interpreter start + imports + connect, on a loaded machine
_CALL_TIMEOUT_S = 30.0  # any request but execute (a recovery waits >= 5 s)


class _DriverGone(Exception):
    """The driver process exited or stopped answering."""


class UR5Arm(URArmBase):
    """A UR5 (CB3, 125 Hz) or UR5e (e-Series, 500 Hz) through ur_rtde, driven from its own process.

    Keyword settings are :class:`~robot.ur5_driver.URSettings` (checked here, before any process
    starts).  ``checker`` must be the limits the plans were checked with (default ``SafetyLimits()``).
    """

    def __init__(self, host: str, *, checker: SafetyChecker | None = None, connect: bool = True,
                 **settings) -> None:
        super().__init__(URSettings(host, **settings))
        self.checker = checker if checker is not None else SafetyChecker(SafetyLimits())
        self._proc = None
        self._conn = None
        self._busy = threading.Lock()  # one request on the pipe at a time
        self.realtime = ""  # what the driver process got: scheduling policy and core
        self.last_plan_transfer_s: float | None = None  # execute: send start to plan unpickled in the driver
        if connect:
            self.connect()

    # ---- the driver process -----------------------------------------------------------------------
    @property
    def driver_pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def connect(self) -> None:
        """Start the driver process; it connects to the controller (uploads the control script, arms
        the watchdog).  Raises :class:`URConnectionError` if it cannot."""
        if self._proc is not None and self._proc.is_alive():
            return
        _start_resource_tracker()
        parent_conn, child_conn = _CTX.Pipe()
        tui = not _has_real_fd(sys.stderr)  # a terminal UI (Textual) owns the screen
        proc = _CTX.Process(target=_driver_main, name=f"ur5-driver-{self.host}", daemon=True,
                            args=(child_conn, self.settings, self.checker.limits, self._stop.shared,
                                  os.getpid(), tui))
        main = sys.modules["__main__"]
        try:
            # spawn would run the caller's main script again in the driver process (a script without a
            # __main__ guard would start a second console there); the driver needs nothing from it
            sys.modules["__main__"] = types.ModuleType("__main__")
            proc.start()
        finally:
            sys.modules["__main__"] = main
        child_conn.close()  # so that the driver's death closes the pipe here
        self._proc, self._conn = proc, parent_conn
        try:
            status, info = self._reply(_START_TIMEOUT_S)
        except _DriverGone as e:
            self._reap()
            raise URConnectionError(f"the UR driver process for {self.host} did not start: {e}") from None
        if status != "ready":
            self._reap()
            raise info
        self._period_s = info["period_s"]
        self.realtime = info["realtime"]
        self.lost_cause = None
        log.info("UR driver process %d for %s: %s", proc.pid, self.host, self.realtime)

    def _reply(self, timeout_s: float):
        """The driver's next message; :class:`_DriverGone` if it exits or stays silent ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if self._conn.poll(0.05):
                    return self._conn.recv()
            except (EOFError, OSError):
                raise _DriverGone(self._exit_text()) from None
            if not self._proc.is_alive() and not self._conn.poll(0):
                raise _DriverGone(self._exit_text())
            if time.monotonic() > deadline:
                raise _DriverGone(f"it did not answer within {timeout_s:.0f} s and was killed")

    def _exit_text(self) -> str:
        self._proc.join(2.0)
        code = self._proc.exitcode
        if code is None:
            return "it stopped answering"
        if code < 0:
            return f"it was killed by signal {signal.Signals(-code).name}"
        return f"it exited with code {code}"

    def _reap(self) -> None:
        """End the driver process (if it still runs) and wait for it, so that none is left behind."""
        if self._proc is None:
            return
        if self._proc.is_alive():
            self._proc.kill()
        self._proc.join(5.0)
        self._conn.close()
        self._proc = self._conn = None

    def _call(self, op: str, *args, timeout_s: float = _CALL_TIMEOUT_S):
        with self._busy:
            return self._call_locked(op, args, timeout_s)

    def _call_locked(self, op: str, args: tuple, timeout_s: float):
        if self._proc is None or not self._proc.is_alive():
            text = self._exit_text() if self._proc is not None else "it is not running"
            self._reap()
            raise URConnectionError(f"the UR driver process for {self.host} is gone ({text}); "
                                    "reconnect first")
        try:
            self._conn.send((op, args))
            status, value = self._reply(timeout_s)
        except _DriverGone as e:
            self._reap()
            raise URConnectionError(f"the UR driver process for {self.host} is gone ({e}); "
                                    "reconnect first") from None
        except (BrokenPipeError, OSError) as e:
            self._reap()
            raise URConnectionError(f"the UR driver process for {self.host} is gone ({e}); "
                                    "reconnect first") from None
        if status == "error":
            raise value
        return value

    def reconnect(self) -> None:
        """After ``CONNECTION_LOST``: the driver drops its clients and connects afresh (re-uploads the
        control script, re-arms the watchdog); a driver process that died is replaced by a new one."""
        if self._proc is not None and self._proc.is_alive():
            try:
                self._call("reconnect")
            except URConnectionError:
                if self._proc is not None:  # the controller refused, the driver runs on: report it
                    raise
            else:
                self.lost_cause = None
                return
        self._reap()
        self.connect()

    def close(self) -> None:
        if self._proc is None:
            return
        with self._busy:
            if self._proc.is_alive():
                try:
                    self._conn.send(("close", ()))
                    self._proc.join(10.0)
                except OSError:
                    pass
            self._reap()

    # ---- the Arm protocol (control_period_s, request_stop: URArmBase) ------------------------------
    def joint_positions_rad(self) -> np.ndarray:
        """The joints the driver reads (waits for a running cycle to end)."""
        try:
            return np.asarray(self._call("joints"), dtype=float)
        except URConnectionError:
            self.lost_cause = LostCause.NETWORK if self._proc is not None else LostCause.DRIVER_EXITED
            raise

    def speed_scaling(self) -> float:
        """The controller's speed scaling as the driver reads it (:meth:`URDriver.speed_scaling`)."""
        return float(self._call("speed_scaling"))

    def execute(self, checked: CheckedPlan) -> ArmResult:
        if not isinstance(checked, CheckedPlan) or not is_approved(checked):
            what = type(checked).__name__ if not isinstance(checked, CheckedPlan) else "one built by hand"
            return ArmResult(FailureCode.SAFETY_REJECTED, f"UR5Arm runs only plans approved by the safety "
                             f"checker (CheckedPlan), got {what}; nothing was sent")
        if not self._busy.acquire(blocking=False):
            return ArmResult(FailureCode.SAFETY_REJECTED,
                             "another cycle is running on this arm; nothing was sent")
        self.last_stream_send_times_s = []
        try:
            # The driver bounds every cycle itself (move budgets, one period per sample); this only
            # catches a driver that hangs.
            timeout_s = 3.0 * checked.plan.duration_s + _CALL_TIMEOUT_S
            t_send = time.monotonic()
            # pickled here (protocol 5: the sample arrays as flat buffers), so that the pipe's own pickler
            # only copies bytes; it takes ~20x longer over the plan's objects.
            blob = pickle.dumps(checked, protocol=5)
            result, sends, cause, t_arrived = self._call_locked("execute", (blob,), timeout_s)
        except URConnectionError as e:
            self.lost_cause = LostCause.DRIVER_EXITED
            return ArmResult(FailureCode.CONNECTION_LOST, f"the UR driver process stopped: {e}; the arm's "
                             "controller stops the control script when its watchdog expires")
        finally:
            self._busy.release()
        self.last_plan_transfer_s = t_arrived - t_send
        self.last_stream_send_times_s = sends
        if result.failure is FailureCode.CONNECTION_LOST:
            self.lost_cause = cause
        return result

    def recover_protective_stop(self, confirm: Callable[[str], bool] | None = None) -> str:
        """The driver's guided recovery (:meth:`URDriver.recover_protective_stop`).  ``confirm`` runs
        here: the driver first reports whether there is a stop to recover from."""
        if confirm is not None:
            question = self._call("recovery_question")
            if question is None:
                return self._call("recover")  # nothing to confirm: the driver says so
            if not confirm(question):
                raise RecoveryError("the operator did not confirm the recovery; the arm stays stopped")
        return self._call("recover")


# ---- the driver process ---------------------------------------------------------------------------
def ask_for_realtime(enabled: bool = True) -> str:
    """Real-time scheduling and one core for the calling process, where the OS allows; says what it got."""
    if not enabled:
        return "normal scheduling (real time not requested)"
    parts = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
        parts.append(f"SCHED_FIFO priority {RT_PRIORITY}")
    except (OSError, AttributeError) as e:
        parts.append(f"normal scheduling (SCHED_FIFO refused: {e})")
    try:
        cores = sorted(os.sched_getaffinity(0))
        if len(cores) > 1:
            core, own = _claim_core(cores)
            os.sched_setaffinity(0, {core})
            parts.append(f"pinned to core {core} of {len(cores)}"
                         + ("" if own else ", shared with another UR driver (every core has one)"))
        else:
            parts.append("one core available, not pinned")
    except (OSError, AttributeError) as e:
        parts.append(f"not pinned ({e})")
    return ", ".join(parts)


_CORE_LOCKS: list[int] = []  # fds of the lock files this process holds (flock: gone when it exits)


def _claim_core(cores: list[int], directory: str | None = None) -> tuple[int, bool]:
    """The last of ``cores`` that no other UR driver process on this machine is pinned to, and True; the
    last core and False where every one is taken.  Two drivers pinned to one core at the same real-time
    priority starve each other: while one connects (~60-90 ms of CPU) the other's stream and keep-alive
    do not run, and streams run side by side went 63-92 ms without a servoJ, every cycle (the 10 Hz
    watchdog allows 100 ms).  ``directory``: where the lock files are (default: the temporary folder)."""
    import fcntl
    import tempfile

    for core in reversed(cores):
        fd = os.open(os.path.join(directory or tempfile.gettempdir(), f"flinglab-ur-driver-core{core}.lock"),
                     os.O_RDONLY | os.O_CREAT, 0o666)  # (flock needs no write access)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _CORE_LOCKS.append(fd)
        return core, True
    return cores[-1], False


def _has_real_fd(stream) -> bool:
    try:
        return stream.fileno() >= 0
    except (AttributeError, OSError, ValueError):
        return False


def _start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker (the spawn start method needs it) with a real stderr: it
    hands ``sys.stderr.fileno()`` to its child, and inside a Textual app sys.stderr is a capture whose
    fileno() is -1, so the spawn failed with "bad value(s) in fds_to_keep"."""
    with contextlib.redirect_stderr(sys.stderr if _has_real_fd(sys.stderr) else sys.__stderr__):
        resource_tracker.ensure_running()


def _driver_main(conn, settings: URSettings, limits: SafetyLimits, stop_shared, parent_pid: int,
                 quiet: bool) -> None:
    """The driver process: connect, then answer requests until ``close``, a closed pipe or the death of
    ``parent_pid``.  ``quiet``: the terminal belongs to a UI, so ur_rtde's own messages on stdout and
    stderr must not reach it (what matters comes back in the replies)."""
    if quiet:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        os.close(devnull)
    # Ctrl-C in a terminal reaches the whole process group: the parent decides, the driver ignores it.
    # SIGTERM (the parent's exit, or an operator's kill) halts the arm before the driver exits.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop = StopFlag(stop_shared)
    terminated = []

    def on_term(_signum, _frame) -> None:
        terminated.append(True)
        stop.request()

    signal.signal(signal.SIGTERM, on_term)
    realtime = ask_for_realtime(settings.realtime)  # before ur_rtde starts its threads: they inherit it
    try:
        driver = URDriver(settings, SafetyChecker(limits), stop=stop, parent_pid=parent_pid)
    except Exception as e:
        _send(conn, ("error", _portable(e)))
        return
    _send(conn, ("ready", {"period_s": driver.control_period_s, "realtime": realtime}))
    poll_s = min(0.25 * settings.watchdog_period_s, 0.05)
    handlers = {
        "joints": lambda: driver.joint_positions_rad().tolist(),
        "speed_scaling": driver.speed_scaling,
        "reconnect": driver.reconnect,
        "recovery_question": driver.recovery_question,
        "recover": lambda: driver.recover_protective_stop(confirm=None),
    }
    try:
        while os.getppid() == parent_pid and not terminated:
            try:
                if not conn.poll(poll_s):
                    continue
                op, args = conn.recv()
            except (EOFError, OSError):
                break
            if op == "close":
                break
            if op == "execute":
                checked = pickle.loads(args[0])  # arrives approved (robot.safety), checked again at start
                t_arrived = time.monotonic()
                result = driver.execute(checked)
                reply = ("ok", (result, driver.last_stream_send_times_s, driver.lost_cause, t_arrived))
            else:
                try:
                    reply = ("ok", handlers[op](*args))
                except Exception as e:
                    reply = ("error", _portable(e))
            sent = _send(conn, reply)
            reply = None  # (an exception's traceback must not keep a client alive: robot.ur5_driver)
            if not sent:
                break
    finally:
        driver.close()


def _send(conn, message) -> bool:
    try:
        conn.send(message)
        return True
    except (OSError, EOFError):
        return False


def _portable(e: Exception) -> Exception:
    """``e`` without its traceback if it survives pickling, else a RuntimeError with its text."""
    try:
        pickle.loads(pickle.dumps(e))
    except Exception:
        return RuntimeError(f"{type(e).__name__}: {e}")
    e.__context__ = e.__cause__ = None
    return e.with_traceback(None)
