"""The 3-D scene of a run in Foxglove's well-known schemas: bodies, tether and load, goal, landmarks.

One ``foxglove.SceneUpdate`` and one ``foxglove.FrameTransforms`` per plant tick, built
from the observation logged at that tick. Everything is drawn in the ``world`` frame
(z up, the goal at the origin, as in the PyBullet worlds); the transforms give each
moving body a frame of its own (``quadrotor``, ``load``, ``ground_robot``, ``quadruped``)
so that a 3-D panel can follow it.

The geometry is the built-in worlds' defaults, read from the plant package
(:func:`geometry`): the launcher builds every world with them. What the observation does
not hold is drawn, not guessed: the quadruped's state is its hip angles and its planar
position, so its body is drawn level, facing +x, at its standing height, with each leg
a straight line at its logged hip angle (knees are passive and not observed).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

WORLD_FRAME = "world"
SCENE_TASKS = ("cargo", "ground", "rendezvous", "quadruped")  # the tasks this module draws a 3-D scene of

# Drawing choices (not physics): sizes of markers that have no body in the worlds.
GOAL_MARKER_M = 0.10  # diameter of the goal sphere
LANDMARK_POST_M = (0.06, 0.30)  # diameter, height: the quadruped world's visual posts
TETHER_THICKNESS_M = 0.006
LEG_THICKNESS_M = 0.015

_BODY = (0.2, 0.3, 0.8, 1.0)
_LOAD = (0.9, 0.5, 0.1, 1.0)
_TETHER = (0.1, 0.1, 0.1, 1.0)
_GROUND = (0.3, 0.7, 0.3, 1.0)
_GOAL = (0.1, 0.8, 0.2, 0.35)
_TEXT = (1.0, 1.0, 1.0, 1.0)
_IDENTITY = (0.0, 0.0, 0.0, 1.0)


def geometry(task: str) -> dict | None:
    """The run-independent geometry of ``task``'s world (SI units), or None for a task without a scene.

    Taken by import from the plant package's constants and parameter classes, so that it
    follows them: tether length, load and body sizes (``plant.quadrotor.QuadrotorParams``),
    the ground robot's deck (``plant.ground.GroundParams``), the quadruped's body and legs
    (``plant.quadruped.SpringDogConfig``), its landmarks and the composite task's target
    (``plant.quadruped_tasks``). A task that declares its own ``scene`` (``plant.tasks.Task``)
    gets ``{"declared_scene": "module:function"}``: :func:`tick` draws it with that function.
    """
    if task not in SCENE_TASKS:
        declared = _declared_scene(task)
        return {"declared_scene": declared} if declared else None
    if task in ("cargo", "rendezvous"):
        from plant.quadrotor import QuadrotorParams

        q = QuadrotorParams()
        geo = {"tether_m": q.tether_m, "load_radius_m": q.load_radius_m,
               "body_half_extents_m": list(q.body_half_extents_m), "goal_m": [0.0, 0.0, 0.0]}
        if task == "rendezvous":
            geo.update(_ground_geometry())
            del geo["goal_m"]  # the goal is the ground robot's hand-over point, which moves
        return geo
    if task == "ground":
        return {**_ground_geometry(), "goal_m": [0.0, 0.0, 0.0]}
    if task == "quadruped":
        from plant.quadruped import DEFAULT_LANDMARKS_M, LANDMARK_RGBA, LEG_WIDTH_M, SpringDogConfig
        from plant.quadruped_tasks import COMPOSITE_WEIGHTS, composite_task

        c = SpringDogConfig()
        bx, by, bz = c.body_size_m
        return {
            "body_size_m": [bx, by, bz],
            "leg_m": c.leg_m,
            "foot_radius_m": c.foot_radius_m,
            "hip_splay_rad": c.hip_splay_rad,
            # hip joints in the body frame, legs fl, fr, hl, hr (as plant.quadruped.spring_dog_urdf)
            "hips_m": [[sx * (bx / 2 - 0.03), sy * (by / 2 + LEG_WIDTH_M / 2 + 0.002), 0.0]
                       for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1))],
            "stand_height_m": c.leg_m * math.cos(c.hip_splay_rad) + c.foot_radius_m,
            "landmarks_m": [list(map(float, lm)) for lm in DEFAULT_LANDMARKS_M],
            "landmark_rgba": [list(rgba) for rgba in LANDMARK_RGBA],
            "composite_weights": list(COMPOSITE_WEIGHTS),
            "goal_m": [float(v) for v in composite_task().target_m] + [0.0],
        }
    return None


def observation_names(task: str) -> tuple[str, ...]:
    """The observation the scene of ``task`` is drawn from (its declaration's ``obs_names``)."""
    from plant.registry import get_task

    return get_task(task).obs_names


def _ground_geometry() -> dict:
    from plant.ground import GroundParams

    g = GroundParams()
    return {"deck_half_extents_m": list(g.deck_half_extents_m), "handover_z_m": g.handover_z_m}


# -- primitives -----------------------------------------------------------------------


def _v3(xyz) -> Vector3:
    return Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _pose(xyz, quat=_IDENTITY) -> Pose:
    return Pose(position=_v3(xyz), orientation=Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3]))


