"""The digital twin as a session runs on it, wired in one place for the console's twin backend
(``console.backends.build_twin``) and the studies' runs (``studies.twin``).

``TwinWorld`` (cloth physics and the simulated arm) is driven by ``TwinFlingExecutor`` (plan -> safety
check -> arm, and the runner's trial seeds: ``core.protocols.SeededExecutor``), and the overhead camera,
with the ArUco markers at the table's corners, renders its scene:

- :meth:`TwinRig.frame` — what the camera sees now, with the frame noise of the current trial's seed;
- :meth:`TwinRig.flat_frame` — the garment laid flat with the arm out of view, for the HSV calibration
  (its noise from its own stream, seeded ``seed + 1``, so calibrating draws nothing from a trial's);
- :meth:`TwinRig.table_corners_px` — the table region every twin session measures coverage in.

``vision`` may not be imported from ``robot`` (independent layers), so the callers wrap :meth:`frame`
in a ``vision.camera.SimulatedSource`` (no wall-clock deadline: frames on the simulation's clock) and
the corners in a ``vision.table.TableRegion``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from robot.config import MotionConfig
from robot.safety import SafetyChecker, SafetyLimits
from robot.sim.camera import CameraConfig, OverheadCamera, TableMarker
from robot.sim.garments import GarmentSpec
from robot.sim.scene import CORNER_MARKERS_M, TABLE_BOX_M
from robot.sim.world import TwinConfig, TwinFlingExecutor, TwinWorld


@dataclass
class TwinRig:
    world: TwinWorld
    camera: OverheadCamera
    checker: SafetyChecker  # built for the world's MotionConfig: one place for each limit
    calibration_rng: np.random.Generator

    @classmethod
    def build(cls, garment: GarmentSpec | str, seed: int, sim_config: TwinConfig | None = None,
              motion: MotionConfig | None = None, checker: SafetyChecker | None = None) -> TwinRig:
        """The twin for ``garment`` with world seed ``seed``; ``motion`` and ``checker`` default to the
        product's (``MotionConfig()`` and the ``SafetyLimits`` made for it)."""
        motion = motion or MotionConfig()
        checker = checker or SafetyChecker(SafetyLimits.for_motion(motion))
        world = TwinWorld(garment, seed, motion, sim_config, limits=checker.limits)
        camera = prepared_camera(CameraConfig(markers=tuple(TableMarker(i, xy)
                                                            for i, xy in enumerate(CORNER_MARKERS_M))))
        return cls(world, camera, checker, np.random.default_rng(seed + 1))

    def executor(self, gripper=None) -> TwinFlingExecutor:
        """The twin's executor on this rig's checker; ``gripper`` None: the jaws stay closed (studies)."""
        return TwinFlingExecutor(self.world, self.checker, gripper)

    @property
    def frame_size(self) -> tuple[int, int]:
        return self.camera.config.width_px, self.camera.config.height_px

    def frame(self) -> np.ndarray:
        return self.camera.render(self.world.scene(), self.world.frame_rng)

    def flat_frame(self) -> np.ndarray:
        scene = self.world.scene()
        return self.camera.render(replace(scene, vertices_m=self.world.flat_state(), occluders=()),
                                  self.calibration_rng)

    def table_corners_px(self) -> np.ndarray:
        return self.camera.table_to_pixel(TABLE_BOX_M)


@lru_cache(maxsize=4)
def prepared_camera(config: CameraConfig) -> OverheadCamera:
    """The camera for ``config`` with its static table image built (about 0.6 s), once per process: a
    camera holds no state but that image, and the renders take their noise generator as an argument, so
    the rigs of one process (a study worker's runs, the console's sessions) share it."""
    camera = OverheadCamera(config)
    camera.prepare()  # now, not inside the first frame's read timeout
    return camera
