"""The console's session logic without any UI: the setup (garment, calibration, settings), creating and
resuming sessions in the store, building the runner on the chosen backend, and the operator's commands.

The Textual app and the headless runner both drive this one class, so they run exactly the same session.
Thread use: the setup and the commands are called from the UI thread; ``step`` from the App's robot
worker thread.  ``stop`` and ``pause`` are safe from any thread (they only set flags in the runner and
ask the executor to halt).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from console.backends import Backend, BackendOptions, build_backend
from core.protocols import TrialRecord

HSV_FIELDS = (("h_lo", 179), ("h_hi", 179), ("s_lo", 255), ("s_hi", 255), ("v_lo", 255), ("v_hi", 255))
EXECUTION_RULES = ("zscore", "one_step_ei", "budget_ei")  # core.stopping rule names
# Failures after which nothing should move until a person has looked: the runner is paused.


class SettingsError(ValueError):
    """An operator entry is invalid; the message names the field and the value."""


@dataclass(frozen=True)
class GarmentChoice:
    name: str
    category: str
    role: str  # "train" | "test"
    grasp_point: str


@dataclass(frozen=True)
class SessionSettings:
    algorithm: str = "mab+cem"
    prior: str = "uninformed"
    max_trials: int = 50
    ei_threshold: float = 0.015
    execution_rule: str = "zscore"
    seed: int = 0

    @classmethod
    def parse(cls, *, algorithm: str, prior: str, max_trials: str, ei_threshold_pct: str, execution_rule: str,
              seed: str) -> SessionSettings:
        try:
            cap = int(max_trials)
        except ValueError:
            raise SettingsError(f"trial cap: {max_trials!r} is not a whole number") from None
        if cap < 1:
            raise SettingsError(f"trial cap: must be at least 1, got {cap}")
        try:
            thr = float(ei_threshold_pct)
        except ValueError:
            raise SettingsError(f"EI threshold: {ei_threshold_pct!r} is not a number") from None
        if not 0 < thr < 100:
            raise SettingsError(f"EI threshold: must be between 0 and 100 %, got {thr:g}")
        try:
            seed_v = int(seed)
        except ValueError:
            raise SettingsError(f"seed: {seed!r} is not a whole number") from None
        if execution_rule not in EXECUTION_RULES:
            raise SettingsError(f"execution stop rule: {execution_rule!r} is not one of "
                                f"{', '.join(EXECUTION_RULES)}")
        return cls(algorithm, prior, cap, thr / 100.0, execution_rule, seed_v)


@dataclass(frozen=True)
class SessionSummary:
    """One row of the Sessions screen."""

    id: int
    garment: str
    category: str
    role: str
    status: str
    progress: str
    phase: str
    backend: str
    updated: str
    resumable: bool


@dataclass(frozen=True)
class Preview:
    frame: np.ndarray
    overlay: np.ndarray
    coverage: float | None
    warnings: tuple[str, ...]


@dataclass(frozen=True)
class CalibrationInfo:
    text: str
    warning: str


class _ReviewLog:
    """A finished session's log, read-only, for a runner that only builds the view (Review screen)."""

    def __init__(self, log) -> None:
        self._log = log

    def records(self) -> list[TrialRecord]:
        return self._log.records()

    def latest_snapshot(self, before_idx: int | None = None) -> dict | None:
        return self._log.latest_snapshot(before_idx)

    def mark_interrupted(self, message: str = "") -> list[int]:
        return []  # a finished session has no running trial; nothing to change

    def _refuse(self, *args, **kwargs) -> None:
        raise RuntimeError("this session is finished: it is open for review only")

    commit_initial = begin = commit = _refuse

    def close(self) -> None:
        self._log.close()


