"""The single-writer lock, with a real second process: refusal names the holder; a dead holder's lock is
stale and can be taken over deliberately."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from core.params import ParamSpace
from core.protocols import Phase, TrialRecord
from sessions.lock import LockHolder, SessionLocked
from sessions.store import Store

ROOT = Path(__file__).resolve().parents[1]
CONFIG = {"algorithm": "mab", "space": ParamSpace.paper().to_dict()}


@pytest.fixture
def session(tmp_path):
    store = Store(tmp_path / "lab.sqlite")
    store.add_garment("towel-1", "towel")
    yield store, store.create_session("towel-1", CONFIG, backend="twin")
    store.close()


def _holder(store, sid):
    p = subprocess.Popen([sys.executable, "-m", "sessions.testing", "hold-lock", str(store.path), str(sid)],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline().strip()
    assert line == "ready", p.stderr.read()
    return p


def test_second_process_is_refused_with_the_holder_named_then_stale_lock_taken_over(session):
    store, sid = session
    t0 = time.time()
    child = _holder(store, sid)
    try:
        with pytest.raises(SessionLocked) as err:
            store.open_log(sid)
        e = err.value
        assert not e.stale and e.holder.pid == child.pid and e.holder.host == socket.gethostname()
        assert t0 - 1 <= e.holder.since <= time.time()
        msg = str(e)
        assert f"pid {child.pid}" in msg and socket.gethostname() in msg and " UTC " in msg
        assert str(store.path) in msg and f"session {sid}" in msg
        words = e.for_operator()
        assert words.startswith(f"Session {sid} is open in another console: process {child.pid} on this "
                                "computer, since ") and "close it there first" in words
        with pytest.raises(SessionLocked) as again:  # take_over does not break a live lock
            store.open_log(sid, take_over=True)
        assert not again.value.stale
        assert store.open_log(sid, writer=False).records() == []  # reading is always allowed
        info = store.get_session(sid)
        assert info.holder.pid == child.pid and info.lock_state == "held"
        assert info.display_status == "running" and not info.needs_resume
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    # The holder died without cleaning up: its row remains, but the OS lock is free.
    with pytest.raises(SessionLocked) as err:
        store.open_log(sid)
    assert err.value.stale and err.value.holder.pid == child.pid
    assert "no longer running" in str(err.value) and "take_over=True" in str(err.value)
    words = err.value.for_operator()
    assert words.startswith(f"Session {sid} was left open by a console that is no longer running (process "
                            f"{child.pid} on this computer, since ")
    assert "records that trial as interrupted" in words and "take_over" not in words
    info = store.get_session(sid)
    assert (info.lock_state, info.display_status, info.needs_resume) == ("stale", "interrupted", True)
    log = store.open_log(sid, take_over=True)
    assert store.get_session(sid).holder.pid == os.getpid()
    log.begin(TrialRecord(0, Phase.MAB, {"v23_max": 2.25}))
    log.close()
    info = store.get_session(sid)
    assert info.holder is None and info.lock_state == "free" and info.display_status == "paused"
    store.open_log(sid).close()  # a clean close leaves nothing stale


def test_second_writer_in_the_same_process_is_refused_too(session):
    store, sid = session
    log = store.open_log(sid)
    other = Store(store.path)
    with pytest.raises(SessionLocked) as err:
        other.open_log(sid)
    assert err.value.holder.pid == os.getpid() and not err.value.stale
    log.close()
    other.open_log(sid).close()
    other.close()


def test_other_sessions_are_not_blocked(session):
    store, sid = session
    sid2 = store.create_session("towel-1", CONFIG, backend="twin")
    child = _holder(store, sid)
    try:
        with store.open_log(sid2) as log:
            log.commit_initial({})
        assert store.get_session(sid2).status == "paused"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()


@pytest.mark.slow
def test_probing_the_lock_state_never_makes_an_opener_fail(session):
    store, sid = session
    stop, probing = threading.Event(), threading.Event()
    states = set()

    def probe():
        reader = Store(store.path)
        while not stop.is_set():
            states.add(reader.get_session(sid).lock_state)
            probing.set()
        reader.close()
    t = threading.Thread(target=probe)
    t.start()
    try:
        assert probing.wait(10), "the probe never read the session"
        for _ in range(60):
            store.open_log(sid).close()
    finally:
        stop.set()
        t.join()
    assert states <= {"held", "free"} and "held" in states


def test_a_lock_left_on_another_host_asks_the_operator_to_check_there(tmp_path):
    left = LockHolder("lab-pc-2", 4242, time.time() - 3600)
    e = SessionLocked("…", tmp_path / "lab.sqlite", 5, left, stale=True)
    words = e.for_operator()
    assert words.startswith("Session 5 was left open by a console on host lab-pc-2 (process 4242, since ")
    assert "(60 min ago)" in words and "make sure no console on lab-pc-2 has this session open" in words
