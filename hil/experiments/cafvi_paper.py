"""What the CAFVI paper reports, to lay our numbers beside: its names of the policies, Table III
(cargo delivery, Section IV-B) and the rendezvous outcomes of Section IV-C.

The tables' keys are the CLI names of the policies (:data:`hil.config.CAFVI_POLICIES`), in the
order the paper lists them.
"""

from __future__ import annotations

LABEL = {
    "discrete": "Discrete",
    "hoot": "HOOT",
    "manhattan": "Manhattan",
    "axial-sum": "Axial Sum",
    "convex-sum": "Convex Sum",
}
"""The CAFVI policies by their names in the paper's tables."""

TABLE3 = {
    "discrete": {"completed_pct": 70.0, "t": (10.81, 3.12), "p_cm": (0.98, 0.33), "eta": (0.16, 0.14),
                 "max_eta": (11.96, 1.63), "compute": (0.81, 0.23)},
    "hoot": {"completed_pct": 100.0, "t": (8.49, 1.33), "p_cm": (0.83, 0.27), "eta": (0.18, 0.20),
             "max_eta": (12.93, 1.49), "compute": (0.48, 0.07)},
    "manhattan": {"completed_pct": 100.0, "t": (8.66, 1.68), "p_cm": (0.89, 0.19), "eta": (0.15, 0.16),
                  "max_eta": (12.24, 1.58), "compute": (0.24, 0.05)},
    "axial-sum": {"completed_pct": 100.0, "t": (8.55, 1.56), "p_cm": (0.85, 0.22), "eta": (0.20, 0.18),
                  "max_eta": (12.61, 1.55), "compute": (0.17, 0.03)},
    "convex-sum": {"completed_pct": 100.0, "t": (9.61, 1.62), "p_cm": (0.97, 0.07), "eta": (0.03, 0.06),
                   "max_eta": (9.52, 1.29), "compute": (0.14, 0.02)},
}
"""CAFVI Table III (100 trials, Matlab, one core), per policy: percent completed, and mean and
standard deviation of time to goal (s), final distance (cm), final swing (deg), maximum swing
(deg) and compute time (s)."""

RENDEZVOUS = {
    "convex-sum": {"solved": True, "trajectory_s": 8.54, "compute_s": 0.12},
    "hoot": {"solved": False, "trajectory_s": 20.0, "compute_s": None},
    "discrete": {"solved": False, "trajectory_s": None, "compute_s": None},
}
"""CAFVI Section IV-C: Convex Sum finds an 8.54 s trajectory in 0.12 s of compute; HOOT fails
(it destabilises the system and terminates after 20 s); discrete "yields similar results as HOOT"."""
