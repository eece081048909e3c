"""A trial log held in memory: the reference implementation of ``core.protocols.TrialLog``.

Used by tests and by throw-away runs; ``sessions.log.SqliteTrialLog`` is the durable one.  Records and
snapshots are deep-copied through JSON on the way in and out, so the log holds exactly what a database
would (plain data), and a caller mutating a record afterwards does not change what was committed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from core.protocols import FailureCode, TrialRecord, TrialStatus


class MemoryTrialLog:
    def __init__(self) -> None:
        self._rows: dict[int, str] = {}
        self._snapshots: dict[int, str] = {}  # idx -> snapshot after it; -1 = initial
        self.images: dict[int, Mapping[str, Any]] = {}

    def records(self) -> list[TrialRecord]:
        return [TrialRecord.from_dict(json.loads(self._rows[i])) for i in sorted(self._rows)]

    def latest_snapshot(self, before_idx: int | None = None) -> dict | None:
        keys = [k for k in self._snapshots if before_idx is None or k < before_idx]
        return json.loads(self._snapshots[max(keys)]) if keys else None

    def commit_initial(self, snapshot: dict) -> None:
        if -1 in self._snapshots:
            raise RuntimeError("the initial snapshot was already committed")
        self._snapshots[-1] = json.dumps(snapshot)

    def mark_interrupted(self) -> list[int]:
        changed = []
        for record in self.records():
            if record.status is TrialStatus.RUNNING:
                record.status, record.failure = TrialStatus.INTERRUPTED, FailureCode.INTERRUPTED
                self._rows[record.idx] = json.dumps(record.to_dict())
                changed.append(record.idx)
        return changed

    def begin(self, record: TrialRecord) -> None:
        if record.idx in self._rows:
            raise ValueError(f"trial {record.idx} already exists")
        self._rows[record.idx] = json.dumps(record.to_dict())

    def commit(self, record: TrialRecord, snapshot: dict, images: Mapping[str, Any] | None = None) -> None:
        row, snap = json.dumps(record.to_dict()), json.dumps(snapshot)  # both serialise before either lands
        self._rows[record.idx] = row
        self._snapshots[record.idx] = snap
        if images:
            self.images[record.idx] = dict(images)
