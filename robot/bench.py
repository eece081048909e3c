"""``flinglab bench robot [--json]``: what the UR5 motion path costs on this machine.

(a) Planning: ``plan_cycle`` (Ruckig segments sampled at the control rate) + ``SafetyChecker.check_plan``
    of one whole fling cycle, per robot model (target: < 5 ms median), timed over ``--repeat`` calls.
(b) Plan transfer to the driver process: the joint samples of one whole e-Series cycle as one pickled
    array over a pipe vs. through shared memory (created, filled, attached and copied out), and the
    whole ``CheckedPlan`` pickled as ``UR5Arm`` sends it; medians over ``--repeat`` crossings.
(c) Streaming: one whole cycle against the loopback emulator at ``--rate`` Hz (500 = e-Series), with
    the driver in its own process (``UR5Arm``, the product) and in this process (``URDriver``, as
    before the driver had its own process), each quiet and loaded.  Loaded: this process runs a
    GIL-holding pure-Python loop in a thread and another process keeps a core busy, for the whole
    cycle.  The interval between consecutive servoJ commands, as the emulator received them and as the
    driver sent them, against the control period (the baseline: what a perfect loop would give), and
    the watchdog expiries.
(d) Stop latency: ``--stop-requests`` stops, each at a uniformly random point of a streamed shake;
    the latency is from ``request_stop()`` to the last servoJ sent (0 if none went out after it).
"""

from __future__ import annotations

import argparse
import pickle
import random
import threading
import time
from dataclasses import replace
from multiprocessing import shared_memory

import numpy as np

from core.params import ParamSpace
from core.protocols import FailureCode
from core.timing import summarise_s, time_calls
from robot.arm import CyclePlan, SegmentKind
from robot.config import MotionConfig, SafetyLimits
from robot.primitives import plan_cycle, reset_configurations
from robot.safety import SafetyChecker

PLAN_TARGET_MS = 5.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeat", type=int, default=200, help="timed plan+check calls per model (>= 200)")
    parser.add_argument("--rate", type=int, choices=(125, 500), default=500, help="streaming rate in Hz")
    parser.add_argument("--no-stream", action="store_true", help="skip the emulator runs (c) and (d)")
    parser.add_argument("--stop-requests", type=int, default=100,
                        help="stops at random points of a stream, per driver (0 skips)")


def plan_figures(model: str, repeat: int) -> dict:
    config = MotionConfig(robot_model=model)
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    params = ParamSpace().centre()
    q_up, _ = reset_configurations(config)
    plan = plan_cycle(params, config)
    timing = time_calls(lambda: checker.check_plan(plan_cycle(params, config), q_up), repeat=repeat)
    return {"model": model, "control_period_s": config.control_period_s,
            "samples": int(sum(s.trajectory.n_samples for s in plan.segments)),
            "cycle_duration_s": round(plan.duration_s, 3), "plan_and_check": timing,
            "median_vs_target": timing["median_us"] / (PLAN_TARGET_MS * 1e3)}


def _stream_config(rate_hz: int) -> tuple[str, MotionConfig]:
    controller, model = ("e-series", "ur5e") if rate_hz == 500 else ("cb3", "ur5")
    # The default fling and shakes; quicker resets so the run is mostly streaming.
    return controller, MotionConfig(robot_model=model, move_speed_rad_s=3.0, move_accel_rad_s2=10.0,
                                    move_jerk_rad_s3=200.0)


# ---- (b) plan transfer ------------------------------------------------------------------------------
def _transfer_peer(conn) -> None:
    """The receiving side: answers each crossing with the time the samples were usable here."""
    while True:
        msg = conn.recv()
        if msg is None:
            return
        kind, payload = msg
        if kind == "shm":
            name, shape = payload
            shm = shared_memory.SharedMemory(name=name)
            np.ndarray(shape, dtype=float, buffer=shm.buf).copy()  # the driver keeps its own copy
            shm.close()
        else:
            pickle.loads(payload)
        conn.send(time.monotonic())


