"""Evaluation runs: the paper's Table 1 comparison of the MAB-identified action and the final one.

Paper, Table 1: "columns ... are the average coverage (mean +- std) achieved by the best MAB-identified
action (prior to CEM) and by MAB+CEM, where we execute each action 20 times"; "The p-values are from
t-tests comparing whether the mean coverage of the action identified by MAB+CEM significantly improves
on the MAB-identified action".

Choices the paper leaves open, made here:

- The two actions' flings are interleaved (A, B, A, B, ...), not run in two blocks, so that a slow drift
  of the garment or the lighting over the run falls on both alike.
- The test is Welch's unequal-variance t-test (``scipy.stats.ttest_ind(equal_var=False)``): the CEM
  action's spread need not equal the arm centre's.  ``p`` is two-sided; ``p_greater`` is the one-sided
  p of "final > mab-best", the paper's wording ("significantly improves"), reported beside it.
- std is the sample std (ddof = 1).
- The schedule is a pure function of the flings so far (no random draw), so a resumed evaluation
  proposes exactly what the uninterrupted one would.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from core.learner import Proposal
from core.params import Params
from core.vocabulary import EVALUATION_ACTIONS

DEFAULT_N = 20  # paper: "we execute each action 20 times"


@dataclass(frozen=True)
class ActionStats:
    """One evaluated action: its flings' coverage mean and sample std."""

    action: str
    params: Params
    arm: int | None
    n: int
    mean: float | None
    std: float | None

    @classmethod
    def of(cls, action: str, params: Params, arm: int | None, coverages: Sequence[float]) -> ActionStats:
        c = np.asarray(coverages, dtype=float)
        return cls(action, dict(params), arm, int(c.size), float(c.mean()) if c.size else None,
                   float(c.std(ddof=1)) if c.size > 1 else None)

    def text(self) -> str:
        if self.mean is None:
            return "—"
        spread = f" ± {self.std * 100:.1f}" if self.std is not None else ""
        return f"{self.mean * 100:.1f}{spread} % (n {self.n})"


@dataclass(frozen=True)
class EvaluationSummary:
    """Per-action statistics and the Welch t-test between ``final`` and ``mab-best`` when both ran."""

    actions: tuple[ActionStats, ...]
    t: float | None = None
    p: float | None = None  # two-sided
    p_greater: float | None = None  # one-sided: final > mab-best

    def get(self, action: str) -> ActionStats | None:
        return next((a for a in self.actions if a.action == action), None)

    def text(self) -> str:
        parts = [f"{a.action} {a.text()}" for a in self.actions]
        if self.p is not None:
            parts.append(f"p {format_p(self.p)} (Welch, two-sided; one-sided {format_p(self.p_greater)})")
        return " · ".join(parts) or "no evaluation flings yet"

    def to_dict(self) -> dict:
        return {"actions": {a.action: {"params": a.params, "arm": a.arm, "n": a.n, "mean": a.mean,
                                       "std": a.std} for a in self.actions},
                "t": self.t, "p": self.p, "p_greater": self.p_greater}


def format_p(p: float | None) -> str:
    if p is None or not math.isfinite(p):
        return "—"
    return f"{p:.3f}" if p >= 1e-3 else f"{p:.0e}"


def welch(final: Sequence[float], mab_best: Sequence[float]) -> tuple[float, float, float] | None:
    """(t, two-sided p, one-sided p of final > mab-best), or None with fewer than 2 flings of either or
    no spread at all (the statistic is undefined)."""
    from scipy import stats

    a, b = np.asarray(final, dtype=float), np.asarray(mab_best, dtype=float)
    if a.size < 2 or b.size < 2 or (a.std() == 0 and b.std() == 0):
        return None
    two = stats.ttest_ind(a, b, equal_var=False)
    one = stats.ttest_ind(a, b, equal_var=False, alternative="greater")
    return float(two.statistic), float(two.pvalue), float(one.pvalue)


