"""An example plug-in controller: PD position control for the cargo task.

Run it in the harness without touching the package:

    hil run --task cargo --controller examples.pd_hover:PDHover --mode lockstep --out runs/pd

(from the repository root, or anywhere ``examples`` is importable). It uses only the
observation it is sent, ordered [p (3), v (3), η (2), η̇ (2)] in m, m/s, rad, rad/s, and
ignores the load swing, so it shows what a swing-unaware controller does.
"""

from __future__ import annotations

import numpy as np


class PDHover:
    """u = -kp·p - kd·v, within the plant's declared bounds."""

    def __init__(self, kp: float = 1.2, kd: float = 1.8) -> None:
        self.kp, self.kd = kp, kd
        self.lo = self.hi = None

    def reset(self, info: dict) -> None:
        names = list(info["obs_names"]) if "obs_names" in info else None
        if names is not None and names[:6] != ["px", "py", "pz", "vx", "vy", "vz"]:
            raise ValueError(f"PDHover expects a cargo observation starting px..vz, got {names}")
        self.lo = np.asarray(info["cmd_lo"], dtype=float)
        self.hi = np.asarray(info["cmd_hi"], dtype=float)

    def act(self, observation: np.ndarray, t_s: float) -> np.ndarray:
        p, v = observation[0:3], observation[3:6]
        return np.clip(-self.kp * p - self.kd * v, self.lo, self.hi)
