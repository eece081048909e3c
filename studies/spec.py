"""What one run of a study is (:class:`RunSpec`, plain data) and how big a study is (:class:`Preset`).

A run is one ordinary learning session on the twin: a garment, a grasp point, a session configuration
(``core.runner.SessionConfig`` as plain data; its ``seed`` seeds the learner *and* the twin's world) and
the evaluation it ends with, if any (``core.runner.SessionRunner.start_evaluation``: the paper's Table 1
flings of the MAB-best and final actions, as ``flinglab evaluate`` runs them).  Everything a run
produces follows from its spec, so a spec is also the run's identity: a study restarted in the same
store skips the runs whose spec it finds there, and refuses a run key whose stored spec differs
(another preset or seed count in the same folder).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

from core.vocabulary import BANDIT_ALGORITHMS, CATEGORIES, EVALUATION_ACTIONS

STUDY_NAMES = ("methods", "params", "grasp", "priors", "stopping")  # the order of `study all`


@dataclass(frozen=True)
class RunSpec:
    study: str
    key: str  # unique within the study, e.g. "mab+cem/seed-0"
    garment: str  # a twin garment (robot.sim.garments)
    config: dict  # core.runner.SessionConfig.to_dict()
    grasp: str | None = None  # None: the garment's default (paper)
    # Once the session has finished: evaluation flings of these actions (core.vocabulary.
    # EVALUATION_ACTIONS), ``evaluations`` of each, interleaved (core.evaluation).
    evaluate: tuple[str, ...] = ()
    evaluations: int = 0
    twin: dict = field(default_factory=dict)  # robot.sim.world.TwinConfig overrides
    labels: dict = field(default_factory=dict)  # what the analysis groups by: method, prior, ...

    def __post_init__(self) -> None:
        from core.runner import SessionConfig

        object.__setattr__(self, "evaluate", tuple(self.evaluate))  # a list after a JSON round trip
        unknown = [a for a in self.evaluate if a not in EVALUATION_ACTIONS]
        if unknown:
            raise ValueError(f"run {self.key!r}: evaluation action(s) {', '.join(map(repr, unknown))} are "
                             f"not among {', '.join(EVALUATION_ACTIONS)}")
        if bool(self.evaluate) != (self.evaluations > 0) or self.evaluations < 0:
            raise ValueError(f"run {self.key!r}: evaluate {list(self.evaluate)} needs evaluations >= 1 (and "
                             f"no evaluations without actions), got {self.evaluations!r}")
        SessionConfig.from_dict(self.config)  # a bad setting fails when the study is planned

    @property
    def seed(self) -> int:
        return int(self.config.get("seed", 0))

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, d: Mapping) -> RunSpec:
        return cls(**dict(d))

    def expected_trials(self) -> int:
        """The trials this run takes at most (progress bars and run-time estimates)."""
        c = self.config
        cem, stop = c["cem"], c["stop"]
        # "repeats": specs stored before the cem_repeats/baseline_repeats split (0b86abd)
        repeats = int(c.get("cem_repeats", c.get("repeats", 3)))
        algorithm = c["algorithm"]
        if algorithm in BANDIT_ALGORITHMS:
            n = int(stop["max_trials"])
            if algorithm == "mab+cem":
                n += int(cem["iterations"]) * int(cem["samples"]) * repeats
            if c.get("execution") is not None:
                n += int(c["execution"].get("budget", 10)) * int(c["execution_episodes"])
                if algorithm == "mab+cem":
                    n += int(c.get("model_trials", 0))
        else:
            n = int(c["baseline_trials"])
        return n + len(self.evaluate) * self.evaluations


@dataclass(frozen=True)
class Preset:
    """How big each study is.  ``quick`` fits 10 minutes per study on two cores, ``paper`` uses the
    paper's counts; ``tiny`` is a smoke test (CI) whose numbers mean nothing."""

    name: str
    seeds: int  # repetitions of each configuration (methods, params, grasp, stopping, priors' tests)
    # methods / params (paper Figs. 4, 5): the trial budget, and how it splits for MAB+CEM
    budget: int
    mab_trials: int  # MAB+CEM: fixed-length MAB (paper: 50) ...
    cem_iterations: int  # ... then CEM iterations of 5 x 3 (paper: 10)
    # grasp (Table 2): MAB trials per grasp point
    grasp_trials: int
    # priors (Table 1, Fig. 6): training garments per category and MAB trials each (paper: 5, 50);
    # the test garments' MAB cap (EI stop at 1.5 %), CEM refinement and evaluation flings
    train_garments: int
    train_trials: int
    test_mab_cap: int
    test_cem_iterations: int
    test_cem_repeats: int
    evaluations: int
    categories: tuple[str, ...]
    # stopping (Fig. 7): test garments, the MAB cap (EI stop at 1.5 %), executions of the best action
    stopping_garments: tuple[str, ...]
    stopping_mab_cap: int
    stopping_executions: int
    bootstrap: int  # resampled fling sequences per garment, seed and rule setting
    cem_samples: int = 5  # every CEM iteration: samples and elites (paper: 5 and 3)
    cem_elites: int = 3
    method_garment: str = "tshirt-test"  # methods, params (paper: one T-shirt; tiny: the cheapest garment)
    twin: dict = field(default_factory=dict)  # TwinConfig overrides (tiny: a coarse mesh)

    def cem(self, iterations: int):
        from core.cem import CEMConfig

        return CEMConfig(samples=self.cem_samples, elites=self.cem_elites, iterations=iterations)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))



PRESETS: dict[str, Preset] = {
    "paper": Preset("paper", seeds=20, budget=210, mab_trials=50, cem_iterations=10, grasp_trials=50,
                    train_garments=5, train_trials=50, test_mab_cap=50, test_cem_iterations=2,
                    test_cem_repeats=3, evaluations=20, categories=CATEGORIES,
                    stopping_garments=tuple(f"{c}-test" for c in CATEGORIES), stopping_mab_cap=50,
                    stopping_executions=20, bootstrap=1000),
    # quick, sized from ~1.4-2.5 s of CPU per trial (towel .. dress) measured on this machine: about
    # 360 trials (methods, params), 320 (grasp), 550 (priors, three categories), 70 (stopping).
    "quick": Preset("quick", seeds=1, budget=60, mab_trials=15, cem_iterations=3, grasp_trials=40,
                    train_garments=2, train_trials=16, test_mab_cap=20, test_cem_iterations=1,
                    test_cem_repeats=1, evaluations=3, categories=("towel", "tshirt", "jeans"),
                    stopping_garments=("tshirt-test", "towel-test"), stopping_mab_cap=40,
                    stopping_executions=20, bootstrap=400),
    "tiny": Preset("tiny", seeds=1, budget=3, mab_trials=2, cem_iterations=1, grasp_trials=2,
                   train_garments=2, train_trials=2, test_mab_cap=2, test_cem_iterations=1,
                   test_cem_repeats=1, evaluations=2, categories=("towel",),
                   stopping_garments=("towel-test",), stopping_mab_cap=2, stopping_executions=3,
                   bootstrap=20, cem_samples=2, cem_elites=1, method_garment="towel-test",
                   twin={"refine": 0.25}),
}
