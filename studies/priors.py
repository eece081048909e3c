"""Study ``priors`` (paper Table 1 and Fig. 6, sections "Adapting to New Garments" and "Training and
Testing Across Different Garments").

Stage 1, training: each training garment (``<category>-train-i``) runs the training protocol
(``SessionConfig.training``: MAB only, a fixed number of trials, EI stop off, no CEM).  Fig. 6 is the
per-category arm means +- std across garments.
Stage 2, tests: each category's test garment under the Uninformed, All-Garment and Category priors —
built from *this study's* training sessions only (``sessions.priors.prior_for(session_ids=...)``), so
other sessions in the store never leak in — runs one session per seed: MAB to EI < 1.5 % (or the cap),
then CEM in the chosen cell; the session then evaluates the MAB-best and the final (MAB+CEM) actions N
times each (``SessionRunner.start_evaluation``, as ``flinglab evaluate`` does), and Welch's t-test
compares the two (``core.evaluation.welch``).  Seeds are pooled: the MAB trial counts are averaged, the
evaluation flings of all seeds form each column."""

from __future__ import annotations

import numpy as np

from core.params import ParamSpace
from core.vocabulary import PRIOR_KINDS
from studies import paper
from studies.driver import Results, StudyContext
from studies.protocol import TABLE1_EVALUATION, table1_config, training_config
from studies.report import Claim, Plot, StudyReport, Table
from studies.spec import RunSpec
from studies.stats import mean_std, welch_p

NAME = "priors"
TITLE = "Priors from training garments (paper Table 1, Fig. 6)"
PAPER_REF = "Table 1, Fig. 6 and section 'Training and Testing Across Different Garments'"
MAB_BEST, FINAL = TABLE1_EVALUATION  # Table 1's "MAB" and "+CEM" columns


def _train_key(category: str, i: int) -> str:
    return f"train/{category}-train-{i}"


def _test_key(category: str, prior: str, seed: int) -> str:
    return f"test/{category}/{prior}/seed-{seed}"


def _train_specs(ctx: StudyContext) -> list[RunSpec]:
    p = ctx.preset
    space = ParamSpace.paper()
    return [RunSpec(NAME, _train_key(c, i), f"{c}-train-{i}",
                    training_config(space, p.train_trials, i).to_dict(), twin=ctx.twin,
                    labels={"category": c})
            for c in p.categories for i in range(1, p.train_garments + 1)]


def _test_specs(ctx: StudyContext, results: Results) -> list[RunSpec]:
    from sessions.priors import prior_for

    p = ctx.preset
    space = ParamSpace.paper()
    train_ids = [results[s.key].session_id for s in _train_specs(ctx)]
    cem = p.cem(p.test_cem_iterations)
    out = []
    for c in p.categories:
        for kind in PRIOR_KINDS:
            prior = prior_for(results.store, space.n_arms, kind, c if kind == "category" else None,
                              session_ids=train_ids)
            out += [RunSpec(NAME, _test_key(c, kind, s), f"{c}-test",
                            table1_config(space, None if kind == "uninformed" else prior, p.test_mab_cap, cem,
                                          p.test_cem_repeats, s).to_dict(),
                            evaluate=TABLE1_EVALUATION, evaluations=p.evaluations, twin=ctx.twin,
                            labels={"category": c, "prior": kind})
                    for s in range(ctx.seeds)]
    return out


def stages(ctx: StudyContext):
    return [lambda results: _train_specs(ctx), lambda results: _test_specs(ctx, results)]


def estimate(ctx: StudyContext) -> int:
    p = ctx.preset
    train = sum(s.expected_trials() for s in _train_specs(ctx))
    cem_trials = p.test_cem_iterations * p.cem_samples * p.test_cem_repeats
    per_seed = p.test_mab_cap + cem_trials + len(TABLE1_EVALUATION) * p.evaluations
    return train + len(p.categories) * len(PRIOR_KINDS) * ctx.seeds * per_seed


