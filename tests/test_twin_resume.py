"""A headless twin session (``python -m console.cli run --headless``) SIGKILLed at random points and
resumed each time ends with exactly the trial sequence — parameters and coverages — of the same session
run without interruption: every cycle's garment state comes from its trial seed (``core.runner``
``trial_seed``, ``robot.sim.world``), not from what the process that died had simulated.

The kill points are drawn from a generator with a fixed seed: after a drawn number of committed trials,
either while the next trial is in motion (its row RUNNING) or right after the commit."""

from __future__ import annotations

import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.protocols import TrialStatus
from sessions.store import Store

ROOT = Path(__file__).resolve().parents[1]
# A short MAB session on the real twin (full mesh, default physics): 4 bandit trials, then execution.
RUN = ["run", "--headless", "--garment", "towel-test", "--algorithm", "mab", "--mab-trials", "4",
       "--seed", "21"]


def _cli(db: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "console.cli", "--db", str(db), *RUN, *extra], cwd=ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _rows(db: Path) -> list[tuple[int, str]]:
    """Read-only peek at (idx, status) of every trial; [] before the schema exists."""
    if not db.exists():
        return []
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0) as con:
            return con.execute("SELECT idx, status FROM trials ORDER BY idx").fetchall()
    except sqlite3.Error:
        return []


def _kill_when(proc: subprocess.Popen, db: Path, done: int, in_motion: bool) -> None:
    """SIGKILL ``proc`` once ``done`` trials are committed (and, with ``in_motion``, the next one is
    running)."""
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline:
            rows = _rows(db)
            n_done = sum(1 for _, status in rows if status == "done")
            running = any(status == "running" for _, status in rows)
            if n_done >= done and (running or not in_motion):
                return
            if proc.poll() is not None:
                raise AssertionError(f"the session ended (rc {proc.returncode}) before the kill point "
                                     f"({done} trials, in motion {in_motion}): {proc.stderr.read()[-3000:]}")
            time.sleep(0.01)
        raise AssertionError(f"no kill point ({done} trials, in motion {in_motion}) within 300 s")
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()


def _sequence(db: Path) -> list[tuple]:
    with Store(db) as store:
        records = store.open_log(1, writer=False).records()
    return [(r.phase, r.arm, r.params, r.coverage) for r in records if r.status is TrialStatus.DONE]


@pytest.mark.slow
def test_sigkilled_and_resumed_twin_session_gives_the_uninterrupted_sequence(tmp_path):
    # The uninterrupted session runs beside the killed one (two processes, independent databases).
    ref_db = tmp_path / "reference.sqlite"
    ref = _cli(ref_db)
    db = tmp_path / "killed.sqlite"
    rng = random.Random(14)  # two kills mid-trial, one right after a commit
    # Kill points among the first 5 committed trials: the 4 MAB trials and the first execution fling
    # always exist (checked below), so they need not wait for the reference's length.
    points = sorted(rng.sample(range(1, 5), 3))
    kinds = [rng.random() < 0.7 for _ in points]  # mostly mid-trial, the harder case
    proc = _cli(db)
    for done, in_motion in zip(points, kinds, strict=True):
        _kill_when(proc, db, done, in_motion)
        proc = _cli(db, "--session", "1")
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    _, ref_err = ref.communicate(timeout=600)
    assert ref.returncode == 0, ref_err[-3000:]
    reference = _sequence(ref_db)
    assert len(reference) >= 6 and len({c for *_, c in reference}) == len(reference)
    statuses = [status for _, status in _rows(db)]
    # The kills in motion really came mid-trial; a kill meant for right after a commit may land after
    # the next trial has begun on a loaded machine (then it is one more mid-trial kill, also resumed).
    assert 1 <= sum(kinds) <= statuses.count("interrupted") <= len(kinds)
    assert _sequence(db) == reference
