"""Study ``params`` (paper Fig. 5, section "Comparison of Different Trajectory Parameterization
Methods"): the 7-D fling parameters against the 9-D ones (plus the two segment accelerations), with
MAB+CEM, CEM and BO (3 repeats each), on the same T-shirt and budget as the methods study."""

from __future__ import annotations

from studies import curves, methods
from studies.driver import Results, StudyContext
from studies.report import Claim, StudyReport, p_text
from studies.stats import welch_p

NAME = "params"
TITLE = "7-D against 9-D fling parameters (paper Fig. 5)"
PAPER_REF = "Fig. 5 and section 'Comparison of Different Trajectory Parameterization Methods'"
METHODS = ("MAB+CEM", "CEM (3 repeats)", "BO (3 repeats)")
DIMS = (7, 9)


def _specs(ctx: StudyContext):
    return [s for d in DIMS for s in methods.specs(ctx, NAME, METHODS, d)]


def stages(ctx: StudyContext):
    return [lambda results: _specs(ctx)]


def estimate(ctx: StudyContext) -> int:
    return sum(s.expected_trials() for s in _specs(ctx))


def analyse(ctx: StudyContext, results: Results) -> StudyReport:
    keys = {f"{m} {d}-D": [methods._key(m, s, d) for s in range(ctx.seeds)] for d in DIMS for m in METHODS}
    series = curves.curves(results, keys)
    post = curves.post_means(series)
    report = StudyReport(NAME, TITLE, PAPER_REF, [
        *methods.setup_lines(ctx)[:2],
        "9-D adds a23_max and a34_max in [10, 30] rad/s² (core.params; the paper gives no range)"])
    report.sections.append(("Learning curves", [
        curves.curve_plot("params.png", "7-D (solid) against 9-D (dashed): coverage against trials (moving "
                          "average of 10) and the post-convergence distributions", series,
                          styles=["-"] * len(METHODS) + ["--"] * len(METHODS)),
        curves.summary_table("Coverage per method and parameterisation", series, "MAB+CEM 7-D", "params")]))
    seven, nine = post["MAB+CEM 7-D"], post["MAB+CEM 9-D"]
    m7, m9 = sum(seven) / len(seven), sum(nine) / len(nine)
    p = welch_p(seven, nine)
    as_good = m7 >= m9 or not p < 0.05
    report.claims.append(Claim("7 parameters are as good as 9 (MAB+CEM)", "similar performance",
                               f"7-D {m7:.1%}, 9-D {m9:.1%}", None if p != p and m7 < m9 else as_good,
                               f"Welch p = {p_text(p)} (as good: 7-D not significantly below 9-D)"))
    for d in DIMS:
        report.claims.append(methods.beats_claim(
            post, f"MAB+CEM {d}-D", (f"CEM (3 repeats) {d}-D", f"BO (3 repeats) {d}-D"),
            f"MAB+CEM outperforms CEM and BO ({d}-D)", "yes, in both parameterisations"))
    return report
