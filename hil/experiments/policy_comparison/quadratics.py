"""The known functions the action selectors are compared on: batched quadratics, CAFVI's family
of concave elliptic paraboloids, the ASAP paper's family, random concave quadratics in d
dimensions, and the exact maximiser of a 2-D quadratic on a box (the reference every selection
is measured against)."""

from __future__ import annotations

import numpy as np

BOX = 3.0
"""The input box is [-BOX, BOX]^d throughout."""
LINEAR = (2.0, 4.0)
"""The linear part (d, e) of the paraboloid family."""
ASAP_A = (-8.0, -5.0, 5.0, 8.0)
"""The values of a in the ASAP paper's maps."""


def batched_quadratic(H: np.ndarray, g: np.ndarray, f: np.ndarray | float = 0.0):
    """q for S quadratics at once: U (S, n, d) -> (S, n), Q_s(u) = u^T H_s u + g_s^T u + f_s."""

    def q(U: np.ndarray) -> np.ndarray:
        return np.einsum("snj,sjk,snk->sn", U, H, U) + np.einsum("snj,sj->sn", U, g) + np.reshape(f, (-1, 1))

    return q


def quadratic_values(H, g, f, U):
    """Q_s at one input per function: U (S, d) -> (S,)."""
    return np.einsum("sj,sjk,sk->s", U, H, U) + np.einsum("sj,sj->s", U, g) + np.asarray(f)


def box_maximiser_2d(H: np.ndarray, g: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """The exact maximiser of u^T H u + g^T u on [lo, hi]^2 for S quadratics (any curvature).

    The maximum of a quadratic on a box lies at an interior stationary point or on an
    edge; on an edge it is at the (clipped) stationary point of a 1-D quadratic or at a
    corner. All those candidates are evaluated and the best is returned: (S, 2).
    """
    S = H.shape[0]
    cands = []
    det = H[:, 0, 0] * H[:, 1, 1] - H[:, 0, 1] ** 2
    ok = np.abs(det) > 1e-12
    safe = np.where(ok, det, 1.0)
    # interior stationary point: 2 H u = -g
    ux = -(H[:, 1, 1] * g[:, 0] - H[:, 0, 1] * g[:, 1]) / (2 * safe)
    uy = -(H[:, 0, 0] * g[:, 1] - H[:, 0, 1] * g[:, 0]) / (2 * safe)
    inside = ok & (ux >= lo) & (ux <= hi) & (uy >= lo) & (uy <= hi)
    cands.append((np.stack([np.where(inside, ux, 0.0), np.where(inside, uy, 0.0)], axis=1), inside))
    always = np.ones(S, dtype=bool)
    for fixed in (0, 1):
        free = 1 - fixed
        for edge in (lo, hi):
            h = H[:, free, free]
            lin = 2 * H[:, 0, 1] * edge + g[:, free]
            t = np.where(h < 0, -lin / (2 * np.where(h < 0, h, -1.0)), lo)
            for value in (np.clip(t, lo, hi), np.full(S, lo), np.full(S, hi)):
                u = np.empty((S, 2))
                u[:, fixed] = edge
                u[:, free] = value
                cands.append((u, always))
    U = np.stack([c[0] for c in cands], axis=1)  # (S, C, 2)
    valid = np.stack([c[1] for c in cands], axis=1)
    values = np.einsum("scj,sjk,sck->sc", U, H, U) + np.einsum("scj,sj->sc", U, g)
    values = np.where(valid, values, -np.inf)
    return U[np.arange(S), np.argmax(values, axis=1)]


def paraboloid_family(n_ecc: int, n_rot: int):
    """CAFVI's concave elliptic paraboloids over an (eccentricity, rotation) grid: (the grid's
    parameters per function, H (S, 2, 2), g (S, 2)); see the package docstring."""
    ecc = np.linspace(0.0, 0.99, n_ecc)
    alpha = np.linspace(-90.0, 90.0, n_rot, endpoint=False) + 90.0 / n_rot  # avoids the +-45 deg poles
    E, A = np.meshgrid(ecc, alpha, indexing="ij")
    E, A = E.ravel(), A.ravel()
    rad = np.radians(A)
    l1, l2 = -1.0, -(1.0 - E**2)
    cs, sn = np.cos(rad), np.sin(rad)
    a = l1 * cs**2 + l2 * sn**2
    c = l1 * sn**2 + l2 * cs**2
    b = (a - c) * np.tan(2 * rad)
    H = np.empty((E.size, 2, 2))
    H[:, 0, 0], H[:, 1, 1] = a, c
    H[:, 0, 1] = H[:, 1, 0] = b / 2
    g = np.broadcast_to(np.asarray(LINEAR), (E.size, 2)).copy()
    return {"eccentricity": E, "alpha_deg": A, "a": a, "b": b, "c": c}, H, g


def random_concave(d: int, rng: np.random.Generator):
    """A vectorised concave quadratic q(U) = sum((U H) * U) + U g in d dimensions, drawn from
    ``rng``: H = -(A Aᵀ / d + I/2) with A standard normal (negative definite), g ~ N(0, 4 I)."""
    A = rng.normal(size=(d, d))
    H = -(A @ A.T / d + 0.5 * np.eye(d))
    g = rng.normal(size=d) * 2.0

    def q(U: np.ndarray) -> np.ndarray:
        return ((U @ H) * U).sum(-1) + U @ g

    return q


def asap_family(a: float, n_r: int, n_theta: int, r_max: float):
    """The ASAP paper's Q = a(x-1)^2 + r(y-2)^2 + (a - r) tan(2 theta) x y over an (r, theta)
    grid, |r| <= ``r_max``: (the grid's parameters per function with ``concave``, where the
    Hessian is negative definite; H; g; f)."""
    r = np.linspace(-r_max, r_max, n_r)
    theta = np.linspace(-90.0, 90.0, n_theta, endpoint=False) + 90.0 / n_theta
    R, T = np.meshgrid(r, theta, indexing="ij")
    R, T = R.ravel(), T.ravel()
    coupling = (a - R) * np.tan(2 * np.radians(T))
    S = R.size
    H = np.empty((S, 2, 2))
    H[:, 0, 0], H[:, 1, 1] = a, R
    H[:, 0, 1] = H[:, 1, 0] = coupling / 2
    g = np.stack([np.full(S, -2.0 * a), -4.0 * R], axis=1)
    f = a + 4.0 * R
    concave = (a < 0) & (R < 0) & (a * R - coupling**2 / 4 > 0)
    return {"a": np.full(S, a), "r": R, "theta_deg": T, "coupling": coupling, "concave": concave}, H, g, f
