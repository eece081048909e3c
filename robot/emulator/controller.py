"""The emulated UR controller: joints, safety state, registers, and the ur_rtde control script.

The real controller runs ur_rtde's uploaded ``rtde_control`` script, which talks to the client only
through RTDE registers.  This model does not interpret URScript; it follows that script's register
handshake (ur_rtde 1.6.5, ``lower range`` registers at offset 0 or ``upper range`` at 24):

- ``input_int_register_0`` carries the command id the client wants run (0 = none / cleared);
  the arguments sit in ``input_double_register_0..`` and ``input_int_register_1..``.
- ``output_int_register_0`` is the script's state: 1 = ready for a command, 2 = done with it.
  A regular command (moveJ, servoStop, setWatchdog, ...) runs once (a synchronous moveJ keeps the
  script busy until the arm arrives), then 2 is written; the client clears the command (id 0) and the
  script writes 1 again.  Realtime commands (servoJ = 11, speedJ, servoL, ...) are applied every cycle
  while their id stays in the register and leave the state at 1, so the client streams the next one
  without waiting.
- ``setWatchdog`` (35) arms ``rtde_set_watchdog("input_int_register_0", f, "stop")``: the program stops
  when no package updating the command register arrives for 1/f seconds.
- ``output_int_register_2`` reports an asynchronous move: bit 15 set while it runs.
- The client decides that the script runs from ``robot_status_bits`` bit 1 and ``runtime_state``
  (2 = playing, 1 = stopped).

Everything it receives is recorded with ``time.monotonic()`` stamps (one clock for every process on
the machine), so tests can compare what arrived with the plan they streamed.
"""

from __future__ import annotations

import math
import re
import time
from collections import deque
from dataclasses import dataclass

CMD_MOVEJ = 1
CMD_SPEEDJ = 9
CMD_SERVOJ = 11
CMD_SPEED_STOP = 15
CMD_SERVO_STOP = 16
CMD_PROTECTIVE_STOP = 31
CMD_STOPJ = 34
CMD_SET_WATCHDOG = 35
CMD_STOP_SCRIPT = 255
COMMAND_NAMES = {CMD_MOVEJ: "movej", CMD_SPEEDJ: "speedj", CMD_SERVOJ: "servoj", CMD_SPEED_STOP: "speed_stop",
                 CMD_SERVO_STOP: "servo_stop", CMD_PROTECTIVE_STOP: "protective_stop", CMD_STOPJ: "stopj",
                 CMD_SET_WATCHDOG: "set_watchdog", CMD_STOP_SCRIPT: "stop_script"}
# The script's "realtime" commands: processed every cycle while the id stays in the register, then
# the state goes straight back to ready (servoJ, servoL, speedJ/L, force mode, queries, ...).
REALTIME_COMMANDS = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})

STATE_READY = 1
STATE_DONE = 2

# robot_mode, safety_mode, runtime_state values (UR's RTDE guide).
ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING = 3, 5, 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2
# safety_status_bits
BIT_NORMAL, BIT_PROTECTIVE, BIT_ROBOT_ESTOP, BIT_ESTOP = 0, 2, 6, 7
# robot_status_bits
BIT_POWER_ON, BIT_PROGRAM_RUNNING = 0, 1

ROBOT_MODE_NAMES = {ROBOT_MODE_POWER_OFF: "POWER_OFF", ROBOT_MODE_IDLE: "IDLE", ROBOT_MODE_RUNNING: "RUNNING"}
SAFETY_MODE_NAMES = {SAFETY_NORMAL: "NORMAL", SAFETY_PROTECTIVE_STOP: "PROTECTIVE_STOP",
                     SAFETY_ROBOT_EMERGENCY_STOP: "ROBOT_EMERGENCY_STOP"}

FAULT_KINDS = ("protective_stop", "emergency_stop", "release_emergency_stop", "drop_connection",
               "speed_scaling", "late_cycles", "stop_program")


@dataclass(frozen=True)
class ControllerModel:
    """What the emulator reports to the client: ur_rtde picks 125 Hz for major version 3, 500 Hz above."""

    name: str
    version: tuple[int, int, int, int]
    period_s: float
    polyscope: str

    @staticmethod
    def named(name: str) -> ControllerModel:
        if name == "cb3":
            return ControllerModel("cb3", (3, 15, 7, 106331), 0.008, "URSoftware 3.15.7.106331 (Jan 10 2022)")
        if name == "e-series":
            return ControllerModel("e-series", (5, 11, 1, 108318), 0.002,
                                   "URSoftware 5.11.1.108318 (Mar 22 2022)")
        raise ValueError(f"controller must be 'cb3' or 'e-series', got {name!r}")


