"""The twin's jaws (robot.sim.gripper.TwinGripper): open, the garment falls and no cycle runs; placed
between the jaws and closed, it is held again and the cycle runs."""

from __future__ import annotations

import numpy as np
import pytest

from core.params import ParamSpace
from core.protocols import FailureCode
from robot.config import MotionConfig, SafetyLimits
from robot.executor import ArmFlingExecutor
from robot.gripper import Gripper, GripperError
from robot.safety import SafetyChecker
from robot.sim.gripper import TwinGripper
from robot.sim.world import TwinConfig, TwinWorld

CONFIG = MotionConfig()
SMALL = TwinConfig(refine=0.75)
PARAMS = ParamSpace.paper().arms()[5].centre


def _twin():
    world = TwinWorld("towel-test", 0, CONFIG, SMALL)
    gripper = TwinGripper(world)
    executor = ArmFlingExecutor(world.arm, CONFIG, SafetyChecker(SafetyLimits.for_motion(CONFIG)), gripper)
    return world, gripper, executor


def test_open_jaws_drop_the_garment_and_no_cycle_runs():
    world, gripper, executor = _twin()
    assert isinstance(gripper, Gripper)
    held = gripper.state()
    assert held.object_held and 0 < held.position < 255
    lowest_held = world.cloth.x_m[:, 2].min()
    opened = gripper.open()
    assert opened.position == 0 and opened.object_held is False
    assert world.cloth.x_m[:, 2].max() < 0.15 < lowest_held  # it fell into a heap on the table
    q, x = world.arm.joint_positions_rad(), world.cloth.x_m.copy()
    out = executor.execute(PARAMS)
    assert out.failure is FailureCode.GRASP_LOST and "nothing sent" in out.message
    np.testing.assert_array_equal(world.arm.joint_positions_rad(), q)
    np.testing.assert_array_equal(world.cloth.x_m, x)  # no physics ran
    closed = gripper.close()  # closing on nothing: the garment lies on the table
    assert closed.position == 255 and closed.object_held is False
    assert executor.execute(PARAMS).failure is FailureCode.GRASP_LOST


def test_placed_between_the_jaws_and_closed_the_garment_is_held_through_a_cycle():
    world, gripper, executor = _twin()
    with pytest.raises(GripperError, match="open the jaws first"):
        gripper.place()
    gripper.open()
    gripper.place()
    assert gripper.state().object_held is False  # hung there by hand, jaws still open
    assert gripper.close().object_held
    out = executor.execute(PARAMS)
    assert out.ok, out.message
    np.testing.assert_allclose(world.cloth.attached_points_m(),
                               world.jaw_targets(world.arm.joint_positions_rad())[0], atol=1e-6)
    assert gripper.state().object_held
