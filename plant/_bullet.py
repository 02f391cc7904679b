"""PyBullet plumbing shared by the worlds: one physics client per world.

Every call passes ``physicsClientId`` explicitly, so several worlds (each with its
own DIRECT client) live in one process without touching each other. Only one GUI
client is possible per process (a PyBullet limit).

Every module of ours imports PyBullet from here (``from plant._bullet import pybullet as
p``), never directly: PyBullet's C code prints a build banner ("pybullet build time: ...")
when it is first imported, and :func:`import_quietly` keeps it off the terminal, so a
command prints only its own lines.
"""

from __future__ import annotations

import logging
import os
import sys

import numpy as np

from plant.models import G_MPS2

log = logging.getLogger(__name__)


def _flush_c_stdio() -> None:
    """Flush the C library's stdio buffers (where a banner sits when stdout is a pipe or a file)."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library to ask (not on Linux / macOS)
        pass


def import_quietly():
    """The ``pybullet`` module, imported with file descriptors 1 and 2 on /dev/null.

    The banner is written by PyBullet's C code (to standard error in the wheels we use,
    to standard output in some builds), which Python's ``sys.stdout`` / ``sys.stderr`` do
    not see, so the descriptors themselves are redirected for the import and restored
    after it; the C library's buffers are flushed into /dev/null first, or a banner
    buffered for a pipe would come out later on the real stream. A failed import still
    raises (its message is Python's, printed after the descriptors are back). Anything else
    written to those descriptors during the import (another thread's print) is lost: this
    runs once, when the first world module is imported. Imported already, it is returned."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    for stream in (sys.stdout, sys.stderr):  # Python's own buffered lines go out before the descriptors move
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):  # no such stream, or closed
            pass
    saved = {}
    try:
        for fd in (1, 2):
            try:
                saved[fd] = os.dup(fd)
            except OSError:  # not open: nothing to keep quiet there
                pass
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            for fd in saved:
                os.dup2(null, fd)
        finally:
            os.close(null)
        import pybullet
    finally:
        _flush_c_stdio()
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
    return pybullet


pybullet = import_quietly()
p = pybullet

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
