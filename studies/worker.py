"""One run of a study, wherever it executes: a process of the local pool, a Ray worker on another
machine, or the study's own process.

The run writes an ordinary session (``core.runner.SessionRunner`` over the twin, committed trial by
trial through ``sessions.log.SqliteTrialLog``, exactly as the console runs one) into a store of its
own in a temporary folder, and returns that session as plain data (``sessions.study_runs.session_rows``)
for the study's process to import.  Nothing is shared between runs, so a worker on another machine
needs no path to the study's files, and a run killed halfway leaves nothing behind.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Protocol

from core.protocols import Phase

LEARNING_PHASES = (Phase.MAB, Phase.CEM, Phase.BASELINE)
MAX_REDOS = 5  # a failed trial is redone (the runner's rule); this many in a row fail the run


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
    t0, c0 = time.perf_counter(), time.process_time()
    from robot.sim.garments import get_garment

    garment = get_garment(spec.garment)
    grasp = spec.grasp or garment.default_grasp
    stack = twin_stack(spec.garment, grasp, spec.seed, spec.twin)
    with tempfile.TemporaryDirectory(prefix="flinglab-run-") as tmp, Store(Path(tmp) / "run.sqlite") as store:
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


def _run_to_end(runner, spec, progress: TrialCounter | None = None) -> str:
    redos = 0
    while True:
        if runner.finished:
            return runner.plan.finish_reason
        if spec.end == "learning" and runner.plan.phase not in LEARNING_PHASES:
            return f"study: learning over ({runner.plan.phase_reason})"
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
