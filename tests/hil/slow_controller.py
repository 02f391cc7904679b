"""Plug-in controllers used by the two-process tests (loaded by the controller process)."""

from __future__ import annotations

import time

import numpy as np


class SlowEveryFifth:
    """Hover (zero input), but on every fifth tick (k = 5, 10, ...) sleep 3 deadlines (0.06 s at 50 Hz)."""

    def reset(self, info):
        self.rate_hz = float(info["rate_hz"])
        self.n = len(info["cmd_names"])

    def act(self, observation, t_s):
        k = round(t_s * self.rate_hz)
        if k > 0 and k % 5 == 0:
            time.sleep(3.0 / self.rate_hz)
        return np.zeros(self.n)


class ParamHold:
    """Commands ax = params["ax"] (from `hil run --params FILE`), to show plug-ins get their parameters."""

    def reset(self, info):
        self.ax = float(info["params"]["ax"])

    def act(self, observation, t_s):
        return np.array([self.ax, 0.0, 0.0])


class DiesAtTick20:
    """Hover, then end the whole controller process at tick 20 (as a segfault in a controller would)."""

    def reset(self, info):
        self.rate_hz = float(info["rate_hz"])
        self.n = len(info["cmd_names"])

    def act(self, observation, t_s):
        if round(t_s * self.rate_hz) >= 20:
            import os

            os._exit(3)
        return np.zeros(self.n)


class FailsInReset:
    """A controller that cannot start: its reset raises."""

    def reset(self, info):
        raise RuntimeError("no calibration file")

    def act(self, observation, t_s):
        return np.zeros(3)


class Wiggle:
    """Half the input range, each component a sine of its own frequency: moves every world's
    bodies (and the quadruped's gait) so that state a world kept from a run before would show."""

    def reset(self, info):
        self.hi = np.asarray(info["cmd_hi"], dtype=float)
        self.lo = np.asarray(info["cmd_lo"], dtype=float)
        self.f = 0.7 + 0.45 * np.arange(len(self.hi))

    def act(self, observation, t_s):
        mid, half = (self.hi + self.lo) / 2, (self.hi - self.lo) / 2
        return mid + 0.5 * half * np.sin(2 * np.pi * self.f * t_s)
