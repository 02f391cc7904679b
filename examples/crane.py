"""Bring your own robot: a gantry crane from a URDF that is not ours, declared in one file.

The robot is PyBullet's own ``cartpole.urdf`` (``pybullet_data``), used as a gantry crane:
the cart is the trolley on its rail (the prismatic joint ``slider_to_cart``, ±15 m), the
pole is the load, hanging DOWN from the trolley (the revolute joint ``cart_to_pole`` turned
to π). The task is the CAFVI paper's cargo delivery (Section IV-B) in one dimension: bring
the load from 1 m away to rest at the origin with no residual swing.

This file holds everything the product needs (:class:`plant.tasks.Task`'s fields): the
declaration ``crane`` (``hil run --task examples.crane:crane``, or register it as an entry
point, see docs/byo-robot.md), the generative model CAFVI learns on, the reward, the value
basis, the samplers, the success set, the PyBullet world (:class:`CraneWorld`) and a plot.
``import examples.crane`` imports numpy and the product's pure-numpy modules only: the world
imports PyBullet (through ``plant._bullet``, as the built-in worlds do) when it is built, so
the controller's host, which has no PyBullet, can load the declaration.

State ``x = (x, ẋ, φ, φ̇)`` in m, m/s, rad, rad/s: the trolley's position and velocity on the
rail and the load's swing from hanging (φ > 0 swings the load towards +x). Input: the
trolley's commanded acceleration ``a`` in m/s² (|a| <= :data:`ACCEL_MPS2`), as a crane's
trolley drive (a servo that tracks a motion profile) and as the paper's quadrotor take it; the
world realises it exactly with the rail force PyBullet's own inverse dynamics asks for. An
acceleration input keeps the model control-affine in the simplest form (φ̈ linear in ``a``),
which the axial policies and CAFVI's stability result need (Proposition III.1).

The numbers the model uses are the URDF's, as PyBullet loads it (``tests/examples/test_crane.py``
checks them against ``getDynamicsInfo``): cart 1 kg, pole 0.1 kg with its centre of mass
0.5 m from the joint. The file writes the pole's inertia as 1 kg m² about each axis, but
``loadURDF`` without ``URDF_USE_INERTIA_FROM_FILE`` recomputes it from the collision box
(0.05 × 0.05 × 1 m): ``m (w² + h²) / 12`` = 8.35e-3 kg m², and that is what the physics uses.
The pole is then a physical pendulum of equivalent length ``L = (I_c + m l²) / (m l)`` =
0.667 m (the paper's tether is 0.62 m).
"""

from __future__ import annotations

import math
import os

import numpy as np

from plant.models import G_MPS2
from plant.tasks import Task
from plant.world import World, readonly

DEG = math.pi / 180.0

URDF = "cartpole.urdf"  # in pybullet_data.getDataPath()
SLIDER, HINGE = 0, 1  # the URDF's joints: slider_to_cart (prismatic, x), cart_to_pole (revolute, y)
RAIL_M = 15.0  # the slider's limits in the URDF, ±15 m

# The URDF's numbers as PyBullet loads them (see the module docstring).
CART_KG = 1.0
POLE_KG = 0.1
POLE_COM_M = 0.5  # the pole's centre of mass from the hinge
POLE_BOX_M = (0.05, 1.0)  # the pole's collision box: width (along x), length
POLE_INERTIA_KGM2 = POLE_KG * (POLE_BOX_M[0] ** 2 + POLE_BOX_M[1] ** 2) / 12.0  # about its centre of mass, y axis
PENDULUM_M = (POLE_INERTIA_KGM2 + POLE_KG * POLE_COM_M**2) / (POLE_KG * POLE_COM_M)  # equivalent length L

ACCEL_MPS2 = 1.0  # the trolley's acceleration limit
DT_S = 0.02  # control period (50 Hz, the paper's)
START_M = 1.0  # starts 1 m from the goal, either side, at rest, load hanging
SWING_WEIGHT = 5.0  # c in ρ = −x² − c φ² (as the built-in cargo task)

