"""Ground robot in PyBullet (CAFVI Section IV-C): a rigid body constrained to the plane.

The robot is a box of ``mass_kg`` carried by two prismatic joints (x, then y) on a
fixed base, so it has exactly the two translational degrees of freedom of the
paper's "rigid body constrained to two DOF in the plane": no rotation, no wheels,
no friction. The commanded planar acceleration ``u = (a_x, a_y)`` becomes the joint
forces ``F = m u`` (the x joint carries the whole robot), so the world realises
``u`` exactly, as the double-integrator model :func:`plant.models.ground_step` assumes;
PyBullet's integrator is the only difference.

Acceleration limit: |u_i| <= :data:`plant.tasks.GROUND_ACCEL_MPS2` = 1.5 m/s^2, half
the quadrotor's 3 m/s^2 (the paper only says it is lower). Commands beyond it are
clipped and flagged.

Observation ``[px, py, vx, vy]`` (m, m/s) of the robot's hand-over point (the top
centre of its deck, at height :data:`plant.tasks.HANDOVER_Z_M`), goal at the origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from plant._bullet import pybullet as p

from plant import _bullet, tasks
from plant.world import World, readonly

GROUND_KG = 20.0
CARRIAGE_KG = 1e-3  # the massless-in-spirit link between the two prismatic joints


@dataclass(frozen=True)
class GroundParams:
    mass_kg: float = GROUND_KG
    deck_half_extents_m: tuple[float, float, float] = (0.3, 0.25, 0.1)
    handover_z_m: float = tasks.HANDOVER_Z_M

    def __post_init__(self) -> None:
        if not (isinstance(self.mass_kg, (int, float)) and math.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ValueError(f"mass_kg={self.mass_kg!r}: expected a finite number > 0")


class GroundRobot:
    """The planar robot inside a physics client (also used by the rendezvous world)."""

    def __init__(self, cid: int, params: GroundParams) -> None:
        self.cid = cid
        self.params = params
        half = params.deck_half_extents_m
        deck = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=half, collisionFramePosition=[0, 0, -half[2]], physicsClientId=cid
        )
        deck_vis = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=half,
            visualFramePosition=[0, 0, -half[2]],
            rgbaColor=[0.3, 0.7, 0.3, 1],
            physicsClientId=cid,
        )
        self.body = p.createMultiBody(
            baseMass=0.0,  # fixed base: the rails
            basePosition=[0, 0, params.handover_z_m],
            linkMasses=[CARRIAGE_KG, params.mass_kg],
            linkCollisionShapeIndices=[-1, deck],
            linkVisualShapeIndices=[-1, deck_vis],
            linkPositions=[[0, 0, 0], [0, 0, 0]],
            linkOrientations=[_bullet.IDENTITY_QUAT] * 2,
            linkInertialFramePositions=[[0, 0, 0], [0, 0, 0]],
            linkInertialFrameOrientations=[_bullet.IDENTITY_QUAT] * 2,
            linkParentIndices=[0, 1],
            linkJointTypes=[p.JOINT_PRISMATIC, p.JOINT_PRISMATIC],
            linkJointAxis=[[1, 0, 0], [0, 1, 0]],
            physicsClientId=cid,
        )
        _bullet.make_passive(cid, self.body, [0, 1])
        _bullet.no_collisions(cid, self.body)
        self._masses = (CARRIAGE_KG + params.mass_kg, params.mass_kg)
        self.forces = [0.0, 0.0]

    def write(self, x: np.ndarray) -> None:
        """Set [px, py, vx, vy]."""
        p.resetJointState(self.body, 0, float(x[0]), float(x[2]), physicsClientId=self.cid)
        p.resetJointState(self.body, 1, float(x[1]), float(x[3]), physicsClientId=self.cid)

    def read(self) -> list[float]:
        """[px, py, vx, vy] as a list."""
        (px, vx, _, _), (py, vy, _, _) = p.getJointStates(self.body, (0, 1), physicsClientId=self.cid)
        return [px, py, vx, vy]

    def command(self, u: np.ndarray) -> None:
        """Latch the joint forces F = m u (N)."""
        self.forces[0] = self._masses[0] * float(u[0])
        self.forces[1] = self._masses[1] * float(u[1])


class GroundWorld(World):
    """The ground-robot plant: planar double integrator, goal at the origin.

    Option: ``mass_kg`` (20).
    """

    obs_names = tasks.GROUND_OBS
    obs_units = tasks.GROUND_UNITS
    cmd_names = tasks.GROUND_CMD
    cmd_units = ("m/s^2",) * 2
    cmd_lo = readonly(np.full(2, -tasks.GROUND_ACCEL_MPS2))
    cmd_hi = readonly(np.full(2, tasks.GROUND_ACCEL_MPS2))

    def __init__(self, *, physics_hz: float = 1000.0, gui: bool = False, mass_kg: float = GROUND_KG) -> None:
        super().__init__(physics_hz=physics_hz, gui=gui)
        self.params = GroundParams(mass_kg=mass_kg)
        self._cid = _bullet.connect(self.gui, self.physics_hz)
        self.robot = GroundRobot(self._cid, self.params)
        self.reset(np.zeros(4))

    def _sample_start(self, rng: np.random.Generator) -> np.ndarray:
        return tasks.ground.sample_start(rng, 1)[0]

    def _write(self, x: np.ndarray) -> None:
        self.robot.write(x)
        self.robot.command(np.zeros(2))

    def _read(self) -> np.ndarray:
        return np.array(self.robot.read())

    def _apply(self, u: np.ndarray) -> None:
        self.robot.command(u)

    def _advance(self, n: int) -> None:
        motor, step, torque = p.setJointMotorControlArray, p.stepSimulation, p.TORQUE_CONTROL
        body, forces, cid = self.robot.body, self.robot.forces, self._cid
        joints = (0, 1)
        for _ in range(n):  # PyBullet applies TORQUE_CONTROL forces for one step only
            motor(body, joints, torque, forces=forces, physicsClientId=cid)
            step(physicsClientId=cid)

    def render_rgb(self, width: int = 320, height: int = 240) -> np.ndarray:
        return _bullet.camera_image(self._cid, [*self.robot.read()[0:2], self.params.handover_z_m], width, height)

    def _disconnect(self) -> None:
        _bullet.disconnect(self._cid)
