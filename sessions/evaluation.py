"""A stored session's row of the paper's Table 1, read from the database (no motion): the garment, its
category, the prior, the number of MAB trials the session took, and its evaluation flings' statistics
(``core.evaluation``).  The evaluation flings themselves are run by ``core.runner.SessionRunner.
start_evaluation`` on a backend (``flinglab evaluate``, the console's Review screen)."""

from __future__ import annotations

from core.evaluation import EvaluationSummary, Table1Row
from core.runner import SessionConfig, SessionPlan
from sessions.store import Store


def stored_plan(store: Store, session_id: int) -> SessionPlan:
    """The session's plan as of its last committed trial."""
    info = store.get_session(session_id)
    config = SessionConfig.from_dict(info.config)
    with store.open_log(session_id, writer=False) as log:
        snapshot = log.latest_snapshot()
    if snapshot is None:
        return SessionPlan(config)
    return SessionPlan.from_state(config, snapshot["plan"])


def table1_row(store: Store, session_id: int) -> Table1Row:
    """The Table 1 row of ``session_id``: both actions' mean +- std and the Welch p once evaluated."""
    info = store.get_session(session_id)
    plan = stored_plan(store, session_id)
    prior = plan.config.prior
    kind = "uninformed" if prior is None else prior.kind
    summary = plan.evaluation.summary() if plan.evaluation is not None else EvaluationSummary(())
    return Table1Row(session=session_id, garment=info.garment, category=info.category, prior=kind,
                     mab_trials=plan.bandit.n_trials, summary=summary)
