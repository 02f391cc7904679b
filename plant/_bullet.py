"""PyBullet plumbing shared by the worlds: one physics client per world.

Every call passes ``physicsClientId`` explicitly, so several worlds (each with its
own DIRECT client) live in one process without touching each other. Only one GUI
client is possible per process (a PyBullet limit).
"""

from __future__ import annotations

import logging

import numpy as np
import pybullet as p

from plant.models import G_MPS2

log = logging.getLogger(__name__)

IDENTITY_QUAT = (0.0, 0.0, 0.0, 1.0)


def connect(gui: bool, physics_hz: float) -> int:
    """A fresh physics client with gravity ``-G_MPS2`` along z and a ``1/physics_hz`` step."""
    cid = p.connect(p.GUI if gui else p.DIRECT)
    if cid < 0:
        raise RuntimeError(f"pybullet.connect({'GUI' if gui else 'DIRECT'}) failed (only one GUI per process)")
    p.setGravity(0.0, 0.0, -G_MPS2, physicsClientId=cid)
    p.setTimeStep(1.0 / physics_hz, physicsClientId=cid)
    if gui:
        p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=cid)
    log.debug("pybullet client %d (%s) at %g Hz", cid, "GUI" if gui else "DIRECT", physics_hz)
    return cid


def disconnect(cid: int) -> None:
    try:
        p.disconnect(physicsClientId=cid)
    except p.error:  # already gone (e.g. the GUI window was closed)
        pass


def make_passive(cid: int, body: int, joints: list[int]) -> None:
    """No air damping on any link and no default velocity motors on ``joints``."""
    for link in range(-1, p.getNumJoints(body, physicsClientId=cid)):
        p.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
    if joints:
        p.setJointMotorControlArray(
            body, joints, p.VELOCITY_CONTROL, forces=[0.0] * len(joints), physicsClientId=cid
        )


def no_collisions(cid: int, body: int) -> None:
    """Take every link of ``body`` out of collision detection (the worlds have no contacts)."""
    for link in range(-1, p.getNumJoints(body, physicsClientId=cid)):
        p.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=cid)


def camera_image(
    cid: int,
    target: list[float],
    width: int = 320,
    height: int = 240,
    distance_m: float = 3.0,
    yaw_deg: float = 30.0,
    pitch_deg: float = -25.0,
) -> np.ndarray:
    """An RGB picture (height, width, 3) uint8 of the scene around ``target`` (works headless)."""
    view = p.computeViewMatrixFromYawPitchRoll(target, distance_m, yaw_deg, pitch_deg, 0.0, 2, physicsClientId=cid)
    proj = p.computeProjectionMatrixFOV(60.0, width / height, 0.05, 100.0, physicsClientId=cid)
    _, _, rgba, _, _ = p.getCameraImage(
        width, height, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=cid
    )
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
