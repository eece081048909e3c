"""The session runner: one learning session, MAB -> CEM -> execution, trial by trial.

Paper, sections "Learning Procedure of the Fling Action" (coarse-to-fine: bandit over the grid, then
CEM inside the chosen cell), "Stopping Rule during Learning", "Training and Testing Across Different
Garments" (the training protocol; Table 1's evaluation runs) and "Execution-Time Stopping Rules".  The
runner drives an arm it does not know through :mod:`core.protocols`: the ``FlingExecutor`` runs a cycle,
the ``CoverageSensor`` measures it, the ``TrialLog`` makes it durable.

Exactness of resume.  Every committed trial carries the snapshot of the whole plan *and* the RNG state
after it, so the state before trial k is the snapshot committed with the newest trial before k.  A trial
that produced no coverage (an arm fault, a camera failure, an operator stop, a process that died while
it ran) restores that state, so the next proposal is the same action again: a redo, never a silent
skip.  Marking the last trial invalid, or correcting its coverage, works the same way: restore the state
before it, then (for a correction) replay the same proposal with the corrected coverage.

Protocols (``core.vocabulary.PROTOCOLS``).  A *training* run is the paper's: "For each garment in
G_train, we run MAB with 16 actions for N_train = 50 trials. We do not perform the CEM step" -- MAB with
the EI stop off for exactly ``stop.max_trials`` trials, no CEM, no execution.  A *test* run is the
configured algorithm with its EI stop, CEM and execution.  The EI stop can be off (a fixed-length MAB)
and execution can be off (``execution=None``) in any session.

Evaluation (paper, Table 1: "we execute each action 20 times").  A finished session can run evaluation
trials of the MAB-identified action and of the final action, interleaved, in their own phase
(:mod:`core.evaluation`); they are trials like any other: committed, resumable, redone after a failure.

Choices the paper leaves open, made here:

- Execution model (paper: "the model posterior over a_best's coverage ... N(mu, sigma^2)").  After MAB
  alone, mu is the best arm's posterior mean and sigma its predictive std (posterior std of the mean
  and the pooled trial noise together), because the rules speak about single future flings.
- After CEM the executed action (CEM's final mean) has never been flung, and every CEM trial was
  either selected on (the elites' coverages are biased upward: they were picked for being high) or
  belongs to another action.  So the session first flings the executed action ``model_trials`` times
  (phase ``model``) and takes an unbiased estimate of its coverage distribution: mu = the mean of those
  flings (unbiased for the action's mean, being independent of every selection), and the noise variance
  s^2 = the pooled within-group variance of every CEM repeat group and of the model flings (for Gaussian
  noise a group's sample variance is independent of its mean, so ranking candidates by their means does
  not bias it; unbiased for the trial noise if it is the same across the cell).  Without any repeat
  (``cem_repeats = model_trials = 1``) the bandit's pooled noise estimate stands in.  sigma is then the
  predictive std of one future fling, sqrt(s^2 (1 + 1/model_trials)), so that rule 1 at z stops a
  fling with the probability 1 - Phi(z) that z stands for (tests/test_core_runner.py measures it).
- Baselines (random, CEM over the whole space, BO) are for comparison: they run to their trial budget
  and finish without an execution phase.  Random samples a fresh action every trial (paper: "samples a
  random action ... in each trial"); CEM and BO repeat each action ``baseline_repeats`` times ("CEM / BO
  with repetition"; 1 = without).
- A failed trial pauses the session: a protective stop, a dropped garment or a lost camera needs a
  person before the next fling.
- Trial seeds (for an executor with physical randomness, ``core.protocols.SeededExecutor``): a trial's
  seed comes from the session seed, the trial's position among the counted trials and how many earlier
  attempts at that position ran to an end (failed or later marked invalid).  An interrupted trial never
  ran to an end, so its redo after a resume gets the seed the uninterrupted session used there; a
  trial that failed (a dropped garment) is redone from a fresh draw instead of failing the same way.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from core.bandit import ArmPrior, ThompsonBandit, TrainingStopRule
from core.cem import CEM, CEMConfig
from core.evaluation import Evaluation, EvaluationSummary
from core.learner import Learner, Proposal
from core.params import Params, ParamSpace
from core.protocols import (
    CameraError,
    CoverageSensor,
    FailureCode,
    FlingExecutor,
    Phase,
    SeededExecutor,
    TrialLog,
    TrialRecord,
    TrialStatus,
)
from core.repeat import Repeated, restore_learner
from core.stopping import StopRule, make_rule
from core.vocabulary import ALGORITHMS, BANDIT_ALGORITHMS, EVALUATION_ACTIONS, N_TRAIN, PROTOCOLS, one_of

_WHOLE_NUMBERS = ("cem_repeats", "baseline_repeats", "baseline_trials", "execution_episodes", "model_trials")


def _whole(name: str, value: object, least: int = 1) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < least:
        raise ValueError(f"{name} must be a whole number >= {least}, got {value!r}")


def trial_seed(session_seed: int, position: int, attempt: int = 0) -> int:
    """The seed of a trial at ``position`` among the counted trials (0-based), ``attempt`` earlier
    finished tries at that position (see the module docstring); a 63-bit integer."""
    if position < 0 or attempt < 0:
        raise ValueError(f"trial position and attempt must be >= 0, got {position}, {attempt}")
    entropy = [int(session_seed) % 2**64, int(position), int(attempt), 0x7269616C]  # "rial": this use
    return int(np.random.SeedSequence(entropy).generate_state(1, np.uint64)[0] >> np.uint64(1))


def trial_position(records: list[TrialRecord]) -> tuple[int, int]:
    """(position, attempt) of the next trial after ``records`` (in idx order): the counted trials so
    far, and the finished but uncounted tries since the last counted one (interrupted ones excluded)."""
    position = sum(1 for r in records if r.counts)
    attempt = 0
    for r in reversed(records):
        if r.counts:
            break
        if r.status is not TrialStatus.INTERRUPTED:
            attempt += 1
    return position, attempt


@dataclass(frozen=True)
class SessionConfig:
    """Everything that decides what a session proposes; stored with the session as plain data.

    ``execution`` is the execution stop rule's settings (``{"rule": ..., "budget": ..., ...}``), or None
    for a session that ends after learning.  ``stop.ei_threshold`` None runs MAB to ``stop.max_trials``.
    """

    space: ParamSpace = field(default_factory=ParamSpace.paper)
    algorithm: str = "mab+cem"
    protocol: str = "test"
    prior: ArmPrior | None = None
    stop: TrainingStopRule = field(default_factory=TrainingStopRule)
    cem: CEMConfig = field(default_factory=CEMConfig)
    cem_repeats: int = 3  # trials per CEM candidate in the refinement (paper: 3)
    baseline_repeats: int = 3  # trials per action of the CEM and BO baselines (paper: 3, or 1 "without")
    baseline_trials: int = 210  # paper: 210 trials for the CEM and BO baselines
    execution: Mapping | None = field(default_factory=lambda: {"rule": "zscore", "z": 1.0, "budget": 10})
    execution_episodes: int = 1
    model_trials: int = 3  # flings of the executed action after CEM that estimate its distribution
    noise_std0: float = 0.1
    noise_dof0: float = 3.0
    seed: int = 0

    def __post_init__(self) -> None:
        one_of("algorithm", self.algorithm, ALGORITHMS)
        one_of("protocol", self.protocol, PROTOCOLS)
        for name in _WHOLE_NUMBERS:
            _whole(name, getattr(self, name))
        if self.prior is not None and self.prior.n_arms != self.space.n_arms:
            raise ValueError(f"prior has {self.prior.n_arms} arms, the grid has {self.space.n_arms}")
        if self.protocol == "train" and (self.algorithm != "mab" or self.stop.ei_threshold is not None
                                         or self.execution is not None):
            raise ValueError("protocol 'train' (the paper's training run) is MAB only with the EI stop off "
                             f"and no execution; got algorithm {self.algorithm!r}, EI threshold "
                             f"{self.stop.ei_threshold!r}, execution {dict(self.execution or {}) or None}")
        if self.execution is not None:
            make_rule(self.execution, 0.5, 0.1)  # fail now, not at the end of training

    @classmethod
    def training(cls, *, n_trials: int = N_TRAIN, **kw) -> SessionConfig:
        """The paper's training run on a training garment: MAB for exactly ``n_trials`` trials."""
        return cls(algorithm="mab", protocol="train", stop=TrainingStopRule(ei_threshold=None,
                                                                              max_trials=n_trials),
                   execution=None, **kw)

    def to_dict(self) -> dict:
        return {
            "space": self.space.to_dict(),
            "algorithm": self.algorithm,
            "protocol": self.protocol,
            "prior": None if self.prior is None else self.prior.to_dict(),
            "stop": {"ei_threshold": self.stop.ei_threshold, "max_trials": self.stop.max_trials,
                     "min_trials": self.stop.min_trials},
            "cem": self.cem.to_dict(),
            "cem_repeats": self.cem_repeats,
            "baseline_repeats": self.baseline_repeats,
            "baseline_trials": self.baseline_trials,
            "execution": None if self.execution is None else dict(self.execution),
            "execution_episodes": self.execution_episodes,
            "model_trials": self.model_trials,
            "noise_std0": self.noise_std0,
            "noise_dof0": self.noise_dof0,
            "seed": self.seed,
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> SessionConfig:
        """Rebuild from ``to_dict()`` data, also as stored by earlier versions: settings they lacked take
        the defaults, and their one ``repeats`` (which set both) becomes ``cem_repeats`` and
        ``baseline_repeats``.  A setting this version does not know is refused (a newer FlingLab's)."""
        kw = dict(d)
        if "repeats" in kw:
            legacy = kw.pop("repeats")
            kw.setdefault("cem_repeats", legacy)
            kw.setdefault("baseline_repeats", legacy)
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(kw) - known)
        if unknown:
            raise ValueError(f"unknown session setting(s): {', '.join(unknown)} (written by a newer "
                             "FlingLab?)")
        if "space" in kw:
            kw["space"] = ParamSpace.from_dict(kw["space"])
        if kw.get("prior") is not None:
            kw["prior"] = ArmPrior.from_dict(kw["prior"])
        if "stop" in kw:
            kw["stop"] = TrainingStopRule(**kw["stop"])
        if "cem" in kw:
            kw["cem"] = CEMConfig.from_dict(kw["cem"])
        return cls(**kw)

    def describe(self) -> list[tuple[str, str]]:
        """Every setting as (label, value) lines, for Review and the CLI."""
        stop, cem = self.stop, self.cem
        prior = self.prior
        prior_text = "uninformed N(0.5, 1)" if prior is None or prior.kind == "uninformed" else (
            f"{prior.kind} (std: {prior.std_mode})")
        ex = self.execution
        lines = [
            ("protocol", self.protocol), ("algorithm", self.algorithm),
            ("space", f"{self.space.dims}-D, {self.space.n_arms} arms"),
            ("prior", prior_text),
            ("MAB cap", str(stop.max_trials)),
            ("EI stop", "off" if stop.ei_threshold is None else f"< {stop.ei_threshold * 100:g} %"),
        ]
        if self.algorithm == "mab+cem":
            lines += [("CEM", f"{cem.samples} samples, {cem.elites} elites, {cem.iterations} iteration(s), "
                              f"{self.cem_repeats} repeat(s) each"),
                      ("execution model", f"{self.model_trials} fling(s) of the final action")]
        if self.algorithm not in BANDIT_ALGORITHMS:
            repeats = 1 if self.algorithm == "random" else self.baseline_repeats
            lines += [("baseline", f"{self.baseline_trials} trials, {repeats} repeat(s) per action")]
            if self.algorithm == "cem":
                lines += [("CEM", f"{cem.samples} samples, {cem.elites} elites")]
        if self.algorithm in BANDIT_ALGORITHMS:
            if ex is None:
                lines.append(("execution", "none"))
            else:
                settings = ", ".join(f"{k} {v}" for k, v in ex.items() if k != "rule")
                lines.append(("execution", f"{ex.get('rule')} ({settings}), {self.execution_episodes} "
                                           "episode(s)"))
        lines.append(("seed", str(self.seed)))
        return lines


