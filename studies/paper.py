"""The paper's numbers, as printed, for the reports to set beside the twin's (coverage in %)."""

from __future__ import annotations

# Table 2: grasp point -> (median-arm coverage, best-arm coverage), twin grasp names.
TABLE2 = {
    "bottom_centre_1layer": (44, 54), "side_seam": (47, 57), "bottom_corner": (49, 66),
    "sleeve_joint": (50, 65), "shoulder": (52, 66), "bottom_centre_2layer": (55, 74),
    "sleeve_hem": (55, 70), "back_collar": (61, 74),
}

# Table 1: category -> prior -> (MAB trials to EI < 1.5 %, MAB mean, MAB std, +CEM mean, +CEM std, p).
TABLE1 = {
    "jeans": {"uninformed": (24, 94, 4, 94, 1, 0.509), "all": (9, 92, 1, 93, 2, 0.003),
              "category": (3, 94, 4, 94, 1, 0.509)},
    "towel": {"uninformed": (32, 93, 6, 93, 7, 0.594), "all": (16, 93, 6, 93, 7, 0.594),
              "category": (12, 90, 6, 88, 4, 0.759)},
    "dress": {"uninformed": (40, 78, 2, 78, 2, 0.743), "all": (30, 79, 3, 82, 3, 0.003),
              "category": (6, 80, 1, 81, 2, 0.035)},
    "sweatpants": {"uninformed": (30, 75, 5, 78, 4, 0.011), "all": (20, 77, 3, 80, 3, 0.016),
                   "category": (13, 77, 3, 80, 3, 0.016)},
    "tshirt": {"uninformed": (32, 72, 6, 73, 3, 0.257), "all": (19, 73, 6, 75, 4, 0.115),
               "category": (7, 73, 6, 75, 4, 0.115)},
    "longsleeve": {"uninformed": (48, 57, 5, 60, 5, 0.060), "all": (37, 54, 6, 61, 5, 4e-4),
                   "category": (14, 57, 4, 60, 4, 0.018)},
}
PRIOR_LABELS = {"uninformed": "Uninf.", "all": "All", "category": "Cat."}
# Abstract and Table 1: the Category prior needs 57-87 % fewer MAB trials than the uninformed one.
CATEGORY_REDUCTION_PCT = (57, 87)

# Fig. 7 (text): about 4 flings to reach mu + 1 sigma (rule 1, z = 1) or a one-step EI below 1 %
# (rule 2); the budget-EI rule (rule 3, budget 10) flings "significantly more".
FIG7_FLINGS = 4.0
FIG7_Z = 1.0
FIG7_EI = 0.01
EXECUTION_BUDGET = 10

# Budgets of Figs. 4 and 5 (section "Comparison of Learning Methods").
METHOD_BUDGET = 210
MAB_CEM_SPLIT = (50, 10)  # MAB trials, CEM iterations of 5 x 3
