"""UR5 kinematics, Ruckig trajectories, primitives, safety checks, the ur_rtde driver, the loopback
controller emulator, and the digital twin (``robot.sim``)."""
