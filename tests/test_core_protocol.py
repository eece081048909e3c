"""The learning protocol around the method: training runs, evaluation runs (Table 1), the execution
model after CEM, the random baseline, BO's EI on the latent function, old configurations and the one
vocabulary.  Synthetic landscapes only: these are about the protocol, not about flinging."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.special import ndtr

from core import vocabulary
from core.bandit import ArmPrior, TrainingStopRule
from core.baselines import BayesOpt
from core.cem import CEMConfig
from core.evaluation import Evaluation, welch
from core.memory_log import MemoryTrialLog
from core.params import ParamSpace
from core.priors import ArmStats, build_prior
from core.protocols import CoverageReading, FailureCode, FlingOutcome, Phase
from core.runner import SessionConfig, SessionPlan, SessionRunner
from core.stopping import RULES

SPACE = ParamSpace.paper()
# 16 arms with known means, constant inside each cell, and Gaussian trial noise of known std.
ARM_MEANS = np.linspace(0.45, 0.8, 16)[np.random.default_rng(5).permutation(16)]
NOISE = 0.05


def arm_mean(params) -> float:
    u = SPACE.to_unit(params)
    cell = np.minimum((u[:4] * 2).astype(int), 1)
    return float(ARM_MEANS[int(cell @ np.array([8, 4, 2, 1]))])


class Arms:
    """Executor + sensor over the synthetic arms; the noise is keyed by the cycle count."""

    def __init__(self, seed: int = 0, fail_at: frozenset[int] = frozenset()) -> None:
        self.seed, self.cycles, self.fail_at = seed, 0, fail_at
        self._last = 0.0

    def execute(self, params):
        cycle = self.cycles
        self.cycles += 1
        if cycle in self.fail_at:
            return FlingOutcome(FailureCode.PROTECTIVE_STOP, "synthetic protective stop")
        self._last = arm_mean(params) + np.random.default_rng([self.seed, cycle]).normal(0, NOISE)
        return FlingOutcome()

    def request_stop(self):
        pass

    def measure(self):
        return CoverageReading(self._last)


def runner_for(config, world, log=None):
    return SessionRunner(config, world, world, log if log is not None else MemoryTrialLog())


# -- training protocol --------------------------------------------------------------------------------
def test_training_run_is_exactly_n_train_mab_trials_with_no_ei_stop_cem_or_execution():
    # An EI threshold this large would stop after the first trial; the training protocol ignores EI.
    config = SessionConfig.training(seed=4)
    assert config.protocol == "train" and config.stop.ei_threshold is None and config.execution is None
    runner = runner_for(config, Arms(4))
    view = runner.run()
    assert view.finished and view.n_trials == vocabulary.N_TRAIN == 50
    assert {r.phase for r in runner.records} == {Phase.MAB}
    assert "no execution" in view.finish_reason and view.protocol == "train"
    # Fixed length (EI off) in a test-protocol session, then straight to execution.
    fixed = runner_for(SessionConfig(algorithm="mab", stop=TrainingStopRule(ei_threshold=None, max_trials=7),
                                     seed=4), Arms(4))
    fixed.run()
    assert [r.phase for r in fixed.records][:8] == [Phase.MAB] * 7 + [Phase.EXECUTION]


@pytest.mark.parametrize("kw", [{"algorithm": "mab+cem"}, {"stop": TrainingStopRule(max_trials=50)},
                                {"execution": {"rule": "zscore"}}])
def test_training_protocol_refuses_settings_it_does_not_run(kw):
    base = {"algorithm": "mab", "protocol": "train", "stop": TrainingStopRule(ei_threshold=None),
            "execution": None}
    with pytest.raises(ValueError, match="protocol 'train'"):
        SessionConfig(**{**base, **kw})


def test_ei_threshold_off_or_positive_and_named():
    assert TrainingStopRule(ei_threshold=None).reason(3, 0.0) is None
    for bad in (0.0, -1.0, float("nan"), "1.5", True):
        with pytest.raises(ValueError, match="ei_threshold"):
            TrainingStopRule(ei_threshold=bad)


# -- random baseline ----------------------------------------------------------------------------------
def test_random_baseline_samples_a_fresh_action_every_trial():
    runner = runner_for(SessionConfig(algorithm="random", baseline_trials=12, seed=2), Arms(2))
    runner.run()
    actions = [json.dumps(r.params, sort_keys=True) for r in runner.records]
    assert len(actions) == 12 and len(set(actions)) == 12  # no 3x repeat
    # CEM and BO baselines keep their repetition ("with repetition": baseline_repeats).
    cem = runner_for(SessionConfig(algorithm="cem", baseline_trials=15, seed=2), Arms(2))
    cem.run()
    cem_actions = [json.dumps(r.params, sort_keys=True) for r in cem.records]
    assert len(cem_actions) == 15 and len(set(cem_actions)) == 5


# -- BO's EI on the latent function -------------------------------------------------------------------
def _latent_oracle(bo: BayesOpt, x_unit: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """Latent posterior std by hand: k** - k*^T (K + s^2 I)^-1 k*, in the GP's normalised units."""
    kernel = bo._kernel(bo._theta)
    signal, noise = kernel.k1, kernel.k2.noise_level
    k = signal(x_unit) + (noise + 1e-10) * np.eye(len(x_unit))
    ks = signal(cand, x_unit)
    var = signal.diag(cand) - np.einsum("ij,ji->i", ks, np.linalg.solve(k, ks.T))
    return np.sqrt(np.maximum(var, 0)) * np.std(bo.ys)


