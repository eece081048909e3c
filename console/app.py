"""The FlingLab operator console: a Textual app over one :class:`console.controller.Controller`.

Structure (harlequin/posting style): screens per step of the flow in ``console/screens``, widgets and
modals in ``console/components``, typed messages in ``console/messages``, styles in ``styles/app.tcss``,
and this app factory shared by the CLI and the tests.  The robot loop is a thread worker owned by the
App (group "robot"), so neither a slow trial nor navigating between screens blocks or kills it; the
worker talks to the UI only through ``post_message``.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable
from typing import Any, ClassVar

from textual import on, work
from textual.app import App, UnknownModeError
from textual.binding import Binding, BindingType
from textual.worker import get_current_worker

from console.backends import Backend, BackendError, BackendOptions, build_backend
from console.components.grasp import RegraspModal
from console.components.modals import ConfirmModal, ErrorModal, ProtectiveStopModal
from console.controller import Controller
from console.grasp import REGRASP_TITLES
from console.messages import LoopEnded, LoopFailed, RunnerEvent
from console.screens.execution import ExecutionScreen
from console.screens.learning import LearningScreen
from console.screens.review import ReviewScreen
from console.screens.sessions import SessionsScreen
from console.viewmodel import Dashboard, build_dashboard
from core.protocols import CameraError, FailureCode, Phase

STOP_KEY = "ctrl+x"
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
    BINDINGS: ClassVar[list[BindingType]] = [
        # Always shown, and priority: no focused widget (an Input, a table) can swallow it.
        Binding(STOP_KEY, "stop_motion", "STOP", priority=True, key_display="^X", id="app.stop"),
        Binding("ctrl+q", "quit", "Quit", priority=True, key_display="^Q", id="app.quit"),
    ]

    def __init__(self, controller: Controller) -> None:
        super().__init__()
        self.ctl = controller
        self.dashboard = Dashboard()
        self.records: list = []
        self.event_lines: list[str] = []
        self._view = None
        self._state = "idle"
        self._message = ""
        self._loop_idle = threading.Event()
        self._loop_idle.set()
        self._abort_pending = False
        controller.listeners.append(self._from_worker)

    # -- lifecycle --------------------------------------------------------------------------------
    def on_mount(self) -> None:
        self.switch_mode("sessions")

    async def action_quit(self) -> None:
        self.ctl.stop()
        self.exit(0)

    def on_unmount(self) -> None:
        # Workers are already cancelled here, but a thread worker's trial runs on: halt the arm, let the
        # trial commit (the session is left paused, resumable), then release the lock and connections.
        self.ctl.stop()
        if self._loop_idle.wait(SHUTDOWN_WAIT_S):
            self.ctl.close()
        # else: the arm did not report back; leave the store open rather than pull it from under the
        # committing thread (the process is exiting; the OS releases the lock)

    @property
    def robot_busy(self) -> bool:
        return any(w.group == ROBOT_GROUP and w.is_running for w in self.workers)

    # -- the flow ---------------------------------------------------------------------------------
    def start_setup(self) -> None:
        from console.screens.garment import GarmentScreen

        self.push_screen(GarmentScreen())

    def start_new_session(self) -> None:
        """From the Safety screen: store the session, then go to Learning and start the robot loop."""
        self.ctl.start_new()
        self._enter_session()
        self._start_loop()

    def open_session(self, session_id: int, take_over: bool = False) -> None:
        from sessions.lock import SessionLocked

        if self.robot_busy:
            self.push_screen(ErrorModal("A session is running", "Stop it (^X) before opening another."))
            return
        try:
            self.ctl.open_session(session_id, take_over=take_over)
        except SessionLocked as exc:
            if not exc.stale:
                self.push_screen(ErrorModal(f"Session {session_id} is in use", str(exc)))
                return

            def answered(yes: bool | None) -> None:
                if yes:
                    self.open_session(session_id, take_over=True)

            self.push_screen(ConfirmModal(f"Session {session_id} was interrupted", f"{exc}\n\nTake the lock "
                                          "over and resume? A trial that was running is recorded as "
                                          "interrupted and its action is redone.", yes="Take over and resume",
                                          no="Cancel"), answered)
            return
        except Exception as exc:  # missing calibration, robot unreachable, newer database
            self.push_screen(ErrorModal(f"Cannot open session {session_id}", str(exc)))
            return
        self._enter_session()
        if self.ctl.read_only:
            self.show_review()
            return
        self._note("[b]opened[/b]: " + (self.ctl.runner.paused_reason or "ready")
                   + " · press p to continue")
        self._state = "paused" if self.ctl.runner.paused else "idle"
        self._refresh()
        self.show_learning()

    def _enter_session(self) -> None:
        self._view = self.ctl.runner.view()
        self.records = list(self.ctl.runner.records)
        self.event_lines = []
        if self.ctl.read_only:  # finished or aborted: say which, as the database records it
            self._state = self.ctl.store.get_session(self.ctl.session_id).status
        else:
            self._state = "finished" if self._view.finished else "idle"
        self._message = ""
        self._refresh()
        for screen in self._panels():
            if isinstance(screen, LearningScreen):
                screen.clear_log()
        # back to the Sessions base screen, then the session's own screen
        while len(self.screen_stack) > 1:
            self.pop_screen()
        if not self.ctl.read_only:
            self.show_learning()

    # -- navigation -------------------------------------------------------------------------------
    def _go(self, mode: str) -> None:
        if not self.is_running:  # shutting down while the robot worker still reports: stay put
            return
        with contextlib.suppress(UnknownModeError):
            self.switch_mode(mode)

    def show_sessions(self) -> None:
        self._go("sessions")

    def show_learning(self) -> None:
        self._go("learning")

    def show_execution(self) -> None:
        self._go("execution")

    def show_review(self) -> None:
        self._go("review")

    # -- the robot loop (worker thread) -----------------------------------------------------------
    def _start_loop(self) -> None:
        if self.ctl.runner is None or self.ctl.read_only or self.robot_busy:
            return
        self._state = "running"
        self._refresh()
        self._loop_idle.clear()
        self._robot_loop()

    @work(thread=True, exclusive=True, group=ROBOT_GROUP, exit_on_error=False, name="robot-loop")
    def _robot_loop(self) -> None:
        try:
            self._run_trials()
        finally:
            self._loop_idle.set()

    def _run_trials(self) -> None:
        worker = get_current_worker()
        try:
            while not worker.is_cancelled:
                if self.ctl.step() is None:
                    break
        except CameraError as exc:
            self.post_message(LoopFailed("camera", exc))
            return
        except (ConnectionError, OSError, TimeoutError) as exc:
            self.post_message(LoopFailed("robot", exc))
            return
        except Exception as exc:  # a bug or a store error: show it; the session stays resumable
            self.post_message(LoopFailed(_failure_kind(exc), exc))
            return
        self.post_message(LoopEnded("finished" if self.ctl.runner.finished else "paused"))

    def _from_worker(self, event: Any) -> None:
        """Runner events arrive on whatever thread ran the runner; only post them on."""
        self.post_message(RunnerEvent(event))

    @on(RunnerEvent)
    def _runner_event(self, message: RunnerEvent) -> None:
        from core.runner import PhaseChanged, SessionFinished, SessionPaused, TrialFinished, TrialStarted

        ev = message.event
        if isinstance(ev, TrialStarted):
            self._note(f"trial {ev.record.idx} ({ev.record.phase.value}"
                       + (f", arm {ev.record.arm}" if ev.record.arm is not None else "") + ") started")
        elif isinstance(ev, TrialFinished):
            self._view = ev.view
            self.records = [r for r in self.records if r.idx != ev.record.idx] + [ev.record]
            r = ev.record
            if r.coverage is not None:
                self._note(f"trial {r.idx}: coverage [b]{r.coverage * 100:.1f}%[/b]"
                           + (f"  ⚠ {'; '.join(r.warnings)}" if r.warnings else ""))
            else:
                code = r.failure.value if r.failure else "?"
                self._note(f"[red]trial {r.idx} failed: {code}: {r.message}[/red]")
                self._on_failure(r)
        elif isinstance(ev, PhaseChanged):
            self._note(f"[b]phase → {ev.phase.value}[/b]: {ev.reason}")
            if ev.phase is Phase.EXECUTION:
                self.show_execution()
        elif isinstance(ev, SessionPaused):
            if self._state not in ("aborted", "finished"):  # a late event of a session already closed
                self._state = "paused" if not self.robot_busy else "stopping"
            self._message = f"paused: {ev.reason}"
            self._note(f"[yellow]paused: {ev.reason}[/yellow]")
        elif isinstance(ev, SessionFinished):
            self._state = "finished"
            self._note(f"[b green]finished[/b green]: {ev.view.finish_reason}")
            self.show_review()
        self._refresh()

    def _on_failure(self, record) -> None:
        if record.failure in REGRASP_TITLES:
            self._open_regrasp(record)
        elif record.failure is FailureCode.PROTECTIVE_STOP:
            self._open_protective_stop(record.message)
        elif record.failure is FailureCode.CAMERA_FAILED:
            self.push_screen(ErrorModal(
                "Camera lost", f"{record.message}\n\nThe trial was recorded as failed and the session "
                "paused; every committed trial is kept. Reconnect the camera, then resume (p) or resume "
                "later from Sessions."))
        elif record.failure in (FailureCode.CONNECTION_LOST, FailureCode.EMERGENCY_STOP):
            self.push_screen(ErrorModal("Robot lost" if record.failure is FailureCode.CONNECTION_LOST
                                        else "Emergency stop",
                                        f"{record.message}\n\nThe session is paused and resumable; every "
                                        "committed trial is kept. Fix the robot, then resume (p) or resume "
                                        "later from Sessions."))

    def _open_regrasp(self, record) -> None:
        def answered(resume: bool | None) -> None:
            if resume:
                self._resume()

        garment = self.ctl.garment
        self.push_screen(RegraspModal(record.failure, f"Trial {record.idx}: {record.message}",
                                      self.ctl.gripper(), garment.grasp_point if garment else ""), answered)

    def _open_protective_stop(self, message: str) -> None:
        def answered(resume: bool | None) -> None:
            if resume:
                self._resume()

        recover: Callable[[], str] = self.ctl.recover
        self.push_screen(ProtectiveStopModal(message, recover), answered)

    @on(LoopEnded)
    def _loop_ended(self, message: LoopEnded) -> None:
        if self.ctl.runner is None:
            return
        if self._abort_pending:
            self._finish_abort()
            return
        self._view = self.ctl.runner.view()
        self._state = "finished" if self.ctl.runner.finished else "paused"
        self._refresh()

    @on(LoopFailed)
    def _loop_failed(self, message: LoopFailed) -> None:
        self._state = "failed"
        titles = {"camera": "Camera lost", "robot": "Robot lost", "store": "Database error"}
        what = titles.get(message.kind, "Session stopped")
        self._message = f"{what}: {message.error}"
        self._note(f"[red]{self._message}[/red]")
        self._refresh()
        self.push_screen(ErrorModal(what, f"{message.error}\n\nThe session stopped between trials and is "
                                    "resumable: every committed trial is kept. Fix the cause, then open the "
                                    "session again from Sessions."))
        self.ctl.close_session()  # release the lock so the session can be reopened (here or elsewhere)

    # -- operator commands ------------------------------------------------------------------------
    def action_stop_motion(self) -> None:
        """The stop key: halt the arm now.  The session is paused, resumable."""
        self.ctl.stop()
        self._note("[b red]STOP[/b red] sent to the arm")
        self.notify("STOP sent: the arm halts; the session is paused", severity="warning")

    def toggle_pause(self) -> None:
        runner = self.ctl.runner
        if runner is None or self.ctl.read_only or runner.finished:
            return
        if self.robot_busy:
            runner.pause()
            self._note("pause requested: the current trial finishes first")
        else:  # paused, or opened and not started yet: go on
            self._resume()

    def _resume(self) -> None:
        if self.ctl.runner is None:
            return
        self.ctl.resume_running()
        self._message = ""
        self._note("resumed")
        self._start_loop()

    def abort_session(self) -> None:
        """Stop the arm; once the loop has ended (the trial in motion is committed), close the session
        as aborted and show it for review."""
        self._abort_pending = True
        self.ctl.stop()
        self._note("[red]aborting: the arm halts, then the session is closed[/red]")
        if not self.robot_busy:
            self._finish_abort()

    def _finish_abort(self) -> None:
        self._abort_pending = False
        self.ctl.abort()
        self._view = self.ctl.runner.view()
        self.records = list(self.ctl.runner.records)
        self._state, self._message = "aborted", "aborted by the operator"
        self._refresh()
        self.show_review()

    def _require_between_trials(self) -> bool:
        if self.robot_busy:
            self.notify("Pause first (p): a trial can be amended only between trials", severity="warning")
            return False
        return self.ctl.runner is not None and not self.ctl.read_only

    def mark_last_invalid(self, reason: str) -> None:
        if not self._require_between_trials():
            return
        try:
            rec = self.ctl.runner.mark_last_invalid(reason)
        except (ValueError, RuntimeError) as exc:
            self.notify(str(exc), severity="error")
            return
        self._amended(rec, f"trial {rec.idx} marked invalid: {reason}")

    def correct_last(self, coverage: float, note: str) -> None:
        if not self._require_between_trials():
            return
        try:
            rec = self.ctl.runner.correct_last(coverage, note)
        except (ValueError, RuntimeError) as exc:
            self.notify(str(exc), severity="error")
            return
        self._amended(rec, f"trial {rec.idx} coverage corrected to {coverage * 100:.1f}%: {note}")

    def _amended(self, record, line: str) -> None:
        from core.protocols import TrialRecord

        copy = TrialRecord.from_dict(record.to_dict())
        self.records = [copy if r.idx == copy.idx else r for r in self.records]
        self._view = self.ctl.runner.view()
        self._note(line)
        self._refresh()

    # -- screens ----------------------------------------------------------------------------------
    def _note(self, line: str) -> None:
        self.event_lines.append(line)
        del self.event_lines[:-200]
        for screen in self._panels():
            if isinstance(screen, LearningScreen):
                screen.log_line(line)

    def _panels(self) -> list:
        out = []
        for mode in ("learning", "execution", "review"):
            stack = self._screen_stacks.get(mode, [])  # a mode not visited yet has no screens
            out.extend(s for s in stack if hasattr(s, "update_dashboard"))
        return out

    def _refresh(self) -> None:
        space = self.ctl.runner.config.space if self.ctl.runner is not None else None
        if space is None:
            self.dashboard = Dashboard(state=self._state)
        else:
            self.dashboard = build_dashboard(self._view, self.records, space, title=self.ctl.session_title,
                                             state=self._state, message=self._message)
        for screen in self._panels():
            if screen.is_mounted:  # a screen mounted later reads app.dashboard in its on_mount
                screen.update_dashboard(self.dashboard)


def _failure_kind(exc: BaseException) -> str:
    from sessions.errors import StoreError

    return "store" if isinstance(exc, StoreError) else "internal"


def create_app(*, robot: str = "twin", host: str | None = None, camera: str | None = None,
               db: str | None = None,
               backend_factory: Callable[[BackendOptions, str, int], Backend] = build_backend,
               config_overrides: dict | None = None, twin_overrides: dict | None = None,
               ur5_overrides: dict | None = None, gripper: str | None = None,
               gripper_overrides: dict | None = None) -> FlingLabApp:
    """The console, for the CLI and the tests alike.  ``config_overrides`` are merged into every new
    session's ``SessionConfig.to_dict()`` (e.g. a low trial cap for tests); ``backend_factory`` lets a
    test supply its own executor and sensor."""
    options = BackendOptions(robot=robot, host=host, camera=camera, gripper=gripper,
                             twin_overrides=dict(twin_overrides or {}),
                             ur5_overrides=dict(ur5_overrides or {}),
                             gripper_overrides=dict(gripper_overrides or {}))
    controller = Controller(options, db, backend_factory=backend_factory, config_overrides=config_overrides,
                            operator=os.environ.get("USER", ""))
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
                         gripper=getattr(args, "gripper", None))
    except BackendError as exc:
        print(f"flinglab: {exc}")
        return 2
    result = app.run()
    return int(result or 0)
