"""One line of text per runner event (Rich markup), for the console's event log and the headless run's
progress alike, so both tell the operator the same thing in the same words."""

from __future__ import annotations

from typing import Any

from core.runner import PhaseChanged, SessionFinished, SessionPaused, TrialFinished, TrialStarted


def _trial(record) -> str:
    arm = f"arm {record.arm:>2}" if record.arm is not None else "      "
    return f"trial {record.idx:>3} {record.phase.value:<9} {arm}"


def describe_event(event: Any) -> str | None:
    """The line for a ``core.runner`` event; None for an event the operator need not read."""
    if isinstance(event, TrialStarted):
        return f"{_trial(event.record)} started"
    if isinstance(event, TrialFinished):
        r, v = event.record, event.view
        if r.coverage is None:
            code = r.failure.value if r.failure else "?"
            return f"[red]{_trial(r)} failed: {code}: {r.message}[/red]"
        ei = f"{max(v.arm_ei) * 100:5.2f}%" if v.arm_ei else "  —  "
        warn = f"  ⚠ {'; '.join(r.warnings)}" if r.warnings else ""
        return (f"{_trial(r)} coverage [b]{r.coverage * 100:5.1f}%[/b]  phase {v.trials_in_phase}/"
                f"{v.trial_cap}  max EI {ei}{warn}")
    if isinstance(event, PhaseChanged):
        return f"[b]phase → {event.phase.value}[/b]: {event.reason}"
    if isinstance(event, SessionPaused):
        return f"[yellow]paused: {event.reason}[/yellow]"
    if isinstance(event, SessionFinished):
        return f"[b green]finished[/b green]: {event.view.finish_reason}"
    return None