def test_bo_expected_improvement_uses_the_latent_std_without_observation_noise(monkeypatch):
    import core.baselines as baselines

    space = ParamSpace((SPACE["v23_max"], SPACE["p3_y"]))
    rng = np.random.default_rng(1)
    bo = BayesOpt(space, n_init=3, candidates=50, local_candidates=0)
    noise_rng = np.random.default_rng(2)
    for i in range(24):  # many repeats at few places: latent std there falls well below the noise
        u = np.array([(i % 3) / 2, ((i // 3) % 2)])
        bo.propose(rng)
        bo._pending = space.low + u * (space.high - space.low)
        bo.observe(0.6 + 0.1 * u[0] + noise_rng.normal(0, 0.05))
    seen = {}

    def spy(mu, sigma, best):
        seen["sigma"] = np.asarray(sigma)
        return np.zeros_like(np.asarray(mu))

    monkeypatch.setattr(baselines, "expected_improvement", spy)
    state = np.random.default_rng(9).bit_generator.state
    probe = np.random.default_rng()
    probe.bit_generator.state = state
    bo.propose(probe)
    cand = np.random.default_rng()
    cand.bit_generator.state = state
    cand_unit = cand.random((50, space.dims))
    x_unit = (np.asarray(bo.xs) - space.low) / (space.high - space.low)
    oracle = _latent_oracle(bo, x_unit, cand_unit)
    np.testing.assert_allclose(seen["sigma"], oracle, rtol=1e-6, atol=1e-9)
    # At an observed place the latent std is far below the fitted trial noise (the noisy std never is).
    at_data = bo.predict_latent([space.from_unit(x_unit[0])])[1][0]
    assert at_data < 0.5 * bo.noise_std()


# -- execution model after CEM: rule 1 stops at the rate z implies ------------------------------------
def test_rule_1_after_cem_stops_at_the_rate_its_z_implies():
    """400 fixed seeds of MAB (8 trials) + the paper's CEM (5 x 3 x 2) on 16 arms with known means and
    5-point noise; per seed, the chance that one execution fling of the executed action reaches
    mu + z sigma, from its true mean.  Their average must be 1 - Phi(z) within 3 standard errors.
    Today's estimate before this change (elite trials' mean and std) gave 0.128 +- 0.004 (design 0.159):
    the elites were picked for being high."""
    z = 1.0
    chances = []
    for seed in range(400):
        config = SessionConfig(stop=TrainingStopRule(max_trials=8),
                               execution={"rule": "zscore", "z": z, "budget": 10}, seed=seed)
        plan = SessionPlan(config)
        rng, noise = np.random.default_rng(seed), np.random.default_rng([seed, 99])
        while plan.phase is not Phase.EXECUTION:
            proposal = plan.propose(rng)
            plan.observe(arm_mean(proposal.params) + noise.normal(0, NOISE), rng)
        mu, sigma = plan.exec_model
        chances.append(1 - ndtr((mu + z * sigma - arm_mean(plan.exec_params)) / NOISE))
    rate, se = float(np.mean(chances)), float(np.std(chances, ddof=1) / np.sqrt(len(chances)))
    design = float(1 - ndtr(z))
    assert abs(rate - design) < 3 * se, (rate, se, design)
    assert se < 0.01  # the check has the power to see today's 0.03 gap


def test_model_phase_flings_the_executed_action_and_its_estimate_is_the_unbiased_one():
    config = SessionConfig(stop=TrainingStopRule(max_trials=6), model_trials=4, seed=1)
    runner = runner_for(config, Arms(1))
    runner.run()
    plan = runner.plan
    model = [r.coverage for r in runner.records if r.phase is Phase.MODEL]
    cem = [r.coverage for r in runner.records if r.phase is Phase.CEM]
    assert len(model) == 4 and len(cem) == 30
    groups = np.asarray(cem).reshape(10, 3)
    ss = float(np.sum((groups - groups.mean(axis=1, keepdims=True)) ** 2)) + float(
        np.sum((np.asarray(model) - np.mean(model)) ** 2))
    mu, sigma = plan.exec_model
    assert mu == pytest.approx(np.mean(model))
    assert sigma == pytest.approx(np.sqrt(ss / (20 + 3) * (1 + 1 / 4)))


# -- evaluation runs (Table 1) ------------------------------------------------------------------------
def _finished(config, world):
    runner = runner_for(config, world)
    runner.run()
    assert runner.finished
    return runner


def test_evaluation_interleaves_both_actions_and_reports_welch():
    runner = _finished(SessionConfig(stop=TrainingStopRule(max_trials=8), seed=3), Arms(3))
    n_before = len(runner.records)
    runner.start_evaluation(("mab-best", "final"), 5)
    assert runner.plan.phase is Phase.EVALUATION and not runner.finished
    view = runner.run()
    assert view.finished
    evaluation = [r for r in runner.records[n_before:]]
    assert [r.phase for r in evaluation] == [Phase.EVALUATION] * 10
    actions = runner.plan.evaluation_actions()
    expect = [actions["mab-best"][0], actions["final"][0]] * 5
    assert [r.params for r in evaluation] == expect
    assert actions["mab-best"][1] == runner.plan.cem_arm  # the arm MAB identified and CEM refined
    final = [r.coverage for r in evaluation[1::2]]
    best = [r.coverage for r in evaluation[0::2]]
    summary = view.evaluation
    assert summary.get("final").mean == pytest.approx(np.mean(final))
    assert summary.get("mab-best").std == pytest.approx(np.std(best, ddof=1))
    # Welch's t by hand: t = (ma - mb) / sqrt(va/na + vb/nb), Welch-Satterthwaite dof.
    va, vb = np.var(final, ddof=1) / 5, np.var(best, ddof=1) / 5
    t = (np.mean(final) - np.mean(best)) / np.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / 4 + vb**2 / 4)
    from scipy.stats import t as student

    assert summary.t == pytest.approx(t)
    assert summary.p == pytest.approx(2 * student.sf(abs(t), dof))
    assert summary.p_greater == pytest.approx(student.sf(t, dof))
    # Asking again for more goes on from the flings made.
    runner.start_evaluation(("final",), 7)
    runner.run()
    assert runner.view().evaluation.get("final").n == 7 and runner.view().evaluation.get("mab-best").n == 5


def test_evaluation_resumes_exactly_and_redoes_a_failed_fling():
    config = SessionConfig(algorithm="mab", stop=TrainingStopRule(max_trials=6),
                           execution={"rule": "zscore", "z": 1.0, "budget": 2}, seed=5)
    with pytest.raises(ValueError, match="same action"):
        _finished(config, Arms(5)).start_evaluation(("mab-best", "final"), 3)
    base = SessionConfig(stop=TrainingStopRule(max_trials=6), cem=CEMConfig(iterations=1),
                         execution=None, seed=5)
    reference = _finished(base, Arms(5))
    reference.start_evaluation(("mab-best", "final"), 4)
    reference.run()
    ref = [(r.phase, r.params, r.coverage) for r in reference.records]

    log, world = MemoryTrialLog(), Arms(5, fail_at=frozenset({len(reference.records) - 5}))
    first = runner_for(base, world, log)
    first.run()
    first.start_evaluation(("mab-best", "final"), 4)
    first.run(max_trials=2)
    again = SessionRunner(base, world, world, log)  # a new process reading the same log
    assert again.plan.phase is Phase.EVALUATION
    while not again.finished:
        again.unpause()
        again.run()
    done = [(r.phase, r.params) for r in again.records if r.counts]
    assert done == [(p, q) for p, q, _ in ref]
    assert any(r.failure is FailureCode.PROTECTIVE_STOP for r in again.records)


def test_evaluation_refuses_unfinished_sessions_and_bad_requests():
    runner = runner_for(SessionConfig(stop=TrainingStopRule(max_trials=6)), Arms())
    runner.run(max_trials=2)
    with pytest.raises(ValueError, match="not finished learning"):
        runner.start_evaluation(("final",), 3)
    ev = Evaluation({"final": SPACE.centre()}, {"final": None})
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="whole number"):
            ev.request(("final",), bad)
    with pytest.raises(ValueError, match="mab-best"):
        ev.request(("mab-best",), 3)
    assert welch([0.5], [0.4, 0.6]) is None


# -- priors: the two std readings ---------------------------------------------------------------------
def test_pooled_prior_std_is_the_std_of_every_training_trial_of_the_arm():
    rng = np.random.default_rng(0)
    trials = {g: rng.normal(m, 0.05, n) for g, m, n in (("a", 0.6, 4), ("b", 0.7, 6), ("c", 0.65, 3))}
    stats = [ArmStats(g, "tshirt", 0, float(np.mean(c)), float(np.std(c, ddof=1)), len(c))
             for g, c in trials.items()]
    pooled = build_prior(stats, 2, "all", std_mode="pooled")
    between = build_prior(stats, 2, "all")
    every = np.concatenate(list(trials.values()))
    assert pooled.std[0] == pytest.approx(np.std(every, ddof=1))
    assert between.std[0] == pytest.approx(np.std([np.mean(c) for c in trials.values()], ddof=1))
    assert pooled.mean == between.mean and pooled.std_mode == "pooled" and between.std_mode == "between"
    assert pooled.std[1] == 1.0  # no record: uninformed


# -- stored configurations of earlier versions --------------------------------------------------------
def test_a_configuration_stored_by_the_previous_version_loads_with_its_meaning():
    old = {"space": SPACE.to_dict(), "algorithm": "mab+cem",
           "prior": {"mean": [0.5] * 16, "std": [1.0] * 16, "kind": "uninformed"},
           "stop": {"ei_threshold": 0.015, "max_trials": 50, "min_trials": 1},
           "cem": CEMConfig().to_dict(), "repeats": 2, "baseline_trials": 210,
           "execution": {"rule": "zscore", "z": 1.0, "budget": 10}, "execution_episodes": 1,
           "noise_std0": 0.1, "noise_dof0": 3.0, "seed": 0}
    config = SessionConfig.from_dict(old)
    assert config.cem_repeats == config.baseline_repeats == 2 and config.protocol == "test"
    assert config.prior == ArmPrior.uninformed(16) and config.model_trials == 3
    assert SessionConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    with pytest.raises(ValueError, match=r"unknown session setting.*newer"):
        SessionConfig.from_dict({**config.to_dict(), "warp_drive": 1})


def test_a_snapshot_of_the_previous_version_mid_cem_resumes():
    config = SessionConfig(stop=TrainingStopRule(max_trials=6), seed=2)
    plan = SessionPlan(config)
    rng = np.random.default_rng(2)
    while plan.phase is not Phase.CEM or plan.refiner.n_trials < 4:
        plan.observe(arm_mean(plan.propose(rng).params), rng)
    state = plan.to_state()
    old = {k: v for k, v in state.items() if k not in ("cem_group", "cem_within", "model_coverages",
                                                        "evaluation")}
    old["cem_coverages"], old["elite_coverages"] = [0.6, 0.61, 0.62, 0.5], []
    restored = SessionPlan.from_state(config, old)
    assert restored.cem_group == [0.5] and restored.cem_within[1] == 2
    assert restored.propose(np.random.default_rng(0)) is not None


# -- one vocabulary -----------------------------------------------------------------------------------
def test_the_vocabulary_is_the_one_every_layer_uses():
    from robot.sim.garments import garment_library

    assert tuple(RULES) == vocabulary.EXECUTION_RULES
    for spec in garment_library():
        assert spec.category in vocabulary.CATEGORIES
        assert set(spec.grasp_points) == set(vocabulary.GRASP_POINTS[spec.category])
        assert spec.default_grasp == vocabulary.DEFAULT_GRASP[spec.category]