# -- the plan: which learner proposes, phase by phase --------------------------------------------
class SessionPlan:
    """The phase machine of one session; plain-data state (``to_state``/``from_state``)."""

    def __init__(self, config: SessionConfig) -> None:
        self.config = config
        space = config.space
        self.phase = Phase.MAB if config.algorithm in BANDIT_ALGORITHMS else Phase.BASELINE
        self.bandit = ThompsonBandit(space, config.prior, noise_std0=config.noise_std0,
                                     noise_dof0=config.noise_dof0)
        self.refiner: Repeated | None = None  # CEM inside the chosen cell (mab+cem)
        self.cem_arm: int | None = None
        self.cem_group: list[float] = []  # trials of the open CEM repeat group
        self.cem_within: tuple[float, int] = (0.0, 0)  # within-group sum of squares and its dof
        self.model_coverages: list[float] = []  # flings of the executed action after CEM
        self.baseline: Learner | None = self._new_baseline() if self.phase is Phase.BASELINE else None
        self.baseline_trials = 0
        self.exec_params: Params | None = None
        self.exec_arm: int | None = None
        self.exec_model: tuple[float, float] | None = None  # (mu, sigma) of one execution fling
        self.exec_coverages: list[list[float]] = []  # per episode
        self.evaluation: Evaluation | None = None
        self.finish_reason = ""
        self.phase_reason = ""

    def _new_baseline(self) -> Learner:
        from core.baselines import BayesOpt, RandomSearch

        space, cfg = self.config.space, self.config
        if cfg.algorithm == "random":
            return RandomSearch(space)  # a fresh action every trial: no repetition
        inner: Learner
        if cfg.algorithm == "bo":
            inner = BayesOpt(space)
        else:  # "cem" over the whole space, run for as many iterations as the trial budget allows
            iterations = max(1, cfg.baseline_trials // (cfg.cem.samples * cfg.baseline_repeats))
            inner = CEM.from_config(space, replace(cfg.cem, iterations=iterations))
        return Repeated(inner, cfg.baseline_repeats) if cfg.baseline_repeats > 1 else inner

    # -- proposing and observing ------------------------------------------------------------------
    def propose(self, rng: np.random.Generator) -> Proposal:
        if self.phase is Phase.MAB:
            return self.bandit.propose(rng)
        if self.phase is Phase.CEM:
            return self.refiner.propose(rng)
        if self.phase is Phase.BASELINE:
            return self.baseline.propose(rng)
        if self.phase in (Phase.MODEL, Phase.EXECUTION):
            return Proposal(dict(self.exec_params), self.exec_arm)
        if self.phase is Phase.EVALUATION:
            return self.evaluation.propose()
        raise RuntimeError(f"session is finished ({self.finish_reason}); nothing to propose")

    def observe(self, coverage: float, rng: np.random.Generator) -> None:
        if self.phase is Phase.MAB:
            self.bandit.observe(coverage)
            max_ei = float(self.bandit.expected_improvement().max())
            reason = self.config.stop.reason(self.bandit.n_trials, max_ei)
            if reason:
                self._after_mab(reason)
        elif self.phase is Phase.CEM:
            self.refiner.observe(coverage)
            self._note_cem_trial(coverage)
            if self.refiner.done:
                self._after_cem()
        elif self.phase is Phase.MODEL:
            self.model_coverages.append(coverage)
            if len(self.model_coverages) >= self.config.model_trials:
                self._start_execution(self.exec_params, self.exec_arm, self._cem_model(),
                                      f"execution model from {len(self.model_coverages)} fling(s)")
        elif self.phase is Phase.BASELINE:
            self.baseline.observe(coverage)
            self.baseline_trials += 1
            if self.baseline_trials >= self.config.baseline_trials or getattr(self.baseline, "done", False):
                self._finish(f"{self.config.algorithm} baseline used its {self.baseline_trials} trials")
        elif self.phase is Phase.EXECUTION:
            self._observe_execution(coverage, rng)
        elif self.phase is Phase.EVALUATION:
            self.evaluation.observe(coverage)
            if self.evaluation.done:
                self._set_phase(Phase.DONE, f"evaluation: {self.evaluation.summary().text()}")
        else:
            raise RuntimeError("session is finished; no trial to observe")

    def _after_mab(self, reason: str) -> None:
        arm = self.bandit.best_arm()
        if self.config.algorithm == "mab+cem":
            cell = self.bandit.arms[arm].bounds
            self.refiner = Repeated(CEM.from_config(self.config.space, self.config.cem, cell, arm=arm),
                                    self.config.cem_repeats)
            self.cem_arm = arm
            self._set_phase(Phase.CEM, f"MAB stopped: {reason}; refining arm {arm}")
        elif self.config.execution is None:
            self._finish(f"MAB stopped: {reason}; no execution"
                         + (" (training run)" if self.config.protocol == "train" else ""))
        else:
            mean, _ = self.bandit.posterior()
            model = (float(mean[arm]), float(self.bandit.predictive_std()[arm]))
            self._start_execution(self.bandit.arms[arm].centre, arm, model, f"MAB stopped: {reason}")

    def _after_cem(self) -> None:
        done = f"CEM finished {self.config.cem.iterations} iteration(s)"
        if self.config.execution is None:
            self._finish(f"{done}; no execution")
            return
        self.exec_params = self.config.space.validate(self.refiner.best())
        self.exec_arm = self.cem_arm
        self.model_coverages = []
        self._set_phase(Phase.MODEL, f"{done}; {self.config.model_trials} fling(s) of the final action "
                                     "estimate its coverage distribution")

    def _note_cem_trial(self, coverage: float) -> None:
        self.cem_group.append(coverage)
        if len(self.cem_group) == self.config.cem_repeats:
            group = np.asarray(self.cem_group)
            ss, dof = self.cem_within
            self.cem_within = (ss + float(np.sum((group - group.mean()) ** 2)), dof + group.size - 1)
            self.cem_group = []

    def _cem_model(self) -> tuple[float, float]:
        """Unbiased (mu, predictive sigma) of the executed action's coverage (module docstring)."""
        flings = np.asarray(self.model_coverages)
        ss, dof = self.cem_within
        ss += float(np.sum((flings - flings.mean()) ** 2))
        dof += flings.size - 1
        noise_var = ss / dof if dof > 0 else self.bandit.effective_noise_var()
        sigma = math.sqrt(noise_var * (1.0 + 1.0 / flings.size))
        return float(flings.mean()), max(sigma, 1e-3)

    def _start_execution(self, params: Params, arm: int | None, model: tuple[float, float],
                         reason: str) -> None:
        self.exec_params = self.config.space.validate(params)
        self.exec_arm = arm
        self.exec_model = model
        self.exec_coverages = [[]]
        self._set_phase(Phase.EXECUTION, reason)

    def _observe_execution(self, coverage: float, rng: np.random.Generator) -> None:
        episode = self.exec_coverages[-1]
        episode.append(coverage)
        stop, why = self.execution_rule().should_stop(episode, rng)
        if not stop:
            return
        if len(self.exec_coverages) >= self.config.execution_episodes:
            self._finish(f"execution: {why}")
        else:
            self.exec_coverages.append([])

    def execution_rule(self) -> StopRule:
        mu, sigma = self.exec_model
        return make_rule(self.config.execution, mu, sigma)

    def describe_execution_rule(self) -> str:
        if self.config.execution is None:
            return "none"
        settings = ", ".join(f"{k}={v}" for k, v in self.config.execution.items() if k != "rule")
        text = f"{self.config.execution.get('rule', 'zscore')} ({settings})"
        if self.exec_model is not None:
            rule = self.execution_rule()
            cut = getattr(rule, "threshold", None)
            text += f"; mu={rule.mu:.3f} sigma={rule.sigma:.3f}"
            if cut is not None:
                text += f" cut-off={cut:.3f}"
        return text

    def _set_phase(self, phase: Phase, reason: str) -> None:
        self.phase = phase
        self.phase_reason = reason

    def _finish(self, reason: str) -> None:
        self.finish_reason = reason
        self._set_phase(Phase.DONE, reason)

    # -- evaluation (Table 1) ---------------------------------------------------------------------
    def evaluation_actions(self) -> dict[str, tuple[Params, int | None]]:
        """The actions a finished session can evaluate: ``mab-best`` (the arm MAB identified, when a
        bandit ran) and ``final`` (the executed action, CEM's final mean, or a baseline's best)."""
        if self.phase not in (Phase.DONE, Phase.EVALUATION):
            raise ValueError("the session has not finished learning; evaluate it once it has")
        out: dict[str, tuple[Params, int | None]] = {}
        if self.config.algorithm in BANDIT_ALGORITHMS and self.bandit.n_trials:
            arm = self.cem_arm if self.cem_arm is not None else self.bandit.best_arm()
            out["mab-best"] = (self.bandit.arms[arm].centre, arm)
        if self.exec_params is not None:
            out["final"] = (dict(self.exec_params), self.exec_arm)
        elif self.refiner is not None:
            out["final"] = (self.config.space.validate(self.refiner.best()), self.cem_arm)
        elif self.baseline is not None:
            out["final"] = (self.config.space.validate(self.baseline.best()), None)
        elif "mab-best" in out:
            out["final"] = out["mab-best"]
        return out

    def start_evaluation(self, actions: tuple[str, ...], n: int) -> None:
        """Evaluate ``actions`` (of ``EVALUATION_ACTIONS``) ``n`` times each; flings already made of an
        action count towards its ``n`` (so a second request goes on, or extends, the first)."""
        if not actions or any(a not in EVALUATION_ACTIONS for a in actions):
            raise ValueError(f"evaluation actions must be among {', '.join(EVALUATION_ACTIONS)}, got "
                             f"{actions!r}")
        available = self.evaluation_actions()
        missing = [a for a in actions if a not in available]
        if missing:
            raise ValueError(f"this {self.config.algorithm} session has no {' or '.join(missing)} action")
        if len(actions) > 1 and available[actions[0]][0] == available[actions[1]][0]:
            raise ValueError(f"mab-best and final are the same action in this {self.config.algorithm} "
                             "session; evaluate one of them (--action final)")
        evaluation = self.evaluation or Evaluation({a: p for a, (p, _) in available.items()},
                                                   {a: arm for a, (_, arm) in available.items()})
        evaluation.request(actions, n)
        self.evaluation = evaluation
        if not evaluation.done:
            self._set_phase(Phase.EVALUATION, f"evaluating {', '.join(actions)}, {n} fling(s) each")

    # -- plain data -------------------------------------------------------------------------------
    def to_state(self) -> dict:
        return {
            "phase": self.phase.value,
            "bandit": self.bandit.to_state(),
            "refiner": None if self.refiner is None else self.refiner.to_state(),
            "cem_arm": self.cem_arm,
            "cem_group": list(self.cem_group),
            "cem_within": list(self.cem_within),
            "model_coverages": list(self.model_coverages),
            "baseline": None if self.baseline is None else self.baseline.to_state(),
            "baseline_trials": self.baseline_trials,
            "exec_params": self.exec_params,
            "exec_arm": self.exec_arm,
            "exec_model": None if self.exec_model is None else list(self.exec_model),
            "exec_coverages": [list(e) for e in self.exec_coverages],
            "evaluation": None if self.evaluation is None else self.evaluation.to_state(),
            "finish_reason": self.finish_reason,
            "phase_reason": self.phase_reason,
        }

    @classmethod
    def from_state(cls, config: SessionConfig, state: Mapping) -> SessionPlan:
        """Rebuild from ``to_state()`` data; snapshots of earlier versions lack the CEM group, model and
        evaluation entries (and carry the old elite list, which nothing reads any more)."""
        plan = cls(config)
        space = config.space
        plan.phase = Phase(state["phase"])
        plan.bandit = ThompsonBandit.from_state(state["bandit"], space)
        plan.refiner = None if state["refiner"] is None else Repeated.from_state(state["refiner"], space)
        plan.cem_arm = state["cem_arm"]
        if "cem_group" in state:
            plan.cem_group = [float(c) for c in state["cem_group"]]
            ss, dof = state["cem_within"]
            plan.cem_within = (float(ss), int(dof))
        else:  # an earlier version's snapshot: its trials of the current CEM iteration, in order
            for coverage in state.get("cem_coverages", ()):
                plan._note_cem_trial(float(coverage))
        plan.model_coverages = [float(c) for c in state.get("model_coverages", ())]
        plan.baseline = None if state["baseline"] is None else restore_learner(state["baseline"], space)
        plan.baseline_trials = int(state["baseline_trials"])
        plan.exec_params = state["exec_params"]
        plan.exec_arm = state["exec_arm"]
        plan.exec_model = None if state["exec_model"] is None else tuple(state["exec_model"])
        plan.exec_coverages = [[float(c) for c in e] for e in state["exec_coverages"]]
        evaluation = state.get("evaluation")
        plan.evaluation = None if evaluation is None else Evaluation.from_state(evaluation)
        plan.finish_reason = state["finish_reason"]
        plan.phase_reason = state["phase_reason"]
        return plan

    # -- for the view -----------------------------------------------------------------------------
    def trial_cap(self) -> int:
        cfg = self.config
        if self.phase is Phase.MAB:
            return cfg.stop.max_trials
        if self.phase is Phase.CEM:
            return cfg.cem.iterations * cfg.cem.samples * cfg.cem_repeats
        if self.phase is Phase.MODEL:
            return cfg.model_trials
        if self.phase is Phase.BASELINE:
            return cfg.baseline_trials
        if self.phase is Phase.EXECUTION:
            return int(cfg.execution.get("budget", 10))
        if self.phase is Phase.EVALUATION:
            return self.evaluation.planned
        return 0

    def trials_in_phase(self) -> int:
        if self.phase is Phase.MAB:
            return self.bandit.n_trials
        if self.phase is Phase.CEM:
            return self.refiner.n_trials
        if self.phase is Phase.MODEL:
            return len(self.model_coverages)
        if self.phase is Phase.BASELINE:
            return self.baseline_trials
        if self.phase is Phase.EXECUTION:
            return len(self.exec_coverages[-1])
        if self.phase is Phase.EVALUATION:
            return self.evaluation.flung
        return 0


# -- what the console sees -----------------------------------------------------------------------
@dataclass(frozen=True)
class RunnerView:
    phase: Phase
    phase_reason: str
    n_trials: int  # every trial recorded, failed and invalid ones included
    n_counted: int  # trials fed to the learner
    trials_in_phase: int
    trial_cap: int  # of the current phase
    last_coverage: float | None
    history: tuple[float, ...]  # coverages of the counted trials, in order
    arm_labels: tuple[str, ...]
    arm_mean: tuple[float, ...]
    arm_std: tuple[float, ...]
    arm_ei: tuple[float, ...]
    arm_pulls: tuple[int, ...]
    ei_threshold: float | None  # None: the EI stop is off
    best_arm: int
    cem_arm: int | None
    cem_iteration: int
    cem_iterations: int
    cem_mean: Params | None
    exec_params: Params | None
    exec_model: tuple[float, float] | None
    exec_rule: str
    exec_coverages: tuple[tuple[float, ...], ...]
    best_params: Params
    paused_reason: str
    finished: bool
    finish_reason: str
    protocol: str = "test"
    evaluation: EvaluationSummary | None = None
    settings: tuple[tuple[str, str], ...] = ()  # SessionConfig.describe()


@dataclass(frozen=True)
class TrialStarted:
    record: TrialRecord


@dataclass(frozen=True)
class TrialFinished:
    record: TrialRecord
    view: RunnerView


@dataclass(frozen=True)
class PhaseChanged:
    phase: Phase
    reason: str


@dataclass(frozen=True)
class SessionPaused:
    reason: str
    failure: FailureCode | None = None


@dataclass(frozen=True)
class SessionFinished:
    view: RunnerView


RunnerEvent = TrialStarted | TrialFinished | PhaseChanged | SessionPaused | SessionFinished


class SessionRunner:
    """Runs trials of one session; thread-safe controls (pause, abort) act between trials or, for
    abort, also stop the arm mid-motion.  ``step`` and the amend methods must not run concurrently."""

    def __init__(self, config: SessionConfig, executor: FlingExecutor, sensor: CoverageSensor, log: TrialLog,
                 on_event: Callable[[RunnerEvent], None] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.config = config
        self.executor = executor
        self.sensor = sensor
        self.log = log
        self._emit = on_event or (lambda event: None)
        self._clock = clock
        self._paused = threading.Event()
        self._aborted = threading.Event()
        self._busy = threading.Lock()
        self.paused_reason = ""
        snapshot = log.latest_snapshot()
        if snapshot is None:
            self.plan = SessionPlan(config)
            self.rng = np.random.default_rng(config.seed)
            log.commit_initial(self._snapshot())
        else:
            self._restore(snapshot)
            interrupted = log.mark_interrupted()
            if interrupted:
                self._pause(f"trial(s) {', '.join(map(str, interrupted))} were interrupted; the next trial "
                            "redoes the same action", FailureCode.INTERRUPTED)
        self.records: list[TrialRecord] = log.records()
        self._next_idx = max((r.idx for r in self.records), default=-1) + 1

    # -- state ----------------------------------------------------------------------------------
    def _snapshot(self) -> dict:
        return {"plan": self.plan.to_state(), "rng": self.rng.bit_generator.state}

    def _restore(self, snapshot: Mapping) -> None:
        self.plan = SessionPlan.from_state(self.config, snapshot["plan"])
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = snapshot["rng"]

    @property
    def finished(self) -> bool:
        return self.plan.phase is Phase.DONE

    @property
    def paused(self) -> bool:
        return self._paused.is_set()

    # -- controls (any thread) --------------------------------------------------------------------
    def pause(self, reason: str = "paused by the operator") -> None:
        self._pause(reason, None)

    def unpause(self) -> None:
        self.paused_reason = ""
        self._aborted.clear()
        self._paused.clear()

    def abort(self) -> None:
        """Stop now: halt the arm mid-motion and run no further trial until ``unpause``."""
        self._aborted.set()
        self._pause("aborted by the operator", FailureCode.STOPPED)
        self.executor.request_stop()

    def _pause(self, reason: str, failure: FailureCode | None) -> None:
        self.paused_reason = reason
        self._paused.set()
        self._emit(SessionPaused(reason, failure))

    # -- running ----------------------------------------------------------------------------------
    def run(self, max_trials: int | None = None) -> RunnerView:
        """Run trials until finished, paused, aborted, or ``max_trials`` trials ran in this call."""
        done = 0
        while max_trials is None or done < max_trials:
            if self.step() is None:
                break
            done += 1
        return self.view()

    def step(self) -> TrialRecord | None:
        """Run one trial; None (and nothing done) when the session is finished or paused."""
        if self.finished or self.paused:
            return None
        with self._busy:
            before = self._snapshot()
            phase = self.plan.phase
            proposal = self.plan.propose(self.rng)
            params = self.config.space.validate(proposal.params)
            record = TrialRecord(self._next_idx, phase, params, proposal.arm, started_at=self._clock())
            self._next_idx += 1
            self.log.begin(record)
            self._emit(TrialStarted(record))
            if isinstance(self.executor, SeededExecutor):
                self.executor.begin_trial(trial_seed(self.config.seed, *trial_position(self.records)))
            outcome = self.executor.execute(params)
            record.durations_s = dict(outcome.durations_s)
            reading = None
            failure, message = outcome.failure, outcome.message
            if failure is None:
                try:
                    reading = self.sensor.measure()
                except CameraError as exc:
                    failure, message = FailureCode.CAMERA_FAILED, str(exc)
                except ValueError as exc:  # e.g. a calibration that masks the whole table
                    failure, message = FailureCode.CAMERA_FAILED, f"coverage could not be measured: {exc}"
            if failure is None and self._aborted.is_set():
                failure, message = FailureCode.STOPPED, "stopped by the operator"
            record.finished_at = self._clock()
            if failure is not None:
                record.status, record.failure, record.message = TrialStatus.FAILED, failure, message
                self._restore(before)  # the next trial redoes this action
                self.log.commit(record, before)
                self.records.append(record)
                self._emit(TrialFinished(record, self.view()))
                if not self.paused:
                    self._pause(f"trial {record.idx} failed: {failure.value}: {message}", failure)
                return record
            record.status = TrialStatus.DONE
            record.coverage = float(reading.coverage)
            record.warnings = tuple(reading.warnings)
            self.plan.observe(record.coverage, self.rng)
            images = {k: v for k, v in (("frame", reading.frame), ("mask", reading.mask)) if v is not None}
            self.log.commit(record, self._snapshot(), images or None)
            self.records.append(record)
            view = self.view()
            self._emit(TrialFinished(record, view))
            if self.plan.phase is not phase:
                self._emit(PhaseChanged(self.plan.phase, self.plan.phase_reason))
                if self.finished:
                    self._emit(SessionFinished(view))
            return record

    # -- amending the last trial ------------------------------------------------------------------
    def mark_last_invalid(self, reason: str) -> TrialRecord:
        """The operator says the last trial does not count: restore the learner to before it."""
        with self._busy:
            last = self._last_record()
            if last.counts:
                self._restore(self._snapshot_before(last.idx))
            last.invalid, last.invalid_reason = True, reason or "marked invalid by the operator"
            self.log.commit(last, self._snapshot())
            return last

    def correct_last(self, coverage: float, note: str) -> TrialRecord:
        """Replace the last trial's coverage (e.g. the mask missed a fold) and feed the learner that."""
        if not np.isfinite(coverage) or coverage < 0:
            raise ValueError(f"corrected coverage must be a finite number >= 0, got {coverage}")
        with self._busy:
            last = self._last_record()
            if not last.counts:
                raise ValueError(f"trial {last.idx} did not count ({last.status.value}"
                                 f"{', invalid' if last.invalid else ''}); there is no coverage to correct")
            self._restore(self._snapshot_before(last.idx))
            again = self.plan.propose(self.rng)
            if self.config.space.validate(again.params) != last.params:
                raise RuntimeError(f"replaying trial {last.idx} proposed other parameters; log and learner "
                                   "disagree")
            last.coverage, last.note = float(coverage), note
            self.plan.observe(last.coverage, self.rng)
            self.log.commit(last, self._snapshot())
            return last

    def start_evaluation(self, actions: tuple[str, ...], n: int) -> None:
        """Evaluation trials on a finished session (``SessionPlan.start_evaluation``).  The request is
        made durable at once, in the snapshot of the last trial (as an amendment is), so a session that
        dies before its first evaluation trial resumes into the evaluation."""
        with self._busy:
            if not self.records:
                raise ValueError("the session has no trial yet; nothing to evaluate")
            self.plan.start_evaluation(tuple(actions), n)
            self.log.commit(self.records[-1], self._snapshot())
        if not self.finished:
            self._emit(PhaseChanged(self.plan.phase, self.plan.phase_reason))

    def _last_record(self) -> TrialRecord:
        if not self.records:
            raise ValueError("no trial yet")
        return self.records[-1]

    def _snapshot_before(self, idx: int) -> dict:
        snapshot = self.log.latest_snapshot(before_idx=idx)
        if snapshot is None:
            raise RuntimeError(f"the log holds no learner snapshot from before trial {idx}")
        return snapshot

    # -- view -------------------------------------------------------------------------------------
    def view(self) -> RunnerView:
        plan, cfg = self.plan, self.config
        mean, std = plan.bandit.posterior()
        refiner = plan.refiner
        cem = refiner.inner if refiner is not None else None
        counted = [r.coverage for r in self.records if r.counts]
        return RunnerView(
            phase=plan.phase, phase_reason=plan.phase_reason,
            n_trials=len(self.records), n_counted=len(counted),
            trials_in_phase=plan.trials_in_phase(), trial_cap=plan.trial_cap(),
            last_coverage=self.records[-1].coverage if self.records else None,
            history=tuple(counted),
            arm_labels=tuple(a.label(cfg.space) for a in plan.bandit.arms),
            arm_mean=tuple(mean.tolist()), arm_std=tuple(std.tolist()),
            arm_ei=tuple(plan.bandit.expected_improvement().tolist()),
            arm_pulls=tuple(int(n) for n in plan.bandit.n),
            ei_threshold=cfg.stop.ei_threshold, best_arm=plan.bandit.best_arm(),
            cem_arm=plan.cem_arm,
            cem_iteration=cem.iteration if cem is not None else 0,
            cem_iterations=cfg.cem.iterations,
            cem_mean=cem.best() if cem is not None else None,
            exec_params=plan.exec_params, exec_model=plan.exec_model,
            exec_rule=plan.describe_execution_rule(),
            exec_coverages=tuple(tuple(e) for e in plan.exec_coverages),
            best_params=self.best_params(),
            paused_reason=self.paused_reason if self.paused else "",
            finished=self.finished, finish_reason=plan.finish_reason, protocol=cfg.protocol,
            evaluation=None if plan.evaluation is None else plan.evaluation.summary(),
            settings=tuple(cfg.describe()),
        )

    def best_params(self) -> Params:
        plan = self.plan
        if plan.exec_params is not None:
            return dict(plan.exec_params)
        if plan.phase is Phase.CEM:
            return plan.refiner.best()
        if plan.phase is Phase.BASELINE:
            return plan.baseline.best()
        return plan.bandit.best()
