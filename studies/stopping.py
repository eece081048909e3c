"""Study ``stopping`` (paper Fig. 7, section "Stopping Time During Execution"): the three
execution-time stop rules over a range of thresholds, applied to bootstrap resamples of the
executions of one action.

Per test garment and seed: MAB to EI < 1.5 % (or its cap) finds ``a_best`` (the highest posterior
mean; ``studies.protocol.mab_to_ei`` says why the EI stop), then flings it a fixed number of times as
evaluation trials (``SessionRunner.start_evaluation``, action ``mab-best``).  Every rule uses a_best's
posterior as the learner left it after MAB (the session's last snapshot; evaluation flings do not
update the bandit): N(mu, sigma^2) with mu its posterior mean and sigma its predictive std, the model
the runner's execution phase uses.  Each rule (``core.stopping``, budget 10) is replayed on sequences
drawn with replacement from those flings: flings used and the coverage where it stopped (the last
fling's: the garment lies as that fling left it), averaged over resamples and garments."""

from __future__ import annotations

import numpy as np

from core.params import ParamSpace
from core.stopping import make_rule
from studies import paper
from studies.driver import Results, StudyContext
from studies.protocol import STOPPING_EVALUATION, mab_to_ei
from studies.report import Claim, Plot, StudyReport, Table, p_text
from studies.spec import RunSpec
from studies.stats import bootstrap_stopping, paired_greater_p

NAME = "stopping"
TITLE = "Execution-time stop rules (paper Fig. 7)"
PAPER_REF = "Fig. 7 and section 'Stopping Time During Execution'"
RULES = {  # rule -> (its threshold setting, the thresholds swept)
    "zscore": ("z", (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)),
    "one_step_ei": ("threshold", (0.002, 0.005, 0.01, 0.02, 0.03, 0.05)),
    "budget_ei": ("threshold", (0.005, 0.01, 0.02, 0.03, 0.05, 0.08)),
}
RULE_LABELS = {"zscore": "1: coverage >= mu + z sigma", "one_step_ei": "2: one-step EI < threshold",
               "budget_ei": "3: EI over the remaining budget < threshold"}
BOOT_SEED = 7


def _key(garment: str, seed: int) -> str:
    return f"{garment}/seed-{seed}"


def _specs(ctx: StudyContext) -> list[RunSpec]:
    p = ctx.preset
    space = ParamSpace.paper()
    return [RunSpec(NAME, _key(g, s), g, mab_to_ei(space, p.stopping_mab_cap, s).to_dict(),
                    evaluate=STOPPING_EVALUATION, evaluations=p.stopping_executions, twin=ctx.twin,
                    labels={"garment": g})
            for g in p.stopping_garments for s in range(ctx.seeds)]


def a_best_model(plan) -> tuple[list[float], float, float]:
    """(a_best's evaluation flings, mu, sigma) of a finished run's ``core.runner.SessionPlan``: the
    bandit's posterior mean and predictive std of the arm it evaluated."""
    (action,) = STOPPING_EVALUATION
    arm = plan.evaluation.arms[action]
    mean, _ = plan.bandit.posterior()
    return list(plan.evaluation.coverages[action]), float(mean[arm]), float(plan.bandit.predictive_std()[arm])


def stages(ctx: StudyContext):
    return [lambda results: _specs(ctx)]


def estimate(ctx: StudyContext) -> int:
    return sum(s.expected_trials() for s in _specs(ctx))


def sweep(ctx: StudyContext, results: Results) -> tuple[list[tuple], dict[tuple, list[float]]]:
    """(rule, threshold, mean flings, mean coverage at stop, mean single-fling coverage) per setting, and
    per setting the mean flings of each garment and seed (in ``_specs`` order: paired across settings)."""
    rng = np.random.default_rng(BOOT_SEED)
    data = [a_best_model(results[spec.key].plan) for spec in _specs(ctx)]
    rows, per_unit = [], {}
    for rule, (setting, values) in RULES.items():
        for v in values:
            flings, final = [], []
            for executions, mu, sigma in data:
                stop = make_rule({"rule": rule, "budget": paper.EXECUTION_BUDGET, setting: v}, mu, sigma)
                f, c = bootstrap_stopping(executions, lambda seq, g, stop=stop: stop.should_stop(seq, g)[0],
                                          paper.EXECUTION_BUDGET, ctx.preset.bootstrap, rng)
                flings.append(f)
                final.append(c)
            rows.append((rule, v, float(np.mean(flings)), float(np.mean(final)),
                         float(np.mean([np.mean(e) for e, _, _ in data]))))
            per_unit[rule, v] = flings
    return rows, per_unit