def _color(rgba) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _entity(ts: Timestamp, ident: str, **primitives) -> SceneEntity:
    return SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id=ident, **primitives)


def _cube(ts, ident, center, size, rgba) -> SceneEntity:
    return _entity(ts, ident, cubes=[CubePrimitive(pose=_pose(center), size=_v3(size), color=_color(rgba))])


def _sphere(ts, ident, center, diameter, rgba) -> SceneEntity:
    return _entity(ts, ident, spheres=[SpherePrimitive(pose=_pose(center), size=_v3([diameter] * 3),
                                                       color=_color(rgba))])


def _line(ts, ident, points, thickness, rgba) -> SceneEntity:
    return _entity(ts, ident, lines=[LinePrimitive(
        type=LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)), thickness=thickness, scale_invariant=False,
        points=[Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points], color=_color(rgba))])


def _label(ts, ident, at, text) -> SceneEntity:
    return _entity(ts, ident, texts=[TextPrimitive(pose=_pose(at), billboard=True, font_size=14.0,
                                                   scale_invariant=True, color=_color(_TEXT), text=text)])


def _goal(ts, at) -> list[SceneEntity]:
    top = (at[0], at[1], at[2] + GOAL_MARKER_M)
    return [_sphere(ts, "goal", at, GOAL_MARKER_M, _GOAL), _label(ts, "goal_label", top, "goal")]


# -- the worlds -----------------------------------------------------------------------
# Each takes the geometry and one observation (a name -> value mapping) and returns the
# entities and the frames (name -> position) of that tick.


def load_position(geo: dict, x: dict) -> np.ndarray:
    """Where the load hangs: p + L (sinθ cosφ, sinφ, −cosθ cosφ) (``plant.quadrotor``'s joint convention)."""
    th, ph = x["theta"], x["phi"]
    p = np.array([x["px"], x["py"], x["pz"]])
    return p + geo["tether_m"] * np.array([math.sin(th) * math.cos(ph), math.sin(ph), -math.cos(th) * math.cos(ph)])


def _quadrotor(ts, geo, x) -> tuple[list[SceneEntity], dict]:
    body = np.array([x["px"], x["py"], x["pz"]])
    load = load_position(geo, x)
    entities = [
        _cube(ts, "quadrotor", body, [2 * h for h in geo["body_half_extents_m"]], _BODY),
        _line(ts, "tether", [body, load], TETHER_THICKNESS_M, _TETHER),
        _sphere(ts, "load", load, 2 * geo["load_radius_m"], _LOAD),
    ]
    return entities, {"quadrotor": body, "load": load}


def _deck(ts, geo, gx, gy) -> tuple[list[SceneEntity], dict]:
    half = geo["deck_half_extents_m"]
    top = np.array([gx, gy, geo["handover_z_m"]])  # the hand-over point: the deck's top centre
    center = top - np.array([0.0, 0.0, half[2]])
    return [_cube(ts, "ground_robot", center, [2 * h for h in half], _GROUND)], {"ground_robot": top}


def _cargo(ts, geo, x):
    entities, frames = _quadrotor(ts, geo, x)
    return entities + _goal(ts, geo["goal_m"]), frames


def _ground(ts, geo, x):
    entities, frames = _deck(ts, geo, x["px"], x["py"])
    return entities + _goal(ts, geo["goal_m"]), frames


def _rendezvous(ts, geo, x):
    quad, frames = _quadrotor(ts, geo, x)
    deck, deck_frames = _deck(ts, geo, x["gx"], x["gy"])
    handover = np.array([x["gx"], x["gy"], x["gz"]])
    gap = [frames["load"], handover]
    entities = quad + deck + [
        _sphere(ts, "handover", handover, GOAL_MARKER_M / 2, _GOAL),
        _line(ts, "load_to_handover", gap, TETHER_THICKNESS_M / 2, _GOAL),
    ]
    return entities, {**frames, **deck_frames}


