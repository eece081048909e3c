"""The paper's protocols as session configurations (``core.runner.SessionConfig``), one function per
protocol, each a session as the console or ``flinglab run`` would run it:

- :func:`training_config` — "Training and Testing Across Different Garments": a training garment's
  run, ``SessionConfig.training`` (MAB only, exactly N_train trials, EI stop off, no CEM, no execution).
- :func:`table1_config` and :data:`TABLE1_EVALUATION` — Table 1: a test garment's one session, MAB to
  EI < 1.5 % (or the cap), then CEM in the chosen cell and no execution; the run then evaluates the
  MAB-best and the final (MAB+CEM) actions N times each through ``SessionRunner.start_evaluation``
  (``core.evaluation``: interleaved flings, Welch's t-test), as ``flinglab evaluate`` does.
- :func:`method_config` — Figs. 4 and 5: MAB+CEM (fixed-length MAB, then CEM), CEM and BO with or
  without 3 repeats, random; one trial budget.
- :func:`fixed_mab` — MAB for a fixed number of trials (Table 2's grasp points).
- :func:`mab_to_ei` with :data:`STOPPING_EVALUATION` — Fig. 7's data: a test garment's MAB to EI <
  1.5 % finds a_best ("the best action identified by the online learning procedure"), which is then
  flung N times in evaluation trials.  The EI stop matters: a fixed short MAB leaves arms unpulled, and
  an unpulled arm keeps its prior mean N(0.5, 1), above every pulled arm of a garment that covers less
  than half the table, so "a_best" would be an arm never tried, with sigma ~ 1.

No run executes (the runner's execution phase): the studies measure learning and evaluate actions.
The random baseline runs with ``baseline_repeats=1`` whatever is asked (the paper samples a fresh
random action every trial; ``core.runner`` never repeats it).
"""

from __future__ import annotations

from dataclasses import replace

from core.bandit import ArmPrior, TrainingStopRule
from core.cem import CEMConfig
from core.params import ParamSpace
from core.runner import SessionConfig
from core.vocabulary import EVALUATION_ACTIONS

EI_THRESHOLD = 0.015  # paper: EI < 1.5 %
PAPER_REPEATS = 3
TABLE1_EVALUATION = EVALUATION_ACTIONS  # ("mab-best", "final"): Table 1's MAB and +CEM columns
STOPPING_EVALUATION = ("mab-best",)  # Fig. 7: the executions of a_best

# Fig. 4's methods, in the paper's legend order: name -> (algorithm, repeats)
METHODS: dict[str, tuple[str, int]] = {
    "MAB+CEM": ("mab+cem", PAPER_REPEATS),
    "CEM (3 repeats)": ("cem", PAPER_REPEATS),
    "CEM (no repeat)": ("cem", 1),
    "BO (3 repeats)": ("bo", PAPER_REPEATS),
    "BO (no repeat)": ("bo", 1),
    "Random": ("random", 1),
}


def fixed_mab(space: ParamSpace, n_trials: int, seed: int) -> SessionConfig:
    """MAB for exactly ``n_trials`` trials (EI stop off), no execution: a test-protocol session (a
    training run is :func:`training_config`, which feeds the prior library)."""
    return SessionConfig(space=space, algorithm="mab", seed=int(seed), execution=None,
                         stop=TrainingStopRule(ei_threshold=None, max_trials=n_trials))


def training_config(space: ParamSpace, n_trials: int, seed: int) -> SessionConfig:
    """A training garment's run (paper: MAB, N_train = 50 trials, no CEM)."""
    return SessionConfig.training(n_trials=n_trials, space=space, seed=int(seed))


def mab_to_ei(space: ParamSpace, mab_cap: int, seed: int, prior: ArmPrior | None = None) -> SessionConfig:
    """A test garment's MAB with the EI stop at 1.5 % (cap ``mab_cap``), no execution."""
    return SessionConfig(space=space, algorithm="mab", prior=prior, seed=int(seed), execution=None,
                         stop=TrainingStopRule(EI_THRESHOLD, max_trials=mab_cap))


def table1_config(space: ParamSpace, prior: ArmPrior | None, mab_cap: int, cem: CEMConfig, cem_repeats: int,
                  seed: int) -> SessionConfig:
    """A test garment's session for Table 1: :func:`mab_to_ei`, then ``cem`` with ``cem_repeats`` trials
    per candidate in the chosen cell; evaluate it with :data:`TABLE1_EVALUATION`."""
    return replace(mab_to_ei(space, mab_cap, seed, prior), algorithm="mab+cem", cem=cem,
                   cem_repeats=cem_repeats)


def method_config(method: str, space: ParamSpace, budget: int, mab_trials: int, cem: CEMConfig,
                  seed: int) -> SessionConfig:
    """One of :data:`METHODS` with ``budget`` trials; MAB+CEM: ``mab_trials`` MAB trials (EI stop off)
    then ``cem`` (paper: 50 + 10 x 5 x 3 = 200 of 210).  The CEM baseline samples as ``cem`` does, for
    as many iterations as the budget holds."""
    algorithm, repeats = METHODS[method]
    if algorithm == "mab+cem":
        return replace(fixed_mab(space, mab_trials, seed), algorithm="mab+cem", cem_repeats=repeats, cem=cem)
    return SessionConfig(space=space, algorithm=algorithm, baseline_repeats=repeats, baseline_trials=budget,
                         cem=cem, seed=int(seed), execution=None)
