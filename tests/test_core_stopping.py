"""Execution-time stopping rules (core.stopping), against independent references.

What is tested for rule 3: the estimate ``mean_i [max(r~_{j+1..B}) - r_j]`` (paper, unclipped) against
the quadrature of E[max of B - j iid normals] - r_j, and against an independent Monte Carlo that draws the
maximum directly by inverse CDF; the clipped variant against the quadrature of E[max(M - r_j, 0)]; and
for one fling left (B - j = 1) the closed forms: unclipped -> mu - r_j, clipped -> EI(mu, sigma, r_j).
"""

import json

import numpy as np
import pytest
from scipy import integrate, stats
from scipy.optimize import brentq
from scipy.special import ndtri

from core.ei import expected_improvement
from core.stopping import (
    BudgetEIRule,
    OneStepEIRule,
    ZScoreRule,
    make_rule,
    rule_from_dict,
)


def max_density(x, m, mu, sigma):
    """Density of the maximum of m iid N(mu, sigma^2)."""
    z = (x - mu) / sigma
    return m * stats.norm.pdf(z) * stats.norm.cdf(z) ** (m - 1) / sigma


def quad_expected_gain(m, mu, sigma, r, clip):
    lo = r if clip else mu - 12 * sigma
    val, _ = integrate.quad(lambda x: (x - r) * max_density(x, m, mu, sigma), lo, mu + 12 * sigma)
    return val


# -- rule 1 --------------------------------------------------------------------------------------

def test_zscore_rule_stops_at_mu_plus_z_sigma_on_the_last_coverage():
    rule = ZScoreRule(mu=0.7, sigma=0.05, z=1.0, budget=5)
    rng = np.random.default_rng(0)
    assert rule.threshold == pytest.approx(0.75)
    assert rule.should_stop([], rng) == (False, "no fling yet")
    assert rule.should_stop([0.74], rng)[0] is False
    assert rule.should_stop([0.75], rng)[0] is True
    assert rule.should_stop([0.9, 0.6], rng)[0] is False  # the garment lies as the last fling left it
    stop, reason = rule.should_stop([0.6] * 5, rng)
    assert stop and "budget of 5" in reason


# -- rule 2 --------------------------------------------------------------------------------------

def test_one_step_ei_matches_numerical_integration():
    rng = np.random.default_rng(5)
    for _ in range(25):
        mu, sigma = rng.uniform(0.3, 0.95), rng.uniform(0.01, 0.15)
        coverages = list(rng.uniform(0.2, 1.0, size=rng.integers(1, 5)))
        best = max(coverages)
        ref, _ = integrate.quad(lambda r, mu=mu, sigma=sigma, best=best:
                                (r - best) * stats.norm.pdf(r, mu, sigma), best, mu + 12 * sigma)
        rule = OneStepEIRule(mu=mu, sigma=sigma, threshold=0.01)
        assert rule.improvement(coverages) == pytest.approx(max(ref, 0.0), abs=1e-9)


def test_one_step_ei_rule_decides_on_the_threshold():
    rule = OneStepEIRule(mu=0.7, sigma=0.05, threshold=0.01, budget=10)
    rng = np.random.default_rng(0)
    # The coverage at which the one-step EI equals the threshold.
    c_star = brentq(lambda c: float(expected_improvement(0.7, 0.05, c)) - 0.01, 0.5, 0.9)
    assert rule.should_stop([c_star - 1e-4], rng)[0] is False
    assert rule.should_stop([c_star + 1e-4], rng)[0] is True
    assert rule.should_stop([c_star + 1e-4, 0.5], rng)[0] is True  # against the best so far


# -- rule 3 --------------------------------------------------------------------------------------

@pytest.mark.parametrize("mu, sigma, r_j, done, budget", [
    (0.7, 0.05, 0.65, 1, 10),
    (0.8, 0.07, 0.85, 3, 10),
    (0.6, 0.03, 0.55, 8, 10),
    (0.75, 0.06, 0.70, 2, 5),
])
def test_budget_ei_matches_quadrature_and_an_independent_monte_carlo(mu, sigma, r_j, done, budget):
    m = budget - done
    coverages = [0.5] * (done - 1) + [r_j]
    rule = BudgetEIRule(mu=mu, sigma=sigma, threshold=0.01, budget=budget, samples=200_000)
    est = rule.improvement(coverages, np.random.default_rng(11))
    ref = quad_expected_gain(m, mu, sigma, r_j, clip=False)
    # Independent MC: the maximum drawn directly, M = mu + sigma * Phi^-1(U^(1/m)).
    u = np.random.default_rng(99).random(200_000)
    mc = float(np.mean(mu + sigma * ndtri(u ** (1.0 / m)) - r_j))
    tol = 5 * sigma / np.sqrt(200_000)  # 5 standard errors (the max's std is below sigma)
    assert est == pytest.approx(ref, abs=tol)
    assert mc == pytest.approx(ref, abs=tol)
    clipped = BudgetEIRule(mu=mu, sigma=sigma, budget=budget, samples=200_000, clip=True)
    assert clipped.improvement(coverages, np.random.default_rng(11)) == pytest.approx(
        quad_expected_gain(m, mu, sigma, r_j, clip=True), abs=tol)


