"""``flinglab run``: the same runner as the console, without the UI, on a small twin; and the
command line's clear refusals."""

from __future__ import annotations

import json
from types import SimpleNamespace

from console.cli import main
from console.headless import run_headless
from sessions.store import Store

SHORT = {"stop": {"max_trials": 3, "ei_threshold": 0.5}, "cem": {"iterations": 1, "samples": 2, "elites": 1},
         "cem_repeats": 1, "model_trials": 1, "execution": {"rule": "zscore", "z": 1.0, "budget": 2}}


def headless_args(db, **kw):
    base = dict(robot="twin", host=None, camera=None, db=str(db), session=None, garment="tshirt-test",
                category=None, algorithm="mab+cem", repeats=None, prior="uninformed", max_trials=None, seed=1,
                json=True)
    return SimpleNamespace(**{**base, **kw})


def test_headless_twin_session_prints_a_json_summary_that_matches_the_database(tmp_path, capsys):
    db = tmp_path / "headless.sqlite"
    rc = run_headless(headless_args(db), config_overrides=SHORT, twin_overrides={"refine": 0.6})
    out = capsys.readouterr()
    assert rc == 0, out.err
    summary = json.loads(out.out)
    assert summary["status"] == "finished" and summary["garment"] == "tshirt-test"
    assert summary["trials_by_phase"]["cem"] == 2 and "execution" in summary["trials_by_phase"]
    assert "phase → cem" in out.err and "coverage" in out.err  # the rich progress lines
    with Store(db) as store:
        info = store.get_session(summary["session"])
        assert info.status == "finished" and info.n_trials == summary["n_trials"]
        assert info.grasp_point == "back_collar"
        best = max(r.coverage for r in store.open_log(info.id, writer=False).records() if r.counts)
    assert best == summary["max_coverage"]
    # asking to resume a finished session runs nothing and says so
    rc = run_headless(headless_args(db, session=summary["session"]), config_overrides=SHORT)
    out = capsys.readouterr()
    assert rc == 0 and "nothing to run" in out.err
    assert json.loads(out.out)["n_trials"] == summary["n_trials"]


def test_bad_options_are_refused_with_the_option_named(tmp_path, capsys):
    assert main(["--robot", "ur5", "--db", str(tmp_path / "x.sqlite")]) == 2
    assert "--host" in capsys.readouterr().out
    rc = run_headless(headless_args(tmp_path / "y.sqlite", garment="no-such-garment"))
    assert rc == 2 and "--garment" in capsys.readouterr().err
    rc = run_headless(headless_args(tmp_path / "z.sqlite", robot="ur5", host="127.0.0.1", camera=None))
    assert rc == 2 and "--camera" in capsys.readouterr().err
