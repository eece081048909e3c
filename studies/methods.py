"""Study ``methods`` (paper Fig. 4, section "Comparison of Learning Methods"): on one T-shirt, MAB+CEM
(fixed-length MAB, then CEM in the chosen cell), CEM and BO each with and without 3 repeats, and
random actions, each with the same trial budget (paper: 210; MAB+CEM 50 + 10 x 5 x 3 = 200)."""

from __future__ import annotations

from core.params import ParamSpace
from studies import curves, paper
from studies.driver import Results, StudyContext
from studies.protocol import METHODS, method_config
from studies.report import Claim, StudyReport, p_text
from studies.spec import RunSpec
from studies.stats import welch_p

NAME = "methods"
TITLE = "Learning methods on one T-shirt (paper Fig. 4)"
PAPER_REF = "Fig. 4 and section 'Comparison of Learning Methods'"
REFERENCE = "MAB+CEM"
RIVALS = ("CEM (3 repeats)", "BO (3 repeats)", "Random")  # the claim names these three


def _key(method: str, seed: int, dims: int = 7) -> str:
    return f"{dims}d/{method}/seed-{seed}"


def specs(ctx: StudyContext, study: str, methods, dims: int) -> list[RunSpec]:
    p = ctx.preset
    space = ParamSpace.paper(dims)
    return [RunSpec(study, _key(m, s, dims), p.method_garment,
                    method_config(m, space, p.budget, p.mab_trials, p.cem(p.cem_iterations), s).to_dict(),
                    twin=ctx.twin, labels={"method": m, "dims": dims})
            for m in methods for s in range(ctx.seeds)]


def stages(ctx: StudyContext):
    return [lambda results: specs(ctx, NAME, METHODS, 7)]


def estimate(ctx: StudyContext) -> int:
    return sum(s.expected_trials() for s in specs(ctx, NAME, METHODS, 7))


def setup_lines(ctx: StudyContext) -> list[str]:
    p = ctx.preset
    return [f"{ctx.describe()}; twin garment {p.method_garment} (default grasp), twin settings "
            f"{ctx.twin or 'default'}",
            f"budget {p.budget} trials per method (paper {paper.METHOD_BUDGET}); MAB+CEM: {p.mab_trials} MAB "
            f"trials (EI stop off) + {p.cem_iterations} CEM iterations of {p.cem_samples} x 3 (paper "
            f"{paper.MAB_CEM_SPLIT[0]} + {paper.MAB_CEM_SPLIT[1]})",
            "the paper ran each method once; the twin runs each once per seed, seeds shared across methods "
            "(the same garment resets for every method)"]


def analyse(ctx: StudyContext, results: Results) -> StudyReport:
    keys = {m: [_key(m, s) for s in range(ctx.seeds)] for m in METHODS}
    series = curves.curves(results, keys)
    table = curves.summary_table("Coverage per method", series, REFERENCE, "methods")
    post = curves.post_means(series)
    report = StudyReport(NAME, TITLE, PAPER_REF, setup_lines(ctx))
    report.sections.append(("Learning curves", [
        curves.curve_plot("methods.png", "Coverage against trials (moving average of 10; band: min-max over "
                          "seeds) and the post-convergence distributions", series), table]))
    report.claims.append(beats_claim(post, REFERENCE, RIVALS, "MAB+CEM reaches a higher coverage than CEM, "
                                     "BO and random within the budget"))
    return report


def beats_claim(post: dict[str, list[float]], winner: str, rivals, text: str, paper_text: str = "") -> Claim:
    """``winner``'s post-convergence mean above every rival's; significance by Welch's test."""
    mean = {k: sum(v) / len(v) for k, v in post.items()}
    lower = [r for r in rivals if mean[r] < mean[winner]]
    ps = {r: welch_p(post[winner], post[r]) for r in rivals}
    twin = f"{winner} {mean[winner]:.1%}; " + ", ".join(f"{r} {mean[r]:.1%}" for r in rivals)
    sig = ", ".join(f"{r}: p = {p_text(ps[r])}" for r in rivals)
    return Claim(text, paper_text or "yes (post-convergence box plot, one run per method)", twin,
                 len(lower) == len(rivals), f"Welch, post-convergence trials: {sig}")
