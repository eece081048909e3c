"""What the screens show, computed from the runner's view and the trial records in one place, so the
screens never reach into ``core.runner`` types themselves and tests can assert on plain values."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import StrEnum

from console.components.arm_grid import GridLayout, grid_layout
from console.components.arm_table import ArmRow
from console.components.plots import PlotPoint
from core.params import ParamSpace
from core.protocols import Phase, TrialRecord, TrialStatus


class SessionState(StrEnum):
    """What the console's open session is doing (FINISHED and ABORTED are also database statuses)."""

    IDLE = "idle"  # no session, or opened and not started yet
    RUNNING = "running"  # the robot worker runs trials
    STOPPING = "stopping"  # paused or stopped while the trial in motion finishes
    PAUSED = "paused"
    FINISHED = "finished"
    ABORTED = "aborted"
    FAILED = "failed"  # the robot worker stopped on an error; the session was closed, resumable


EVENT_LOG_LINES = 200


@dataclass(frozen=True)
class EventLog:
    """The session's event lines, newest last.  ``total`` counts every line added in this ``epoch`` (a
    new session starts a new epoch), so a screen that watches it writes only the lines it has not."""

    lines: tuple[str, ...] = ()
    total: int = 0
    epoch: int = 0

    def add(self, line: str) -> EventLog:
        return EventLog((*self.lines, line)[-EVENT_LOG_LINES:], self.total + 1, self.epoch)

    def cleared(self) -> EventLog:
        return EventLog((), 0, self.epoch + 1)

    def since(self, total: int) -> tuple[str, ...]:
        """The lines added after the first ``total`` (as many as are still kept)."""
        new = self.total - total
        return self.lines[-new:] if new > 0 else ()


@dataclass(frozen=True)
class Dashboard:
    title: str = "no session"
    phase: str = "-"
    state: SessionState = SessionState.IDLE
    n_trials: int = 0
    trial_cap: int | None = None
    last_coverage: float | None = None
    best_arm: int | None = None
    ei_threshold: float | None = 0.015  # None: the EI stop is off
    max_ei: float | None = None
    arms: tuple[ArmRow, ...] = ()
    grid: GridLayout | None = None  # where each arm sits in the bandit's grid; None: table only
    cem_done: int = 0
    cem_total: int = 0
    cem_text: str = ""
    best_action: tuple[tuple[str, float, str], ...] = ()
    execution_rule: str = ""
    execution_coverages: tuple[float | None, ...] = ()
    points: tuple[PlotPoint, ...] = ()
    finished: bool = False
    reason: str = ""
    message: str = ""
    settings: tuple[tuple[str, str], ...] = ()  # core.runner.SessionConfig.describe()
    mab_trials: int = 0
    evaluation: str = ""  # core.evaluation.EvaluationSummary.text(), once evaluation flings exist
    gripper: str = ""  # console.grasp.check_line of the executor's last grasp check

    @property
    def paused(self) -> bool:
        return self.state is SessionState.PAUSED

    def status_text(self) -> str:
        cap = "?" if self.trial_cap is None else str(self.trial_cap)
        last = "—" if self.last_coverage is None else f"{self.last_coverage * 100:.1f}%"
        ei = "—" if self.max_ei is None else f"{self.max_ei * 100:.2f}%"
        count = (f"{len(self.points)} trials" if self.finished
                 else f"trial {self.n_trials} of {cap} in this phase")
        lines = [
            f"phase [b]{self.phase}[/b] · {self.state} · {count} · "
            f"last coverage [b]{last}[/b] · max EI {ei} ("
            + ("no EI stop" if self.ei_threshold is None else f"stop < {self.ei_threshold * 100:.2f}%") + ")",
        ]
        if self.cem_text:
            lines.append(self.cem_text)
        if self.gripper:
            lines.append(self.gripper)
        if self.message:
            lines.append(self.message)
        return "\n".join(lines)

    def execution_text(self) -> str:
        done = [c for c in self.execution_coverages if c is not None]
        best = f"{max(done) * 100:.1f}%" if done else "—"
        return (f"phase [b]{self.phase}[/b] · {self.state} · stop rule [b]{self.execution_rule or '—'}[/b]"
                f" · flings {len(self.execution_coverages)} · best {best}"
                + (f"\n{self.reason}" if self.reason else ""))

    def summary_text(self) -> str:
        """Review's overview, a few lines at 80 columns (the title bar names the session): how it ended,
        the trials, the best arm and the execution."""
        counted = [p.coverage for p in self.points if p.counts and p.coverage is not None]
        by_phase: dict[str, int] = {}
        for p in self.points:
            by_phase[p.phase] = by_phase.get(p.phase, 0) + 1
        phases = ", ".join(f"{k} {v}" for k, v in by_phase.items()) or "none"
        done = [c for c in self.execution_coverages if c is not None]
        return "\n".join([
            f"[b]{self.state}[/b]" + (f" · {self.reason}" if self.reason else ""),
            f"trials {len(self.points)} ({phases}) · counted {len(counted)}: "
            f"mean {_pct(sum(counted) / len(counted)) if counted else '—'}, "
            f"max {_pct(max(counted)) if counted else '—'}",
            f"best arm {self.best_arm if self.best_arm is not None else '—'} · execution: {len(done)} "
            f"flings, best {_pct(max(done)) if done else '—'} · d: best action and settings",
        ])

    def details_text(self) -> str:
        """Review's details: the best action in full, the execution rule, every setting."""
        best_action = ", ".join(f"{n}={v:.3g}{u and ' ' + u}" for n, v, u in self.best_action) or "—"
        return "\n\n".join(line for line in (
            f"best action: {best_action}", f"execution rule: {self.execution_rule or '—'}",
            self.settings_text()) if line)

    def settings_text(self) -> str:
        return "settings: " + " · ".join(f"{k} {v}" for k, v in self.settings) if self.settings else ""

    def table1_text(self) -> str:
        """The session's row of the paper's Table 1 (Evaluate runs the flings it needs)."""
        if not self.settings:
            return ""
        row = self.evaluation or "not evaluated yet: Evaluate flings the MAB-best and final actions"
        return f"Table 1 · # {self.mab_trials} MAB trials · {row}"


