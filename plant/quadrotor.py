"""Quadrotor with a suspended load in PyBullet (CAFVI Section IV-B): the "real robot"
that the simplified model of eq. (16) (:func:`plant.models.cargo_step`) approximates.

The body
    A rigid box of ``body_kg`` whose attitude controller is taken to be perfect: the
    commanded acceleration ``u`` (|u_i| <= 3 m/s^2, clipped and flagged) becomes one
    force through the body's centre of mass,

        F = M (u + g e_z),   M = body + load (+ the tether's negligible joint link),

    i.e. the flight controller knows the loaded mass. The *system's* centre of mass
    then accelerates at exactly ``u``; the body itself does not, because the load
    pulls on it — the main difference from eq. (16), which lets the body realise
    ``u`` exactly. A hovering body therefore swings its load with the period of a
    pendulum on a free cart, 2π·sqrt(L m_body / (g M)), about 4 % shorter than the
    fixed-pivot 2π·sqrt(L/g) for the paper's 45 g load on a 0.5 kg body (AscTec
    Hummingbird class; the paper does not give the mass).

The load
    A ``load_kg`` sphere at the end of a massless ``tether_m`` tether, hung from the
    body's centre of mass by two passive revolute joints (no motors, no damping):
    the first turns about −y by θ, the second about the turned x by φ, which puts
    the load at ``L·(sinθ cosφ, sinφ, −cosθ cosφ)`` from the body — the angles η of
    :mod:`plant.models`. The joints' angles and rates are the observation's η, η̇.

Observation ``[px, py, pz, vx, vy, vz, theta, phi, dtheta, dphi]`` (m, m/s, rad,
rad/s) with the goal at the origin; command ``[ax, ay, az]`` (m/s^2). Nothing
collides (there is nothing to hit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from plant._bullet import pybullet as p

from plant import _bullet, tasks
from plant.models import G_MPS2, LOAD_KG, TETHER_M
from plant.world import World, readonly

BODY_KG = 0.5
_ORIGIN = (0.0, 0.0, 0.0)
JOINT_LINK_KG = 1e-5  # the link between the two tether joints (PyBullet needs a mass)
JOINT_LINK_INERTIA = 1e-10  # kg m^2; must stay << m_load L^2 = 0.017 so as not to slow the swing
# The ideal attitude controller: a body with this rotational inertia (kg m^2) stays level
# under the tether's small reaction torques (tilt below 1e-6 rad; see tests), so the joint
# angles are the world-frame load angles and F can be applied in the body frame.
ATTITUDE_HOLD_INERTIA = 1e4


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters (the paper's experiment: 62 cm tether, 45 g load)."""

    body_kg: float = BODY_KG
    load_kg: float = LOAD_KG
    tether_m: float = TETHER_M
    load_radius_m: float = 0.025
    body_half_extents_m: tuple[float, float, float] = (0.17, 0.17, 0.04)

    def __post_init__(self) -> None:
        for name in ("body_kg", "load_kg", "tether_m", "load_radius_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: expected a finite number > 0")

    @property
    def total_kg(self) -> float:
        return self.body_kg + JOINT_LINK_KG + self.load_kg


