"""Cross-entropy method (CEM) inside a box of the parameter space: a grid cell, or the whole space.

Paper, section "Learning Procedure of the Fling Action": after the bandit, CEM refines the chosen action
*constrained to the grid cell* of that action; each iteration samples a batch of actions from a normal
distribution, executes them, and refits the mean and variance to the top few ("elites").  Section
"Comparison of Learning Methods": 5 samples, 3 elites; the CEM baseline runs over the whole continuous
range.  Repetition (3 trials per action, averaged) is not CEM's business: wrap it in
:class:`core.repeat.Repeated`.

Choices the paper leaves open, made here:

- The distribution is a diagonal Gaussian, initialised at the centre of the box with a std per axis of
  ``init_std_frac`` times the box width.
- Samples are kept inside the box by *truncation*, not clipping: each coordinate is drawn from the
  Gaussian truncated to the box by inverse-CDF sampling, which is the same distribution as
  "resample until inside" but costs a fixed number of draws (one uniform per coordinate), so the RNG
  stream does not depend on how often a sample would have been rejected.  Clipping would pile
  probability onto the box faces and bias elites towards corners.
- The update is the maximum-likelihood fit to the elites (mean and population std), blended with the
  previous distribution by ``smoothing`` (0 = plain CEM, as in the paper), with a floor of
  ``min_std_frac`` times the box width so that 3 elites cannot collapse the search to a point.
- Elites are ranked by observed coverage; ties go to the earlier sample (stable sort).
- ``best()`` is the mean of the current distribution (the final mean once done), not the best single
  sample: under the paper's trial noise (std up to 7 points) the best single sample is mostly luck,
  whereas the mean averages the elites.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np
from scipy.special import ndtr, ndtri

from core.learner import Proposal, observed_coverage
from core.params import ParamError, Params, ParamSpace


@dataclass(frozen=True)
class CEMConfig:
    """CEM settings; the defaults are the paper's (5 samples, 3 elites, 2 iterations for a new garment)."""

    samples: int = 5
    elites: int = 3
    iterations: int = 2
    init_std_frac: float = 0.25  # initial std / box width: +-2 std spans the box
    min_std_frac: float = 0.02   # std floor / box width
    smoothing: float = 0.0       # weight of the previous mean and std in each update

    def __post_init__(self) -> None:
        for name in ("samples", "elites", "iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"CEM {name} must be a whole number >= 1, got {value!r}")
        if self.elites > self.samples:
            raise ValueError(f"CEM elites ({self.elites}) cannot exceed samples ({self.samples})")
        if not (np.isfinite(self.init_std_frac) and self.init_std_frac > 0):
            raise ValueError(f"CEM init_std_frac must be finite and > 0, got {self.init_std_frac}")
        if not (np.isfinite(self.min_std_frac) and 0 < self.min_std_frac <= self.init_std_frac):
            raise ValueError(f"CEM min_std_frac must be in (0, init_std_frac={self.init_std_frac}], "
                             f"got {self.min_std_frac}")
        if not (np.isfinite(self.smoothing) and 0 <= self.smoothing < 1):
            raise ValueError(f"CEM smoothing must be in [0, 1), got {self.smoothing}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> CEMConfig:
        unknown = sorted(set(d) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"unknown CEM setting(s): {', '.join(unknown)}; "
                             f"known: {', '.join(cls.__dataclass_fields__)}")
        return cls(**d)


class CEM:
    """CEM over ``bounds`` (name -> (low, high), e.g. ``Arm.bounds``; None = the whole space).

    Follows :class:`core.learner.Learner`; one ``propose`` draws one candidate of the current
    iteration, and the distribution is refitted after the ``samples``-th ``observe``.  ``arm`` is only
    carried into the proposals (the grid cell being refined), for the trial log.
    """

    def __init__(self, space: ParamSpace, bounds: Mapping[str, tuple[float, float]] | None = None, *,
                 samples: int = CEMConfig.samples, elites: int = CEMConfig.elites,
                 iterations: int = CEMConfig.iterations, init_std_frac: float = CEMConfig.init_std_frac,
                 min_std_frac: float = CEMConfig.min_std_frac, smoothing: float = CEMConfig.smoothing,
                 arm: int | None = None) -> None:
        self.space = space
        self.config = CEMConfig(samples, elites, iterations, init_std_frac, min_std_frac, smoothing)
        self.arm = arm
        self.bounds = _check_bounds(space, bounds)
        self.low = np.array([self.bounds[n][0] for n in space.names])
        self.high = np.array([self.bounds[n][1] for n in space.names])
        width = self.high - self.low
        self.min_std = self.config.min_std_frac * width
        self.mean = 0.5 * (self.low + self.high)
        self.std = self.config.init_std_frac * width
        self.iteration = 0  # completed updates
        self._xs: list[np.ndarray] = []  # candidates observed in the current iteration
        self._ys: list[float] = []
        self._pending: np.ndarray | None = None

    @classmethod
    def from_config(cls, space: ParamSpace, config: CEMConfig,
                    bounds: Mapping[str, tuple[float, float]] | None = None, arm: int | None = None) -> CEM:
        return cls(space, bounds, **config.to_dict(), arm=arm)

    # -- Learner protocol -------------------------------------------------------------------------
    def propose(self, rng: np.random.Generator) -> Proposal:
        """Draw the next candidate of this iteration; a pending, unobserved one is discarded."""
        if self.done:
            raise RuntimeError(f"CEM is done after {self.config.iterations} iteration(s); use best()")
        self._pending = self._sample(rng)
        return Proposal(self.space.from_vector(self._pending), self.arm)

    def observe(self, coverage: float) -> None:
        coverage = observed_coverage(coverage, self._pending)
        self._xs.append(self._pending)
        self._ys.append(coverage)
        self._pending = None
        if len(self._ys) == self.config.samples:
            self._update()

    def best(self) -> Params:
        return self.space.from_vector(self.mean)

    # -- progress, for the runner's view ----------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.iteration >= self.config.iterations

    @property
    def samples_in_iteration(self) -> int:
        """Candidates observed so far in the current iteration (0..samples-1)."""
        return len(self._ys)

    @property
    def n_trials(self) -> int:
        return self.iteration * self.config.samples + len(self._ys)

    def distribution(self) -> tuple[Params, Params]:
        """Current sampling mean and std, per parameter."""
        return self.space.from_vector(self.mean), self.space.from_vector(self.std)

    # -- internals --------------------------------------------------------------------------------
    def _sample(self, rng: np.random.Generator) -> np.ndarray:
        # Gaussian truncated to [low, high] by inverse CDF (see the module docstring).
        a = ndtr((self.low - self.mean) / self.std)
        b = ndtr((self.high - self.mean) / self.std)
        u = a + rng.random(self.mean.size) * (b - a)
        x = self.mean + self.std * ndtri(u)
        return np.clip(x, self.low, self.high)  # only rounding: ndtri(a) maps back onto the face

    def _update(self) -> None:
        xs = np.asarray(self._xs)
        order = np.argsort(-np.asarray(self._ys), kind="stable")
        elite = xs[order[: self.config.elites]]
        alpha = self.config.smoothing
        self.mean = alpha * self.mean + (1 - alpha) * elite.mean(axis=0)
        self.std = np.maximum(alpha * self.std + (1 - alpha) * elite.std(axis=0), self.min_std)
        self.iteration += 1
        self._xs, self._ys = [], []

    # -- plain data -------------------------------------------------------------------------------
    def to_state(self) -> dict:
        return {
            "kind": "cem",
            "config": self.config.to_dict(),
            "arm": self.arm,
            "bounds": {n: [lo, hi] for n, (lo, hi) in self.bounds.items()},
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "iteration": self.iteration,
            "xs": [x.tolist() for x in self._xs],
            "ys": list(self._ys),
            "pending": None if self._pending is None else self._pending.tolist(),
        }

    @classmethod
    def from_state(cls, state: Mapping, space: ParamSpace) -> CEM:
        cem = cls.from_config(space, CEMConfig.from_dict(state["config"]),
                              {n: tuple(b) for n, b in state["bounds"].items()}, state.get("arm"))
        cem.mean = np.asarray(state["mean"], dtype=float)
        cem.std = np.asarray(state["std"], dtype=float)
        if cem.mean.shape != (space.dims,) or cem.std.shape != (space.dims,):
            raise ValueError(f"CEM state has {cem.mean.size} means and {cem.std.size} stds, the space has "
                             f"{space.dims} parameters")
        cem.iteration = int(state["iteration"])
        cem._xs = [np.asarray(x, dtype=float) for x in state["xs"]]
        cem._ys = [float(y) for y in state["ys"]]
        cem._pending = None if state["pending"] is None else np.asarray(state["pending"], dtype=float)
        return cem


def _check_bounds(space: ParamSpace, bounds: Mapping[str, tuple[float, float]] | None
                  ) -> dict[str, tuple[float, float]]:
    """The box as a complete dict in space order; every side must lie inside the space's range."""
    if bounds is None:
        return space.bounds()
    unknown = [n for n in bounds if n not in space]
    missing = [n for n in space.names if n not in bounds]
    if unknown or missing:
        raise ParamError(f"CEM bounds must name every parameter exactly; unknown: {unknown or 'none'}, "
                         f"missing: {missing or 'none'}")
    out = {}
    for r in space.ranges:
        lo, hi = (float(v) for v in bounds[r.name])
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ParamError(f"CEM bounds of {r.name}: [{lo}, {hi}] is not a finite, non-empty interval")
        tol = 1e-9 * max(1.0, r.width)  # cell bounds computed as low + k * step may overshoot by an ulp
        if lo < r.low - tol or hi > r.high + tol:
            raise ParamError(f"CEM bounds of {r.name}: [{lo:g}, {hi:g}] {r.unit} leave the range "
                             f"[{r.low:g}, {r.high:g}] {r.unit}")
        out[r.name] = (max(lo, r.low), min(hi, r.high))
    return out
