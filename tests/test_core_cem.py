"""CEM inside a grid cell, and the repeat wrapper (core.cem, core.repeat).

Synthetic objective, plainly: a noisy quadratic over the cell, no garment involved.
"""

import numpy as np
import pytest
from scipy import stats

from core.cem import CEM, CEMConfig
from core.learner import Proposal
from core.params import ParamError, ParamSpace
from core.repeat import Repeated

SPACE = ParamSpace.paper()
ARM = SPACE.arms()[5]
LOW = np.array([ARM.bounds[n][0] for n in SPACE.names])
HIGH = np.array([ARM.bounds[n][1] for n in SPACE.names])
# Optimum inside the cell, away from its centre, in cell-relative coordinates.
X_STAR = LOW + np.array([0.3, 0.7, 0.25, 0.8, 0.6, 0.35, 0.7]) * (HIGH - LOW)


def noisy_quadratic(x: np.ndarray, rng: np.random.Generator, noise: float) -> float:
    u = (x - X_STAR) / (HIGH - LOW)
    return 0.9 - float(u @ u) + noise * rng.normal()


def unit_distance(x: np.ndarray) -> float:
    return float(np.linalg.norm((x - X_STAR) / (HIGH - LOW)))


def run_cem(learner, rng, noise):
    """Run to the end; return the candidates proposed (as vectors)."""
    seen = []
    while not learner.done:
        x = SPACE.to_vector(learner.propose(rng).params)
        seen.append(x)
        learner.observe(noisy_quadratic(x, rng, noise))
    return np.array(seen)


@pytest.mark.parametrize("seed", range(8))
def test_cem_contracts_onto_the_optimum_of_a_noisy_quadratic_inside_the_cell(seed):
    rng = np.random.default_rng(seed)
    cem = CEM(SPACE, ARM.bounds, samples=50, elites=10, iterations=10, smoothing=0.2)
    start = unit_distance(cem.mean)
    seen = run_cem(cem, rng, noise=0.02)
    assert len(seen) == 500
    assert np.all(seen >= LOW) and np.all(seen <= HIGH), "a sample left the cell"
    assert unit_distance(cem.mean) < 0.2 * start
    assert np.max(cem.std / (HIGH - LOW)) < 0.1  # started at 0.25
    assert SPACE.to_vector(cem.best()) == pytest.approx(cem.mean)


def test_paper_cem_with_repeats_moves_towards_the_optimum_in_most_seeds():
    """The paper's setting (5 samples, 3 elites, 2 iterations, 3 repeats = 30 trials), noise 5 points."""
    moved = []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        cem = CEM(SPACE, ARM.bounds)
        rep = Repeated(cem, 3)
        start = unit_distance(cem.mean)
        while not rep.done:
            rep.observe(noisy_quadratic(SPACE.to_vector(rep.propose(rng).params), rng, noise=0.05))
        assert rep.n_trials == 30 and cem.n_trials == 10 and cem.iteration == 2
        moved.append(unit_distance(cem.mean) < start)
    assert np.mean(moved) >= 0.7  # measured: 0.825 for these seeds


def test_samples_follow_the_gaussian_truncated_to_the_cell():
    cem = CEM(SPACE, ARM.bounds, init_std_frac=0.6)  # wide: a fifth of the mass lies outside per axis
    rng = np.random.default_rng(3)
    xs = np.array([cem._sample(rng) for _ in range(4000)])
    for k in range(SPACE.dims):
        a = (LOW[k] - cem.mean[k]) / cem.std[k]
        b = (HIGH[k] - cem.mean[k]) / cem.std[k]
        ref = stats.truncnorm(a, b, loc=cem.mean[k], scale=cem.std[k])
        assert stats.kstest(xs[:, k], ref.cdf).pvalue > 1e-3
        assert xs[:, k].min() >= LOW[k] and xs[:, k].max() <= HIGH[k]