class QuadrotorLoad:
    """The quadrotor-load multibody inside a physics client (also used by the rendezvous world)."""

    def __init__(self, cid: int, params: QuadrotorParams) -> None:
        self.cid = cid
        self.params = params
        L = params.tether_m
        box = p.createCollisionShape(p.GEOM_BOX, halfExtents=params.body_half_extents_m, physicsClientId=cid)
        ball = p.createCollisionShape(
            p.GEOM_SPHERE, radius=params.load_radius_m, collisionFramePosition=[0, 0, -L], physicsClientId=cid
        )
        body_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=params.body_half_extents_m, rgbaColor=[0.2, 0.3, 0.8, 1], physicsClientId=cid
        )
        load_vis = p.createVisualShapeArray(
            shapeTypes=[p.GEOM_SPHERE, p.GEOM_CYLINDER],
            radii=[params.load_radius_m, 0.003],
            lengths=[0.0, L],
            visualFramePositions=[[0, 0, -L], [0, 0, -L / 2]],
            rgbaColors=[[0.9, 0.5, 0.1, 1], [0.1, 0.1, 0.1, 1]],
            physicsClientId=cid,
        )
        self.body = p.createMultiBody(
            baseMass=params.body_kg,
            baseCollisionShapeIndex=box,
            baseVisualShapeIndex=body_vis,
            basePosition=[0, 0, 0],
            linkMasses=[JOINT_LINK_KG, params.load_kg],
            linkCollisionShapeIndices=[-1, ball],
            linkVisualShapeIndices=[-1, load_vis],
            linkPositions=[[0, 0, 0], [0, 0, 0]],
            linkOrientations=[_bullet.IDENTITY_QUAT] * 2,
            linkInertialFramePositions=[[0, 0, 0], [0, 0, -L]],
            linkInertialFrameOrientations=[_bullet.IDENTITY_QUAT] * 2,
            linkParentIndices=[0, 1],
            linkJointTypes=[p.JOINT_REVOLUTE, p.JOINT_REVOLUTE],
            linkJointAxis=[[0, -1, 0], [1, 0, 0]],
            physicsClientId=cid,
        )
        p.changeDynamics(self.body, -1, localInertiaDiagonal=[ATTITUDE_HOLD_INERTIA] * 3, physicsClientId=cid)
        p.changeDynamics(self.body, 0, localInertiaDiagonal=[JOINT_LINK_INERTIA] * 3, physicsClientId=cid)
        _bullet.make_passive(cid, self.body, [0, 1])
        _bullet.no_collisions(cid, self.body)
        self.force = [0.0, 0.0, params.total_kg * G_MPS2]  # N, latched by ``command``

    def write(self, x: np.ndarray) -> None:
        """Set [p, v, η, η̇] (10); the body level and not turning."""
        cid, body = self.cid, self.body
        p.resetBasePositionAndOrientation(body, x[0:3].tolist(), _bullet.IDENTITY_QUAT, physicsClientId=cid)
        p.resetBaseVelocity(body, x[3:6].tolist(), [0.0, 0.0, 0.0], physicsClientId=cid)
        p.resetJointState(body, 0, float(x[6]), float(x[8]), physicsClientId=cid)
        p.resetJointState(body, 1, float(x[7]), float(x[9]), physicsClientId=cid)

    def read(self) -> list[float]:
        """[p, v, η, η̇] (10) as a list."""
        cid, body = self.cid, self.body
        pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        vel, _ = p.getBaseVelocity(body, physicsClientId=cid)
        (theta, dtheta, _, _), (phi, dphi, _, _) = p.getJointStates(body, (0, 1), physicsClientId=cid)
        return [*pos, *vel, theta, phi, dtheta, dphi]

    def command(self, u: np.ndarray) -> None:
        """Latch F = M (u + g e_z) (world frame = body frame: the attitude holds level)."""
        m = self.params.total_kg
        self.force[0] = m * float(u[0])
        self.force[1] = m * float(u[1])
        self.force[2] = m * (float(u[2]) + G_MPS2)

    def push(self) -> None:
        """Apply the latched force for the next physics step (PyBullet clears it after each)."""
        p.applyExternalForce(self.body, -1, self.force, _ORIGIN, p.LINK_FRAME, physicsClientId=self.cid)

    def tilt_rad(self) -> float:
        """Angle between the body's z axis and the world's (0 while the attitude holds)."""
        _, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        R = p.getMatrixFromQuaternion(orn)
        return math.acos(max(-1.0, min(1.0, R[8])))


class QuadrotorWorld(World):
    """The cargo-delivery plant: quadrotor with a suspended load, goal at the origin.

    Options: ``body_kg`` (0.5), ``load_kg`` (0.045), ``tether_m`` (0.62). A very heavy
    body (``body_kg=1e6``) pins the pivot and makes the load a fixed-pivot pendulum.
    """

    obs_names = tasks.CARGO_OBS
    obs_units = tasks.CARGO_UNITS
    cmd_names = tasks.CARGO_CMD
    cmd_units = ("m/s^2",) * 3
    cmd_lo = readonly(np.full(3, -tasks.QUADROTOR_ACCEL_MPS2))
    cmd_hi = readonly(np.full(3, tasks.QUADROTOR_ACCEL_MPS2))

    def __init__(
        self,
        *,
        physics_hz: float = 1000.0,
        gui: bool = False,
        body_kg: float = BODY_KG,
        load_kg: float = LOAD_KG,
        tether_m: float = TETHER_M,
    ) -> None:
        super().__init__(physics_hz=physics_hz, gui=gui)
        self.params = QuadrotorParams(body_kg=body_kg, load_kg=load_kg, tether_m=tether_m)
        self._cid = _bullet.connect(self.gui, self.physics_hz)
        self.quad = QuadrotorLoad(self._cid, self.params)
        self.reset(np.zeros(10))

    def _sample_start(self, rng: np.random.Generator) -> np.ndarray:
        return tasks.cargo.sample_start(rng, 1)[0]

    def _write(self, x: np.ndarray) -> None:
        self.quad.write(x)
        self.quad.command(np.zeros(3))

    def _read(self) -> np.ndarray:
        return np.array(self.quad.read())

    def _apply(self, u: np.ndarray) -> None:
        self.quad.command(u)

    def _advance(self, n: int) -> None:
        apply, step, frame = p.applyExternalForce, p.stepSimulation, p.LINK_FRAME
        body, force, cid = self.quad.body, self.quad.force, self._cid
        for _ in range(n):
            apply(body, -1, force, _ORIGIN, frame, physicsClientId=cid)
            step(physicsClientId=cid)

    def render_rgb(self, width: int = 320, height: int = 240) -> np.ndarray:
        return _bullet.camera_image(self._cid, self.quad.read()[0:3], width, height)

    def _disconnect(self) -> None:
        _bullet.disconnect(self._cid)
