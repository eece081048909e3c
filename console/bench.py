"""``flinglab bench console``: key press to screen update latency while a twin session streams trials.

The console runs headless under Textual's pilot on the digital twin (a coarse mesh so trials come
quickly); on the Learning screen the arm table's cursor is moved with up/down, and each sample is the
time from just before ``pilot.press`` to the first repaint of the table showing the new cursor row (its
``render_line`` is wrapped to stamp that moment).  The same measurement with no session running, in the
same process, is the baseline; the ratio says what the streaming robot worker costs the UI.  The arm
grid (the Learning screen's default view) is measured the same way while trials stream.

Before the presses, trials stream for ``QUIET_S`` with nobody typing, and the event loop's thread CPU
time per trial is reported: what streaming costs the UI's thread, nearly independent of the machine's
load (the latencies are not: on a loaded machine the scheduler's delays dominate them).

``--compare`` sets an earlier run's figures beside these (run both under the same load: the load
average is part of the figures), and ``meets_target`` says whether both streaming p99s are within
issue 14's 34 ms.

The run takes about two seconds per press while trials stream: ``pilot.press`` then waits for the
process to go idle (at most 1 s, twice), which it never does while the twin simulates.  That wait comes
after the repaint and is not part of the sample.
"""

from __future__ import annotations

import asyncio
import json
import os
import tempfile
import time
from pathlib import Path

from core.timing import summarise_s

BENCH_TWIN = {"refine": 0.6}
# A long MAB phase: trials keep streaming for the whole measurement.
BENCH_SESSION = {"stop": {"max_trials": 200, "ei_threshold": 1e-6}}


QUIET_S = 20.0  # trials stream, nobody types: the event loop's own CPU per trial
TARGET_P99_MS = 34.0  # issue 14's "Done when": key to repaint p99 while trials stream
MEASUREMENTS = ("streaming", "streaming_grid", "idle_baseline")


def add_arguments(parser) -> None:
    parser.add_argument("--presses", type=int, default=40, help="key presses per measurement (default 40)")
    parser.add_argument("--garment", default="towel-test", help="twin garment")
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
        inner = table.render_line

        def render_line(y: int):
            if self.want is not None and self.t1 is None and table.cursor_row == self.want:
                self.t1 = time.perf_counter()
            return inner(y)

        table.render_line = render_line


async def _latencies(pilot, table, presses: int) -> list[float]:
    clock = RepaintClock(table)
    table.focus()
    await pilot.pause()
    samples = []
    for i in range(presses):
        key, want = ("down", 1) if i % 2 == 0 else ("up", 0)
        clock.want, clock.t1 = want, None
        t0 = time.perf_counter()
        await pilot.press(key)
        deadline = t0 + 5.0
        while clock.t1 is None and time.perf_counter() < deadline:
            await asyncio.sleep(0.0005)
        if clock.t1 is None:
            raise RuntimeError(f"press {i}: the table did not repaint within 5 s")
        samples.append(clock.t1 - t0)
        await pilot.pause(0.01)
    return samples


async def _bench(presses: int, garment: str, db: Path) -> dict:
    from console.app import create_app
    from console.components.arm_grid import ArmGrid
    from console.components.arm_table import ArmTable
    from console.testing import drive_new_session, wait_until

    app = create_app(db=str(db), config_overrides=BENCH_SESSION, twin_overrides=BENCH_TWIN)
    async with app.run_test(size=(100, 30)) as pilot:
        await drive_new_session(pilot, garment, settle_s=120)
        await wait_until(pilot, lambda: len(app.records) >= 2, 120, "trials to stream")
        grid = app.screen.query_one("#arm-grid", ArmGrid)
        table = app.screen.query_one("#arm-table", ArmTable)
        # What streaming costs the event loop, in CPU (the UI runs on this thread): wall-clock latency
        # on a loaded machine is mostly the scheduler's; this is the work behind it.
        cpu0, wall0, n_quiet = time.thread_time(), time.perf_counter(), len(app.records)
        await pilot.pause(QUIET_S)
        loop_cpu_s, quiet_trials = time.thread_time() - cpu0, len(app.records) - n_quiet
        quiet_wall_s = time.perf_counter() - wall0
        n0 = len(app.records)
        t0 = time.perf_counter()
        streaming_grid = await _latencies(pilot, grid, presses)
        await pilot.press("g")  # the table view, measured as before the grid existed
        streaming = await _latencies(pilot, table, presses)
        wall = time.perf_counter() - t0
        trials_during = len(app.records) - n0
        if not app.robot_busy:
            raise RuntimeError("the session stopped streaming during the measurement")
        await pilot.press("ctrl+x")
        await wait_until(pilot, lambda: not app.robot_busy, 60, "the stop")
        idle = await _latencies(pilot, table, presses)
    return {
        "streaming": _ms(summarise_s(streaming)),
        "streaming_grid": _ms(summarise_s(streaming_grid)),
        "idle_baseline": _ms(summarise_s(idle)),
        "median_ratio_streaming_vs_idle": float(
            summarise_s(streaming)["median_us"] / summarise_s(idle)["median_us"]),
        "event_loop_cpu_while_streaming": {
            "ms_per_trial": 1e3 * loop_cpu_s / max(1, quiet_trials), "fraction": loop_cpu_s / quiet_wall_s,
            "trials": quiet_trials, "seconds": round(quiet_wall_s, 2)},
        "trials_streamed_during_measurement": trials_during,
        "measurement_wall_s": round(wall, 2),
        "garment": garment,
        "twin": BENCH_TWIN,
    }


def _ms(s: dict) -> dict:
    return {"n": s["n"], "median_ms": s["median_us"] / 1e3, "p99_ms": s["p99_us"] / 1e3,
            "max_ms": s["max_us"] / 1e3}


def run(args) -> dict:
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="flinglab-bench-console-") as tmp:
        figures = asyncio.run(_bench(args.presses, args.garment, Path(tmp) / "bench.sqlite"))
    figures["load_average_1min"] = {"start": load_before[0], "end": os.getloadavg()[0]}
    figures["target_p99_ms"] = TARGET_P99_MS
    figures["meets_target"] = all(figures[m]["p99_ms"] <= TARGET_P99_MS for m in MEASUREMENTS[:2])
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
