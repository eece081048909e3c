"""``flinglab run``: the same session as the console (one :class:`Controller`), without the UI — rich
progress on stderr, an optional JSON summary on stdout.

Exit codes: 0 finished, 3 paused (a failed trial, e.g. a protective stop or a lost camera: the session
is resumable with ``--session ID``), 2 bad options, 130 interrupted by Ctrl-C (also resumable).

The grasp step (a real arm with a gripper that senses the grasp; the twin sets its own): before a session
starts or resumes, and after a cycle that found the garment gone, ``--grasp ask`` (the default on a
terminal, as over SSH) prompts on stdin: open, close, read, activate, Enter to go on once the gripper
reports the garment held; ``--grasp check`` (the default without a terminal) only reads the gripper and
refuses to go on unless it reports the garment held.  A refusal moves nothing: a new session is not
created (exit 2), a resumed one stays paused (exit 3).
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from typing import Any

from rich.console import Console

from console import grasp
from console.backends import BackendError, BackendOptions, build_backend, gripper_overrides_from_args
from console.controller import Controller
from console.events import describe_event
from console.logs import setup_logging
from console.settings import GarmentChoice, SessionSettings, SettingsError
from core.vocabulary import CATEGORIES, DEFAULT_GRASP, EVALUATION_ACTIONS, GARMENT_ROLES, PROTOCOL_TEXT

RETIRED_OPTIONS = {
    "max_trials": "--max-trials set only the MAB cap; use --mab-trials (MAB cap) or --baseline-trials "
                  "(baseline budget)",
    "repeats": "--repeats set both the CEM refinement's and the baselines' repeats; use --cem-repeats or "
               "--baseline-repeats",
}

_log = logging.getLogger(__name__)
GRASP_MODES = ("ask", "check")
_GRASP_KEYS = {"o": "open", "c": "close", "r": "state", "a": "activate"}


class GraspNotSet(RuntimeError):
    """The grasp step ended without the gripper reporting the garment held; nothing moved."""


def grasp_mode(args, stdin: Any = None) -> str:
    """``--grasp``, else ask on a terminal and check without one."""
    import sys

    mode = getattr(args, "grasp", None)
    if mode is None:
        stream = stdin if stdin is not None else sys.stdin
        mode = "ask" if stream is not None and stream.isatty() else "check"
    return mode


def grasp_step(gripper: Any, grasp_point: str, mode: str, err: Console, ask: Any = input) -> None:
    """Return once the gripper reports the garment held (or nothing senses it: ``--gripper none``, the
    operator confirmed the grasp by starting the run); raise :class:`GraspNotSet` saying why not.
    ``ask(prompt)`` reads the operator's answer (``input``; EOF ends the step)."""
    if not grasp.senses(gripper):
        return
    reading = grasp.read(gripper)
    if mode == "check":
        if reading.held:
            err.print(f"grasp: {gripper.name} reports the garment held ({reading.text})")
            return
        raise GraspNotSet(f"grasp check: {gripper.name} does not report the garment held ({reading.text}); "
                          "nothing moved. Set the grasp (open, place the grasp point between the jaws, "
                          "close) with 'flinglab run --grasp ask' on a terminal, or in the console's Grasp "
                          "step, then run again")
    while True:
        _, guidance = grasp.next_step(reading, gripper, grasp_point)
        err.print(f"grasp: {reading.text}\n  {guidance}")
        keys = "o open · c close · r read · a activate · q quit"
        answer = None
        with contextlib.suppress(EOFError):
            answer = ask(f"[Enter] go on · {keys} > " if reading.held else f"{keys} > ").strip().lower()
        if answer is None or answer in ("q", "quit"):
            why = "no answer (end of input)" if answer is None else "the operator quit"
            raise GraspNotSet(f"grasp step: {why} before the gripper reported the garment held "
                              f"({reading.text}); nothing moved")
        if answer == "" and reading.held:
            return
        action = _GRASP_KEYS.get(answer[:1]) if answer else None
        if action is None:
            err.print(f"  {keys}" + ("" if reading.held else " (Enter goes on once the garment is held)"))
            continue
        reading = grasp.read(gripper, action)


def _grasp_gate(ctl: Controller, args, err: Console, ask: Any) -> None:
    """The grasp step for a real arm (the twin's jaws hold its garment by themselves)."""
    if ctl.options.robot == "twin":
        return
    garment = ctl.garment
    grasp_step(ctl.gripper(), garment.grasp_point if garment else "", grasp_mode(args), err, ask)


