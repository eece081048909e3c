"""``flinglab study``: every study end to end on a tiny twin, the same report from one worker, a pool of
two and a local Ray instance, and from a study SIGKILLed mid-way and restarted; the statistics and the
store pieces underneath."""

from __future__ import annotations

import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from core.protocols import Phase
from sessions.errors import StoreError
from sessions.export import export_session
from sessions.store import Store
from sessions.study_runs import import_run, session_rows, study_runs
from studies import stats
from studies.cli import study_cli
from studies.dispatch import InlineDispatcher, PoolDispatcher
from studies.driver import StudyContext, StudyError, run_study, study_module
from studies.spec import PRESETS, STUDY_NAMES, RunSpec

ROOT = Path(__file__).resolve().parents[1]
TINY = PRESETS["tiny"]
TINY_CTX = StudyContext(TINY, seeds=1)
# The equality checks (pool, Ray, kill and restart) rerun the priors study of the shared tiny run: two
# stages (the tests' priors come from the training sessions stored by the first), five runs.
EQUAL = "priors"
try:
    import matplotlib  # noqa: F401  (the optional extra flinglab[report])

    HAVE_MATPLOTLIB = True
except ImportError:
    HAVE_MATPLOTLIB = False


def report_files(out: Path, name: str) -> dict[str, str]:
    folder = out / name
    files = sorted(folder.glob("*.md")) + sorted(folder.glob("*.csv"))
    assert files, f"no report in {folder}"
    return {p.name: p.read_text() for p in files}


def run(name: str, ctx: StudyContext, out: Path, dispatcher):
    try:
        with Store(out / "studies.sqlite") as store:
            return run_study(study_module(name), ctx, store, dispatcher, out)
    finally:
        dispatcher.close()


def finished_runs(db: Path, study: str) -> int:
    if not db.exists():
        return 0
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return conn.execute("SELECT count(*) FROM study_runs WHERE study = ?", [study]).fetchone()[0]
    except sqlite3.OperationalError:  # the schema is not there yet
        return 0
    finally:
        conn.close()


@pytest.fixture(scope="module")
def tiny_all(tmp_path_factory) -> Path:
    """``flinglab study all --preset tiny --workers 1``, once for the module: the end-to-end checks read
    its folder, and its priors report is the reference the pool, Ray and restart runs must reproduce."""
    out = tmp_path_factory.mktemp("tiny-all")
    args = type("Args", (), {"name": "all", "preset": "tiny", "seeds": None, "out": str(out),
                             "workers": 1, "ray": None, "estimate": False})()
    assert study_cli(args) == 0
    return out


@pytest.mark.slow
def test_every_study_end_to_end_on_a_tiny_twin(tiny_all):
    index = (tiny_all / "README.md").read_text()
    with Store(tiny_all / "studies.sqlite") as store:
        for name in STUDY_NAMES:
            report = (tiny_all / name / "report.md").read_text()
            assert "## Claims" in report and "| paper's claim |" in report
            assert (tiny_all / name / "claims.csv").read_text().count("\n") >= 2
            if HAVE_MATPLOTLIB:
                assert list((tiny_all / name / "plots").glob("*.png")), f"{name}: no plot"
            else:
                assert "matplotlib is not installed" in report
            assert f"## [{name}]({name}/report.md)" in index
            runs = study_runs(store, name)
            assert runs, f"{name}: no run recorded"
            for run in runs.values():
                info = store.get_session(run.session_id)
                assert info.status == "finished" and info.n_counted > 0
        # the index: where, how long and on which commit each study ran
        assert index.count("| tiny | 1 |") == len(STUDY_NAMES)
        sessions = store.list_sessions()
        assert len(sessions) == sum(len(study_runs(store, n)) for n in STUDY_NAMES)
        # an ordinary session: exportable like any other
        assert "coverage" in export_session(store, sessions[0].id, "csv").splitlines()[0]
        # the same folder with another preset is refused before anything runs
        with pytest.raises(StudyError, match="other settings"):
            run_study(study_module("stopping"), StudyContext(PRESETS["quick"], 1), store, InlineDispatcher(),
                      tiny_all)


