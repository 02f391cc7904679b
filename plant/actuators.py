"""From commanded to realised input: an actuator between the link and the physics.

An :class:`Actuator` is a saturated, rate-limited first-order lag per input channel,
integrated exactly over each physics substep of ``dt_s`` under the held command u:

    c  = clip(u, −limit, +limit)                 (saturation of what can be asked for)
    ẏ  = clip((c − y) / tau, −rate, +rate)        (lag with time constant tau, slew limit rate)

Without the rate limit the exact step is y' = c + (y − c)·a with a = exp(−dt/tau), so a
unit step reaches 1 − a^k = 1 − exp(−k·dt/tau) after k substeps: 1 − 1/e at t = tau,
exactly up to rounding. With it, y slews at ``rate`` until |c − y| = rate·tau and decays
exponentially from there; both phases are solved in closed form, so the result does not
depend on the physics rate. ``tau = 0`` is no lag (with a rate limit: a pure slew).

What the world receives for the substep is the *mean* of y over it (:meth:`Actuator.step`),
so the impulse a force actuator delivers equals the continuous model's exactly; ``y``
(:attr:`Actuator.y`) is the value at the substep's end, for the log.

The model is deterministic (no noise: nothing here draws random numbers), and the
``ideal`` actuator (tau 0, no rate limit, no saturation) returns the command's own bits.

How the plant loop drives it (per physics substep, command u in force):

    u_applied = actuator.step(u)                  # the mean of y over [t, t + dt]
    world.step(u_applied, dt_phys)                # one substep (instead of one chunk)
    ...
    log per tick: the commanded u (``u_<name>``) and ``actuator.y`` (realised, end of tick)

With :attr:`Actuator.ideal` the loop may keep stepping the world in chunks.

Presets (:data:`PRESETS`; the reasons are in docs/realism.md):

``ideal``        none of it: the command is the input.
``hummingbird``  (cargo, rendezvous: commanded body acceleration, m/s^2) tau 80 ms, slew
                 29.4 m/s^3, saturation 3 m/s^2. A quadrotor realises a horizontal
                 acceleration by tilting, so the acceleration follows the attitude loop:
                 tau = 80 ms is a closed attitude loop settling (3·tau) in about 0.25 s;
                 the slew is g times a 3 rad/s tilt-rate limit; 3 m/s^2 is the paper's
                 input bound. Thrust (z) is faster in reality; one tau for all axes is
                 the conservative choice.
``servo``        (quadruped: commanded hip offsets, rad) tau 30 ms, slew 5 rad/s,
                 saturation 0.35 rad: a hobby-class position servo (AX-12 class: about 5 Hz
                 loaded position bandwidth, 1/(2π·5 Hz) = 32 ms; 59 rpm = 6.2 rad/s no-load
                 speed, less loaded). The torque limit is the world's own
                 ``SpringDogConfig.hip_max_torque_nm`` (PyBullet's hip motor); the lag acts
                 on the offset u, not on the CPG's part of the hip angle (inside the world).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Mapping, Sequence

import numpy as np

from transport.spec import ANGLE, LENGTH, TIME, check_number, fmt, parse_spec, per, quantity

_ACCEL = per(LENGTH, "/s^2")
_LIMIT_UNITS = {**_ACCEL, **ANGLE}  # the command's unit: m/s^2 (quadrotor) or rad (hips)
_RATE_UNITS = {**per(LENGTH, "/s^3"), **per(ANGLE, "/s")}


@dataclass(frozen=True)
class ActuatorConfig:
    """An actuator, by configuration: ``ActuatorConfig.from_spec("preset=hummingbird,tau=100ms")``.

    preset:      the preset the fields started from (``ideal``, ``hummingbird``, ``servo``).
    tau_s:       time constant of the first-order lag, s (0: none).
    rate_limit:  largest |dy/dt|, command units per second (inf: none).
    limit:       saturation |y| <= limit, command units (inf: none; the world still clips
                 to its own command box).
    """

    preset: str = "ideal"
    tau_s: float = 0.0
    rate_limit: float = math.inf
    limit: float = math.inf

    def __post_init__(self) -> None:
        if self.preset not in _PRESET_NAMES:
            raise ValueError(f"ActuatorConfig.preset={self.preset!r}: expected one of {', '.join(_PRESET_NAMES)}")
        check_number("ActuatorConfig", "tau_s", self.tau_s, 0.0, 60.0)
        check_number("ActuatorConfig", "rate_limit", self.rate_limit, 0.0, math.inf, lo_open=True)
        check_number("ActuatorConfig", "limit", self.limit, 0.0, math.inf, lo_open=True)

    @property
    def ideal(self) -> bool:
        return self.tau_s == 0.0 and self.rate_limit == math.inf and self.limit == math.inf

    @classmethod
    def from_spec(cls, spec: str | None) -> ActuatorConfig:
        """Parse ``"preset=hummingbird,tau=100ms,rate=20m/s^3,limit=2m/s^2"``: the preset
        first (default ``ideal``), then the keys given override it. ``tau`` is a duration;
        ``rate`` and ``limit`` are plain numbers in the command's unit (per second for
        ``rate``), or carry a unit (m/s^3 and m/s^2, or rad/s, deg/s and rad, deg), or are
        ``inf`` for none. Raises ValueError naming the key, the bad value
        and what was expected."""
        what = "actuator"

        def preset(text: str) -> str:
            if text not in PRESETS:
                raise ValueError(f"{what}: preset={text!r}: expected one of {', '.join(PRESETS)}")
            return text

        def unbounded(key: str, units: Mapping[str, float]):
            def parse(text: str) -> float:
                t = text.strip()
                if t.lower() in ("inf", "none", "off"):
                    return math.inf
                try:
                    return float(t)  # a plain number is in the command's own unit
                except ValueError:
                    return quantity(what, key, text, units)
            return parse

        values = parse_spec(what, spec, {
            "preset": preset,
            "tau": lambda t: quantity(what, "tau", t, TIME),
            "rate": unbounded("rate", _RATE_UNITS),
            "limit": unbounded("limit", _LIMIT_UNITS),
        })
        base = PRESETS[values.pop("preset", "ideal")]  # type: ignore[index]
        names = {"tau": "tau_s", "rate": "rate_limit", "limit": "limit"}
        try:
            return replace(base, **{names[k]: v for k, v in values.items()})
        except ValueError as exc:
            raise ValueError(f"{what}: {exc} (in {spec!r})") from None

    def to_spec(self) -> str:
        """The inverse of :meth:`from_spec`: the preset, then the fields that differ from it
        (tau in s; rate and limit as plain numbers in the command's unit)."""
        base = PRESETS[self.preset]
        parts = [f"preset={self.preset}"]
        if self.tau_s != base.tau_s:
            parts.append(f"tau={fmt(self.tau_s, 's')}")
        for key, name in (("rate", "rate_limit"), ("limit", "limit")):
            v = getattr(self, name)
            if v != getattr(base, name):
                parts.append(f"{key}={v!r}")  # plain: the command's unit (per second for rate); inf for none
        return ",".join(parts)


_PRESET_NAMES = ("ideal", "hummingbird", "servo")
G_MPS2 = 9.81
HUMMINGBIRD_TILT_RATE_RADPS = 3.0

PRESETS: Mapping[str, ActuatorConfig] = {
    "ideal": ActuatorConfig(),
    "hummingbird": ActuatorConfig(preset="hummingbird", tau_s=0.080,
                                  rate_limit=G_MPS2 * HUMMINGBIRD_TILT_RATE_RADPS, limit=3.0),
    "servo": ActuatorConfig(preset="servo", tau_s=0.030, rate_limit=5.0, limit=0.35),
}


def _channel(value: float | Sequence[float], n: int, name: str) -> list[float]:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)) if np.ndim(value) == 0 else np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} has shape {arr.shape}: expected a number or ({n},), one per input channel")
    return [float(v) for v in arr]


