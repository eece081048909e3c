"""``flinglab run``: the same session as the console (one :class:`Controller`), without the UI — rich
progress on stderr, an optional JSON summary on stdout.

Exit codes: 0 finished, 3 paused (a failed trial, e.g. a protective stop or a lost camera: the session
is resumable with ``--session ID``), 2 bad options, 130 interrupted by Ctrl-C (also resumable).
"""

from __future__ import annotations

import json
import logging
import time
from typing import Any

from rich.console import Console

from console.backends import BackendError, BackendOptions, build_backend
from console.controller import Controller
from console.events import describe_event
from console.logs import setup_logging
from console.settings import GarmentChoice, SessionSettings, SettingsError

_log = logging.getLogger(__name__)


def settings_from_args(args) -> SessionSettings:
    base = SessionSettings()
    return SessionSettings(algorithm=args.algorithm, prior=args.prior,
                           max_trials=args.max_trials or base.max_trials, ei_threshold=base.ei_threshold,
                           execution_rule=base.execution_rule, seed=args.seed)


def garment_from_args(ctl: Controller, args) -> GarmentChoice:
    library = {g.name: g for g in ctl.garment_library()}
    spec = library.get(args.garment)
    if spec is not None:
        return GarmentChoice(spec.name, spec.category, spec.role, spec.default_grasp)
    if ctl.options.robot == "twin":
        raise SettingsError(f"--garment: {args.garment!r} is not in the twin's library (e.g. towel-test, "
                            "tshirt-train-1)")
    if not args.category:
        raise SettingsError(f"--category: needed for the real garment {args.garment!r}")
    from console.guidance import GRASP_POINTS

    if args.category not in GRASP_POINTS:
        raise SettingsError(f"--category: {args.category!r} is not one of {', '.join(GRASP_POINTS)}")
    return GarmentChoice(args.garment, args.category, "test", GRASP_POINTS[args.category][0])


def prepare_new_session(ctl: Controller, args) -> int:
    garment = garment_from_args(ctl, args)
    if args.repeats is not None:
        ctl.config_overrides["repeats"] = args.repeats
    ctl.choose_garment(garment, settings_from_args(args))
    if ctl.options.robot == "twin":
        ctl.calibration.auto_calibrate()  # the twin lays its garment flat; the same vision code fits it
    else:
        ctl.calibration.use_stored(ctl.store)
    return ctl.start_new()


class Progress:
    """Prints the console's event lines (``console.events``) on stderr, except a trial's start: one line
    per trial is enough on a terminal that scrolls."""

    def __init__(self, console: Console) -> None:
        self.console = console

    def __call__(self, event: Any) -> None:
        from core.runner import TrialStarted

        line = None if isinstance(event, TrialStarted) else describe_event(event)
        if line is not None:
            self.console.print(line)


def summary(ctl: Controller, wall_s: float, status: str) -> dict:
    session = ctl.session
    view = session.runner.view()
    records = session.runner.records
    phases: dict[str, int] = {}
    for r in records:
        phases[r.phase.value] = phases.get(r.phase.value, 0) + 1
    return {
        "session": session.id, "database": ctl.locations()["database"], "status": status,
        "garment": ctl.garment.name if ctl.garment else None, "backend": ctl.options.robot,
        "n_trials": view.n_trials, "n_counted": view.n_counted, "trials_by_phase": phases,
        "phase": view.phase.value, "finish_reason": view.finish_reason, "paused_reason": view.paused_reason,
        "best_arm": view.best_arm, "best_params": view.best_params,
        "execution_coverages": [list(e) for e in view.exec_coverages],
        "max_coverage": max((r.coverage for r in records if r.counts), default=None),
        "wall_s": round(wall_s, 3),
    }


def open_for_resume(ctl: Controller, session_id: int, err: Console) -> None:
    """Open a session to resume it.  A lock left by a dead process on this host is taken over, saying so
    (asking ``--session`` is the operator's decision to resume); a live holder or one on another host
    is refused with the holder named."""
    import socket

    from sessions.lock import SessionLocked

    try:
        ctl.open_session(session_id)
    except SessionLocked as exc:
        if not (exc.stale and exc.holder is not None and exc.holder.host == socket.gethostname()):
            raise RuntimeError(str(exc)) from exc
        err.print(f"[yellow]{exc}[/yellow]\n[yellow]taking the stale lock over[/yellow]")
        ctl.open_session(session_id, take_over=True)


def run_headless(args, *, backend_factory=build_backend, config_overrides: dict | None = None,
                 twin_overrides: dict | None = None) -> int:
    """The CLI's ``run``; the keyword arguments are for tests and benchmarks (a small twin, a short
    session)."""
    err = Console(stderr=True)
    try:
        options = BackendOptions(robot=args.robot, host=args.host, camera=args.camera,
                                 gripper=getattr(args, "gripper", None),
                                 twin_overrides=dict(twin_overrides or {}))
    except BackendError as exc:
        err.print(f"[red]flinglab: {exc}[/red]")
        return 2
    ctl = Controller(options, args.db, backend_factory=backend_factory, config_overrides=config_overrides)
    ctl.listeners.append(Progress(err))
    log_path = setup_logging(ctl.data_dir, getattr(args, "log_level", "INFO"))
    _log.info("headless run started: database %s, %s", ctl.locations()["database"], options.label)
    t0 = time.perf_counter()
    status = "paused"
    try:
        err.print(f"database {ctl.locations()['database']} · {options.label} · log {log_path}")
        if args.session is not None:
            open_for_resume(ctl, args.session, err)
            session = ctl.session
            if session.read_only:
                err.print(f"session {session.id} is {session.final_status}: nothing to run")
                status = "finished"
            elif session.runner.paused:
                err.print(f"resuming: {session.runner.paused_reason}")
                session.resume()
        else:
            prepare_new_session(ctl, args)
            session = ctl.session
            err.print(f"session {session.id}: {session.title}")
        if not session.read_only:
            while session.step() is not None:
                pass
            status = "finished" if session.runner.finished else "paused"
        result = summary(ctl, time.perf_counter() - t0, status)
    except KeyboardInterrupt:
        _log.warning("headless run interrupted (Ctrl-C)")
        ctl.stop()
        sid = ctl.session.id if ctl.session is not None else None
        err.print(f"[yellow]interrupted: session {sid} is paused; resume with --session {sid}[/yellow]")
        ctl.close()
        return 130
    except (SettingsError, BackendError, ValueError, RuntimeError, OSError) as exc:
        _log.exception("headless run stopped")
        err.print(f"[red]flinglab: {exc}[/red]\n(details in {log_path})")
        ctl.close()
        return 2
    except Exception:  # a bug: its traceback goes to the log as well as to the terminal
        _log.exception("headless run failed")
        ctl.close()
        raise
    ctl.close()
    if status == "paused":
        err.print(f"[yellow]session {result['session']} paused: {result['paused_reason']}; resume with "
                  f"flinglab run --session {result['session']}[/yellow]")
    if args.json:
        print(json.dumps(result, indent=2, default=float))
    return 0 if status == "finished" else 3