@pytest.mark.slow
def test_priors_runs_follow_the_papers_protocol(tiny_all):
    """Training garments: the training protocol; each test garment and prior: ONE session (MAB to the EI
    stop, CEM, no execution) whose evaluation trials fling its MAB-best and final actions N times each,
    and the report's Table 1 row is that session's (sessions.evaluation.table1_row, as Review shows)."""
    from sessions.evaluation import table1_row

    with Store(tiny_all / "studies.sqlite") as store:
        runs = study_runs(store, "priors")
        train = [r for k, r in runs.items() if k.startswith("train/")]
        tests = {k: r for k, r in runs.items() if k.startswith("test/")}
        assert len(train) == TINY.train_garments * len(TINY.categories)
        assert len(tests) == 3 * len(TINY.categories)  # one session per prior kind
        for r in train:
            config = store.get_session(r.session_id).config
            assert config["protocol"] == "train" and config["algorithm"] == "mab"
            assert config["stop"]["ei_threshold"] is None and config["execution"] is None
            with store.open_log(r.session_id, writer=False) as log:
                phases = {t.phase for t in log.records()}
            assert phases == {Phase.MAB}
        csv_rows = (tiny_all / "priors" / "table1.csv").read_text().splitlines()[1:]
        for key, r in sorted(tests.items()):
            config = store.get_session(r.session_id).config
            assert config["algorithm"] == "mab+cem" and config["execution"] is None
            assert config["stop"]["ei_threshold"] == 0.015
            with store.open_log(r.session_id, writer=False) as log:
                phases = [t.phase for t in log.records() if t.counts]
            assert phases[-2 * TINY.evaluations:] == [Phase.EVALUATION] * (2 * TINY.evaluations)
            assert Phase.CEM in phases and Phase.EXECUTION not in phases
            row = table1_row(store, r.session_id)
            mab, final = row.summary.get("mab-best"), row.summary.get("final")
            assert mab.n == final.n == TINY.evaluations and mab.params != final.params
            # one seed: the report's row is this session's Table 1 row
            category, prior = key.split("/")[1:3]
            label = {"uninformed": "Uninf.", "all": "All", "category": "Cat."}[prior]
            line = next(c for c in csv_rows if c.startswith(f"{category},{label},"))
            cells = line.split(",")
            assert float(cells[2]) == row.mab_trials
            assert float(cells[5]) == pytest.approx(mab.mean, rel=1e-4)
            assert float(cells[7]) == pytest.approx(final.mean, rel=1e-4)
            assert float(cells[9]) == pytest.approx(row.summary.p, rel=1e-4)


@pytest.mark.slow
def test_stopping_reads_a_best_from_the_bandit(tiny_all):
    """Fig. 7's mu and sigma are a_best's posterior mean and predictive std in the session's last
    learner snapshot, and the bootstrap draws from its evaluation flings."""
    from core.runner import SessionConfig, SessionPlan
    from studies.stopping import a_best_model

    with Store(tiny_all / "studies.sqlite") as store:
        (run,) = study_runs(store, "stopping").values()
        with store.open_log(run.session_id, writer=False) as log:
            snapshot = log.latest_snapshot()
            flings = [t.coverage for t in log.records() if t.counts and t.phase is Phase.EVALUATION]
        plan = SessionPlan.from_state(SessionConfig.from_dict(store.get_session(run.session_id).config),
                                      snapshot["plan"])
    bandit = plan.bandit
    arm = bandit.best_arm()
    executions, mu, sigma = a_best_model(plan)
    assert executions == flings and len(flings) == TINY.stopping_executions
    assert plan.evaluation.arms["mab-best"] == arm
    assert mu == bandit.posterior()[0][arm] and sigma == bandit.predictive_std()[arm]


@pytest.mark.slow
def test_pool_of_two_gives_the_same_report(tmp_path, tiny_all):
    outcome = run(EQUAL, TINY_CTX, tmp_path, PoolDispatcher(2))
    assert outcome.runs_run == 5
    assert report_files(tmp_path, EQUAL) == report_files(tiny_all, EQUAL)


