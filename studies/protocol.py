"""The paper's protocols as session configurations, on today's ``core.runner`` API.

The runner's own learning protocol (training runs, evaluation runs) is being built beside this one.
Until it lands, the protocols are expressed with what ``SessionConfig`` offers, each in one function named for
the protocol, so that switching a study over is a change here only:

- :func:`training_config` — paper, "Training and Testing Across Different Garments": MAB with 16
  actions for exactly N_train trials, no CEM.  Today: ``algorithm="mab"`` with ``min_trials =
  max_trials = N`` (the EI stop cannot fire before the cap), and the run ends when learning ends
  (``RunSpec.end="learning"``: the study closes the session as finished before the execution phase).
- :func:`evaluation_configs` — Table 1: the MAB-best action and the MAB+CEM action each executed N
  times.  Today an evaluation is the session's execution phase with a rule that cannot stop before
  its budget (:func:`fixed_executions`), so the MAB-best column comes from a ``mab`` session and the
  +CEM column from a ``mab+cem`` session with the same seed and prior.  The twin is deterministic for
  a seed, so both sessions' MAB phases are the same trials (the analysis checks it, trial by trial);
  the price is running that MAB phase twice.
- :func:`method_config` — Figs. 4 and 5: MAB+CEM (fixed-length MAB, then CEM), CEM and BO with or
  without 3 repeats, random; one trial budget.

The random baseline runs with ``repeats=1`` (the paper samples a fresh random action every trial).
"""

from __future__ import annotations

from dataclasses import replace

from core.bandit import ArmPrior, TrainingStopRule
from core.cem import CEMConfig
from core.params import ParamSpace
from core.runner import SessionConfig

EI_THRESHOLD = 0.015  # paper: EI < 1.5 %
PAPER_REPEATS = 3
# z large enough that no coverage reaches mu + z sigma: the rule stops at its budget, nothing earlier.
_NEVER_Z = 1e6

# Fig. 4's methods, in the paper's legend order: name -> (algorithm, repeats)
METHODS: dict[str, tuple[str, int]] = {
    "MAB+CEM": ("mab+cem", PAPER_REPEATS),
    "CEM (3 repeats)": ("cem", PAPER_REPEATS),
    "CEM (no repeat)": ("cem", 1),
    "BO (3 repeats)": ("bo", PAPER_REPEATS),
    "BO (no repeat)": ("bo", 1),
    "Random": ("random", 1),
}


def fixed_executions(n: int) -> dict:
    """An execution rule that flings exactly ``n`` times (an evaluation of the executed action)."""
    return {"rule": "zscore", "z": _NEVER_Z, "budget": int(n)}


def fixed_mab(space: ParamSpace, n_trials: int, seed: int, prior: ArmPrior | None = None) -> SessionConfig:
    """MAB for exactly ``n_trials`` trials (EI stop off); end the run with ``end="learning"``."""
    return SessionConfig(space=space, algorithm="mab", prior=prior, seed=int(seed),
                         stop=TrainingStopRule(EI_THRESHOLD, max_trials=n_trials, min_trials=n_trials))


def training_config(space: ParamSpace, n_trials: int, seed: int) -> SessionConfig:
    """A training garment's run (paper: MAB, N_train = 50 trials, no CEM)."""
    return fixed_mab(space, n_trials, seed)


def method_config(method: str, space: ParamSpace, budget: int, mab_trials: int, cem: CEMConfig,
                  seed: int) -> SessionConfig:
    """One of :data:`METHODS` with ``budget`` trials; MAB+CEM: ``mab_trials`` MAB trials (EI stop off)
    then ``cem`` (paper: 50 + 10 x 5 x 3 = 200 of 210).  The CEM baseline samples as ``cem`` does, for
    as many iterations as the budget holds."""
    algorithm, repeats = METHODS[method]
    if algorithm == "mab+cem":
        return replace(fixed_mab(space, mab_trials, seed), algorithm="mab+cem", cem_repeats=repeats, cem=cem)
    return SessionConfig(space=space, algorithm=algorithm, baseline_repeats=repeats, baseline_trials=budget,
                         cem=cem, seed=int(seed))


def evaluation_configs(space: ParamSpace, prior: ArmPrior | None, mab_cap: int, cem: CEMConfig,
                       cem_repeats: int, evaluations: int, seed: int) -> dict[str, SessionConfig]:
    """Table 1's two evaluated actions for one test garment, prior and seed: ``"MAB"`` (the MAB-best
    arm's centre) and ``"+CEM"`` (the CEM-refined action), each flung ``evaluations`` times after MAB
    with the EI stop at 1.5 % (cap ``mab_cap``)."""
    base = SessionConfig(space=space, algorithm="mab", prior=prior, seed=int(seed),
                         stop=TrainingStopRule(EI_THRESHOLD, max_trials=mab_cap),
                         execution=fixed_executions(evaluations))
    # One model fling: these executions never stop early, so the execution model only has to exist.
    return {"MAB": base, "+CEM": replace(base, algorithm="mab+cem", cem=cem, cem_repeats=cem_repeats,
                                         model_trials=1)}


def stopping_config(space: ParamSpace, mab_trials: int, executions: int, seed: int) -> SessionConfig:
    """Fig. 7's data: MAB for ``mab_trials`` trials, then the best arm flung ``executions`` times (the
    rules are applied afterwards, to bootstrap resamples of those flings)."""
    return replace(fixed_mab(space, mab_trials, seed), execution=fixed_executions(executions))