def settings_from_args(args) -> SessionSettings:
    """The session settings of ``run``'s options (``console.settings.FIELDS``); errors name the option."""
    from console.settings import FIELDS

    for key, why in RETIRED_OPTIONS.items():
        if getattr(args, key, None) is not None:
            raise SettingsError(why)
    return SessionSettings.parse({f.key: getattr(args, f.key, None) for f in FIELDS}, names="flag")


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
    if args.category not in CATEGORIES:
        raise SettingsError(f"--category: {args.category!r} is not one of {', '.join(CATEGORIES)}")
    role = getattr(args, "role", None) or "test"
    if role not in GARMENT_ROLES:
        raise SettingsError(f"--role: {role!r} is not one of {', '.join(GARMENT_ROLES)}")
    return GarmentChoice(args.garment, args.category, role, DEFAULT_GRASP[args.category])


def prepare_new_session(ctl: Controller, args, err: Console | None = None, ask: Any = input) -> int:
    settings = settings_from_args(args)  # every option checked before the garment or the arm is touched
    garment = garment_from_args(ctl, args)
    ctl.choose_garment(garment, settings, names="flag")
    if err is not None:
        chosen = ctl.settings
        how = "chosen with --protocol" if settings.protocol else f"from the garment's role ({garment.role})"
        err.print(f"protocol [b]{chosen.protocol}[/b] ({how}): {PROTOCOL_TEXT[chosen.protocol]}")
    if ctl.options.robot == "twin":
        ctl.calibration.auto_calibrate()  # the twin lays its garment flat; the same vision code fits it
    else:
        ctl.calibration.use_stored(ctl.store)
        _grasp_gate(ctl, args, err or Console(stderr=True), ask)  # before the session exists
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
        "protocol": view.protocol, "best_arm": view.best_arm, "best_params": view.best_params,
        "execution_coverages": [list(e) for e in view.exec_coverages],
        "max_coverage": max((r.coverage for r in records if r.counts), default=None),
        "wall_s": round(wall_s, 3),
    }


def _regrasped(ctl: Controller, session, args, err: Console, ask: Any) -> bool:
    """After a pause for want of a grasp (GRASP_LOST, GARMENT_DROPPED, GRIPPER_FAILED): with ``--grasp
    ask``, the operator re-grasps at the prompt and the session resumes (the same action is redone);
    True if it did.  Anything else stays paused."""
    records = session.runner.records
    if (session.runner.finished or not session.runner.paused or not records
            or records[-1].failure not in grasp.REGRASP_TITLES or grasp_mode(args) != "ask"):
        return False
    err.print(f"[yellow]{grasp.REGRASP_TITLES[records[-1].failure]}: {records[-1].message}[/yellow]")
    _grasp_gate(ctl, args, err, ask)
    err.print("re-grasped: resuming, the same action is redone")
    session.resume()
    return True


def open_for_resume(ctl: Controller, session_id: int, err: Console, *, evaluate: bool = False) -> None:
    """Open a session to resume it.  A lock left by a dead process on this host is taken over, saying so
    (asking ``--session`` is the operator's decision to resume); a live holder or one on another host
    is refused with the holder named."""
    import socket

    from sessions.lock import SessionLocked

    try:
        ctl.open_session(session_id, evaluate=evaluate)
    except SessionLocked as exc:
        if not (exc.stale and exc.holder is not None and exc.holder.host == socket.gethostname()):
            raise RuntimeError(str(exc)) from exc
        err.print(f"[yellow]{exc}[/yellow]\n[yellow]taking the stale lock over[/yellow]")
        ctl.open_session(session_id, take_over=True, evaluate=evaluate)


