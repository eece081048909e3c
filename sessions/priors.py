"""The prior library: per-garment, per-arm coverage statistics of finished training sessions, which
``core.priors.build_prior`` turns into the paper's All-Garment and Category priors (section "Adapting to
New Garments").

What counts (choices the paper leaves to the implementation):

- sessions whose garment has role ``train`` and whose status is ``finished`` (an aborted or paused
  session's arm statistics are kept out: the operator may have stopped it because something was wrong);
- only MAB-phase trials that counted (done, not marked invalid, with a coverage and an arm): CEM and
  execution trials are not arm centres;
- sessions on another grid are kept out by ``n_arms``: arm k means a different cell on another grid;
- several sessions on one garment pool their trials into one record per (garment, arm).

``std`` is the sample standard deviation of the trials (ddof = 1), 0.0 for a single trial.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable

from core.bandit import ArmPrior
from core.priors import ArmStats, build_prior
from core.protocols import Phase, TrialStatus
from sessions.errors import translated
from sessions.store import Store


def arm_stats(store: Store, *, n_arms: int | None = None, category: str | None = None,
                   exclude_garment: str | None = None,
                   session_ids: Iterable[int] | None = None) -> list[ArmStats]:
    """One :class:`core.priors.ArmStats` per (training garment, arm tried), sorted by category,
    garment and arm.  ``n_arms`` keeps only sessions on a grid of that many arms; ``session_ids`` only
    those sessions (a study's own training runs, say)."""
    where = ["g.role = 'train'", "s.status = 'finished'", "t.phase = ?", "t.status = ?", "t.invalid = 0",
             "t.coverage IS NOT NULL", "t.arm IS NOT NULL"]
    args: list = [Phase.MAB.value, TrialStatus.DONE.value]
    filters = (("s.n_arms = ?", n_arms), ("g.category = ?", category), ("g.name != ?", exclude_garment))
    for clause, value in filters:
        if value is not None:
            where.append(clause)
            args.append(value)
    if session_ids is not None:
        ids = [int(i) for i in session_ids]
        where.append(f"s.id IN ({', '.join('?' * len(ids))})" if ids else "0")
        args.extend(ids)
    with translated(store.path, "read training statistics from"):
        rows = store.db.execute(
            "SELECT g.name, g.category, t.arm, t.coverage FROM trials t "
            "JOIN sessions s ON s.id = t.session_id JOIN garments g ON g.id = s.garment_id "
            f"WHERE {' AND '.join(where)} "
            "ORDER BY g.category, g.name, t.arm, s.id, t.idx", args).fetchall()
    coverages: dict[tuple[str, str, int], list[float]] = defaultdict(list)
    for garment, cat, arm, coverage in rows:
        coverages[(cat, garment, int(arm))].append(float(coverage))
    return [ArmStats(garment, cat, arm, _mean(c), _std(c), len(c))
            for (cat, garment, arm), c in sorted(coverages.items())]


def stats_by_category(store: Store, *, n_arms: int | None = None) -> dict[str, list[ArmStats]]:
    """The library listed by category: category -> its garments' records."""
    out: dict[str, list[ArmStats]] = defaultdict(list)
    for s in arm_stats(store, n_arms=n_arms):
        out[s.category].append(s)
    return dict(out)


def prior_for(store: Store, n_arms: int, kind: str, category: str | None = None, *,
              exclude_garment: str | None = None, session_ids: Iterable[int] | None = None,
              std_mode: str = "between") -> ArmPrior:
    """The prior a new session starts from: ``uninformed``, ``all`` (every training garment) or
    ``category`` (training garments of ``category``), its std as ``std_mode`` says
    (``core.priors``).  ``exclude_garment`` leaves the garment being learned out of its own prior;
    ``session_ids`` builds it from those sessions only."""
    if kind == "uninformed":
        return ArmPrior.uninformed(n_arms)
    stats = arm_stats(store, n_arms=n_arms, exclude_garment=exclude_garment, session_ids=session_ids)
    return build_prior(stats, n_arms, kind, category, std_mode=std_mode)


def _mean(c: list[float]) -> float:
    return math.fsum(c) / len(c)


def _std(c: list[float]) -> float:
    if len(c) < 2:
        return 0.0
    m = _mean(c)
    return math.sqrt(math.fsum((x - m) ** 2 for x in c) / (len(c) - 1))
