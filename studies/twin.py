"""The twin as a study run uses it: world, executor, camera and a calibrated coverage sensor for one
garment, grasp point and seed.

The twin is ``robot.sim.rig.TwinRig``, the one the console's twin backend builds
(``console.backends.build_twin``): ``TwinWorld`` drives the ``SimArm`` through ``TwinFlingExecutor``
(plan -> safety check -> arm, the runner's trial seeds), ``OverheadCamera`` renders the scene, and
``vision`` measures coverage from the frame after an auto-calibration on the garment laid flat (as the
console's headless run calibrates).  The session seed fixes the world and, through the runner's trial
seeds, every reset and frame, so one (garment, grasp, seed, twin settings) gives one sequence of
outcomes on any machine.  Three differences, all for studies: the sensor keeps no images (thousands of
trials); its camera timeout is long, because a timeout on a loaded machine would turn into a failed
trial and a redo that the same run elsewhere would not have; and a process fits each flat frame's
calibration once (the same frame, the same fit).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from core.protocols import CoverageReading, CoverageSensor, FlingExecutor

CAMERA_TIMEOUT_S = 120.0
# Auto-calibrations by (garment, flat frame, region), per process: the runs of one garment and seed render
# the same flat frame (a study's methods share both), and fitting it takes about a second.
CALIBRATIONS_KEPT = 16
_CALIBRATIONS: dict[tuple, tuple[Any, Any]] = {}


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
    from robot.sim.garments import get_garment
    from robot.sim.rig import TwinRig
    from robot.sim.world import TwinConfig
    from vision.calibration import auto_calibrate
    from vision.camera import SimulatedSource
    from vision.coverage import CameraCoverageSensor
    from vision.table import TableRegion

    rig = TwinRig.build(get_garment(garment), seed, TwinConfig(**{**dict(overrides or {}), "grasp": grasp}))
    source = SimulatedSource(rig.frame, name="twin overhead camera")
    try:
        region = TableRegion(rig.table_corners_px(), rig.frame_size)
        flat = rig.flat_frame()
        key = (garment, hashlib.sha256(flat.tobytes()).hexdigest(), np.asarray(region.polygon_px).tobytes())
        if key not in _CALIBRATIONS:
            _CALIBRATIONS[key] = auto_calibrate(flat, region, garment=garment)
            while len(_CALIBRATIONS) > CALIBRATIONS_KEPT:
                _CALIBRATIONS.pop(next(iter(_CALIBRATIONS)))
        calibration, quality = _CALIBRATIONS[key]
        sensor = _NoImages(CameraCoverageSensor(source, calibration, region, timeout_s=CAMERA_TIMEOUT_S))
    except BaseException:
        source.close()
        raise
    # No gripper: the twin's jaws stay closed (the paper's never open).
    return TwinStack(rig.executor(), sensor, calibration, region, float(quality.fisher_ratio), source)
