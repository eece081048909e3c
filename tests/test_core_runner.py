"""The session runner: phases, durability of every trial, exact resume, redo after failures, amendments.

The arm here is a plainly synthetic landscape (a smooth function of the parameters plus seeded noise),
not a garment: these tests are about the runner's bookkeeping, not about flinging.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.bandit import TrainingStopRule
from core.cem import CEMConfig
from core.memory_log import MemoryTrialLog
from core.params import ParamSpace
from core.protocols import CameraError, CoverageReading, FailureCode, FlingOutcome, Phase, TrialStatus
from core.runner import (
    PhaseChanged,
    SessionConfig,
    SessionFinished,
    SessionPaused,
    SessionRunner,
    TrialFinished,
    trial_position,
    trial_seed,
)

SPACE = ParamSpace.paper()


class SyntheticLandscape:
    """Executor + sensor test double: coverage = smooth synthetic function of the params + noise.

    The noise is keyed by how many cycles ran, so two runs that execute the same sequence of actions see
    the same outcomes; ``fail_at`` / ``crash_at`` inject an arm fault or a process death at a cycle.
    """

    def __init__(self, seed: int = 7, fail_at: set[int] | None = None, crash_at: int | None = None,
                 camera_fails_at: set[int] | None = None,
                 calibration_fails_at: set[int] | None = None) -> None:
        self.seed = seed
        self.cycles = 0
        self.fail_at = fail_at or set()
        self.crash_at = crash_at
        self.camera_fails_at = camera_fails_at or set()
        self.calibration_fails_at = calibration_fails_at or set()
        self.executed: list[dict] = []
        self._last = 0.0
        self.stop_requests = 0

    def execute(self, params):
        cycle = self.cycles
        self.cycles += 1
        if cycle == self.crash_at:
            raise SimulatedCrash(cycle)
        self.executed.append(dict(params))
        if cycle in self.fail_at:
            return FlingOutcome(FailureCode.PROTECTIVE_STOP, "synthetic protective stop")
        u = SPACE.to_unit(params)
        value = 0.8 - 0.3 * float(np.sum((u[:4] - np.array([0.2, 0.7, 0.3, 0.6])) ** 2))
        noise = np.random.default_rng([self.seed, cycle]).normal(0, 0.03)
        self._last = value + noise
        return FlingOutcome(durations_s={"motion": 0.0})

    def request_stop(self):
        self.stop_requests += 1

    def measure(self):
        if self.cycles - 1 in self.camera_fails_at:
            raise CameraError("synthetic: no frame within 2.0 s")
        if self.cycles - 1 in self.calibration_fails_at:
            raise ValueError("synthetic: the HSV ranges select 97 % of the table")
        return CoverageReading(self._last)


class SimulatedCrash(BaseException):
    """Stands in for the process dying mid-trial (nothing after the raise runs)."""


def small_config(**kw) -> SessionConfig:
    base = {"stop": TrainingStopRule(ei_threshold=0.02, max_trials=25),
            "cem": CEMConfig(samples=3, elites=2, iterations=2), "cem_repeats": 2, "baseline_repeats": 2,
            "execution": {"rule": "zscore", "z": 0.5, "budget": 4}, "seed": 3}
    base.update(kw)
    return SessionConfig(**base)


def make_runner(config, world, log=None, events=None):
    log = log if log is not None else MemoryTrialLog()
    return SessionRunner(config, world, world, log, on_event=(events.append if events is not None else None))


def test_mab_cem_execution_runs_to_done_with_phases_in_order():
    events = []
    world = SyntheticLandscape()
    runner = make_runner(small_config(), world, events=events)
    view = runner.run()
    assert view.finished and runner.plan.phase is Phase.DONE
    phases = [r.phase for r in runner.records]
    first = {p: phases.index(p) for p in (Phase.MAB, Phase.CEM, Phase.MODEL, Phase.EXECUTION)}
    assert first[Phase.MAB] < first[Phase.CEM] < first[Phase.MODEL] < first[Phase.EXECUTION]
    assert phases.count(Phase.CEM) == 2 * 3 * 2  # iterations x samples x repeats
    assert phases.count(Phase.MODEL) == 3  # model_trials, all of the executed action
    executed = runner.plan.exec_params
    assert all(r.params == executed for r in runner.records if r.phase in (Phase.MODEL, Phase.EXECUTION))
    assert 1 <= phases.count(Phase.EXECUTION) <= 4
    # CEM stays inside the chosen arm's cell
    cell = runner.plan.bandit.arms[runner.plan.cem_arm].bounds
    for r in runner.records:
        if r.phase is Phase.CEM:
            assert all(cell[n][0] <= v <= cell[n][1] for n, v in r.params.items())
    kinds = [type(e) for e in events]
    assert kinds.count(TrialFinished) == len(runner.records)
    changes = [e.phase for e in events if isinstance(e, PhaseChanged)]
    assert changes == [Phase.CEM, Phase.MODEL, Phase.EXECUTION, Phase.DONE]
    assert isinstance(events[-1], SessionFinished)
    assert runner.step() is None


def test_mab_stops_on_ei_or_cap_and_reports_why():
    events = []
    runner = make_runner(small_config(algorithm="mab"), SyntheticLandscape(), events=events)
    runner.run()
    reason = next(e.reason for e in events if isinstance(e, PhaseChanged) and e.phase is Phase.EXECUTION)
    mab = [r for r in runner.records if r.phase is Phase.MAB]
    assert len(mab) <= 25
    assert ("max EI" in reason) or ("cap" in reason)
    if "max EI" in reason:
        assert float(runner.plan.bandit.expected_improvement().max()) < 0.02


def _param_sequence(records):
    return [json.dumps(r.params, sort_keys=True) for r in records if r.status is TrialStatus.DONE]


def test_resume_from_the_log_continues_exactly_like_an_uninterrupted_run():
    reference = make_runner(small_config(), SyntheticLandscape())
    reference.run()
    for cut in (0, 1, 9, 20, len(reference.records) - 2):
        log = MemoryTrialLog()
        world = SyntheticLandscape()
        first = make_runner(small_config(), world, log)
        first.run(max_trials=cut)
        resumed = make_runner(small_config(), world, log)  # a new process: only the log survives
        resumed.run()
        assert _param_sequence(resumed.records) == _param_sequence(reference.records), cut
        assert [r.coverage for r in resumed.records] == [r.coverage for r in reference.records]


def test_a_trial_that_died_with_the_process_is_recorded_interrupted_and_redone():
    reference = make_runner(small_config(), SyntheticLandscape())
    reference.run()
    log = MemoryTrialLog()
    world = SyntheticLandscape(crash_at=5)
    runner = make_runner(small_config(), world, log)
    with pytest.raises(SimulatedCrash):
        runner.run()
    assert log.records()[-1].status is TrialStatus.RUNNING
    events = []
    world.crash_at = None
    world.cycles = 5  # the synthetic noise of the redo is that of cycle 5 again
    resumed = make_runner(small_config(), world, log, events)
    assert resumed.paused and isinstance(events[0], SessionPaused)
    assert events[0].failure is FailureCode.INTERRUPTED
    interrupted = log.records()[5]
    assert interrupted.status is TrialStatus.INTERRUPTED and interrupted.failure is FailureCode.INTERRUPTED
    resumed.unpause()
    redo = resumed.step()
    assert redo.idx == 6 and redo.params == interrupted.params
    resumed.run()
    assert _param_sequence(resumed.records) == _param_sequence(reference.records)


def test_arm_fault_pauses_and_the_next_trial_redoes_the_same_action():
    world = SyntheticLandscape(fail_at={3})
    events = []
    runner = make_runner(small_config(), world, events=events)
    runner.run()
    failed = runner.records[3]
    assert failed.status is TrialStatus.FAILED and failed.failure is FailureCode.PROTECTIVE_STOP
    assert runner.paused and "protective_stop" in runner.paused_reason
    assert runner.plan.bandit.n_trials == 3  # the failed trial was not fed to the learner
    assert runner.step() is None  # paused: nothing moves until the operator says so
    runner.unpause()
    assert runner.step().params == failed.params


def test_camera_or_calibration_failure_is_a_failed_trial_not_a_crash():
    world = SyntheticLandscape(camera_fails_at={2}, calibration_fails_at={3})
    runner = make_runner(small_config(), world)
    runner.run()
    assert runner.records[2].failure is FailureCode.CAMERA_FAILED
    assert "no frame" in runner.records[2].message
    assert runner.paused
    runner.unpause()
    runner.run()
    assert runner.records[3].failure is FailureCode.CAMERA_FAILED
    assert "97 % of the table" in runner.records[3].message
    assert runner.records[3].params == runner.records[2].params  # both redo the same action


def test_mark_last_invalid_restores_the_learner_and_redoes_the_action():
    world = SyntheticLandscape()
    log = MemoryTrialLog()
    runner = make_runner(small_config(), world, log)
    runner.run(max_trials=4)
    before = runner.plan.bandit.to_state()
    runner.run(max_trials=1)
    last = runner.records[-1]
    runner.mark_last_invalid("garment caught on the gripper")
    assert runner.plan.bandit.to_state()["n"] == before["n"]
    stored = log.records()[-1]
    assert stored.invalid and stored.invalid_reason == "garment caught on the gripper"
    assert runner.step().params == last.params
    # and a resumed runner agrees that the invalid trial does not count
    again = make_runner(small_config(), world, log)
    assert again.plan.bandit.n_trials == 5


def test_correct_last_coverage_feeds_the_corrected_value():
    world = SyntheticLandscape()
    runner = make_runner(small_config(), world)
    runner.run(max_trials=3)
    arm = runner.records[-1].arm
    runner.correct_last(0.42, "mask missed the folded sleeve")
    bandit = runner.plan.bandit
    assert bandit.total[arm] == pytest.approx(
        sum(r.coverage for r in runner.records if r.arm == arm))
    assert runner.records[-1].coverage == 0.42 and runner.records[-1].note.startswith("mask")
    with pytest.raises(ValueError, match="finite"):
        runner.correct_last(float("nan"), "")


def test_abort_stops_the_arm_and_records_the_trial_as_stopped():
    world = SyntheticLandscape()
    runner = make_runner(small_config(), world)

    original = world.execute

    def execute_then_abort(params):
        outcome = original(params)
        runner.abort()  # the operator presses stop while the arm moves
        return outcome

    world.execute = execute_then_abort
    record = runner.step()
    assert record.failure is FailureCode.STOPPED and world.stop_requests == 1
    assert runner.paused and runner.step() is None
    assert runner.plan.bandit.n_trials == 0


@pytest.mark.parametrize("algorithm", ["random", "bo", "cem"])
def test_baselines_run_to_their_cap_without_execution(algorithm):
    config = small_config(algorithm=algorithm, baseline_trials=6,
                          baseline_repeats=1 if algorithm != "cem" else 2)
    runner = make_runner(config, SyntheticLandscape())
    runner.run()
    assert runner.finished
    assert {r.phase for r in runner.records} == {Phase.BASELINE}
    assert len(runner.records) <= 6


def test_config_round_trips_and_bad_settings_are_named():
    config = small_config()
    assert SessionConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    with pytest.raises(ValueError, match="algorithm"):
        SessionConfig(algorithm="genetic")
    for name in ("cem_repeats", "baseline_repeats", "model_trials"):
        with pytest.raises(ValueError, match=name):
            SessionConfig(**{name: 0})
    with pytest.raises(ValueError, match="unknown session setting"):
        SessionConfig.from_dict({"sed": 1})
    with pytest.raises(ValueError, match="unknown execution stop rule"):
        SessionConfig(execution={"rule": "vibes"})


def test_view_reports_posteriors_ei_and_progress():
    runner = make_runner(small_config(), SyntheticLandscape())
    runner.run(max_trials=5)
    view = runner.view()
    assert view.phase is Phase.MAB and view.n_trials == 5 and view.trials_in_phase == 5
    assert len(view.arm_mean) == len(view.arm_ei) == len(view.arm_labels) == 16
    assert view.best_arm == int(np.argmax(view.arm_mean))
    assert sum(view.arm_pulls) == 5 and len(view.history) == 5
    assert view.trial_cap == 25 and view.last_coverage == runner.records[-1].coverage


class SeededLandscape(SyntheticLandscape):
    """A ``core.protocols.SeededExecutor``: its noise comes from the trial seed the runner hands it
    (as the twin's garment state does), not from how many cycles ran."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.seeds: list[int] = []

    def begin_trial(self, seed: int) -> None:
        self.seeds.append(seed)

    def execute(self, params):
        outcome = super().execute(params)
        if outcome.ok:
            u = SPACE.to_unit(params)
            value = 0.8 - 0.3 * float(np.sum((u[:4] - np.array([0.2, 0.7, 0.3, 0.6])) ** 2))
            self._last = value + np.random.default_rng(self.seeds[-1]).normal(0, 0.03)
        return outcome


def test_trial_seeds_follow_the_counted_position_and_finished_attempts():
    world = SeededLandscape(fail_at={3})
    runner = make_runner(small_config(), world)
    runner.run(max_trials=5)  # trials 0-2 count, 3 fails, then paused
    assert runner.paused and len(world.seeds) == 4
    runner.unpause()
    runner.run(max_trials=2)  # the redo of position 3 (attempt 1), then position 4
    runner.mark_last_invalid("caught on the gripper")
    runner.run(max_trials=1)  # position 4 again, attempt 1
    s = small_config().seed
    expected = [trial_seed(s, 0), trial_seed(s, 1), trial_seed(s, 2), trial_seed(s, 3),
                trial_seed(s, 3, 1), trial_seed(s, 4), trial_seed(s, 4, 1)]
    assert world.seeds == expected
    assert len(set(expected)) == len(expected)
    assert trial_position(runner.records) == (5, 0)
    assert trial_seed(s, 0) != trial_seed(s + 1, 0) and 0 <= trial_seed(-5, 2) < 2**63
    with pytest.raises(ValueError, match="position"):
        trial_seed(s, -1)


def test_a_redo_after_a_death_gets_the_seed_the_uninterrupted_run_used():
    reference = make_runner(small_config(), SeededLandscape())
    reference.run()
    log = MemoryTrialLog()
    world = SeededLandscape(crash_at=6)
    with pytest.raises(SimulatedCrash):
        make_runner(small_config(), world, log).run()
    world.crash_at = None
    resumed = make_runner(small_config(), world, log)
    resumed.unpause()
    resumed.run()
    done = [r for r in resumed.records if r.status is TrialStatus.DONE]
    assert _param_sequence(done) == _param_sequence(reference.records)
    assert [r.coverage for r in done] == [r.coverage for r in reference.records]
