"""Run a controller as if on the target's (slower) computer.

The deployed planner runs on a smaller CPU than this machine's, so a compute that meets
its deadline here can miss it there. :class:`TargetCPU` wraps a controller and scales
each ``act``'s compute time by ``scale`` (the target is ``scale`` times slower):

* it measures the inner ``act``'s compute on this host (``clock``, perf_counter_ns);
* ``lockstep``: it only *reports* the target's compute, ``scale × host`` (the loop uses
  :attr:`TargetCPU.last` ``.target_ns`` as the compute time for its deadline check and
  log), so the run is not slowed down;
* ``realtime``: it busy-waits the extra ``(scale − 1) × host`` before returning, so the
  command leaves when it would on the target and the loop's own deadline check, on the
  wall clock, means what it would mean there. A spin, not a sleep: a sleep wakes up late,
  and the lateness would be added to every tick
  (``docs/decisions/2026-12-17-target-cpu-spins.md``).

The chosen input is never touched: ``act`` returns the inner controller's own object.
A scale below 1 (a faster target) can only be reported, so it is refused in realtime.

Why not a CPU quota: a cgroup-v2 ``cpu.max`` of ``"25000 100000"`` does give a process a
quarter of a core, but in 100 ms periods: a 20 ms control period sees either the full
core or none, not a 4× slower one. Shrinking the period to 1 ms helps but needs the
cgroup's write access, which a user's run may not have. ``os.sched_setaffinity``
(:func:`pin_to_cpu`) only keeps the controller on one core, away from the plant: it
makes the host's compute times steadier, not slower; use it with the scale.

The host compute includes the wrapper's two clock reads, which cost far less than the
noise of a Python ``act`` (the same note has both). In lockstep the reported compute still
varies with this host's load, so a deadline decided on it is as repeatable as the host's
timing.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from transport.clocks import parse_spec

MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class ComputeTiming:
    """One ``act``: host_ns measured here, target_ns = round(scale × host_ns), waited_ns
    spent spinning (realtime only; 0 in lockstep), all in ns."""

    host_ns: int
    target_ns: int
    waited_ns: int


@dataclass(frozen=True)
class TargetCpuConfig:
    """``TargetCpuConfig.from_spec("scale=4,cpu=1")``: the target is ``scale`` times slower
    than this host; ``cpu`` (optional) pins the controller process to that core."""

    scale: float = 1.0
    cpu: int | None = None

    def __post_init__(self) -> None:
        s = self.scale
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and 0 < s <= 1e3):
            raise ValueError(f"TargetCpuConfig.scale={s!r}: expected a finite factor in (0, 1000]")
        if self.cpu is not None and (isinstance(self.cpu, bool) or not isinstance(self.cpu, int) or self.cpu < 0):
            raise ValueError(f"TargetCpuConfig.cpu={self.cpu!r}: expected a CPU index >= 0, or None")

    @property
    def ideal(self) -> bool:
        return self.scale == 1.0 and self.cpu is None

    @classmethod
    def from_spec(cls, spec: str | None) -> TargetCpuConfig:
        what = "target_cpu"

        def scale(text: str) -> float:
            t = text.strip().rstrip("x×")
            try:
                return float(t)
            except ValueError:
                raise ValueError(f"{what}: scale={text!r}: expected a factor such as 4 or 2.5x") from None

        def cpu(text: str) -> int:
            try:
                return int(text)
            except ValueError:
                raise ValueError(f"{what}: cpu={text!r}: expected a CPU index >= 0") from None

        values = parse_spec(what, spec, {"scale": scale, "cpu": cpu})
        try:
            return cls(**values)  # type: ignore[arg-type]
        except ValueError as exc:
            raise ValueError(f"{what}: {exc} (in {spec!r})") from None

    def to_spec(self) -> str:
        parts = [] if self.scale == 1.0 else [f"scale={self.scale!r}"]
        if self.cpu is not None:
            parts.append(f"cpu={self.cpu}")
        return ",".join(parts)


class TargetCPU:
    """Wraps ``controller`` (``reset(info)``, ``act(observation, t_s)``) to compute as if on a
    CPU ``scale`` times slower, in ``mode`` ``"lockstep"`` or ``"realtime"`` (module docstring).

    ``clock`` returns ns (default ``time.perf_counter_ns``; tests give a fake one).
    After each ``act``, :attr:`last` holds its :class:`ComputeTiming`.
    """

    def __init__(self, controller: Any, scale: float, mode: str,
                 clock: Callable[[], int] = time.perf_counter_ns) -> None:
        TargetCpuConfig(scale=scale)  # validates the factor
        if mode not in MODES:
            raise ValueError(f"mode={mode!r}: expected one of {', '.join(MODES)}")
        if mode == "realtime" and scale < 1.0:
            raise ValueError(f"scale={scale!r} in realtime: expected >= 1 (a faster target can only be reported, in lockstep)")
        self.controller = controller
        self.scale = float(scale)
        self.mode = mode
        self._clock = clock
        self.last: ComputeTiming | None = None

    def reset(self, info: dict) -> None:
        self.controller.reset(info)

    def act(self, observation: np.ndarray, t_s: float) -> Any:
        clock = self._clock
        t0 = clock()
        u = self.controller.act(observation, t_s)
        t1 = clock()
        host = t1 - t0
        target = round(host * self.scale)
        waited = 0
        if self.mode == "realtime" and target > host:
            until = t0 + target
            now = t1
            while now < until:  # spin: see the module docstring
                now = clock()
            waited = now - t1
        self.last = ComputeTiming(host_ns=host, target_ns=target, waited_ns=waited)
        return u


def pin_to_cpu(cpu: int) -> set[int]:
    """Keep this process on core ``cpu`` (``os.sched_setaffinity``); returns the previous set
    so the caller can restore it. ValueError if the OS does not offer it or the core is not
    available to this process."""
    if not hasattr(os, "sched_setaffinity"):
        raise ValueError("pin_to_cpu: this OS has no sched_setaffinity (Linux only)")
    before = os.sched_getaffinity(0)
    if cpu not in before:
        raise ValueError(f"cpu={cpu!r}: expected one of the cores this process may use, {sorted(before)}")
    os.sched_setaffinity(0, {cpu})
    return before


__all__ = ["ComputeTiming", "TargetCPU", "TargetCpuConfig", "pin_to_cpu"]
