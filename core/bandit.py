"""Gaussian Thompson sampling over the grid arms, the paper's analytic EI, and the training stop rule.

Paper, section "Multi-Armed Bandit Algorithm": a Gaussian prior and posterior on each arm's reward,
uninformed prior N(0.5, 1^2); each iteration draws one sample per arm and pulls the arm with the
highest draw.  Section "Stopping Rule during Learning": stop when the largest analytic EI over the arms,
against the best posterior mean, falls below a threshold (1.5 % coverage), or at an iteration cap.

Noise model (the paper leaves it open).  Each arm's mean coverage ``m_k`` has the Normal prior
``N(mu0_k, s0_k^2)``; a trial's coverage is ``N(m_k, sigma^2)`` with one noise variance ``sigma^2``
shared by all arms, estimated by pooling the within-arm residuals of every arm and shrunk towards a
prior guess ``noise_std0`` worth ``noise_dof0`` pseudo-observations::

    sigma^2 = (noise_dof0 * noise_std0^2 + sum_k sum_i (r_ki - rbar_k)^2) / (noise_dof0 + N - K_seen)

The pooled estimate is itself uncertain while few arms have repeats, so it is not plugged in as if
known: its posterior is scaled-inverse-chi^2 with ``nu = noise_dof0 + N - K_seen`` degrees of freedom,
whose mean ``sigma^2 * nu / (nu - 2)`` (``effective_noise_var``; ``noise_dof0 > 2`` keeps it finite) is
the noise variance of the conjugate Normal update: precision ``1/s0_k^2 + n_k / effective_noise_var``.
Only the data's share of the posterior widens, so an informed prior's std is kept as given.  Thompson
draws come from a Student-t with ``nu`` degrees of freedom scaled to the same std: heavier tails while
the noise is poorly known.  Measured on 16 synthetic arms 5 points apart with 5 % noise
(tests/test_core_bandit.py): plugging the pooled estimate in as known picked the best arm in 88 % of 200
runs at the paper's EI stop, this model in 95 %, for about two more trials (23.7 on average).

Why pooled rather than per-arm Normal-Inverse-Gamma: with the paper's budgets (10-50 trials over 16
arms) most arms are pulled once or twice, where a per-arm variance is either undefined or wildly
optimistic; fling noise is mostly aleatoric garment state, of similar size across arms (the paper saw
per-action std up to 7 points), so pooling shares strength where it is honest to.  The posterior std
reported and used by EI and by Thompson draws is that of the arm *mean*; ``predictive_std`` is that of
a single future trial (the execution-time stop rules).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from core.ei import expected_improvement
from core.learner import Proposal, observed_coverage
from core.params import Arm, Params, ParamSpace


@dataclass(frozen=True)
class ArmPrior:
    """Per-arm prior mean and std of the arm's mean coverage."""

    mean: tuple[float, ...]
    std: tuple[float, ...]
    kind: str = "uninformed"  # core.vocabulary.PRIOR_KINDS; informational
    std_mode: str = "between"  # core.vocabulary.PRIOR_STD_MODES: how core.priors made the std

    def __post_init__(self) -> None:
        if len(self.mean) != len(self.std) or not self.mean:
            raise ValueError(f"prior needs one mean and one std per arm, got {len(self.mean)} and "
                             f"{len(self.std)}")
        for k, (m, s) in enumerate(zip(self.mean, self.std, strict=True)):
            if not np.isfinite(m):
                raise ValueError(f"prior mean of arm {k} is not finite: {m}")
            if not (np.isfinite(s) and s > 0):
                raise ValueError(f"prior std of arm {k} must be finite and > 0, got {s}")

    @classmethod
    def uninformed(cls, n_arms: int, mean: float = 0.5, std: float = 1.0) -> ArmPrior:
        return cls((float(mean),) * n_arms, (float(std),) * n_arms, "uninformed")

    @property
    def n_arms(self) -> int:
        return len(self.mean)

    def to_dict(self) -> dict:
        return {"mean": list(self.mean), "std": list(self.std), "kind": self.kind, "std_mode": self.std_mode}

    @classmethod
    def from_dict(cls, d: Mapping) -> ArmPrior:
        return cls(tuple(float(v) for v in d["mean"]), tuple(float(v) for v in d["std"]),
                   str(d.get("kind", "uninformed")), str(d.get("std_mode", "between")))


