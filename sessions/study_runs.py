"""Study runs: a session that ran one run of a study (``flinglab study``), and moving a finished
session from the store it ran in to the study's store.

A study's runs execute in workers — other processes or other machines of a Ray cluster — that must not
share one SQLite file (SQLite's locking is not meant for network file systems, and a worker on another
machine has no path to the study's file at all).  So each run writes an ordinary session to a store of
its own (:func:`session_rows` reads it back as plain data, JSON-safe), and the study's process
imports it with :func:`import_run`: garment, calibration, session, every trial and every learner
snapshot, and the ``study_runs`` row that tags it, in one transaction.  A study killed mid-import
leaves no half session; one killed while a run was in flight has no trace of that run and runs it
again.  Image files do not travel (study sessions store none).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

from sessions.errors import StoreError, translated
from sessions.log import dump_json
from sessions.schema import write_transaction
from sessions.store import Store

_SESSION_FIELDS = ("grasp_point", "prior_kind", "algorithm", "n_arms", "config", "backend", "operator",
                   "status", "status_reason", "created_at", "started_at", "updated_at", "finished_at")
_TRIAL_FIELDS = ("idx", "phase", "arm", "params", "status", "coverage", "failure", "message", "invalid",
                 "invalid_reason", "note", "warnings", "durations", "started_at", "finished_at")


@dataclass(frozen=True)
class StudyRun:
    study: str
    run_key: str
    session_id: int
    spec: dict


def session_rows(store: Store, session_id: int) -> dict:
    """Session ``session_id`` of ``store`` as plain data (what :func:`import_run` takes)."""
    db = store.db
    with translated(store.path, f"read session {session_id} from"):
        cols = ", ".join(f"s.{c}" for c in _SESSION_FIELDS)
        row = db.execute(f"SELECT {cols}, g.name, g.category, g.role, g.notes, s.calibration_id "
                         "FROM sessions s JOIN garments g ON g.id = s.garment_id WHERE s.id = ?",
                         [int(session_id)]).fetchone()
        if row is None:
            raise StoreError(f"no session {session_id} in {store.path}", store.path)
        session = dict(zip(_SESSION_FIELDS, row[: len(_SESSION_FIELDS)], strict=True))
        name, category, role, notes, cal_id = row[len(_SESSION_FIELDS):]
        calibration = None
        if cal_id is not None:
            c = db.execute("SELECT hsv_ranges, reference_area, reference_unit, table_region, quality, data, "
                           "created_at FROM calibrations WHERE id = ?", [cal_id]).fetchone()
            calibration = dict(zip(("hsv_ranges", "reference_area", "reference_unit", "table_region",
                                    "quality", "data", "created_at"), c, strict=True))
        trials = [dict(zip(_TRIAL_FIELDS, r, strict=True)) for r in db.execute(
            f"SELECT {', '.join(_TRIAL_FIELDS)} FROM trials WHERE session_id = ? ORDER BY idx",
            [int(session_id)])]
        snapshots = [{"idx": r[0], "state": r[1], "created_at": r[2]} for r in db.execute(
            "SELECT idx, state, created_at FROM snapshots WHERE session_id = ? ORDER BY idx",
            [int(session_id)])]
    return {"garment": {"name": name, "category": category, "role": role, "notes": notes},
            "calibration": calibration, "session": session, "trials": trials, "snapshots": snapshots}


def import_run(store: Store, study: str, run_key: str, spec: dict, rows: dict) -> int:
    """Add the session in ``rows`` (from :func:`session_rows`) to ``store``, tagged as run ``run_key`` of
    ``study``; returns its new id.  All of it or nothing, in one transaction.  A run already recorded
    is refused (the caller skips finished runs)."""
    g = rows["garment"]
    s = dict(rows["session"])
    if s.get("status") != "finished":
        raise StoreError(f"study {study!r} run {run_key!r}: only finished sessions are imported, this one "
                         f"is {s.get('status')!r} ({s.get('status_reason', '')})", store.path)
    db = store.db
    with translated(store.path, f"import run {run_key!r} of study {study!r} into"), write_transaction(db):
        if db.execute("SELECT 1 FROM study_runs WHERE study = ? AND run_key = ?",
                      [study, run_key]).fetchone():
            raise StoreError(f"study {study!r} already has run {run_key!r} in {store.path}", store.path)
        garment = store.ensure_garment(g["name"], g["category"], g["role"], g.get("notes", ""))
        cal_id = None
        if rows.get("calibration") is not None:
            cal = dict(rows["calibration"])
            cal_id = db["calibrations"].insert({"garment_id": garment.id, "frame_path": None, **cal}).last_pk
        sid = int(db["sessions"].insert({"garment_id": garment.id, "calibration_id": cal_id, **s}).last_pk)
        for t in rows["trials"]:
            db["trials"].insert({"session_id": sid, **t, "frame_path": None, "mask_path": None})
        for snap in rows["snapshots"]:
            db["snapshots"].insert({"session_id": sid, **snap})
        db["study_runs"].insert({"study": study, "run_key": run_key, "session_id": sid,
                                 "spec": dump_json(spec), "created_at": time.time()})
    return sid


def study_runs(store: Store, study: str) -> dict[str, StudyRun]:
    """The runs of ``study`` recorded in ``store``: run key -> :class:`StudyRun`."""
    with translated(store.path, f"read the runs of study {study!r} from"):
        rows = store.db.execute("SELECT run_key, session_id, spec FROM study_runs WHERE study = ? "
                                "ORDER BY run_key", [study]).fetchall()
    return {k: StudyRun(study, k, int(sid), json.loads(spec)) for k, sid, spec in rows}
