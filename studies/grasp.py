"""Study ``grasp`` (paper Table 2, section "Results for Different Grasp Points"): the 8 T-shirt grasp
points, MAB over the 16 arms at each; the coverage of the median and of the best arm.

The paper says neither how many MAB trials it ran per grasp point nor how it scored the "median and
best actions among the 16 bandit actions"; here the MAB runs a fixed number of trials (EI stop off)
and each arm's score is the mean of its trials (arms never pulled left out): the median is the median
of those means, the best is the mean of the arm the bandit ranks first (highest posterior mean), which
is less flattered by a lucky single trial than the highest raw mean.  Seeds are averaged."""

from __future__ import annotations

import numpy as np

from core.params import ParamSpace
from core.vocabulary import TSHIRT_GRASP_STUDY
from studies import paper
from studies.driver import Results, StudyContext
from studies.protocol import fixed_mab
from studies.report import Claim, Plot, StudyReport, Table
from studies.spec import RunSpec
from studies.stats import spearman

NAME = "grasp"
TITLE = "Grasp points on a T-shirt (paper Table 2)"
PAPER_REF = "Table 2 and section 'Results for Different Grasp Points'"
GARMENT = "tshirt-test"


def _key(grasp: str, seed: int) -> str:
    return f"{grasp}/seed-{seed}"


def _specs(ctx: StudyContext) -> list[RunSpec]:
    space = ParamSpace.paper()
    return [RunSpec(NAME, _key(g, s), GARMENT, fixed_mab(space, ctx.preset.grasp_trials, s).to_dict(),
                    grasp=g, twin=ctx.twin, labels={"grasp": g})
            for g in TSHIRT_GRASP_STUDY for s in range(ctx.seeds)]


def stages(ctx: StudyContext):
    return [lambda results: _specs(ctx)]


def estimate(ctx: StudyContext) -> int:
    return sum(s.expected_trials() for s in _specs(ctx))


def arm_scores(run) -> tuple[float, float]:
    """(median arm mean, best arm's mean) of one run."""
    by_arm: dict[int, list[float]] = {}
    for r in run.records:
        by_arm.setdefault(int(r.arm), []).append(float(r.coverage))
    means = {a: float(np.mean(v)) for a, v in by_arm.items()}
    best = run.plan.bandit.best_arm()
    best_mean = means.get(best, max(means.values()))
    return float(np.median(list(means.values()))), best_mean


def analyse(ctx: StudyContext, results: Results) -> StudyReport:
    rows = []
    for g in TSHIRT_GRASP_STUDY:
        scores = np.array([arm_scores(results[_key(g, s)]) for s in range(ctx.seeds)])
        med, best = scores.mean(axis=0)
        pm, pb = paper.TABLE2[g]
        rows.append((g, med, best, pm / 100, pb / 100))
    rows.sort(key=lambda r: (r[3], r[4]))  # the paper's order: by its median
    table = Table("Median and best arm coverage per grasp point", ("grasp point", "twin median", "twin best",
                  "paper median", "paper best"), rows, (None, ".1%", ".1%", ".0%", ".0%"), csv_name="grasp")
    twin_best_med = max(rows, key=lambda r: r[1])[0]
    twin_best_best = max(rows, key=lambda r: r[2])[0]
    rho = spearman([r[1] for r in rows], [r[3] for r in rows])
    report = StudyReport(NAME, TITLE, PAPER_REF, [
        f"{ctx.describe()}; twin garment {GARMENT}; MAB over 16 arms, {ctx.preset.grasp_trials} trials per "
        "grasp point (EI stop off; the paper does not give its count)",
        "arm score = mean of its trials; median over the arms pulled; best = the bandit's top arm"])
    report.sections.append(("Grasp points", [table, _plot(rows),
                            f"Spearman rank correlation of the medians, twin against paper: {rho:.2f}"]))
    collar = next(r for r in rows if r[0] == "back_collar")
    report.claims.append(Claim("the back collar is the best grasp point (median arm)", "61 % (best of 8)",
                               f"back collar {collar[1]:.1%}; best: {twin_best_med} "
                               f"{max(r[1] for r in rows):.1%}", twin_best_med == "back_collar",
                               f"ranks only ({ctx.seeds} seed(s)); Spearman vs paper {rho:.2f}"))
    report.claims.append(Claim("the back collar is the best grasp point (best arm)", "74 % (tied with "
                               "bottom centre 2-layer)",
                               f"back collar {collar[2]:.1%}; best: {twin_best_best} "
                               f"{max(r[2] for r in rows):.1%}", twin_best_best == "back_collar",
                               "ranks only"))
    return report


def _plot(rows) -> Plot:
    def draw(fig) -> None:
        ax = fig.add_subplot(1, 1, 1)
        x = np.arange(len(rows))
        w = 0.2
        for i, (col, label) in enumerate(((1, "twin median"), (2, "twin best"), (3, "paper median"),
                                          (4, "paper best"))):
            ax.bar(x + (i - 1.5) * w, [r[col] * 100 for r in rows], w, label=label)
        ax.set_xticks(x, [r[0].replace("_", " ") for r in rows], rotation=30, ha="right", fontsize=7)
        ax.set_ylabel("coverage (%)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, axis="y")

    return Plot("grasp.png", "Median and best arm coverage per grasp point, twin beside paper", draw)