@dataclass
class _Move:
    """A synchronous joint move: trapezoidal speed profile on the largest joint distance."""

    start: list[float]
    goal: list[float]
    duration_s: float
    accel_time_s: float
    elapsed_s: float = 0.0

    @staticmethod
    def plan(start: list[float], goal: list[float], speed: float, accel: float) -> _Move:
        d = max(abs(g - s) for s, g in zip(start, goal, strict=True))
        speed, accel = max(speed, 1e-6), max(accel, 1e-6)
        if d < 1e-12:
            return _Move(start, goal, 0.0, 0.0)
        if d < speed * speed / accel:  # triangular profile: never reaches ``speed``
            ta = math.sqrt(d / accel)
            return _Move(start, goal, 2 * ta, ta)
        ta = speed / accel
        return _Move(start, goal, d / speed + ta, ta)

    def fraction(self) -> float:
        t, T, ta = min(self.elapsed_s, self.duration_s), self.duration_s, self.accel_time_s
        if T <= 0:
            return 1.0
        vmax_area = T - ta  # normalised: distance 1 = vmax * (T - ta)
        if t < ta:
            return 0.5 * t * t / ta / vmax_area
        if t > T - ta:
            r = T - t
            return 1.0 - 0.5 * r * r / ta / vmax_area
        return (t - 0.5 * ta) / vmax_area

    def position(self) -> list[float]:
        f = self.fraction()
        return [s + f * (g - s) for s, g in zip(self.start, self.goal, strict=True)]

    @property
    def done(self) -> bool:
        return self.elapsed_s >= self.duration_s


class Record:
    """What the emulator received, as plain data (it crosses a process boundary).  Each part keeps its
    newest ``limit`` entries, so a long ``flinglab emulate-ur`` rehearsal does not grow without bound."""

    PARTS = ("commands", "servo", "inputs", "scripts", "dashboard", "events")

    def __init__(self, limit: int = 200_000) -> None:
        self.limit = limit
        self.commands: deque[dict] = deque(maxlen=limit)  # regular commands the script ran
        self.servo: deque[list[float]] = deque(maxlen=limit)  # [t, q0..q5, v, a, time, lookahead, gain]
        self.inputs: deque[tuple[float, int, int]] = deque(maxlen=limit)  # (t, recipe id, command id)
        self.scripts: deque[dict] = deque(maxlen=limit)
        self.dashboard: deque[dict] = deque(maxlen=limit)
        self.events: deque[dict] = deque(maxlen=limit)  # faults, watchdog expiry, program start/stop

    def to_dict(self) -> dict:
        return {name: list(getattr(self, name)) for name in self.PARTS}

    def counts(self) -> dict:
        return {name: len(getattr(self, name)) for name in self.PARTS}


