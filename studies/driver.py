"""Running a study: plan its runs stage by stage, skip the ones the store already holds, run the rest
on a dispatcher, import each finished run into the study's store, then analyse and write the report.

A study module (``studies.methods`` and its siblings) provides ``NAME``, ``TITLE``, ``PAPER_REF``,
``stages(ctx)`` — a list of functions from the finished runs so far to the next runs (a later stage
may depend on an earlier one's sessions: the priors study's tests use the priors built from its
training runs) — ``estimate(ctx)``, an upper bound of its trials, and ``analyse(ctx, results)``.

Resume: the store's ``study_runs`` table says which runs finished (``sessions.study_runs``); a run is
imported in one transaction once it has finished, so a study killed at any moment loses at most the
runs in flight, and a restart plans the same runs (they depend only on the preset, the seeds and the
finished runs) and runs only the missing ones.  The analysis reads the sessions by run key, never by
session id or finishing order, so the report is the same however the runs were scheduled.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from core.protocols import Phase, TrialRecord
from sessions.store import Store
from sessions.study_runs import StudyRun, import_run, study_runs
from studies.spec import STUDY_NAMES, Preset, RunSpec


class StudyError(RuntimeError):
    """A study cannot go on; the message says why and what to do."""


@dataclass(frozen=True)
class StudyContext:
    preset: Preset
    seeds: int

    @property
    def twin(self) -> dict:
        return dict(self.preset.twin)

    def describe(self) -> str:
        return f"preset {self.preset.name}, {self.seeds} seed(s)"


class RunResult:
    """One finished run, read back from the study's store."""

    def __init__(self, store: Store, run: StudyRun) -> None:
        self.store = store
        self.run = run
        self.spec = RunSpec.from_dict(run.spec)
        self.session_id = run.session_id

    @cached_property
    def records(self) -> list[TrialRecord]:
        """The trials that counted (fed to the learner), in order."""
        with self.store.open_log(self.session_id, writer=False) as log:
            return [r for r in log.records() if r.counts]

    @cached_property
    def plan(self):
        """The session's plan (``core.runner.SessionPlan``) after its last trial."""
        from core.runner import SessionConfig, SessionPlan

        with self.store.open_log(self.session_id, writer=False) as log:
            snapshot = log.latest_snapshot()
        return SessionPlan.from_state(SessionConfig.from_dict(self.spec.config), snapshot["plan"])

    def coverages(self, *phases: Phase) -> list[float]:
        return [float(r.coverage) for r in self.records if not phases or r.phase in phases]


class Results:
    """The finished runs of ``study`` in ``store``, by run key."""

    def __init__(self, store: Store, study: str) -> None:
        self.store = store
        self.study = study
        self._cache: dict[str, RunResult] = {}
        self.refresh()

    def refresh(self) -> None:
        self._runs = study_runs(self.store, self.study)

    def __contains__(self, key: str) -> bool:
        return key in self._runs

    def __getitem__(self, key: str) -> RunResult:
        if key not in self._runs:
            raise StudyError(f"study {self.study!r} has no finished run {key!r} in {self.store.path}")
        if key not in self._cache:
            self._cache[key] = RunResult(self.store, self._runs[key])
        return self._cache[key]

    def stored(self) -> dict[str, StudyRun]:
        return dict(self._runs)


@dataclass
class StudyOutcome:
    name: str
    report: Path
    wall_s: float
    runs_run: int
    runs_skipped: int
    trials_run: int
    claims: list = field(default_factory=list)