def run_headless(args, *, backend_factory=build_backend, config_overrides: dict | None = None,
                 twin_overrides: dict | None = None, ask: Any = input) -> int:
    """The CLI's ``run``; the keyword arguments are for tests and benchmarks (a small twin, a short
    session, the grasp step's answers)."""
    err = Console(stderr=True)
    try:
        options = BackendOptions(robot=args.robot, host=args.host, camera=args.camera,
                                 gripper=getattr(args, "gripper", None),
                                 gripper_overrides=gripper_overrides_from_args(args),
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
                _grasp_gate(ctl, args, err, ask)  # a refusal leaves the session paused
                err.print(f"resuming: {session.runner.paused_reason}")
                session.resume()
        else:
            prepare_new_session(ctl, args, err, ask)
            session = ctl.session
            err.print(f"session {session.id}: {session.title}")
        if not session.read_only:
            while True:
                while session.step() is not None:
                    pass
                if not _regrasped(ctl, session, args, err, ask):
                    break
            status = "finished" if session.runner.finished else "paused"
        result = summary(ctl, time.perf_counter() - t0, status)
    except GraspNotSet as exc:
        _log.warning("headless run: %s", exc)
        err.print(f"[red]flinglab: {exc}[/red]")
        resumable = ctl.session is not None
        ctl.close()
        return 3 if resumable else 2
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


def evaluation_actions(action: str) -> tuple[str, ...]:
    """``--action`` -> the actions to evaluate: ``mab-best``, ``final`` or ``both``."""
    if action == "both":
        return EVALUATION_ACTIONS
    if action not in EVALUATION_ACTIONS:
        raise SettingsError(f"--action: {action!r} is not one of {', '.join(EVALUATION_ACTIONS)}, both")
    return (action,)


def evaluation_count(raw: object) -> int:
    try:
        n = int(str(raw))
    except ValueError:
        raise SettingsError(f"--n: {raw!r} is not a whole number") from None
    if n < 2:
        raise SettingsError(f"--n: at least 2 flings per action (a std needs two), got {n}")
    return n


def evaluate_headless(args, *, backend_factory=build_backend, twin_overrides: dict | None = None) -> int:
    """``flinglab evaluate SESSION``: the paper's Table 1 evaluation of a finished session -- ``--n``
    flings of the MAB-identified action and of the final one, interleaved, as trials of the session
    (phase ``evaluation``; resumable: running it again goes on), then the Table 1 row.

    Exit codes as ``run --headless``: 0 done, 3 paused (resume with the same command), 2 bad options,
    130 interrupted."""
    err = Console(stderr=True)
    try:
        actions = evaluation_actions(args.action)
        n = evaluation_count(args.n)
        session_id = int(args.session)
        options = BackendOptions(robot=args.robot, host=args.host, camera=args.camera,
                                 gripper=getattr(args, "gripper", None),
                                 gripper_overrides=gripper_overrides_from_args(args),
                                 twin_overrides=dict(twin_overrides or {}))
    except (SettingsError, BackendError) as exc:
        err.print(f"[red]flinglab: {exc}[/red]")
        return 2
    except ValueError:
        err.print(f"[red]flinglab: SESSION: {args.session!r} is not a session id (a whole number)[/red]")
        return 2
    ctl = Controller(options, args.db, backend_factory=backend_factory)
    ctl.listeners.append(Progress(err))
    t0 = time.perf_counter()
    try:
        err.print(f"database {ctl.locations()['database']} · {options.label}")
        from core.protocols import Phase
        from sessions.evaluation import stored_plan

        phase = stored_plan(ctl.store, session_id).phase
        if phase not in (Phase.DONE, Phase.EVALUATION):
            raise SettingsError(f"session {session_id} has not finished learning (phase {phase.value}); "
                                "evaluate it once it has")
        open_for_resume(ctl, session_id, err, evaluate=True)
        session = ctl.session
        if session.read_only:
            raise SettingsError(f"session {session_id} is {session.final_status}: it cannot be evaluated")
        if session.runner.paused:
            err.print(f"resuming: {session.runner.paused_reason}")
            session.resume()
        session.start_evaluation(actions, n)
        err.print(f"{session.title} · {session.runner.plan.phase_reason}")
        while session.step() is not None:
            pass
        status = "finished" if session.runner.finished else "paused"
        row = ctl.table1_row()
        paused_reason = session.runner.paused_reason
    except KeyboardInterrupt:
        ctl.stop()
        err.print(f"[yellow]interrupted: the evaluation of session {session_id} is paused; run the same "
                  "command to go on[/yellow]")
        ctl.close()
        return 130
    except (SettingsError, BackendError, ValueError, RuntimeError, OSError) as exc:
        err.print(f"[red]flinglab: {exc}[/red]")
        ctl.close()
        return 2
    ctl.close()
    if status == "paused":
        err.print(f"[yellow]evaluation of session {session_id} paused: {paused_reason}; run the same "
                  "command to go on[/yellow]")
    print(json.dumps({**row.to_dict(), "status": status, "wall_s": round(time.perf_counter() - t0, 3)},
                     indent=2, default=float) if args.json else row.text())
    return 0 if status == "finished" else 3
