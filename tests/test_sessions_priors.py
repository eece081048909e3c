"""The prior library: which trials count, per-garment per-arm statistics, and the priors they build."""

import math

import pytest

from core.bandit import ArmPrior
from core.params import ParamSpace
from core.priors import ArmStats, build_prior
from core.protocols import FailureCode, Phase, TrialRecord, TrialStatus
from sessions.priors import arm_stats, prior_for, stats_by_category
from sessions.store import Store

GRID16 = {"algorithm": "mab+cem", "space": ParamSpace.paper().to_dict()}
GRID81 = {"algorithm": "mab", "space": ParamSpace.paper(cells=3).to_dict()}


def _session(store, garment, trials, status="finished", config=GRID16):
    """``trials``: (phase, arm, coverage, kind) with kind "ok", "invalid" or "failed"."""
    sid = store.create_session(garment, config, backend="twin")
    with store.open_log(sid) as log:
        log.commit_initial({})
        for idx, (phase, arm, coverage, kind) in enumerate(trials):
            r = TrialRecord(idx, phase, {"v23_max": 2.25}, arm=arm)
            log.begin(r)
            if kind == "failed":
                r.status, r.failure = TrialStatus.FAILED, FailureCode.PROTECTIVE_STOP
            else:
                r.status, r.coverage = TrialStatus.DONE, coverage
                r.invalid = kind == "invalid"
            log.commit(r, {})
        log.set_status(status)
    return sid


@pytest.fixture
def library(tmp_path):
    store = Store(tmp_path / "lab.sqlite")
    for name, cat, role in [("towel-1", "towel", "train"), ("towel-2", "towel", "train"),
                            ("jeans-1", "jeans", "train"), ("towel-test", "towel", "test")]:
        store.add_garment(name, cat, role)
    mab, cem = Phase.MAB, Phase.CEM
    _session(store, "towel-1", [(mab, 0, 0.6, "ok"), (mab, 0, 0.7, "ok"), (mab, 3, 0.5, "ok"),
                                (mab, 3, 0.99, "invalid"), (mab, 3, None, "failed"), (cem, 3, 0.95, "ok")])
    _session(store, "towel-1", [(mab, 0, 0.8, "ok")])  # a second session on the same garment: pooled
    _session(store, "towel-2", [(mab, 0, 0.4, "ok"), (mab, 5, 0.65, "ok")])
    _session(store, "jeans-1", [(mab, 0, 0.3, "ok"), (mab, 0, 0.35, "ok")])
    _session(store, "towel-2", [(mab, 0, 0.01, "ok")], status="aborted")  # not finished: left out
    _session(store, "towel-test", [(mab, 0, 0.02, "ok")])  # a test garment: left out
    _session(store, "jeans-1", [(mab, 40, 0.9, "ok")], config=GRID81)  # another grid
    yield store
    store.close()


def test_arm_stats_count_only_valid_mab_trials_of_finished_training_sessions(library):
    stats = arm_stats(library, n_arms=16)
    assert [(s.garment, s.arm, s.n) for s in stats] == [
        ("jeans-1", 0, 2), ("towel-1", 0, 3), ("towel-1", 3, 1), ("towel-2", 0, 1), ("towel-2", 5, 1)]
    by = {(s.garment, s.arm): s for s in stats}
    assert by[("towel-1", 0)].mean == pytest.approx(0.7)
    assert by[("towel-1", 0)].std == pytest.approx(0.1)  # sample std of 0.6, 0.7, 0.8
    assert by[("jeans-1", 0)].std == pytest.approx(math.sqrt(0.05**2 / 2))
    assert (by[("towel-1", 3)].mean, by[("towel-1", 3)].std) == (0.5, 0.0)
    assert all(isinstance(s, ArmStats) and s.category == ("jeans" if s.garment == "jeans-1" else "towel")
               for s in stats)
    # Without the grid filter, the 81-arm session's record shows up; with it, only 16-arm records.
    assert ("jeans-1", 40) in {(s.garment, s.arm) for s in arm_stats(library)}
    assert [s.garment for s in arm_stats(library, n_arms=16, exclude_garment="towel-1")] == [
        "jeans-1", "towel-2", "towel-2"]


def test_listed_by_category_and_fed_to_build_prior(library):
    cats = stats_by_category(library, n_arms=16)
    assert sorted(cats) == ["jeans", "towel"]
    assert {s.garment for s in cats["towel"]} == {"towel-1", "towel-2"}
    stats = arm_stats(library, n_arms=16)
    assert prior_for(library, 16, "all") == build_prior(stats, 16, "all")
    towel = prior_for(library, 16, "category", "towel")
    assert towel == build_prior(stats, 16, "category", "towel")
    assert towel.kind == "category" and towel.mean[0] == pytest.approx((0.7 + 0.4) / 2)
    assert towel.mean[1] == 0.5 and towel.std[1] == 1.0  # no data on arm 1: uninformed
    assert prior_for(library, 16, "uninformed") == ArmPrior.uninformed(16)
    with pytest.raises(ValueError, match="no training records for category 'dress'"):
        prior_for(library, 16, "category", "dress")


def test_an_evaluation_of_a_finished_session_keeps_it_in_the_prior_library(tmp_path):
    """Table 1's evaluation trials are appended to a finished training session: while they run, when
    the operator pauses them, and after a run that died mid-evaluation, the session is still finished
    and its MAB trials still build the priors."""
    from console.session import OpenSession
    from core.runner import SessionConfig, SessionRunner
    from sessions.testing import drive, synthetic_pair

    config = SessionConfig.training(n_trials=6)  # the paper's 16-arm grid
    with Store(tmp_path / "lab.sqlite") as store:
        store.add_garment("towel-1", "towel", "train")
        sid = store.create_session("towel-1", config, backend="twin")
        with store.open_log(sid) as log:
            drive(SessionRunner(config, *synthetic_pair(0, [], move_s=0.0), log))
            log.set_status("finished", "learning done")
        learned = arm_stats(store, n_arms=16)
        assert sum(s.n for s in learned) >= 1

        def evaluation_run():
            log = store.open_log(sid, evaluate=True)
            session = OpenSession(sid, "towel-1", None, log)
            session.runner = SessionRunner(config, *synthetic_pair(0, log.records(), move_s=0.0), log,
                                           on_event=session.on_event)
            return session

        session = evaluation_run()
        session.start_evaluation(("final",), 3)
        assert session.evaluating
        session.step()
        session.pause()
        session.step()  # the pause takes effect between trials
        assert store.get_session(sid).status == "finished"
        assert arm_stats(store, n_arms=16) == learned  # evaluation trials are no arm statistics
        session.resume()
        session.step()
        assert store.get_session(sid).status == "finished"
        session.log.close()  # the console died mid-evaluation: nothing else was written
        assert store.get_session(sid).status == "finished" and arm_stats(store, n_arms=16) == learned

        session = evaluation_run()  # evaluated again: the evaluation goes on to its end
        session.start_evaluation(("final",), 3)
        while not session.runner.finished:
            if session.runner.paused:  # a failed fling pauses for a person
                session.resume()
            session.step()
        session.close()
        info = store.get_session(sid)
        assert info.status == "finished" and arm_stats(store, n_arms=16) == learned
        done = [r for r in store.open_log(sid, writer=False).records() if r.phase is Phase.EVALUATION]
        assert len(done) == 3