class _Progress:
    """Rich progress: trials done of the expected total, rate, time left."""

    def __init__(self, console, title: str, total: int) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._t0 = time.perf_counter()
        self._progress = Progress(TextColumn("[b]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                  TextColumn("trials · {task.fields[rate]}"), TimeElapsedColumn(),
                                  TextColumn("left"), TimeRemainingColumn(), console=console,
                                  disable=console is None, transient=False)
        self._task = self._progress.add_task(title, total=max(total, 1), rate="–")
        self._done = 0

    def __enter__(self) -> _Progress:
        self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.stop()

    def trials(self, n: int) -> None:
        self._done += n
        elapsed = time.perf_counter() - self._t0
        rate = f"{self._done / elapsed * 60:.0f}/min" if elapsed > 0 else "–"
        self._progress.update(self._task, advance=n, rate=rate)

    def adjust_total(self, delta: int) -> None:
        task = self._progress.tasks[0]
        self._progress.update(self._task, total=max(task.total + delta, self._done, 1))


def run_study(module: Any, ctx: StudyContext, store: Store, dispatcher, out_dir: Path, *, console=None,
              log: Callable[[str], None] = lambda s: None) -> StudyOutcome:
    """Run study ``module`` to its report in ``out_dir / module.NAME``."""
    from studies.report import write_report

    name = module.NAME
    t0 = time.perf_counter()
    load_start = list(os.getloadavg())
    commit = _commit()  # before the runs: the code that runs them, whatever is committed meanwhile
    results = Results(store, name)
    ran = skipped = trials = 0
    where: dict[str, dict] = {}
    for number, stage in enumerate(module.stages(ctx), 1):
        specs = stage(results)
        keys = [s.key for s in specs]
        if len(set(keys)) != len(keys):
            raise StudyError(f"study {name!r} planned one run key twice (a bug in its plan)")
        stored = results.stored()
        pending = []
        for spec in specs:
            found = stored.get(spec.key)
            if found is None:
                pending.append(spec)
            elif found.spec != spec.to_dict():
                raise StudyError(f"{store.path} already holds run {spec.key!r} of study {name!r} with other "
                                 "settings (another preset or seed count?); use another --out or --db")
        skipped += len(specs) - len(pending)
        if not pending:
            continue
        pending.sort(key=lambda s: -s.expected_trials())  # longest first: the pool ends together
        expected = {s.key: s.expected_trials() for s in pending}
        title = f"{name} · stage {number}: {len(pending)} run(s)"
        log(f"{title} ({len(specs) - len(pending)} already done) on {dispatcher.label}")
        with _Progress(console, title, sum(expected.values())) as progress:
            def on_run(spec_dict: dict, result: dict, expected=expected, progress=progress) -> None:
                nonlocal ran, trials
                import_run(store, name, spec_dict["key"], spec_dict, result["rows"])
                ran += 1
                trials += result["trials"]
                where[spec_dict["key"]] = {k: result[k] for k in ("host", "pid", "trials", "wall_s", "cpu_s")}
                progress.adjust_total(result["trials"] - expected[spec_dict["key"]])

            dispatcher.run([s.to_dict() for s in pending], progress.trials, on_run)
        results.refresh()
    report = module.analyse(ctx, results)
    path = write_report(report, out_dir / name)
    wall = time.perf_counter() - t0
    (out_dir / name / "run.json").write_text(json.dumps({
        "study": name, "preset": ctx.preset.name, "seeds": ctx.seeds, "wall_s": round(wall, 1),
        "runs_run": ran, "runs_skipped": skipped, "trials_run": trials, "dispatcher": dispatcher.label,
        "runs_cpu_s": round(sum(w["cpu_s"] for w in where.values()), 1),
        "load_average_start": load_start, "load_average": list(os.getloadavg()),
        "flinglab_commit": commit, "database": str(store.path),
        "runs": where,
    }, indent=2) + "\n")
    return StudyOutcome(name, path, wall, ran, skipped, trials, report.claims)


def _commit() -> str | None:
    """The git commit of the code that runs (run.json: which twin produced the numbers), ``-dirty`` when
    a tracked Python file differs from it."""
    import subprocess

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True,
                              text=True, timeout=10)

    try:
        head = git("rev-parse", "--short", "HEAD")
        if head.returncode != 0 or not head.stdout.strip():
            return None
        dirty = git("diff", "--quiet", "HEAD", "--", "*.py").returncode == 1
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("-dirty" if dirty else "")


def study_module(name: str):
    import importlib

    if name not in STUDY_NAMES:
        raise StudyError(f"unknown study {name!r}; studies: {', '.join(STUDY_NAMES)}, all")
    return importlib.import_module(f"studies.{name}")