class Controller:
    """Robot + safety system + the control script's register behaviour, stepped once per period."""

    def __init__(self, model: ControllerModel, *, q0_rad=(0.0, -1.57, 1.57, -1.57, -1.57, 0.0),
                 unlock_delay_s: float = 5.0, record_limit: int = 200_000) -> None:
        self.model = model
        self.unlock_delay_s = unlock_delay_s
        self.t0 = time.monotonic()
        self.q = [float(v) for v in q0_rad]
        self.qd = [0.0] * 6
        self.target_q = list(self.q)
        self.target_qd = [0.0] * 6
        self.in_int = [0] * 48
        self.in_double = [0.0] * 48
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.robot_mode = ROBOT_MODE_RUNNING
        self.safety_mode = SAFETY_NORMAL
        self.protective_since: float | None = None
        self.speed_scaling = 1.0
        self.program_running = False
        self.reg_offset = 0
        self.executing = False
        self.move: _Move | None = None
        self.move_async = False
        self.async_ops = 0
        self.servo_target: list[float] | None = None
        self.watchdog_min_hz: float | None = None
        self.watchdog_last = 0.0
        self.late_cycles = 0
        self.late_delay_s = 0.0
        self.record = Record(record_limit)

    # ---- state the RTDE outputs report -------------------------------------------------------------
    def now(self) -> float:
        return time.monotonic()

    @property
    def powered(self) -> bool:
        return self.robot_mode in (ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING)

    def robot_status_bits(self) -> int:
        return (int(self.powered) << BIT_POWER_ON) | (int(self.program_running) << BIT_PROGRAM_RUNNING)

    def safety_status_bits(self) -> int:
        if self.safety_mode == SAFETY_PROTECTIVE_STOP:
            return 1 << BIT_PROTECTIVE
        if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
            return (1 << BIT_ROBOT_ESTOP) | (1 << BIT_ESTOP)
        return 1 << BIT_NORMAL

    def runtime_state(self) -> int:
        return RUNTIME_PLAYING if self.program_running else RUNTIME_STOPPED

    def output(self, name: str):
        """Value of an RTDE output field (registers with their index; anything else reads as zero)."""
        getter = _OUTPUTS.get(name)
        if getter is not None:
            return getter(self)
        kind, _, index = name.rpartition("_register_")
        if kind in ("output_int", "input_int"):
            return (self.out_int if kind == "output_int" else self.in_int)[int(index)]
        if kind in ("output_double", "input_double"):
            return (self.out_double if kind == "output_double" else self.in_double)[int(index)]
        return None

    # ---- what arrives from the client ---------------------------------------------------------------
    def apply_inputs(self, recipe_id: int, values: dict[str, object]) -> None:
        t = self.now()
        for name, value in values.items():
            kind, _, index = name.rpartition("_register_")
            if kind == "input_int":
                self.in_int[int(index)] = int(value)
            elif kind == "input_double":
                self.in_double[int(index)] = float(value)
        cmd_reg = f"input_int_register_{self.reg_offset}"
        if cmd_reg in values:
            self.watchdog_last = t
            cmd = int(values[cmd_reg])
            self.record.inputs.append((t, recipe_id, cmd))
            if cmd == CMD_SERVOJ:
                self.record.servo.append([t, *self.in_double[self.reg_offset:self.reg_offset + 11]])

    def load_program(self, text: str) -> None:
        """A script arrived on port 30003; a ``def ...():`` program replaces any running one."""
        t = self.now()
        first = text.lstrip().splitlines()[0] if text.strip() else ""
        self.record.scripts.append({"t": t, "chars": len(text), "first_line": first, "text": text})
        if not first.startswith("def "):
            return  # a one-line script command: recorded, not run
        m = re.search(r"reg_offset_int\s*=\s*(\d+)", text)
        self.reg_offset = int(m.group(1)) if m else 0
        if self.safety_mode != SAFETY_NORMAL or not self.powered:
            self.record.events.append({"t": t, "event": "program_refused", "safety_mode": self.safety_mode})
            return
        self._stop_motion()
        self.program_running = True
        self.executing = False
        self.watchdog_min_hz = None
        self.out_int[self.reg_offset] = STATE_READY
        self.record.events.append({"t": t, "event": "program_started"})

    def stop_program(self, reason: str) -> None:
        if self.program_running:
            self.record.events.append({"t": self.now(), "event": "program_stopped", "reason": reason})
        self.program_running = False
        self.executing = False
        self.watchdog_min_hz = None
        self._stop_motion()

    def _stop_motion(self) -> None:
        if self.move is not None and self.move_async:
            self.out_int[self.reg_offset + 2] = self.async_ops << 24  # the async move ended
        self.move = None
        self.servo_target = None
        self.target_q = list(self.q)

    def pardon(self, stalled_s: float) -> None:
        """The emulator could not run for ``stalled_s``: its watchdog does not count that time against
        the client (a controller's cycle never stalls, so a client is judged by what it sent).  Where
        that changes the verdict (the client too was silent for longer than the watchdog allows), the
        record says so (``watchdog_pardoned``), so that a bench or test can count what was forgiven."""
        t = self.now()
        silent_s = t - self.watchdog_last
        self.watchdog_last = min(t, self.watchdog_last + stalled_s)
        if (self.program_running and self.watchdog_min_hz is not None
                and silent_s > 1.0 / self.watchdog_min_hz):
            self.record.events.append({"t": t, "event": "watchdog_pardoned", "stalled_s": stalled_s,
                                       "client_silent_s": silent_s, "min_hz": self.watchdog_min_hz})

    # ---- one controller period ---------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        t = self.now()
        if self.program_running:
            self._script_step(t)
        if (self.program_running and self.watchdog_min_hz is not None
                and t - self.watchdog_last > 1.0 / self.watchdog_min_hz):
            self.record.events.append({"t": t, "event": "watchdog_expired", "min_hz": self.watchdog_min_hz})
            self.stop_program("watchdog")
        self._integrate(dt_s)

    def _script_step(self, t: float) -> None:
        off = self.reg_offset
        if self.move is not None and not self.move_async:
            if not self.move.done:
                return  # a synchronous movej blocks the script's loop until the arm arrives
            self.move = None
            self.out_int[off] = STATE_DONE
            return
        cmd = self.in_int[off]
        if cmd in REALTIME_COMMANDS:
            self._run_command(cmd, t)
            self.out_int[off] = STATE_READY
        elif cmd == 0:
            self.executing = False
            self.out_int[off] = STATE_READY
        else:
            if not self.executing:
                self._run_command(cmd, t)
                if self.program_running and (self.move is None or self.move_async):
                    self.out_int[off] = STATE_DONE
            self.executing = True

    def _run_command(self, cmd: int, t: float) -> None:
        off = self.reg_offset
        d = self.in_double[off:off + 11]
        if cmd == CMD_SERVOJ:
            self.move = None
            self.servo_target = list(d[:6])
            return
        if cmd in REALTIME_COMMANDS:
            return  # speedJ, servoL, queries, ...: accepted, not emulated
        entry = {"t": t, "cmd": cmd, "name": COMMAND_NAMES.get(cmd, f"cmd_{cmd}")}
        self.record.commands.append(entry)
        if cmd == CMD_MOVEJ:
            entry.update(q=list(d[:6]), speed=d[6], accel=d[7], asynchronous=bool(self.in_int[off + 1]))
            self.servo_target = None
            self.move = _Move.plan(list(self.q), list(d[:6]), d[6], d[7])
            self.move_async = entry["asynchronous"]
            if self.move_async:
                self.async_ops = (self.async_ops + 1) % 128
                self.out_int[off + 2] = (self.async_ops << 24) | 32768
        elif cmd in (CMD_SERVO_STOP, CMD_SPEED_STOP, CMD_STOPJ):
            entry.update(decel=d[0])
            self._stop_motion()
        elif cmd == CMD_SET_WATCHDOG:
            entry.update(min_hz=d[0])
            self.watchdog_min_hz = d[0] if d[0] > 0 else None
            self.watchdog_last = t
        elif cmd == CMD_PROTECTIVE_STOP:
            self.protective_stop("triggered by client")
        elif cmd == CMD_STOP_SCRIPT:
            self.stop_program("stop_script")

    def _integrate(self, dt_s: float) -> None:
        previous = self.q
        if self.safety_mode != SAFETY_NORMAL or not self.powered:
            self.qd = [0.0] * 6
            self.target_qd = [0.0] * 6
            return
        if self.move is not None:
            self.move.elapsed_s += dt_s * self.speed_scaling
            self.target_q = self.move.position()
            self.q = list(self.target_q)
            if self.move.done and self.move_async:
                self.move = None
                self.out_int[self.reg_offset + 2] = self.async_ops << 24
        elif self.servo_target is not None:
            # servoj tracks the newest target; the arm lags one period behind it.
            self.q = list(self.target_q)
            self.target_q = list(self.servo_target)
        self.qd = [(a - b) / dt_s for a, b in zip(self.q, previous, strict=True)]

    # ---- faults and the operator's dashboard --------------------------------------------------------
    def protective_stop(self, reason: str) -> None:
        self.safety_mode = SAFETY_PROTECTIVE_STOP
        self.protective_since = self.now()
        self.stop_program(f"protective stop: {reason}")

    def emergency_stop(self) -> None:
        self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
        self.stop_program("emergency stop")

    def release_emergency_stop(self) -> None:
        if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
            self.safety_mode = SAFETY_NORMAL
            self.robot_mode = ROBOT_MODE_POWER_OFF

    def inject(self, kind: str, **kw) -> None:
        """Apply a fault (``drop_connection`` is the server's job; it only gets recorded here)."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        self.record.events.append({"t": self.now(), "event": "fault", "kind": kind, **kw})
        if kind == "protective_stop":
            self.protective_stop("injected")
        elif kind == "emergency_stop":
            self.emergency_stop()
        elif kind == "release_emergency_stop":
            self.release_emergency_stop()
        elif kind == "speed_scaling":
            value = float(kw.get("value", 0.5))
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"speed_scaling value must be in [0, 1], got {value}")
            self.speed_scaling = value
        elif kind == "late_cycles":
            self.late_cycles = int(kw.get("count", 10))
            self.late_delay_s = float(kw.get("delay_s", 0.02))
        elif kind == "stop_program":
            self.stop_program("injected")

    def dashboard(self, line: str) -> str:
        """Reply of UR's dashboard server (port 29999) to one command line."""
        cmd = line.strip()
        low = cmd.lower()
        reply = self._dashboard_reply(cmd, low)
        self.record.dashboard.append({"t": self.now(), "command": cmd, "reply": reply})
        return reply

    def _dashboard_reply(self, cmd: str, low: str) -> str:
        if low == "power on":
            if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
                return "Failed to execute: power on (emergency stopped)"
            if self.robot_mode == ROBOT_MODE_POWER_OFF:
                self.robot_mode = ROBOT_MODE_IDLE
            return "Powering on"
        if low == "power off":
            self.stop_program("power off")
            self.robot_mode = ROBOT_MODE_POWER_OFF
            return "Powering off"
        if low == "brake release":
            if self.robot_mode == ROBOT_MODE_IDLE:
                self.robot_mode = ROBOT_MODE_RUNNING
            return "Brake releasing"
        if low == "unlock protective stop":
            if self.safety_mode != SAFETY_PROTECTIVE_STOP:
                return "Protective stop releasing"
            if self.now() - (self.protective_since or 0.0) < self.unlock_delay_s:
                return ("Cannot unlock protective stop until 5s after occurrence. "
                        "Always inspect cause of protective stop before unlocking")
            self.safety_mode = SAFETY_NORMAL
            self.protective_since = None
            return "Protective stop releasing"
        if low == "close safety popup":
            return "closing safety popup"
        if low == "close popup":
            return "closing popup"
        if low.startswith("popup"):
            return "showing popup"
        if low == "stop":
            self.stop_program("dashboard stop")
            return "Stopped"
        if low == "play":
            return "Failed to execute: play"  # no .urp program is loaded in the emulator
        if low == "pause":
            return "Failed to execute: pause"
        if low == "safetystatus":
            return f"Safetystatus: {SAFETY_MODE_NAMES.get(self.safety_mode, 'NORMAL')}"
        if low == "safetymode":
            return f"Safetymode: {SAFETY_MODE_NAMES.get(self.safety_mode, 'NORMAL')}"
        if low == "robotmode":
            return f"Robotmode: {ROBOT_MODE_NAMES.get(self.robot_mode, 'RUNNING')}"
        if low == "programstate":
            return "PLAYING rtde_control" if self.program_running else "STOPPED <unnamed>"
        if low == "running":
            return f"Program running: {str(self.program_running).lower()}"
        if low == "polyscopeversion":
            return self.model.polyscope
        if low == "is in remote control":
            return "true"
        if low == "get loaded program":
            return "No program loaded"
        if low == "get robot model":
            return "UR5"
        if low == "get serial number":
            return "20000000000"
        if low == "restart safety":
            self.safety_mode = SAFETY_NORMAL
            self.robot_mode = ROBOT_MODE_POWER_OFF
            return "Restarting safety"
        if low.startswith("addtolog"):
            return "Added log message"
        if low == "isprogramsaved":
            return "true <unnamed>"
        if low == "quit":
            return "Disconnected"
        return f"could not understand: '{cmd}'"

    def state(self) -> dict:
        return {"q_rad": list(self.q), "qd_rad_s": list(self.qd), "target_q_rad": list(self.target_q),
                "program_running": self.program_running, "safety_mode": self.safety_mode,
                "robot_mode": self.robot_mode, "speed_scaling": self.speed_scaling,
                "watchdog_min_hz": self.watchdog_min_hz, "script_state": self.out_int[self.reg_offset]}


_ZERO6 = (0.0,) * 6
_OUTPUTS = {
    "timestamp": lambda c: c.now() - c.t0,
    "actual_q": lambda c: c.q,
    "actual_qd": lambda c: c.qd,
    "target_q": lambda c: c.target_q,
    "target_qd": lambda c: c.qd,
    "target_qdd": lambda c: _ZERO6,
    "robot_mode": lambda c: c.robot_mode,
    "safety_mode": lambda c: c.safety_mode,
    "safety_status": lambda c: c.safety_mode,
    "robot_status_bits": lambda c: c.robot_status_bits(),
    "safety_status_bits": lambda c: c.safety_status_bits(),
    "runtime_state": lambda c: c.runtime_state(),
    "speed_scaling": lambda c: c.speed_scaling,
    "target_speed_fraction": lambda c: 1.0,
    "joint_mode": lambda c: (253,) * 6 if c.powered else (236,) * 6,
    "actual_main_voltage": lambda c: 48.0,
    "actual_robot_voltage": lambda c: 48.0 if c.powered else 0.0,
    "joint_temperatures": lambda c: (30.0,) * 6,
}
