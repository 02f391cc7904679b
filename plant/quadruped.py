"""Spring-Dog-like quadruped world (LMDP paper, Section IV-A).

The paper's robot ("Spring Dog") has one active hip joint and one passive knee
joint per leg and a pan/tilt camera head. A central pattern generator (CPG) of
modified Hopf oscillators drives the hips; the learner only adds an offset:

    θ_hip,d = u + θ_CPG                                            (eq. 23)

and sees the state x = [θ_hip (4), p (2)]: the hip angles and the planar position
of the body. Three landmarks stand in front of the robot.

This module builds that world in PyBullet:

* :func:`spring_dog_urdf` generates the robot's URDF (body, pan/tilt head, four legs
  with a position-controlled hip and a passive spring-damper knee each);
* :class:`HopfCPG` is the CPG producing θ_CPG (pure Python/numpy, no physics);
* :class:`QuadrupedWorld` is the plant (:class:`plant.world.World`);
* :class:`SpringDogEnv` is the same world as a Gymnasium environment
  (registered as ``hil/SpringDog-v0``).

Conventions (world frame: x forward at the start, y left, z up):

* Legs are ordered ``fl, fr, hl, hr`` (front-left, front-right, hind-left,
  hind-right) everywhere: observations, commands, CPG oscillators.
* A hip angle θ is positive when the foot swings forward. θ = 0 is the leg's
  *neutral* pose, splayed by ``hip_splay_rad`` (0.45 rad): front feet ahead of their
  hips, hind feet behind, like a sawhorse.
* A knee angle is 0 with the leg straight (its lower joint limit, a hard stop) and
  positive when the shank folds backwards; a linear spring-damper
  τ = -k (q - q_rest) - c q̇ pulls it back, applied as a torque at every physics step.
  A foot dragged forward in swing folds its knee and lifts (a ratchet).
* The heading ψ is the body's yaw about +z, 0 when facing +x, positive
  counter-clockwise (a left turn).

Gait and steering (``tests/plant/test_quadruped.py`` checks both; the figures are in
``docs/decisions/2026-12-17-quadruped-turn-pattern.md``): under u = 0 the CPG trots (by
default at 1 Hz, duty factor 0.6, amplitude 0.4 rad) and walks the robot straight ahead,
at least half as fast as a trot whose stance feet never slip. Offsets steer it: the *turn
pattern* u = s·[+1, -1, -1, +1] (front-left and hind-right feet forward, the other
diagonal back) turns it left for s > 0 and right for s < 0, the faster the larger |s|.
Why: a splayed leg's stride is longest when its sweep is centred under the hip, so
moving the front-right and hind-left sweeps towards vertical (and the other two
away) lengthens the right side's strides and shortens the left's. With sagittal legs
and point feet a heading change needs the feet to slip, so the turning rate depends
on PyBullet's friction model, and through it on the heading relative to the world
axes (its friction directions are fixed in the world).

Physics rate: the knee and head springs are explicit torques, stable for
``physics_hz`` >= :meth:`QuadrupedWorld.min_physics_hz` (computed from their stiffness,
damping and inertia); the tests walk the gait at 240 Hz and 1 kHz.

Why one module: the URDF, the CPG and the world are one robot, built from one
:class:`SpringDogConfig` and one :class:`HopfConfig`: the hip limits behind
:data:`U_MAX_RAD`, the spring torques the world applies at every step and the physics rate
they need all come from the parameters the URDF and the CPG are made of.
"""

from __future__ import annotations

import logging
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from plant.envs import RENDER_MODES, WorldEnv
from plant.quadruped_tasks import (CMD_NAMES, CMD_UNITS, DEFAULT_LANDMARKS_M, LEGS, OBS_NAMES, OBS_UNITS,  # noqa: F401
                                   U_MAX_RAD)
from plant.world import World, readonly

log = logging.getLogger(__name__)

# u = s * TURN_PATTERN turns the robot left for s > 0 (see the module docstring).
TURN_PATTERN = (1.0, -1.0, -1.0, 1.0)

LANDMARK_RGBA = ((0.1, 0.7, 0.1, 1.0), (0.1, 0.2, 0.9, 1.0), (0.9, 0.1, 0.1, 1.0))


def _positive(owner: str, name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name}={value!r}: expected a finite number > 0") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{owner}.{name}={value!r}: expected a finite number > 0")
    return v


# --------------------------------------------------------------------------- CPG


