"""Repetition of each proposed action, with the coverages averaged before the learner sees them.

Paper, section "Comparison of Learning Methods": "Since BO and CEM are noise sensitive, we repeat each
action 3 times, averaging the coverage values."  ``Repeated(CEM(...), 3)`` is the paper's CEM: 5 samples
x 3 repeats x 2 iterations = 30 trials for a new garment.

Choices: a repeat group, once started, is finished before the inner learner is asked again; a
``propose`` while a repeat is pending returns the same action again (the action of the group is
fixed; the runner re-proposes after an interrupted trial), without drawing from the RNG.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from core.bandit import ThompsonBandit
from core.cem import CEM
from core.learner import Learner, Proposal, observed_coverage
from core.params import Params, ParamSpace


class Repeated:
    """Wraps a learner so that each of its proposals is tried ``repeats`` times and fed back averaged."""

    def __init__(self, inner: Learner, repeats: int = 3) -> None:
        if not isinstance(repeats, int) or isinstance(repeats, bool) or repeats < 1:
            raise ValueError(f"repeats must be a whole number >= 1, got {repeats!r}")
        self.inner = inner
        self.repeats = repeats
        self._current: Proposal | None = None  # the action of the open repeat group
        self._results: list[float] = []
        self._pending = False
        self._n_trials = 0

    # -- Learner protocol -------------------------------------------------------------------------
    def propose(self, rng: np.random.Generator) -> Proposal:
        if self._current is None:
            self._current = self.inner.propose(rng)
            self._results = []
        self._pending = True
        return self._current

    def observe(self, coverage: float) -> None:
        coverage = observed_coverage(coverage, self._pending)
        self._results.append(coverage)
        self._pending = False
        self._n_trials += 1
        if len(self._results) == self.repeats:
            self.inner.observe(float(np.mean(self._results)))
            self._current = None
            self._results = []

    def best(self) -> Params:
        return self.inner.best()

    # -- progress ---------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """The inner learner is done (learners without an end never are) and no group is open."""
        return self._current is None and bool(getattr(self.inner, "done", False))

    @property
    def n_trials(self) -> int:
        return self._n_trials

    # -- plain data -------------------------------------------------------------------------------
    def to_state(self) -> dict:
        cur = self._current
        return {
            "kind": "repeated",
            "repeats": self.repeats,
            "inner": self.inner.to_state(),
            "current": None if cur is None else {"params": dict(cur.params), "arm": cur.arm},
            "results": list(self._results),
            "pending": self._pending,
            "n_trials": self._n_trials,
        }

    @classmethod
    def from_state(cls, state: Mapping, space: ParamSpace) -> Repeated:
        rep = cls(restore_learner(state["inner"], space), int(state["repeats"]))
        cur = state["current"]
        rep._current = None if cur is None else Proposal({k: float(v) for k, v in cur["params"].items()},
                                                         cur["arm"])
        rep._results = [float(r) for r in state["results"]]
        rep._pending = bool(state["pending"])
        rep._n_trials = int(state["n_trials"])
        return rep


def restore_learner(state: Mapping, space: ParamSpace) -> Learner:
    """Rebuild any core learner from its ``to_state()`` data, dispatching on ``state["kind"]``."""
    # Imported here: the baselines pull in scikit-learn (~0.6 s), which a bandit session never needs.
    from core.baselines import BayesOpt, RandomSearch

    kinds = {"thompson": ThompsonBandit, "cem": CEM, "random": RandomSearch, "bayesopt": BayesOpt,
             "repeated": Repeated}
    kind = state.get("kind")
    if kind not in kinds:
        raise ValueError(f"unknown learner kind {kind!r} in saved state; known: {', '.join(kinds)}")
    return kinds[kind].from_state(state, space)
