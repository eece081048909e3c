"""``flinglab bench console``: key press to screen update latency while a twin session streams trials.

The console runs headless under Textual's pilot on the digital twin (a coarse mesh so trials come
quickly); on the Learning screen the arm grid's, then the arm table's cursor is moved with up/down, and
each sample is the time from posting the key to the first repaint of the widget showing the new cursor
place (its ``render_line`` is wrapped to stamp that moment).  Presses are spaced by seeded random gaps
(``GAP_S``), so they land at every point of a trial's cycle, not in step with it.  The same measurement
with no session running, in the same process, is the baseline; the ratio says what the streaming robot
worker costs the UI.

Before the presses, trials stream for ``--quiet-s`` with nobody typing, and the event loop's thread CPU
time per trial is reported: what streaming costs the UI's thread, nearly independent of the machine's
load (the latencies are not: on a loaded machine the scheduler's delays dominate them).

Old against new under the same load: ``--baseline REV`` (a git revision, or a folder holding a checkout)
runs this bench ``--rounds`` times on each code, in child processes, alternating ABBA..., and reports
the figures of every run with its load, the samples of all rounds pooled per code, and the ratios (the
baseline's console driven by this bench's code, so both are measured alike).  ``--compare OLD.json``
sets an earlier run's figures beside these instead (then run both under the same load yourself).
``meets_target`` says whether both streaming p99s are within the console's target, 34 ms.
"""

from __future__ import annotations

import asyncio
import io
import json
import os
import random
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

from core.timing import summarise_s

BENCH_TWIN = {"refine": 0.6}
# MAB with the EI stop off and a cap no machine reaches during the bench: trials stream for the whole
# measurement.  (A cap of 200 was reached on a quiet machine, where trials come faster: CEM, execution
# and the end of the session followed, the console switched to the Execution and Review screens, and
# the keys no longer reached the widget being measured.)
BENCH_SESSION = {"stop": {"max_trials": 100_000, "ei_threshold": None}}


QUIET_S = 20.0  # trials stream, nobody types: the event loop's own CPU per trial
TARGET_P99_MS = 34.0  # the console's target: key to repaint p99 while trials stream
MEASUREMENTS = ("streaming", "streaming_grid", "idle_baseline")
GAP_S = (0.05, 0.35)  # between a repaint and the next press (uniform, seeded)
SEED = 14
SETUP_S = 900.0  # the setup is not measured; numba compiles the twin on first use (minutes under load)
REPO = Path(__file__).resolve().parents[1]


def add_arguments(parser) -> None:
    parser.add_argument("--presses", type=int, default=120, help="key presses per measurement")
    parser.add_argument("--garment", default="towel-test", help="twin garment")
    parser.add_argument("--quiet-s", type=float, default=QUIET_S,
                        help="seconds of streaming with nobody typing, for the event loop's CPU per trial")
    parser.add_argument("--baseline", metavar="REV", default=None,
                        help="old code to compare with under the same load: a git revision of this "
                             "repository or a folder with a checkout; runs both codes --rounds times, "
                             "alternating (default: this code only)")
    parser.add_argument("--rounds", type=int, default=2, help="runs of each code with --baseline")
    parser.add_argument("--compare", metavar="JSON", default=None,
                        help="an earlier run's --json output (e.g. of another commit, run under the same "
                             "load): adds its figures and the ratios of this run's to them "
                             "(default: no comparison)")


class RepaintClock:
    """Stamps the first repaint of ``table`` whose cursor is on ``want``."""

    def __init__(self, table) -> None:
        self.table = table
        self.want: int | None = None
        self.t1: float | None = None
        self.painted = asyncio.Event()
        inner = table.render_line

        def render_line(y: int):
            if self.want is not None and self.t1 is None and table.cursor_row == self.want:
                self.t1 = time.perf_counter()
                self.painted.set()
            return inner(y)

        table.render_line = render_line


def _not_measurable(app, table, screen) -> str | None:
    """Why a key posted now would not reach ``table`` on ``screen`` (another screen or a dialog on top,
    the focus elsewhere), with the session's state and last trial; None when it would."""
    if app.screen is screen and table.has_focus:
        return None
    where = (f"the {type(app.screen).__name__} is showing" if app.screen is not screen
             else f"the focus is on {app.focused!r}")
    last = app.records[-1] if app.records else None
    trial = (f"; last trial {last.idx}: {last.status.value} {last.failure.value if last.failure else ''} "
             f"{last.message}".rstrip() if last else "")
    return f"{where} (session {app.state.value}, {len(app.records)} trials{trial})"