@dataclass(frozen=True)
class HopfConfig:
    """Parameters of the modified Hopf oscillator CPG (:class:`HopfCPG`).

    amplitude_rad:  hip swing amplitude A (θ_CPG,i = A·x_i, x_i on a near-unit cycle).
    gait_hz:        stride frequency f (one stance plus one swing), Hz.
    duty_factor:    stance fraction β of the stride, 0 < β < 1.
    alpha:          convergence rate α to the limit cycle, 1/s.
    b:              steepness of the stance/swing frequency switch.
    coupling:       gain k of the trot coupling matrix :data:`TROT_COUPLING`, 1/s.
    """

    amplitude_rad: float = 0.4
    gait_hz: float = 1.0
    duty_factor: float = 0.6
    alpha: float = 10.0
    b: float = 20.0
    coupling: float = 0.5

    def __post_init__(self) -> None:
        for name in ("amplitude_rad", "gait_hz", "alpha", "b"):
            _positive("HopfConfig", name, getattr(self, name))
        if not (isinstance(self.duty_factor, (int, float)) and 0 < self.duty_factor < 1):
            raise ValueError(f"HopfConfig.duty_factor={self.duty_factor!r}: expected 0 < β < 1")
        if not (isinstance(self.coupling, (int, float)) and math.isfinite(self.coupling)):
            raise ValueError(f"HopfConfig.coupling={self.coupling!r}: expected a finite number")

    @property
    def omega_stance(self) -> float:
        """ω_stance = π f / β (rad/s): half a cycle in the stance time β/f."""
        return math.pi * self.gait_hz / self.duty_factor

    @property
    def omega_swing(self) -> float:
        """ω_swing = π f / (1 - β) (rad/s), so that ω_stance = (1 - β)/β · ω_swing."""
        return math.pi * self.gait_hz / (1.0 - self.duty_factor)


# Trot: diagonal legs (fl, hr) and (fr, hl) in phase, the two pairs in anti-phase
# (Righetti and Ijspeert's trot matrix, legs ordered fl, fr, hl, hr).
TROT_COUPLING = (
    (0.0, -1.0, -1.0, 1.0),
    (-1.0, 0.0, 1.0, -1.0),
    (-1.0, 1.0, 0.0, -1.0),
    (1.0, -1.0, -1.0, 0.0),
)
_SETTLE_CYCLES = 5


class HopfCPG:
    """Four coupled modified Hopf oscillators, one per hip, giving θ_CPG of eq. (23).

    The paper uses "the modified Hopf oscillator [21]" without printing it; this is
    the form of Righetti and Ijspeert's quadruped pattern generators, with μ = 1:

        ẋ_i = α (μ - r_i²) x_i - ω_i y_i
        ẏ_i = α (μ - r_i²) y_i + ω_i x_i + k Σ_j K_ij y_j
        ω_i = ω_stance / (exp(-b y_i) + 1) + ω_swing / (exp(b y_i) + 1)

    with r_i² = x_i² + y_i² and K = :data:`TROT_COUPLING`. An oscillator runs at
    ω_stance while y_i > 0, when x_i falls from +1 to -1 (the foot moves backwards:
    stance), and at ω_swing while y_i < 0 (swing), so β sets the stance share of
    the stride. The output is θ_CPG,i = A x_i.

    The CPG has no sensory input, so it is integrated on its own with explicit Euler
    at a fixed step ``dt_s`` (the world's physics step). :meth:`reset` puts it on its
    steady trot: the state reached after ``_SETTLE_CYCLES`` strides from fl and hr
    at (1, 0) (start of stance) and fr and hl half a stride later, computed once.
    """

    def __init__(self, config: HopfConfig | None = None, dt_s: float = 1e-3) -> None:
        self.config = config or HopfConfig()
        self.dt_s = _positive("HopfCPG", "dt_s", dt_s)
        c = self.config
        if c.alpha * self.dt_s > 0.5 or max(c.omega_stance, c.omega_swing) * self.dt_s > 0.5:
            raise ValueError(
                f"HopfCPG.dt_s={dt_s!r}: too coarse for alpha={c.alpha} and ω up to "
                f"{max(c.omega_stance, c.omega_swing):.3g} rad/s (need α·dt and ω·dt <= 0.5)"
            )
        steps_per_stride = 1.0 / (c.gait_hz * self.dt_s)
        # Half a stride of one uncoupled oscillator from (1, 0) gives fr and hl's start ...
        self._k = ((0.0,) * 4,) * 4
        self._x, self._y = [1.0] * 4, [0.0] * 4
        for _ in range(round(steps_per_stride / 2)):
            self.step()
        self._x = [1.0, self._x[1], self._x[2], 1.0]
        self._y = [0.0, self._y[1], self._y[2], 0.0]
        # ... then the coupled CPG settles onto its steady trot.
        self._k = tuple(tuple(c.coupling * v for v in row) for row in TROT_COUPLING)
        for _ in range(round(_SETTLE_CYCLES * steps_per_stride)):
            self.step()
        self._start = (tuple(self._x), tuple(self._y))

    def reset(self) -> None:
        """Back to the steady-trot start state (same state every time)."""
        self._x, self._y = list(self._start[0]), list(self._start[1])

    @property
    def state(self) -> np.ndarray:
        """The oscillator states, shape (4, 2): (x_i, y_i) per leg."""
        return np.column_stack([self._x, self._y])

    @property
    def theta_rad(self) -> np.ndarray:
        """θ_CPG (4,), rad: the hip angles the CPG asks for now."""
        return self.config.amplitude_rad * np.array(self._x)

    def step(self) -> list[float]:
        """Advance by one ``dt_s`` (explicit Euler); return the new θ_CPG as a list.

        Plain floats: numpy's per-call overhead would dominate for four oscillators
        updated at the physics rate.
        """
        c, dt, kk = self.config, self.dt_s, self._k
        alpha, b, w_st, w_sw, amp = c.alpha, c.b, c.omega_stance, c.omega_swing, c.amplitude_rad
        x, y = self._x, self._y
        nx, ny = [0.0] * 4, [0.0] * 4
        for i in range(4):
            xi, yi = x[i], y[i]
            radial = alpha * (1.0 - xi * xi - yi * yi)
            e = math.exp(min(50.0, max(-50.0, -b * yi)))  # exp(-b y): stance weight 1/(e+1)
            omega = (w_st + w_sw * e) / (e + 1.0)
            k = kk[i]
            coupling = k[0] * y[0] + k[1] * y[1] + k[2] * y[2] + k[3] * y[3]
            nx[i] = xi + dt * (radial * xi - omega * yi)
            ny[i] = yi + dt * (radial * yi + omega * xi + coupling)
        self._x, self._y = nx, ny
        return [amp * v for v in nx]