# The success set: the paper's stricter cargo set in one dimension.
GOAL_POSITION_M = 0.010
GOAL_SPEED_MPS = 0.025
GOAL_SWING_RAD = 1.0 * DEG
GOAL_SWING_RATE_RADPS = 5.0 * DEG

OBS = ("x", "xdot", "phi", "phidot")
UNITS = ("m", "m/s", "rad", "rad/s")


# ----------------------------------------------------------------------------- the controller side (numpy)


def crane_step(x: np.ndarray, u: np.ndarray, dt_s: float = DT_S) -> np.ndarray:
    """One step of the crane's generative model, batched: ``x (..., 4), u (..., 1) -> x' (..., 4)``.

    The load is a pendulum of length L (:data:`PENDULUM_M`) on a pivot that accelerates at
    ``a`` (CAFVI eq. (16) in one dimension), its angular acceleration taken at the step's
    midpoint angle φₘ = φ + Δt/2 φ̇:

        φ̈ = −(g sin φₘ + a cos φₘ) / L
        x' = x + Δt ẋ + Δt²/2 a       ẋ' = ẋ + Δt a
        φ' = φ + Δt φ̇ + Δt²/2 φ̈      φ̇' = φ̇ + Δt φ̈

    φₘ depends on the state alone, so the step stays affine in ``a`` (what the axial policies
    and CAFVI's stability result need); taking φ̈ at φ instead, as eq. (16) does, predicts the
    world's swing rate far worse (measured in docs/byo-robot.md). The trolley
    realises ``a`` exactly (the world's rail force includes the load's pull), so nothing is
    left out but the integration.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if x.shape[-1:] != (4,) or u.shape[-1:] != (1,):
        raise ValueError(f"crane_step: x {x.shape}, u {u.shape}: expected (..., 4) and (..., 1)")
    pos, vel, phi, phid = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    a = u[..., 0]
    phi_m = phi + 0.5 * dt_s * phid
    phi_dd = -(G_MPS2 * np.sin(phi_m) + a * np.cos(phi_m)) / PENDULUM_M
    h = 0.5 * dt_s * dt_s
    return np.stack((pos + dt_s * vel + h * a, vel + dt_s * a, phi + dt_s * phid + h * phi_dd, phid + dt_s * phi_dd),
                    axis=-1)


def reward(x: np.ndarray) -> np.ndarray:
    """ρ(x) = −x² − c φ² (the cargo reward in one dimension, c = :data:`SWING_WEIGHT`)."""
    x = np.asarray(x, dtype=float)
    return -x[..., 0] ** 2 - SWING_WEIGHT * x[..., 2] ** 2


def features(x: np.ndarray) -> np.ndarray:
    """F(x) = [x², ẋ², φ², φ̇²]: the cargo basis (CAFVI Section IV-B) in one dimension."""
    x = np.asarray(x, dtype=float)
    return x * x


# What CAFVI learns on: uniform over the region a delivery passes through, and wider; with a
# swing range tight around a delivery's, or a velocity range below it, learning diverged on
# some seeds (docs/byo-robot.md, section 4).
LEARN_HALF_WIDTHS = (2.0, 2.0, 15 * DEG, 45 * DEG)


def sample_states(rng: np.random.Generator, count: int) -> np.ndarray:
    h = np.asarray(LEARN_HALF_WIDTHS)
    return rng.uniform(-h, h, size=(int(count), 4))


# ----------------------------------------------------------------------------- how a run is judged


def sample_start(rng: np.random.Generator, count: int) -> np.ndarray:
    """:data:`START_M` from the goal on a random side, at rest, the load hanging."""
    x = np.zeros((int(count), 4))
    x[:, 0] = START_M * rng.choice((-1.0, 1.0), size=int(count))
    return x


def success(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return ((np.abs(x[..., 0]) <= GOAL_POSITION_M) & (np.abs(x[..., 1]) <= GOAL_SPEED_MPS)
            & (np.abs(x[..., 2]) <= GOAL_SWING_RAD) & (np.abs(x[..., 3]) <= GOAL_SWING_RATE_RADPS))


def distance_m(x: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(x, dtype=float)[..., 0])


def swing_rad(x: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(x, dtype=float)[..., 2])


def swing_plot(run, metrics: dict, plt):
    """The report's crane plot (``swing_plot.png``): the trolley's position and the load's
    swing against time, with the success set's bounds."""
    t = run.plant["t_sim_s"].to_numpy()
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(8, 4.6))
    top.plot(t, run.plant["x_x"].to_numpy(), lw=1.2, label="trolley x")
    top.axhspan(-GOAL_POSITION_M, GOAL_POSITION_M, color="tab:green", alpha=0.25, label="goal ±1 cm")
    top.set_ylabel("x (m)")
    top.legend(loc="upper right")
    bottom.plot(t, np.degrees(run.plant["x_phi"].to_numpy()), lw=1.2, color="tab:orange", label="swing φ")
    bottom.axhspan(-GOAL_SWING_RAD / DEG, GOAL_SWING_RAD / DEG, color="tab:green", alpha=0.25, label="goal ±1°")
    bottom.set_ylabel("φ (°)")
    bottom.set_xlabel("simulated time (s)")
    bottom.legend(loc="upper right")
    done = metrics.get("time_to_goal_s")
    top.set_title("crane: trolley and load" + (f" (in the goal at {done:.2f} s)" if done == done and done else ""))
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def scene(x: dict) -> list[dict]:
    """The 3-D scene of one tick for ``hil export`` / ``--live`` (plain shapes, see
    :mod:`hil.export.scene`): the rail, the trolley, the pole swinging by φ from hanging, and
    the goal below the origin where the load comes to rest."""
    px, phi = x["x"], x["phi"]
    tip = [px + 2 * POLE_COM_M * math.sin(phi), 0.0, -2 * POLE_COM_M * math.cos(phi)]
    return [
        {"id": "rail", "kind": "line", "points": [[-3.0, 0.0, 0.0], [3.0, 0.0, 0.0]], "thickness": 0.02},
        {"id": "trolley", "kind": "cube", "at": [px, 0.0, 0.0], "size": [0.5, 0.5, 0.2], "rgba": [0.2, 0.3, 0.8, 1.0]},
        {"id": "pole", "kind": "line", "points": [[px, 0.0, 0.0], tip], "thickness": POLE_BOX_M[0]},
        {"id": "load", "kind": "sphere", "at": tip, "diameter": 0.1, "rgba": [0.9, 0.5, 0.1, 1.0]},
        {"id": "goal", "kind": "sphere", "at": [0.0, 0.0, -2 * POLE_COM_M], "diameter": 0.12,
         "rgba": [0.1, 0.8, 0.2, 0.35]},
    ]