class Actuator:
    """The lag / slew / saturation model over ``n`` input channels, stepped every ``dt_s``.

    ``tau_s``, ``rate_limit`` and ``limit`` may be given per channel (sequences of ``n``)
    to override the config's single values; ``u0`` is the realised input at reset (zeros).
    """

    def __init__(self, cfg: ActuatorConfig, n: int, dt_s: float, u0: Sequence[float] | None = None, *,
                 tau_s: Sequence[float] | None = None, rate_limit: Sequence[float] | None = None,
                 limit: Sequence[float] | None = None) -> None:
        if not isinstance(cfg, ActuatorConfig):
            raise ValueError(f"cfg={cfg!r}: expected an ActuatorConfig")
        self.cfg = cfg
        self.n = int(n)
        self.dt_s = check_number("Actuator", "dt_s", dt_s, 0.0, 60.0, lo_open=True)
        self._tau = _channel(cfg.tau_s if tau_s is None else tau_s, self.n, "tau_s")
        self._rate = _channel(cfg.rate_limit if rate_limit is None else rate_limit, self.n, "rate_limit")
        self._limit = _channel(cfg.limit if limit is None else limit, self.n, "limit")
        for i in range(self.n):
            check_number("Actuator", f"tau_s[{i}]", self._tau[i], 0.0, 60.0)
            check_number("Actuator", f"rate_limit[{i}]", self._rate[i], 0.0, math.inf, lo_open=True)
            check_number("Actuator", f"limit[{i}]", self._limit[i], 0.0, math.inf, lo_open=True)
        dt = self.dt_s
        self._a = [math.exp(-dt / t) if t > 0 else 0.0 for t in self._tau]  # decay per substep
        self._mean_gain = [t / dt * (1.0 - a) if t > 0 else 0.0 for t, a in zip(self._tau, self._a)]
        self.ideal = all(t == 0.0 for t in self._tau) and all(r == math.inf for r in self._rate) and all(
            lim == math.inf for lim in self._limit)
        self.reset(u0)

    @classmethod
    def for_world(cls, cfg: ActuatorConfig, world, u0: Sequence[float] | None = None) -> Actuator:
        """An actuator for ``world``'s commands, stepped at its physics rate."""
        return cls(cfg, world.cmd_dim, 1.0 / world.physics_hz, u0)

    def reset(self, u0: Sequence[float] | None = None) -> None:
        """Set the realised input to ``u0`` (saturated; default zeros)."""
        y = [0.0] * self.n if u0 is None else _channel(u0, self.n, "u0")
        self._y = [min(max(v, -lim), lim) for v, lim in zip(y, self._limit)]

    @property
    def y(self) -> np.ndarray:
        """The realised input now (the end of the last substep), in command units."""
        return np.array(self._y)

    def step(self, u_cmd: Sequence[float] | np.ndarray) -> np.ndarray:
        """Advance one substep under the held command ``u_cmd``; returns the input to apply
        over it (the mean of the realised input across the substep)."""
        u = u_cmd.tolist() if isinstance(u_cmd, np.ndarray) else [float(v) for v in u_cmd]
        if len(u) != self.n:
            raise ValueError(f"u_cmd has {len(u)} entries: expected {self.n}")
        return np.array(self._step(u))

    def _step(self, u: list[float]) -> list[float]:
        """:meth:`step` on a checked list of floats, returning a list (pure Python: numpy's
        per-call overhead dominates for 2-5 channels, and this runs at the physics rate)."""
        if self.ideal:
            self._y = u
            return list(u)
        dt, out, y_new = self.dt_s, [], []
        for ui, y0, lim, tau, r, a, gain in zip(u, self._y, self._limit, self._tau, self._rate, self._a, self._mean_gain):
            c = ui if ui < lim else lim
            if c < -lim:
                c = -lim
            e0 = c - y0  # the error still to close
            size = e0 if e0 >= 0 else -e0
            if r == math.inf or size <= r * tau:  # plain exponential (stays in the linear region)
                e1 = e0 * a
                e_mean = e0 * gain
            else:  # slew at r until |e| = r·tau, then exponential
                s = 1.0 if e0 > 0 else -1.0
                t1 = (size - r * tau) / r
                if t1 >= dt:
                    e1 = e0 - s * r * dt
                    e_mean = e0 - s * r * dt / 2.0
                else:
                    rest = dt - t1
                    if tau > 0:
                        decay = math.exp(-rest / tau)
                        e1 = s * r * tau * decay
                        area = (size + r * tau) / 2.0 * t1 + r * tau * tau * (1.0 - decay)
                    else:
                        e1 = 0.0
                        area = size / 2.0 * t1
                    e_mean = s * area / dt
            y_new.append(c - e1)
            out.append(c - e_mean)
        self._y = y_new
        return out


