"""The FlingLab operator console: a Textual app over one :class:`console.controller.Controller`.

Structure (harlequin/posting style): screens per step of the flow in ``console/screens`` (registered
here: the four views as ``MODES``, the setup steps in ``SETUP_STEPS``), widgets and modals in
``console/components``, typed messages in ``console/messages``, styles in ``styles/app.tcss``, and this
app factory shared by the CLI and the tests.

State flows one way: the App holds the session's state and publishes it in two reactives,
``dashboard`` (a ``console.viewmodel.Dashboard``) and ``events`` (the event log); screens watch them.
Screens ask for changes by posting the commands of ``console.messages``.  The robot loop is a thread
worker owned by the App (group "robot"), so neither a slow trial nor navigating between screens blocks
or kills it; like every worker it reaches the UI only by posting messages.
"""

from __future__ import annotations

import os

# Textual paints a screen's changes from a timer of period 1/TEXTUAL_FPS that it pauses when nothing is
# dirty.  Resumed, it paints at once; but after each paint it sleeps one to two periods before it can
# paint again (it skips to the second grid point ahead).  So a key handled just after a frame (a trial's,
# while trials stream) waits those periods before it is shown: at Textual's 60 up to 33 ms, at 120 up
# to 16.7 ms, the largest part of the key-to-repaint tail (``flinglab bench console``); at 1000 at most
# 2 ms.  The rate only bounds how soon a change can follow a frame: frames are painted when something
# changed, so a streaming trial costs about as many frames as before (its changes land in one handler):
# 2.4-2.5 per trial against 2.2-2.4 at 120, on the bench's twin session.
# Textual reads the setting once, when it is first imported: this module is where the console first
# imports it (the CLI imports this module only for the console).  An operator's own TEXTUAL_FPS wins.
os.environ.setdefault("TEXTUAL_FPS", "1000")

import asyncio
import contextlib
import gc
import logging
import sys
import threading
from collections.abc import Callable
from typing import Any, ClassVar

from textual import constants as textual_constants
from textual import on, work
from textual.app import App, UnknownModeError
from textual.binding import Binding, BindingType
from textual.reactive import var
from textual.screen import Screen
from textual.worker import get_current_worker

from console import grasp
from console.backends import Backend, BackendError, BackendOptions, build_backend, gripper_overrides_from_args
from console.components.grasp import GRIPPER_GROUP, RegraspModal
from console.components.modals import ConfirmModal, ConnectionLostModal, ErrorModal, ProtectiveStopModal
from console.controller import Controller
from console.events import describe_event
from console.grasp import REGRASP_TITLES
from console.logs import plain, setup_logging
from console.messages import (
    AbortSession,
    CorrectLastCoverage,
    EvaluateSession,
    GripperCommand,
    GripperRead,
    LoopEnded,
    LoopFailed,
    MarkLastInvalid,
    OpenSessionById,
    RunnerEvent,
    ShowSetupStep,
    StartSession,
    TogglePause,
)
from console.screens.camera import CameraScreen
from console.screens.execution import ExecutionScreen
from console.screens.garment import GarmentScreen
from console.screens.grasp import GraspScreen
from console.screens.learning import LearningScreen
from console.screens.review import ReviewScreen
from console.screens.safety import SafetyScreen
from console.screens.sessions import SessionsScreen
from console.viewmodel import Dashboard, EventLog, SessionState, build_dashboard
from core.protocols import CameraError, FailureCode, Phase, TrialRecord
from core.runner import PhaseChanged, SessionFinished, SessionPaused, TrialFinished
from sessions.lock import SessionLocked

_log = logging.getLogger(__name__)
STOP_KEY = "ctrl+x"
UI_SWITCH_INTERVAL_S = 0.001  # sys.setswitchinterval while the console runs (on_mount says why)
SHUTDOWN_WAIT_S = 15.0  # on exit, how long the arm may take to halt and its trial to commit
ROBOT_GROUP = "robot"