async def _latencies(pilot, table, presses: int, rng: random.Random) -> list[float]:
    from textual import events

    app = pilot.app
    clock = RepaintClock(table)
    table.focus()
    await pilot.pause()
    screen = table.screen
    samples = []
    for i in range(presses):
        why = _not_measurable(app, table, screen)
        if why:
            raise RuntimeError(f"press {i}: the keys cannot reach {table.id}: {why}")
        key, want = ("down", 1) if i % 2 == 0 else ("up", 0)
        clock.want, clock.t1 = want, None
        clock.painted.clear()
        t0 = time.perf_counter()
        app.post_message(events.Key(key, None))  # as a terminal's key arrives; pilot.press would
        try:  # then wait for the process to go idle, which it never does while the twin simulates
            await asyncio.wait_for(clock.painted.wait(), 5.0)
        except TimeoutError:
            why = _not_measurable(app, table, screen) or f"on screen, focused, cursor on {table.cursor_row}"
            raise RuntimeError(f"press {i}: {table.id} did not repaint within 5 s: {why}") from None
        samples.append(clock.t1 - t0)
        await asyncio.sleep(rng.uniform(*GAP_S))
    return samples


async def _bench(presses: int, garment: str, db: Path, quiet_s: float) -> dict:
    from console.app import create_app
    from console.components.arm_grid import ArmGrid
    from console.components.arm_table import ArmTable
    from console.testing import drive_new_session, wait_until

    rng = random.Random(SEED)
    app = create_app(db=str(db), config_overrides=BENCH_SESSION, twin_overrides=BENCH_TWIN)
    async with app.run_test(size=(100, 30)) as pilot:
        await drive_new_session(pilot, garment, settle_s=SETUP_S)  # a cold JIT: minutes
        await wait_until(pilot, lambda: len(app.records) >= 2, SETUP_S, "trials to stream")
        grid = app.screen.query_one("#arm-grid", ArmGrid)
        table = app.screen.query_one("#arm-table", ArmTable)
        # What streaming costs the event loop, in CPU (the UI runs on this thread): wall-clock latency
        # on a loaded machine is mostly the scheduler's; this is the work behind it.
        cpu0, wall0, n_quiet = time.thread_time(), time.perf_counter(), len(app.records)
        await asyncio.sleep(quiet_s)
        loop_cpu_s, quiet_trials = time.thread_time() - cpu0, len(app.records) - n_quiet
        quiet_wall_s = time.perf_counter() - wall0
        n0 = len(app.records)
        t0 = time.perf_counter()
        streaming_grid = await _latencies(pilot, grid, presses, rng)
        await pilot.press("g")  # the table view, measured as before the grid existed
        streaming = await _latencies(pilot, table, presses, rng)
        wall = time.perf_counter() - t0
        trials_during = len(app.records) - n0
        if not app.robot_busy:
            raise RuntimeError("the session stopped streaming during the measurement")
        await pilot.press("ctrl+x")
        await wait_until(pilot, lambda: not app.robot_busy, 60, "the stop")
        idle = await _latencies(pilot, table, presses, rng)
    samples = {"streaming": streaming, "streaming_grid": streaming_grid, "idle_baseline": idle}
    return {
        **{m: _ms(summarise_s(samples[m])) for m in MEASUREMENTS},
        "median_ratio_streaming_vs_idle": float(np.median(streaming) / np.median(idle)),
        "event_loop_cpu_while_streaming": {
            "ms_per_trial": 1e3 * loop_cpu_s / max(1, quiet_trials), "fraction": loop_cpu_s / quiet_wall_s,
            "trials": quiet_trials, "seconds": round(quiet_wall_s, 2)},
        "trials_streamed_during_measurement": trials_during,
        "measurement_wall_s": round(wall, 2),
        "garment": garment,
        "twin": BENCH_TWIN,
        "samples_ms": {m: [round(1e3 * x, 3) for x in samples[m]] for m in MEASUREMENTS},
    }


def _ms(s: dict) -> dict:
    return {"n": s["n"], "median_ms": s["median_us"] / 1e3, "p99_ms": s["p99_us"] / 1e3,
            "max_ms": s["max_us"] / 1e3}


def _meets_target(figures: dict) -> bool:
    return all(figures[m]["p99_ms"] <= TARGET_P99_MS for m in MEASUREMENTS[:2])


def run(args) -> dict:
    if args.baseline:
        return interleaved(args)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="flinglab-bench-console-") as tmp:
        figures = asyncio.run(_bench(args.presses, args.garment, Path(tmp) / "bench.sqlite", args.quiet_s))
    figures["load_average_1min"] = {"start": load_before[0], "end": os.getloadavg()[0]}
    figures["target_p99_ms"] = TARGET_P99_MS
    figures["meets_target"] = _meets_target(figures)
    if args.compare:
        figures["compared"] = compare(json.loads(Path(args.compare).read_text()), figures)
    return figures


