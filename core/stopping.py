"""Execution-time stopping rules: when to stop re-flinging the best action on a garment.

Paper, section "Execution-Time Stopping Rules": the robot flings ``a_best`` repeatedly until the
coverage is good enough, judged against the model's distribution of ``a_best``'s coverage,
``N(mu, sigma^2)``.  Every rule here takes that ``mu`` and ``sigma`` at construction (the runner passes
the bandit's posterior mean of the best arm and its *predictive* std, ``ThompsonBandit.predictive_std``,
since the rules reason about one future fling, not about the arm's mean) and a fling ``budget``: every
rule stops once ``budget`` flings are done.

1. :class:`ZScoreRule`: stop when the last coverage ``>= mu + z * sigma``.
2. :class:`OneStepEIRule`: stop when the one-step expected improvement of one more fling over the best
   coverage so far, ``E[max(r - r_best, 0)]``, is below ``threshold`` (analytic, :mod:`core.ei`).
   Checked after every fling this is the same decision as against the last coverage: EI falls with the
   reference, so the first time the best-so-far passes the cut-off is a fling whose own coverage does.
3. :class:`BudgetEIRule`: stop when the posterior-sampling estimate of the improvement still achievable
   within the budget, ``1/L sum_i [max(r~_{j+1,i}, ..., r~_{B,i}) - r_j]``, is below ``threshold``.

Choices for rule 3 (the paper leaves them open):

- ``r_j`` is the *last* coverage, as the paper writes, not the best so far: the garment lies as the last
  fling left it, so r_j is what stopping now keeps.  (Unlike rule 2, the two references differ here: the
  cut-off ``E[max of B - j draws] - threshold`` falls as the budget runs down, so an earlier best could
  pass a later, lower cut-off while the garment now lies worse.)
- As in the paper, the bracket is *not* clipped at zero (``clip=False``): a last coverage above the
  expected maximum of the remaining draws gives a negative estimate, which stops for any threshold
  >= 0.  With ``clip=True`` the estimate is ``E[max(M - r_j, 0)]``; for one fling left (``B - j = 1``) it
  equals the analytic EI against ``r_j``, while the unclipped one tends to ``mu - r_j``.
- The estimate is optimistic (it assumes the best of the remaining flings could be kept), which is why
  the paper sees this rule fling more often; a cost per fling is not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import ClassVar

import numpy as np

from core.ei import expected_improvement

DEFAULT_BUDGET = 10  # paper, "Stopping Time During Execution": a total budget of 10 trials


@dataclass(frozen=True)
class _Rule:
    """Posterior of ``a_best``'s coverage, the fling budget, and the shared checks."""

    name: ClassVar[str] = ""
    mu: float
    sigma: float
    budget: int = DEFAULT_BUDGET

    def __post_init__(self) -> None:
        if not math.isfinite(self.mu):
            raise ValueError(f"{self.name}: mu must be finite, got {self.mu}")
        if not (math.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"{self.name}: sigma must be finite and > 0, got {self.sigma}")
        if not isinstance(self.budget, int) or isinstance(self.budget, bool) or self.budget < 1:
            raise ValueError(f"{self.name}: budget must be a whole number of flings >= 1, "
                             f"got {self.budget!r}")

    def should_stop(self, coverages: Sequence[float], rng: np.random.Generator) -> tuple[bool, str]:
        """Whether to stop after the flings whose coverages are given (oldest first), and why."""
        cov = np.asarray(coverages, dtype=float)
        if cov.ndim != 1 or not np.all(np.isfinite(cov)):
            raise ValueError(f"{self.name}: coverages must be a list of finite numbers, got {coverages!r}")
        if cov.size >= self.budget:
            return True, f"budget of {self.budget} fling(s) reached"
        if cov.size == 0:
            return False, "no fling yet"
        return self._decide(cov, rng)

    def _decide(self, cov: np.ndarray, rng: np.random.Generator) -> tuple[bool, str]:
        raise NotImplementedError

    def to_dict(self) -> dict:
        return {"rule": self.name, **asdict(self)}

    @classmethod
    def from_dict(cls, d: Mapping) -> StopRule:
        rule = rule_from_dict(d)
        if not isinstance(rule, cls):
            raise ValueError(f"{cls.__name__}.from_dict given a {d.get('rule')!r} rule")
        return rule