class FlingLabApp(App[int]):
    TITLE = "FlingLab"
    CSS_PATH = "styles/app.tcss"
    ENABLE_COMMAND_PALETTE = False
    MODES: ClassVar[dict[str, Any]] = {
        "sessions": SessionsScreen,
        "learning": LearningScreen,
        "execution": ExecutionScreen,
        "review": ReviewScreen,
    }
    # The new-session setup, pushed over Sessions one step after the other.  Not Textual's SCREENS:
    # those instances live as long as the App, and each new session needs a fresh form and an
    # unticked Safety check.
    SETUP_STEPS: ClassVar[dict[str, Callable[[], Screen]]] = {
        "garment": GarmentScreen,
        "camera": CameraScreen,
        "grasp": GraspScreen,
        "safety": SafetyScreen,
    }
    BINDINGS: ClassVar[list[BindingType]] = [
        # Always shown, and priority: no focused widget (an Input, a table) can swallow it.
        Binding(STOP_KEY, "stop_motion", "STOP", priority=True, key_display="^X", id="app.stop"),
        Binding("ctrl+q", "quit", "Quit", priority=True, key_display="^Q", id="app.quit"),
    ]

    dashboard: var[Dashboard] = var(Dashboard)
    events: var[EventLog] = var(EventLog)
    gripper_reading: var[grasp.GraspReading | None] = var(None, always_update=True)

    def __init__(self, controller: Controller) -> None:
        super().__init__()
        self.controller = controller
        self.records: list[TrialRecord] = []
        self.state = SessionState.IDLE
        self._view = None
        self._message = ""
        self._loop_idle = threading.Event()
        self._loop_idle.set()
        self._abort_pending = False
        self._freeze_pending = False  # freeze_young() when the run's first trial is shown
        self._gripper_pending = 0  # gripper commands sent to the worker, not read back yet
        self._gripper_moving = threading.Lock()  # one gripper action at a time
        self._switch_interval_s = sys.getswitchinterval()
        controller.listeners.append(self._from_worker)

    # -- lifecycle --------------------------------------------------------------------------------
    def on_mount(self) -> None:
        # The robot and picture workers run Python between their GIL-free kernels; at CPython's 5 ms
        # switch interval every wake-up of the event loop beside them waited up to 5 ms for the GIL
        # (7 ms median, 20 ms p99 measured here, against 1.3 / 6 ms at 1 ms), several times per key.
        self._switch_interval_s = sys.getswitchinterval()
        sys.setswitchinterval(UI_SWITCH_INTERVAL_S)
        self.switch_mode("sessions")

    async def action_quit(self) -> None:
        """Halt the arm and wait, the screen live, for the trial in motion to commit."""
        self.controller.stop()
        if not self._loop_idle.is_set():
            self.notify("Stopping the arm; the trial in motion is committed before FlingLab closes",
                        severity="warning")
            await asyncio.to_thread(self._loop_idle.wait, SHUTDOWN_WAIT_S)
        self.exit(0)

    async def on_unmount(self) -> None:
        # Workers are cancelled by now, but a thread worker's trial runs on: halt the arm, let the trial
        # commit (the session is left paused, resumable), then release the lock and connections.  The
        # wait runs in a thread, so the event loop goes on.  If the arm never reports back, the store
        # stays open rather than being pulled from under the committing thread (the process exits; the
        # OS releases the lock).
        self.controller.stop()
        if await asyncio.to_thread(self._loop_idle.wait, SHUTDOWN_WAIT_S):
            self.controller.close()
        gc.unfreeze()  # what settle_heap froze is collected again (at exit: finalised, not leaked)
        sys.setswitchinterval(self._switch_interval_s)

    @property
    def closing(self) -> bool:
        """Shutting down: a screen switched to meanwhile (the session finished as the console closed)
        mounts while its widgets are being pruned, and must not look for them."""
        return not self.is_running

    @property
    def robot_busy(self) -> bool:
        return any(w.group == ROBOT_GROUP and w.is_running for w in self.workers)

    # -- the gripper (Grasp step, re-grasp dialog) --------------------------------------------------
    @on(GripperCommand)
    def _gripper_command(self, message: GripperCommand) -> None:
        if message.action == "state":
            if self.robot_busy or self._gripper_pending:
                return  # the executor reads it around every cycle; a move in progress reports itself
        elif self.robot_busy:
            self.notify("The arm is moving: pause first (p); the gripper moves only between trials",
                        severity="warning")
            return
        self._gripper_pending += 1
        self._run_gripper(message.action)

    @work(thread=True, group=GRIPPER_GROUP, name="gripper", exit_on_error=False)
    def _run_gripper(self, action: str) -> None:
        with self._gripper_moving:  # a real gripper takes about a second
            reading = grasp.read(self.controller.gripper(), action)
        self.post_message(GripperRead(reading, action))

    @on(GripperRead)
    def _gripper_read(self, message: GripperRead) -> None:
        self._gripper_pending = max(0, self._gripper_pending - 1)
        if not self.closing:
            self.gripper_reading = message.reading

    # -- the flow ---------------------------------------------------------------------------------
    @on(ShowSetupStep)
    def _show_setup_step(self, message: ShowSetupStep) -> None:
        self.push_screen(self.SETUP_STEPS[message.step]())

    @on(StartSession)
    def _start_session(self) -> None:
        """From the Safety screen: store the session, then go to Learning and start the robot loop."""
        try:
            self.controller.start_new()
        except Exception as exc:  # store or backend refused: say why; nothing moved
            _log.exception("cannot start the session")
            self.show_error("Cannot start the session", str(exc))
            return
        self._enter_session()
        self._start_loop()

    @on(EvaluateSession)
    def _evaluate_session(self, message: EvaluateSession) -> None:
        """Reopen the session on Review for its evaluation trials and run them like any trial."""
        from core.vocabulary import EVALUATION_ACTIONS

        session = self.controller.session
        if session is None or self.robot_busy:
            return
        sid = session.id
        try:
            reopened = self.controller.open_session(sid, evaluate=True)
            actions = EVALUATION_ACTIONS
            available = reopened.runner.plan.evaluation_actions()
            if available.get("mab-best", (None,))[0] == available.get("final", (None,))[0]:
                actions = ("final",)  # a MAB-only session: its one action
            reopened.start_evaluation(actions, message.n)
        except Exception as exc:  # not finished learning, no calibration, robot unreachable
            _log.exception("cannot evaluate session %d", sid)
            self.show_error(f"Cannot evaluate session {sid}", str(exc))
            with contextlib.suppress(Exception):
                self.controller.open_session(sid)  # back to review
            return
        self._enter_session()
        self._start_loop()

    @on(OpenSessionById)
    def _open_session_by_id(self, message: OpenSessionById) -> None:
        self.open_session(message.session_id, take_over=message.take_over)

    def open_session(self, session_id: int, take_over: bool = False) -> None:
        if self.robot_busy:
            self.show_error("A session is running", "Stop it (^X) before opening another.")
            return
        try:
            session = self.controller.open_session(session_id, take_over=take_over)
        except SessionLocked as exc:
            if not exc.stale:
                self.show_error(f"Session {session_id} is in use", exc.for_operator())
                return

            def answered(yes: bool | None) -> None:
                if yes:
                    self.open_session(session_id, take_over=True)

            self.push_screen(ConfirmModal(f"Session {session_id} was interrupted",
                                          f"{exc.for_operator()}\n\nResume it here?", yes="Resume here",
                                          no="Cancel"), answered)
            return
        except Exception as exc:  # missing calibration, robot unreachable, newer database
            _log.exception("cannot open session %d", session_id)
            self.show_error(f"Cannot open session {session_id}", str(exc))
            return
        self._enter_session()
        if session.read_only:
            self._go("review")
            return
        self._note("[b]opened[/b]: " + (session.runner.paused_reason or "ready") + " · press p to continue")
        self.state = SessionState.PAUSED if session.runner.paused else SessionState.IDLE
        self._refresh()
        self._go("learning")

    def _enter_session(self) -> None:
        session = self.controller.session
        self._view = session.runner.view()
        self.records = list(session.runner.records)
        self.events = self.events.cleared()
        if session.read_only:  # finished or aborted: say which, as the database records it
            self.state = SessionState(session.final_status)
        else:
            self.state = SessionState.FINISHED if self._view.finished else SessionState.IDLE
        self._message = ""
        self._refresh()
        # back to the Sessions base screen, then the session's own screen
        while len(self.screen_stack) > 1:
            self.pop_screen()
        if not session.read_only:
            self._go("learning")

    def _go(self, mode: str) -> None:
        if self.closing:  # the robot worker still reports: stay put
            return
        with contextlib.suppress(UnknownModeError):
            self.switch_mode(mode)

    # -- the robot loop (worker thread) -----------------------------------------------------------
    def _start_loop(self) -> None:
        session = self.controller.session
        if session is None or session.read_only or self.robot_busy:
            return
        self.state = SessionState.RUNNING
        self._refresh()
        self._loop_idle.clear()
        settle_heap()
        self._freeze_pending = True  # once the run's first trial is shown (freeze_young says why)
        self._robot_loop()

    @work(thread=True, exclusive=True, group=ROBOT_GROUP, exit_on_error=False, name="robot-loop")
    def _robot_loop(self) -> None:
        try:
            self._run_trials()
        finally:
            self._loop_idle.set()

    def _run_trials(self) -> None:
        worker = get_current_worker()
        session = self.controller.session
        try:
            while not worker.is_cancelled:
                if session.step() is None:
                    break
        except CameraError as exc:
            _log.exception("robot loop stopped: the camera failed")
            self.post_message(LoopFailed("camera", exc))
            return
        except (ConnectionError, OSError, TimeoutError) as exc:
            _log.exception("robot loop stopped: the robot connection failed")
            self.post_message(LoopFailed("robot", exc))
            return
        except Exception as exc:  # a bug or a store error: show it; the session stays resumable
            _log.exception("robot loop stopped on an error")
            self.post_message(LoopFailed(_failure_kind(exc), exc))
            return
        self.post_message(LoopEnded("finished" if session.runner.finished else "paused"))

    def _from_worker(self, event: Any) -> None:
        """Runner events arrive on whatever thread ran the runner; only post them on."""
        self.post_message(RunnerEvent(event))

    @on(RunnerEvent)
    def _runner_event(self, message: RunnerEvent) -> None:
        if self.closing:  # a trial that committed while the console shuts down: the store has it
            return
        ev = message.event
        line = describe_event(ev)
        if line is not None:  # (the Controller logs runner events, for the headless run alike)
            self.events = self.events.add(line)
        if isinstance(ev, TrialFinished):
            if self._freeze_pending:
                self._freeze_pending = False
                freeze_young()
            self._view = ev.view
            self.records = [r for r in self.records if r.idx != ev.record.idx] + [ev.record]
            if ev.record.coverage is None:
                self._on_failure(ev.record)
        elif isinstance(ev, PhaseChanged):
            if ev.phase is Phase.EXECUTION:
                self._go("execution")
        elif isinstance(ev, SessionPaused):
            if self.state not in (SessionState.ABORTED, SessionState.FINISHED):  # a late event
                self.state = SessionState.STOPPING if self.robot_busy else SessionState.PAUSED
            self._message = f"paused: {ev.reason}"
        elif isinstance(ev, SessionFinished):
            self.state = SessionState.FINISHED
            self._go("review")
        self._refresh()

    def _on_failure(self, record: TrialRecord) -> None:
        if record.failure in REGRASP_TITLES:
            self._open_regrasp(record)
        elif record.failure is FailureCode.PROTECTIVE_STOP:
            self._open_protective_stop(record.message)
        elif record.failure is FailureCode.CAMERA_FAILED:
            self.show_error(
                "Camera lost", f"{record.message}\n\nThe trial was recorded as failed and the session "
                "paused; every committed trial is kept. Reconnect the camera, then resume (p) or resume "
                "later from Sessions.")
        elif record.failure is FailureCode.CONNECTION_LOST and self.controller.can_reconnect():
            self._open_connection_lost(record.message)
        elif record.failure in (FailureCode.CONNECTION_LOST, FailureCode.EMERGENCY_STOP):
            lost = record.failure is FailureCode.CONNECTION_LOST
            self.show_error("Robot lost" if lost else "Emergency stop",
                            f"{record.message}\n\nThe session is paused and resumable; every committed "
                            "trial is kept. Fix the robot, then resume (p) or resume later from Sessions.")

    def _open_regrasp(self, record: TrialRecord) -> None:
        def answered(resume: bool | None) -> None:
            if resume:
                self._resume()

        garment = self.controller.garment
        modal = RegraspModal(record.failure, f"Trial {record.idx}: {record.message}",
                             self.controller.gripper(), garment.grasp_point if garment else "")
        self.push_screen(modal, answered)

    def _open_protective_stop(self, message: str) -> None:
        def answered(resume: bool | None) -> None:
            if resume:
                self._resume()

        self.push_screen(ProtectiveStopModal(message, self.controller.recover), answered)

    def _open_connection_lost(self, message: str) -> None:
        def answered(resume: bool | None) -> None:
            if resume:
                self._resume()

        ctl = self.controller
        self.push_screen(ConnectionLostModal(message, ctl.lost_cause(), ctl.reconnect), answered)

    @on(LoopEnded)
    def _loop_ended(self, message: LoopEnded) -> None:
        session = self.controller.session
        if session is None:
            return
        if self._abort_pending:
            self._finish_abort()
            return
        self._view = session.runner.view()
        self.state = SessionState.FINISHED if session.runner.finished else SessionState.PAUSED
        self._refresh()

    @on(LoopFailed)
    def _loop_failed(self, message: LoopFailed) -> None:
        self.state = SessionState.FAILED
        titles = {"camera": "Camera lost", "robot": "Robot lost", "store": "Database error"}
        what = titles.get(message.kind, "Session stopped")
        self._message = f"{what}: {message.error}"
        self._note(f"[red]{self._message}[/red]")
        self._refresh()
        self.show_error(what, f"{message.error}\n\nThe session stopped between trials and is resumable: "
                              "every committed trial is kept. Fix the cause, then open the session again "
                              "from Sessions.")
        self.controller.close_session()  # release the lock so the session can be reopened

    def show_error(self, title: str, body: str) -> None:
        """An error dialog that names where the operator's log is; the error is logged too."""
        _log.error("%s: %s", title, body.split("\n\n")[0])
        self.push_screen(ErrorModal(title, body, log_path=str(self.controller.log_path)))

    # -- operator commands ------------------------------------------------------------------------
    def action_stop_motion(self) -> None:
        """The stop key: halt the arm now.  The session is paused, resumable."""
        self.controller.stop()
        self._note("[b red]STOP[/b red] sent to the arm")
        self.notify("STOP sent: the arm halts; the session is paused", severity="warning")

    @on(TogglePause)
    def _toggle_pause(self) -> None:
        session = self.controller.session
        if session is None or session.read_only or session.runner.finished:
            return
        if self.robot_busy:
            session.pause()
            self._note("pause requested: the current trial finishes first")
        else:  # paused, or opened and not started yet: go on
            self._resume()

    def _resume(self) -> None:
        session = self.controller.session
        if session is None:
            return
        session.resume()
        self._message = ""
        self._note("resumed")
        self._start_loop()

    @on(AbortSession)
    def _abort_session(self) -> None:
        """Stop the arm; once the loop has ended (the trial in motion is committed), close the session
        as aborted and show it for review."""
        self._abort_pending = True
        self.controller.stop()
        self._note("[red]aborting: the arm halts, then the session is closed[/red]")
        if not self.robot_busy:
            self._finish_abort()

    def _finish_abort(self) -> None:
        self._abort_pending = False
        session = self.controller.abort()
        self._view = session.runner.view()
        self.records = list(session.runner.records)
        self.state, self._message = SessionState.ABORTED, "aborted by the operator"
        self._refresh()
        self._go("review")

    def _session_between_trials(self):
        if self.robot_busy:
            self.notify("Pause first (p): a trial can be amended only between trials", severity="warning")
            return None
        session = self.controller.session
        return session if session is not None and not session.read_only else None

    @on(MarkLastInvalid)
    def _mark_last_invalid(self, message: MarkLastInvalid) -> None:
        session = self._session_between_trials()
        if session is None:
            return
        try:
            record = session.mark_last_invalid(message.reason)
        except (ValueError, RuntimeError) as exc:
            _log.warning("cannot mark the last trial invalid: %s", exc)
            self.notify(str(exc), severity="error")
            return
        self._amended(record, f"trial {record.idx} marked invalid: {message.reason}")

    @on(CorrectLastCoverage)
    def _correct_last(self, message: CorrectLastCoverage) -> None:
        session = self._session_between_trials()
        if session is None:
            return
        try:
            record = session.correct_last(message.coverage, message.note)
        except (ValueError, RuntimeError) as exc:
            _log.warning("cannot correct the last trial: %s", exc)
            self.notify(str(exc), severity="error")
            return
        self._amended(record, f"trial {record.idx} coverage corrected to {message.coverage * 100:.1f}%: "
                              f"{message.note}")

    def _amended(self, record: TrialRecord, line: str) -> None:
        self.records = [record if r.idx == record.idx else r for r in self.records]
        self._view = self.controller.session.runner.view()
        self._note(line)
        self._refresh()

    # -- what the screens watch -------------------------------------------------------------------
    def _note(self, line: str) -> None:
        """A line of the operator's doing (or the App's) in the event log and the operator's log."""
        _log.info("%s", plain(line))
        if not self.closing:
            self.events = self.events.add(line)

    def _refresh(self) -> None:
        if self.closing:  # the screens' widgets are being pruned under their watchers
            return
        session = self.controller.session
        if session is None:
            self.dashboard = Dashboard(state=self.state)
        else:
            backend = self.controller.backend
            checked = getattr(backend.executor, "last_grasp", None) if backend is not None else None
            self.dashboard = build_dashboard(self._view, self.records, session.runner.config.space,
                                             title=session.title, state=self.state, message=self._message,
                                             gripper=grasp.check_line(checked))


