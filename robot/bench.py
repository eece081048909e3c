"""``flinglab bench robot [--json]``: what the UR5 motion path costs on this machine.

(a) Planning: ``plan_cycle`` (Ruckig segments sampled at the control rate) + ``SafetyChecker.check_plan``
    of one whole fling cycle, per robot model (target: < 5 ms median), timed over ``--repeat`` calls:
    plan and check apart, their sum in wall and in CPU time, and the first call of a fresh checker.
(b) Plan transfer to the driver process: the joint samples of one whole e-Series cycle as one pickled
    array over a pipe vs. through shared memory (created, filled, attached and copied out), and the
    whole ``CheckedPlan`` pickled as ``UR5Arm`` sends it; medians over ``--repeat`` crossings.
(c) Streaming: one whole cycle against the loopback emulator at ``--rate`` Hz (500 = e-Series), with
    the driver in its own process (``UR5Arm``, the product) and in this process (``URDriver``, as
    before the driver had its own process), each quiet and loaded.  Loaded: this process runs a
    GIL-holding pure-Python loop in a thread and another process keeps a core busy, for the whole
    cycle.  The interval between consecutive servoJ commands, as the emulator received them and as the
    driver sent them, against the control period (the baseline: what a perfect loop would give), and
    the watchdog expiries, beside the silences the emulator forgave because it had stalled itself
    (``watchdog_pardoned``: not expiries, but shown so that nothing is forgiven unseen).
(c') The machine's floor: a thread at the top real-time priority on the driver's core, sleeping one
    period at a time for as long as a cycle, and the host's steal time meanwhile.  On a virtual machine
    the host deschedules the virtual CPUs now and then; no thread inside can be on time then, so the
    stream's max interval is judged against this thread's max lateness.
(d) Stop latency: ``--stop-requests`` stops per driver, each inside a streamed shake: the trigger waits
    until the emulator has received a seeded uniformly random number of the shake's samples, so the
    moveJ before the stream (whatever it takes) cannot swallow it.  The latency is from
    ``request_stop()`` to the last servoJ sent (0 if none went out after it); also how many servoJ
    went out after the request (the target: at most one), and the time from the request to the
    emulator running the servoStop (an outside view of the same stop; the emulator runs commands at its
    own ticks, one period apart).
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
from core.timing import summarise_s
from robot.arm import CyclePlan, SegmentKind
from robot.config import MotionConfig, SafetyLimits
from robot.primitives import plan_cycle, reset_configurations
from robot.safety import SafetyChecker

PLAN_TARGET_MS = 5.0
PARTS = ("plan", "transfer", "stream", "stop")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeat", type=int, default=200, help="timed plan+check calls per model (>= 200)")
    parser.add_argument("--rate", type=int, choices=(125, 500), default=500, help="streaming rate in Hz")
    parser.add_argument("--no-stream", action="store_true", help="skip the emulator runs (c) and (d)")
    parser.add_argument("--stop-requests", type=int, default=100,
                        help="stops at random points of a stream, per driver (0 skips)")
    parser.add_argument("--only", choices=PARTS, default=None,
                        help="run one part: plan+check (a), plan transfer (b), streaming (c), stop "
                             "latency (d) (default: all of them)")


def plan_figures(model: str, repeat: int) -> dict:
    """Plan + check of one whole cycle from q_up, ``repeat`` times, with the two parts timed apart: wall
    time (what a session waits) and this thread's CPU time (what the code costs, whatever else the
    machine runs).  The first call is reported apart: a fresh checker checks every segment; later plans
    share the reset and shakes it has passed (``robot.safety``), as every trial of a session does."""
    config = MotionConfig(robot_model=model)
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    params = ParamSpace().centre()
    q_up, _ = reset_configurations(config)
    t0 = time.perf_counter()
    plan = checker.check_plan(plan_cycle(params, config), q_up).plan
    first_s = time.perf_counter() - t0
    parts: dict[str, list[float]] = {k: [] for k in ("plan", "check", "plan_and_check", "plan_and_check_cpu")}
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.thread_time()
        fresh = plan_cycle(params, config)
        w1 = time.perf_counter()
        checker.check_plan(fresh, q_up)
        w2, c2 = time.perf_counter(), time.thread_time()
        parts["plan"].append(w1 - w0)
        parts["check"].append(w2 - w1)
        parts["plan_and_check"].append(w2 - w0)
        parts["plan_and_check_cpu"].append(c2 - c0)
    figures = {k: summarise_s(v) for k, v in parts.items()}
    return {"model": model, "control_period_s": config.control_period_s,
            "samples": int(sum(s.trajectory.n_samples for s in plan.segments)),
            "cycle_duration_s": round(plan.duration_s, 3), "first_plan_and_check_us": first_s * 1e6,
            **figures, "median_vs_target": figures["plan_and_check"]["median_us"] / (PLAN_TARGET_MS * 1e3)}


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
           # the emulator itself could not run and the client was silent too: not counted as an expiry
           "watchdog_pardoned": sum(e["event"] == "watchdog_pardoned" for e in rec["events"]),
           "received_interval": _intervals(received, period), "sent_interval": _intervals(sent, period)}
    if load is not None:
        out["gil_loop_iterations"] = load.loops
    return out


# ---- (c') the machine's floor ----------------------------------------------------------------------
def _steal_ms(cpu: int) -> float | None:
    """The host's steal time of ``cpu`` so far (/proc/stat, in USER_HZ ticks of 10 ms); None if unknown."""
    try:
        with open("/proc/stat") as f:
            for line in f:
                if line.startswith(f"cpu{cpu} "):
                    return int(line.split()[8]) * 10.0
    except (OSError, IndexError, ValueError):
        pass
    return None


