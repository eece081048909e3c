"""The session store: schema and its version, pragmas, trial log round trips, atomic commits, threads."""

import hashlib
import json
import sqlite3
import threading

import cv2
import numpy as np
import pytest

from core.params import ParamSpace
from core.protocols import FailureCode, Phase, TrialLog, TrialRecord, TrialStatus
from sessions.errors import NotADatabase, ReadOnlyLog, SchemaTooNew, StoreError
from sessions.schema import APPLICATION_ID, SCHEMA_VERSION
from sessions.store import Store

CONFIG = {"algorithm": "mab", "space": ParamSpace.paper().to_dict(), "prior": {"kind": "all"}, "seed": 3}


@pytest.fixture
def store(tmp_path):
    s = Store(tmp_path / "lab.sqlite")
    s.add_garment("towel-1", "towel", "train", notes="blue")
    yield s
    s.close()


def _record(idx, **kw):
    base = dict(idx=idx, phase=Phase.MAB, params={"v23_max": 2.25, "p3_y": 0.5875 + idx * 1e-3}, arm=idx % 16)
    base.update(kw)
    return TrialRecord(**base)


def _done(idx, coverage=0.6, **kw):
    return _record(idx, status=TrialStatus.DONE, coverage=coverage, started_at=100.0 + idx,
                   finished_at=145.0 + idx, durations_s={"fling": 3.25, "settle": 1.5}, **kw)


def test_new_database_records_schema_version_and_application_id(tmp_path):
    path = tmp_path / "new.sqlite"
    Store(path).close()
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert conn.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert {"garments", "calibrations", "sessions", "trials", "snapshots", "session_locks"} <= tables
    conn.close()
    Store(path).close()  # reopening an up-to-date database migrates nothing and works


def test_every_connection_uses_wal_and_full_sync_also_in_other_threads(store):
    seen, conns = [], []

    def probe():
        db = store.db
        conns.append(db.conn)
        seen.append((db.execute("PRAGMA journal_mode").fetchone()[0],
                     db.execute("PRAGMA synchronous").fetchone()[0],
                     db.execute("PRAGMA foreign_keys").fetchone()[0]))
    probe()
    t = threading.Thread(target=probe)
    t.start()
    t.join()
    assert seen == [("wal", 2, 1), ("wal", 2, 1)]  # synchronous 2 = FULL
    assert conns[0] is not conns[1]  # the worker got a connection of its own


def test_newer_schema_is_refused_and_file_left_untouched(tmp_path):
    path = tmp_path / "future.sqlite"
    Store(path).close()
    conn = sqlite3.connect(path)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 4}")
    conn.commit()
    conn.execute("PRAGMA journal_mode = DELETE")  # a newer FlingLab might not use WAL: we must not switch it
    conn.close()
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    with pytest.raises(SchemaTooNew) as err:
        Store(path)
    msg = str(err.value)
    assert str(path) in msg and f"schema version {SCHEMA_VERSION + 4}" in msg and "not modified" in msg
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["future.sqlite"]  # no -wal / -shm created


def test_not_a_database_and_foreign_database_are_refused_untouched(tmp_path):
    junk = tmp_path / "notes.sqlite"
    junk.write_bytes(b"these are my lab notes, not a database\n" * 20)
    with pytest.raises(NotADatabase, match="not a SQLite database") as err:
        Store(junk)
    assert str(junk) in str(err.value)
    assert junk.read_bytes() == b"these are my lab notes, not a database\n" * 20

    other = tmp_path / "other.sqlite"
    conn = sqlite3.connect(other)
    conn.execute("CREATE TABLE invoices (id INTEGER PRIMARY KEY, amount REAL)")
    conn.commit()
    conn.close()
    before = other.read_bytes()
    with pytest.raises(NotADatabase, match=r"not a FlingLab one.*invoices"):
        Store(other)
    assert other.read_bytes() == before


def test_damaged_database_is_refused_with_the_cause(tmp_path):
    path = tmp_path / "damaged.sqlite"
    with Store(path) as s:
        s.add_garment("g", "towel")
        sid = s.create_session("g", CONFIG, backend="twin")
        with s.open_log(sid) as log:
            log.commit_initial({"x": list(range(3000))})  # a few pages of data to damage
            for i in range(20):
                log.commit(_done(i), {"x": list(range(500))})
    conn = sqlite3.connect(path)
    conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    page = conn.execute("PRAGMA page_size").fetchone()[0]
    conn.close()
    data = bytearray(path.read_bytes())
    data[2 * page: 4 * page] = b"\xa5" * (2 * page)  # scribble over two b-tree pages
    path.write_bytes(bytes(data))
    with pytest.raises(NotADatabase) as err:
        Store(path)
    assert str(path) in str(err.value) and ("damaged" in str(err.value) or "malformed" in str(err.value))