def settle_heap() -> None:
    """Collect, then exempt what is alive now from the cyclic GC, before a run of trials.

    A full collection walks every tracked object: with numba, Textual and a twin loaded that took
    200-400 ms of the event loop (all threads wait), at random moments while trials stream, and a key
    pressed meanwhile waited as long.  Frozen, the objects of the console, the backend and the session
    are skipped by the collections during the run (they only see what the trials allocate); they
    are thawed and collected at the next run's start, so nothing stays uncollected for longer than a
    run.  The one full collection here happens as the operator starts or resumes, when the screen is
    changing anyway."""
    gc.unfreeze()
    gc.collect()
    gc.freeze()


def freeze_young() -> None:
    """Exempt from the cyclic GC, too, what the run's first trial finds alive: the screen the run is
    shown on, composed and painted after :func:`settle_heap` (a new session's Learning screen: ~22,000
    objects), and what the backend built on its first trial.  Left to the collections, every full one
    walked them: 21-30 ms of CPU with the GIL held, every 7 s while trials stream, against 5-8 ms
    frozen (measured on the twin session of ``flinglab bench console``).  Only the young generations
    are collected first (a few ms): settle_heap's full collection has just run.  Thawed with the rest
    at the next run's start."""
    gc.collect(1)
    gc.freeze()


