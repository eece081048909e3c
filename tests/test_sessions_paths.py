"""Where the database lives: XDG default, FLINGLAB_DB, --db; created on first use; shown to the operator."""

import argparse

from sessions.bench import add_arguments, run
from sessions.paths import (
    data_dir_for,
    default_data_dir,
    default_db_path,
    describe_locations,
    display_path,
    resolve_db_path,
)
from sessions.store import Store


def test_default_follows_xdg_then_home(tmp_path, monkeypatch):
    monkeypatch.delenv("FLINGLAB_DB", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert default_db_path() == tmp_path / "xdg" / "flinglab" / "flinglab.sqlite"
    monkeypatch.setenv("XDG_DATA_HOME", "")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_data_dir() == tmp_path / "home" / ".local" / "share" / "flinglab"
    monkeypatch.setenv("XDG_DATA_HOME", "relative/ignored")  # the spec says relative values are invalid
    assert default_data_dir() == tmp_path / "home" / ".local" / "share" / "flinglab"


def test_first_run_creates_the_directory_and_says_where_it_writes(tmp_path, monkeypatch):
    monkeypatch.delenv("FLINGLAB_DB", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    with Store() as store:
        assert store.path == tmp_path / "xdg" / "flinglab" / "flinglab.sqlite" and store.path.is_file()
        loc = store.locations()
    assert loc == {"database": str(store.path), "files": str(tmp_path / "xdg" / "flinglab" / "flinglab-data"),
                   "chosen_by": "default (XDG data directory)"}


def test_env_then_flag_override(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("FLINGLAB_DB", str(tmp_path / "env" / "lab.sqlite"))
    env_path = resolve_db_path(None)
    assert env_path == tmp_path / "env" / "lab.sqlite" and env_path.parent.is_dir()
    assert describe_locations(env_path)["chosen_by"] == "$FLINGLAB_DB"
    flag = resolve_db_path(str(tmp_path / "flag" / "x.db"))
    assert flag == tmp_path / "flag" / "x.db" and describe_locations(flag)["chosen_by"] == "--db"
    assert data_dir_for(flag) == tmp_path / "flag" / "x-data"
    assert not (tmp_path / "xdg").exists()


def test_bench_runs_small_and_reports_what_it_measured(tmp_path):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--commits", "5", "--trials", "40", "--runs", "2", "--dir", str(tmp_path)])
    figures = run(args)
    assert figures["commit"]["commit"]["n"] == 5 and figures["commit"]["baseline_raw_sqlite_commit"]["n"] == 5
    assert figures["resume"]["trials"] == 40 and figures["resume"]["resume"]["n"] == 2
    assert figures["resume"]["median_s"] > 0 and isinstance(figures["resume"]["meets_target"], bool)
    assert list(tmp_path.iterdir()) == []  # its temporary databases are gone


def test_paths_are_shown_home_relative(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert display_path(tmp_path / "home" / ".local" / "share" / "flinglab" / "flinglab.sqlite") == \
        "~/.local/share/flinglab/flinglab.sqlite"
    assert display_path(tmp_path / "elsewhere" / "lab.sqlite") == str(tmp_path / "elsewhere" / "lab.sqlite")
