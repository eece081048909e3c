"""One place that builds what a session runs on: the executor, the gripper, the camera source, the
coverage sensor, and the recovery hooks, for the digital twin ("twin") or a real UR5 ("ur5").

Grippers (``--gripper``): on a UR5 the Robotiq URCap's socket on the controller (``robot.robotiq``,
the default) or "none" (the operator sets and confirms the grasp by hand); on the twin its own jaws
(``robot.sim.gripper``, the default) or "none".  The executor verifies the grasp around every cycle
with whichever it is (``robot.executor``).

The twin: ``robot.sim.rig.TwinRig`` (built once there for the console and the studies):
``robot.sim.world.TwinWorld`` (cloth physics + simulated arm) driven by ``TwinFlingExecutor``, the same
``robot.executor.ArmFlingExecutor`` (plan -> safety check -> arm) as the real robot's plus the runner's
trial seeds, and measured by the same vision code as a real camera: ``robot.sim.camera.OverheadCamera``
renders the scene, wrapped here in ``vision.camera.SimulatedSource`` (vision may not import robot), into
``vision.coverage.CameraCoverageSensor``.
Nothing here computes coverage; it comes from the rendered frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.protocols import CoverageSensor, FlingExecutor
from robot.sim.scene import CORNER_MARKERS_M, TABLE_BOX_M

BACKENDS = ("twin", "ur5")
GRIPPERS = ("robotiq", "none")  # --gripper; not given: robotiq on a UR5, the twin's own jaws on the twin


def gripper_overrides_from_args(args) -> dict:
    """``--gripper-force`` / ``--gripper-speed`` as ``robot.robotiq.RobotiqConfig`` fields (those given)."""
    return {k: v for k in ("force", "speed") if (v := getattr(args, f"gripper_{k}", None)) is not None}


class BackendError(RuntimeError):
    """The robot or camera backend could not be built; the message names the option and the cause."""


@dataclass(frozen=True)
class BackendOptions:
    """What the command line chose: ``--robot``, ``--host``, ``--camera``, ``--gripper``."""

    robot: str = "twin"
    host: str | None = None
    camera: str | None = None
    gripper: str | None = None  # None: the robot's default (see GRIPPERS)
    twin_overrides: dict = field(default_factory=dict)  # TwinConfig fields, e.g. a coarse mesh for tests
    ur5_overrides: dict = field(default_factory=dict)  # UR5Arm keyword arguments (gain, watchdog, ...)
    gripper_overrides: dict = field(default_factory=dict)  # robot.robotiq.RobotiqConfig fields

    def __post_init__(self) -> None:
        if self.robot not in BACKENDS:
            raise BackendError(f"--robot: {self.robot!r} is not one of {', '.join(BACKENDS)}")
        if self.robot == "ur5" and not self.host:
            raise BackendError("--robot ur5 needs --host (the UR controller's address)")
        if self.robot == "ur5" and self.camera in (None, "twin"):
            raise BackendError("--robot ur5 needs --camera (a device index, /dev path, video file or image "
                               "folder); the twin's camera cannot see a real garment")
        if self.gripper is not None and self.gripper not in GRIPPERS:
            raise BackendError(f"--gripper: {self.gripper!r} is not one of {', '.join(GRIPPERS)}")
        if self.robot == "twin" and self.gripper == "robotiq":
            raise BackendError("--gripper robotiq talks to the Robotiq URCap of a real UR controller; the "
                               "twin has its own jaws (leave --gripper out) or use --gripper none")
        if self.gripper_overrides and self.gripper_kind != "robotiq":
            given = ", ".join(f"--gripper-{k}" for k in self.gripper_overrides)
            raise BackendError(f"{given}: set the Robotiq's grip, and this run has no Robotiq (gripper: "
                               f"{self.gripper_kind}); leave {given} out")

    @property
    def gripper_kind(self) -> str:
        """"robotiq", "twin" or "none"."""
        return self.gripper or ("robotiq" if self.robot == "ur5" else "twin")

    @property
    def label(self) -> str:
        if self.robot == "ur5":
            return f"UR5 at {self.host}, camera {self.camera}"
        return f"digital twin, camera {self.camera or 'twin'}"


@dataclass
class Backend:
    """Everything a session on one garment needs from the outside world."""

    kind: str
    label: str
    executor: FlingExecutor
    source: Any  # vision.camera.FrameSource
    make_sensor: Callable[[Any, Any], CoverageSensor]  # (HSVCalibration, TableRegion) -> sensor
    default_region: Callable[[tuple[int, int]], Any]  # frame size (w, h) -> vision.table.TableRegion
    # A frame of the garment laid flat (calibration).  The twin renders its garment flat with the arm
    # out of view; None on the UR5, where a person lays it flat and the next camera frame is used.
    flat_frame: Callable[[], np.ndarray] | None = None
    recover: Callable[[], str] | None = None  # guided protective-stop recovery (operator confirmed)
    reconnect: Callable[[], str] | None = None  # after CONNECTION_LOST: reconnect, script, watchdog
    lost_cause: Callable[[], Any] | None = None  # why it was lost (robot.ur5_driver.LostCause)
    limits_text: str = ""
    closers: list[Callable[[], None]] = field(default_factory=list)
    gripper: Any = field(default_factory=lambda: _manual_gripper())  # robot.gripper.Gripper

    def close(self) -> None:
        for close in reversed(self.closers):
            close()
        self.closers.clear()


# The twin's table box and corner markers live with its scene (robot.sim.scene), shared with the studies.
TWIN_TABLE_BOX_M = TABLE_BOX_M
TWIN_CORNER_MARKERS_M = CORNER_MARKERS_M


def _manual_gripper():
    from robot.gripper import ManualGripper

    return ManualGripper()


def _sensor_factory(source) -> Callable[[Any, Any], CoverageSensor]:
    from vision.coverage import CameraCoverageSensor

    return lambda calibration, region: CameraCoverageSensor(source, calibration, region)


def _motion_stack(arm_factory: Callable[[Any, Any], Any],
                  gripper_factory: Callable[[Any], Any],
                  executor_factory: Callable[..., FlingExecutor] | None = None,
                  ) -> tuple[Any, Any, FlingExecutor, str]:
    """(arm, gripper, executor, limits text): one MotionConfig and the SafetyLimits made for it, shared
    by the arm and the executor's checker (one place for each limit); ``gripper_factory(arm)``;
    ``executor_factory(arm, config, checker, gripper)`` defaults to ``robot.executor.ArmFlingExecutor``."""
    from robot.config import MotionConfig, SafetyLimits
    from robot.executor import ArmFlingExecutor
    from robot.safety import SafetyChecker

    config = MotionConfig()
    checker = SafetyChecker(SafetyLimits.for_motion(config))
    arm = arm_factory(config, checker)
    try:
        gripper = gripper_factory(arm)
    except BaseException:
        close = getattr(arm, "close", None)
        if close is not None:
            close()
        raise
    executor = (executor_factory or ArmFlingExecutor)(arm, config, checker, gripper)
    return arm, gripper, executor, describe_limits(checker.limits)


def describe_limits(limits: Any) -> str:
    """The safety limits, as the operator confirms them on the Safety screen (every field shown)."""
    from dataclasses import fields, is_dataclass

    if not is_dataclass(limits):
        return str(limits)
    lines = []
    for f in fields(limits):
        value = getattr(limits, f.name)
        if isinstance(value, np.ndarray | tuple | list):
            value = np.round(np.asarray(value, dtype=float), 3).tolist()
        lines.append(f"{f.name}: {value}")
    return "\n".join(lines)


def open_camera(spec: str):
    """``--camera``: a device as given; a video file or an image folder is replayed in a loop (rehearsal
    and tests: a session needs more frames than a short recording holds)."""
    from pathlib import Path

    from vision.camera import open_source

    replay = Path(spec.strip()).exists() and not spec.strip().startswith("/dev/")
    return open_source(spec, loop=True) if replay else open_source(spec)


def build_twin(options: BackendOptions, garment: str, seed: int) -> Backend:
    from robot.sim.garments import get_garment
    from robot.sim.rig import TwinRig
    from robot.sim.world import TwinConfig
    from vision.camera import SimulatedSource
    from vision.table import TableRegion

    try:
        spec = get_garment(garment)
    except (KeyError, LookupError, ValueError) as exc:
        raise BackendError(f"garment {garment!r} is not in the twin's library: {exc}") from exc
    sim_config = TwinConfig(**options.twin_overrides)

    rigs: list[TwinRig] = []  # the one rig (shared with the studies), on _motion_stack's limits

    def make_arm(config, checker):
        rigs.append(TwinRig.build(spec, seed, sim_config, config, checker))
        return rigs[0].world.arm  # the SimArm: the same Arm interface as the UR5 driver

    def make_gripper(arm):
        from robot.sim.gripper import TwinGripper

        return TwinGripper(rigs[0].world) if options.gripper_kind == "twin" else _manual_gripper()

    # The twin's executor takes the runner's trial seeds (core.protocols.SeededExecutor): each cycle's
    # garment state and frame noise come from its seed, so a resumed session redoes the same trials.
    _, gripper, executor, limits_text = _motion_stack(
        make_arm, make_gripper, lambda arm, config, checker, grip: rigs[0].executor(grip))
    rig = rigs[0]
    twin_camera = options.camera in (None, "twin")
    source = (SimulatedSource(rig.frame, name="twin overhead camera") if twin_camera
              else open_camera(options.camera))
    return Backend(
        kind="twin", label=options.label, executor=executor, source=source,
        make_sensor=_sensor_factory(source),
        default_region=lambda frame_size: TableRegion(rig.table_corners_px(), frame_size),
        flat_frame=rig.flat_frame if twin_camera else None, recover=None,
        limits_text=limits_text, closers=[source.close], gripper=gripper,
    )


def _robotiq(options: BackendOptions):
    from robot.gripper import GripperError
    from robot.robotiq import RobotiqConfig, RobotiqGripper

    try:
        return RobotiqGripper(options.host, RobotiqConfig(**options.gripper_overrides))
    except GripperError as exc:
        raise BackendError(f"--gripper robotiq: {exc}. A cell without a controllable gripper runs with "
                           "--gripper none (the grasp is then set and confirmed by hand)") from exc


def build_ur5(options: BackendOptions, garment: str, seed: int) -> Backend:
    from robot.ur5 import UR5Arm
    from vision.table import TableRegion

    if not options.host:
        raise BackendError("--robot ur5 needs --host")
    try:
        arm, gripper, executor, limits_text = _motion_stack(
            lambda config, checker: UR5Arm(options.host, checker=checker, **options.ur5_overrides),
            lambda arm: _robotiq(options) if options.gripper_kind == "robotiq" else _manual_gripper())
    except BackendError:
        raise
    except Exception as exc:
        raise BackendError(f"cannot connect to the UR controller at {options.host}: {exc}") from exc
    try:
        source = open_camera(options.camera)
    except Exception as exc:
        gripper.disconnect()
        arm.close()
        raise BackendError(f"--camera {options.camera!r}: {exc}") from exc
    return Backend(
        kind="ur5", label=options.label, executor=executor, source=source,
        make_sensor=_sensor_factory(source), default_region=TableRegion.whole_frame,
        flat_frame=None, recover=lambda: arm.recover_protective_stop(confirm=None),
        reconnect=lambda: _reconnect(arm), lost_cause=lambda: arm.lost_cause,
        limits_text=limits_text, closers=[arm.close, gripper.disconnect, source.close], gripper=gripper,
    )


def _reconnect(arm) -> str:
    arm.reconnect()
    return "reconnected: control script reloaded and watchdog armed; the arm is ready"


def build_backend(options: BackendOptions, garment: str, seed: int = 0) -> Backend:
    """The backend for ``options.robot``; raises :class:`BackendError` naming what failed."""
    return (build_ur5 if options.robot == "ur5" else build_twin)(options, garment, seed)