# -------------------------------------------------------------------------- robot


@dataclass(frozen=True)
class SpringDogConfig:
    """Geometry, masses and actuators of the generated robot (SI units).

    A small (1.7 kg, 24 cm long, 20 cm wide) quadruped like the Spring Dog; the paper
    gives no dimensions. Hips are position servos (PyBullet POSITION_CONTROL with the
    gains and torque limit below); knees are passive spring-dampers; the head's pan
    and tilt joints are held at 0 by a PD torque (the paper's camera module, whose
    images are not simulated, would aim them).
    """

    body_size_m: tuple[float, float, float] = (0.24, 0.20, 0.04)
    body_mass_kg: float = 0.9
    head_mass_kg: float = 0.08
    thigh_length_m: float = 0.05
    thigh_mass_kg: float = 0.08
    shank_length_m: float = 0.05
    shank_mass_kg: float = 0.10
    foot_radius_m: float = 0.01
    foot_friction: float = 1.0
    hip_splay_rad: float = 0.45
    hip_max_torque_nm: float = 3.0
    hip_position_gain: float = 0.3
    hip_velocity_gain: float = 1.0
    hip_limit_rad: float = 1.2
    knee_limit_rad: float = 1.2
    knee_stiffness_nm_per_rad: float = 1.0
    knee_damping_nms_per_rad: float = 0.01
    knee_rest_rad: float = 0.0
    head_stiffness_nm_per_rad: float = 0.5
    head_damping_nms_per_rad: float = 0.005

    def __post_init__(self) -> None:
        if len(self.body_size_m) != 3:
            raise ValueError(f"SpringDogConfig.body_size_m={self.body_size_m!r}: expected (x, y, z) in m")
        for i, v in enumerate(self.body_size_m):
            _positive("SpringDogConfig", f"body_size_m[{i}]", v)
        for name in (
            "body_mass_kg", "head_mass_kg", "thigh_length_m", "thigh_mass_kg", "shank_length_m",
            "shank_mass_kg", "foot_radius_m", "foot_friction", "hip_max_torque_nm", "hip_position_gain",
            "hip_velocity_gain", "hip_limit_rad", "knee_limit_rad", "knee_stiffness_nm_per_rad",
            "knee_damping_nms_per_rad", "head_stiffness_nm_per_rad", "head_damping_nms_per_rad",
        ):
            _positive("SpringDogConfig", name, getattr(self, name))
        if not (math.isfinite(self.hip_splay_rad) and 0 <= self.hip_splay_rad < 1.0):
            raise ValueError(f"SpringDogConfig.hip_splay_rad={self.hip_splay_rad!r}: expected 0 <= splay < 1 rad")
        if not (math.isfinite(self.knee_rest_rad) and abs(self.knee_rest_rad) < self.knee_limit_rad):
            raise ValueError(
                f"SpringDogConfig.knee_rest_rad={self.knee_rest_rad!r}: expected |q_rest| < knee_limit_rad"
            )

    @property
    def leg_m(self) -> float:
        return self.thigh_length_m + self.shank_length_m