def test_trial_log_round_trip_is_exact_and_replay_idempotent(store):
    assert isinstance(store.open_log(store.create_session("towel-1", CONFIG, backend="twin"), writer=False),
                      TrialLog)
    sid = store.create_session("towel-1", CONFIG, backend="twin", operator="ana", grasp_point="corner")
    with store.open_log(sid) as log:
        assert log.records() == [] and log.latest_snapshot() is None
        log.commit_initial({"rng": {"state": 2**100 + 7}, "mean": [0.5] * 16})
        rec = _record(0)
        log.begin(rec)
        assert [r.status for r in log.records()] == [TrialStatus.RUNNING]
        done = _done(0, coverage=0.1 + 0.2, warnings=("glare", "blob touches edge"), note="n")
        log.commit(done, {"n": 1, "f": 0.1 + 0.2})
        failed = _record(1, status=TrialStatus.FAILED, failure=FailureCode.PROTECTIVE_STOP, message="stop")
        log.begin(_record(1))
        log.commit(failed, {"n": 1, "f": 0.3})
        assert log.records() == [done, failed]
        # A replay of the same commit replaces the row: still two trials, same content.
        log.commit(done, {"n": 1, "f": 0.1 + 0.2})
        assert log.records() == [done, failed]
        # A correction re-commits the same idx with new content and a new snapshot.
        corrected = _done(0, coverage=0.42, invalid=True, invalid_reason="garment slipped")
        log.commit(corrected, {"n": 0})
        assert log.records()[0] == corrected and not log.records()[0].counts
        assert log.latest_snapshot() == {"n": 1, "f": 0.3}
        assert log.latest_snapshot(before_idx=1) == {"n": 0}
        assert log.latest_snapshot(before_idx=0) == {"rng": {"state": 2**100 + 7}, "mean": [0.5] * 16}
        with pytest.raises(StoreError, match="already has its initial snapshot"):
            log.commit_initial({})
        with pytest.raises(StoreError, match="already recorded as done"):
            log.begin(_record(0))
    conn = sqlite3.connect(store.path)
    assert conn.execute("SELECT count(*) FROM trials WHERE session_id = ?", [sid]).fetchone()[0] == 2


def test_numpy_values_in_snapshots_become_plain_json(store):
    sid = store.create_session("towel-1", CONFIG, backend="twin")
    with store.open_log(sid) as log:
        log.commit_initial({"n": np.arange(3), "x": np.float64(0.25), "k": np.int64(4)})
        assert log.latest_snapshot() == {"n": [0, 1, 2], "x": 0.25, "k": 4}
        with pytest.raises(TypeError, match="cannot store a object"):
            log.commit(_done(0), {"bad": object()})
        assert log.records() == []  # nothing half-written


def test_commit_is_one_transaction(store):
    sid = store.create_session("towel-1", CONFIG, backend="twin")
    with store.open_log(sid) as log:
        log.commit_initial({})
        log.begin(_record(0))
        log.commit(_done(0), {"after": 0})
        log.begin(_record(1))
        # Make the snapshot insert of trial 1 fail inside the transaction: the trial row must roll back too.
        store.db.execute("CREATE TEMP TRIGGER boom BEFORE INSERT ON main.snapshots WHEN NEW.idx = 1 "
                         "BEGIN SELECT RAISE(ABORT, 'injected failure'); END")
        with pytest.raises(StoreError, match="injected failure") as err:
            log.commit(_done(1, coverage=0.9), {"after": 1})
        assert f"commit trial 1 to {store.path}" in str(err.value)
        assert [(r.idx, r.status) for r in log.records()] == [(0, TrialStatus.DONE), (1, TrialStatus.RUNNING)]
        assert log.latest_snapshot() == {"after": 0}
        assert log.mark_interrupted() == [1]
        (r1,) = log.records()[1:]
        assert r1.status is TrialStatus.INTERRUPTED and r1.failure is FailureCode.INTERRUPTED
        assert log.mark_interrupted() == []


def test_log_made_in_one_thread_is_used_from_another(store):
    sid = store.create_session("towel-1", CONFIG, backend="twin")
    log = store.open_log(sid)
    errors = []

    def worker():
        try:
            log.commit_initial({"w": 1})
            for i in range(5):
                log.begin(_record(i))
                log.commit(_done(i), {"i": i})
        except Exception as exc:  # surfaced below
            errors.append(exc)
    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert errors == []
    assert [r.idx for r in log.records()] == [0, 1, 2, 3, 4] and log.latest_snapshot() == {"i": 4}
    log.close()


