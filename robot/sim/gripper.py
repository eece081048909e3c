"""The twin's jaws behind ``robot.gripper.Gripper``: a 2F-85-like parallel gripper on the simulated UR5.

Open, the cloth is held nowhere and falls to the table (``TwinWorld.open_jaws``); closed, the jaws hold
it only if its grasp point lies between them, which :meth:`TwinGripper.place` does as the technician
would (it hangs the garment there, a fresh random hanging state).  Object detection is the physics'
answer to "do the jaws hold the garment", never a flag set for the occasion.
"""

from __future__ import annotations

from robot.gripper import POSITION_CLOSED, GripperError, GripperState
from robot.sim.world import JAW_GAP_M, TwinWorld

STROKE_M = 0.085  # a 2F-85's opening at position 0


class TwinGripper:
    controllable = True
    name = "twin jaws"

    def __init__(self, world: TwinWorld) -> None:
        self.world = world

    def state(self) -> GripperState:
        w = self.world
        if not w.jaws_closed:
            position = 0
        elif w.holding:  # the fingers stop on the cloth: one layer, or two with JAW_GAP_M between
            pinch_m = JAW_GAP_M if w.garment.two_layers else JAW_GAP_M / 2
            position = round(POSITION_CLOSED * (1.0 - pinch_m / STROKE_M))
        else:
            position = POSITION_CLOSED
        return GripperState(position=position, object_held=w.holding,
                            opening_mm=1000.0 * STROKE_M * (1.0 - position / POSITION_CLOSED))

    def open(self) -> GripperState:
        self.world.open_jaws()
        return self.state()

    def close(self) -> GripperState:
        self.world.close_jaws()
        return self.state()

    def place(self) -> GripperState:
        """The technician hangs the garment by its grasp point between the open jaws."""
        try:
            self.world.place_garment()
        except ValueError as exc:
            raise GripperError(str(exc)) from None
        return self.state()

    def disconnect(self) -> None:
        pass
