"""Learning curves of methods on one garment (paper Figs. 4 and 5): coverage against trials as a
moving average of 10, and the post-convergence distribution (the last fifth of each run's trials,
pooled over seeds) as a box plot.  Shared by the methods and the parameterisation studies."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from studies.driver import Results
from studies.report import Plot, Table
from studies.stats import (
    MOVING_WINDOW,
    POST_CONVERGENCE_FRAC,
    mean_std,
    moving_average,
    post_convergence,
    welch_p,
)


def curves(results: Results, keys_by_label: dict[str, list[str]]) -> dict[str, list[list[float]]]:
    """label -> one coverage series per seed (the run's counted trials, in order)."""
    return {label: [results[k].coverages() for k in keys] for label, keys in keys_by_label.items()}


def summary_table(title: str, series: dict[str, list[list[float]]], reference: str, csv_name: str) -> Table:
    """Per label: trials, final moving average, post-convergence mean +- std, best trial, Welch p of
    the post-convergence trials against ``reference``'s."""
    ref = [v for s in series[reference] for v in post_convergence(s)]
    rows = []
    for label, runs in series.items():
        post = [v for s in runs for v in post_convergence(s)]
        m, sd = mean_std(post)
        final_ma = float(np.mean([moving_average(s)[-1] for s in runs]))
        rows.append((label, int(np.mean([len(s) for s in runs])), final_ma, m, sd,
                     max(max(s) for s in runs), np.nan if label == reference else welch_p(ref, post)))
    return Table(title, ("method", "trials", f"final MA({MOVING_WINDOW})", "post-conv. mean",
                         "post-conv. std", "best trial", f"Welch p vs {reference}"), rows,
                 (None, "d", ".3f", ".3f", ".3f", ".3f", ".3g"), csv_name=csv_name,
                 note=f"Post-convergence: the last {POST_CONVERGENCE_FRAC:.0%} of each run's trials, pooled "
                      "over seeds. Coverage as a fraction of the flat garment.")


def post_means(series: dict[str, list[list[float]]]) -> dict[str, list[float]]:
    return {label: [v for s in runs for v in post_convergence(s)] for label, runs in series.items()}


def curve_plot(filename: str, caption: str, series: dict[str, list[list[float]]],
               styles: Sequence[str] | None = None) -> Plot:
    def draw(fig) -> None:
        ax = fig.add_subplot(1, 2, 1)
        box = fig.add_subplot(1, 2, 2)
        for i, (label, runs) in enumerate(series.items()):
            n = min(len(s) for s in runs)
            ma = np.array([moving_average(s)[:n] for s in runs])
            x = np.arange(1, n + 1)
            style = styles[i] if styles else "-"
            (line,) = ax.plot(x, ma.mean(axis=0) * 100, style, label=label, lw=1.4)
            if len(runs) > 1:
                ax.fill_between(x, ma.min(axis=0) * 100, ma.max(axis=0) * 100, color=line.get_color(),
                                alpha=0.15, lw=0)
        ax.set_xlabel("trial")
        ax.set_ylabel(f"coverage, moving average of {MOVING_WINDOW} (%)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        post = post_means(series)
        box.boxplot([np.array(v) * 100 for v in post.values()], tick_labels=list(post))
        box.tick_params(axis="x", labelrotation=60, labelsize=7)
        box.set_ylabel("post-convergence coverage (%)")
        box.grid(alpha=0.3)

    return Plot(filename, caption, draw)