def test_images_are_png_files_referenced_relative_to_the_database(store):
    sid = store.create_session("towel-1", CONFIG, backend="twin")
    frame = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    mask = np.zeros((48, 64), np.uint8)
    mask[10:30, 5:50] = 255
    with store.open_log(sid) as log:
        log.begin(_record(0))
        log.commit(_done(0), {}, images={"frame": frame, "mask": mask})
        row = store.db.execute("SELECT frame_path, mask_path FROM trials").fetchone()
        assert row == ("lab-data/images/session-0001/trial-00000-frame.png",
                       "lab-data/images/session-0001/trial-00000-mask.png")
        paths = log.image_paths(0)
        assert np.array_equal(cv2.imread(str(paths["frame"]), cv2.IMREAD_UNCHANGED), frame)
        assert np.array_equal(cv2.imread(str(paths["mask"]), cv2.IMREAD_UNCHANGED), mask)
        log.commit(_done(0, note="re-committed without images"), {})  # keeps the stored paths
        assert log.image_paths(0) == paths
        assert not list(paths["frame"].parent.glob(".*tmp"))
        with pytest.raises(ValueError, match="expected a uint8 image"):
            log.commit(_done(1), {}, images={"frame": frame.astype(np.float32)})
        with pytest.raises(ValueError, match="unknown image kind"):
            log.commit(_done(1), {}, images={"depth": mask})
        assert [r.idx for r in log.records()] == [0]


def test_read_only_log_refuses_writes_and_sessions_list_progress(store):
    sid = store.create_session("towel-1", CONFIG, backend="ur5", operator="bo")
    with store.open_log(sid) as log:
        log.commit_initial({})
        for i, cov in enumerate([0.5, 0.7, None]):
            log.begin(_record(i))
            if cov is not None:
                log.commit(_done(i, coverage=cov), {})
        log.commit(_done(1, coverage=0.7, invalid=True, invalid_reason="dropped"), {})
        info = store.get_session(sid)
        assert (info.status, info.n_trials, info.n_counted, info.n_invalid, info.n_running) == (
            "running", 3, 1, 1, 1)
        assert info.best_coverage == 0.5 and info.holder.pid > 0 and info.prior_kind == "all"
        assert info.n_arms == 16 and info.config == CONFIG and info.algorithm == "mab"
    reader = store.open_log(sid, writer=False)
    with pytest.raises(ReadOnlyLog, match="read-only"):
        reader.begin(_record(3))
    assert len(reader.records()) == 3
    info = store.list_sessions(garment="towel-1")[0]
    assert info.status == "paused" and info.holder is None and info.needs_resume
    store.set_session_status(sid, "finished", "stop rule met")
    # A single statement outside db.atomic() commits by itself (sqlite-utils 4): another connection sees it.
    other = sqlite3.connect(store.path)
    assert other.execute("SELECT status, status_reason FROM sessions WHERE id = ?", [sid]).fetchone() == (
        "finished", "stop rule met")
    other.close()
    with pytest.raises(StoreError, match="is finished"):
        store.open_log(sid)
    assert store.get_session(sid).finished_at is not None


def test_garments_and_calibrations(store):
    with pytest.raises(ValueError, match="role must be one of train, test"):
        store.add_garment("x", "towel", "validation")
    with pytest.raises(ValueError, match="already exists"):
        store.add_garment("towel-1", "towel")
    store.add_garment("jeans-test", "jeans", "test")
    assert [g.name for g in store.list_garments(role="test")] == ["jeans-test"]
    cal = {"garment": "towel-1", "ranges": [{"h_lo": 100, "h_hi": 130, "s_lo": 80, "s_hi": 255, "v_lo": 40,
                                             "v_hi": 255}], "reference_area_px": 51234.0,
           "reference_area_mm2": None}
    frame = np.full((20, 30, 3), 90, np.uint8)
    c = store.add_calibration("towel-1", cal, table_region={"corners": [[0, 0], [29, 0], [29, 19]]},
                              frame=frame, quality=0.93)
    again = store.latest_calibration("towel-1")
    assert again == c and c.data == cal and c.hsv_ranges == cal["ranges"]
    assert (c.reference_area, c.reference_unit, c.quality) == (51234.0, "px", 0.93)
    assert np.array_equal(cv2.imread(str(c.frame_path)), frame)
    sid = store.create_session("towel-1", CONFIG, backend="twin", calibration_id=c.id)
    assert store.get_session(sid).calibration_id == c.id
    assert json.loads(store.db.execute("SELECT table_region FROM calibrations").fetchone()[0])["corners"]


