"""``flinglab study NAME [--preset quick|paper|tiny] [--seeds N] [--out DIR] [--workers N]
[--ray ADDRESS|local] [--db PATH]``.

Writes ``DIR/<study>/report.md`` (with ``plots/``, CSVs and ``run.json``) and ``DIR/README.md``, the
index of every study reported in DIR: where, on which commit, how long and under what load it ran, and
its claims; the runs' sessions go to ``DIR/studies.sqlite`` (or
``--db``), tagged with the study: ``flinglab --db DIR/studies.sqlite`` opens them in the console,
``flinglab export SESSION --db ...`` exports one.  Rerun the same command to resume after a kill.

Exit codes: 0 done, 2 bad options or a study that cannot go on, 130 interrupted (resumable).
"""

from __future__ import annotations

import argparse

from studies.spec import PRESETS, STUDY_NAMES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=(*STUDY_NAMES, "all"), help="the study (paper figure or table), or all")
    p.add_argument("--preset", choices=tuple(PRESETS), default="quick",
                   help="quick: ~10 min per study on two cores (default); paper: the paper's counts; "
                        "tiny: a smoke test")
    p.add_argument("--seeds", type=int, default=None, help="repetitions per configuration (preset's default)")
    p.add_argument("--out", default="flinglab-studies", help="folder for reports and the study database")
    p.add_argument("--db", default=argparse.SUPPRESS,
                   help="session database for the runs (default: OUT/studies.sqlite)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: one per core)")
    p.add_argument("--estimate", action="store_true",
                   help="print the trial count and the expected run time (one trial timed here); run nothing")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run on a Ray cluster (ADDRESS, e.g. ray://head:10001 or auto) or 'local' "
                        "(needs flinglab[cluster]; default: local worker processes, no Ray)")


def study_cli(args) -> int:
    import os
    import time
    from pathlib import Path

    from rich.console import Console

    from sessions.errors import StoreError
    from sessions.store import Store
    from studies.dispatch import make_dispatcher
    from studies.driver import StudyContext, StudyError, run_study, study_module

    err = Console(stderr=True)
    preset = PRESETS[args.preset]
    if args.seeds is not None and args.seeds < 1:
        err.print(f"[red]flinglab study: --seeds must be >= 1, got {args.seeds}[/red]")
        return 2
    if args.workers is not None and args.workers < 1:
        err.print(f"[red]flinglab study: --workers must be >= 1, got {args.workers}[/red]")
        return 2
    ctx = StudyContext(preset, args.seeds or preset.seeds)
    names = STUDY_NAMES if args.name == "all" else (args.name,)
    out = Path(args.out)
    db = getattr(args, "db", None) or out / "studies.sqlite"
    modules = [study_module(n) for n in names]
    trials = {m.NAME: m.estimate(ctx) for m in modules}
    err.print(f"{', '.join(names)} · {ctx.describe()} · at most {sum(trials.values()):,} trials "
              f"({', '.join(f'{k} {v:,}' for k, v in trials.items())})")
    if preset.name == "paper" or args.estimate:
        workers = args.workers or os.cpu_count() or 1
        per_trial = probe_trial_s()
        hours = sum(trials.values()) * per_trial / workers / 3600
        ray_note = "; Ray: divide by its CPUs instead" if args.ray else ""
        err.print(f"[b]expected run time: about {hours:.1f} h[/b] ({per_trial:.1f} s per T-shirt trial "
                  f"measured here just now, {workers} worker(s){ray_note}"
                  "); Ctrl-C stops it, the same command resumes it")
    if args.estimate:
        return 0
    dispatcher = None
    try:
        out.mkdir(parents=True, exist_ok=True)
        with Store(db) as store:
            dispatcher = make_dispatcher(args.workers, args.ray)
            err.print(f"runs on {dispatcher.label}; sessions in {store.path}")
            for module in modules:
                t0 = time.perf_counter()
                outcome = run_study(module, ctx, store, dispatcher, out, console=err, log=err.print)
                wall = time.perf_counter() - t0
                err.print(f"[b green]{module.NAME}[/b green]: {outcome.report} · {wall:.0f} s, "
                          f"{outcome.runs_run} run(s) / {outcome.trials_run} trials run, "
                          f"{outcome.runs_skipped} already done")
        err.print(f"index: {write_index(out)}")
    except KeyboardInterrupt:
        err.print("[yellow]interrupted: finished runs are kept; run the same command to resume[/yellow]")
        return 130
    except (StudyError, StoreError, RuntimeError, ValueError, OSError) as exc:
        err.print(f"[red]flinglab study: {exc}[/red]")
        return 2
    finally:
        if dispatcher is not None:
            dispatcher.close()
    return 0


def write_index(out) -> str:
    """``OUT/README.md``: every study reported in ``OUT`` (this run's and earlier ones'), with where and
    how long it ran (``run.json``: commit, wall time, trials, load average at its start and end) and its
    claims (``claims.csv``), linked to the reports."""
    import csv
    import json
    from pathlib import Path

    from studies.report import Table, table_markdown

    out = Path(out)
    parts, runs = ["# FlingLab studies", ""], []
    for name in STUDY_NAMES:
        folder = out / name
        if not (folder / "report.md").exists():
            continue
        info = json.loads((folder / "run.json").read_text()) if (folder / "run.json").exists() else {}
        load = [f"{la[0]:.1f}" for la in (info.get("load_average_start"), info.get("load_average")) if la]
        runs.append((f"[{name}]({name}/report.md)", info.get("preset"), info.get("seeds"),
                     info.get("trials_run"), info.get("runs_skipped"), info.get("wall_s"),
                     info.get("runs_cpu_s"), " → ".join(load), info.get("dispatcher"),
                     info.get("flinglab_commit")))
        with (folder / "claims.csv").open(newline="") as f:
            rows = list(csv.reader(f))
        claims = Table("Claims", rows[0], rows[1:])
        parts += [f"## [{name}]({name}/report.md)", "", table_markdown(claims), ""]
    table = Table("Runs (the last invocation of each study; run.json)", (
        "study", "preset", "seeds", "trials run", "runs skipped", "wall (s)", "CPU in runs (s)",
        "load (1-min, start → end)", "where", "commit"), runs)
    parts[2:2] = [table_markdown(table), ""]
    path = out / "README.md"
    path.write_text("\n".join(parts).rstrip() + "\n")
    return str(path)


def probe_trial_s() -> float:
    """Seconds one T-shirt fling cycle takes on the twin here (one measured trial after a warm-up)."""
    import time

    from studies.twin import twin_stack

    stack = twin_stack("tshirt-test", None, 0)
    try:
        from core.params import ParamSpace

        params = ParamSpace.paper().centre()
        stack.executor.execute(params)
        t0 = time.perf_counter()
        stack.executor.execute(params)
        stack.sensor.measure()
        return time.perf_counter() - t0
    finally:
        stack.close()