def transfer_figures(repeat: int) -> dict:
    from robot.ur5 import _CTX

    _, config = _stream_config(500)
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    q_up, _ = reset_configurations(config)
    checked = checker.check_plan(plan_cycle(ParamSpace().centre(), config), q_up)
    samples = np.concatenate([np.hstack([s.trajectory.q_rad, s.trajectory.qd_rad_s, s.trajectory.qdd_rad_s2])
                              for s in checked.plan.segments])
    here, there = _CTX.Pipe()
    peer = _CTX.Process(target=_transfer_peer, args=(there,), daemon=True)
    peer.start()
    there.close()

    def pickled() -> float:
        t0 = time.monotonic()
        here.send(("pickle", pickle.dumps(samples, protocol=5)))
        return here.recv() - t0

    def shm() -> float:
        t0 = time.monotonic()
        block = shared_memory.SharedMemory(create=True, size=samples.nbytes)
        try:
            np.ndarray(samples.shape, dtype=float, buffer=block.buf)[:] = samples
            here.send(("shm", (block.name, samples.shape)))
            return here.recv() - t0
        finally:
            block.close()
            block.unlink()

    def whole_plan() -> float:
        t0 = time.monotonic()
        here.send(("plan", pickle.dumps(checked, protocol=5)))  # as UR5Arm.execute sends it
        return here.recv() - t0

    try:
        out = {"samples_shape": list(samples.shape), "bytes": int(samples.nbytes)}
        for name, fn in (("pickled_array", pickled), ("shared_memory", shm),
                         ("whole_checked_plan", whole_plan)):
            for _ in range(3):
                fn()
            out[name] = summarise_s([fn() for _ in range(repeat)])
        out["shared_memory_vs_pickled_median"] = (out["shared_memory"]["median_us"]
                                                  / out["pickled_array"]["median_us"])
    finally:
        here.send(None)
        peer.join(5)
        here.close()
    return out


# ---- (c) streaming, quiet and loaded ----------------------------------------------------------------
def _spin(stop) -> None:
    """Keeps one core busy (the loaded run's second process): the first, where the driver process pins
    itself to the last."""
    import os

    cores = sorted(os.sched_getaffinity(0))
    if len(cores) > 1:
        os.sched_setaffinity(0, {cores[0]})
    while not stop.is_set():
        for _ in range(100_000):
            pass


class _Load:
    """A GIL-holding pure-Python loop in a thread of this process and a busy second process."""

    def __init__(self) -> None:
        from robot.ur5 import _CTX

        self._stop_thread = threading.Event()
        self._stop_proc = _CTX.Event()
        self._thread = threading.Thread(target=self._hold_gil, name="bench-gil-load", daemon=True)
        self._proc = _CTX.Process(target=_spin, args=(self._stop_proc,), name="bench-cpu-load", daemon=True)
        self.loops = 0

    def _hold_gil(self) -> None:
        while not self._stop_thread.is_set():
            x = 0
            for i in range(10_000):
                x += i * i
            self.loops += 1

    def __enter__(self) -> _Load:
        self._proc.start()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop_thread.set()
        self._stop_proc.set()
        self._thread.join(5)
        self._proc.join(5)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5)


def _make_arm(host: str, checker: SafetyChecker, in_process: bool):
    from robot.ur5 import UR5Arm, URDriver, URSettings

    return URDriver(URSettings(host), checker) if in_process else UR5Arm(host, checker=checker)


def _intervals(stamps: np.ndarray, period: float) -> dict:
    d = np.diff(stamps)
    if not d.size:
        return {}
    out = summarise_s(d)
    out["mean_vs_period"] = float(d.mean() / period)
    out["late_over_1.5_periods"] = int((d > 1.5 * period).sum())
    return out


def stream_figures(rate_hz: int, in_process: bool = False, loaded: bool = False) -> dict:
    from robot.emulator.testing import EmulatorProcess

    controller, config = _stream_config(rate_hz)
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    q_up, _ = reset_configurations(config)
    # The emulator stands in for the UR controller, which has a real-time CPU of its own: it is given
    # real-time scheduling (below the driver's), so that the load falls on the driver, not on it.
    with EmulatorProcess(controller=controller, q0_rad=tuple(q_up.tolist()), realtime=True) as emu:
        arm = _make_arm(emu.host, checker, in_process)
        try:
            q = arm.joint_positions_rad()
            checked = checker.check_plan(plan_cycle(ParamSpace().centre(), config, start_q_rad=q), q)
            load = _Load() if loaded else None
            t0 = time.monotonic()
            if load is not None:
                with load:
                    result = arm.execute(checked)
            else:
                result = arm.execute(checked)
            wall_s = time.monotonic() - t0
            sent = np.asarray(arm.last_stream_send_times_s)
            rec = emu.received()
            received = np.asarray([row[0] for row in rec["servo"]])
        finally:
            arm.close()
    period = 1.0 / rate_hz
    out = {"driver": "in-process" if in_process else "own process", "loaded": loaded,
           "realtime": getattr(arm, "realtime", "") or "the calling process's scheduling",
           "ok": result.ok, "failure": str(result.failure), "message": result.message,
           "cycle_wall_s": round(wall_s, 3), "planned_s": round(checked.plan.duration_s, 3),
           "servo_sent": int(sent.size), "servo_received": int(received.size), "period_us": period * 1e6,
           "watchdog_expiries": sum(e["event"] == "watchdog_expired" for e in rec["events"]),
           "received_interval": _intervals(received, period), "sent_interval": _intervals(sent, period)}
    if load is not None:
        out["gil_loop_iterations"] = load.loops
    return out