def _floor_probe(conn, duration_s: float, period_s: float) -> None:
    import os

    from robot.ur5 import ask_for_realtime

    ask_for_realtime()  # pinned to the driver's core, as the driver pins itself
    try:  # above the driver's threads
        top = os.sched_get_priority_max(os.SCHED_FIFO)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(top))
        scheduling = f"SCHED_FIFO priority {top}"
    except (OSError, AttributeError) as e:
        scheduling = f"normal scheduling (SCHED_FIFO refused: {e})"
    cpu = max(os.sched_getaffinity(0))
    steal0, late = _steal_ms(cpu), []
    end = time.monotonic() + duration_s
    while (t0 := time.monotonic()) < end:
        time.sleep(period_s)
        late.append(time.monotonic() - t0 - period_s)
    steal1 = _steal_ms(cpu)
    conn.send({"core": cpu, "scheduling": scheduling, "wakeup_lateness": summarise_s(late),
               "late_over_half_period": int((np.asarray(late) > 0.5 * period_s).sum()),
               "host_steal_ms": None if steal0 is None or steal1 is None else steal1 - steal0})


def floor_figures(rate_hz: int, duration_s: float) -> dict:
    """What the machine lets a real-time thread on the driver's core do (see (c') above)."""
    from robot.ur5 import _CTX

    here, there = _CTX.Pipe()
    probe = _CTX.Process(target=_floor_probe, args=(there, duration_s, 1.0 / rate_hz), daemon=True)
    probe.start()
    there.close()
    try:
        return {"duration_s": duration_s, "period_us": 1e6 / rate_hz, **here.recv()}
    finally:
        probe.join(5)
        here.close()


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
    return checker.check_plan(CyclePlan((*lead, shake), plan.dt_s), q)


def _settled_joints(arm, timeout_s: float = 5.0) -> np.ndarray:
    """The joints once the arm has come to rest (a stopped stream decelerates for a while)."""
    q = arm.joint_positions_rad()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        time.sleep(0.02)
        q_next = arm.joint_positions_rad()
        if np.abs(q_next - q).max() < 1e-6:
            return q_next
        q = q_next
    raise RuntimeError(f"the arm did not come to rest within {timeout_s} s after a stop")


def _stop_at_servo_count(emu, n: int, arm, box: dict) -> None:
    """Request the stop once the emulator has received ``n`` servoJ of this stream (its record was
    cleared before the cycle): a point inside the stream, whatever the moveJ before it took."""
    deadline = time.monotonic() + 60.0
    while emu.counts()["servo"] < n:
        if time.monotonic() > deadline or box.get("done"):
            return
        time.sleep(0.0005)
    box["t"] = time.monotonic()  # the same clock as the driver's send stamps (CLOCK_MONOTONIC)
    arm.request_stop()


