"""The learning protocol from the command line: every setting reachable and stored, the protocol picked
from the garment's role, bad values refused naming the option before anything moves, and ``evaluate``
on a finished twin session printing its Table 1 row."""

from __future__ import annotations

import json
import re
from types import SimpleNamespace

import pytest

from console.cli import main
from console.headless import evaluate_headless, run_headless
from console.settings import FIELDS, SessionSettings, SettingsError, to_config
from sessions.store import Store

SHORT = {"stop": {"max_trials": 3, "ei_threshold": 0.5}, "cem": {"iterations": 1, "samples": 2, "elites": 1},
         "cem_repeats": 1, "model_trials": 1, "execution": {"rule": "zscore", "z": 1.0, "budget": 2}}


def test_every_setting_reaches_the_stored_configuration():
    raw = {"protocol": "test", "algorithm": "mab+cem", "dims": "9", "prior": "uninformed",
           "prior_std": "pooled", "mab_trials": "12", "ei_threshold_pct": "2.5", "cem_samples": "6",
           "cem_elites": "2", "cem_iterations": "3", "cem_repeats": "2", "baseline_trials": "99",
           "baseline_repeats": "1", "execution_rule": "budget_ei", "execution_threshold": "0.5",
           "execution_budget": "7", "model_trials": "4", "seed": "11"}
    assert set(raw) == {f.key for f in FIELDS}
    config = to_config(SessionSettings.parse(raw).resolved("test"))
    assert config.space.dims == 9 and config.space.n_arms == 16
    assert config.stop.max_trials == 12 and config.stop.ei_threshold == pytest.approx(0.025)
    assert (config.cem.samples, config.cem.elites, config.cem.iterations) == (6, 2, 3)
    assert (config.cem_repeats, config.baseline_repeats, config.baseline_trials) == (2, 1, 99)
    assert config.execution == {"rule": "budget_ei", "budget": 7, "threshold": 0.005}
    assert config.model_trials == 4 and config.seed == 11 and config.protocol == "test"
    lines = dict(config.describe())
    assert lines["space"] == "9-D, 16 arms" and lines["EI stop"] == "< 2.5 %"
    assert "budget_ei" in lines["execution"] and "6 samples, 2 elites, 3 iteration(s)" in lines["CEM"]


def test_the_protocol_follows_the_role_unless_chosen():
    train = SessionSettings().resolved("train")
    assert (train.protocol, train.algorithm, train.ei_threshold_pct, train.execution_rule) == (
        "train", "mab", 0.0, "none")
    config = to_config(train)
    assert config.stop.ei_threshold is None and config.execution is None and config.stop.max_trials == 50
    test = SessionSettings().resolved("test")
    assert (test.protocol, test.algorithm, test.ei_threshold_pct, test.execution_rule) == (
        "test", "mab+cem", 1.5, "zscore")
    chosen = SessionSettings.parse({"protocol": "test"}).resolved("train")  # a train garment, learned
    assert chosen.protocol == "test" and chosen.algorithm == "mab+cem"
    fixed = to_config(SessionSettings.parse({"ei_threshold_pct": "off"}).resolved("test"))
    assert fixed.stop.ei_threshold is None and fixed.execution is not None  # fixed-length MAB, any session


@pytest.mark.parametrize("key, value, message", [
    ("protocol", "demo", "--protocol: 'demo' is not one of train, test"),
    ("algorithm", "genetic", "--algorithm: 'genetic' is not one of mab"),
    ("dims", "8", "--dims: '8' is not one of 7, 9"),
    ("prior", "garment", "--prior: 'garment' is not one of uninformed"),
    ("prior_std", "median", "--prior-std: 'median' is not one of between, pooled"),
    ("mab_trials", "0", "--mab-trials: must be at least 1"),
    ("ei_threshold_pct", "abc", "--ei-threshold: 'abc' is not a number"),
    ("ei_threshold_pct", "150", "--ei-threshold: must be between 0"),
    ("cem_samples", "2.5", "--cem-samples: '2.5' is not a whole number"),
    ("cem_elites", "0", "--cem-elites: must be at least 1"),
    ("cem_iterations", "x", "--cem-iterations: 'x' is not a whole number"),
    ("cem_repeats", "0", "--cem-repeats: must be at least 1"),
    ("baseline_trials", "-3", "--baseline-trials: must be at least 1"),
    ("baseline_repeats", "0", "--baseline-repeats: must be at least 1"),
    ("execution_rule", "vibes", "--execution-rule: 'vibes' is not one of zscore"),
    ("execution_threshold", "inf", "--execution-threshold: 'inf' is not a finite number"),
    ("execution_budget", "0", "--execution-budget: must be at least 1"),
    ("model_trials", "0", "--model-trials: must be at least 1"),
    ("seed", "one", "--seed: 'one' is not a whole number"),
])
def test_a_bad_value_of_every_option_is_named(key, value, message):
    with pytest.raises(SettingsError) as info:
        SessionSettings.parse({key: value}, names="flag")
    assert str(info.value).startswith(message)