LEG_WIDTH_M = 0.02
HEAD_SIZE_M = (0.06, 0.06, 0.04)
NECK_SIZE_M = (0.02, 0.02, 0.03)
NECK_MASS_KG = 0.01


def _box_inertia(m: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (m * (sy * sy + sz * sz) / 12.0, m * (sx * sx + sz * sz) / 12.0, m * (sx * sx + sy * sy) / 12.0)


def _link(name: str, mass: float, size: tuple[float, float, float], origin_z: float, extra: str = "") -> str:
    """A box link centred ``origin_z`` below its joint; it collides only through ``extra``."""
    ixx, iyy, izz = _box_inertia(mass, *size)
    sx, sy, sz = size
    return f"""
  <link name="{name}">
    <inertial><origin xyz="0 0 {origin_z}"/><mass value="{mass}"/>
      <inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{izz:.9g}"/></inertial>
    <visual><origin xyz="0 0 {origin_z}"/><geometry><box size="{sx} {sy} {sz}"/></geometry></visual>{extra}
  </link>"""


def spring_dog_urdf(config: SpringDogConfig | None = None) -> str:
    """The URDF text of the robot: body, pan/tilt head, 4 × (hip, thigh, knee, shank, foot).

    Joints: ``head_pan`` (z), ``head_tilt`` (-y), then per leg ``hip_<leg>`` (axis -y,
    positive = foot forward, zero pose splayed by ``hip_splay_rad``) and ``knee_<leg>``
    (axis +y, limits [0, knee_limit_rad], positive = shank folds backwards). Only the
    body, the head and the spherical feet collide (self-collision is off).
    """
    c = config or SpringDogConfig()
    bx, by, bz = c.body_size_m
    bixx, biyy, bizz = _box_inertia(c.body_mass_kg, bx, by, bz)
    hx, hy, hz = HEAD_SIZE_M
    parts = [
        '<?xml version="1.0"?>\n<robot name="spring_dog">',
        f"""
  <link name="body">
    <inertial><origin xyz="0 0 0"/><mass value="{c.body_mass_kg}"/>
      <inertia ixx="{bixx:.9g}" ixy="0" ixz="0" iyy="{biyy:.9g}" iyz="0" izz="{bizz:.9g}"/></inertial>
    <visual><geometry><box size="{bx} {by} {bz}"/></geometry></visual>
    <collision><geometry><box size="{bx} {by} {bz}"/></geometry></collision>
  </link>""",
        _link("neck", NECK_MASS_KG, NECK_SIZE_M, NECK_SIZE_M[2] / 2),
        _link(
            "head", c.head_mass_kg, HEAD_SIZE_M, 0.0,
            f'\n    <collision><geometry><box size="{hx} {hy} {hz}"/></geometry></collision>',
        ),
        f"""
  <joint name="head_pan" type="continuous"><parent link="body"/><child link="neck"/>
    <origin xyz="{bx / 2 - 0.02} 0 {bz / 2}"/><axis xyz="0 0 1"/></joint>
  <joint name="head_tilt" type="continuous"><parent link="neck"/><child link="head"/>
    <origin xyz="0.02 0 {NECK_SIZE_M[2] + hz / 2}"/><axis xyz="0 -1 0"/></joint>""",
    ]
    half_x, half_y = bx / 2 - 0.03, by / 2 + LEG_WIDTH_M / 2 + 0.002
    for leg in LEGS:
        front = leg[0] == "f"
        sx = half_x if front else -half_x
        sy = half_y if leg[1] == "l" else -half_y
        splay = -c.hip_splay_rad if front else c.hip_splay_rad  # rotation about +y: -a puts the foot forward
        foot = f"""
    <collision><origin xyz="0 0 {-c.shank_length_m}"/>
      <geometry><sphere radius="{c.foot_radius_m}"/></geometry></collision>
    <visual><origin xyz="0 0 {-c.shank_length_m}"/>
      <geometry><sphere radius="{c.foot_radius_m}"/></geometry></visual>
    <contact><lateral_friction value="{c.foot_friction}"/></contact>"""
        thigh = (LEG_WIDTH_M, LEG_WIDTH_M, c.thigh_length_m)
        parts.append(_link(f"thigh_{leg}", c.thigh_mass_kg, thigh, -c.thigh_length_m / 2))
        parts.append(
            _link(
                f"shank_{leg}", c.shank_mass_kg, (0.8 * LEG_WIDTH_M, 0.8 * LEG_WIDTH_M, c.shank_length_m),
                -c.shank_length_m / 2, foot,
            )
        )
        parts.append(f"""
  <joint name="hip_{leg}" type="revolute"><parent link="body"/><child link="thigh_{leg}"/>
    <origin xyz="{sx} {sy} 0" rpy="0 {splay} 0"/><axis xyz="0 -1 0"/>
    <limit lower="{-c.hip_limit_rad}" upper="{c.hip_limit_rad}" effort="{c.hip_max_torque_nm}" velocity="20"/></joint>
  <joint name="knee_{leg}" type="revolute"><parent link="thigh_{leg}"/><child link="shank_{leg}"/>
    <origin xyz="0 0 {-c.thigh_length_m}"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="{c.knee_limit_rad}" effort="100" velocity="50"/></joint>""")
    parts.append("\n</robot>\n")
    return "".join(parts)


def _urdf_file(text: str) -> tuple[tempfile.TemporaryDirectory, str]:
    """``text`` as a URDF file in a folder of its own (PyBullet's ``loadURDF`` reads files
    only): the folder and the file's path. The world removes the folder when it closes
    (and the folder's finaliser at exit if it was never closed), so no run leaves one in the
    temp dir; one file per world, because every reset loads it again."""
    folder = tempfile.TemporaryDirectory(prefix="hil_spring_dog_")
    path = Path(folder.name) / "spring_dog.urdf"
    path.write_text(text)
    return folder, str(path)


def _knee_inertia_kgm2(c: SpringDogConfig) -> float:
    """Moment of inertia of a shank about its knee axis (its box link)."""
    w, ls, m = 0.8 * LEG_WIDTH_M, c.shank_length_m, c.shank_mass_kg
    return m * (w * w + ls * ls) / 12.0 + m * (ls / 2) ** 2


def _head_inertia_kgm2(c: SpringDogConfig) -> float:
    """The smaller of the head's moments of inertia about its tilt and pan axes."""
    ixx, iyy, izz = _box_inertia(c.head_mass_kg, *HEAD_SIZE_M)
    return min(iyy, izz)


# -------------------------------------------------------------------------- world


class QuadrupedWorld(World):
    """The Spring-Dog-like quadruped in its own PyBullet physics client.

    Observation x = [θ_hip (4), p (2)] (:data:`OBS_NAMES`: ``theta_hip_<leg>_rad`` in
    rad, then ``p_x_m``, ``p_y_m``: the body's position in m). Command u = hip offsets
    (:data:`CMD_NAMES`, rad, legs ``fl, fr, hl, hr``), bounded by |u_i| <= ``u_max_rad``
    (default 0.35 rad), clipped and flagged. The hip servos track θ_hip,d = u + θ_CPG
    (eq. 23); the CPG (:class:`HopfCPG`) and the knee and head springs are updated at
    every physics step; the command is held for the whole ``dt_s`` of a ``step``.
    ``failsafe_command()`` is u = 0: the CPG alone, which walks straight ahead.

    Start states: ``reset(state)`` puts the robot at p = state[4:6], facing +x, with its
    hips at state[0:4] (|θ| <= ``hip_limit_rad``) and the CPG at its steady-trot start;
    ``reset(seed=s)`` starts at the origin with hips at θ_CPG, perturbed by up to
    ``start_pos_noise_m`` per axis in position and ``start_yaw_noise_rad`` in heading
    (uniform, drawn from ``s``; the heading is not part of x); ``reset()`` without a
    seed draws a fresh random start, as the other worlds do. Every reset rebuilds the
    simulation, so equal starts and commands give bit-identical runs.

    Options: ``u_max_rad``, ``landmarks_m`` (default :data:`DEFAULT_LANDMARKS_M`, shown
    as coloured posts without collision shapes), ``robot`` (:class:`SpringDogConfig`),
    ``cpg`` (:class:`HopfConfig`), ``start_yaw_noise_rad`` (0.05), ``start_pos_noise_m``
    (0.02), ``solver_iterations`` (PyBullet's PGS iterations per step; default 20 at
    physics_hz >= 500, else 30: with fewer the feet slip more and the walk slows, the more
    so the coarser the step; docs/decisions/2026-12-17-quadruped-solver-iterations.md).
    """

    obs_names = OBS_NAMES
    obs_units = OBS_UNITS
    cmd_names = CMD_NAMES
    cmd_units = CMD_UNITS

    def __init__(
        self,
        *,
        physics_hz: float = 1000.0,
        gui: bool = False,
        u_max_rad: float = U_MAX_RAD,
        landmarks_m: Any = DEFAULT_LANDMARKS_M,
        robot: SpringDogConfig | None = None,
        cpg: HopfConfig | None = None,
        start_yaw_noise_rad: float = 0.05,
        start_pos_noise_m: float = 0.02,
        solver_iterations: int | None = None,
    ) -> None:
        super().__init__(physics_hz=physics_hz, gui=gui)
        self.robot = robot or SpringDogConfig()
        if not isinstance(self.robot, SpringDogConfig):
            raise ValueError(f"robot={robot!r}: expected a SpringDogConfig")
        lowest = self.min_physics_hz(self.robot)
        if self.physics_hz < lowest:
            raise ValueError(
                f"physics_hz={physics_hz!r}: below {lowest:.0f} Hz the explicit knee/head spring-dampers "
                "of this robot are unstable (raise physics_hz or soften the springs)"
            )
        self.u_max_rad = _positive("QuadrupedWorld", "u_max_rad", u_max_rad)
        self.cmd_lo = readonly(np.full(4, -self.u_max_rad))
        self.cmd_hi = readonly(np.full(4, self.u_max_rad))
        try:
            marks = np.array(landmarks_m, dtype=float)
        except (TypeError, ValueError):
            marks = np.zeros((0, 0))
        if marks.ndim != 2 or marks.shape[1:] != (2,) or marks.shape[0] < 1 or not np.all(np.isfinite(marks)):
            raise ValueError(f"landmarks_m={landmarks_m!r}: expected a sequence of finite (x, y) pairs in m")
        marks.setflags(write=False)
        self.landmarks_m = marks
        self.cpg = HopfCPG(cpg, 1.0 / self.physics_hz)
        for name, value in (("start_yaw_noise_rad", start_yaw_noise_rad), ("start_pos_noise_m", start_pos_noise_m)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}={value!r}: expected a finite number >= 0")
        self.start_yaw_noise_rad = float(start_yaw_noise_rad)
        self.start_pos_noise_m = float(start_pos_noise_m)
        if solver_iterations is None:
            solver_iterations = 20 if self.physics_hz >= 500 else 30
        if isinstance(solver_iterations, bool) or not isinstance(solver_iterations, int) or solver_iterations < 1:
            raise ValueError(f"solver_iterations={solver_iterations!r}: expected an integer >= 1 (or None)")
        self._solver_iterations = solver_iterations

        from plant import _bullet

        self._urdf_dir, self._urdf = _urdf_file(spring_dog_urdf(self.robot))
        self._cid = _bullet.connect(self.gui, self.physics_hz)
        c = self.robot
        self._spring_k = [c.knee_stiffness_nm_per_rad] * 4 + [c.head_stiffness_nm_per_rad] * 2
        self._spring_c = [c.knee_damping_nms_per_rad] * 4 + [c.head_damping_nms_per_rad] * 2
        self._spring_q0 = [c.knee_rest_rad] * 4 + [0.0, 0.0]  # head held at pan = tilt = 0
        self._hip_forces = [c.hip_max_torque_nm] * 4
        self._hip_kp = [c.hip_position_gain] * 4
        self._hip_kd = [c.hip_velocity_gain] * 4
        self._u = [0.0] * 4
        self._start_yaw = 0.0
        self.reset(seed=0)
        log.debug(
            "quadruped world: %g Hz physics, %d solver iterations, client %d",
            self.physics_hz, self._solver_iterations, self._cid,
        )

    @staticmethod
    def min_physics_hz(robot: SpringDogConfig | None = None) -> float:
        """Lowest physics rate at which the explicit knee and head springs stay stable.

        Per joint of inertia I, stiffness k and damping c the step h must satisfy
        sqrt(k/I)·h <= 1 and c·h/I <= 1 (semi-implicit Euler has margin to 2 on both).
        """
        c = robot or SpringDogConfig()
        rates = []
        for inertia, k, d in (
            (_knee_inertia_kgm2(c), c.knee_stiffness_nm_per_rad, c.knee_damping_nms_per_rad),
            (_head_inertia_kgm2(c), c.head_stiffness_nm_per_rad, c.head_damping_nms_per_rad),
        ):
            rates += [math.sqrt(k / inertia), d / inertia]
        return max(rates)

    # ---------------------------------------------------------------- World hooks

    def reset(self, state: np.ndarray | None = None, seed: int | None = None) -> np.ndarray:
        self._start_yaw = 0.0  # an explicit state faces +x; _sample_start draws a heading
        return super().reset(state, seed)

    def _sample_start(self, rng: np.random.Generator) -> np.ndarray:
        self._start_yaw = float(rng.uniform(-self.start_yaw_noise_rad, self.start_yaw_noise_rad))
        position = rng.uniform(-self.start_pos_noise_m, self.start_pos_noise_m, size=2)
        self.cpg.reset()
        return np.concatenate([self.cpg.theta_rad, position])

    def _check_state(self, x: np.ndarray) -> None:
        limit = self.robot.hip_limit_rad
        bad = np.flatnonzero(np.abs(x[:4]) > limit)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"state[{i}] ({OBS_NAMES[i]}) = {x[i]!r}: expected a hip angle within ±{limit} rad")

    def _write(self, x: np.ndarray) -> None:
        """Rebuild the whole simulation with the robot at x (and the drawn heading)."""
        from plant._bullet import pybullet as p

        from plant.models import G_MPS2

        cid, c = self._cid, self.robot
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0.0, 0.0, -G_MPS2, physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / self.physics_hz,
            numSubSteps=0,
            numSolverIterations=self._solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        self._ground = p.createMultiBody(0, plane, physicsClientId=cid)
        p.changeDynamics(self._ground, -1, lateralFriction=1.0, physicsClientId=cid)
        for i, (lx, ly) in enumerate(self.landmarks_m):
            post = p.createVisualShape(
                p.GEOM_CYLINDER, radius=0.03, length=0.3, rgbaColor=LANDMARK_RGBA[i % 3], physicsClientId=cid
            )
            p.createMultiBody(0, -1, post, basePosition=[float(lx), float(ly), 0.15], physicsClientId=cid)
        hips = [float(v) for v in x[:4]]
        splay = (c.hip_splay_rad, c.hip_splay_rad, -c.hip_splay_rad, -c.hip_splay_rad)
        lowest_foot = max(math.cos(h + s) for h, s in zip(hips, splay))
        z0 = c.leg_m * lowest_foot + c.foot_radius_m + 0.002  # the lowest foot 2 mm above the ground
        body = p.loadURDF(
            self._urdf,
            basePosition=[float(x[4]), float(x[5]), z0],
            baseOrientation=p.getQuaternionFromEuler([0.0, 0.0, self._start_yaw]),
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=cid,
        )
        self._body = body
        joints = {
            p.getJointInfo(body, j, physicsClientId=cid)[1].decode(): j
            for j in range(p.getNumJoints(body, physicsClientId=cid))
        }
        self._hips = [joints[f"hip_{leg}"] for leg in LEGS]
        self._knees = [joints[f"knee_{leg}"] for leg in LEGS]
        self._springs = self._knees + [joints["head_pan"], joints["head_tilt"]]
        for link in range(-1, len(joints)):
            p.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        for knee in self._knees:  # the feet: anchored static friction (less drift, fewer artefacts)
            p.changeDynamics(body, knee, frictionAnchor=1, physicsClientId=cid)
        for joint, angle in zip(self._hips, hips):
            p.resetJointState(body, joint, angle, physicsClientId=cid)
        # Knees and head: no motor, only the spring-damper torques of _advance.
        p.setJointMotorControlArray(body, self._springs, p.VELOCITY_CONTROL, forces=[0.0] * 6, physicsClientId=cid)
        self.cpg.reset()
        self._u = [0.0] * 4

    def _read(self) -> np.ndarray:
        from plant._bullet import pybullet as p

        cid, body = self._cid, self._body
        (h0, *_), (h1, *_), (h2, *_), (h3, *_) = p.getJointStates(body, self._hips, physicsClientId=cid)
        (px, py, _), _ = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        return np.array([h0, h1, h2, h3, px, py])

    def _apply(self, u: np.ndarray) -> None:
        self._u = [float(v) for v in u]

    def _advance(self, n: int) -> None:
        from plant._bullet import pybullet as p

        cid, body, hips, springs = self._cid, self._body, self._hips, self._springs
        motors, states, step = p.setJointMotorControlArray, p.getJointStates, p.stepSimulation
        position, torque = p.POSITION_CONTROL, p.TORQUE_CONTROL
        forces, kp, kd = self._hip_forces, self._hip_kp, self._hip_kd
        ks, cs, q0s = self._spring_k, self._spring_c, self._spring_q0
        u0, u1, u2, u3 = self._u
        cpg_step = self.cpg.step
        for _ in range(n):
            t0, t1, t2, t3 = cpg_step()
            motors(
                body, hips, position, targetPositions=[u0 + t0, u1 + t1, u2 + t2, u3 + t3],
                forces=forces, positionGains=kp, velocityGains=kd, physicsClientId=cid,
            )
            joints = states(body, springs, physicsClientId=cid)
            tau = [k * (q0 - s[0]) - c * s[1] for s, k, c, q0 in zip(joints, ks, cs, q0s)]
            motors(body, springs, torque, forces=tau, physicsClientId=cid)
            step(physicsClientId=cid)

    def _disconnect(self) -> None:
        from plant import _bullet

        _bullet.disconnect(self._cid)
        self._urdf_dir.cleanup()

    # ------------------------------------------------------------------ extras

    def info(self) -> dict[str, Any]:
        """Readings outside the observation, for logs, tests and plots (not for the controller).

        ``heading_rad`` (yaw ψ), ``roll_rad``, ``pitch_rad``, ``body_z_m``,
        ``velocity_mps`` (3,), ``upright`` (body z axis within 60° of vertical),
        ``theta_cpg_rad`` (4,), ``theta_knee_rad`` (4,), ``u_rad`` (4,), ``t_sim_s``.
        """
        self._check_open()
        from plant._bullet import pybullet as p

        cid, body = self._cid, self._body
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        vel, _ = p.getBaseVelocity(body, physicsClientId=cid)
        roll, pitch, yaw = p.getEulerFromQuaternion(quat)
        knees = [s[0] for s in p.getJointStates(body, self._knees, physicsClientId=cid)]
        return {
            "t_sim_s": self.t_sim_s,
            "heading_rad": yaw,
            "roll_rad": roll,
            "pitch_rad": pitch,
            "body_z_m": pos[2],
            "velocity_mps": np.array(vel),
            "upright": p.getMatrixFromQuaternion(quat)[8] > 0.5,
            "theta_cpg_rad": self.cpg.theta_rad,
            "theta_knee_rad": np.array(knees),
            "u_rad": np.array(self._u),
        }

    def render_rgb(self, width: int = 320, height: int = 240) -> np.ndarray:
        from plant import _bullet

        x = self.observe()
        return _bullet.camera_image(self._cid, [float(x[4]), float(x[5]), 0.05], width, height, distance_m=1.2)