# The slow ones get 15 minutes: at a load of 17-19 on two cores (other sessions' suites) the default 5
# ran out while the runs were still making progress.
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_local_ray_gives_the_same_report(tmp_path, tiny_all):
    import importlib.util

    if importlib.util.find_spec("ray") is None:  # not importorskip: Ray must first be imported loopback-only
        pytest.skip("Ray is the optional extra flinglab[cluster]")
    from studies.dispatch import RayDispatcher

    outcome = run(EQUAL, TINY_CTX, tmp_path, RayDispatcher("local", num_cpus=2))
    assert outcome.runs_run == 5
    import ray

    assert not ray.is_initialized()  # the dispatcher shut its instance down
    assert report_files(tmp_path, EQUAL) == report_files(tiny_all, EQUAL)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_killed_study_restarts_to_the_same_report(tmp_path, tiny_all):
    out = tmp_path / "killed"
    db = out / "studies.sqlite"
    scratch = tmp_path / "tmp"  # the runs' temporary folders, to see what the kill left behind
    scratch.mkdir()
    cmd = [sys.executable, "-m", "console.cli", "study", EQUAL, "--preset", "tiny", "--workers", "2",
           "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TMPDIR": str(scratch)}
    # Its own process group: SIGKILL takes the pool's workers down with it, as a power cut would.
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    try:
        while finished_runs(db, EQUAL) < 1:
            assert proc.poll() is None, f"the study ended before it was killed: {proc.stderr.read()}"
            assert time.monotonic() < deadline, "no run finished within 240 s"
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = finished_runs(db, EQUAL)
    assert before < 5, "all runs had finished: the kill tested nothing"
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{before} already done" in done.stderr.replace("\n", " ")
    assert report_files(out, EQUAL) == report_files(tiny_all, EQUAL)
    with Store(db) as store:
        assert len(study_runs(store, EQUAL)) == 5
        assert len(store.list_sessions()) == 5  # the runs killed in flight left no session behind
    # nor a folder: the restart's runs removed those of the killed workers
    assert not list(scratch.glob("flinglab-run-*")), list(scratch.iterdir())


def test_a_study_run_is_the_session_flinglab_run_makes(tmp_path):
    """The twin as a session sees it: a study's run and ``flinglab run`` (the console's twin backend, its
    auto-calibration, the runner's trial seeds) with the same garment, settings and seed give the same
    configuration and bit-identical coverages."""
    from console.cli import build_parser
    from console.headless import run_headless
    from core.params import ParamSpace
    from studies.protocol import fixed_mab
    from studies.worker import execute_run

    db = tmp_path / "run.sqlite"
    args = build_parser().parse_args([
        "--db", str(db), "run", "--garment", "towel-test", "--algorithm", "mab", "--mab-trials", "3",
        "--ei-threshold", "off", "--execution-rule", "none", "--seed", "5"])
    assert run_headless(args, twin_overrides=TINY.twin) == 0
    with Store(db) as store:
        (info,) = store.list_sessions()
        config = store.get_session(info.id).config
        with store.open_log(info.id, writer=False) as log:
            console_run = [r.coverage for r in log.records()]
    spec = RunSpec("grasp", "k", "towel-test", fixed_mab(ParamSpace.paper(), 3, 5).to_dict(), twin=TINY.twin)
    assert spec.config == config
    study_run = [t["coverage"] for t in execute_run(spec.to_dict())["rows"]["trials"]]
    assert len(console_run) == 3 and study_run == console_run


def test_stale_run_folders_of_dead_processes_are_removed(tmp_path):
    from studies.worker import remove_stale_run_dirs

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / f"flinglab-run-{dead.pid}-abc" / "x").mkdir(parents=True)
    (tmp_path / f"flinglab-run-{os.getpid()}-def").mkdir()  # alive: this process
    (tmp_path / "flinglab-run-ghi").mkdir()  # no owner in its name: not ours to judge
    removed = remove_stale_run_dirs(tmp_path)
    assert removed == [str(tmp_path / f"flinglab-run-{dead.pid}-abc")]
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == [f"flinglab-run-{os.getpid()}-def", "flinglab-run-ghi"]


