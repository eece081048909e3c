"""``flinglab export``: trials and a summary as JSON or CSV, image paths that resolve, clear errors."""

import csv
import io
import json
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

from console.cli import main
from core.params import ParamSpace
from core.protocols import FailureCode, Phase, TrialRecord, TrialStatus
from sessions.export import export_cli
from sessions.store import Store

SPACE = ParamSpace.paper()


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "lab.sqlite"
    with Store(path) as store:
        store.add_garment("tshirt-1", "tshirt", "train")
        sid = store.create_session("tshirt-1", {"algorithm": "mab", "space": SPACE.to_dict()}, backend="twin")
        arms = SPACE.arms()
        with store.open_log(sid) as log:
            log.commit_initial({"plan": {"phase": "mab"}})
            for idx, (arm, cov) in enumerate([(2, 0.61), (5, 0.72), (2, None), (5, 0.68)]):
                r = TrialRecord(idx, Phase.MAB, arms[arm].centre, arm=arm, started_at=1.8e9 + idx)
                log.begin(r)
                if cov is None:
                    r.status, r.failure = TrialStatus.FAILED, FailureCode.GARMENT_DROPPED
                    log.commit(r, {})
                    continue
                r.status, r.coverage, r.warnings = TrialStatus.DONE, cov, ("glare",)
                r.durations_s, r.finished_at = {"fling": 3.5, "reset": 9.0}, 1.8e9 + idx + 44
                mask = np.zeros((12, 16), np.uint8)
                mask[2:9, 3:12] = 255
                log.commit(r, {"plan": {"phase": "mab", "exec_params": None}},
                           images={"frame": np.full((12, 16, 3), 40 + idx, np.uint8), "mask": mask})
    return path, sid


def test_json_export_has_session_summary_and_every_trial(db, tmp_path):
    path, sid = db
    out = tmp_path / "out.json"
    assert main(["export", str(sid), "--format", "json", "--db", str(path), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["session"]["garment"] == "tshirt-1" and doc["session"]["status"] == "paused"
    s = doc["summary"]
    assert (s["trials"], s["counted"], s["by_status"]) == (4, 3, {"done": 3, "failed": 1})
    assert s["best"]["idx"] == 1 and s["best"]["coverage"] == 0.72
    assert s["mab_arms"]["5"]["n"] == 2 and s["mab_arms"]["5"]["mean"] == pytest.approx(0.70)
    assert [t["idx"] for t in doc["trials"]] == [0, 1, 2, 3]
    assert doc["trials"][2]["failure"] == "garment_dropped"
    frame = Path(doc["trials"][0]["frame_path"])
    assert frame.is_absolute() and frame.is_file() and frame.suffix == ".png"
    assert "frame_path" not in doc["trials"][2]  # the failed trial stored no image


def test_csv_export_one_row_per_trial_with_parameter_columns_and_summary_file(db, tmp_path):
    path, sid = db
    out = tmp_path / "trials.csv"
    args = Namespace(session=sid, format="csv", out=str(out), db=str(path))
    assert export_cli(args) == 0
    rows = list(csv.DictReader(out.open()))
    assert [r["idx"] for r in rows] == ["0", "1", "2", "3"]
    header = next(csv.reader(out.open()))
    assert header[14:21] == list(SPACE.names)  # parameters in the session's order
    assert float(rows[1]["v23_max"]) == SPACE.arms()[5].centre["v23_max"]
    assert rows[1]["coverage"] == "0.72" and rows[2]["coverage"] == ""
    assert rows[2]["failure"] == "garment_dropped"
    assert rows[0]["fling_s"] == "3.5" and rows[0]["warnings"] == "glare"
    assert Path(rows[0]["mask_path"]).is_file()
    summary = json.loads((tmp_path / "trials-summary.json").read_text())
    assert summary["counted"] == 3


def test_csv_to_stdout_and_summary_line_to_stderr(db, capsys):
    path, sid = db
    assert export_cli(Namespace(session=sid, format="csv", out=None, db=str(path))) == 0
    captured = capsys.readouterr()
    assert len(list(csv.reader(io.StringIO(captured.out)))) == 5
    assert "4 trials, 3 counted, best 0.720 (trial 1)" in captured.err


def test_export_errors_name_what_is_wrong(db, tmp_path, capsys):
    path, _ = db
    assert export_cli(Namespace(session=99, format="json", out=None, db=str(path))) == 1
    assert f"no session 99 in {path}" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:  # argparse refuses a session id that is not one
        main(["export", "abc", "--db", str(path)])
    assert exit_.value.code == 2
    assert "argument session: 'abc' is not a session id (a whole number" in capsys.readouterr().err
    missing = tmp_path / "nope.sqlite"
    assert export_cli(Namespace(session=1, format="json", out=None, db=str(missing))) == 1
    assert f"no session database at {missing}" in capsys.readouterr().err
    assert not missing.exists()


def test_export_all_writes_every_session_with_its_images_into_one_movable_folder(db, tmp_path, capsys):
    path, sid = db
    with Store(path) as store:  # a second session, with no trial yet
        second = store.create_session("tshirt-1", {"algorithm": "mab", "space": SPACE.to_dict()},
                                      backend="twin")
    out = tmp_path / "dataset"
    assert main(["export", "--all", "--out", str(out), "--db", str(path)]) == 0
    assert f"wrote 2 sessions to {out}" in capsys.readouterr().err
    moved = tmp_path / "moved"
    out.rename(moved)  # every path inside is relative to the folder
    index = json.loads((moved / "sessions.json").read_text())
    assert [s["session"] for s in index["sessions"]] == [sid, second]
    rows = list(csv.DictReader((moved / f"session-{sid:04d}.csv").open()))
    assert [r["idx"] for r in rows] == ["0", "1", "2", "3"]
    frame, mask = moved / rows[0]["frame_path"], moved / rows[0]["mask_path"]
    assert not Path(rows[0]["frame_path"]).is_absolute() and frame.is_file() and mask.is_file()
    assert rows[2]["frame_path"] == ""  # the failed trial stored no image
    assert json.loads((moved / f"session-{sid:04d}-summary.json").read_text())["counted"] == 3
    assert (moved / f"session-{second:04d}.csv").read_text().count("\n") == 1  # header only
    assert main(["export", "--all", "--format", "json", "--out", str(tmp_path / "j"), "--db", str(path)]) == 0
    doc = json.loads((tmp_path / "j" / f"session-{sid:04d}.json").read_text())
    assert (tmp_path / "j" / doc["trials"][0]["frame_path"]).is_file()


def test_export_needs_a_session_or_all_and_all_needs_a_folder(db, capsys):
    path, sid = db
    assert main(["export", "--db", str(path)]) == 2
    assert "either a session id or --all" in capsys.readouterr().err
    assert main(["export", str(sid), "--all", "--db", str(path)]) == 2
    assert main(["export", "--all", "--db", str(path)]) == 2
    assert "--all needs --out FOLDER" in capsys.readouterr().err
