"""Bad files and bad places: a database locked by another program, a read-only directory, a full disk.
Each gives an error naming the file and the cause, and loses nothing committed.  (Corrupt, foreign and
newer files: tests/test_sessions_store.py.)"""

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2  # noqa: F401  -- loaded before forking: the unprivileged child may not read site-packages
import numpy as np
import pytest

from core.params import ParamSpace
from core.protocols import Phase, TrialRecord, TrialStatus
from sessions.errors import DatabaseBusy, DiskFull, ReadOnlyDatabase
from sessions.store import Store

ROOT = Path(__file__).resolve().parents[1]
CONFIG = {"algorithm": "mab", "space": ParamSpace.paper().to_dict()}
NOBODY = 65534


def _trial(idx, done=False):
    r = TrialRecord(idx, Phase.MAB, {"v23_max": 2.25, "p3_y": 0.6}, arm=1)
    if done:
        r.status, r.coverage = TrialStatus.DONE, 0.5 + idx / 100
    return r


def _store_with_trials(path, n=3):
    store = Store(path)
    store.add_garment("towel-1", "towel")
    sid = store.create_session("towel-1", CONFIG, backend="twin")
    log = store.open_log(sid)
    log.commit_initial({"n": 0})
    for i in range(n):
        log.begin(_trial(i))
        log.commit(_trial(i, done=True), {"n": i + 1})
    return store, sid, log


def _committed(path, sid):
    with Store(path) as s:
        return [(r.idx, r.status, r.coverage) for r in s.open_log(sid, writer=False).records()]


def _hold_exclusive(path):
    p = subprocess.Popen([sys.executable, "-m", "sessions.testing", "hold-exclusive", str(path)], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready", p.stderr.read()
    return p


def test_file_locked_by_another_program_gives_busy_error_then_works(tmp_path):
    path = tmp_path / "lab.sqlite"
    store, sid, log = _store_with_trials(path)
    log.begin(_trial(3))
    other = _hold_exclusive(path)
    try:
        with pytest.raises(DatabaseBusy) as err:
            Store(path, busy_timeout_s=0.2)
        assert str(path) in str(err.value) and "another program holds a lock" in str(err.value)
        store.db.execute("PRAGMA busy_timeout = 200")
        with pytest.raises(DatabaseBusy, match="cannot commit trial 3 to"):
            log.commit(_trial(3, done=True), {"n": 4})
    finally:
        other.send_signal(signal.SIGKILL)
        other.wait()
    log.commit(_trial(3, done=True), {"n": 4})  # the same commit, once the other program let go
    assert [c[0] for c in _committed(path, sid)] == [0, 1, 2, 3]
    assert log.latest_snapshot() == {"n": 4}
    log.close()
    store.close()


def test_full_disk_rolls_back_the_commit_and_keeps_what_was_committed(tmp_path):
    path = tmp_path / "lab.sqlite"
    store, sid, log = _store_with_trials(path)
    log.begin(_trial(3))
    pages = store.db.execute("PRAGMA page_count").fetchone()[0]
    store.db.execute(f"PRAGMA max_page_count = {pages}")  # this connection's database cannot grow
    with pytest.raises(DiskFull) as err:
        log.commit(_trial(3, done=True), {"n": 4, "history": list(range(20000))})
    msg = str(err.value)
    assert str(path) in msg and "full" in msg and "rolled back" in msg
    assert _committed(path, sid) == [(0, TrialStatus.DONE, 0.5), (1, TrialStatus.DONE, 0.51),
                                     (2, TrialStatus.DONE, 0.52), (3, TrialStatus.RUNNING, None)]
    assert log.latest_snapshot() == {"n": 3}
    store.db.execute("PRAGMA max_page_count = 1073741823")  # space freed: the retry goes through
    log.commit(_trial(3, done=True), {"n": 4, "history": list(range(20000))})
    assert _committed(path, sid)[-1] == (3, TrialStatus.DONE, 0.53)
    log.close()
    store.close()


def test_not_a_directory_for_the_data_dir_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ReadOnlyDatabase, match="cannot create the data directory"):
        Store(blocker / "sub" / "lab.sqlite")


