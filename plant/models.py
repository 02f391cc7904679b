"""Simplified generative models for learning: pure numpy, vectorised over batches.

A learner uses these as black boxes ``step(x, u) -> x'`` (see :mod:`plant.tasks`),
never their equations; the PyBullet worlds are the "real robots" they approximate.

Batching: ``x`` has shape ``(..., n)`` and ``u`` shape ``(..., d)``; the leading
dimensions broadcast against each other (numpy rules), so one call can step a
batch of states under one input, one state under a batch of inputs, or
``x[:, None, :]`` against ``u[None, :, :]`` (every state under every input).
Inputs are *not* clipped here: the model extrapolates linearly in ``u``.

Models
------
:func:`cargo_step`
    The quadrotor with a suspended load, CAFVI eq. (16): a second-order Taylor
    step of a point-mass body that realises the commanded acceleration exactly,
    and a pendulum on that accelerating pivot.
:func:`ground_step`
    The ground robot: a planar double integrator (exact for a held input).
:func:`rendezvous_step`
    Both side by side (CAFVI Section IV-C): 16-D state, 5-D input.

:func:`cargo_step_at` and :func:`rendezvous_step_at` are the same steps for one state under
a few inputs, in Python floats (a controller's fast path): the same bits as the batched
functions, with what depends on the state alone computed once.

Load angles (θ, φ): the load sits at ``L·(sinθ cosφ, sinφ, −cosθ cosφ)`` from the
body, so θ = φ = 0 is hanging straight down, θ swings it towards +x and φ
towards +y.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable, Iterator, Sequence

import numpy as np

G_MPS2 = 9.81  # gravitational acceleration (the worlds use the same value)
TETHER_M = 0.62  # the paper's experiment: a 62 cm tether ...
LOAD_KG = 0.045  # ... and a 45 g load
CARGO_DT_S = 0.02  # 50 Hz, the paper's planning rate; a coarser Taylor step grows the swing
# (docs/decisions/2026-12-17-cargo-model-step.md)

CARGO_DIM, CARGO_INPUTS = 10, 3
GROUND_DIM, GROUND_INPUTS = 4, 2
GROUND3_DIM = 6  # the ground robot inside the rendezvous state (see rendezvous_step)
RENDEZVOUS_DIM, RENDEZVOUS_INPUTS = CARGO_DIM + GROUND3_DIM, CARGO_INPUTS + GROUND_INPUTS

Steps = Callable[[Iterable[Sequence[float]]], Iterator[tuple[float, ...]]]
"""What :func:`cargo_step_at` and :func:`rendezvous_step_at` return: ``steps(U)`` yields the
next states of their one state under the inputs ``U`` (rows of floats, e.g. ``U.tolist()``),
one tuple of floats per input."""
_FLOAT64 = np.dtype(np.float64)


def _check_dt(dt_s: float, model: str) -> None:
    if not (isinstance(dt_s, (float, int, np.floating)) and 0 < dt_s < math.inf):
        raise ValueError(f"{model}: dt_s={dt_s!r}: expected a finite step > 0 s")


def _batch(
    x: object, u: object, n: int, d: int, model: str, dt_s: float
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """x and u checked and broadcast to the batch shape ``lead``: (lead + (n,), lead + (d,), lead)."""
    _check_dt(dt_s, model)
    xa = np.asarray(x, dtype=float)
    ua = np.asarray(u, dtype=float)
    if xa.ndim == 0 or xa.shape[-1] != n:
        raise ValueError(f"{model}: x has shape {xa.shape}: expected (..., {n})")
    if ua.ndim == 0 or ua.shape[-1] != d:
        raise ValueError(f"{model}: u has shape {ua.shape}: expected (..., {d})")
    try:
        lead = np.broadcast_shapes(xa.shape[:-1], ua.shape[:-1])
    except ValueError:
        raise ValueError(
            f"{model}: batch shapes of x {xa.shape[:-1]} and u {ua.shape[:-1]} do not broadcast"
        ) from None
    return np.broadcast_to(xa, lead + (n,)), np.broadcast_to(ua, lead + (d,)), lead


def _one_state(x: object, n: int, model: str, dt_s: float) -> tuple[np.ndarray, float, float]:
    """x checked as one state of shape (n,) (an ndarray of float64 as it is) and dt_s as a step:
    (x, Δt, Δt²/2), the two as Python floats of the values the batch computes with (Δt²/2
    rounded in dt_s's own type, as there)."""
    if dt_s.__class__ is float and 0.0 < dt_s < math.inf:  # a float step, the usual case: _check_dt's test, quicker
        dt, half_dt2 = dt_s, 0.5 * dt_s * dt_s
    else:
        _check_dt(dt_s, model)
        dt, half_dt2 = float(dt_s), float(0.5 * dt_s * dt_s)
    if not (x.__class__ is np.ndarray and x.dtype is _FLOAT64 and x.shape == (n,)):
        x = np.asarray(x, dtype=float)
        if x.shape != (n,):
            raise ValueError(f"{model}: x has shape {x.shape}: expected one state of shape ({n},)")
    return x, dt, half_dt2


def load_angular_acceleration(
    eta: np.ndarray,
    eta_dot: np.ndarray,
    u: np.ndarray,
    tether_m: float = TETHER_M,
    velocity_terms: bool = False,
) -> np.ndarray:
    """η̈ of a pendulum whose pivot accelerates at ``u`` (m/s^2), shape (..., 2).

    Projecting the load's equation of motion on the two tangent directions, with
    w = u − g = (u_x, u_y, u_z + g):

        θ̈ = −(cosθ w_x + sinθ w_z) / (L cosφ)               [+ 2 tanφ θ̇ φ̇]
        φ̈ = (sinθ sinφ w_x − cosφ w_y − cosθ sinφ w_z) / L    [− sinφ cosφ θ̇²]

    This is CAFVI eq. (16)'s η̈ = G(η)(u − g'), linear in u; the bracketed
    velocity-squared terms are the exact pendulum's and are off by default.
    """
    theta, phi = eta[..., 0], eta[..., 1]
    wx, wy, wz = u[..., 0], u[..., 1], u[..., 2] + G_MPS2
    st, ct, sp, cp = np.sin(theta), np.cos(theta), np.sin(phi), np.cos(phi)
    theta_dd = -(ct * wx + st * wz) / (tether_m * cp)
    phi_dd = (st * sp * wx - cp * wy - ct * sp * wz) / tether_m
    if velocity_terms:
        td, pd = eta_dot[..., 0], eta_dot[..., 1]
        theta_dd = theta_dd + 2.0 * (sp / cp) * td * pd
        phi_dd = phi_dd - sp * cp * td * td
    return np.stack((theta_dd, phi_dd), axis=-1)


def cargo_step(
    x: object,
    u: object,
    dt_s: float = CARGO_DT_S,
    *,
    tether_m: float = TETHER_M,
    velocity_terms: bool = False,
) -> np.ndarray:
    """One step of the simplified quadrotor-load model, CAFVI eq. (16).

    x = [p (3), v (3), η (2), η̇ (2)] (m, m/s, rad, rad/s), u = body acceleration (m/s^2):

        v' = v + Δt u                 p' = p + Δt v + Δt²/2 u
        η̇' = η̇ + Δt η̈                η' = η + Δt η̇ + Δt²/2 η̈

    with η̈ from :func:`load_angular_acceleration` at (η, η̇, u). The body ignores
    the load's pull (the model's main simplification; the PyBullet world has it).
    """
    xa, ua, lead = _batch(x, u, CARGO_DIM, CARGO_INPUTS, "cargo_step", dt_s)
    p, v, eta, eta_dot = xa[..., 0:3], xa[..., 3:6], xa[..., 6:8], xa[..., 8:10]
    eta_dd = load_angular_acceleration(eta, eta_dot, ua, tether_m, velocity_terms)
    half_dt2 = 0.5 * dt_s * dt_s
    out = np.empty(lead + (CARGO_DIM,))
    out[..., 0:3] = p + dt_s * v + half_dt2 * ua
    out[..., 3:6] = v + dt_s * ua
    out[..., 6:8] = eta + dt_s * eta_dot + half_dt2 * eta_dd
    out[..., 8:10] = eta_dot + dt_s * eta_dd
    return out


def cargo_step_at(x: object, dt_s: float = CARGO_DT_S, *, tether_m: float = TETHER_M) -> Steps:
    """:func:`cargo_step` at one state x (10,) for a few inputs, in Python floats.

    ``steps = cargo_step_at(x)``; ``steps(U)`` yields, for each input [a_x, a_y, a_z] of U,
    the next state as a tuple of 10 floats, the same bits as the rows of
    ``cargo_step(broadcast_to(x, (m, 10)), U, dt_s, tether_m=tether_m)``: eq. (16) in the
    same IEEE double operations and order, with what depends on x alone (numpy's sin and
    cos of η, as the batch takes them; p + Δt v; η + Δt η̇; L cos φ) computed once. On a
    policy's few inputs per state numpy's cost per call outweighs its arithmetic; on
    many, :func:`cargo_step` is the quicker. The velocity terms are off (the default).
    """
    x, dt, half_dt2 = _one_state(x, CARGO_DIM, "cargo_step_at", dt_s)
    L = float(tether_m)
    p0, p1, p2, v0, v1, v2, theta, phi, theta_d, phi_d = x.tolist()
    sin, cos = np.sin, np.cos  # numpy's, as the batch takes them (math's may round differently)
    st, sp, ct, cp = float(sin(theta)), float(sin(phi)), float(cos(theta)), float(cos(phi))
    l_cp, st_sp, ct_sp = L * cp, st * sp, ct * sp
    if l_cp == 0.0 or L == 0.0:  # numpy's ±inf or NaN where a Python float division raises

        def steps(U: Iterable[Sequence[float]]) -> Iterator[tuple[float, ...]]:
            Ua = np.asarray(U, dtype=float).reshape(-1, CARGO_INPUTS)
            yield from map(tuple, cargo_step(np.broadcast_to(x, (Ua.shape[0], CARGO_DIM)), Ua, dt_s,
                                             tether_m=tether_m).tolist())

        return steps
    pv0, pv1, pv2 = p0 + dt * v0, p1 + dt * v1, p2 + dt * v2  # p + Δt v
    e0, e1 = theta + dt * theta_d, phi + dt * phi_d  # η + Δt η̇
    at_x = (pv0, pv1, pv2, v0, v1, v2, e0, e1, theta_d, phi_d, st, ct, cp, l_cp, st_sp, ct_sp, L, dt, half_dt2)

    def steps(U: Iterable[Sequence[float]]) -> Iterator[tuple[float, ...]]:
        # locals: the loop reads these ~30 times an input, quicker than from the closure's cells
        pv0, pv1, pv2, v0, v1, v2, e0, e1, theta_d, phi_d, st, ct, cp, l_cp, st_sp, ct_sp, L, dt, half_dt2 = at_x
        for ax, ay, az in U:
            wz = az + G_MPS2  # w = u − g
            theta_dd = -(ct * ax + st * wz) / l_cp  # η̈, as load_angular_acceleration
            phi_dd = (st_sp * ax - cp * ay - ct_sp * wz) / L
            yield (pv0 + half_dt2 * ax, pv1 + half_dt2 * ay, pv2 + half_dt2 * az,  # p' = p + Δt v + Δt²/2 u
                   v0 + dt * ax, v1 + dt * ay, v2 + dt * az,  # v' = v + Δt u
                   e0 + half_dt2 * theta_dd, e1 + half_dt2 * phi_dd,  # η' = η + Δt η̇ + Δt²/2 η̈
                   theta_d + dt * theta_dd, phi_d + dt * phi_dd)  # η̇' = η̇ + Δt η̈

    return steps


def _double_integrator(p: np.ndarray, v: np.ndarray, a: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    return p + dt_s * v + 0.5 * dt_s * dt_s * a, v + dt_s * a


def ground_step(x: object, u: object, dt_s: float = CARGO_DT_S) -> np.ndarray:
    """The ground robot as a planar double integrator, exact for an input held over Δt.

    x = [p_x, p_y, v_x, v_y] (m, m/s), u = [a_x, a_y] (m/s^2).
    """
    xa, ua, lead = _batch(x, u, GROUND_DIM, GROUND_INPUTS, "ground_step", dt_s)
    out = np.empty(lead + (GROUND_DIM,))
    out[..., 0:2], out[..., 2:4] = _double_integrator(xa[..., 0:2], xa[..., 2:4], ua, dt_s)
    return out


def rendezvous_step(
    x: object,
    u: object,
    dt_s: float = CARGO_DT_S,
    *,
    tether_m: float = TETHER_M,
    velocity_terms: bool = False,
) -> np.ndarray:
    """Quadrotor-load and ground robot side by side (CAFVI Section IV-C).

    x = [quadrotor's 10 (as :func:`cargo_step`), ground robot's 6], u = [a_q (3), a_g (2)].
    The ground robot's 6 components are its hand-over point's position and
    velocity in the same 3-D frame as the quadrotor's, [g_x, g_y, g_z, g_vx, g_vy, g_vz]:
    it moves in the plane z = g_z with g_vz = 0, so load-to-robot offsets are plain
    3-D differences (10 + 6 = 16, as in the paper). The two robots do not interact.
    """
    xa, ua, lead = _batch(x, u, RENDEZVOUS_DIM, RENDEZVOUS_INPUTS, "rendezvous_step", dt_s)
    out = np.empty(lead + (RENDEZVOUS_DIM,))
    out[..., :CARGO_DIM] = cargo_step(
        xa[..., :CARGO_DIM], ua[..., :CARGO_INPUTS], dt_s, tether_m=tether_m, velocity_terms=velocity_terms
    )
    g = xa[..., CARGO_DIM:]
    a_g = np.zeros(lead + (3,))
    a_g[..., 0:2] = ua[..., CARGO_INPUTS:]
    out[..., 10:13], out[..., 13:16] = _double_integrator(g[..., 0:3], g[..., 3:6], a_g, dt_s)
    return out


def rendezvous_step_at(x: object, dt_s: float = CARGO_DT_S, *, tether_m: float = TETHER_M) -> Steps:
    """:func:`rendezvous_step` at one state x (16,) for a few inputs, in Python floats.

    ``steps(U)`` yields, for each input [a_q (3), a_g (2)] of U, the next state as a tuple
    of 16 floats, the same bits as the rows of ``rendezvous_step(broadcast_to(x, (m, 16)),
    U, dt_s, tether_m=tether_m)``: the quadrotor's 10 from :func:`cargo_step_at`, then the
    ground robot's double integrator with what depends on x alone computed once (g_z' and
    g_vz' do: the batch adds a vertical acceleration of 0).
    """
    x, dt, half_dt2 = _one_state(x, RENDEZVOUS_DIM, "rendezvous_step_at", dt_s)
    quadrotor = cargo_step_at(x[:CARGO_DIM], dt_s, tether_m=tether_m)
    gx, gy, gz, gvx, gvy, gvz = x[CARGO_DIM:].tolist()
    gpx, gpy = gx + dt * gvx, gy + dt * gvy  # p_g + Δt v_g
    gz_next, gvz_next = gz + dt * gvz + half_dt2 * 0.0, gvz + dt * 0.0  # + 0.0 turns −0.0 into 0.0, as there

    def steps(U: Iterable[Sequence[float]]) -> Iterator[tuple[float, ...]]:
        U = U if isinstance(U, list) else list(U)  # read twice
        for q, u in zip(quadrotor([u[:CARGO_INPUTS] for u in U]), U):
            agx, agy = u[3], u[4]
            yield q + (gpx + half_dt2 * agx, gpy + half_dt2 * agy, gz_next,
                       gvx + dt * agx, gvy + dt * agy, gvz_next)

    return steps


def load_position(x: np.ndarray, tether_m: float = TETHER_M) -> np.ndarray:
    """The load's position p + L·(sinθ cosφ, sinφ, −cosθ cosφ) from a cargo state (..., ≥8)."""
    p, theta, phi = x[..., 0:3], x[..., 6], x[..., 7]
    cp = np.cos(phi)
    offset = np.stack((np.sin(theta) * cp, np.sin(phi), -np.cos(theta) * cp), axis=-1)
    return p + tether_m * offset