@dataclass(frozen=True)
class ZScoreRule(_Rule):
    """Rule 1: stop when the last coverage reaches ``mu + z * sigma`` (paper: some z > 0)."""

    name: ClassVar[str] = "zscore"
    z: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not math.isfinite(self.z):
            raise ValueError(f"{self.name}: z must be finite, got {self.z}")

    @property
    def threshold(self) -> float:
        return self.mu + self.z * self.sigma

    def _decide(self, cov, rng):
        last = float(cov[-1])
        if last >= self.threshold:
            return True, f"coverage {last:.3f} >= mu + z*sigma = {self.threshold:.3f}"
        return False, f"coverage {last:.3f} < mu + z*sigma = {self.threshold:.3f}"


@dataclass(frozen=True)
class OneStepEIRule(_Rule):
    """Rule 2: stop when ``E[max(r - best_so_far, 0)]``, r ~ N(mu, sigma^2), is below ``threshold``."""

    name: ClassVar[str] = "one_step_ei"
    threshold: float = 0.01

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_threshold(self.name, self.threshold)

    def improvement(self, coverages: Sequence[float]) -> float:
        _need_a_fling(self.name, coverages)
        return float(expected_improvement(self.mu, self.sigma, float(np.max(coverages))))

    def _decide(self, cov, rng):
        ei = self.improvement(cov)
        verdict = ei < self.threshold
        return verdict, f"one-step EI {ei:.4f} {'<' if verdict else '>='} threshold {self.threshold:.4f}"


@dataclass(frozen=True)
class BudgetEIRule(_Rule):
    """Rule 3: stop when the sampled improvement over the remaining budget is below ``threshold``."""

    name: ClassVar[str] = "budget_ei"
    threshold: float = 0.01
    samples: int = 1000
    clip: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_threshold(self.name, self.threshold)
        if not isinstance(self.samples, int) or isinstance(self.samples, bool) or self.samples < 1:
            raise ValueError(f"{self.name}: samples (L) must be a whole number >= 1, got {self.samples!r}")
        if not isinstance(self.clip, bool):
            raise ValueError(f"{self.name}: clip must be true or false, got {self.clip!r}")

    def improvement(self, coverages: Sequence[float], rng: np.random.Generator) -> float:
        """``1/L sum_i [max(r~_{j+1,i}..r~_{B,i}) - r_j]`` with ``j = len(coverages) < budget``."""
        _need_a_fling(self.name, coverages)
        remaining = self.budget - len(coverages)
        if remaining < 1:
            raise ValueError(f"{self.name}: no fling left in the budget of {self.budget}")
        draws = rng.normal(self.mu, self.sigma, size=(self.samples, remaining))
        gain = draws.max(axis=1) - float(coverages[-1])
        return float(np.mean(np.maximum(gain, 0.0) if self.clip else gain))

    def _decide(self, cov, rng):
        ei = self.improvement(cov, rng)
        verdict = ei < self.threshold
        left = self.budget - cov.size
        return verdict, (f"EI over the remaining {left} fling(s) {ei:.4f} {'<' if verdict else '>='} "
                         f"threshold {self.threshold:.4f}")


RULES: dict[str, type[_Rule]] = {r.name: r for r in (ZScoreRule, OneStepEIRule, BudgetEIRule)}
StopRule = ZScoreRule | OneStepEIRule | BudgetEIRule


def rule_from_dict(d: Mapping) -> StopRule:
    """Rebuild a rule from ``to_dict()`` data: ``{"rule": name, "mu", "sigma", "budget", ...}``."""
    name = d.get("rule")
    if name not in RULES:
        raise ValueError(f"unknown execution stop rule {name!r}; known: {', '.join(RULES)}")
    cls = RULES[name]
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - known - {"rule"})
    if unknown:
        raise ValueError(f"{name}: unknown setting(s) {', '.join(unknown)}; "
                         f"known: {', '.join(sorted(known))}")
    missing = sorted(k for k in ("mu", "sigma") if k not in d)
    if missing:
        raise ValueError(f"{name}: missing {', '.join(missing)}")
    return cls(**{k: v for k, v in d.items() if k != "rule"})


def make_rule(config: Mapping, mu: float, sigma: float) -> StopRule:
    """A rule from session configuration (``{"rule": ..., "budget": ..., settings}``) and the posterior
    of ``a_best``'s coverage; settings left out take the defaults (budget 10, z = 1, thresholds 0.01,
    L = 1000: the paper's figures)."""
    return rule_from_dict({**config, "mu": float(mu), "sigma": float(sigma)})


def _need_a_fling(name: str, coverages: Sequence[float]) -> None:
    if len(coverages) == 0:
        raise ValueError(f"{name}: the improvement is measured against a fling's coverage; none given")


def _check_threshold(name: str, threshold: float) -> None:
    if not (math.isfinite(threshold) and threshold >= 0):
        raise ValueError(f"{name}: threshold must be finite and >= 0, got {threshold}")
