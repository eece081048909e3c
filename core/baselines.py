"""The paper's comparison baselines over the whole continuous space: random actions and Bayesian
optimisation (a Gaussian process with the expected-improvement acquisition).

Paper, section "Comparison of Learning Methods": "The random baseline samples a random action from the
continuous parameter range in each trial"; "BO uses a Gaussian Process model and the expected
improvement acquisition function" (after Snoek et al. 2012), with and without 3-fold repetition
(wrap in :class:`core.repeat.Repeated`).  Both follow :class:`core.learner.Learner`.

Choices the paper leaves open, made here for BO:

- GP: scikit-learn's ``GaussianProcessRegressor`` with ``Constant * Matern(nu=2.5, one length scale per
  parameter) + White`` noise, ``normalize_y``, on inputs scaled to [0, 1]^d.
- Initial design: ``n_init`` uniform random actions (default d + 1).
- EI is the analytic one of :mod:`core.ei` on the posterior of the *latent* function -- its mean and
  its std without the White noise term (``predict_latent``).  scikit-learn's ``predict(return_std=True)``
  adds the fitted noise level to the predictive variance, i.e. gives the std of a *noisy observation*:
  that std never falls below the trial noise, so EI would keep rewarding places already measured many
  times.  EI is against the highest GP posterior mean at the observed actions (the "plug-in"
  incumbent: with trial noise of several points, the best raw coverage is an optimistic outlier).
  ``best()`` is that incumbent action.
- EI is maximised over ``candidates`` uniform random points plus ``local_candidates`` Gaussian
  perturbations (std ``local_std`` in unit coordinates) of the incumbent; no gradient polish.
- Hyperparameters are fitted by L-BFGS-B on the log marginal likelihood with at most ``max_fun_evals``
  evaluations per proposal, warm-started from the previous proposal's optimum: the optimisation is
  amortised over the trials, which keeps a proposal with 200 observations near 100 ms on two cores (a
  cold full fit takes ~0.3 s) -- with OpenBLAS single-threaded: its default thread pool makes the fits
  5-10x slower on a loaded machine (``OPENBLAS_NUM_THREADS=1``; docs/ARCHITECTURE.md).
- Warm starts alone can stay in the "everything is noise" optimum that a handful of initial points
  supports (seen on synthetic tests: flat GP, arbitrary incumbent), so while there are at most
  ``restart_until`` observations (where a fit costs a few ms) each fit also starts from the default
  hyperparameters and the higher likelihood wins.  The fitted hyperparameters are part
  of the state, so a restored learner makes exactly the proposals the uninterrupted one would; nothing
  in the fit is random.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np
import scipy.optimize
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Kernel, Matern, WhiteKernel

from core.ei import expected_improvement
from core.learner import Proposal, observed_coverage
from core.params import Params, ParamSpace

_JITTER = 1e-10  # scikit-learn's default alpha, kept beside the noise level


class _Recorded:
    """Observation bookkeeping shared by the baselines: actions as vectors in space order, coverages."""

    kind = ""

    def __init__(self, space: ParamSpace) -> None:
        self.space = space
        self.xs: list[np.ndarray] = []
        self.ys: list[float] = []
        self._pending: np.ndarray | None = None

    def observe(self, coverage: float) -> None:
        coverage = observed_coverage(coverage, self._pending)
        self.xs.append(self._pending)
        self.ys.append(coverage)
        self._pending = None

    @property
    def n_trials(self) -> int:
        return len(self.ys)

    def _proposal(self, x: np.ndarray) -> Proposal:
        self._pending = np.clip(x, self.space.low, self.space.high)
        return Proposal(self.space.from_vector(self._pending))

    def _uniform(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.space.low, self.space.high)

    def _best_observed(self) -> Params:
        if not self.ys:
            return self.space.centre()
        return self.space.from_vector(self.xs[int(np.argmax(self.ys))])

    def _observations_state(self) -> dict:
        return {
            "kind": self.kind,
            "xs": [x.tolist() for x in self.xs],
            "ys": list(self.ys),
            "pending": None if self._pending is None else self._pending.tolist(),
        }

    def _restore_observations(self, state: Mapping) -> None:
        if state.get("kind") != self.kind:
            raise ValueError(f"state of kind {state.get('kind')!r} given to {type(self).__name__}")
        self.xs = [np.asarray(x, dtype=float) for x in state["xs"]]
        self.ys = [float(y) for y in state["ys"]]
        if len(self.xs) != len(self.ys) or any(x.shape != (self.space.dims,) for x in self.xs):
            raise ValueError(f"{type(self).__name__} state: {len(self.xs)} actions, {len(self.ys)} "
                             f"coverages, for a space of {self.space.dims} parameters")
        self._pending = None if state["pending"] is None else np.asarray(state["pending"], dtype=float)


class RandomSearch(_Recorded):
    """Uniform random actions over the whole space; ``best()`` is the observed action with the highest
    coverage (with repetition: the highest mean)."""

    kind = "random"

    def propose(self, rng: np.random.Generator) -> Proposal:
        return self._proposal(self._uniform(rng))

    def best(self) -> Params:
        return self._best_observed()

    def to_state(self) -> dict:
        return self._observations_state()

    @classmethod
    def from_state(cls, state: Mapping, space: ParamSpace) -> RandomSearch:
        rs = cls(space)
        rs._restore_observations(state)
        return rs


class BayesOpt(_Recorded):
    """GP + analytic EI over the whole space (see the module docstring for every choice)."""

    kind = "bayesopt"

    def __init__(self, space: ParamSpace, *, n_init: int | None = None, candidates: int = 1000,
                 local_candidates: int = 200, local_std: float = 0.1, max_fun_evals: int = 20,
                 restart_until: int = 50) -> None:
        super().__init__(space)
        n_init = space.dims + 1 if n_init is None else n_init
        for name, value, least in (("n_init", n_init, 2), ("candidates", candidates, 1),
                                   ("local_candidates", local_candidates, 0),
                                   ("max_fun_evals", max_fun_evals, 1), ("restart_until", restart_until, 0)):
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise ValueError(f"BayesOpt {name} must be a whole number >= {least}, got {value!r}")
        if not (np.isfinite(local_std) and local_std > 0):
            raise ValueError(f"BayesOpt local_std must be finite and > 0, got {local_std}")
        self.n_init = n_init
        self.candidates = candidates
        self.local_candidates = local_candidates
        self.local_std = float(local_std)
        self.max_fun_evals = max_fun_evals
        self.restart_until = restart_until
        self._theta: list[float] | None = None  # log-hyperparameters of the last fit
        self._theta_n = 0  # number of observations they were fitted on

    # -- Learner protocol -------------------------------------------------------------------------
    def propose(self, rng: np.random.Generator) -> Proposal:
        if len(self.ys) < self.n_init:
            return self._proposal(self._uniform(rng))
        gp, x_unit, mean_obs = self._fit()
        incumbent = x_unit[int(np.argmax(mean_obs))]
        d = self.space.dims
        cand = np.vstack([
            rng.random((self.candidates, d)),
            np.clip(incumbent + self.local_std * rng.standard_normal((self.local_candidates, d)), 0.0, 1.0),
        ])
        mu, sd = gp.predict(cand, return_std=True)
        ei = expected_improvement(mu, np.maximum(sd, 0.0), float(mean_obs.max()))
        u = cand[int(np.argmax(ei))]
        return self._proposal(self.space.low + u * (self.space.high - self.space.low))

    def best(self) -> Params:
        """The observed action with the highest GP posterior mean (raw best during the initial design)."""
        if len(self.ys) < self.n_init:
            return self._best_observed()
        _, _, mean_obs = self._fit()
        return self.space.from_vector(self.xs[int(np.argmax(mean_obs))])

    # -- model ------------------------------------------------------------------------------------
    def predict_latent(self, params: list[Params]) -> tuple[np.ndarray, np.ndarray]:
        """GP posterior mean and std of the latent coverage function (no observation noise) at
        ``params``; what EI is computed on."""
        gp, _, _ = self._fit()
        x = np.array([self.space.to_unit(p) for p in params])
        mu, sd = gp.predict(x, return_std=True)
        return mu, np.maximum(sd, 0.0)

    def noise_std(self) -> float:
        """The fitted trial-noise std, in coverage units (the White kernel's level, de-normalised)."""
        gp, _, _ = self._fit()
        return float(np.sqrt(gp.alpha - _JITTER) * gp._y_train_std)

    def _kernel(self, theta: list[float] | None) -> Kernel:
        """The kernel at log-hyperparameters ``theta`` (None: the defaults)."""
        d = self.space.dims
        kernel = (ConstantKernel(1.0, (1e-2, 1e2))
                  * Matern(length_scale=np.full(d, 0.5), length_scale_bounds=(1e-2, 1e2), nu=2.5)
                  + WhiteKernel(noise_level=0.1, noise_level_bounds=(1e-6, 1.0)))
        return kernel if theta is None else kernel.clone_with_theta(np.asarray(theta))

    def _optimizer(self, obj_func, initial_theta, bounds):
        res = scipy.optimize.minimize(obj_func, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds,
                                      options={"maxfun": self.max_fun_evals})
        return res.x, res.fun

    def _fit(self) -> tuple[GaussianProcessRegressor, np.ndarray, np.ndarray]:
        """GP of the latent function on all observations; returns it, the unit-scaled actions and the
        posterior mean there.

        The GP used for prediction is always rebuilt from the stored hyperparameters with no optimiser,
        so that an uninterrupted and a restored learner compute bit-identical predictions.  It holds the
        signal kernel only, with the fitted White noise level as ``alpha`` (added to the training
        covariance's diagonal, as the White kernel was): the same mean and likelihood, and a
        ``predict`` std of the latent function.
        """
        x_unit = (np.asarray(self.xs) - self.space.low) / (self.space.high - self.space.low)
        y = np.asarray(self.ys)
        with warnings.catch_warnings():
            # Length scales at their bounds are expected (parameters that barely matter).
            warnings.simplefilter("ignore", ConvergenceWarning)
            if self._theta is None or self._theta_n != len(y):
                starts = [self._theta]
                if self._theta is not None and len(y) <= self.restart_until:
                    starts.append(None)
                tuned = [GaussianProcessRegressor(self._kernel(t), normalize_y=True,
                                                  optimizer=self._optimizer).fit(x_unit, y)
                         for t in starts]
                best = max(tuned, key=lambda g: g.log_marginal_likelihood_value_)
                self._theta = best.kernel_.theta.tolist()
                self._theta_n = len(y)
            fitted = self._kernel(self._theta)
            gp = GaussianProcessRegressor(fitted.k1, alpha=fitted.k2.noise_level + _JITTER, normalize_y=True,
                                          optimizer=None)
            gp.fit(x_unit, y)
        return gp, x_unit, gp.predict(x_unit)

    # -- plain data -------------------------------------------------------------------------------
    def to_state(self) -> dict:
        state = self._observations_state()
        state.update(n_init=self.n_init, candidates=self.candidates, local_candidates=self.local_candidates,
                     local_std=self.local_std, max_fun_evals=self.max_fun_evals,
                     restart_until=self.restart_until, theta=self._theta, theta_n=self._theta_n)
        return state

    @classmethod
    def from_state(cls, state: Mapping, space: ParamSpace) -> BayesOpt:
        bo = cls(space, n_init=int(state["n_init"]), candidates=int(state["candidates"]),
                 local_candidates=int(state["local_candidates"]), local_std=float(state["local_std"]),
                 max_fun_evals=int(state["max_fun_evals"]), restart_until=int(state["restart_until"]))
        bo._restore_observations(state)
        bo._theta = None if state["theta"] is None else [float(t) for t in state["theta"]]
        bo._theta_n = int(state["theta_n"])
        return bo
