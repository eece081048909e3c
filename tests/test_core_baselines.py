"""Random search and Bayesian optimisation (core.baselines), and serialise-restore-continue for every
learner that proposes actions: CEM, Repeated(CEM), RandomSearch, BayesOpt, Repeated(BayesOpt) and the
Thompson bandit.

Synthetic objective, plainly: a smooth bump over four of the seven unit coordinates, no garment.

The GP fits run with OpenBLAS limited to one thread (threadpoolctl, a scikit-learn dependency): on this
loaded two-core machine the default thread pool makes them 5-10x slower, and the
figures under test do not depend on the thread count.
"""

import json

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from core.bandit import ThompsonBandit
from core.baselines import BayesOpt, RandomSearch
from core.cem import CEM
from core.params import ParamSpace
from core.repeat import Repeated, restore_learner

SPACE = ParamSpace.paper()


@pytest.fixture(autouse=True)
def _single_threaded_blas():
    with threadpool_limits(limits=1, user_api="blas"):
        yield


CENTRE = np.array([0.7, 0.3, 0.6, 0.4, 0.5, 0.5, 0.5])


def bump(params) -> float:
    """True (noise-free) synthetic coverage: peak 0.9 at CENTRE, 0.3 far from it."""
    u = SPACE.to_unit(params)
    return float(0.3 + 0.6 * np.exp(-np.sum((u[:4] - CENTRE[:4]) ** 2) / (2 * 0.25**2))
                 - 0.05 * np.sum((u[4:] - CENTRE[4:]) ** 2))


def run(learner, seed: int, trials: int) -> float:
    rng = np.random.default_rng(seed)
    noise = np.random.default_rng(1000 + seed)
    for _ in range(trials):
        learner.observe(bump(learner.propose(rng).params) + 0.03 * noise.normal())
    return bump(learner.best())


@pytest.mark.slow
def test_bo_finds_the_optimum_region_better_than_random_at_equal_trials():
    seeds = range(6)
    bo = np.array([run(BayesOpt(SPACE), s, 30) for s in seeds])
    rand = np.array([run(RandomSearch(SPACE), s, 30) for s in seeds])
    # Measured here (true value of best(), seeds 0-5): BO 0.82-0.88, mean 0.85; random 0.60-0.69, mean
    # 0.65; the optimum is 0.9.
    assert np.sum(bo > rand) >= 5
    assert bo.mean() - rand.mean() > 0.05


def test_random_search_is_uniform_over_the_space_and_best_is_the_top_observation():
    rs = RandomSearch(SPACE)
    rng = np.random.default_rng(0)
    xs = []
    for i in range(2000):
        xs.append(SPACE.to_unit(rs.propose(rng).params))
        rs.observe(0.5 if i != 123 else 0.9)
    xs = np.array(xs)
    assert xs.min() >= 0 and xs.max() <= 1
    assert xs.mean(axis=0) == pytest.approx(np.full(SPACE.dims, 0.5), abs=0.03)
    assert xs.std(axis=0) == pytest.approx(np.full(SPACE.dims, np.sqrt(1 / 12)), abs=0.02)
    assert SPACE.to_unit(rs.best()) == pytest.approx(xs[123])
    assert RandomSearch(SPACE).best() == SPACE.centre()


def test_bo_initial_design_then_gp_proposals_inside_the_space():
    bo = BayesOpt(SPACE, n_init=4)
    rng = np.random.default_rng(1)
    for i in range(8):
        p = bo.propose(rng)
        SPACE.validate(p.params)  # raises if outside
        bo.observe(bump(p.params))
        assert (bo._theta is None) == (i < 4)  # no GP during the initial design
    assert bo.n_trials == 8


def test_bo_rejects_bad_settings_by_name():
    with pytest.raises(ValueError, match="n_init must be a whole number >= 2"):
        BayesOpt(SPACE, n_init=1)
    with pytest.raises(ValueError, match="local_std"):
        BayesOpt(SPACE, local_std=0.0)
    bo = BayesOpt(SPACE)
    with pytest.raises(RuntimeError, match="without a pending"):
        bo.observe(0.5)
    bo.propose(np.random.default_rng(0))
    with pytest.raises(ValueError, match="finite"):
        bo.observe(float("inf"))


# -- serialise, restore, continue ---------------------------------------------------------------

ARM = SPACE.arms()[9]
LEARNERS = {
    "cem": lambda: CEM(SPACE, ARM.bounds, iterations=4, arm=ARM.index),
    "repeated-cem": lambda: Repeated(CEM(SPACE, ARM.bounds, iterations=2), 3),
    "random": lambda: RandomSearch(SPACE),
    "bayesopt": lambda: BayesOpt(SPACE, n_init=4, restart_until=0),  # warm starts only: theta matters
    "repeated-bayesopt": lambda: Repeated(BayesOpt(SPACE, n_init=3), 2),
    "thompson": lambda: ThompsonBandit(SPACE),
}


def trial_sequence(make, trials: int, cut: int | None, seed: int = 7) -> list[dict]:
    """Proposals of a run; with ``cut``, the learner and the RNG go through JSON after ``cut`` trials
    (between observe and the next propose), as the runner's snapshot does, and the run continues from
    the restored pair."""
    learner = make()
    rng = np.random.default_rng(seed)
    noise = np.random.default_rng(seed + 1)
    out = []
    for t in range(trials):
        if t == cut:
            saved = json.loads(json.dumps({"learner": learner.to_state(), "rng": rng.bit_generator.state}))
            learner = restore_learner(saved["learner"], SPACE)
            rng = np.random.default_rng()
            rng.bit_generator.state = saved["rng"]
        p = learner.propose(rng)
        out.append({"params": p.params, "arm": p.arm})
        learner.observe(bump(p.params) + 0.05 * noise.normal())
    out.append({"best": learner.best()})
    return out


@pytest.mark.parametrize("kind", LEARNERS)
def test_restore_continue_equals_an_uninterrupted_run(kind):
    trials = {"cem": 20, "repeated-cem": 30}.get(kind, 14)
    reference = trial_sequence(LEARNERS[kind], trials, cut=None)
    cuts = (1, 5, 11) if "bayesopt" in kind else range(1, trials)
    for cut in cuts:
        assert trial_sequence(LEARNERS[kind], trials, cut) == reference, f"differs after a cut at {cut}"


def test_restore_with_a_pending_proposal_keeps_it():
    """A snapshot between propose and observe: the restored learner accepts the observation."""
    for make in LEARNERS.values():
        learner = make()
        learner.propose(np.random.default_rng(0))
        before = learner.to_state()
        restored = restore_learner(json.loads(json.dumps(before)), SPACE)
        restored.observe(0.5)
        learner.observe(0.5)
        assert restored.to_state() == learner.to_state() != before


def test_unknown_learner_kind_is_named():
    with pytest.raises(ValueError, match="unknown learner kind 'sgd'"):
        restore_learner({"kind": "sgd"}, SPACE)