def analyse(ctx: StudyContext, results: Results) -> StudyReport:
    p = ctx.preset
    rows, per_unit = sweep(ctx, results)
    table = Table("Flings needed and coverage reached against the threshold",
                  ("rule", "threshold", "mean flings", "coverage at stop", "mean single fling"), rows,
                  (None, "g", ".2f", ".1%", ".1%"),
                  csv_name="stopping", note=f"{ctx.preset.bootstrap} bootstrap sequences per garment and "
                  f"seed, budget {paper.EXECUTION_BUDGET} flings.")
    report = StudyReport(NAME, TITLE, PAPER_REF, [
        f"{ctx.describe()}; garments: {', '.join(p.stopping_garments)}",
        f"MAB to EI < 1.5 % (cap {p.stopping_mab_cap}) then {p.stopping_executions} evaluation flings of "
        "a_best per garment and seed (paper: the 20 executions of each test garment's best action); mu, "
        "sigma: a_best's posterior mean and predictive std from the bandit after MAB"])
    report.sections.append(("a_best and its model", [_a_best_table(ctx, results)]))
    report.sections.append(("Stop rules", [_plot(rows), table]))
    at = {(r[0], r[1]): r for r in rows}
    z1, ei1, b1 = at["zscore", paper.FIG7_Z], at["one_step_ei", paper.FIG7_EI], at["budget_ei", paper.FIG7_EI]
    for row, text in ((z1, "about 4 flings to reach mu + 1 sigma (rule 1, z = 1)"),
                      (ei1, "about 4 flings to a one-step EI below 1 % (rule 2)")):
        report.claims.append(Claim(text, f"~{paper.FIG7_FLINGS:.0f} flings", f"{row[2]:.2f} flings, coverage "
                                   f"{row[3]:.1%}", abs(row[2] - paper.FIG7_FLINGS) <= 1.5,
                                   "within 1.5 flings of 4 (the paper gives no interval)"))
    report.claims.append(_rule3_claim(per_unit, b1, z1, ei1))
    report.claims.append(_frontier_claim(rows))
    return report


def _a_best_table(ctx: StudyContext, results: Results) -> Table:
    rows = []
    for spec in _specs(ctx):
        plan = results[spec.key].plan
        executions, mu, sigma = a_best_model(plan)
        arm = plan.evaluation.arms[STOPPING_EVALUATION[0]]
        rows.append((spec.garment, spec.seed, plan.bandit.n_trials, arm, int(plan.bandit.n[arm]), mu, sigma,
                     float(np.mean(executions)), float(np.std(executions, ddof=1)) if len(executions) > 1
                     else float("nan")))
    return Table("a_best per garment: the bandit's model against its evaluation flings",
                 ("garment", "seed", "MAB trials", "a_best arm", "its MAB pulls", "mu", "sigma",
                  "flings mean", "flings std"), rows, (None, "d", "d", "d", "d", ".1%", ".1%", ".1%", ".1%"),
                 csv_name="a_best",
                 note="mu above the flings' mean is the winner's curse of the highest posterior mean; the "
                      "rules' thresholds follow mu and sigma.")


def _rule3_claim(per_unit: dict[tuple, list[float]], b1: tuple, z1: tuple, ei1: tuple) -> Claim:
    """The paper's "significantly more trials" for rule 3: its mean flings above each of rules 1 and 2,
    by a one-sided paired t-test over the garments and seeds (each pair: one garment and seed's
    bootstrap mean); undecided where a test is undefined (fewer than two garments and seeds)."""
    flings3 = per_unit[b1[0], b1[1]]
    ps = {row: paired_greater_p(flings3, per_unit[row[0], row[1]]) for row in (z1, ei1)}
    significant = all(p < 0.05 for p in ps.values())
    undefined = any(p != p for p in ps.values())
    holds = None if undefined and b1[2] > max(z1[2], ei1[2]) else significant
    tests = "; ".join(f"vs rule {RULE_LABELS[row[0]][:1]}: p = {p_text(p)}" for row, p in ps.items())
    return Claim("the budget-EI rule (3) flings more than rules 1 and 2", "significantly more trials",
                 f"rule 3 at 1 %: {b1[2]:.2f}; rule 1 at z = 1: {z1[2]:.2f}; rule 2 at 1 %: {ei1[2]:.2f}",
                 holds, f"one-sided paired t-test over {len(flings3)} garment-seed pair(s): {tests}")


def _frontier_claim(rows) -> Claim:
    """Which rule reaches a coverage with the fewest flings: per target coverage, the fewest mean flings
    over each rule's thresholds that reach it; the rule that wins most targets."""
    finals = [r[3] for r in rows]
    targets = np.linspace(min(finals), max(finals), 6)[1:-1]
    wins: dict[str, int] = {}
    for t in targets:
        best = {}
        for rule in RULES:
            reach = [r[2] for r in rows if r[0] == rule and r[3] >= t]
            if reach:
                best[rule] = min(reach)
        if best:
            w = min(best, key=best.get)
            wins[w] = wins.get(w, 0) + 1
    winner = max(wins, key=wins.get) if wins else "–"
    return Claim("which stop rule needs the fewest flings for a given coverage", "rules 1 and 2 (about 4 "
                 "flings); rule 3 more", f"rule {RULE_LABELS.get(winner, winner)[:1]} wins "
                 f"{wins.get(winner, 0)} of {len(targets)} coverage targets ({wins})",
                 winner in ("zscore", "one_step_ei") if wins else None, "bootstrap means")


def _plot(rows) -> Plot:
    def draw(fig) -> None:
        for k, rule in enumerate(RULES):
            ax = fig.add_subplot(1, 3, k + 1)
            sub = [r for r in rows if r[0] == rule]
            x = [r[1] for r in sub]
            ax.plot(x, [r[2] for r in sub], "o-", color="C0")
            ax.set_xlabel(RULES[rule][0])
            ax.set_ylabel("flings", color="C0")
            ax.set_title(RULE_LABELS[rule], fontsize=7)
            twin = ax.twinx()
            twin.plot(x, [r[3] * 100 for r in sub], "s--", color="C1")
            twin.set_ylabel("coverage at stop (%)", color="C1")
            ax.grid(alpha=0.3)

    return Plot("stopping.png", "Flings needed (left axis) and coverage reached (right axis) against each "
                "rule's threshold", draw)