def _failure_kind(exc: BaseException) -> str:
    from sessions.errors import StoreError

    return "store" if isinstance(exc, StoreError) else "internal"


def create_app(*, robot: str = "twin", host: str | None = None, camera: str | None = None,
               db: str | None = None,
               backend_factory: Callable[[BackendOptions, str, int], Backend] = build_backend,
               config_overrides: dict | None = None, twin_overrides: dict | None = None,
               ur5_overrides: dict | None = None, gripper: str | None = None,
               gripper_overrides: dict | None = None, log_level: str = "INFO") -> FlingLabApp:
    """The console, for the CLI and the tests alike.  ``config_overrides`` are merged into every new
    session's ``SessionConfig.to_dict()`` (e.g. a low trial cap for tests); ``backend_factory`` lets a
    test supply its own executor and sensor.  The operator's log goes to the database's data folder."""
    options = BackendOptions(robot=robot, host=host, camera=camera, gripper=gripper,
                             twin_overrides=dict(twin_overrides or {}),
                             ur5_overrides=dict(ur5_overrides or {}),
                             gripper_overrides=dict(gripper_overrides or {}))
    controller = Controller(options, db, backend_factory=backend_factory, config_overrides=config_overrides,
                            operator=os.environ.get("USER", ""))
    setup_logging(controller.data_dir, log_level)
    _log.info("console started: database %s, %s, the screen repainted up to %d times a second",
              controller.locations()["database"], options.label, textual_constants.MAX_FPS)
    return FlingLabApp(controller)


def prepare_terminal(environ: dict | None = None) -> None:
    """sshd drops COLORTERM; Textual then falls back to 256 colours.  Say truecolor before the App (and
    its Rich console) is created, unless the user chose otherwise."""
    env = os.environ if environ is None else environ
    if not env.get("COLORTERM"):
        env["COLORTERM"] = "truecolor"


def run_app(args) -> int:
    prepare_terminal()
    try:
        app = create_app(robot=args.robot, host=args.host, camera=args.camera, db=args.db,
                         gripper=getattr(args, "gripper", None),
                         gripper_overrides=gripper_overrides_from_args(args), log_level=args.log_level)
    except BackendError as exc:
        print(f"flinglab: {exc}")
        return 2
    result = app.run()
    return int(result or 0)