def compare(before: dict, after: dict) -> dict:
    """Per measurement: the earlier run's median and p99, this run's, and this run's over the earlier
    (below 1: faster now)."""
    out = {"before_load_average_1min": before.get("load_average_1min")}
    cpu = "event_loop_cpu_while_streaming"
    if cpu in before and cpu in after:
        out[cpu] = {"ms_per_trial": [before[cpu]["ms_per_trial"], after[cpu]["ms_per_trial"]],
                    "ratio": after[cpu]["ms_per_trial"] / before[cpu]["ms_per_trial"]}
    for m in MEASUREMENTS:
        if m in before and m in after:
            b, a = before[m], after[m]
            out[m] = {"median_ms": [b["median_ms"], a["median_ms"]], "p99_ms": [b["p99_ms"], a["p99_ms"]],
                      "median_ratio": a["median_ms"] / b["median_ms"], "p99_ratio": a["p99_ms"] / b["p99_ms"]}
    return out


# -- old against new, under the same load ------------------------------------------------------------
def baseline_tree(rev: str) -> Path:
    """A folder holding the baseline code: ``rev`` itself if it is one, else the git revision exported
    (once per commit, kept in the temp folder so numba's cache there survives between runs)."""
    if Path(rev).is_dir():
        return Path(rev).resolve()
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                         capture_output=True, text=True)
    if sha.returncode != 0:
        raise SystemExit(f"flinglab bench console: --baseline {rev!r} is neither a folder nor a git "
                         f"revision of {REPO}")
    tree = Path(tempfile.gettempdir()) / f"flinglab-bench-baseline-{sha.stdout.strip()[:12]}"
    if not (tree / "console" / "app.py").exists():
        tree.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", sha.stdout.strip()], capture_output=True,
                                 check=True).stdout
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(tree, filter="data")
    return tree


def _child(tree: Path, args) -> dict:
    """One measurement of the console in ``tree``, by this file's code, in a process of its own."""
    argv = [str(Path(__file__).resolve()), "--json", "--presses", str(args.presses),
            "--garment", args.garment, "--quiet-s", str(args.quiet_s)]
    code = (f"import runpy, sys; sys.argv = {argv!r}; "
            f"runpy.run_path({str(Path(__file__).resolve())!r}, run_name='__main__')")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"bench child in {tree} failed ({out.returncode}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout)


def interleaved(args) -> dict:
    """Both codes ``args.rounds`` times each, ABBA..., in child processes; pooled and per run."""
    trees = {"baseline": baseline_tree(args.baseline), "current": REPO}
    runs: dict[str, list[dict]] = {"baseline": [], "current": []}
    order = []
    for r in range(args.rounds):
        order += ["baseline", "current"] if r % 2 == 0 else ["current", "baseline"]
    for code in order:
        runs[code].append(_child(trees[code], args))
    pooled = {}
    for code, results in runs.items():
        pooled[code] = {m: _ms(summarise_s([x / 1e3 for res in results for x in res["samples_ms"][m]]))
                        for m in MEASUREMENTS}
        pooled[code]["event_loop_cpu_ms_per_trial"] = float(np.mean(
            [res["event_loop_cpu_while_streaming"]["ms_per_trial"] for res in results]))
        pooled[code]["load_average_1min"] = [res["load_average_1min"] for res in results]
    b, c = pooled["baseline"], pooled["current"]
    ratios = {m: {k: c[m][k] / b[m][k] for k in ("median_ms", "p99_ms", "max_ms")} for m in MEASUREMENTS}
    cpu = "event_loop_cpu_ms_per_trial"
    ratios[cpu] = c[cpu] / b[cpu]
    for results in runs.values():
        for res in results:
            del res["samples_ms"]
    return {"baseline": str(args.baseline), "trees": {k: str(v) for k, v in trees.items()}, "order": order,
            "pooled": pooled, "current_over_baseline": ratios, "runs": runs, "target_p99_ms": TARGET_P99_MS,
            "meets_target": _meets_target(c)}


def _main() -> None:
    """A child of :func:`interleaved` (this file run as a script, against the code on ``PYTHONPATH``)."""
    import argparse

    parser = argparse.ArgumentParser(prog="flinglab bench console")
    parser.add_argument("--json", action="store_true")
    add_arguments(parser)
    args = parser.parse_args(sys.argv[1:])
    print(json.dumps(run(args), default=float))


if __name__ == "__main__":
    _main()