def _quadruped(ts, geo, x):
    bx, by, bz = geo["body_size_m"]
    h = geo["stand_height_m"]
    body = np.array([x["p_x_m"], x["p_y_m"], h])
    entities = [_cube(ts, "quadruped", body, [bx, by, bz], _BODY)]
    for leg, hip in zip(("fl", "fr", "hl", "hr"), geo["hips_m"]):
        # θ = 0 is the splayed neutral pose (front feet ahead, hind feet behind); θ > 0 swings the foot forward
        front = leg[0] == "f"
        alpha = x[f"theta_hip_{leg}_rad"] + (geo["hip_splay_rad"] if front else -geo["hip_splay_rad"])
        top = body + np.array(hip)
        foot = top + geo["leg_m"] * np.array([math.sin(alpha), 0.0, -math.cos(alpha)])
        entities.append(_line(ts, f"leg_{leg}", [top, foot], LEG_THICKNESS_M, _BODY))
    d, height = LANDMARK_POST_M
    for i, ((lx, ly), rgba) in enumerate(zip(geo["landmarks_m"], geo["landmark_rgba"])):
        post = CylinderPrimitive(pose=_pose((lx, ly, height / 2)), size=_v3((d, d, height)), color=_color(rgba))
        entities.append(_entity(ts, f"landmark_{i + 1}", cylinders=[post]))
        entities.append(_label(ts, f"landmark_{i + 1}_label", (lx, ly, height + 0.05), f"landmark {i + 1}"))
    return entities + _goal(ts, geo["goal_m"]), {"quadruped": body}


_BUILDERS: dict[str, Callable] = {"cargo": _cargo, "ground": _ground, "rendezvous": _rendezvous,
                                  "quadruped": _quadruped}


def timestamp(ns: int) -> Timestamp:
    return Timestamp(sec=int(ns // 1_000_000_000), nsec=int(ns % 1_000_000_000))


def tick(task: str, geo: dict, x: dict, log_time_ns: int) -> tuple[SceneUpdate, FrameTransforms]:
    """The scene and the frames of one tick, stamped ``log_time_ns``."""
    ts = timestamp(log_time_ns)
    if "declared_scene" in geo:
        entities, frames = _shapes(ts, _scene_function(geo["declared_scene"])(x))
    else:
        entities, frames = _BUILDERS[task](ts, geo, x)
    transforms = [FrameTransform(timestamp=ts, parent_frame_id=WORLD_FRAME, child_frame_id=name,
                                 translation=_v3(at), rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
                  for name, at in frames.items()]
    return SceneUpdate(entities=entities), FrameTransforms(transforms=transforms)


# -- a task's own scene ---------------------------------------------------------------
# A task declared elsewhere draws its scene as plain data (its module needs no Foxglove): a
# list of shapes, each a dict with an ``id`` and one ``kind``:
#   {"id": "trolley", "kind": "cube", "at": [x, y, z], "size": [sx, sy, sz], "rgba": [r, g, b, a]}
#   {"id": "load", "kind": "sphere", "at": [x, y, z], "diameter": d, "rgba": [...]}
#   {"id": "rope", "kind": "line", "points": [[x, y, z], ...], "thickness": t, "rgba": [...]}
#   {"id": "goal_label", "kind": "text", "at": [x, y, z], "text": "goal"}
# in m, in the world frame; ``rgba`` defaults to grey. Cubes and spheres are also frames, by id.

_GREY = (0.6, 0.6, 0.6, 1.0)
SHAPE_KINDS = ("cube", "sphere", "line", "text")


def _declared_scene(task) -> str | None:
    from plant.registry import get_task
    from plant.tasks import TaskError

    try:
        return get_task(task).scene
    except TaskError:
        return None


def _scene_function(spec: str):
    from plant.registry import import_named

    return import_named(spec, f"scene {spec!r}")


def _shapes(ts: Timestamp, shapes) -> tuple[list[SceneEntity], dict]:
    """Entities and frames from a task's shapes (see above); ValueError naming a bad one."""
    entities, frames = [], {}
    for shape in shapes:
        ident, kind = shape.get("id"), shape.get("kind")
        rgba = shape.get("rgba", _GREY)
        try:
            if kind == "cube":
                entities.append(_cube(ts, ident, shape["at"], shape["size"], rgba))
                frames[ident] = shape["at"]
            elif kind == "sphere":
                entities.append(_sphere(ts, ident, shape["at"], float(shape["diameter"]), rgba))
                frames[ident] = shape["at"]
            elif kind == "line":
                entities.append(_line(ts, ident, shape["points"], float(shape.get("thickness", 0.01)), rgba))
            elif kind == "text":
                entities.append(_label(ts, ident, shape["at"], str(shape["text"])))
            else:
                raise ValueError(f"kind={kind!r}: expected one of {', '.join(SHAPE_KINDS)}")
        except (KeyError, TypeError, IndexError, ValueError) as exc:
            why = f"no {exc.args[0]!r}" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"scene shape {ident!r} ({kind}): {why}") from None
    return entities, frames
