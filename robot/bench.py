"""``flinglab bench robot [--json]``: what the UR5 motion path costs on this machine.

(a) Planning: ``plan_cycle`` (Ruckig segments sampled at the control rate) + ``SafetyChecker.check_plan``
    of one whole fling cycle, per robot model (target: < 5 ms median), timed over ``--repeat`` calls.
(b) Streaming: one whole cycle through ``UR5Arm`` and the real ur_rtde client against the loopback
    emulator at ``--rate`` Hz (500 = e-Series).  The interval between consecutive servoJ commands, as
    the emulator received them and as the client's initPeriod/waitPeriod loop sent them, against the
    control period (the baseline: what a perfect loop would give).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from core.params import ParamSpace
from core.timing import summarise_s, time_calls
from robot.config import MotionConfig, SafetyLimits
from robot.primitives import plan_cycle, reset_configurations
from robot.safety import SafetyChecker

PLAN_TARGET_MS = 5.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeat", type=int, default=200, help="timed plan+check calls per model (>= 200)")
    parser.add_argument("--rate", type=int, choices=(125, 500), default=500, help="streaming rate in Hz")
    parser.add_argument("--no-stream", action="store_true", help="skip the emulator streaming run")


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


def stream_figures(rate_hz: int) -> dict:
    from robot.emulator.testing import EmulatorProcess
    from robot.ur5 import UR5Arm

    controller, model = ("e-series", "ur5e") if rate_hz == 500 else ("cb3", "ur5")
    # The default fling and shakes; quicker resets so the run is mostly streaming.
    config = MotionConfig(robot_model=model, move_speed_rad_s=3.0, move_accel_rad_s2=10.0,
                          move_jerk_rad_s3=200.0)
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    q_up, _ = reset_configurations(config)
    with EmulatorProcess(controller=controller, q0_rad=tuple(q_up.tolist())) as emu:
        arm = UR5Arm(emu.host, checker=checker)
        try:
            q = arm.joint_positions_rad()
            checked = checker.check_plan(plan_cycle(ParamSpace().centre(), config, start_q_rad=q), q)
            t0 = time.monotonic()
            result = arm.execute(checked)
            wall_s = time.monotonic() - t0
            sent = np.asarray(arm.last_stream_send_times_s)
            received = np.asarray([row[0] for row in emu.received()["servo"]])
        finally:
            arm.close()
    period = 1.0 / rate_hz
    out = {"rate_hz": rate_hz, "controller": controller, "ok": result.ok, "failure": str(result.failure),
           "cycle_wall_s": round(wall_s, 3), "planned_s": round(checked.plan.duration_s, 3),
           "servo_sent": int(sent.size), "servo_received": int(received.size), "period_us": period * 1e6}
    for name, stamps in (("received_interval", received), ("sent_interval", sent)):
        d = np.diff(stamps)
        if d.size:
            out[name] = summarise_s(d)
            out[name]["mean_vs_period"] = float(d.mean() / period)
            out[name]["late_over_1.5_periods"] = int((d > 1.5 * period).sum())
    return out


def run(args: argparse.Namespace) -> dict:
    repeat = max(int(getattr(args, "repeat", 200)), 200)
    figures = {"plan_check_target_ms": PLAN_TARGET_MS,
               "plan": [plan_figures(model, repeat) for model in ("ur5", "ur5e")]}
    if not getattr(args, "no_stream", False):
        figures["stream"] = stream_figures(int(getattr(args, "rate", 500)))
    return figures
