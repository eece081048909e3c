"""The ``flinglab`` command line.  Thin on purpose: it parses, then hands over to the module that owns
the work.  Modules are imported only for the command that needs them, so ``flinglab --help`` is quick.
"""

from __future__ import annotations

import os

# Multi-threaded OpenBLAS makes scipy's small dense solves (the GP baseline) 7x slower on two cores
# (scipy#22438); set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import importlib
import json
import sys
from collections.abc import Sequence

# bench target -> module with ``add_arguments(parser)`` and ``run(args) -> dict``.
BENCH_TARGETS = {
    "core": "core.bench",
    "robot": "robot.bench",
    "vision": "vision.bench",
    "sessions": "sessions.bench",
    "twin": "robot.sim.bench",
    "console": "console.bench",
}


def _add_backend_options(p: argparse.ArgumentParser, *, top: bool = True) -> None:
    # A subcommand repeats the options (so they may follow it) without resetting what came before it.
    def default(value):
        return value if top else argparse.SUPPRESS

    p.add_argument("--robot", choices=("twin", "ur5"), default=default("twin"),
                   help="arm backend: the built-in digital twin (default) or a real UR5 over ur_rtde")
    p.add_argument("--host", default=default(None), help="UR controller address (with --robot ur5)")
    p.add_argument("--gripper", choices=("robotiq", "none"), default=default(None),
                   help="robotiq: the Robotiq URCap on the UR controller (default with --robot ur5); none: "
                        "the grasp is set and confirmed by hand. The twin has its own jaws by default")
    p.add_argument("--camera", default=default(None),
                   help="camera: 'twin' (default on the twin), a device index or /dev path, a video file "
                        "or an image folder")
    p.add_argument("--db", default=default(None),
                   help="session database (default: $FLINGLAB_DB or <data dir>/flinglab.sqlite)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flinglab",
        description="Learn single-arm garment fling motions. With no command, opens the operator console "
                    "on the digital twin.",
    )
    _add_backend_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = sub.add_parser("run", help="run a learning session without the console")
    _add_backend_options(run, top=False)
    run.add_argument("--headless", action="store_true", required=True,
                     help="no console; rich progress on the terminal")
    run.add_argument("--garment", default="towel-test", help="twin garment name, or a name for a real one")
    run.add_argument("--category", default=None, help="garment category (real garments)")
    run.add_argument("--algorithm", default="mab+cem",
                     choices=("mab+cem", "mab", "cem", "bo", "random"))
    run.add_argument("--repeats", type=int, default=None, help="repetitions per action (baselines)")
    run.add_argument("--prior", default="uninformed", choices=("uninformed", "all", "category"))
    run.add_argument("--max-trials", type=int, default=None, help="cap on MAB / baseline trials")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--session", default=None, help="resume this session id instead of starting one")
    run.add_argument("--json", action="store_true", help="print a JSON summary at the end")

    bench = sub.add_parser("bench", help="print speed and memory figures",
                           description="TARGET's benchmarks; 'flinglab bench TARGET --help' lists options.")
    bench.add_argument("target", choices=tuple(BENCH_TARGETS))
    bench.add_argument("options", nargs=argparse.REMAINDER, help="options of that target, e.g. --json")

    emu = sub.add_parser("emulate-ur", help="run a loopback UR controller emulator (RTDE, dashboard, script)")
    emu.add_argument("--host", default="127.0.0.1", help="loopback address to bind (127.0.0.0/8 only)")
    emu.add_argument("--controller", choices=("cb3", "e-series"), default="cb3",
                     help="controller to emulate: CB3 (125 Hz) or e-Series (500 Hz)")

    export = sub.add_parser("export", help="write a session's trials and summary")
    export.add_argument("session", help="session id")
    export.add_argument("--format", choices=("csv", "json"), default="csv")
    export.add_argument("--out", default=None, help="output file (default: stdout)")
    export.add_argument("--db", default=argparse.SUPPRESS, help="session database (as for the console)")

    _add_study_parser(sub)
    return parser


def _add_study_parser(sub) -> None:
    from studies.cli import add_arguments  # argparse only; the study machinery loads when one runs

    study = sub.add_parser("study", help="run one of the paper's experiments on the twin, with a report",
                           description="Reproduce a figure or table of the paper on the digital twin: "
                                       "Markdown report, CSV, plots, and the runs as sessions.")
    add_arguments(study)


def run_study(args) -> int:
    from studies.cli import study_cli

    return study_cli(args)


def run_bench(target: str, options: Sequence[str]) -> int:
    """Import only the chosen target's module (some pull in numba or OpenCV) and let it add options."""
    module = importlib.import_module(BENCH_TARGETS[target])
    parser = argparse.ArgumentParser(prog=f"flinglab bench {target}")
    parser.add_argument("--json", action="store_true", help="print figures as JSON")
    add = getattr(module, "add_arguments", None)
    if add is not None:
        add(parser)
    args = parser.parse_args(list(options))
    _print_figures(module.run(args), args.json)
    return 0


def _print_figures(figures: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(figures, indent=2, default=float))
        return
    from rich.console import Console
    from rich.pretty import Pretty

    Console().print(Pretty(figures, expand_all=True))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command is None:
            from console.app import run_app

            return run_app(args)
        if args.command == "run":
            from console.headless import run_headless

            return run_headless(args)
        if args.command == "bench":
            return run_bench(args.target, args.options)
        if args.command == "emulate-ur":
            from robot.emulator import serve_forever

            return serve_forever(args.host, controller=args.controller)
        if args.command == "export":
            from sessions.export import export_cli

            return export_cli(args)
        if args.command == "study":
            return run_study(args)
    except KeyboardInterrupt:
        return 130
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