# ----------------------------------------------------------------------------- the plant side (PyBullet)


class CraneWorld(World):
    """``cartpole.urdf`` with the pole hanging down, the trolley driven at a commanded acceleration.

    Every physics substep the world asks PyBullet's inverse dynamics for the rail force that
    gives the trolley the commanded acceleration while the hinge stays free (zero torque), and
    applies it: the trolley realises ``a`` exactly, the load swings as PyBullet integrates it.
    The interface (names, units, bounds) comes from the declaration (:func:`plant.make_world`).
    """

    def __init__(self, *, physics_hz: float = 1000.0, gui: bool = False) -> None:
        super().__init__(physics_hz=physics_hz, gui=gui)
        import pybullet_data  # data files only: it does not import pybullet

        from plant import _bullet  # imports PyBullet (quietly): here, so the declaration imports without it

        self._p = p = _bullet.pybullet
        self._bullet = _bullet
        self._cid = _bullet.connect(self.gui, self.physics_hz)
        self.body = p.loadURDF(os.path.join(pybullet_data.getDataPath(), URDF), useFixedBase=True,
                               physicsClientId=self._cid)
        _bullet.make_passive(self._cid, self.body, [SLIDER, HINGE])
        _bullet.no_collisions(self._cid, self.body)
        self._write(np.zeros(4))  # at rest at the origin (make_world gives the interface after this)

    def _sample_start(self, rng: np.random.Generator) -> np.ndarray:
        return sample_start(rng, 1)[0]

    def _check_state(self, x: np.ndarray) -> None:
        if abs(x[0]) >= RAIL_M:
            raise ValueError(f"state x={x[0]!r} m: expected a trolley position on the rail, |x| < {RAIL_M:g} m")

    def _write(self, x: np.ndarray) -> None:
        p, cid = self._p, self._cid
        p.resetJointState(self.body, SLIDER, float(x[0]), float(x[1]), physicsClientId=cid)
        p.resetJointState(self.body, HINGE, math.pi - float(x[2]), -float(x[3]), physicsClientId=cid)  # φ = π − q
        self._accel = 0.0

    def _read(self) -> np.ndarray:
        (q0, qd0, _, _), (q1, qd1, _, _) = self._p.getJointStates(self.body, (SLIDER, HINGE), physicsClientId=self._cid)
        phi = math.remainder(math.pi - q1, 2 * math.pi)  # the swing from hanging, in [−π, π]
        return np.array([q0, qd0, phi, -qd1])

    def _apply(self, u: np.ndarray) -> None:
        self._accel = float(u[0])

    def _rail_force(self) -> float:
        """The slider force that accelerates the trolley at the commanded ``a`` with the hinge
        free: from M(q) q̈ + c(q, q̇) = τ with τ_hinge = 0, q̈_hinge = −(M₂₁ a + c₂) / M₂₂ and
        F = M₁₁ a + M₁₂ q̈_hinge + c₁ (PyBullet's mass matrix and inverse dynamics)."""
        p, cid, a = self._p, self._cid, self._accel
        (q0, qd0, _, _), (q1, qd1, _, _) = p.getJointStates(self.body, (SLIDER, HINGE), physicsClientId=cid)
        q, qd = [q0, q1], [qd0, qd1]
        tau = p.calculateInverseDynamics(self.body, q, qd, [a, 0.0], physicsClientId=cid)
        M = p.calculateMassMatrix(self.body, q, physicsClientId=cid)
        hinge_dd = -tau[1] / M[1][1]
        return tau[0] + M[0][1] * hinge_dd

    def _advance(self, n: int) -> None:
        p, cid, body = self._p, self._cid, self.body
        for _ in range(n):  # PyBullet applies TORQUE_CONTROL forces for one step only
            p.setJointMotorControl2(body, SLIDER, p.TORQUE_CONTROL, force=self._rail_force(), physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)

    def render_rgb(self, width: int = 320, height: int = 240) -> np.ndarray:
        x = float(self._read()[0])
        return self._bullet.camera_image(self._cid, [x, 0.0, -0.5], width, height, distance_m=2.5, yaw_deg=0.0,
                                         pitch_deg=-10.0)

    def _disconnect(self) -> None:
        self._bullet.disconnect(self._cid)


# ----------------------------------------------------------------------------- the declaration

crane = Task(
    name="crane",
    description="a gantry crane (pybullet_data's cartpole.urdf, pole hanging) brings its load to rest swing-free",
    obs_names=OBS,
    obs_units=UNITS,
    cmd_names=("a",),
    cmd_units=("m/s^2",),
    cmd_lo=readonly([-ACCEL_MPS2]),
    cmd_hi=readonly([ACCEL_MPS2]),
    control_dt_s=DT_S,
    horizon_s=30.0,
    world=f"{__name__}:CraneWorld",  # named, not imported: the plant imports it (and pybullet)
    learner="cafvi",
    model_step=crane_step,
    reward=reward,
    features=features,
    feature_names=("x^2", "xdot^2", "phi^2", "phidot^2"),
    sample_states=sample_states,
    sample_start=sample_start,
    success=success,
    distance_m=distance_m,
    swing_rad=swing_rad,
    plots=(f"{__name__}:swing_plot",),  # this file under any name: copy it into your package as it is
    scene=f"{__name__}:scene",
    gym_id="hil/Crane-v0",
)
