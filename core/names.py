"""The vocabulary of a session's configuration, in one place and importable without numpy (the command
line's ``--help`` shows it): the learning algorithms and the kinds of bandit prior."""

from __future__ import annotations

# mab+cem: the paper's bandit, then CEM in the chosen cell; mab: the bandit alone; cem, bo, random: the
# paper's baselines over the whole space.
ALGORITHMS = ("mab+cem", "mab", "cem", "bo", "random")
# uninformed; all: every finished training garment; category: training garments of the same category.
PRIOR_KINDS = ("uninformed", "all", "category")