@dataclass(frozen=True)
class TrainingStopRule:
    """Stop MAB training when max EI < ``ei_threshold`` (after ``min_trials``) or at ``max_trials``.

    ``ei_threshold=None`` turns the EI stop off: MAB runs exactly ``max_trials`` trials (the paper's
    training runs, N_train = 50)."""

    ei_threshold: float | None = 0.015
    max_trials: int = 50
    min_trials: int = 1

    def __post_init__(self) -> None:
        thr = self.ei_threshold
        if thr is not None and (isinstance(thr, bool) or not isinstance(thr, int | float)
                                or not (math.isfinite(thr) and thr > 0)):
            raise ValueError(f"ei_threshold must be a number > 0 or None (off), got {thr!r}")
        for name, least in (("max_trials", 1), ("min_trials", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise ValueError(f"{name} must be a whole number >= {least}, got {value!r}")

    def reason(self, n_trials: int, max_ei: float) -> str | None:
        """Why to stop now, or None to go on."""
        if n_trials >= self.max_trials:
            return f"iteration cap {self.max_trials} reached"
        if self.ei_threshold is not None and n_trials >= self.min_trials and max_ei < self.ei_threshold:
            return f"max EI {max_ei:.4f} < threshold {self.ei_threshold:.4f}"
        return None


class ThompsonBandit:
    """Gaussian Thompson sampling over ``space.arms()``; follows :class:`core.learner.Learner`."""

    def __init__(self, space: ParamSpace, prior: ArmPrior | None = None, *,
                 noise_std0: float = 0.1, noise_dof0: float = 3.0) -> None:
        self.space = space
        self.arms: list[Arm] = space.arms()
        self.prior = prior or ArmPrior.uninformed(len(self.arms))
        if self.prior.n_arms != len(self.arms):
            raise ValueError(f"prior has {self.prior.n_arms} arms, the grid has {len(self.arms)}")
        if not (noise_std0 > 0 and noise_dof0 > 2):
            raise ValueError(f"noise_std0 must be > 0 and noise_dof0 > 2 (a finite posterior std), got "
                             f"{noise_std0} and {noise_dof0}")
        self.noise_std0 = float(noise_std0)
        self.noise_dof0 = float(noise_dof0)
        k = len(self.arms)
        self.n = np.zeros(k, dtype=np.int64)
        self.total = np.zeros(k)
        self.total_sq = np.zeros(k)
        self._pending: int | None = None

    # -- Learner protocol -------------------------------------------------------------------------
    def propose(self, rng: np.random.Generator) -> Proposal:
        mean, std = self.posterior()
        nu = self.noise_dof()
        draws = mean + std * np.sqrt((nu - 2.0) / nu) * rng.standard_t(nu, size=mean.size)
        arm = int(np.argmax(draws))
        self._pending = arm
        return Proposal(self.arms[arm].centre, arm)

    def observe(self, coverage: float) -> None:
        self.observe_arm(self._pending, observed_coverage(coverage, self._pending))

    def best(self) -> Params:
        return self.arms[self.best_arm()].centre

    # -- model ------------------------------------------------------------------------------------
    def observe_arm(self, arm: int, coverage: float) -> None:
        coverage = observed_coverage(coverage)
        if not 0 <= arm < len(self.arms):
            raise ValueError(f"arm {arm} out of range 0..{len(self.arms) - 1}")
        self.n[arm] += 1
        self.total[arm] += coverage
        self.total_sq[arm] += coverage * coverage
        self._pending = None

    def noise_dof(self) -> float:
        """Degrees of freedom of the pooled noise estimate: prior pseudo-count plus within-arm dof."""
        return self.noise_dof0 + float(self.n.sum() - np.count_nonzero(self.n))

    def noise_var(self) -> float:
        """Pooled, prior-shrunk estimate of the per-trial noise variance (see the module docstring)."""
        seen = self.n > 0
        means = np.where(seen, self.total / np.maximum(self.n, 1), 0.0)
        within_ss = float(np.sum(np.where(seen, self.total_sq - self.n * means**2, 0.0)))
        return (self.noise_dof0 * self.noise_std0**2 + max(within_ss, 0.0)) / self.noise_dof()

    def effective_noise_var(self) -> float:
        """Posterior mean of the noise variance: the pooled estimate times nu / (nu - 2)."""
        nu = self.noise_dof()
        return self.noise_var() * nu / (nu - 2.0)

    def posterior(self) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and std of each arm's mean coverage."""
        mu0 = np.asarray(self.prior.mean)
        prec0 = 1.0 / np.asarray(self.prior.std) ** 2
        noise_prec = 1.0 / self.effective_noise_var()
        prec = prec0 + self.n * noise_prec
        mean = (mu0 * prec0 + self.total * noise_prec) / prec
        return mean, 1.0 / np.sqrt(prec)

    def predictive_std(self) -> np.ndarray:
        """Std of one future trial's coverage on each arm: posterior-mean uncertainty and noise together."""
        _, std = self.posterior()
        return np.sqrt(std**2 + self.effective_noise_var())

    def best_arm(self) -> int:
        mean, _ = self.posterior()
        return int(np.argmax(mean))

    def expected_improvement(self) -> np.ndarray:
        """The paper's analytic EI of every arm against the highest posterior mean."""
        mean, std = self.posterior()
        return expected_improvement(mean, std, float(mean.max()))

    @property
    def n_trials(self) -> int:
        return int(self.n.sum())

    # -- plain data -------------------------------------------------------------------------------
    def to_state(self) -> dict:
        return {
            "kind": "thompson",
            "prior": self.prior.to_dict(),
            "noise_std0": self.noise_std0,
            "noise_dof0": self.noise_dof0,
            "n": self.n.tolist(),
            "total": self.total.tolist(),
            "total_sq": self.total_sq.tolist(),
            "pending": self._pending,
        }

    @classmethod
    def from_state(cls, state: Mapping, space: ParamSpace) -> ThompsonBandit:
        bandit = cls(space, ArmPrior.from_dict(state["prior"]), noise_std0=state["noise_std0"],
                     noise_dof0=state["noise_dof0"])
        bandit.n = np.asarray(state["n"], dtype=np.int64)
        bandit.total = np.asarray(state["total"], dtype=float)
        bandit.total_sq = np.asarray(state["total_sq"], dtype=float)
        k = len(bandit.arms)
        if not bandit.n.shape == bandit.total.shape == bandit.total_sq.shape == (k,):
            raise ValueError(f"bandit state holds {bandit.n.size} arm counts, the grid has {k} arms")
        bandit._pending = state["pending"]
        return bandit