def test_paper_preset_says_its_expected_run_time(tmp_path, capsys):
    from console.cli import main

    assert main(["study", "priors", "--preset", "paper", "--estimate", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "expected run time: about" in err and "s per T-shirt trial" in err
    # 30 training garments x 50 trials, then 6 test garments x 3 priors x 20 seeds x one session of at
    # most 50 MAB trials, 2 x 5 x 3 CEM trials and 2 x 20 evaluation flings
    assert "at most 44,700 trials" in err, err
    assert not (tmp_path / "studies.sqlite").exists()  # nothing ran


def test_cli_refuses_bad_counts(tmp_path, capsys):
    from console.cli import main

    assert main(["study", "grasp", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert "--seeds must be >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["study", "nonsense"])


# -- the pieces --------------------------------------------------------------------------------------
def test_moving_average_and_post_convergence():
    x = [1.0, 2.0, 3.0, 4.0]
    assert stats.moving_average(x, 2).tolist() == [1.0, 1.5, 2.5, 3.5]
    rng = np.random.default_rng(0)
    y = rng.random(37)
    ma = stats.moving_average(y)
    assert ma[20] == pytest.approx(y[11:21].mean())
    assert stats.post_convergence(list(range(10))) == [8.0, 9.0]
    assert stats.post_convergence([5.0]) == [5.0]


def test_welch_matches_the_formula():
    a, b = [0.70, 0.74, 0.69, 0.80, 0.72], [0.75, 0.78, 0.81, 0.77]
    va, vb = np.var(a, ddof=1) / len(a), np.var(b, ddof=1) / len(b)
    t = (np.mean(a) - np.mean(b)) / math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    from scipy.stats import t as student

    assert stats.welch_p(a, b) == pytest.approx(2 * student.sf(abs(t), dof))
    assert math.isnan(stats.welch_p([0.5], b))


def test_paired_greater_matches_the_formula():
    a, b = [6.4, 7.1, 5.9, 6.8], [6.0, 6.2, 5.8, 6.1]
    d = np.subtract(a, b)
    t = d.mean() / (d.std(ddof=1) / math.sqrt(len(d)))
    from scipy.stats import t as student

    assert stats.paired_greater_p(a, b) == pytest.approx(student.sf(t, len(d) - 1))
    assert stats.paired_greater_p(b, a) == pytest.approx(student.cdf(t, len(d) - 1))
    assert math.isnan(stats.paired_greater_p([6.4], [6.0]))  # one pair: no test


def test_rule_3_flings_more_only_where_a_paired_test_says_so():
    from studies.stopping import _rule3_claim

    z1, ei1, b1 = ("zscore", 1.0, 6.2), ("one_step_ei", 0.01, 6.3), ("budget_ei", 0.01, 6.32)

    def claim(r3, r1, r2):
        units = {("budget_ei", 0.01): r3, ("zscore", 1.0): r1, ("one_step_ei", 0.01): r2}
        return _rule3_claim(units, (*b1[:2], float(np.mean(r3))), (*z1[:2], float(np.mean(r1))),
                            (*ei1[:2], float(np.mean(r2))))

    # a hair more on average, but not consistently: not "significantly more"
    assert claim([6.3, 6.34, 6.1, 6.5], [6.2, 6.2, 6.3, 6.1], [6.3, 6.31, 6.2, 6.4]).holds is False
    assert claim([8.1, 8.4, 7.9, 8.3], [6.2, 6.2, 6.3, 6.1], [6.3, 6.31, 6.2, 6.4]).holds is True
    assert claim([6.32], [6.2], [6.3]).holds is None  # one garment and seed: more, but no test
    assert claim([6.0], [6.2], [6.3]).holds is False  # fewer: not reproduced, test or not


def test_bootstrap_of_a_rule_that_always_stops_takes_one_fling():
    rng = np.random.default_rng(1)
    flings, final = stats.bootstrap_stopping([0.2, 0.4], lambda seq, g: True, 10, 500, rng)
    assert flings == 1.0 and final == pytest.approx(0.3, abs=0.05)
    flings, _ = stats.bootstrap_stopping([0.2, 0.4], lambda seq, g: False, 10, 50, rng)
    assert flings == 10.0  # never satisfied: the budget ends it


def test_run_json_names_the_commit_and_whether_python_files_were_changed():
    from studies.driver import _commit

    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    if head.returncode != 0:
        pytest.skip("not a git checkout")
    changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                             capture_output=True, text=True).stdout.splitlines()
    dirty = any(line.rstrip().endswith(".py") for line in changed)
    assert _commit() == head.stdout.strip() + ("-dirty" if dirty else "")


def test_category_reduction_is_judged_against_the_papers_lowest():
    """The claim is 57-87 % fewer: a category with fewer trials but less than 57 % fewer contradicts it,
    unless its uninformed MAB hit the cap (then the twin's reduction is only a lower bound)."""
    from studies.priors import reduction_verdict

    assert reduction_verdict({"towel": 0.6, "jeans": 0.9}, set(), 0.57) is True
    assert reduction_verdict({"towel": 0.6, "jeans": 0.2}, set(), 0.57) is False  # fewer, not 57 % fewer
    assert reduction_verdict({"towel": 0.6, "jeans": 0.2}, {"jeans"}, 0.57) is None
    assert reduction_verdict({"towel": -0.1, "jeans": 0.2}, {"jeans"}, 0.57) is False


def _finished_session(store: Store) -> int:
    from core.runner import SessionConfig

    store.ensure_garment("towel-test", "towel", "test")
    sid = store.create_session("towel-test", SessionConfig(), backend="twin")
    store.set_session_status(sid, "finished", "test")
    return sid


def test_import_run_moves_a_finished_session_and_refuses_duplicates(tmp_path):
    with Store(tmp_path / "worker.sqlite") as worker, Store(tmp_path / "study.sqlite") as study:
        rows = session_rows(worker, _finished_session(worker))
        sid = import_run(study, "grasp", "k/seed-0", {"spec": 1}, rows)
        assert study.get_session(sid).status == "finished"
        assert study_runs(study, "grasp")["k/seed-0"].spec == {"spec": 1}
        with pytest.raises(StoreError, match="already has run"):
            import_run(study, "grasp", "k/seed-0", {"spec": 1}, rows)
        unfinished = {**rows, "session": {**rows["session"], "status": "paused"}}
        with pytest.raises(StoreError, match="only finished sessions"):
            import_run(study, "grasp", "k/seed-1", {}, unfinished)
        assert len(study.list_sessions()) == 1  # the refused imports left nothing


def test_run_spec_refuses_a_bad_config_and_counts_its_trials():
    from core.params import ParamSpace
    from studies.protocol import TABLE1_EVALUATION, table1_config, training_config

    space = ParamSpace.paper()
    spec = RunSpec("priors", "k", "towel-test", training_config(space, 50, 0).to_dict())
    assert spec.expected_trials() == 50
    test = RunSpec("priors", "k", "towel-test", table1_config(space, None, 50, TINY.cem(2), 3, 0).to_dict(),
                   evaluate=TABLE1_EVALUATION, evaluations=20)
    assert test.expected_trials() == 50 + 2 * 2 * 3 + 2 * 20  # MAB, CEM, both actions' evaluations
    assert RunSpec.from_dict(test.to_dict()) == test
    with pytest.raises(ValueError, match="algorithm"):
        RunSpec("x", "k", "towel-test", {**spec.config, "algorithm": "magic"})
    with pytest.raises(ValueError, match="evaluation action"):
        RunSpec("x", "k", "towel-test", spec.config, evaluate=("best",), evaluations=2)
    with pytest.raises(ValueError, match="evaluations >= 1"):
        RunSpec("x", "k", "towel-test", spec.config, evaluate=TABLE1_EVALUATION)


def test_priors_can_be_built_from_chosen_sessions_only(tmp_path):
    from core.protocols import TrialRecord, TrialStatus
    from core.runner import SessionConfig
    from sessions.priors import prior_for

    with Store(tmp_path / "p.sqlite") as store:
        ids = []
        for name, coverage in (("towel-train-1", 0.8), ("towel-train-2", 0.6), ("towel-train-3", 0.1)):
            store.ensure_garment(name, "towel", "train")
            sid = store.create_session(name, SessionConfig(), backend="twin")
            with store.open_log(sid) as log:
                log.commit_initial({})
                rec = TrialRecord(0, Phase.MAB, SessionConfig().space.centre(), 3, status=TrialStatus.DONE,
                                  coverage=coverage)
                log.begin(rec)
                log.commit(rec, {})
                log.set_status("finished")
            ids.append(sid)
        chosen = prior_for(store, 16, "category", "towel", session_ids=ids[:2])
        assert chosen.mean[3] == pytest.approx(0.7)
        assert prior_for(store, 16, "category", "towel").mean[3] == pytest.approx(0.5)
