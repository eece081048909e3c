"""The words a session is described with, defined once: the CLI, the console, the twin and the store
all take them from here.

Paper: algorithms from "Comparison of Learning Methods"; prior kinds from "Adapting to New Garments";
execution stop rules from "Execution-Time Stopping Rules" (the names are :mod:`core.stopping`'s);
categories, roles and grasp points from "Workspace Assumptions", "Training and Testing Across Different
Garments" and "Results for Different Grasp Points".
"""

from __future__ import annotations

ALGORITHMS: tuple[str, ...] = ("mab+cem", "mab", "cem", "bo", "random")
BANDIT_ALGORITHMS: tuple[str, ...] = ("mab+cem", "mab")  # the rest are the whole-space baselines

# A training garment's MAB trials feed the prior library; a test garment is learned with a prior.
GARMENT_ROLES: tuple[str, ...] = ("train", "test")
# What a session runs.  "train": the paper's training protocol (MAB only, exactly N_train trials, no
# EI stop, no CEM, no execution).  "test": the chosen algorithm with its stops, CEM and execution.
# A session's protocol defaults to its garment's role.
PROTOCOLS: tuple[str, ...] = ("train", "test")
PROTOCOL_TEXT = {
    "train": "training run: MAB only, exactly N_train trials, EI stop off, no CEM, no execution",
    "test": "learning run: the algorithm with its EI stop, CEM refinement and execution",
}
N_TRAIN = 50  # paper: "we run MAB with 16 actions for N_train = 50 trials"

PRIOR_KINDS: tuple[str, ...] = ("uninformed", "all", "category")
# The informed prior's std per arm (core.priors): "between" = spread across training garments of their
# per-arm means (default); "pooled" = the paper's literal wording, the empirical std of all the
# training garments' trial coverages for that action.
PRIOR_STD_MODES: tuple[str, ...] = ("between", "pooled")

EXECUTION_RULES: tuple[str, ...] = ("zscore", "one_step_ei", "budget_ei")  # core.stopping.RULES
NO_EXECUTION = "none"  # a session that ends after learning (training runs)

# What `evaluate` executes (paper, Table 1): the MAB-identified action and the final (MAB+CEM) one.
EVALUATION_ACTIONS: tuple[str, ...] = ("mab-best", "final")

CATEGORIES: tuple[str, ...] = ("towel", "tshirt", "longsleeve", "dress", "sweatpants", "jeans")
# The paper's grasp per category first; for shirts and dresses the other seven points of the paper's
# T-shirt grasp study after it, in the paper's order.
TSHIRT_GRASP_STUDY: tuple[str, ...] = (
    "back_collar", "sleeve_hem", "sleeve_joint", "shoulder", "side_seam", "bottom_centre_1layer",
    "bottom_centre_2layer", "bottom_corner")
GRASP_POINTS: dict[str, tuple[str, ...]] = {
    "towel": ("centre_top",),
    "tshirt": TSHIRT_GRASP_STUDY,
    "longsleeve": TSHIRT_GRASP_STUDY,
    "dress": TSHIRT_GRASP_STUDY,
    "sweatpants": ("waist_back_centre",),
    "jeans": ("waist_back_centre",),
}
DEFAULT_GRASP: dict[str, str] = {category: points[0] for category, points in GRASP_POINTS.items()}


def one_of(what: str, value: object, allowed: tuple[str, ...]) -> str:
    """``value`` if it is one of ``allowed``, else a ValueError naming ``what`` and the choices."""
    if value not in allowed:
        raise ValueError(f"{what}: {value!r} is not one of {', '.join(allowed)}")
    return str(value)
