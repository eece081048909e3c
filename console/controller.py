"""The console's session lifecycle without any UI: the setup (garment, settings, the calibration bench),
creating and resuming sessions in the store, building the runner on the chosen backend, and closing.

The Textual app and the headless runner both drive this one class, so they run exactly the same session.
What it delegates: ``console.calibration.CalibrationBench`` (Camera & HSV), ``console.session.OpenSession``
(the open session and the operator's commands on it), ``console.backends`` (the twin or the UR5).
Thread use: called from the UI thread, except ``session.step`` (the App's robot worker) and ``stop``
(any thread).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from console.backends import Backend, BackendOptions, build_backend
from console.calibration import CalibrationBench
from console.events import describe_event
from console.logs import log_path_for, plain
from console.session import NoExecutor, NoSensor, OpenSession, ReviewLog
from console.settings import GarmentChoice, SessionSettings, SettingsError, to_config
from core.vocabulary import EXECUTION_RULES

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SessionSummary:
    """One row of the Sessions screen (short enough for 80 columns), and ``details``: the rest of what
    is known of it, shown for the highlighted row."""

    id: int
    garment: str
    status: str
    progress: str  # "5/7 counted": trials fed to the learner / trials run
    phase: str
    updated: str
    details: str
    resumable: bool


class Controller:
    """One console's setup and open session.  ``backend_factory(options, garment, seed) -> Backend``."""

    def __init__(self, options: BackendOptions, db_path: str | None = None, *,
                 backend_factory: Callable[[BackendOptions, str, int], Backend] = build_backend,
                 config_overrides: dict | None = None, operator: str = "") -> None:
        self.options = options
        self._db_arg = db_path
        self._store = None
        self.backend_factory = backend_factory
        self.config_overrides = dict(config_overrides or {})
        self.operator = operator
        self.listeners: list[Callable[[Any], None]] = []  # runner events, on the thread that ran it
        self.garment: GarmentChoice | None = None
        self.settings = SessionSettings()
        self.backend: Backend | None = None
        self._backend_key: tuple | None = None
        # The Camera screen's preview and calibration workers both ask for the backend; building it
        # twice at once made two drivers and two gripper clients race for one controller.
        self._backend_lock = threading.Lock()
        self.calibration = CalibrationBench(self.ensure_backend)
        self.session: OpenSession | None = None

    # -- store --------------------------------------------------------------------------------------
    @property
    def store(self):
        if self._store is None:
            from sessions.store import Store

            self._store = Store(self._db_arg)
        return self._store

    def locations(self) -> dict[str, str]:
        from sessions.paths import describe_locations, resolve_db_path

        if self._store is not None:
            return self._store.locations()
        return describe_locations(resolve_db_path(self._db_arg, create_dir=False))

    @property
    def data_dir(self) -> Path:
        """The folder beside the database that holds its images, exports and the operator's log."""
        from sessions.paths import data_dir_for, resolve_db_path

        return data_dir_for(self.store.path if self._store is not None
                            else resolve_db_path(self._db_arg, create_dir=False))

    @property
    def log_path(self) -> Path:
        """The operator's log (``console.logs``), in the data folder."""
        return log_path_for(self.data_dir)

    @property
    def backend_label(self) -> str:
        return self.options.label

    def list_sessions(self) -> list[SessionSummary]:
        out = []
        open_id = self.session.id if self.session is not None else None
        for s in self.store.list_sessions():
            cap = (s.config.get("stop") or {}).get("max_trials")
            held = s.lock_state == "held" and s.holder is not None and s.id != open_id
            details = " · ".join(part for part in (
                f"session {s.id}: {s.garment} ({s.category}, {s.role})", f"backend {s.backend}",
                f"{s.n_counted} counted of {s.n_trials} trials" + (f", MAB cap {cap}" if cap else "")
                + (f", {s.n_interrupted} interrupted" if s.n_interrupted else ""),
                f"open in process {s.holder.pid} on {s.holder.host}" if held else "",
                f"updated {_when(s.updated_at, '%Y-%m-%d %H:%M')}") if part)
            out.append(SessionSummary(
                id=s.id, garment=s.garment, status=s.display_status + (" (in use)" if held else ""),
                progress=f"{s.n_counted}/{s.n_trials} counted", phase=s.last_phase or "-",
                updated=_when(s.updated_at, "%m-%d %H:%M"), details=details,
                resumable=s.status not in ("finished", "aborted")))
        return out

    # -- garment and settings -----------------------------------------------------------------------
    def execution_rules(self) -> tuple[str, ...]:
        return EXECUTION_RULES

    def garment_library(self) -> list:
        """The twin's garments (name, category, role, grasp points); empty on a real robot."""
        if self.options.robot != "twin":
            return []
        from robot.sim.garments import garment_library

        return list(garment_library())

    def choose_garment(self, garment: GarmentChoice, settings: SessionSettings, *, names: str = "label"
                       ) -> None:
        """The garment and the settings for a new session; the settings' protocol defaults to the
        garment's role.  Raises SettingsError naming the field (``names="flag"``: the CLI option)."""
        if self.options.robot == "twin":
            spec = next((g for g in self.garment_library() if g.name == garment.name), None)
            if spec is None:
                raise SettingsError(f"name: {garment.name!r} is not a garment of the twin's library; pick "
                                    "one (the twin simulates only those)")
            if garment.category != spec.category:
                raise SettingsError(f"category: the twin's {spec.name!r} is a {spec.category}, not a "
                                    f"{garment.category}")
            if garment.grasp_point not in spec.grasp_points:
                raise SettingsError(f"grasp point: {spec.name!r} has no {garment.grasp_point!r}; it has "
                                    f"{', '.join(spec.grasp_points)}")
        settings = settings.resolved(garment.role, names=names)
        self._make_config(settings, garment)  # fail here, on the form, not after calibration
        if self.garment is None or garment.name != self.garment.name:
            self.calibration.reset(garment.name)
        self.garment, self.settings = garment, settings

    def ensure_backend(self) -> Backend:
        """The backend for the chosen garment, built once (the twin's world, the camera)."""
        if self.garment is None:
            raise SettingsError("choose a garment first")
        with self._backend_lock:
            return self._backend_for((self.garment.name, self.garment.grasp_point, self.settings.seed))

    def _backend_for(self, key: tuple) -> Backend:
        if self.backend is None or self._backend_key != key:
            if self.backend is not None:
                self.backend.close()
            options = self.options
            if options.robot == "twin":  # the twin's jaws hold the garment where the operator chose
                options = replace(options, twin_overrides={**options.twin_overrides,
                                                           "grasp": self.garment.grasp_point})
            self.backend = self.backend_factory(options, self.garment.name, self.settings.seed)
            self._backend_key = key
        return self.backend

    def gripper(self):
        """The backend's ``robot.gripper.Gripper`` (built with the backend)."""
        return self.ensure_backend().gripper

    @property
    def camera_label(self) -> str:
        return self.options.camera or ("twin overhead camera" if self.options.robot == "twin" else "camera")

    # -- safety -------------------------------------------------------------------------------------
    def setup_summary(self) -> str:
        g = self.garment
        if g is None:
            return ""
        return (f"{g.name} ({g.category}, {g.role}) · grasp: {g.grasp_point} · {self.settings.summary()} · "
                f"{self.backend_label}")

    def safety_limits_text(self) -> str:
        backend = self.backend
        text = backend.limits_text if backend is not None else ""
        return "Safety limits (robot.config.SafetyLimits; every command is checked against them):\n" + (
            text or "(not available: the motion stack has not loaded)")

    # -- sessions -----------------------------------------------------------------------------------
    def _make_config(self, settings: SessionSettings, garment: GarmentChoice):
        from core.params import ParamSpace

        prior = None
        if settings.prior != "uninformed":
            prior = self._informed_prior(settings, garment, ParamSpace.paper(settings.dims).n_arms)
        return to_config(settings, prior, self.config_overrides)

    def _informed_prior(self, settings: SessionSettings, garment: GarmentChoice, n_arms: int):
        """All-Garment or Category prior from the finished training sessions in this database (the
        garment being learned left out of its own prior)."""
        from sessions.priors import prior_for

        kind = settings.prior
        try:
            return prior_for(self.store, n_arms, kind, garment.category if kind == "category" else None,
                             exclude_garment=garment.name, std_mode=settings.prior_std)
        except ValueError as exc:
            raise SettingsError(f"prior {kind!r}: {exc}") from exc

    def start_new(self) -> int:
        """Store the garment, its calibration and a new session; open its log; build the runner."""
        bench = self.calibration
        problem = bench.problem()
        if problem:
            raise SettingsError(problem)
        self.close_session()  # the session shown before this one gives its lock back
        g = self.garment
        backend = self.ensure_backend()
        store = self.store
        store.ensure_garment(g.name, g.category, g.role)
        cal = store.add_calibration(g.name, bench.calibration, table_region=bench.region,
                                    frame=bench.flat_frame,
                                    quality=None if bench.quality is None else bench.quality.fisher_ratio)
        config = self._make_config(self.settings, g)
        sid = store.create_session(g.name, config, backend=backend.kind, grasp_point=g.grasp_point,
                                   operator=self.operator, calibration_id=cal.id)
        self._open(sid, config, backend, bench.calibration, bench.region)
        _log.info("started %s (%s, operator %s)", self.session.title, backend.label, self.operator or "-")
        return sid

    def open_session(self, session_id: int, *, take_over: bool = False, evaluate: bool = False
                     ) -> OpenSession:
        """Resume an unfinished session (its backend rebuilt on the same garment), or open a finished
        one for review -- or, ``evaluate=True``, to run its evaluation trials
        (``OpenSession.start_evaluation``).  Raises ``sessions.lock.SessionLocked`` naming the holder
        when another console has it, or, ``stale``, when a dead process left it (``take_over=True``
        then takes it)."""
        from core.runner import SessionConfig, SessionRunner
        from vision.calibration import HSVCalibration
        from vision.table import TableRegion

        self.close_session()
        info = self.store.get_session(session_id)
        config = SessionConfig.from_dict(info.config)
        self.garment = GarmentChoice(info.garment, info.category, info.role, info.grasp_point)
        if info.status == "aborted" or (info.status == "finished" and not evaluate):
            log = ReviewLog(self.store.open_log(session_id, writer=False))
            runner = SessionRunner(config, NoExecutor(), NoSensor(), log)
            self.session = OpenSession(session_id, self._title(session_id), runner, log,
                                       final_status=info.status)
            _log.info("opened %s for review (%s)", self.session.title, info.status)
            return self.session
        stored = self.store.get_calibration(info.calibration_id) if info.calibration_id else None
        if stored is None:
            raise SettingsError(f"session {session_id} has no calibration stored; it cannot measure coverage")
        calibration = HSVCalibration.from_dict(stored.data)
        region = TableRegion.from_dict(stored.table_region) if stored.table_region else calibration.region
        self.settings = replace(self.settings, seed=config.seed)
        backend = self.ensure_backend()
        session = self._open(session_id, config, backend, calibration, region, take_over=take_over,
                             evaluate=evaluate)
        _log.info("%s %s%s: %s", "opened for evaluation" if evaluate else "resumed", session.title,
                  " (stale lock taken over)" if take_over else "", session.runner.paused_reason or "ready")
        return session

    def _open(self, sid: int, config, backend: Backend, calibration, region,
              take_over: bool = False, evaluate: bool = False) -> OpenSession:
        from core.runner import SessionRunner

        log = self.store.open_log(sid, writer=True, take_over=take_over, evaluate=evaluate)
        try:
            sensor = backend.make_sensor(calibration, region)
            session = OpenSession(sid, self._title(sid), None, log, notify=self._notify)
            session.runner = SessionRunner(config, backend.executor, sensor, log, on_event=session.on_event)
        except BaseException:
            log.close()
            raise
        self.session = session
        return session

    def _notify(self, event: Any) -> None:
        line = describe_event(event)
        if line is not None:
            _log.info("%s", plain(line))
        for listener in list(self.listeners):
            listener(event)

    def _title(self, sid: int) -> str:
        g = self.garment
        return f"session {sid} · {g.name} ({g.category}, {g.role}) · grasp {g.grasp_point}"

    def close_session(self) -> None:
        """Release the open session's writer lock (a running session is left paused, resumable)."""
        if self.session is not None:
            self.session.close()
            _log.info("closed %s", self.session.title)
        self.session = None

    def abort(self) -> OpenSession | None:
        """End the session for good, between trials (status aborted), and reopen it read-only for review.
        Call it once no trial runs (the App stops the arm first and waits for the loop to end)."""
        session = self.session
        if session is None or session.read_only:
            return session
        session.stop()
        session.log.set_status("aborted", "aborted by the operator")
        _log.info("aborted %s by the operator", session.title)
        self.close_session()
        return self.open_session(session.id)

    def stop(self) -> None:
        """The stop key: halt the arm now, whether or not a session is open; it stays resumable."""
        _log.info("stop requested")
        session = self.session
        if session is not None and not session.read_only:
            session.stop()
        elif self.backend is not None:
            self.backend.executor.request_stop()

    def recover(self) -> str:
        """The backend's guided protective-stop recovery (blocking; the operator has confirmed)."""
        return self._backend_action("recover", "protective-stop recovery",
                                    "this backend has no protective-stop recovery")

    def can_reconnect(self) -> bool:
        return self.backend is not None and self.backend.reconnect is not None

    def reconnect(self) -> str:
        """After a lost robot connection (the operator's Reconnect; blocking)."""
        return self._backend_action("reconnect", "robot reconnect", "this backend cannot reconnect")

    def _backend_action(self, name: str, what: str, missing: str) -> str:
        action = getattr(self.backend, name, None) if self.backend is not None else None
        if action is None:
            raise RuntimeError(missing)
        _log.warning("%s started by the operator", what)
        result = action()
        _log.info("%s: %s", what, result)
        return result

    def lost_cause(self):
        """Why the robot connection was lost last (``robot.ur5_driver.LostCause``), None if unknown."""
        backend = self.backend
        return backend.lost_cause() if backend is not None and backend.lost_cause is not None else None

    def table1_row(self):
        """The open session's Table 1 row (``sessions.evaluation.table1_row``)."""
        from sessions.evaluation import table1_row

        return table1_row(self.store, self.session.id)

    def export(self, fmt: str) -> Path:
        """Write the open session's trials and summary into the data folder's ``exports``."""
        return self.session.export(self.store, fmt, self.data_dir / "exports")

    def close(self) -> None:
        self.close_session()
        if self.backend is not None:
            self.backend.close()
            self.backend = None
        if self._store is not None:
            self._store.close()
            self._store = None


def _when(ts: float | None, fmt: str) -> str:
    return "-" if ts is None else time.strftime(fmt, time.localtime(ts))