# ---- (d) stop latency -------------------------------------------------------------------------------
def _shake_from(config: MotionConfig, checker: SafetyChecker, q: np.ndarray):
    """Back to q_up if the arm is elsewhere (a moveJ), then the vertical shake streamed."""
    plan = plan_cycle(ParamSpace().centre(), config, start_q_rad=q)
    lead = [s for s in plan.segments if s.name == "reset_to_up"]
    shake = next(s for s in plan.segments if s.kind is SegmentKind.STREAM)
    if not lead:  # the shake continues from reset_up's end; alone it needs that rest sample back
        tr, zero = shake.trajectory, np.zeros((1, 6))
        shake = replace(shake, trajectory=replace(tr, q_rad=np.vstack([q, tr.q_rad]),
                                                  qd_rad_s=np.vstack([zero, tr.qd_rad_s]),
                                                  qdd_rad_s2=np.vstack([zero, tr.qdd_rad_s2])))
    return checker.check_plan(CyclePlan((*lead, shake), plan.dt_s), q), (lead[0].trajectory.duration_s
                                                                         if lead else 0.0)


def stop_latency_figures(rate_hz: int, requests: int, in_process: bool, seed: int = 0) -> dict:
    from robot.emulator.testing import EmulatorProcess

    controller, config = _stream_config(rate_hz)
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    q_up, _ = reset_configurations(config)
    rng = random.Random(seed)
    latencies, after, missed = [], [], 0
    # The emulator stands in for the UR controller, which has a real-time CPU of its own: it is given
    # real-time scheduling (below the driver's), so that the load falls on the driver, not on it.
    with EmulatorProcess(controller=controller, q0_rad=tuple(q_up.tolist()), realtime=True) as emu:
        arm = _make_arm(emu.host, checker, in_process)
        try:
            attempts = 0
            while len(latencies) < requests and attempts < 2 * requests:
                attempts += 1
                checked, lead_s = _shake_from(config, checker, arm.joint_positions_rad())
                stream_s = checked.plan.segments[-1].trajectory.duration_s
                # The stop is timed from the start of the execute call; a moveJ back that takes longer
                # or shorter than planned can put it outside the stream: counted as missed, not timed.
                delay_s = lead_s + rng.uniform(0.0, stream_s)
                box: dict = {}

                def stop_later(delay_s=delay_s, box=box) -> None:
                    time.sleep(delay_s)
                    box["t"] = time.monotonic()
                    arm.request_stop()

                timer = threading.Thread(target=stop_later, daemon=True)
                timer.start()
                result = arm.execute(checked)
                timer.join()
                if result.failure not in (None, FailureCode.STOPPED):
                    raise RuntimeError(f"stop-latency run failed: {result.message}")
                sends = arm.last_stream_send_times_s
                if result.ok or not sends or sends[0] > box["t"]:
                    missed += 1  # (after a stream that ended first, the next cycle takes the stop)
                    continue
                latencies.append(max(0.0, sends[-1] - box["t"]))
                after.append(sum(t > box["t"] for t in sends))
        finally:
            arm.close()
    period = 1.0 / rate_hz
    lat = np.asarray(latencies)
    out = {"driver": "in-process" if in_process else "own process", "requests": len(latencies),
           "missed_stream": missed, "period_us": period * 1e6}
    if lat.size:
        out["latency"] = summarise_s(lat)
        out["p99_vs_period"] = float(np.percentile(lat, 99) / period)
        out["max_servoj_after_request"] = int(max(after))
    return out


def run(args: argparse.Namespace) -> dict:
    repeat = max(int(getattr(args, "repeat", 200)), 200)
    figures = {"plan_check_target_ms": PLAN_TARGET_MS,
               "plan": [plan_figures(model, repeat) for model in ("ur5", "ur5e")],
               "plan_transfer": transfer_figures(repeat)}
    if not getattr(args, "no_stream", False):
        rate = int(getattr(args, "rate", 500))
        runs = [stream_figures(rate, in_process, loaded) for loaded in (False, True)
                for in_process in (True, False)]
        figures["stream"] = runs
        loaded = {r["driver"]: r for r in runs if r["loaded"]}
        own, inproc = loaded["own process"], loaded["in-process"]
        if own["sent_interval"] and inproc["sent_interval"]:
            figures["loaded_sent_p99_in_process_vs_own_process"] = (inproc["sent_interval"]["p99_us"]
                                                                    / own["sent_interval"]["p99_us"])
            figures["loaded_sent_max_in_process_vs_own_process"] = (inproc["sent_interval"]["max_us"]
                                                                    / own["sent_interval"]["max_us"])
        n = int(getattr(args, "stop_requests", 100))
        if n > 0:
            figures["stop_latency"] = [stop_latency_figures(rate, n, in_process)
                                       for in_process in (False, True)]
    return figures
