"""``flinglab export SESSION --format csv|json``: a session's trials and a summary; ``flinglab export --all
--out DIR``: every session, with its images, as a folder that stands on its own (a data set).

JSON: one document ``{"session": ..., "summary": ..., "trials": [...]}``.  CSV: one row per trial (one
column per fling parameter, in the session's parameter order, and one per timed stage), written to
``--out`` or stdout; with ``--out FILE.csv`` the summary goes to ``FILE-summary.json`` beside it.  Image
paths in exports are absolute (the database stores them relative to its own directory), so an export
can be read from anywhere while the data folder stays where it is.

``--all`` writes ``DIR/session-NNNN.<fmt>`` per session (CSV with ``session-NNNN-summary.json``), copies
each trial's frame and mask to ``DIR/images/session-NNNN/``, and lists every session's summary in
``DIR/sessions.json``; image paths in those files are relative to ``DIR``, so the folder can be moved.

The session is read through a read-only log: exporting works while a console is running it.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import sys
from collections import defaultdict
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from core.params import ParamSpace
from core.protocols import Phase, TrialRecord
from sessions.errors import StoreError
from sessions.store import SessionInfo, Store

FORMATS = ("csv", "json")


def export_cli(args) -> int:
    """Entry point of ``flinglab export``: ``args.session``, ``args.format``, ``args.out``, ``args.db``."""
    try:
        with Store(args.db, create=False) as store:
            sid = int(args.session)
            text, summary = export_session(store, sid, args.format), session_summary(store, sid)
    except (StoreError, ValueError) as exc:
        print(f"flinglab export: {exc}", file=sys.stderr)
        return 1
    if args.out in (None, "", "-"):
        sys.stdout.write(text)
        if args.format == "csv":
            print(_summary_line(summary), file=sys.stderr)
        return 0
    out = Path(args.out)
    try:
        _write(out, text)
        if args.format == "csv":
            _write(out.with_name(f"{out.stem}-summary.json"), json.dumps(summary, indent=2) + "\n")
    except OSError as exc:
        print(f"flinglab export: cannot write {exc.filename or out}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(_summary_line(summary), file=sys.stderr)
    return 0


def export_all_cli(args) -> int:
    """Entry point of ``flinglab export --all``: ``args.out`` (a folder), ``args.format``, ``args.db``."""
    out = Path(args.out)
    try:
        with Store(args.db, create=False) as store:
            summaries = export_all(store, out, args.format)
    except (StoreError, ValueError) as exc:
        print(f"flinglab export: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"flinglab export: cannot write {exc.filename or out}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    for s in summaries:
        print(_summary_line(s), file=sys.stderr)
    print(f"wrote {len(summaries)} sessions to {out}", file=sys.stderr)
    return 0


def export_all(store: Store, folder: Path, fmt: str) -> list[dict]:
    """Every session of ``store`` into ``folder`` (see the module's docstring); their summaries."""
    _check_format(fmt)
    sessions = store.list_sessions()
    if not sessions:
        raise ValueError(f"{store.path} holds no session to export")
    folder.mkdir(parents=True, exist_ok=True)
    summaries = []
    for info in sorted(sessions, key=lambda s: s.id):
        info, records, paths, summary = _read(store, info.id)
        copied = {idx: {kind: _copy_image(src, folder / "images" / f"session-{info.id:04d}")
                        .relative_to(folder) for kind, src in kinds.items()}
                  for idx, kinds in paths.items()}
        summary = {**summary, "files": "."}
        stem = f"session-{info.id:04d}"
        _write(folder / f"{stem}.{fmt}", _render(info, records, copied, summary, fmt))
        if fmt == "csv":
            _write(folder / f"{stem}-summary.json", json.dumps(summary, indent=2) + "\n")
        summaries.append(summary)
    _write(folder / "sessions.json", json.dumps({"database": str(store.path), "sessions": summaries},
                                                indent=2) + "\n")
    return summaries


def _copy_image(src: Path, to_dir: Path) -> Path:
    to_dir.mkdir(parents=True, exist_ok=True)
    dst = to_dir / src.name
    shutil.copyfile(src, dst)
    return dst


def export_session(store: Store, session_id: int, fmt: str) -> str:
    """One session's trials as text: ``json`` (session, summary and trials) or ``csv`` (trials)."""
    _check_format(fmt)
    return _render(*_read(store, session_id), fmt)


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise ValueError(f"export format must be one of {', '.join(FORMATS)}, got {fmt!r}")


def _render(info: SessionInfo, records: list[TrialRecord], paths: dict, summary: dict, fmt: str) -> str:
    if fmt == "json":
        trials = [{**r.to_dict(), **{f"{k}_path": str(p) for k, p in paths.get(r.idx, {}).items()}}
                  for r in records]
        doc = {"session": _session_dict(info), "summary": summary, "trials": trials}
        return json.dumps(doc, indent=2, allow_nan=False) + "\n"
    return _csv(info, records, paths)


def session_summary(store: Store, session_id: int) -> dict:
    """Counts by status, best trial, mean coverage per phase, per-arm MAB statistics, data folder."""
    return _read(store, session_id)[3]


def _read(store: Store, session_id: int) -> tuple[SessionInfo, list[TrialRecord], dict, dict]:
    info = store.get_session(session_id)
    log = store.open_log(session_id, writer=False)
    records = log.records()
    paths = log.image_paths()
    summary = {**summarise(info, records, log.latest_snapshot()), "files": str(store.data_dir)}
    return info, records, paths, summary


def summarise(info: SessionInfo, records: list[TrialRecord], snapshot: dict | None) -> dict:
    """Counts by status, best trial, mean coverage per phase, per-arm MAB statistics."""
    counted = [r for r in records if r.counts]
    by_status: dict[str, int] = defaultdict(int)
    for r in records:
        by_status[r.status.value] += 1
    per_phase: dict[str, list[float]] = defaultdict(list)
    per_arm: dict[int, list[float]] = defaultdict(list)
    for r in counted:
        per_phase[r.phase.value].append(r.coverage)
        if r.phase is Phase.MAB and r.arm is not None:
            per_arm[r.arm].append(r.coverage)
    best = max(counted, key=lambda r: r.coverage, default=None)
    plan = (snapshot or {}).get("plan") or {}
    return {
        "session": info.id, "garment": info.garment, "category": info.category, "status": info.status,
        "algorithm": info.algorithm, "prior": info.prior_kind,
        "trials": len(records), "counted": len(counted), "invalid": sum(r.invalid for r in records),
        "by_status": dict(sorted(by_status.items())),
        "best": None if best is None else {"idx": best.idx, "phase": best.phase.value,
                                           "coverage": best.coverage, "params": best.params},
        "mean_coverage_by_phase": {p: float(np.mean(c)) for p, c in per_phase.items()},
        "mab_arms": {str(a): {"n": len(c), "mean": float(np.mean(c)),
                              "std": float(np.std(c, ddof=1)) if len(c) > 1 else 0.0}
                     for a, c in sorted(per_arm.items())},
        "phase": plan.get("phase"), "finish_reason": plan.get("finish_reason") or info.status_reason,
        "execution_params": plan.get("exec_params"),
    }


def _csv(info: SessionInfo, records: list[TrialRecord], paths: dict[int, dict[str, Path]]) -> str:
    names = list(ParamSpace.from_dict(info.config["space"]).names) if "space" in info.config else []
    names += sorted({k for r in records for k in r.params} - set(names))
    stages = sorted({k for r in records for k in r.durations_s})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["session", "idx", "phase", "status", "arm", "coverage", "failure", "message", "invalid",
                "invalid_reason", "note", "warnings", "started_at", "finished_at", *names,
                *(f"{s}_s" for s in stages), "frame_path", "mask_path"])
    for r in records:
        p = paths.get(r.idx, {})
        w.writerow([info.id, r.idx, r.phase.value, r.status.value, _blank(r.arm), _blank(r.coverage),
                    r.failure.value if r.failure else "", r.message, int(r.invalid), r.invalid_reason, r.note,
                    "; ".join(r.warnings), _iso(r.started_at), _iso(r.finished_at),
                    *(_blank(r.params.get(n)) for n in names),
                    *(_blank(r.durations_s.get(s)) for s in stages),
                    p.get("frame", ""), p.get("mask", "")])
    return buf.getvalue()


def _session_dict(info: SessionInfo) -> dict:
    d = {k: getattr(info, k) for k in info.__dataclass_fields__ if k != "holder"}
    for k in ("created_at", "started_at", "updated_at", "finished_at"):
        d[k] = _iso(d[k]) or None
    return d


def _blank(v) -> object:
    return "" if v is None else v


def _iso(t: float | None) -> str:
    return "" if t is None else datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds")


def _summary_line(s: dict) -> str:
    best = f"best {s['best']['coverage']:.3f} (trial {s['best']['idx']})" if s["best"] else "no counted trial"
    return (f"session {s['session']} ({s['garment']}, {s['algorithm']}, {s['status']}): "
            f"{s['trials']} trials, {s['counted']} counted, {best}")


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
