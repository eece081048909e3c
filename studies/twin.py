"""The twin as a study run uses it: world, executor, camera and a calibrated coverage sensor for one
garment, grasp point and seed.

The same pieces, wired the same way, as the console's twin backend (``console.backends.build_twin``,
which a study may not import: it sits above this layer): ``TwinWorld`` drives the ``SimArm`` through
``TwinFlingExecutor`` (plan -> safety check -> arm), ``OverheadCamera`` renders the scene and
``vision`` measures coverage from the frame after an auto-calibration on the garment laid flat.  The
session seed fixes the world and, through the runner's trial seeds, every reset and frame, so one
(garment, grasp, seed, twin settings) gives one sequence of outcomes on any machine.  Two differences,
both for studies: the sensor keeps no images (thousands of trials), and its camera timeout is long,
because a timeout on a loaded machine would turn into a failed trial and a redo that the same run
elsewhere would not have.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from core.protocols import CoverageReading, CoverageSensor, FlingExecutor

CAMERA_TIMEOUT_S = 120.0


@dataclass
class TwinStack:
    executor: FlingExecutor
    sensor: CoverageSensor
    calibration: Any  # vision.calibration.HSVCalibration
    region: Any  # vision.table.TableRegion
    quality: float  # the auto-calibration's Fisher ratio
    source: Any

    def close(self) -> None:
        self.source.close()


class _NoImages:
    """A coverage sensor that hands on the reading without its frame and mask."""

    def __init__(self, inner: CoverageSensor) -> None:
        self.inner = inner

    def measure(self) -> CoverageReading:
        return replace(self.inner.measure(), frame=None, mask=None)


def twin_stack(garment: str, grasp: str | None, seed: int, overrides: Mapping | None = None) -> TwinStack:
    """The twin for ``garment`` held at ``grasp`` (None: its default) with world seed ``seed``;
    ``overrides`` are ``robot.sim.world.TwinConfig`` fields (a coarse mesh for tests)."""
    from robot.config import MotionConfig, SafetyLimits
    from robot.safety import SafetyChecker
    from robot.sim.camera import CameraConfig, OverheadCamera, TableMarker
    from robot.sim.garments import get_garment
    from robot.sim.scene import CORNER_MARKERS_M, TABLE_BOX_M
    from robot.sim.world import TwinConfig, TwinFlingExecutor, TwinWorld
    from vision.calibration import auto_calibrate
    from vision.camera import CallableSource
    from vision.coverage import CameraCoverageSensor
    from vision.table import TableRegion

    spec = get_garment(garment)
    sim_config = TwinConfig(**{**dict(overrides or {}), "grasp": grasp})
    motion = MotionConfig()
    checker = SafetyChecker(SafetyLimits.for_motion(motion))
    world = TwinWorld(spec, seed, motion, sim_config, limits=checker.limits)
    # The runner hands each trial's seed to the world (core.protocols.SeededExecutor): its reset and
    # frame noise come from it.  No gripper: the twin's jaws stay closed (the paper's never open).
    executor = TwinFlingExecutor(world, checker)
    markers = tuple(TableMarker(i, xy) for i, xy in enumerate(CORNER_MARKERS_M))
    camera = OverheadCamera(CameraConfig(markers=markers))  # as the console's twin camera
    rng = np.random.default_rng(seed + 1)  # the calibration frame's
    source = CallableSource(lambda: camera.render(world.scene(), world.frame_rng),
                            name="twin overhead camera")
    try:
        size = camera.config.width_px, camera.config.height_px
        region = TableRegion(camera.table_to_pixel(TABLE_BOX_M), size)
        flat = camera.render(replace(world.scene(), vertices_m=world.flat_state(), occluders=()), rng)
        calibration, quality = auto_calibrate(flat, region, garment=garment)
        sensor = _NoImages(CameraCoverageSensor(source, calibration, region, timeout_s=CAMERA_TIMEOUT_S))
    except BaseException:
        source.close()
        raise
    return TwinStack(executor, sensor, calibration, region, float(quality.fisher_ratio), source)
