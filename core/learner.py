"""The learner protocol every optimiser in ``core`` follows, so that the session runner, the repeat
wrapper and the comparisons treat the bandit, CEM, BO and random search alike.

One trial = one ``propose`` then one ``observe`` of that proposal's coverage.  A learner keeps its
state as plain data (``to_state``) and is rebuilt exactly from it; randomness comes only from the
``numpy.random.Generator`` passed in, whose state the runner snapshots alongside.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from core.params import Params


def observed_coverage(coverage: float, pending: object = True) -> float:
    """The checks every learner's ``observe`` makes: a proposal is pending and the coverage is finite."""
    if pending is None or pending is False:
        raise RuntimeError("observe() without a pending propose()")
    value = float(coverage)
    if not np.isfinite(value):
        raise ValueError(f"coverage must be finite, got {coverage}")
    return value


@dataclass(frozen=True)
class Proposal:
    params: Params
    arm: int | None = None  # bandit arm index, when the proposal is an arm's centre


@runtime_checkable
class Learner(Protocol):
    def propose(self, rng: np.random.Generator) -> Proposal:
        ...

    def observe(self, coverage: float) -> None:
        """Coverage of the last proposal (exactly one observe per propose)."""
        ...

    def best(self) -> Params:
        """The action the learner currently believes best."""
        ...

    def to_state(self) -> dict:
        ...