@pytest.mark.parametrize("raw, message", [
    ({"cem_samples": "3", "cem_elites": "4"}, "--cem-elites: 4 elites cannot exceed 3 samples"),
    ({"execution_rule": "one_step_ei", "execution_threshold": "-1"}, "--execution-threshold: the EI"),
    ({"protocol": "train", "algorithm": "mab+cem"}, "--algorithm: 'mab+cem'; a training run is MAB only"),
    ({"protocol": "train", "ei_threshold_pct": "1.5"}, "--ei-threshold: 1.5 %; a training run has no EI"),
    ({"protocol": "train", "execution_rule": "zscore"}, "--execution-rule: 'zscore'; a training run"),
])
def test_settings_that_do_not_go_together_are_named(raw, message):
    with pytest.raises(SettingsError, match=re.escape(message)):
        SessionSettings.parse(raw, names="flag")


def test_a_training_garment_refuses_a_test_setting_naming_the_option_and_moves_nothing(tmp_path, capsys):
    db = tmp_path / "lab.sqlite"
    rc = main(["run", "--headless", "--garment", "tshirt-train-1", "--algorithm", "bo", "--db", str(db)])
    err = capsys.readouterr().err
    assert rc == 2 and "--algorithm: 'bo'" in err and "protocol test" in err
    for argv, named in ((["--max-trials", "20"], "--mab-trials"), (["--repeats", "2"], "--cem-repeats"),
                        (["--cem-samples", "0"], "--cem-samples")):
        rc = main(["run", "--headless", "--garment", "towel-test", "--db", str(db), *argv])
        assert rc == 2 and named in capsys.readouterr().err
    if db.exists():
        with Store(db) as store:
            assert store.list_sessions() == []  # nothing was created, nothing moved
    for argv, named in ((["1", "--n", "1"], "--n: at least 2"), (["1", "--action", "best"], "--action"),
                        (["x"], "SESSION")):
        assert main(["evaluate", "--db", str(db), *argv]) == 2
        assert named in capsys.readouterr().err


def _args(db, **kw):
    base = dict(robot="twin", host=None, camera=None, db=str(db), session=None, garment="towel-test",
                category=None, role=None, json=True, **{f.key: None for f in FIELDS})
    return SimpleNamespace(**{**base, **kw})


def test_evaluate_on_a_finished_twin_session_prints_the_table_1_row(tmp_path, capsys):
    db = tmp_path / "twin.sqlite"
    twin = {"refine": 0.6}
    assert run_headless(_args(db, seed="2"), config_overrides=SHORT, twin_overrides=twin) == 0
    sid = json.loads(capsys.readouterr().out)["session"]
    ev = SimpleNamespace(robot="twin", host=None, camera=None, db=str(db), session=str(sid), action="both",
                         n="2", json=False)
    assert evaluate_headless(ev, twin_overrides=twin) == 0
    out = capsys.readouterr()
    row = out.out.strip()
    with Store(db) as store:
        info = store.get_session(sid)
        assert info.status == "finished"
        records = store.open_log(sid, writer=False).records()
    n_mab = sum(r.phase.value == "mab" and r.counts for r in records)
    assert row.startswith(f"towel-test (towel) · prior uninformed · # {n_mab} · MAB ") and " · p " in row
    assert "+CEM" in row and "(n 2)" in row
    evaluation = [r for r in records if r.phase.value == "evaluation"]
    assert len(evaluation) == 4 and all(r.counts for r in evaluation)
    # Again with more flings: it goes on from the four made (resumable), JSON this time.
    ev.n, ev.json = "3", True
    assert evaluate_headless(ev, twin_overrides=twin) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["actions"]["final"]["n"] == data["actions"]["mab-best"]["n"] == 3 and data["p"] is not None