def stop_latency_figures(rate_hz: int, requests: int, in_process: bool, seed: int = 0) -> dict:
    """``requests`` stops, the k-th when the emulator has received a seeded uniform number of the
    stream's samples (1 .. all but the last); the latency is from ``request_stop()`` to the last servoJ
    the driver sent (0 if none went out after it).  A stop that came after the stream had ended (the
    trigger polls the emulator) is counted, not timed."""
    from robot.emulator.testing import EmulatorProcess

    controller, config = _stream_config(rate_hz)
    config = replace(config, shake_repeats=1)  # a shorter stream: the same loop, more stops per minute
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    q_up, _ = reset_configurations(config)
    rng = random.Random(seed)
    latencies, after, offsets, to_servo_stop, lost, missed = [], [], [], [], [], 0
    t0 = time.monotonic()
    with EmulatorProcess(controller=controller, q0_rad=tuple(q_up.tolist())) as emu:
        arm = _make_arm(emu.host, checker, in_process)
        try:
            while len(latencies) + missed < requests:
                checked = _shake_from(config, checker, _settled_joints(arm))
                n_stream = checked.plan.segments[-1].trajectory.n_samples
                k = rng.randrange(1, n_stream)
                emu.clear()
                box: dict = {}
                trigger = threading.Thread(target=_stop_at_servo_count, args=(emu, k, arm, box), daemon=True)
                trigger.start()
                result = arm.execute(checked)
                box["done"] = True
                trigger.join()
                if result.failure is FailureCode.CONNECTION_LOST:  # reported, not hidden: reconnect, go on
                    lost.append(result.message)
                    arm.reconnect()
                    continue
                if result.failure not in (None, FailureCode.STOPPED):
                    raise RuntimeError(f"stop-latency run failed: {result.message}")
                if result.ok or "t" not in box:
                    missed += 1
                    if "t" in box:
                        arm.execute(checked)  # takes the pending stop (returns STOPPED, sends nothing)
                    continue
                sends = np.asarray(arm.last_stream_send_times_s)
                latencies.append(max(0.0, sends[-1] - box["t"]))
                stop_t = [c["t"] for c in emu.received()["commands"] if c["name"] == "servo_stop"]
                to_servo_stop.append(stop_t[0] - box["t"])
                after.append(int((sends > box["t"]).sum()))
                offsets.append(k / n_stream)
        finally:
            arm.close()
    period = 1.0 / rate_hz
    lat = np.asarray(latencies)
    out = {"driver": "in-process" if in_process else "own process", "requests": requests,
           "timed": len(latencies), "stream_ended_first": missed, "period_us": period * 1e6,
           "connection_lost": lost, "wall_s": round(time.monotonic() - t0, 1)}
    if lat.size:
        out["latency"] = summarise_s(lat)
        out["p99_vs_period"] = float(np.percentile(lat, 99) / period)
        out["servoj_after_request"] = {str(n): after.count(n) for n in sorted(set(after))}
        out["request_to_servo_stop_run"] = summarise_s(to_servo_stop)
        out["stop_point_in_stream"] = {"min": round(min(offsets), 3), "max": round(max(offsets), 3)}
    return out


def run(args: argparse.Namespace) -> dict:
    only = getattr(args, "only", None)
    skipped = {"stream", "stop"} if getattr(args, "no_stream", False) else set()
    parts = {only} if only else set(PARTS) - skipped
    repeat = max(int(getattr(args, "repeat", 200)), 200)
    rate = int(getattr(args, "rate", 500))
    figures: dict = {}
    if "plan" in parts:
        figures["plan_check_target_ms"] = PLAN_TARGET_MS
        figures["plan"] = [plan_figures(model, repeat) for model in ("ur5", "ur5e")]
    if "transfer" in parts:
        figures["plan_transfer"] = transfer_figures(repeat)
    if "stream" in parts:
        runs = [stream_figures(rate, in_process, loaded) for loaded in (False, True)
                for in_process in (True, False)]
        figures["stream"] = runs
        figures["machine_floor"] = floor_figures(rate, max(r["cycle_wall_s"] for r in runs))
        loaded = {r["driver"]: r for r in runs if r["loaded"]}
        own, inproc = loaded["own process"], loaded["in-process"]
        if own["sent_interval"] and inproc["sent_interval"]:
            figures["loaded_sent_p99_in_process_vs_own_process"] = (inproc["sent_interval"]["p99_us"]
                                                                    / own["sent_interval"]["p99_us"])
            figures["loaded_sent_max_in_process_vs_own_process"] = (inproc["sent_interval"]["max_us"]
                                                                    / own["sent_interval"]["max_us"])
    n = int(getattr(args, "stop_requests", 100))
    if "stop" in parts and n > 0:
        figures["stop_latency"] = [stop_latency_figures(rate, n, in_process) for in_process in (False, True)]
    return figures
