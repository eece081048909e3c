"""``flinglab bench core``: speed of the learning core, as medians and tails over repeated calls.

Figures (microseconds, from :func:`core.timing.time_calls`):

- ``thompson_propose_update``: one Thompson propose + observe with the paper's 16 arms (target < 100 us),
  next to ``baseline_normal_argmax``: the bare ``rng.normal`` + ``argmax`` over 16 arms it cannot beat.
- ``ei_all_arms``: the analytic EI of every arm against the best posterior mean.
- ``bo_propose_200``: one BO proposal with 200 observations (target < 200 ms), hyperparameters warm from
  the fit at 199 observations, as in a session; ``bo_propose_200_cold`` fits them from the defaults.
  Each includes rebuilding the learner from its state (well under a millisecond).  The GP's linear
  algebra runs on OpenBLAS: on a loaded two-core machine, ``OPENBLAS_NUM_THREADS=1`` is several times
  faster than the default thread pool, so the setting is reported with the figures.
- ``cem_iteration``: one CEM iteration in a cell: 5 proposals, 5 observations and the update.

Synthetic coverages (a smooth function plus noise) feed the learners; nothing here touches a garment.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from core.bandit import ThompsonBandit
from core.baselines import BayesOpt
from core.cem import CEM
from core.params import ParamSpace
from core.timing import time_calls

TARGETS_US = {"thompson_propose_update": 100.0, "bo_propose_200": 200_000.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random inputs")


def _synthetic(space: ParamSpace, rng: np.random.Generator):
    centre = np.linspace(0.3, 0.7, space.dims)

    def coverage(params) -> float:
        u = space.to_unit(params)
        return float(0.8 - 0.5 * np.sum((u - centre) ** 2) + 0.05 * rng.normal())
    return coverage


def run(args: argparse.Namespace) -> dict:
    scale = 0.1 if getattr(args, "quick", False) else 1.0
    reps = {"fast": max(int(5000 * scale), 50), "cem": max(int(2000 * scale), 20),
            "bo": max(int(20 * scale), 3), "bo_cold": max(int(5 * scale), 2)}
    rng = np.random.default_rng(getattr(args, "seed", 0))
    space = ParamSpace.paper()
    coverage = _synthetic(space, rng)
    figures: dict = {}

    bandit = ThompsonBandit(space)
    for _ in range(32):  # a bandit mid-session
        bandit.observe(coverage(bandit.propose(rng).params))

    def thompson_step() -> None:
        bandit.propose(rng)
        bandit.observe(0.6)

    mean, std = bandit.posterior()
    figures["baseline_normal_argmax"] = time_calls(lambda: np.argmax(rng.normal(mean, std)),
                                                   repeat=reps["fast"])
    figures["thompson_propose_update"] = time_calls(thompson_step, repeat=reps["fast"])
    figures["ei_all_arms"] = time_calls(bandit.expected_improvement, repeat=reps["fast"])

    # 200 observations at random actions; hyperparameters fitted to convergence on the first 199, as a
    # session's warm starts would have them (generous evaluation budget only for this set-up fit).
    xs = [space.to_vector(space.from_unit(rng.random(space.dims))) for _ in range(200)]
    ys = [coverage(space.from_vector(x)) for x in xs]
    setup = BayesOpt.from_state({**BayesOpt(space, max_fun_evals=500).to_state(),
                                 "xs": [x.tolist() for x in xs[:199]], "ys": ys[:199]}, space)
    setup._fit()
    warm = {**BayesOpt(space).to_state(), "xs": [x.tolist() for x in xs], "ys": ys,
            "theta": setup.to_state()["theta"], "theta_n": 199}
    cold = {**warm, "theta": None, "theta_n": 0}
    figures["bo_propose_200"] = time_calls(lambda: BayesOpt.from_state(warm, space).propose(rng),
                                           repeat=reps["bo"], warmup=1)
    figures["bo_propose_200_cold"] = time_calls(lambda: BayesOpt.from_state(cold, space).propose(rng),
                                                repeat=reps["bo_cold"], warmup=1)

    cem = CEM(space, space.arms()[5].bounds, iterations=10**9)

    def cem_iteration() -> None:
        for _ in range(cem.config.samples):
            cem.propose(rng)
            cem.observe(0.5 + 0.1 * rng.random())
    figures["cem_iteration"] = time_calls(cem_iteration, repeat=reps["cem"])

    figures["ratio_thompson_to_baseline"] = (figures["thompson_propose_update"]["median_us"]
                                             / figures["baseline_normal_argmax"]["median_us"])
    figures["targets_us"] = dict(TARGETS_US)
    figures["meets_target"] = {k: figures[k]["median_us"] < v for k, v in TARGETS_US.items()}
    figures["machine"] = {"cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0],
                          "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "unset")}
    return figures