@dataclass(frozen=True)
class Segment:
    """What :func:`step_through` did.

    clipped:       the world clipped at least one substep's input to its command box.
    applied_mean:  the input the world received, averaged over the segment (command units).
    y_end:         the actuator's realised input at the segment's end (the command if none).
    substeps:      physics substeps taken.
    samples:       sensor samples taken inside the segment (its start included, its end not).
    """

    clipped: bool
    applied_mean: np.ndarray
    y_end: np.ndarray
    substeps: int
    samples: int


def step_through(world, command: Sequence[float] | np.ndarray, n_substeps: int,
                 actuator: Actuator | None = None, sensor=None) -> Segment:
    """Hold ``command`` for ``n_substeps`` physics substeps through the actuator, offering
    the state to the sensor at its sample instants: the plant loop's
    ``world.step(u, n * dt)`` with the realism models in between.

    Per substep starting at simulated time t = ``world.t_sim_s``: if ``sensor.due(t)``
    (a sensor with ``rate_hz > 0``), ``sensor.sample(t, world.observe())``; then the world
    takes one substep under ``actuator.step(command)``. Without an actuator (or an ideal
    one) the world is stepped in chunks between sample instants, exactly as one
    ``world.step`` would (same bits). The tick's own sample, at the segment's end, is the
    caller's: ``if sensor.due(t): sensor.sample(t, obs)`` before ``sensor.read(t)``.
    A sensor with ``rate_hz = 0`` is never sampled here (only at ticks, by the caller).
    """
    n = int(n_substeps)
    dt = 1.0 / world.physics_hz
    u = np.asarray(command, dtype=float)
    timed = sensor is not None and math.isfinite(sensor.next_due_s())
    clipped, samples, total = False, 0, np.zeros(u.shape)  # total: the applied input summed over substeps
    if actuator is None or actuator.ideal:
        j = 0
        while j < n:
            if timed and sensor.due(world.t_sim_s):
                sensor.sample(world.t_sim_s, world.observe())
                samples += 1
            j_end = n
            if timed:  # stop at the next sample instant inside the segment
                due = sensor.next_due_s()
                j_due = j + max(1, math.ceil((due - world.t_sim_s) / dt - 1e-9))
                j_end = min(n, j_due)
            result = world.step(u, (j_end - j) * dt)
            clipped = clipped or result.clipped
            total = total + result.command * (j_end - j)
            j = j_end
        if actuator is not None:
            actuator.reset(u)  # an ideal actuator's output is the command
        return Segment(clipped, total / max(n, 1), u.copy(), n, samples)
    u_list = u.tolist()
    if len(u_list) != actuator.n:
        raise ValueError(f"command has {len(u_list)} entries: expected {actuator.n}")
    for _ in range(n):
        if timed and sensor.due(world.t_sim_s):
            sensor.sample(world.t_sim_s, world.observe())
            samples += 1
        result = world.step(actuator._step(u_list), dt)
        clipped = clipped or result.clipped
        total += result.command
    return Segment(clipped, total / max(n, 1), actuator.y, n, samples)


__all__ = ["Actuator", "ActuatorConfig", "PRESETS", "Segment", "step_through"]