def _fig6(ctx: StudyContext, results: Results) -> tuple[Table, Plot]:
    """Per category and arm: mean +- std across the category's training garments of each garment's arm
    mean (the paper's Fig. 6, all 16 arms)."""
    p = ctx.preset
    rows, curves = [], {}
    for c in p.categories:
        per_garment = []
        for i in range(1, p.train_garments + 1):
            means = np.full(16, np.nan)
            by_arm: dict[int, list[float]] = {}
            for r in results[_train_key(c, i)].records:
                by_arm.setdefault(int(r.arm), []).append(float(r.coverage))
            for a, v in by_arm.items():
                means[a] = np.mean(v)
            per_garment.append(means)
        m = np.array(per_garment)
        mu = np.array([np.nanmean(col) if np.isfinite(col).any() else np.nan for col in m.T])
        sd = np.array([np.nanstd(col, ddof=1) if np.isfinite(col).sum() > 1 else np.nan for col in m.T])
        curves[c] = (mu, sd)
        rows += [(c, a, mu[a], sd[a], int(np.isfinite(m[:, a]).sum())) for a in range(16)]
    table = Table("Training: per-category arm coverage (mean +- std across garments)",
                  ("category", "arm", "mean", "std", "garments"), rows, (None, "d", ".3f", ".3f", "d"),
                  csv_name="fig6_arms")

    def draw(fig) -> None:
        ax = fig.add_subplot(1, 1, 1)
        for k, (c, (mu, sd)) in enumerate(curves.items()):
            x = np.arange(16) + (k - len(curves) / 2) * 0.1
            ax.errorbar(x, mu * 100, yerr=np.nan_to_num(sd) * 100, fmt="o", ms=3, capsize=2, label=c)
        ax.set_xticks(range(16))
        ax.set_xlabel("bandit arm")
        ax.set_ylabel("coverage (%)")
        ax.legend(fontsize=7, ncol=3)
        ax.grid(alpha=0.3)

    return table, Plot("fig6_arms.png", "Training garments: arm coverage per category (mean +- 1 std across "
                       "garments), all 16 arms", draw)


def analyse(ctx: StudyContext, results: Results) -> StudyReport:
    p = ctx.preset
    fig6_table, fig6_plot = _fig6(ctx, results)
    rows, trials, capped, evals = [], {}, {}, {}
    for c in p.categories:
        for kind in PRIOR_KINDS:
            n_mab, at_cap, cov = [], 0, {a: [] for a in TABLE1_EVALUATION}
            for s in range(ctx.seeds):
                plan = results[_test_key(c, kind, s)].plan
                n_mab.append(plan.bandit.n_trials)
                at_cap += plan.bandit.n_trials >= p.test_mab_cap
                for a in TABLE1_EVALUATION:
                    cov[a] += plan.evaluation.coverages[a]
            (m1, s1), (m2, s2) = mean_std(cov[MAB_BEST]), mean_std(cov[FINAL])
            pt = paper.TABLE1[c][kind]
            trials[c, kind] = float(np.mean(n_mab))
            capped[c, kind] = at_cap > 0  # then the mean count is a lower bound
            evals[c, kind] = (cov[MAB_BEST], cov[FINAL])
            rows.append((c, paper.PRIOR_LABELS[kind], trials[c, kind], f"{at_cap}/{ctx.seeds}", pt[0], m1, s1,
                         m2, s2, welch_p(cov[FINAL], cov[MAB_BEST]), pt[1] / 100, pt[3] / 100, pt[5]))
    table1 = Table("Test garments: MAB trials to EI < 1.5 % and the evaluated actions",
                   ("category", "prior", "# MAB (twin)", "at cap", "# MAB (paper)", "MAB mean", "MAB std",
                    "+CEM mean", "+CEM std", "p (twin)", "MAB (paper)", "+CEM (paper)", "p (paper)"), rows,
                   (None, None, ".1f", None, "d", ".1%", ".1%", ".1%", ".1%", ".3g", ".0%", ".0%", ".3g"),
                   csv_name="table1",
                   note=f"Twin: MAB trials averaged over {ctx.seeds} seed(s) (at cap: seeds whose MAB hit "
                        f"the cap of {p.test_mab_cap} before EI < 1.5 %: their count is a lower bound); each "
                        f"session's MAB-best and final actions flung {p.evaluations} times each, interleaved "
                        "(evaluation trials), the flings of all seeds pooled (paper: 20 repetitions, 20 "
                        "flings); p: Welch's t-test, MAB+CEM against MAB-best flings, two-sided.")
    report = StudyReport(NAME, TITLE, PAPER_REF, [
        f"{ctx.describe()}; categories: {', '.join(p.categories)}",
        f"training: {p.train_garments} garment(s) per category (paper 5) x {p.train_trials} MAB trials "
        "(paper 50): the training protocol (MAB only, EI stop off, no CEM)",
        f"tests: one session per category, prior and seed: MAB to EI < 1.5 % capped at {p.test_mab_cap} "
        f"(paper 50), CEM {p.test_cem_iterations} iteration(s) x {p.cem_samples} samples x "
        f"{p.test_cem_repeats} repeat(s) (paper 2 x 5 x 3), then {p.evaluations} evaluation flings of "
        "each of its MAB-best and final actions (paper 20)"])
    report.sections.append(("Training (Fig. 6)", [fig6_plot, fig6_table]))
    report.sections.append(("Test garments (Table 1)", [table1]))
    report.claims += _claims(ctx, trials, capped, evals)
    return report