def _pct(x: float) -> str:
    return f"{x * 100:.1f}%"


def plot_points(records: Sequence[TrialRecord]) -> tuple[PlotPoint, ...]:
    return tuple(PlotPoint(r.coverage if r.status is TrialStatus.DONE else None, r.phase.value, r.counts)
                 for r in records)


def build_dashboard(view, records: Sequence[TrialRecord], space: ParamSpace, *, title: str,
                    state: SessionState,
                    execution_rule: str = "", message: str = "", gripper: str = "") -> Dashboard:
    """Everything on screen, from one ``core.runner.RunnerView`` (None before the first) and the log."""
    points = plot_points(records)
    exec_cov = tuple(r.coverage if r.status is TrialStatus.DONE else None
                     for r in records if r.phase is Phase.EXECUTION)
    if view is None:
        return Dashboard(title=title, state=state, points=points, execution_coverages=exec_cov,
                         n_trials=len(records), message=message, execution_rule=execution_rule,
                         gripper=gripper)
    return replace(
        _from_view(view, records, space, title=title, state=state, points=points, exec_cov=exec_cov,
                   execution_rule=execution_rule, message=message), gripper=gripper)


def _from_view(view, records, space, *, title, state, points, exec_cov, execution_rule, message) -> Dashboard:
    arms = tuple(ArmRow(k, label, int(n), float(m), float(sd), float(ei)) for k, (label, n, m, sd, ei) in
                 enumerate(zip(view.arm_labels, view.arm_pulls, view.arm_mean, view.arm_std, view.arm_ei,
                               strict=True)))
    phase = view.phase.value
    per_iteration = max(1, view.trial_cap // max(1, view.cem_iterations)) if phase == "cem" else 0
    cem_total = view.trial_cap if phase == "cem" else 0
    cem_done = view.trials_in_phase if phase == "cem" else 0
    cem_text = ""
    if view.cem_arm is not None:
        it = min(view.cem_iteration + 1, view.cem_iterations) if phase == "cem" else view.cem_iterations
        cem_text = (f"CEM in arm {view.cem_arm}: iteration {it} of {view.cem_iterations}"
                    + (f" · trial {cem_done} of {cem_total} ({per_iteration} per iteration)" if phase == "cem"
                       else " · done"))
    best = view.exec_params or view.best_params
    units = {r.name: r.unit for r in space.ranges}
    best_action = tuple((name, float(v), units.get(name, "")) for name, v in best.items())
    if view.finished:
        state = SessionState.FINISHED
    elif view.paused_reason and state is SessionState.IDLE:
        state = SessionState.PAUSED
    # the trial counter speaks of the phase in progress: "trial n of the cap" (paper: iteration cap)
    return Dashboard(
        title=title, phase=phase, state=state, n_trials=view.trials_in_phase, trial_cap=view.trial_cap,
        last_coverage=view.last_coverage, best_arm=view.best_arm, ei_threshold=view.ei_threshold,
        max_ei=max(view.arm_ei) if view.arm_ei else None, arms=arms, grid=grid_layout(space),
        cem_done=cem_done, cem_total=cem_total,
        cem_text=cem_text, best_action=best_action, execution_rule=view.exec_rule or execution_rule,
        execution_coverages=exec_cov, points=points, finished=view.finished,
        reason=view.finish_reason or view.phase_reason,
        message=message or (f"paused: {view.paused_reason}" if view.paused_reason else ""),
        settings=view.settings, mab_trials=sum(view.arm_pulls),
        evaluation=view.evaluation.text() if view.evaluation is not None and view.evaluation.actions else "",
    )
