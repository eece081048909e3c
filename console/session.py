"""One open session and the operator's commands on it: step the runner (the robot worker does), stop,
pause, resume, mark the last trial invalid, correct its coverage, export.  The session holds the writer
lock of its log until it is closed; a finished or aborted one is open read-only, for review.

Thread use: ``step`` runs on the robot worker's thread, everything else on the UI thread between trials;
``stop`` and ``pause`` are safe from any thread (they only set flags in the runner and ask the executor
to halt).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from core.protocols import TrialRecord


class OpenSession:
    def __init__(self, session_id: int, title: str, runner, log, *, final_status: str | None = None,
                 notify: Callable[[Any], None] | None = None) -> None:
        self.id = session_id
        self.title = title
        self.runner = runner  # core.runner.SessionRunner
        self.log = log  # sessions.store.SessionLog (or the read-only review log)
        self.final_status = final_status  # "finished" or "aborted": open read-only, for review
        self._notify = notify

    @property
    def read_only(self) -> bool:
        return self.final_status is not None

    @property
    def evaluating(self) -> bool:
        """In its evaluation trials: the learning finished, and the session's status stays ``finished``
        whatever the evaluation does (paused, resumed, interrupted), so the prior library keeps it."""
        from core.protocols import Phase

        return self.runner is not None and self.runner.plan.phase is Phase.EVALUATION

    def on_event(self, event: Any) -> None:
        """The runner's events: the status goes to the database, a copy of each record to listeners."""
        from core.runner import SessionFinished, SessionPaused, TrialFinished, TrialStarted

        if isinstance(event, SessionPaused) and not self.evaluating:
            self.log.set_status("paused", event.reason)
        elif isinstance(event, SessionFinished):
            self.log.set_status("finished", event.view.finish_reason)
        if isinstance(event, TrialStarted | TrialFinished):
            # The runner goes on mutating its record; listeners get a copy of it as of now.
            event = replace(event, record=TrialRecord.from_dict(event.record.to_dict()))
        if self._notify is not None:
            self._notify(event)

    # -- running ----------------------------------------------------------------------------------
    def step(self) -> TrialRecord | None:
        return self.runner.step()

    def resume(self) -> None:
        """Clear a pause (after a stop, a protective stop recovered, or the operator's pause)."""
        self.runner.unpause()
        if not self.evaluating:
            self.log.set_status("running")

    def pause(self) -> None:
        """Pause after the trial in motion (it finishes and is committed first)."""
        self.runner.pause()

    def stop(self) -> None:
        """Halt the arm now (runner.abort -> executor.request_stop); the session stays resumable."""
        if not self.read_only and not self.runner.finished:  # nothing moves in a finished session
            self.runner.abort()

    def start_evaluation(self, actions: tuple[str, ...], n: int) -> None:
        """Evaluation trials (the paper's Table 1) of a session opened with ``evaluate=True`` or
        resumed in its evaluation: ``n`` flings of each of ``actions``
        (``core.vocabulary.EVALUATION_ACTIONS``); ``step`` then runs them."""
        from console.settings import SettingsError

        if self.read_only:
            raise SettingsError(f"session {self.id} is open for review only; open it for evaluation")
        try:
            self.runner.start_evaluation(tuple(actions), n)
        except ValueError as exc:
            raise SettingsError(f"evaluate session {self.id}: {exc}") from exc

    # -- amending the last trial (between trials) -------------------------------------------------
    def mark_last_invalid(self, reason: str) -> TrialRecord:
        return _copy(self.runner.mark_last_invalid(reason))

    def correct_last(self, coverage: float, note: str) -> TrialRecord:
        return _copy(self.runner.correct_last(coverage, note))

    # -- export and close -------------------------------------------------------------------------
    def export(self, store, fmt: str, folder: Path) -> Path:
        """Write the trials and summary as ``session-NNNN.<fmt>`` into ``folder``."""
        from sessions.export import export_session

        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"session-{self.id:04d}.{fmt}"
        path.write_text(export_session(store, self.id, fmt))
        return path

    def close(self) -> None:
        """Release the writer lock (a running session is left paused, resumable; a finished one opened
        for evaluation and left without an evaluation to run stays finished)."""
        if not self.read_only and self.runner is not None and self.runner.finished:
            self.log.set_status("finished", self.runner.plan.finish_reason)
        self.log.close()


def _copy(record: TrialRecord) -> TrialRecord:
    return TrialRecord.from_dict(record.to_dict())


class ReviewLog:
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

    commit_initial = begin = commit = set_status = _refuse

    def close(self) -> None:
        self._log.close()


class NoExecutor:
    """Stand-in for a finished session opened for review: it never moves anything."""

    def execute(self, params):
        raise RuntimeError("a finished session opened for review runs no trial")

    def request_stop(self) -> None:
        pass


class NoSensor:
    def measure(self):
        raise RuntimeError("a finished session opened for review measures nothing")
