"""Informed bandit priors from training garments: All-Garment and Category.

Paper, section "Adapting to New Garments": after MAB training on each garment of ``G_train``, the
per-action coverage distributions are kept; for a new garment, "All Garment uses the empirical mean and
standard deviation of coverage across all training garments for those corresponding actions.
Category uses garments of only the same category as the test garment."

Input: one :class:`ArmStats` record per (training garment, arm) that was tried: the mean and std of
that arm's trial coverages on that garment and their number ``n`` (sessions/ supplies them).

Choices the paper leaves open, made here:

- The prior is on the new garment's *arm mean* (what :class:`core.bandit.ThompsonBandit`'s prior
  describes), so its mean is the average of the garments' per-arm means, each garment weighing the
  same.
- Its std has two readings (``std_mode``, ``core.vocabulary.PRIOR_STD_MODES``):

  ``"between"`` (the default): the spread *across garments* of those means (sample std, ddof = 1).
  Why the default: the prior describes where a new garment's arm mean lies, and that is what garments
  differ in; trial noise is already the bandit's noise model, so counting it again in the prior would
  make the prior needlessly vague.  The paper's own figure of the training data ("mean +- 1 std ...
  variability among different garments within a category") is this spread.  The spread of *estimated*
  means also carries their estimation error (std / sqrt(n)), a mild inflation on the safe side.  An arm
  tried on a single garment has no measured spread across garments: it keeps the uninformed std (1.0)
  with that garment's mean, i.e. next to no pull (that garment's trial std measures fling noise, not
  how garments differ).

  ``"pooled"``: the paper's literal words, "the empirical mean and standard deviation of coverage across
  all training garments for those corresponding actions": the sample std of every training trial of
  that arm, garments pooled (within-garment noise and between-garment spread together, by the law of
  total variance from each record's n, mean and std).  Wider, so the prior pulls less.  An arm with a
  single trial in all keeps the uninformed std.
- Several records for the same garment and arm (two training sessions) count as one garment: their
  n-weighted mean.
- The std is floored at ``min_std`` (default 0.02, two coverage points) so that a few garments that
  happened to agree cannot pin the bandit to its prior.
- Arms without any record keep the uninformed prior N(0.5, 1^2) of the paper.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass

import numpy as np

from core.bandit import ArmPrior
from core.vocabulary import PRIOR_KINDS, PRIOR_STD_MODES, one_of

UNINFORMED_MEAN = 0.5
UNINFORMED_STD = 1.0
KINDS = tuple(k for k in PRIOR_KINDS if k != "uninformed")  # the informed kinds build_prior makes


@dataclass(frozen=True)
class ArmStats:
    """Coverage statistics of one arm on one training garment: mean and std over ``n`` trials."""

    garment: str
    category: str
    arm: int
    mean: float
    std: float
    n: int

    def __post_init__(self) -> None:
        where = f"ArmStats({self.garment!r}, arm {self.arm!r})"
        for name in ("garment", "category"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value.strip():
                raise ValueError(f"{where}: {name} must be a non-empty string, got {value!r}")
        for name, least in (("arm", 0), ("n", 1)):
            value = getattr(self, name)
            if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < least:
                raise ValueError(f"{where}: {name} must be a whole number >= {least}, got {value!r}"
                                 + ("; leave arms without trials out" if name == "n" else ""))
        if not (isinstance(self.mean, numbers.Real) and math.isfinite(self.mean)):
            raise ValueError(f"{where}: mean coverage must be a finite number, got {self.mean!r}")
        if not (isinstance(self.std, numbers.Real) and math.isfinite(self.std) and self.std >= 0):
            raise ValueError(f"{where}: std must be a finite number >= 0, got {self.std!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> ArmStats:
        try:
            return cls(str(d["garment"]), str(d["category"]), int(d["arm"]), float(d["mean"]),
                       float(d["std"]), int(d["n"]))
        except KeyError as exc:
            raise ValueError(f"ArmStats record {dict(d)!r} lacks field {exc}") from None


def build_prior(stats: Iterable[ArmStats], n_arms: int, kind: str = "all", category: str | None = None,
                *, min_std: float = 0.02, std_mode: str = "between") -> ArmPrior:
    """The All-Garment (``kind="all"``) or Category (``kind="category"``, for ``category``) prior, its
    std as ``std_mode`` says (module docstring).

    For "all", ``category`` is ignored (the runner may pass the test garment's anyway).
    """
    stats = list(stats)
    one_of("prior kind", kind, KINDS)
    one_of("prior std mode", std_mode, PRIOR_STD_MODES)
    if not isinstance(n_arms, int) or isinstance(n_arms, bool) or n_arms < 1:
        raise ValueError(f"n_arms must be a whole number >= 1, got {n_arms!r}")
    if not (math.isfinite(min_std) and min_std > 0):
        raise ValueError(f"min_std must be finite and > 0, got {min_std}")
    for s in stats:
        if not isinstance(s, ArmStats):
            raise ValueError(f"prior records must be ArmStats, got {type(s).__name__}")
        if s.arm >= n_arms:
            raise ValueError(f"record for garment {s.garment!r} names arm {s.arm}, but the grid has "
                             f"{n_arms} arms (0..{n_arms - 1}): records from another grid?")
    categories: dict[str, str] = {}
    for s in stats:
        if categories.setdefault(s.garment, s.category) != s.category:
            raise ValueError(f"garment {s.garment!r} has records in two categories: "
                             f"{categories[s.garment]!r} and {s.category!r}")
    if kind == "category":
        known = sorted({s.category for s in stats})
        if category not in known:
            raise ValueError(f"no training records for category {category!r}; categories with records: "
                             f"{', '.join(known) or 'none'}")
        stats = [s for s in stats if s.category == category]

    means = [UNINFORMED_MEAN] * n_arms
    stds = [UNINFORMED_STD] * n_arms
    for arm in range(n_arms):
        records = [s for s in stats if s.arm == arm]
        m = _garment_means(records)
        if m.size == 0:
            continue
        means[arm] = float(m.mean())
        if std_mode == "between":
            spread = float(m.std(ddof=1)) if m.size > 1 else None
        else:
            spread = _pooled_trial_std(records)
        stds[arm] = UNINFORMED_STD if spread is None else max(spread, min_std)
    return ArmPrior(tuple(means), tuple(stds), kind, std_mode)


def _pooled_trial_std(records: list[ArmStats]) -> float | None:
    """Sample std of all the records' trials together, from each record's n, mean and std (the law of
    total variance); None for a single trial."""
    n = np.array([r.n for r in records], dtype=float)
    if n.sum() < 2:
        return None
    mean = np.array([r.mean for r in records])
    std = np.array([r.std for r in records])
    grand = float(np.sum(n * mean) / n.sum())
    ss = float(np.sum((n - 1) * std**2) + np.sum(n * (mean - grand) ** 2))
    return float(np.sqrt(ss / (n.sum() - 1)))


def _garment_means(records: list[ArmStats]) -> np.ndarray:
    """One mean per garment for one arm; a garment's duplicate records pooled by trial count."""
    total: dict[str, float] = {}
    count: dict[str, int] = {}
    for r in records:
        total[r.garment] = total.get(r.garment, 0.0) + r.n * r.mean
        count[r.garment] = count.get(r.garment, 0) + r.n
    return np.array([total[g] / count[g] for g in total])
