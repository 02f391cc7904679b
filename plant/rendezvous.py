"""Rendezvous world (CAFVI Section IV-C): the quadrotor with its load and the ground
robot in one PyBullet world, to meet and hand the load over.

Joint state (16-D), in one world frame:

* the quadrotor's 10, exactly as :mod:`plant.quadrotor`:
  ``[px, py, pz, vx, vy, vz, theta, phi, dtheta, dphi]``;
* the ground robot's 6: the position and velocity of its hand-over point (the top
  centre of its deck) in the same 3-D frame, ``[gx, gy, gz, gvx, gvy, gvz]``. The robot
  moves in the plane ``gz = HANDOVER_Z_M`` (0 m), so ``gz`` is that constant and
  ``gvz`` is 0; keeping them makes the load-to-robot offset a plain 3-D difference
  and gives the paper's 10 + 6 = 16.

Input (5-D): ``[ax, ay, az, gax, gay]`` (m/s^2), the quadrotor's within ±3 and the
ground robot's within ±1.5 (:data:`plant.tasks.GROUND_ACCEL_MPS2`), clipped and flagged.

The robots do not collide: the load passes through the deck at the hand-over point
(the task judges closeness, and contacts would only add noise to the comparison
with the model).
"""

from __future__ import annotations

import numpy as np
from plant._bullet import pybullet as p

from plant import _bullet, tasks
from plant.ground import GROUND_KG, GroundParams, GroundRobot
from plant.models import LOAD_KG, TETHER_M
from plant.quadrotor import _ORIGIN, BODY_KG, QuadrotorLoad, QuadrotorParams
from plant.world import World, readonly

_Z_TOL_M = 1e-9


class RendezvousWorld(World):
    """Quadrotor-load and ground robot side by side; see the module docstring for the state.

    Options: ``body_kg``, ``load_kg``, ``tether_m`` (quadrotor), ``ground_kg`` (ground robot).
    """

    obs_names = tasks.RENDEZVOUS_OBS
    obs_units = tasks.RENDEZVOUS_UNITS
    cmd_names = tasks.RENDEZVOUS_CMD
    cmd_units = ("m/s^2",) * 5
    cmd_lo = readonly([-tasks.QUADROTOR_ACCEL_MPS2] * 3 + [-tasks.GROUND_ACCEL_MPS2] * 2)
    cmd_hi = readonly(-cmd_lo)

    def __init__(
        self,
        *,
        physics_hz: float = 1000.0,
        gui: bool = False,
        body_kg: float = BODY_KG,
        load_kg: float = LOAD_KG,
        tether_m: float = TETHER_M,
        ground_kg: float = GROUND_KG,
    ) -> None:
        super().__init__(physics_hz=physics_hz, gui=gui)
        self.quad_params = QuadrotorParams(body_kg=body_kg, load_kg=load_kg, tether_m=tether_m)
        self.ground_params = GroundParams(mass_kg=ground_kg)
        self._cid = _bullet.connect(self.gui, self.physics_hz)
        self.quad = QuadrotorLoad(self._cid, self.quad_params)
        self.robot = GroundRobot(self._cid, self.ground_params)
        self.reset(tasks.rendezvous.sample_start(np.random.default_rng(0), 1)[0])

    def _sample_start(self, rng: np.random.Generator) -> np.ndarray:
        return tasks.rendezvous.sample_start(rng, 1)[0]

    def _check_state(self, x: np.ndarray) -> None:
        z = self.ground_params.handover_z_m
        if abs(x[12] - z) > _Z_TOL_M:
            raise ValueError(f"state gz={x[12]!r}: the ground robot moves in the plane z = {z}; expected gz = {z}")
        if abs(x[15]) > _Z_TOL_M:
            raise ValueError(f"state gvz={x[15]!r}: the ground robot moves in a plane; expected gvz = 0")

    def _write(self, x: np.ndarray) -> None:
        self.quad.write(x[0:10])
        self.robot.write(x[[10, 11, 13, 14]])
        self._apply(np.zeros(5))

    def _read(self) -> np.ndarray:
        gx, gy, gvx, gvy = self.robot.read()
        return np.array(self.quad.read() + [gx, gy, self.ground_params.handover_z_m, gvx, gvy, 0.0])

    def _apply(self, u: np.ndarray) -> None:
        self.quad.command(u[0:3])
        self.robot.command(u[3:5])

    def _advance(self, n: int) -> None:
        apply, motor, step = p.applyExternalForce, p.setJointMotorControlArray, p.stepSimulation
        frame, torque, cid = p.LINK_FRAME, p.TORQUE_CONTROL, self._cid
        quad, force = self.quad.body, self.quad.force
        robot, forces = self.robot.body, self.robot.forces
        joints = (0, 1)
        for _ in range(n):
            apply(quad, -1, force, _ORIGIN, frame, physicsClientId=cid)
            motor(robot, joints, torque, forces=forces, physicsClientId=cid)
            step(physicsClientId=cid)

    def render_rgb(self, width: int = 320, height: int = 240) -> np.ndarray:
        x = self._read()
        target = (0.5 * (x[0:3] + x[10:13])).tolist()
        spread = float(np.linalg.norm(x[0:3] - x[10:13]))
        return _bullet.camera_image(self._cid, target, width, height, distance_m=max(3.0, 1.5 * spread))

    def _disconnect(self) -> None:
        _bullet.disconnect(self._cid)
