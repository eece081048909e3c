"""One place that builds what a session runs on: the executor, the camera source, the coverage sensor,
and the recovery hooks, for the digital twin ("twin") or a real UR5 ("ur5").

The twin: ``robot.sim.world.TwinWorld`` (cloth physics + simulated arm) driven by the same
``robot.executor.ArmFlingExecutor`` (plan -> safety check -> arm) as the real robot, and measured by the
same vision code as a real camera: ``robot.sim.camera.OverheadCamera`` renders the scene, wrapped in
``vision.camera.CallableSource`` (vision may not import robot), into ``vision.coverage.CameraCoverageSensor``.
Nothing here computes coverage; it comes from the rendered frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.protocols import CoverageSensor, FlingExecutor

BACKENDS = ("twin", "ur5")
LOOPBACK_PREFIX = "127."


class BackendError(RuntimeError):
    """The robot or camera backend could not be built; the message names the option and the cause."""


@dataclass(frozen=True)
class BackendOptions:
    """What the command line chose: ``--robot``, ``--host``, ``--camera``."""

    robot: str = "twin"
    host: str | None = None
    camera: str | None = None
    twin_overrides: dict = field(default_factory=dict)  # e.g. a small mesh for tests (TwinWorld config)

    def __post_init__(self) -> None:
        if self.robot not in BACKENDS:
            raise BackendError(f"--robot: {self.robot!r} is not one of {', '.join(BACKENDS)}")
        if self.robot == "ur5" and not self.host:
            raise BackendError("--robot ur5 needs --host (the UR controller's address)")
        if self.robot == "ur5" and self.camera in (None, "twin"):
            raise BackendError("--robot ur5 needs --camera (a device index, /dev path, video file or image "
                               "folder); the twin's camera cannot see a real garment")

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
    lay_flat: Callable[[], None] | None = None  # the twin lays its garment flat; a person does on the UR5
    recover: Callable[[], str] | None = None  # guided protective-stop recovery (operator confirms first)
    limits_text: str = ""
    closers: list[Callable[[], None]] = field(default_factory=list)

    def close(self) -> None:
        for close in reversed(self.closers):
            close()
        self.closers.clear()


def _sensor_factory(source) -> Callable[[Any, Any], CoverageSensor]:
    from vision.coverage import CameraCoverageSensor

    return lambda calibration, region: CameraCoverageSensor(source, calibration, region)


def _region_factory() -> Callable[[tuple[int, int]], Any]:
    from vision.table import TableRegion

    return TableRegion.whole_frame


def _motion_stack(arm) -> tuple[FlingExecutor, str]:
    from robot.executor import ArmFlingExecutor
    from robot.safety import SafetyChecker

    from robot.config import MotionConfig, SafetyLimits

    config, limits = MotionConfig(), SafetyLimits()
    return ArmFlingExecutor(arm, config, SafetyChecker(limits)), describe_limits(limits)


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


def build_twin(options: BackendOptions, garment: str, seed: int) -> Backend:
    from robot.sim.camera import OverheadCamera
    from robot.sim.world import TwinWorld

    from robot.sim.garments import get_garment
    from vision.camera import CallableSource, open_source

    try:
        spec = get_garment(garment)
    except (KeyError, LookupError, ValueError) as exc:
        raise BackendError(f"garment {garment!r} is not in the twin's library: {exc}") from exc
    world = TwinWorld(spec, **options.twin_overrides, seed=seed)
    executor, limits_text = _motion_stack(world.arm)
    if options.camera in (None, "twin"):
        camera = OverheadCamera()
        rng = np.random.default_rng(seed + 1)
        source = CallableSource(lambda: camera.render(world.scene(), rng), name="twin overhead camera")
    else:
        source = open_source(options.camera)
    return Backend(
        kind="twin", label=options.label, executor=executor, source=source,
        make_sensor=_sensor_factory(source), default_region=_region_factory(),
        lay_flat=lambda: world.lay_flat(), recover=None, limits_text=limits_text,
        closers=[source.close],
    )


def build_ur5(options: BackendOptions, garment: str, seed: int) -> Backend:
    from robot.ur5 import UR5Arm

    from vision.camera import open_source

    if not options.host:
        raise BackendError("--robot ur5 needs --host")
    try:
        arm = UR5Arm(options.host)
    except Exception as exc:
        raise BackendError(f"cannot connect to the UR controller at {options.host}: {exc}") from exc
    executor, limits_text = _motion_stack(arm)
    try:
        source = open_source(options.camera)
    except Exception as exc:
        close = getattr(arm, "close", None)
        if close:
            close()
        raise BackendError(f"--camera {options.camera!r}: {exc}") from exc
    closers = [source.close]
    if hasattr(arm, "close"):
        closers.insert(0, arm.close)
    return Backend(
        kind="ur5", label=options.label, executor=executor, source=source,
        make_sensor=_sensor_factory(source), default_region=_region_factory(),
        lay_flat=None, recover=arm.recover_protective_stop, limits_text=limits_text, closers=closers,
    )


def build_backend(options: BackendOptions, garment: str, seed: int = 0) -> Backend:
    """The backend for ``options.robot``; raises :class:`BackendError` naming what failed."""
    return (build_ur5 if options.robot == "ur5" else build_twin)(options, garment, seed)
