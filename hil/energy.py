"""The energy of the load's oscillations: the second column of CAFVI's Table IV.

What the paper says. Table IV is titled "Maximum swing and energy needed to produce load
oscillations" (columns max ‖η‖ (°) and Energy (J): Discrete 15.21 / 0.0070, HOOT
15.61 / 0.0087, Manhattan 15.95 / 0.0105, Axial Sum 12.20 / 0.0080, Convex Sum
12.36 / 0.0031), and the text: "Table IV quantifies the maximum load swing and the power
required to produce the load's motion from the experimental data. Convex Sum policy
generates experimental trajectories with the best swing performance, and with load
motion that requires close to three times less energy to generate." No formula is given.

Our definition. The load's swing energy relative to the body, with the load at
L·(sinθ cosφ, sinφ, −cosθ cosφ) from the body (plant.quadrotor, plant.models):

    E(t) = m g L (1 − cosθ cosφ) + ½ m L² (θ̇² cos²φ + φ̇²)        [J]

(potential above the hanging rest, plus kinetic energy of the load's motion relative to
the body: |d/dt r|² = L²(θ̇² cos²φ + φ̇²) exactly), with m = 45 g and L = 0.62 m, the
paper's rig. It is zero exactly when the load hangs still under the body, whatever the
body does, so it measures the oscillation and not the transport.

Which summary reproduces "energy (J)": :func:`load_energy` reports three.

``energy_mean_j`` (the one set beside Table IV)
    the time average of E over the flight (trapezoid rule on ``t_sim_s``).
``energy_max_j``
    the largest E.
``work_positive_j``
    the energy put into the swing: the sum of E's increases, Σ max(ΔE, 0).

The largest E and the positive work are both at least the potential energy at the
largest swing, m g L (1 − cos max‖η‖) (the load starts at rest): for Convex Sum's 12.36°
that is 6.3 mJ, twice Table IV's 3.1 mJ, so neither can be what the table reports in this
frame. The time average can (it is below the peak and grows with how long the load keeps
swinging); it is our reading, not the paper's stated one. It depends on the flight's
length: average to the end of the delivery (``t_end_s``, e.g. the time to goal), not
over a hover after it.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from plant.models import G_MPS2, LOAD_KG, TETHER_M

COLUMNS = ("x_theta", "x_phi", "x_dtheta", "x_dphi")  # plant.parquet: rad, rad, rad/s, rad/s


def swing_energy_j(theta, phi, dtheta, dphi, *, load_kg: float = LOAD_KG, tether_m: float = TETHER_M,
                   g_mps2: float = G_MPS2) -> np.ndarray:
    """E = m g L (1 − cosθ cosφ) + ½ m L² (θ̇² cos²φ + φ̇²) in J, elementwise (module docstring)."""
    theta, phi, dtheta, dphi = (np.asarray(v, dtype=float) for v in (theta, phi, dtheta, dphi))
    m, L = float(load_kg), float(tether_m)
    potential = m * g_mps2 * L * (1.0 - np.cos(theta) * np.cos(phi))
    kinetic = 0.5 * m * L * L * (dtheta**2 * np.cos(phi) ** 2 + dphi**2)
    return potential + kinetic


def load_energy(plant: pd.DataFrame, *, t_end_s: float | None = None, load_kg: float = LOAD_KG,
                tether_m: float = TETHER_M) -> dict[str, float]:
    """The load's swing energy over a run, from a ``plant.parquet``-like DataFrame.

    ``plant`` has the columns ``x_theta, x_phi, x_dtheta, x_dphi`` (rad, rad/s) and
    ``t_sim_s`` (s); rows up to ``t_end_s`` (default: all) count. Returns
    ``energy_mean_j`` (time average, the Table IV comparison), ``energy_max_j``,
    ``work_positive_j``, ``max_swing_deg`` (largest ‖η‖ = sqrt(θ² + φ²)) and
    ``duration_s``. ValueError names a missing column or an empty selection.
    """
    missing = [c for c in (*COLUMNS, "t_sim_s") if c not in plant.columns]
    if missing:
        raise ValueError(f"plant log has no column {missing[0]!r}: expected {', '.join((*COLUMNS, 't_sim_s'))} "
                         "(a cargo or rendezvous run's plant.parquet)")
    df = plant if t_end_s is None else plant[plant["t_sim_s"] <= t_end_s + 1e-9]
    if len(df) == 0:
        raise ValueError(f"t_end_s={t_end_s!r}: no rows at or before it (the log starts at {plant['t_sim_s'].min()!r} s)")
    t = df["t_sim_s"].to_numpy(dtype=float)
    theta, phi, dtheta, dphi = (df[c].to_numpy(dtype=float) for c in COLUMNS)
    e = swing_energy_j(theta, phi, dtheta, dphi, load_kg=load_kg, tether_m=tether_m)
    duration = float(t[-1] - t[0])
    area = float(np.sum((e[1:] + e[:-1]) * np.diff(t)) / 2.0)  # the trapezoid rule (numpy 1.26 and 2.x alike)
    mean = area / duration if duration > 0 else float(e[0])
    rises = np.diff(e)
    return {
        "energy_mean_j": mean,
        "energy_max_j": float(e.max()),
        "work_positive_j": float(rises[rises > 0].sum()),
        "max_swing_deg": math.degrees(float(np.sqrt(theta**2 + phi**2).max())),
        "duration_s": duration,
    }


#: CAFVI Table IV (hardware: AscTec Hummingbird, Vicon at 100 Hz, 62 cm tether, 45 g load).
TABLE_IV = {
    "discrete": {"max_swing_deg": 15.21, "energy_j": 0.0070},
    "hoot": {"max_swing_deg": 15.61, "energy_j": 0.0087},
    "manhattan": {"max_swing_deg": 15.95, "energy_j": 0.0105},
    "axial-sum": {"max_swing_deg": 12.20, "energy_j": 0.0080},
    "convex-sum": {"max_swing_deg": 12.36, "energy_j": 0.0031},
}

__all__ = ["COLUMNS", "TABLE_IV", "load_energy", "swing_energy_j"]