def reduction_verdict(cut: dict[str, float], uninformed_capped: set[str], lowest: float) -> bool | None:
    """Does every category need at least ``lowest`` (the paper's 57 %) fewer MAB trials with the Category
    prior?  A category short of it decides nothing where a cap hides the true counts: the uninformed MAB
    at the cap (its count, so the reduction, is a lower bound) or both at the cap (equal by truncation)."""
    short = [c for c, v in cut.items() if v < lowest]
    if not short:
        return True
    if all(c in uninformed_capped for c in short):
        return None
    return False


def _claims(ctx: StudyContext, trials: dict, at_cap: dict, evals: dict) -> list[Claim]:
    cats = ctx.preset.categories
    cap = ctx.preset.test_mab_cap
    cut = {c: 1 - trials[c, "category"] / trials[c, "uninformed"] for c in cats}
    lo, hi = min(cut.values()), max(cut.values())
    plo, phi = paper.CATEGORY_REDUCTION_PCT
    equal = [c for c in cats if not welch_p(evals[c, "uninformed"][0], evals[c, "category"][0]) < 0.05]
    capped = {c for c in cats if at_cap[c, "uninformed"]}
    both = {c for c in capped if at_cap[c, "category"]}
    note = (f"; the uninformed MAB hit the cap of {cap} in {', '.join(sorted(capped))}: there the reduction "
            "is a lower bound" + (f" (the Category MAB hit it too in {', '.join(sorted(both))})" if both
                                  else "")) if capped else ""
    fewer = sum(v > 0 for v in cut.values())
    within = sum(plo / 100 <= v <= phi / 100 for v in cut.values())
    claims = [Claim("the Category prior needs 57-87 % fewer MAB trials (EI < 1.5 %)", f"{plo}-{phi} % fewer "
                    "(per category: " + ", ".join(
                        f"{c} {1 - paper.TABLE1[c]['category'][0] / paper.TABLE1[c]['uninformed'][0]:.0%}"
                        for c in cats) + ")",
                    f"{lo:.0%} to {hi:.0%} fewer (" + ", ".join(f"{c} {v:.0%}" for c, v in cut.items())
                    + f"); fewer in {fewer} of {len(cats)}, within {plo}-{phi} % in {within}",
                    reduction_verdict(cut, capped, plo / 100),
                    f"reproduced: at least {plo} % fewer (the paper's lowest) in every category; undecided "
                    "where a category short of it had the uninformed MAB at the cap" + note),
                Claim("... at equal coverage (MAB-best action, Category vs Uninformed)", "no significant "
                      "difference",
                      f"{len(equal)} of {len(cats)} categories without a significant difference",
                      len(equal) == len(cats), "Welch p >= 0.05 in every category")]
    better = [(c, k) for c in cats for k in PRIOR_KINDS
              if np.mean(evals[c, k][1]) > np.mean(evals[c, k][0])]
    sig = [(c, k) for c, k in better if welch_p(*evals[c, k]) < 0.05]
    n = len(cats) * len(PRIOR_KINDS)
    claims.append(Claim("CEM improves on the MAB-best action", "higher mean in 12 of 18 rows, significant "
                        "(p < 0.05) in 8",
                        f"higher mean in {len(better)} of {n} rows, significant in {len(sig)}",
                        len(better) > n / 2, "Welch, per category and prior"))
    return claims
