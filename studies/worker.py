"""One run of a study, wherever it executes: a process of the local pool, a Ray worker on another
machine, or the study's own process.

The run writes an ordinary session (``core.runner.SessionRunner`` over the twin, committed trial by
trial through ``sessions.log.SqliteTrialLog``, exactly as the console runs one) into a store of its
own in a temporary folder, and returns that session as plain data (``sessions.study_runs.session_rows``)
for the study's process to import.  Nothing is shared between runs, so a worker on another machine
needs no path to the study's files.  A run killed halfway (SIGKILL: no ``finally``) leaves its
folder, named for the process that owned it (``flinglab-run-<pid>-*``); the next run on that machine
removes every such folder of this user whose process is gone (:func:`remove_stale_run_dirs`).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from pathlib import Path
from typing import Protocol

MAX_REDOS = 5  # a failed trial is redone (the runner's rule); this many in a row fail the run
RUN_DIR_PREFIX = "flinglab-run-"
_RUN_DIR = re.compile(re.escape(RUN_DIR_PREFIX) + r"(\d+)-")


class RunFailed(RuntimeError):
    """A run could not finish; the message names the run and the last failure."""


class TrialCounter(Protocol):
    def put(self, item: int) -> None: ...


def execute_run(spec_dict: dict, progress: TrialCounter | None = None) -> dict:
    """Run the :class:`studies.spec.RunSpec` ``spec_dict``; ``progress.put(1)`` after every trial.
    Returns ``{"key", "rows", "trials", "wall_s", "cpu_s", "host", "pid"}`` (``cpu_s``: this process's
    CPU time for the run, the load-independent measure of its cost)."""
    from core.runner import SessionConfig, SessionRunner
    from sessions.store import Store
    from sessions.study_runs import session_rows
    from studies.spec import RunSpec
    from studies.twin import twin_stack

    spec = RunSpec.from_dict(spec_dict)
    config = SessionConfig.from_dict(spec.config)
    remove_stale_run_dirs()
    t0, c0 = time.perf_counter(), time.process_time()
    from robot.sim.garments import get_garment

    garment = get_garment(spec.garment)
    grasp = spec.grasp or garment.default_grasp
    stack = twin_stack(spec.garment, grasp, spec.seed, spec.twin)
    run_dir = tempfile.TemporaryDirectory(prefix=f"{RUN_DIR_PREFIX}{os.getpid()}-")
    with run_dir as tmp, Store(Path(tmp) / "run.sqlite") as store:
        try:
            store.ensure_garment(garment.name, garment.category, garment.role)
            cal = store.add_calibration(garment.name, stack.calibration, table_region=stack.region,
                                        quality=stack.quality)
            sid = store.create_session(garment.name, config, backend="twin", grasp_point=grasp,
                                       operator=f"study {spec.study}: {spec.key}", calibration_id=cal.id)
            with store.open_log(sid) as log:
                runner = SessionRunner(config, stack.executor, stack.sensor, log)
                reason = _run_to_end(runner, spec, progress)
                log.set_status("finished", reason)
            rows = session_rows(store, sid)
        finally:
            stack.close()
    return {"key": spec.key, "rows": rows, "trials": len(rows["trials"]),
            "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
            "host": os.uname().nodename, "pid": os.getpid()}


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's: alive
        return True
    return True


def remove_stale_run_dirs(root: str | os.PathLike | None = None) -> list[str]:
    """Remove the run folders under ``root`` (the temp folder) left by killed runs: named
    ``flinglab-run-<pid>-*``, owned by this user, and ``pid`` no longer running.  Returns their paths."""
    removed = []
    base = root if root is not None else tempfile.gettempdir()
    try:
        entries = list(os.scandir(base))
    except OSError:
        return removed
    for entry in entries:
        match = _RUN_DIR.match(entry.name)
        if match is None or not entry.is_dir(follow_symlinks=False):
            continue
        try:
            if entry.stat(follow_symlinks=False).st_uid != os.getuid():
                continue
        except OSError:
            continue
        if not _process_alive(int(match.group(1))):
            shutil.rmtree(entry.path, ignore_errors=True)
            removed.append(entry.path)
    return removed


def _run_to_end(runner, spec, progress: TrialCounter | None = None) -> str:
    """Trials until the session finishes, then its evaluation (``spec.evaluate``) if it asks for one;
    returns why the session ended."""
    redos = 0
    while True:
        if runner.finished:
            if not spec.evaluate or runner.plan.evaluation is not None:
                return runner.plan.phase_reason
            runner.start_evaluation(spec.evaluate, spec.evaluations)
            continue
        if runner.paused:
            redos += 1
            if redos > MAX_REDOS:
                raise RunFailed(f"run {spec.key!r} ({spec.garment}): {MAX_REDOS} trials in a row failed; "
                                f"last: {runner.paused_reason}")
            runner.unpause()
        record = runner.step()
        if record is not None and record.coverage is not None:
            redos = 0
        if record is not None and progress is not None:
            progress.put(1)