class Evaluation:
    """The evaluation flings of one session: which actions, how many each, and their coverages.

    ``request(actions, n)`` asks for ``n`` flings of each of ``actions``; coverages already recorded for
    an action count, so a second request resumes or extends the first.  Plain-data state.
    """

    def __init__(self, actions: Mapping[str, Params], arms: Mapping[str, int | None]) -> None:
        unknown = sorted(set(actions) - set(EVALUATION_ACTIONS))
        if unknown:
            raise ValueError(f"unknown evaluation action(s) {', '.join(unknown)}; known: "
                             f"{', '.join(EVALUATION_ACTIONS)}")
        self.actions = {a: dict(actions[a]) for a in EVALUATION_ACTIONS if a in actions}
        self.arms = {a: arms.get(a) for a in self.actions}
        self.coverages: dict[str, list[float]] = {a: [] for a in self.actions}
        self.target: dict[str, int] = {}  # the open request: action -> flings wanted

    def request(self, actions: Sequence[str], n: int) -> None:
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ValueError(f"evaluation flings per action must be a whole number >= 1, got {n!r}")
        missing = [a for a in actions if a not in self.actions]
        if missing:
            raise ValueError(f"no {', '.join(missing)} action to evaluate; have {', '.join(self.actions)}")
        self.target = {a: n for a in EVALUATION_ACTIONS if a in actions}

    # -- the schedule -----------------------------------------------------------------------------
    def _next(self) -> str:
        open_ = [a for a, n in self.target.items() if len(self.coverages[a]) < n]
        if not open_:
            raise RuntimeError("the evaluation is complete; nothing to propose")
        return min(open_, key=lambda a: len(self.coverages[a]))  # ties: EVALUATION_ACTIONS order

    def propose(self) -> Proposal:
        action = self._next()
        return Proposal(dict(self.actions[action]), self.arms[action])

    def observe(self, coverage: float) -> None:
        self.coverages[self._next()].append(float(coverage))

    @property
    def done(self) -> bool:
        return all(len(self.coverages[a]) >= n for a, n in self.target.items())

    @property
    def planned(self) -> int:
        return sum(self.target.values())

    @property
    def flung(self) -> int:
        return sum(min(len(self.coverages[a]), n) for a, n in self.target.items())

    def summary(self) -> EvaluationSummary:
        stats = tuple(ActionStats.of(a, self.actions[a], self.arms[a], c)
                      for a, c in self.coverages.items() if c)
        test = None
        if "final" in self.coverages and "mab-best" in self.coverages:
            test = welch(self.coverages["final"], self.coverages["mab-best"])
        return EvaluationSummary(stats, *(test or (None, None, None)))

    # -- plain data -------------------------------------------------------------------------------
    def to_state(self) -> dict:
        return {"actions": {a: dict(p) for a, p in self.actions.items()}, "arms": dict(self.arms),
                "coverages": {a: list(c) for a, c in self.coverages.items()}, "target": dict(self.target)}

    @classmethod
    def from_state(cls, state: Mapping) -> Evaluation:
        ev = cls({a: {k: float(v) for k, v in p.items()} for a, p in state["actions"].items()},
                 state["arms"])
        ev.coverages = {a: [float(c) for c in state["coverages"].get(a, ())] for a in ev.actions}
        ev.target = {a: int(n) for a, n in state["target"].items()}
        return ev


@dataclass(frozen=True)
class Table1Row:
    """One garment's row of the paper's Table 1: prior, MAB trials to the stop, both actions, p."""

    session: int | None
    garment: str
    category: str
    prior: str
    mab_trials: int
    summary: EvaluationSummary

    def text(self) -> str:
        mab, final = self.summary.get("mab-best"), self.summary.get("final")
        return (f"{self.garment} ({self.category}) · prior {self.prior} · # {self.mab_trials} · "
                f"MAB {mab.text() if mab else '—'} · +CEM {final.text() if final else '—'} · "
                f"p {format_p(self.summary.p)}")

    def to_dict(self) -> dict:
        return {"session": self.session, "garment": self.garment, "category": self.category,
                "prior": self.prior, "mab_trials": self.mab_trials, **self.summary.to_dict()}