# -- read-only places -----------------------------------------------------------------------------
@pytest.fixture
def shared_dir():
    """A directory another user can reach (pytest's tmp_path is private to root)."""
    d = Path(tempfile.mkdtemp(prefix="flinglab-ro-"))
    d.chmod(0o755)
    yield d
    for p in [d, *d.rglob("*")]:
        if p.is_dir():
            p.chmod(0o755)
    shutil.rmtree(d)


def _in_unprivileged_child(fn):
    """Run ``fn()`` in a forked child that cannot override file permissions (as root: setuid nobody),
    and return what it returned, or the exception's type name and message."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never returns into pytest
        try:
            os.close(r)
            if os.geteuid() == 0:
                os.setgroups([])
                os.setgid(NOBODY)
                os.setuid(NOBODY)
            try:
                out = {"ok": fn()}
            except Exception as exc:
                out = {"error": type(exc).__name__, "message": str(exc)}
            os.write(w, json.dumps(out, default=str).encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r) as fh:
        data = fh.read()
    os.waitpid(pid, 0)
    return json.loads(data)


def _give_to_child(path):
    if os.geteuid() == 0:
        os.chown(path, NOBODY, NOBODY)


def test_new_database_in_read_only_directory(shared_dir):
    ro = shared_dir / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    out = _in_unprivileged_child(lambda: Store(ro / "lab.sqlite").path)
    assert out["error"] == "ReadOnlyDatabase", out
    assert str(ro / "lab.sqlite") in out["message"] and f"its directory {ro} is read-only" in out["message"]
    assert list(ro.iterdir()) == []


def test_existing_database_in_read_only_directory_is_refused_and_intact(shared_dir):
    path = shared_dir / "lab.sqlite"
    store, sid, log = _store_with_trials(path)
    log.close()
    store.close()
    for p in shared_dir.rglob("*"):
        _give_to_child(p)  # the child owns the file; only the directory is read-only
    before = _committed(path, sid)
    shared_dir.chmod(0o555)
    out = _in_unprivileged_child(lambda: Store(path).list_sessions())
    assert out["error"] == "ReadOnlyDatabase", out
    assert str(path) in out["message"] and f"its directory {shared_dir} is read-only" in out["message"]
    shared_dir.chmod(0o755)
    assert _committed(path, sid) == before
    path.chmod(0o444)  # now the file itself
    out = _in_unprivileged_child(lambda: Store(path).list_sessions())
    assert out["error"] == "ReadOnlyDatabase" and "the file is read-only" in out["message"], out
    path.chmod(0o644)
    assert _committed(path, sid) == before


def test_read_only_image_folder_fails_the_commit_before_anything_is_written(shared_dir):
    path = shared_dir / "lab.sqlite"
    store, sid, log = _store_with_trials(path)
    log.begin(_trial(3))
    log.close()
    store.close()
    for p in [shared_dir, *shared_dir.rglob("*")]:
        _give_to_child(p)
    images = shared_dir / "lab-data" / "images"
    images.mkdir(parents=True)
    images.chmod(0o555)
    if os.geteuid() == 0:
        os.chown(images, 0, 0)  # owned by root: the child cannot write there

    def commit_with_image():
        with Store(path) as s, s.open_log(sid, take_over=True) as lg:
            lg.commit(_trial(3, done=True), {"n": 4}, images={"frame": np.zeros((8, 8, 3), np.uint8)})

    out = _in_unprivileged_child(commit_with_image)
    assert out["error"] == "ReadOnlyDatabase", out
    assert "trial-00003-frame.png" in out["message"] and "permission denied" in out["message"]
    assert _committed(path, sid)[-1] == (3, TrialStatus.RUNNING, None)
    assert not any(stat.S_ISREG(p.stat().st_mode) for p in images.rglob("*"))
