"""A PyBullet world holding one arm: its own BulletClient in DIRECT mode, fixed time step,
explicit stepping. The end effector is read from the `end_effector` link frame
(getLinkState(...)[4], worldLinkFramePosition), not from a centre of mass."""

from __future__ import annotations

import ctypes
import os
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from kin_common.errors import ConfigError
from kin_sim.arm import Arm
from kin_sim.urdf import EE_LINK, arm_urdf

MODES = ("kinematic", "dynamic")


_LIBC = ctypes.CDLL(None)


@contextmanager
def _quiet_c_output():
    """PyBullet's C code prints banners (build time on stderr, argv[0]= on stdout) straight to
    the file descriptors; keep them out of node logs and `kin` output."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        _LIBC.fflush(None)  # C stdio may buffer the banner; flush it into /dev/null, not later
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


with _quiet_c_output():  # the import prints a build banner
    import pybullet
    from pybullet_utils.bullet_client import BulletClient


@dataclass(frozen=True)
class Reading:
    q: np.ndarray  # joint positions reached (rad)
    x: np.ndarray  # end-effector position (x, y), m, with sensor noise if configured
    steps: int  # physics steps taken (0 in kinematic mode)
    settled: bool  # dynamic mode: reached the target within tolerance before the step cap


class ArmWorld:
    """Executes joint commands on a simulated arm.

    kinematic: joints are set exactly (fast learning runs).
    dynamic: position control, stepped until settled or `max_steps`, so commands take motor time.
    """

    def __init__(self, arm: Arm, mode: str = "kinematic", noise_std: float = 0.0, seed: int = 0,
                 time_step: float = 1.0 / 240.0, max_steps: int = 2000, settle_tol: float = 1e-3,
                 max_force: float = 50.0):
        if mode not in MODES:
            raise ConfigError("mode", mode, " or ".join(MODES))
        if not (noise_std >= 0.0 and np.isfinite(noise_std)):
            raise ConfigError("noise_std", noise_std, "a finite standard deviation >= 0 (m)")
        if not (0.0 < time_step <= 0.1):
            raise ConfigError("time_step", time_step, "a step in (0, 0.1] s")
        if not (isinstance(max_steps, int) and max_steps >= 1):
            raise ConfigError("max_steps", max_steps, "an int >= 1")
        if not (settle_tol > 0.0):
            raise ConfigError("settle_tol", settle_tol, "a tolerance > 0 (rad)")
        self.arm, self.mode, self.noise_std = arm, mode, float(noise_std)
        self.time_step, self.max_steps, self.settle_tol, self.max_force = time_step, max_steps, settle_tol, max_force
        self._rng = np.random.default_rng(seed)
        with _quiet_c_output():
            self._client = BulletClient(connection_mode=pybullet.DIRECT)
        c = self._client
        c.setTimeStep(time_step)
        c.setGravity(0, 0, 0)  # a planar arm in the horizontal plane: gravity does no work
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix=f"kin-{arm.name}-")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(arm_urdf(arm))
            self._body = c.loadURDF(path, useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        finally:
            os.unlink(path)
        names = {c.getJointInfo(self._body, j)[1].decode(): j for j in range(c.getNumJoints(self._body))}
        links = {c.getJointInfo(self._body, j)[12].decode(): j for j in range(c.getNumJoints(self._body))}
        self._joints = [names[n] for n in arm.joint_names]
        self._ee = links[EE_LINK]
        # Free motion: no joint friction/damping from the default velocity motors.
        c.setJointMotorControlArray(self._body, self._joints, pybullet.VELOCITY_CONTROL, forces=[0.0] * arm.dof)
        self.reset(arm.home)

    def reset(self, q: np.ndarray) -> None:
        for j, v in zip(self._joints, q, strict=True):
            self._client.resetJointState(self._body, j, float(v), 0.0)

    def joint_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self._client.getJointStates(self._body, self._joints)])

    def end_effector(self) -> np.ndarray:
        pos = self._client.getLinkState(self._body, self._ee, computeForwardKinematics=True)[4]
        return np.array(pos[:2])

    def execute(self, q: np.ndarray) -> Reading:
        """Drive the arm to command q (already inside the joint limits) and read the result."""
        q = np.asarray(q, dtype=float)
        steps, settled = 0, True
        if self.mode == "kinematic":
            self.reset(q)
        else:
            c = self._client
            c.setJointMotorControlArray(self._body, self._joints, pybullet.POSITION_CONTROL,
                                        targetPositions=q.tolist(), forces=[self.max_force] * self.arm.dof)
            settled = False
            while steps < self.max_steps:
                c.stepSimulation()
                steps += 1
                states = c.getJointStates(self._body, self._joints)
                err = max(abs(s[0] - t) for s, t in zip(states, q, strict=True))
                vel = max(abs(s[1]) for s in states)
                if err < self.settle_tol and vel < 10 * self.settle_tol:
                    settled = True
                    break
        x = self.end_effector()
        if self.noise_std > 0:
            x = x + self._rng.normal(0.0, self.noise_std, size=2)
        return Reading(q=self.joint_positions(), x=x, steps=steps, settled=settled)

    def close(self) -> None:
        if self._client is not None:
            try:
                self._client.disconnect()
            except pybullet.error:
                pass
            self._client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