class Controller:
    """One console's session state.  ``backend_factory(options, garment, seed) -> Backend``."""

    def __init__(self, options: BackendOptions, db_path: str | None = None, *,
                 backend_factory: Callable[[BackendOptions, str, int], Backend] = build_backend,
                 config_overrides: dict | None = None, operator: str = "") -> None:
        self.options = options
        self._db_arg = db_path
        self._store = None
        self.backend_factory = backend_factory
        self.config_overrides = dict(config_overrides or {})
        self.operator = operator
        self.listeners: list[Callable[[Any], None]] = []
        # setup
        self.garment: GarmentChoice | None = None
        self.settings = SessionSettings()
        self.backend: Backend | None = None
        self._backend_key: tuple | None = None
        self._calibration = None  # vision.calibration.HSVCalibration
        self._quality = None  # vision.calibration.CalibrationQuality of the last auto-calibration
        self._flat_frame: np.ndarray | None = None
        self._region = None  # vision.table.TableRegion
        self._ranges = {"h_lo": 0, "h_hi": 179, "s_lo": 60, "s_hi": 255, "v_lo": 40, "v_hi": 255}
        self._last_frame_size: tuple[int, int] | None = None
        # the open session
        self.session_id: int | None = None
        self.session_title = ""
        self.runner = None
        self.log = None
        self.read_only = False
        self._lock = threading.Lock()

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
    def backend_label(self) -> str:
        return self.options.label

    def list_sessions(self) -> list[SessionSummary]:
        out = []
        for s in self.store.list_sessions():
            cap = (s.config.get("stop") or {}).get("max_trials")
            status = s.display_status  # "interrupted" when its writer died while running
            if s.lock_state == "held" and s.holder is not None and s.id != self.session_id:
                status += f" (open in pid {s.holder.pid} on {s.holder.host})"
            out.append(SessionSummary(
                id=s.id, garment=s.garment, category=s.category, role=s.role, status=status,
                progress=f"{s.n_counted} counted / {s.n_trials} trials" + (f" (MAB cap {cap})" if cap else "")
                + (f", {s.n_interrupted} interrupted" if s.n_interrupted else ""),
                phase=s.last_phase or "-", backend=s.backend, updated=_when(s.updated_at),
                resumable=s.status not in ("finished", "aborted")))
        return out

    # -- garment and settings -----------------------------------------------------------------------
    def default_settings(self) -> SessionSettings:
        return self.settings

    def execution_rules(self) -> tuple[str, ...]:
        return EXECUTION_RULES

    def garment_library(self) -> list:
        """The twin's garments (name, category, role, grasp points); empty on a real robot."""
        if self.options.robot != "twin":
            return []
        from robot.sim.garments import garment_library

        return list(garment_library())

    def choose_garment(self, garment: GarmentChoice, settings: SessionSettings) -> None:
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
        self._make_config(settings, garment)  # fail here, on the form, not after calibration
        if self.garment is None or garment.name != self.garment.name:
            self._calibration, self._quality, self._flat_frame, self._region = None, None, None, None
        self.garment, self.settings = garment, settings

    def ensure_backend(self) -> Backend:
        """The backend for the chosen garment, built once (the twin's world, the camera)."""
        if self.garment is None:
            raise SettingsError("choose a garment first")
        key = (self.garment.name, self.garment.grasp_point, self.settings.seed)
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

    # -- camera and calibration ---------------------------------------------------------------------
    def hsv_ranges(self) -> dict[str, int]:
        return dict(self._ranges)

    def set_hsv(self, key: str, raw: str) -> None:
        high = dict(HSV_FIELDS)[key]
        try:
            value = int(raw)
        except ValueError:
            raise SettingsError(f"{key}: {raw!r} is not a whole number") from None
        if not 0 <= value <= high:
            raise SettingsError(f"{key}: {value} is outside 0-{high}")
        self._ranges[key] = value
        self._calibration = self._calibration_from_ranges(keep_reference=True)
        self._quality = None  # the auto-calibration's score described the ranges it fitted

    def region_box(self) -> tuple[int, int, int, int]:
        if self._region is None:
            w, h = self._last_frame_size or (0, 0)
            return (0, 0, w, h)
        x0, y0, x1, y1 = self._region.bbox()
        return (int(x0), int(y0), int(x1), int(y1))

    def set_region_box(self, text: str) -> None:
        from vision.table import TableRegion

        parts = text.replace(",", " ").split()
        if len(parts) != 4:
            raise SettingsError(f"table region: need four numbers x0 y0 x1 y1, got {text!r}")
        try:
            x0, y0, x1, y1 = (int(p) for p in parts)
        except ValueError:
            raise SettingsError(f"table region: {text!r} holds a value that is not a whole number") from None
        if self._last_frame_size is None:
            raise SettingsError("table region: no camera frame yet, so its size is unknown")
        w, h = self._last_frame_size
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise SettingsError(f"table region: ({x0}, {y0})-({x1}, {y1}) must lie inside the {w}x{h} frame "
                                "with x0 < x1 and y0 < y1")
        self._region = TableRegion(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float), (w, h))
        if self._calibration is not None:  # the reference area belongs to the old region
            self._calibration = self._calibration_from_ranges(keep_reference=False)

    def _grab(self) -> np.ndarray:
        backend = self.ensure_backend()
        frame = backend.source.read(2.0)
        size = (frame.shape[1], frame.shape[0])
        if self._last_frame_size != size:
            self._last_frame_size = size
            self._region = backend.default_region(size)
        return frame

    def _calibration_from_ranges(self, keep_reference: bool):
        from vision.calibration import HSVCalibration, HSVRange

        rng = HSVRange(**self._ranges)
        old = self._calibration
        others = tuple(old.ranges[1:]) if old is not None else ()
        ref_px = old.reference_area_px if (old is not None and keep_reference) else None
        ref_mm2 = old.reference_area_mm2 if (old is not None and keep_reference) else None
        return HSVCalibration((rng, *others), garment=self.garment.name if self.garment else "",
                              reference_area_px=ref_px, reference_area_mm2=ref_mm2, region=self._region,
                              quality=None)

    def preview(self) -> Preview:
        """One frame with the current ranges: its mask tinted, and coverage once a reference exists."""
        from vision.calibration import threshold_bgr
        from vision.coverage import measure_coverage

        frame = self._grab()
        cal = self._calibration or self._calibration_from_ranges(keep_reference=False)
        has_ref = (cal.reference_area_mm2 if self._region.metric else cal.reference_area_px) is not None
        if has_ref:
            result = measure_coverage(frame, cal, self._region)
            return Preview(frame, result.overlay(), result.coverage, result.warnings)
        mask = (threshold_bgr(frame, cal.ranges) > 0) & (self._region.mask() > 0)
        overlay = frame.copy()
        overlay[mask] = (overlay[mask] * 0.55 + np.array((255, 160, 0)) * 0.45).astype(np.uint8)
        return Preview(frame, overlay, None, ())

    def _flat(self) -> np.ndarray:
        """A frame of the garment laid flat: the twin renders one; on the UR5 the operator has laid it
        flat and this is the next camera frame."""
        backend = self.ensure_backend()
        if backend.flat_frame is None:
            return self._grab()
        self._grab()  # sets the frame size and the default region
        return backend.flat_frame()

    def auto_calibrate(self) -> None:
        """Fit HSV ranges and the 100 % reference from one frame of the garment laid flat."""
        from vision.calibration import auto_calibrate

        frame = self._flat()
        cal, quality = auto_calibrate(frame, self._region, garment=self.garment.name)
        self._calibration, self._quality, self._flat_frame = cal, quality, frame
        r = cal.ranges[0]
        self._ranges = {k: int(getattr(r, k)) for k, _ in HSV_FIELDS}

    def capture_reference(self) -> None:
        """The garment lies flat now: its measured area with the current ranges is the 100 % reference."""
        from dataclasses import replace as dc_replace

        from vision.coverage import measure_coverage

        frame = self._flat()
        cal = self._calibration_from_ranges(keep_reference=False)
        unit = "reference_area_mm2" if self._region.metric else "reference_area_px"
        probe = measure_coverage(frame, dc_replace(cal, **{unit: 1.0}), self._region)  # area in its unit
        if probe.area <= 0:
            raise SettingsError("reference: no garment pixels with these HSV ranges; adjust them first")
        self._calibration = dc_replace(cal, **{unit: float(probe.area)})
        self._flat_frame = frame
        self._quality = None

    def use_stored_calibration(self) -> None:
        """The garment's latest stored calibration (headless runs on a real robot calibrate in the
        console first: a person lays the garment flat)."""
        from sessions.errors import UnknownGarment
        from vision.calibration import HSVCalibration
        from vision.table import TableRegion

        try:
            stored = self.store.latest_calibration(self.garment.name)
        except UnknownGarment:
            stored = None
        if stored is None:
            raise SettingsError(f"garment {self.garment.name!r} has no stored calibration: calibrate it in "
                                "the console (Camera & HSV) first")
        self._calibration = HSVCalibration.from_dict(stored.data)
        self._region = (TableRegion.from_dict(stored.table_region) if stored.table_region
                        else self._calibration.region)
        self._quality = None

    def calibration_summary(self) -> CalibrationInfo:
        cal, q = self._calibration, self._quality
        if cal is None:
            return CalibrationInfo("not calibrated: lay the garment flat, then Auto-calibrate (or set the "
                                   "ranges and Capture 100 %)", "")
        area = cal.reference_area_mm2 if cal.reference_area_mm2 is not None else cal.reference_area_px
        unit = "mm²" if cal.reference_area_mm2 is not None else "px"
        ref = "no 100 % reference yet" if area is None else f"100 % reference {area:,.0f} {unit}"
        text = f"{ref} · ranges {len(cal.ranges)}"
        warning = ""
        if q is not None:
            text += (f" · quality: Fisher {q.fisher_ratio:.1f}, garment accepted "
                     f"{q.garment_accepted * 100:.1f}%, table accepted {q.table_accepted * 100:.2f}%")
            if not q.ok:
                why = "; ".join(q.warnings) or "garment and table barely separate"
                warning = f"POOR CALIBRATION: {why}"
        return CalibrationInfo(text, warning)

    def calibration_problem(self) -> str:
        cal = self._calibration
        if cal is None:
            return "calibrate first: Auto-calibrate from the flat garment, or set ranges and Capture 100 %"
        if cal.reference_area_px is None and cal.reference_area_mm2 is None:
            return "capture the 100 % reference (garment laid flat) before learning"
        return ""

    # -- safety -------------------------------------------------------------------------------------
    def setup_summary(self) -> str:
        g = self.garment
        if g is None:
            return ""
        s = self.settings
        return (f"{g.name} ({g.category}, {g.role}) · grasp: {g.grasp_point} · {s.algorithm}, "
                f"prior {s.prior}, cap {s.max_trials}, EI < {s.ei_threshold * 100:g}% · "
                f"execution {s.execution_rule} · seed {s.seed} · {self.backend_label}")

    def safety_limits_text(self) -> str:
        backend = self.backend
        text = backend.limits_text if backend is not None else ""
        return "Safety limits (robot.config.SafetyLimits; every command is checked against them):\n" + (
            text or "(not available: the motion stack has not loaded)")

    # -- sessions -----------------------------------------------------------------------------------
    def _make_config(self, settings: SessionSettings, garment: GarmentChoice):
        from core.bandit import TrainingStopRule
        from core.runner import SessionConfig

        base = SessionConfig(algorithm=settings.algorithm,
                             stop=TrainingStopRule(ei_threshold=settings.ei_threshold,
                                                   max_trials=settings.max_trials),
                             execution={"rule": settings.execution_rule, "budget": 10}, seed=settings.seed)
        d = base.to_dict()
        _deep_update(d, self.config_overrides)
        try:
            config = SessionConfig.from_dict(d)
        except (ValueError, TypeError) as exc:
            raise SettingsError(f"session settings: {exc}") from exc
        if settings.prior != "uninformed":
            config = replace(config, prior=self._informed_prior(settings.prior, garment, config))
        return config

    def _informed_prior(self, kind: str, garment: GarmentChoice, config):
        """All-Garment or Category prior from the finished training sessions in this database (the
        garment being learned left out of its own prior)."""
        from sessions.priors import prior_for

        try:
            return prior_for(self.store, config.space.n_arms, kind,
                             garment.category if kind == "category" else None, exclude_garment=garment.name)
        except ValueError as exc:
            raise SettingsError(f"prior {kind!r}: {exc}") from exc

    def start_new(self) -> int:
        """Store the garment, its calibration and a new session; open its log; build the runner."""
        problem = self.calibration_problem()
        if problem:
            raise SettingsError(problem)
        self.close_session()  # the session shown before this one gives its lock back
        g = self.garment
        backend = self.ensure_backend()
        store = self.store
        store.ensure_garment(g.name, g.category, g.role)
        cal = store.add_calibration(g.name, self._calibration, table_region=self._region,
                                    frame=self._flat_frame,
                                    quality=None if self._quality is None else self._quality.fisher_ratio)
        config = self._make_config(self.settings, g)
        sid = store.create_session(g.name, config, backend=backend.kind, grasp_point=g.grasp_point,
                                   operator=self.operator, calibration_id=cal.id)
        self._open(sid, config, backend, self._calibration, self._region)
        return sid

    def open_session(self, session_id: int, *, take_over: bool = False) -> None:
        """Resume an unfinished session (its backend rebuilt on the same garment), or open a finished
        one for review.  Raises ``sessions.lock.SessionLocked`` naming the holder when another console
        has it, or, ``stale``, when a dead process left it (``take_over=True`` then takes it)."""
        from core.runner import SessionConfig, SessionRunner
        from vision.calibration import HSVCalibration
        from vision.table import TableRegion

        self.close_session()
        info = self.store.get_session(session_id)
        config = SessionConfig.from_dict(info.config)
        self.garment = GarmentChoice(info.garment, info.category, info.role, info.grasp_point)
        if info.status in ("finished", "aborted"):
            log = _ReviewLog(self.store.open_log(session_id, writer=False))
            self.runner = SessionRunner(config, _NoExecutor(), _NoSensor(), log)
            self.log, self.session_id, self.read_only = log, session_id, True
            self.session_title = self._title(info.id)
            return
        stored = self.store.get_calibration(info.calibration_id) if info.calibration_id else None
        if stored is None:
            raise SettingsError(f"session {session_id} has no calibration stored; it cannot measure coverage")
        calibration = HSVCalibration.from_dict(stored.data)
        region = TableRegion.from_dict(stored.table_region) if stored.table_region else calibration.region
        self.settings = replace(self.settings, seed=config.seed)
        backend = self.ensure_backend()
        self._open(session_id, config, backend, calibration, region, take_over=take_over)

    def _open(self, sid: int, config, backend: Backend, calibration, region, take_over: bool = False) -> None:
        from core.runner import SessionRunner

        log = self.store.open_log(sid, writer=True, take_over=take_over)
        try:
            sensor = backend.make_sensor(calibration, region)
            self.runner = SessionRunner(config, backend.executor, sensor, log, on_event=self._on_event)
        except BaseException:
            log.close()
            raise
        self.log, self.session_id, self.read_only = log, sid, False
        self.session_title = self._title(sid)

    def _title(self, sid: int) -> str:
        g = self.garment
        return f"session {sid} · {g.name} ({g.category}, {g.role}) · grasp {g.grasp_point}"

    def close_session(self) -> None:
        """Release the writer lock (a running session is left paused, resumable)."""
        if self.log is not None:
            self.log.close()
        self.log, self.runner, self.session_id, self.read_only = None, None, None, False

    def close(self) -> None:
        self.close_session()
        if self.backend is not None:
            self.backend.close()
            self.backend = None
        if self._store is not None:
            self._store.close()
            self._store = None

    # -- running (the robot worker calls step) ------------------------------------------------------
    def _on_event(self, event: Any) -> None:
        from core.runner import SessionFinished, SessionPaused, TrialFinished, TrialStarted

        if isinstance(event, SessionPaused) and self.log is not None:
            self.log.set_status("paused", event.reason)
        elif isinstance(event, SessionFinished) and self.log is not None:
            self.log.set_status("finished", event.view.finish_reason)
        if isinstance(event, TrialStarted | TrialFinished):
            # The runner goes on mutating its record; listeners get a copy of it as of now.
            event = replace(event, record=TrialRecord.from_dict(event.record.to_dict()))
        for listener in list(self.listeners):
            listener(event)

    def step(self) -> TrialRecord | None:
        return self.runner.step()

    def resume_running(self) -> None:
        """Clear a pause (after a stop, a protective stop recovered, or the operator's pause)."""
        self.runner.unpause()
        self.log.set_status("running")

    def stop(self) -> None:
        """The stop key: halt the arm now (runner.abort -> executor.request_stop); session stays resumable."""
        runner = self.runner
        if runner is not None and not self.read_only:
            if not runner.finished:  # a finished session has nothing moving; keep its status
                runner.abort()
        elif self.backend is not None:
            self.backend.executor.request_stop()

    def abort(self) -> None:
        """End the session for good, between trials (status aborted), and reopen it read-only for review.
        Call it once no trial runs (the App stops the arm first and waits for the loop to end)."""
        if self.log is None or self.read_only:
            return
        sid = self.session_id
        self.stop()
        self.log.set_status("aborted", "aborted by the operator")
        self.close_session()
        self.open_session(sid)

    def recover(self) -> str:
        backend = self.backend
        if backend is None or backend.recover is None:
            raise RuntimeError("this backend has no protective-stop recovery")
        return backend.recover()

    def export(self, fmt: str) -> str:
        """Write the open session's trials and summary beside the database; returns the file's path."""
        from sessions.export import export_session
        from sessions.paths import data_dir_for

        text = export_session(self.store, self.session_id, fmt)
        folder = data_dir_for(self.store.path) / "exports"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"session-{self.session_id:04d}.{fmt}"
        path.write_text(text)
        return str(path)


class _NoExecutor:
    """Stand-in for a finished session opened for review: it never moves anything."""

    def execute(self, params):
        raise RuntimeError("a finished session opened for review runs no trial")

    def request_stop(self) -> None:
        pass


class _NoSensor:
    def measure(self):
        raise RuntimeError("a finished session opened for review measures nothing")


def _deep_update(d: dict, overrides: dict) -> None:
    for k, v in overrides.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            _deep_update(d[k], v)
        else:
            d[k] = v


def _when(ts: float | None) -> str:
    import time

    return "-" if ts is None else time.strftime("%Y-%m-%d %H:%M", time.localtime(ts))
