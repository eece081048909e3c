"""Resume after real SIGKILLs: while planning, while the arm moves, while committing, and at random times.

Each test kills a child process that drives ``core.runner.SessionRunner`` on the synthetic executor and
sensor — forked from the test at fixed points, or a fresh ``python -m sessions.testing run`` at random
moments after given numbers of trials (waited for, not timed) — resumes it in a fresh interpreter, and
compares the final trial sequence with an uninterrupted in-process run of the same configuration and
seed.
"""

import copy
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.bandit import TrainingStopRule
from core.cem import CEMConfig
from core.protocols import FailureCode, Phase, TrialStatus
from core.runner import SessionConfig, SessionRunner
from sessions.store import Store
from sessions.testing import drive, fork_resume, synthetic_pair

ROOT = Path(__file__).resolve().parents[1]
CONFIG = SessionConfig(algorithm="mab+cem", stop=TrainingStopRule(max_trials=6),
                       cem=CEMConfig(samples=3, elites=2, iterations=1), cem_repeats=2,
                       execution={"rule": "zscore", "z": 1.0, "budget": 3}, seed=7)


def _key(r):
    return (r.phase, r.params, r.arm, r.status, r.coverage, r.failure)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run: every trial in order."""
    with Store(tmp_path_factory.mktemp("ref") / "ref.sqlite") as store:
        store.add_garment("synthetic", "towel")
        sid = store.create_session("synthetic", CONFIG, backend="synthetic")
        with store.open_log(sid) as log:
            drive(SessionRunner(CONFIG, *synthetic_pair(CONFIG.seed, [], move_s=0.0), log))
            records = log.records()
    # The scenario must exercise failures and every phase, or the comparison below proves little.
    assert {r.phase for r in records} == {Phase.MAB, Phase.CEM, Phase.MODEL, Phase.EXECUTION}
    assert any(r.status is TrialStatus.FAILED for r in records)
    return records


def _session(tmp_path):
    store = Store(tmp_path / "lab.sqlite")
    store.add_garment("synthetic", "towel")
    return store, store.create_session("synthetic", CONFIG, backend="synthetic")


def _child(store, sid, kill="", hold_at_end=False):
    command = [sys.executable, "-m", "sessions.testing", "run", str(store.path), str(sid), kill,
               *(["--hold-at-end"] if hold_at_end else [])]
    return subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _check_next_proposal(store, sid, reference):
    """Resume in this process: the runner's next proposal is the uninterrupted run's next action."""
    with store.open_log(sid, take_over=True) as log:
        runner = SessionRunner(CONFIG, *synthetic_pair(CONFIG.seed, log.records(), move_s=0.0), log)
        done = [r for r in log.records() if r.status is not TrialStatus.INTERRUPTED]
        assert [_key(r) for r in done] == [_key(r) for r in reference[:len(done)]]
        if len(done) < len(reference):
            proposal = copy.deepcopy(runner.plan).propose(copy.deepcopy(runner.rng))
            assert CONFIG.space.validate(proposal.params) == reference[len(done)].params
            assert proposal.arm == reference[len(done)].arm


def _check_kill(before, after, point):
    """Nothing committed is lost or changed; the trial in flight is RUNNING (or absent, if the kill came
    before its row was written)."""
    by_idx = {r.idx: r for r in after}
    for r in before:
        if r.status is TrialStatus.RUNNING:
            assert by_idx[r.idx].status is TrialStatus.INTERRUPTED  # marked by the process that resumed
            assert by_idx[r.idx].failure is FailureCode.INTERRUPTED
        else:
            assert by_idx[r.idx] == r
    running = [r for r in after if r.status is TrialStatus.RUNNING]
    if point == "begin":
        assert running == []
    else:
        assert [r.idx for r in running] == [after[-1].idx]


def _finish_and_compare(store, sid, reference, interrupted):
    if store.get_session(sid).status != "finished":  # (a timed kill may have come after the end)
        p = _child(store, sid)
        _, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
    records = store.open_log(sid, writer=False).records()
    assert [r.idx for r in records] == list(range(len(records)))  # no index lost or used twice
    assert sorted(r.idx for r in records if r.status is TrialStatus.INTERRUPTED) == sorted(interrupted)
    done = [r for r in records if r.status is not TrialStatus.INTERRUPTED]
    assert [_key(r) for r in done] == [_key(r) for r in reference]
    assert store.get_session(sid).status == "finished"


@pytest.mark.slow
def test_sigkill_at_each_point_then_resume_gives_the_uninterrupted_sequence(tmp_path, reference):
    store, sid = _session(tmp_path)
    interrupted, phases_hit = [], set()
    kills = ["begin:3", "plan:2", "move:2", "measure:3", "commit:2", "commit:4", "move:3", "plan:1"]
    log = store.open_log(sid, writer=False)
    for spec in kills:
        before = log.records()
        assert fork_resume(str(store.path), sid, spec) == -signal.SIGKILL, spec
        after = log.records()
        _check_kill(before, after, spec.split(":")[0])
        if not spec.startswith("begin"):
            interrupted.append(after[-1].idx)
            phases_hit.add(after[-1].phase)
        _check_next_proposal(store, sid, reference)
    assert phases_hit == {Phase.MAB, Phase.CEM}
    _finish_and_compare(store, sid, reference, interrupted)


def _finished_trials(log) -> int:
    return sum(r.status in (TrialStatus.DONE, TrialStatus.FAILED) for r in log.records())


@pytest.mark.slow
def test_sigkill_at_random_times_then_resume_gives_the_uninterrupted_sequence(tmp_path, reference):
    """Four kills, each at a random moment (up to two trials' time) after a random number of trials has
    been committed — the numbers drawn in advance, the trials waited for: however loaded the machine,
    every kill lands in the session, and wherever the child is then (inside SQLite, the learner, a
    sleep), nothing committed is lost."""
    store, sid = _session(tmp_path)
    rng = random.Random(2026)
    log = store.open_log(sid, writer=False)
    after = sorted(rng.sample(range(len(reference) - 1), 4))
    for n in after:
        p = _child(store, sid, hold_at_end=True)
        assert p.stdout.readline().strip() == "started", p.stderr.read()
        deadline = time.monotonic() + 60
        while _finished_trials(log) < n and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        assert p.poll() is None, f"the run ended before {n} trials: {p.stderr.read()}"
        assert _finished_trials(log) >= n, f"fewer than {n} trials within 60 s"
        time.sleep(rng.uniform(0.0, 0.04))  # SyntheticExecutor: 0.02 s per trial
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
        assert p.returncode == -signal.SIGKILL  # held at the end at the latest: never finished
        assert store.get_session(sid).status != "finished"
    records = log.records()
    interrupted = [r.idx for r in records if r.status in (TrialStatus.RUNNING, TrialStatus.INTERRUPTED)]
    _finish_and_compare(store, sid, reference, interrupted)
