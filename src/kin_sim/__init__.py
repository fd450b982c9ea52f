"""Arms, their kinematics, the PyBullet world and the simulator node."""

from kin_sim.arm import Arm, load_arm

__all__ = ["Arm", "load_arm"]