def test_migrations_go_forward_in_one_transaction_and_keep_data(tmp_path, monkeypatch):
    import sessions.schema as schema

    path = tmp_path / "old.sqlite"
    with Store(path) as s:
        s.add_garment("towel-1", "towel")
    v = schema.SCHEMA_VERSION
    broken = (v + 1, "a migration that fails half-way", (
        "ALTER TABLE garments ADD COLUMN colour TEXT", "INSERT INTO no_such_table VALUES (1)"))
    monkeypatch.setattr(schema, "MIGRATIONS", (*schema.MIGRATIONS, broken))
    monkeypatch.setattr(schema, "SCHEMA_VERSION", v + 1)
    with pytest.raises(StoreError, match="no such table"):
        Store(path)
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == v  # rolled back as a whole
    assert "colour" not in {r[1] for r in conn.execute("PRAGMA table_info(garments)")}
    conn.close()
    good = (v + 1, "garment colour", ("ALTER TABLE garments ADD COLUMN colour TEXT NOT NULL DEFAULT ''",))
    monkeypatch.setattr(schema, "MIGRATIONS", (*schema.MIGRATIONS[:-1], good))
    with Store(path) as s:
        assert s.schema_version == v + 1 and s.get_garment("towel-1").name == "towel-1"
    monkeypatch.setattr(schema, "MIGRATIONS", schema.MIGRATIONS[:-1])
    monkeypatch.setattr(schema, "SCHEMA_VERSION", v)
    with pytest.raises(SchemaTooNew):  # and the older code refuses it again, never migrating backwards
        Store(path)


def test_boolean_masks_are_stored_as_0_255(store):
    sid = store.create_session("towel-1", CONFIG, backend="twin")
    mask = np.zeros((6, 7), bool)
    mask[1:4, 2:5] = True
    with store.open_log(sid) as log:
        log.begin(_record(0))
        log.commit(_done(0), {}, images={"mask": mask})
        stored = cv2.imread(str(log.image_paths(0)["mask"]), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == np.uint8 and np.array_equal(stored, mask.astype(np.uint8) * 255)


def test_a_damaged_trial_row_is_reported_with_the_file(store):
    sid = store.create_session("towel-1", CONFIG, backend="twin")
    with store.open_log(sid) as log:
        log.begin(_record(0))
        store.db.execute("UPDATE trials SET params = '{\"v23_max\": 2.2' WHERE idx = 0")  # truncated JSON
        with pytest.raises(StoreError, match=r"from .*lab\.sqlite: a stored trial is damaged"):
            log.records()
        store.db.execute("UPDATE trials SET params = '{}', phase = 'warp' WHERE idx = 0")
        with pytest.raises(StoreError, match="bad value 'warp'"):
            log.records()


def test_a_version_1_database_and_its_session_configuration_load_and_resume(tmp_path, monkeypatch):
    """A file written before the protocol settings existed: schema 1, a config with the single
    ``repeats`` and no protocol, model or prior-std fields.  It migrates to the current schema, its
    session loads with the old meaning and resumes; the version-1 code then refuses the file."""
    import sessions.schema as schema
    from core.runner import SessionConfig, SessionRunner
    from sessions.testing import synthetic_pair

    old_config = {"space": ParamSpace.paper().to_dict(), "algorithm": "mab+cem", "prior": None,
                  "stop": {"ei_threshold": 0.015, "max_trials": 4, "min_trials": 1},
                  "cem": {"samples": 2, "elites": 1, "iterations": 1, "init_std_frac": 0.25,
                          "min_std_frac": 0.02, "smoothing": 0.0},
                  "repeats": 2, "baseline_trials": 210,
                  "execution": {"rule": "zscore", "z": 1.0, "budget": 2},
                  "execution_episodes": 1, "noise_std0": 0.1, "noise_dof0": 3.0, "seed": 3}
    path = tmp_path / "v1.sqlite"
    v1 = schema.MIGRATIONS[:1]
    with monkeypatch.context() as m:
        m.setattr(schema, "MIGRATIONS", v1)
        m.setattr(schema, "SCHEMA_VERSION", 1)
        with Store(path) as s:
            s.add_garment("towel-1", "towel", "test")
            sid = s.create_session("towel-1", old_config, backend="synthetic")
            assert s.schema_version == 1
    with Store(path) as s:
        assert s.schema_version == SCHEMA_VERSION >= 2
        config = SessionConfig.from_dict(s.get_session(sid).config)
        assert config.cem_repeats == config.baseline_repeats == 2 and config.protocol == "test"
        with s.open_log(sid) as log:
            runner = SessionRunner(config, *synthetic_pair(config.seed, [], move_s=0.0, fail_rate=0.0), log)
            runner.run(max_trials=3)
        with s.open_log(sid) as log:  # and again, from the log
            resumed = SessionRunner(config, *synthetic_pair(config.seed, [], move_s=0.0, fail_rate=0.0), log)
            assert len(resumed.records) == 3 and resumed.plan.bandit.n_trials == 3
    monkeypatch.setattr(schema, "MIGRATIONS", v1)
    monkeypatch.setattr(schema, "SCHEMA_VERSION", 1)
    with pytest.raises(SchemaTooNew, match=f"schema version {SCHEMA_VERSION}"):
        Store(path)