def test_budget_ei_with_one_fling_left_has_the_closed_forms():
    mu, sigma, r_j = 0.7, 0.05, 0.72
    coverages = [0.6] * 8 + [r_j]  # j = 9 of B = 10
    unclipped = BudgetEIRule(mu=mu, sigma=sigma, budget=10, samples=400_000)
    clipped = BudgetEIRule(mu=mu, sigma=sigma, budget=10, samples=400_000, clip=True)
    tol = 5 * sigma / np.sqrt(400_000)
    assert unclipped.improvement(coverages, np.random.default_rng(1)) == pytest.approx(mu - r_j, abs=tol)
    assert clipped.improvement(coverages, np.random.default_rng(1)) == pytest.approx(
        float(expected_improvement(mu, sigma, r_j)), abs=tol)


def test_budget_ei_uses_the_last_coverage_and_can_go_negative():
    rule = BudgetEIRule(mu=0.7, sigma=0.05, threshold=0.0, budget=3, samples=5000)
    # Best so far 0.9 but the garment now lies at 0.5: far from done.
    stop, reason = rule.should_stop([0.9, 0.5], np.random.default_rng(0))
    assert not stop and "remaining 1 fling" in reason
    # A last coverage above every plausible draw: negative estimate, stops at threshold 0.
    assert rule.improvement([0.95], np.random.default_rng(0)) < 0
    assert rule.should_stop([0.95], np.random.default_rng(0))[0] is True


def test_budget_ei_is_deterministic_for_a_generator_state():
    rule = BudgetEIRule(mu=0.7, sigma=0.05, threshold=0.05, budget=10, samples=50)
    a = rule.should_stop([0.71], np.random.default_rng(42))
    b = rule.should_stop([0.71], np.random.default_rng(42))
    assert a == b


# -- all rules: budget, plain data, factory, errors -----------------------------------------------

@pytest.mark.parametrize("config", [
    {"rule": "zscore", "z": 1.5, "budget": 4},
    {"rule": "one_step_ei", "threshold": 0.02, "budget": 4},
    {"rule": "budget_ei", "threshold": 0.02, "budget": 4, "samples": 300, "clip": True},
])
def test_every_rule_stops_at_the_budget_and_round_trips_through_json(config):
    rule = make_rule(config, mu=0.7, sigma=0.05)
    assert rule.should_stop([0.1] * 4, np.random.default_rng(0)) == (True, "budget of 4 fling(s) reached")
    assert rule_from_dict(json.loads(json.dumps(rule.to_dict()))) == rule
    assert type(rule).from_dict(rule.to_dict()) == rule
    assert rule.to_dict()["rule"] == config["rule"]


def test_from_dict_of_one_rule_refuses_another():
    with pytest.raises(ValueError, match=r"ZScoreRule\.from_dict given a 'budget_ei' rule"):
        ZScoreRule.from_dict(BudgetEIRule(0.7, 0.05).to_dict())


def test_factory_defaults_are_the_papers():
    assert make_rule({"rule": "zscore"}, 0.7, 0.05) == ZScoreRule(0.7, 0.05, budget=10, z=1.0)
    assert make_rule({"rule": "budget_ei"}, 0.7, 0.05).samples == 1000


@pytest.mark.parametrize("config, mu, sigma, message", [
    ({"rule": "sprt"}, 0.7, 0.05, "unknown execution stop rule 'sprt'"),
    ({"rule": "zscore", "zz": 1}, 0.7, 0.05, "unknown setting\\(s\\) zz"),
    ({"rule": "zscore"}, 0.7, 0.0, "sigma must be finite and > 0"),
    ({"rule": "zscore"}, float("nan"), 0.05, "mu must be finite"),
    ({"rule": "one_step_ei", "budget": 0}, 0.7, 0.05, "budget must be a whole number"),
    ({"rule": "budget_ei", "samples": 0}, 0.7, 0.05, "samples \\(L\\) must be"),
    ({"rule": "one_step_ei", "threshold": -0.1}, 0.7, 0.05, "threshold must be finite and >= 0"),
])
def test_bad_configuration_is_named(config, mu, sigma, message):
    with pytest.raises(ValueError, match=message):
        make_rule(config, mu, sigma)


def test_non_finite_coverage_is_refused():
    with pytest.raises(ValueError, match="finite numbers"):
        ZScoreRule(0.7, 0.05).should_stop([0.5, float("nan")], np.random.default_rng(0))


def test_improvement_needs_a_fling():
    with pytest.raises(ValueError, match="none given"):
        OneStepEIRule(0.7, 0.05).improvement([])
    with pytest.raises(ValueError, match="none given"):
        BudgetEIRule(0.7, 0.05).improvement([], np.random.default_rng(0))