def test_update_is_the_elite_fit_with_smoothing_and_floor():
    space = SPACE
    cem = CEM(space, samples=4, elites=2, iterations=3, smoothing=0.25, min_std_frac=0.05)
    width = space.high - space.low
    old_mean, old_std = cem.mean.copy(), cem.std.copy()
    picks = [space.low + f * width for f in (0.1, 0.2, 0.9, 0.5)]
    coverages = [0.3, 0.8, 0.8, 0.1]  # elites: sample 1 and sample 2 (tie kept in order)
    for x, c in zip(picks, coverages, strict=True):
        cem.propose(np.random.default_rng(0))
        cem._pending = x  # steer the candidate: the update rule is what is under test
        cem.observe(c)
    elite = np.array([picks[1], picks[2]])
    assert cem.iteration == 1 and cem.samples_in_iteration == 0
    assert cem.mean == pytest.approx(0.25 * old_mean + 0.75 * elite.mean(axis=0))
    assert cem.std == pytest.approx(np.maximum(0.25 * old_std + 0.75 * elite.std(axis=0), 0.05 * width))


def test_done_after_the_configured_iterations_and_propose_then_refuses():
    cem = CEM(SPACE, ARM.bounds, samples=2, elites=1, iterations=2, arm=ARM.index)
    rng = np.random.default_rng(0)
    for _ in range(4):
        assert cem.propose(rng).arm == ARM.index
        cem.observe(0.5)
    assert cem.done and cem.n_trials == 4
    with pytest.raises(RuntimeError, match="done after 2 iteration"):
        cem.propose(rng)
    with pytest.raises(RuntimeError, match="without a pending"):
        cem.observe(0.5)


def test_whole_space_cem_is_the_baseline_box():
    cem = CEM(SPACE)
    assert cem.bounds == SPACE.bounds()
    assert cem.best() == pytest.approx(SPACE.centre())


@pytest.mark.parametrize("bounds, message", [
    ({**ARM.bounds, "v23_max": (1.0, 2.5)}, "v23_max.*leave the range"),
    ({**ARM.bounds, "p3_y": (0.6, 0.6)}, "p3_y.*non-empty"),
    ({k: v for k, v in ARM.bounds.items() if k != "theta"}, "missing: \\['theta'\\]"),
    ({**ARM.bounds, "speed": (0.0, 1.0)}, "unknown: \\['speed'\\]"),
])
def test_bad_bounds_are_named(bounds, message):
    with pytest.raises(ParamError, match=message):
        CEM(SPACE, bounds)


@pytest.mark.parametrize("settings, message", [
    ({"elites": 6}, "elites \\(6\\) cannot exceed samples \\(5\\)"),
    ({"samples": 0}, "samples must be a whole number"),
    ({"smoothing": 1.0}, "smoothing must be in"),
    ({"min_std_frac": 0.5}, "min_std_frac"),
])
def test_bad_settings_are_named(settings, message):
    with pytest.raises(ValueError, match=message):
        CEMConfig(**settings)
    with pytest.raises(ValueError, match="unknown CEM setting"):
        CEMConfig.from_dict({"sample": 5})


def test_non_finite_coverage_is_refused_and_loses_nothing():
    cem = CEM(SPACE, ARM.bounds)
    cem.propose(np.random.default_rng(0))
    with pytest.raises(ValueError, match="finite"):
        cem.observe(float("nan"))
    cem.observe(0.4)  # the pending candidate is still there
    assert cem.samples_in_iteration == 1


class _Scripted:
    """A stand-in inner learner that records what it is fed."""

    def __init__(self):
        self.fed, self.proposed = [], 0

    def propose(self, rng):
        self.proposed += 1
        return Proposal({"x": float(self.proposed)})

    def observe(self, coverage):
        self.fed.append(coverage)

    def best(self):
        return {"x": 0.0}

    def to_state(self):
        return {}


def test_repeated_proposes_each_action_repeats_times_and_feeds_the_mean():
    inner = _Scripted()
    rep = Repeated(inner, 3)
    rng = np.random.default_rng(0)
    coverages = [0.1, 0.2, 0.6, 0.5, 0.5, 0.8]
    actions = []
    for c in coverages:
        actions.append(rep.propose(rng).params["x"])
        rep.observe(c)
    assert actions == [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]
    assert inner.fed == pytest.approx([0.3, 0.6])
    assert rep.n_trials == 6 and inner.proposed == 2
    # A re-propose in an open group (after an interrupted trial) repeats the same action.
    assert rep.propose(rng).params["x"] == 3.0
    assert rep.propose(rng).params["x"] == 3.0 and inner.proposed == 3
    with pytest.raises(ValueError, match="repeats must be"):
        Repeated(inner, 0)
