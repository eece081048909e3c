"""The Thompson bandit, its analytic EI and the training stop rule (core.bandit, core.ei).

Synthetic Gaussian arms, plainly synthetic: no garment, no twin.
"""

import json

import numpy as np
import pytest
from scipy import integrate, stats

from core.bandit import ArmPrior, ThompsonBandit, TrainingStopRule
from core.ei import expected_improvement
from core.params import ParamSpace

SPACE = ParamSpace.paper()  # 16 arms


def test_ei_matches_numerical_integration():
    rng = np.random.default_rng(0)
    for _ in range(40):
        mu, sigma, best = rng.uniform(0, 1), rng.uniform(0.005, 0.5), rng.uniform(0, 1)
        ref, _ = integrate.quad(lambda r, mu=mu, sigma=sigma, best=best:
                                (r - best) * stats.norm.pdf(r, mu, sigma), best, mu + 15 * sigma,
                                epsabs=1e-12)
        assert float(expected_improvement(mu, sigma, best)) == pytest.approx(max(ref, 0.0), abs=1e-9)
    assert float(expected_improvement(0.7, 0.0, 0.6)) == pytest.approx(0.1)
    assert float(expected_improvement(0.5, 0.0, 0.6)) == 0.0
    with pytest.raises(ValueError, match="sigma must be finite and >= 0"):
        expected_improvement(0.5, -0.1, 0.6)


def test_bandit_ei_is_the_papers_formula_against_the_best_posterior_mean():
    bandit = ThompsonBandit(SPACE)
    for arm, c in [(0, 0.7), (0, 0.72), (3, 0.6), (5, 0.9)]:
        bandit.observe_arm(arm, c)
    mean, std = bandit.posterior()
    best = mean.max()
    z = (mean - best) / std
    paper = (mean - best) * stats.norm.cdf(z) + std * stats.norm.pdf(z)
    assert bandit.expected_improvement() == pytest.approx(paper)


def test_posterior_is_the_conjugate_normal_result_given_the_pooled_noise():
    prior = ArmPrior(tuple(np.linspace(0.3, 0.7, 16)), tuple(np.linspace(0.1, 1.0, 16)), "all")
    bandit = ThompsonBandit(SPACE, prior, noise_std0=0.08, noise_dof0=3.0)
    rng = np.random.default_rng(4)
    data: dict[int, list[float]] = {}
    for _ in range(40):
        arm = int(rng.integers(0, 6))
        c = float(rng.uniform(0.4, 0.9))
        bandit.observe_arm(arm, c)
        data.setdefault(arm, []).append(c)
    # Pooled within-arm variance, shrunk to the prior guess (module docstring), by hand.
    ss = sum(np.sum((np.array(v) - np.mean(v)) ** 2) for v in data.values())
    dof = sum(len(v) - 1 for v in data.values())
    noise_var = (3.0 * 0.08**2 + ss) / (3.0 + dof)
    assert bandit.noise_var() == pytest.approx(noise_var)
    nu = 3.0 + dof  # the noise variance enters through its posterior mean (module docstring)
    noise_var *= nu / (nu - 2)
    assert bandit.effective_noise_var() == pytest.approx(noise_var)
    mean, std = bandit.posterior()
    for k in range(16):
        r = np.array(data.get(k, []))
        m0, s0 = prior.mean[k], prior.std[k]
        # Independent route: condition the joint Gaussian of (m_k, r_1..r_n) on the observations.
        if r.size:
            cov_rr = s0**2 * np.ones((r.size, r.size)) + noise_var * np.eye(r.size)
            cov_mr = s0**2 * np.ones(r.size)
            gain = np.linalg.solve(cov_rr, cov_mr)
            cond_mean = m0 + gain @ (r - m0)
            cond_var = s0**2 - gain @ cov_mr
        else:
            cond_mean, cond_var = m0, s0**2
        assert mean[k] == pytest.approx(cond_mean, abs=1e-12)
        assert std[k] == pytest.approx(np.sqrt(cond_var), rel=1e-9)
    assert bandit.predictive_std() == pytest.approx(np.sqrt(std**2 + noise_var))


def run_to_stop(seed: int, means: np.ndarray) -> tuple[bool, int, str]:
    """One seeded session on synthetic Gaussian arms (noise sd 0.05) until the training stop rule."""
    rng = np.random.default_rng(seed)
    true = means[rng.permutation(means.size)]  # the best arm's index differs between runs
    bandit = ThompsonBandit(SPACE)
    rule = TrainingStopRule()
    while True:
        arm = bandit.propose(rng).arm
        bandit.observe(true[arm] + 0.05 * rng.normal())
        reason = rule.reason(bandit.n_trials, float(bandit.expected_improvement().max()))
        if reason:
            return bandit.best_arm() == int(np.argmax(true)), bandit.n_trials, reason


def test_thompson_picks_the_best_of_16_arms_5_points_apart_in_90_percent_of_runs():
    ladder = 0.80 - 0.05 * np.arange(16)  # arm means 5 coverage points apart, 0.80 .. 0.05
    results = [run_to_stop(seed, ladder) for seed in range(200)]
    rate = np.mean([ok for ok, _, _ in results])
    assert rate >= 0.90, f"best arm in {rate:.1%} of 200 runs"


def test_restore_with_rng_state_continues_exactly_until_the_stop_rule():
    means = 0.80 - 0.05 * np.arange(16)

    def session(cut: int | None) -> list:
        rng = np.random.default_rng(21)
        bandit = ThompsonBandit(SPACE)
        rule = TrainingStopRule()
        trace = []
        while True:
            if bandit.n_trials == cut:
                saved = json.loads(json.dumps({"b": bandit.to_state(), "rng": rng.bit_generator.state}))
                bandit = ThompsonBandit.from_state(saved["b"], SPACE)
                rng = np.random.default_rng()
                rng.bit_generator.state = saved["rng"]
            arm = bandit.propose(rng).arm
            bandit.observe(means[arm] + 0.05 * rng.normal())
            reason = rule.reason(bandit.n_trials, float(bandit.expected_improvement().max()))
            trace.append((arm, reason, bandit.posterior()[0].tolist()))
            if reason:
                return trace

    reference = session(None)
    assert len(reference) > 16
    for cut in range(len(reference)):
        assert session(cut) == reference, f"differs after a cut at trial {cut}"


def test_bad_inputs_are_named():
    bandit = ThompsonBandit(SPACE)
    with pytest.raises(RuntimeError, match="without a pending"):
        bandit.observe(0.5)
    with pytest.raises(ValueError, match="coverage must be finite"):
        bandit.observe_arm(0, float("nan"))
    with pytest.raises(ValueError, match="arm 16 out of range"):
        bandit.observe_arm(16, 0.5)
    with pytest.raises(ValueError, match="prior has 4 arms, the grid has 16"):
        ThompsonBandit(SPACE, ArmPrior.uninformed(4))
    with pytest.raises(ValueError, match="prior std of arm 1"):
        ArmPrior((0.5, 0.5), (1.0, 0.0))