# ------------------------------------------------------------------ Gymnasium env


class SpringDogEnv(WorldEnv):
    """Walk the Spring-Dog-like quadruped to a landmark (a Gymnasium env, ``hil/SpringDog-v0``).

    Observation: x = [θ_hip (4, rad), p (2, m)] as in the paper. Action: the hip
    offsets u (4, rad), |u_i| <= 0.35 rad (clipped and flagged in ``info["clipped"]``),
    held for one control period 1/``control_hz`` (default 0.1 s). Reward: the progress
    towards landmark ``target`` (1, 2 or 3; default 2, straight ahead) in m during the
    step. The episode terminates when the body is within ``reach_radius_m`` (0.15 m) of
    the landmark, or when the robot has fallen over (``info["fallen"]``), and is
    truncated after ``episode_s`` (20 s) of simulated time. ``reset(seed=...)`` draws
    the world's perturbed start; ``reset(options={"state": x})`` starts from x.
    ``info`` also carries ``t_sim_s``, ``heading_rad`` and ``distance_m``.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 10}

    def __init__(
        self,
        *,
        target: int = 2,
        control_hz: float = 10.0,
        episode_s: float = 20.0,
        reach_radius_m: float = 0.15,
        physics_hz: float = 1000.0,
        render_mode: str | None = None,
        **world_options: Any,
    ) -> None:
        super().__init__(render_mode)
        self.dt_s = 1.0 / _positive("SpringDogEnv", "control_hz", control_hz)
        self.episode_s = _positive("SpringDogEnv", "episode_s", episode_s)
        self.reach_radius_m = _positive("SpringDogEnv", "reach_radius_m", reach_radius_m)
        from plant.world import substeps_for

        substeps_for(self.dt_s, physics_hz)  # refuse a control period that is not whole physics steps
        self.world = QuadrupedWorld(physics_hz=physics_hz, gui=render_mode == "human", **world_options)
        n_marks = self.world.landmarks_m.shape[0]
        if isinstance(target, bool) or not isinstance(target, int) or not 1 <= target <= n_marks:
            self.world.close()
            raise ValueError(f"target={target!r}: expected a landmark number 1..{n_marks}")
        self.target = target
        self.goal_m = self.world.landmarks_m[target - 1].copy()
        limit = self.world.robot.hip_limit_rad + 0.2  # servo overshoot margin
        self.observation_space = spaces.Box(
            low=np.array([-limit] * 4 + [-np.inf] * 2), high=np.array([limit] * 4 + [np.inf] * 2), dtype=np.float64
        )
        self.action_space = spaces.Box(self.world.cmd_lo.copy(), self.world.cmd_hi.copy(), dtype=np.float64)
        self._distance = 0.0

    def _info(self, obs: np.ndarray, clipped: bool = False) -> dict[str, Any]:
        extra = self.world.info()
        return {
            "t_sim_s": extra["t_sim_s"],
            "heading_rad": extra["heading_rad"],
            "distance_m": float(np.hypot(*(obs[4:6] - self.goal_m))),
            "fallen": not extra["upright"],
            "clipped": clipped,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        state = (options or {}).get("state")
        if state is None:
            obs = self.world.reset(seed=int(self.np_random.integers(2**31 - 1)))
        else:
            obs = self.world.reset(state)
        info = self._info(obs)
        self._distance = info["distance_m"]
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        result = self.world.step(action, self.dt_s)
        obs = self.world.observe()
        info = self._info(obs, result.clipped)
        reward = self._distance - info["distance_m"]
        self._distance = info["distance_m"]
        terminated = info["distance_m"] <= self.reach_radius_m or info["fallen"]
        truncated = not terminated and result.t_sim_s >= self.episode_s - 1e-9
        return obs, float(reward), bool(terminated), bool(truncated), info
