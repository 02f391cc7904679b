"""What the controller is told about the state: a sensor between the physics and the link.

A :class:`Sensor` turns the true state stream into measurements, in *simulated* time:

* **Sample rate** ``rate_hz``, independent of the control rate: samples are taken at
  t_n = n / rate_hz (the first substep at or after each instant; choose ``physics_hz``
  a multiple of ``rate_hz`` for exact instants). Between samples the newest one is held
  (sample-and-hold). ``rate_hz = 0`` samples whenever :meth:`Sensor.sample` is called.
* **Latency** ``latency_s``: a sample taken at t becomes readable at t + latency.
* **Noise** per channel class (a channel's class is its unit: ``m`` position, ``m/s``
  velocity, ``rad`` angle, ``rad/s`` angular rate; other units are passed through):
  white Gaussian ``noise``, a constant bias drawn once per reset with std ``bias``, a
  bias random walk ``walk`` (std grows as walk·sqrt(t): odometry drift, gyro bias) and
  quantisation ``quant`` (an encoder's step). measured = quant(x + bias + white).
* **Dropouts**: a sample is missing with probability ``drop``; with ``burst`` > 1 the
  missing samples come in bursts of that mean length (a two-state Markov chain, the
  Gilbert-Elliott model, with the same long-run rate ``drop``). A missing sample is
  never readable; the controller keeps the previous one, with its older stamp.

Every measurement is stamped with its sample time ``t_sample_s``: the controller sees
when the value was true, not when it arrived. Randomness comes from three streams
spawned from one seed (noise, bias, dropouts), each drawing a fixed number of values per
sample whatever the parameters, so a seed gives the same bits every run, and changing a
noise level does not move the dropouts. A channel with no noise, bias, walk or
quantisation is copied untouched: the ``ideal`` sensor returns exactly what it was given.

How the plant loop drives it (per physics substep at simulated time t, state x(t)):

    if sensor.due(t):  sensor.sample(t, world.observe())       # the world is read only when due
    ...
    at tick k (t_k):   sensor.sample(t_k, obs) if sensor.due(t_k)
                       got = sensor.read(t_k)                    # (x_measured, t_sample_s) or None
                       send State(x=got[0], t_sim_ns=round(got[1] * 1e9), ...)

``next_due_s()`` gives the next sample instant, so a loop that steps the world in chunks
can stop there. ``rate_hz = 0`` is never "due" between calls: call ``sample`` at the tick.

Presets (:data:`PRESETS`; the reasons are in docs/realism.md):

``ideal``
    rate 0 (every call), no latency, no noise, no dropouts: bit-identical to no sensor.
``mocap`` (cargo, rendezvous; the paper's Vicon at 100 Hz)
    100 Hz, 5 ms latency; position noise 0.5 mm. The rest is derived from it:
    velocities are a 10-sample least-squares slope of the positions (0.1 s window), whose
    noise is σ_p·sqrt(12 / (n(n²−1)))/T = 0.11·σ_p/T = 5.5 mm/s; the load angles come
    from the body's and the load's positions 0.62 m apart, σ_η = sqrt(2)·σ_p/L =
    1.14 mrad (0.065°); their rates by the same slope, 0.11·σ_η/T = 12.6 mrad/s
    (0.72°/s). Dropouts 0.2 % in bursts of 3 samples (markers occluded by the swing).
    The slope's own delay (half its window) is not modelled; add it to ``latency``.
``imu_encoder`` (quadruped)
    200 Hz, 2 ms latency; hips by 12-bit absolute encoders (2π/4096 = 1.53 mrad steps,
    no further noise); position by leg/IMU odometry: 2 mm white noise plus a random walk
    of 10 mm/sqrt(s) (about 3 cm of drift after a 10 s walk), no dropouts.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields, replace
from typing import Mapping, Sequence

import numpy as np

from plant.models import TETHER_M
from transport.spec import ANGLE, FREQUENCY, LENGTH, TIME, check_number, fmt, integer, parse_spec, per, quantity

_EPS_S = 1e-9  # simulated-time tolerance: 0.1 + 0.2 must count as 0.3
CLASSES = ("pos", "vel", "ang", "rate")
UNIT_CLASS = {"m": "pos", "m/s": "vel", "rad": "ang", "rad/s": "rate"}
_SI = {"pos": "m", "vel": "m/s", "ang": "rad", "rate": "rad/s"}
_UNITS = {"pos": LENGTH, "vel": per(LENGTH, "/s"), "ang": ANGLE, "rate": per(ANGLE, "/s")}
_WALK_UNITS = {"pos": per(LENGTH, "/sqrt(s)"), "vel": per(LENGTH, "/s/sqrt(s)"),
               "ang": per(ANGLE, "/sqrt(s)"), "rate": per(ANGLE, "/s/sqrt(s)")}


@dataclass(frozen=True)
class ChannelNoise:
    """The errors of one channel class, in its SI unit (``walk``: unit/sqrt(s)).

    noise:  std of the white Gaussian noise added to each sample.
    bias:   std of the constant bias drawn at each reset.
    walk:   random-walk intensity of the bias: after t seconds its std has grown by walk·sqrt(t).
    quant:  quantisation step (0: none); the measurement is rounded to a multiple of it.
    """

    noise: float = 0.0
    bias: float = 0.0
    walk: float = 0.0
    quant: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_number("ChannelNoise", f.name, getattr(self, f.name), 0.0, 1e6)

    @property
    def ideal(self) -> bool:
        return self.noise == 0.0 and self.bias == 0.0 and self.walk == 0.0 and self.quant == 0.0


@dataclass(frozen=True)
class SensorConfig:
    """A sensor, by configuration: ``SensorConfig.from_spec("preset=mocap,latency=10ms")``.

    preset:     the preset the fields started from (``ideal``, ``mocap``, ``imu_encoder``).
    rate_hz:    sample rate, Hz (0: sample at every :meth:`Sensor.sample` call).
    latency_s:  time from a sample to its availability, s.
    pos, vel, ang, rate:  :class:`ChannelNoise` of the m, m/s, rad and rad/s channels.
    drop:       probability that a sample is missing.
    burst:      mean length of a run of missing samples (1: independent dropouts).
    seed:       seed of the noise, bias and dropout streams.
    """

    preset: str = "ideal"
    rate_hz: float = 0.0
    latency_s: float = 0.0
    pos: ChannelNoise = field(default_factory=ChannelNoise)
    vel: ChannelNoise = field(default_factory=ChannelNoise)
    ang: ChannelNoise = field(default_factory=ChannelNoise)
    rate: ChannelNoise = field(default_factory=ChannelNoise)
    drop: float = 0.0
    burst: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.preset not in _PRESET_NAMES:
            raise ValueError(f"SensorConfig.preset={self.preset!r}: expected one of {', '.join(_PRESET_NAMES)}")
        check_number("SensorConfig", "rate_hz", self.rate_hz, 0.0, 1e6)
        check_number("SensorConfig", "latency_s", self.latency_s, 0.0, 60.0)
        for name in CLASSES:
            if not isinstance(getattr(self, name), ChannelNoise):
                raise ValueError(f"SensorConfig.{name}={getattr(self, name)!r}: expected a ChannelNoise")
        check_number("SensorConfig", "drop", self.drop, 0.0, 1.0)
        if self.drop == 1.0:
            raise ValueError("SensorConfig.drop=1.0: expected a probability < 1 (a sensor that never delivers)")
        check_number("SensorConfig", "burst", self.burst, 1.0, 1e6)
        if self.burst > 1.0 and self.drop > self.burst / (self.burst + 1.0):
            raise ValueError(
                f"SensorConfig.drop={self.drop!r} with burst={self.burst!r}: expected drop <= burst / (burst + 1) "
                f"= {self.burst / (self.burst + 1.0):.6g} (bursts that long cannot be that frequent)"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"SensorConfig.seed={self.seed!r}: expected a non-negative integer")

    @property
    def ideal(self) -> bool:
        return (self.rate_hz == 0.0 and self.latency_s == 0.0 and self.drop == 0.0
                and all(getattr(self, c).ideal for c in CLASSES))

    # -- specs -------------------------------------------------------------------------
    @classmethod
    def from_spec(cls, spec: str | None, seed: int | None = None) -> SensorConfig:
        """Parse ``"preset=mocap,latency=5ms,noise_pos=0.5mm"``: the preset first (default
        ``ideal``), then the keys given override it. Keys: ``preset``, ``rate`` (Hz, kHz),
        ``latency`` (s, ms, us), ``noise_<c>``, ``bias_<c>``, ``walk_<c>``, ``quant_<c>`` for
        c in pos (m, mm, ...), vel (m/s, mm/s, ...), ang (rad, mrad, deg), rate (rad/s,
        deg/s, ...) with walks per sqrt(s) (``walk_pos=10mm/sqrt(s)``), ``drop`` (0.01 or
        1%), ``burst`` (samples, >= 1), ``seed``. ``seed`` here overrides the argument.
        Raises ValueError naming the key, the bad value and what was expected."""
        what = "sensor"

        def preset(text: str) -> str:
            if text not in PRESETS:
                raise ValueError(f"{what}: preset={text!r}: expected one of {', '.join(PRESETS)}")
            return text

        parsers = {
            "preset": preset,
            "rate": lambda t: quantity(what, "rate", t, FREQUENCY),
            "latency": lambda t: quantity(what, "latency", t, TIME),
        }
        for c in CLASSES:
            for kind in ("noise", "bias", "quant"):
                parsers[f"{kind}_{c}"] = (lambda key, units: lambda t: quantity(what, key, t, units))(f"{kind}_{c}", _UNITS[c])
            parsers[f"walk_{c}"] = (lambda key, units: lambda t: quantity(what, key, t, units))(f"walk_{c}", _WALK_UNITS[c])
        parsers["drop"] = lambda t: quantity(what, "drop", t, None)
        parsers["burst"] = lambda t: quantity(what, "burst", t, None)
        parsers["seed"] = lambda t: integer(what, "seed", t)
        values = parse_spec(what, spec, parsers)
        base = PRESETS[values.pop("preset", "ideal")]  # type: ignore[index]
        if seed is not None and "seed" not in values:
            values["seed"] = seed
        top = {k: values.pop(k) for k in list(values) if k in ("drop", "burst", "seed")}
        if "rate" in values:
            top["rate_hz"] = values.pop("rate")
        if "latency" in values:
            top["latency_s"] = values.pop("latency")
        for c in CLASSES:
            mine = {k.split("_")[0]: values.pop(k) for k in list(values) if k.endswith(f"_{c}")}
            if mine:
                try:
                    top[c] = replace(getattr(base, c), **mine)
                except ValueError as exc:
                    raise ValueError(f"{what}: {exc} (in {spec!r})") from None
        try:
            return replace(base, **top)
        except ValueError as exc:
            raise ValueError(f"{what}: {exc} (in {spec!r})") from None

    def to_spec(self) -> str:
        """The inverse of :meth:`from_spec`: the preset, then the fields that differ from it
        (in SI units, written so that they parse back to the same floats)."""
        base = PRESETS[self.preset]
        parts = [f"preset={self.preset}"]
        if self.rate_hz != base.rate_hz:
            parts.append(f"rate={fmt(self.rate_hz, 'Hz')}")
        if self.latency_s != base.latency_s:
            parts.append(f"latency={fmt(self.latency_s, 's')}")
        for c in CLASSES:
            mine, theirs = getattr(self, c), getattr(base, c)
            for kind in ("noise", "bias", "walk", "quant"):
                v = getattr(mine, kind)
                if v != getattr(theirs, kind):
                    unit = _SI[c] + ("/sqrt(s)" if kind == "walk" else "")
                    parts.append(f"{kind}_{c}={fmt(v, unit)}")
        if self.drop != base.drop:
            parts.append(f"drop={self.drop!r}")
        if self.burst != base.burst:
            parts.append(f"burst={self.burst!r}")
        if self.seed != base.seed:
            parts.append(f"seed={self.seed}")
        return ",".join(parts)


_PRESET_NAMES = ("ideal", "mocap", "imu_encoder")

# Vicon-like motion capture (module docstring): 0.5 mm positions, the rest derived.
MOCAP_RATE_HZ = 100.0
MOCAP_POS_M = 0.5e-3
SLOPE_WINDOW = 10  # samples in the least-squares velocity estimate
SLOPE_GAIN = math.sqrt(12.0 / (SLOPE_WINDOW * (SLOPE_WINDOW**2 - 1)))  # std of the slope per unit std per sample
MOCAP_ANG_RAD = math.sqrt(2.0) * MOCAP_POS_M / TETHER_M
ENCODER_COUNTS = 4096  # 12-bit absolute encoder per hip

PRESETS: Mapping[str, SensorConfig] = {
    "ideal": SensorConfig(),
    "mocap": SensorConfig(
        preset="mocap",
        rate_hz=MOCAP_RATE_HZ,
        latency_s=0.005,
        pos=ChannelNoise(noise=MOCAP_POS_M),
        vel=ChannelNoise(noise=SLOPE_GAIN * MOCAP_POS_M * MOCAP_RATE_HZ),
        ang=ChannelNoise(noise=MOCAP_ANG_RAD),
        rate=ChannelNoise(noise=SLOPE_GAIN * MOCAP_ANG_RAD * MOCAP_RATE_HZ),
        drop=0.002,
        burst=3.0,
    ),
    "imu_encoder": SensorConfig(
        preset="imu_encoder",
        rate_hz=200.0,
        latency_s=0.002,
        pos=ChannelNoise(noise=0.002, walk=0.010),
        ang=ChannelNoise(quant=2.0 * math.pi / ENCODER_COUNTS),
    ),
}


def _enter_burst_p(drop: float, burst: float) -> float:
    """P(good → missing) of the Gilbert-Elliott chain whose long-run missing rate is
    ``drop`` and whose runs of missing samples last ``burst`` samples on average:
    P(missing → good) = 1/burst, and drop = p_in / (p_in + 1/burst)."""
    p_out = 1.0 / burst
    return min(1.0, drop * p_out / (1.0 - drop))  # <= 1 when drop <= burst / (burst + 1), checked


class Sensor:
    """A seeded sensor over a state vector whose channels have ``units`` (module docstring).

    ``seed`` (default ``cfg.seed``) seeds the streams; :meth:`reset` restarts them.
    """

    def __init__(self, cfg: SensorConfig, units: Sequence[str], seed: int | None = None) -> None:
        if not isinstance(cfg, SensorConfig):
            raise ValueError(f"cfg={cfg!r}: expected a SensorConfig")
        self.cfg = cfg
        self.units = tuple(units)
        n = len(self.units)
        std = {k: np.zeros(n) for k in ("noise", "bias", "walk", "quant")}
        for i, unit in enumerate(self.units):
            c = UNIT_CLASS.get(unit)
            if c is not None:
                for k in std:
                    std[k][i] = getattr(getattr(cfg, c), k)
        self._noise_std, self._bias_std, self._walk, self._quant = std["noise"], std["bias"], std["walk"], std["quant"]
        self._touched = (self._noise_std > 0) | (self._bias_std > 0) | (self._walk > 0) | (self._quant > 0)
        self._any = bool(self._touched.any())
        self._quantised = self._quant > 0
        self._period_s = 1.0 / cfg.rate_hz if cfg.rate_hz > 0 else 0.0
        self._p_in = _enter_burst_p(cfg.drop, cfg.burst) if cfg.burst > 1.0 else cfg.drop
        self._p_out = 1.0 / cfg.burst
        self.reset(cfg.seed if seed is None else seed)

    @classmethod
    def for_world(cls, cfg: SensorConfig, world, seed: int | None = None) -> Sensor:
        """A sensor over ``world.observe()`` (its ``obs_units`` choose each channel's class)."""
        return cls(cfg, world.obs_units, seed)

    def reset(self, seed: int | None = None) -> None:
        """Forget all samples, draw a new bias and restart the random streams (from ``seed``,
        or the one last used). Time restarts too: the next sample is due at t = 0."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"seed={seed!r}: expected a non-negative integer")
            self.seed = int(seed)
        noise_ss, bias_ss, drop_ss = np.random.SeedSequence(self.seed).spawn(3)
        self._rng_noise = np.random.default_rng(noise_ss)
        self._rng_bias = np.random.default_rng(bias_ss)
        self._rng_drop = np.random.default_rng(drop_ss)
        n = len(self.units)
        self._bias = self._rng_bias.standard_normal(n) * self._bias_std
        self._queue: deque[tuple[float, np.ndarray, float]] = deque()  # (t_available, x, t_sample)
        self._newest: tuple[np.ndarray, float] | None = None
        self._next_index = 0  # the next sample instant is _next_index * period
        self._t_last_sample: float | None = None
        self._missing = False  # the dropout chain's state
        self.counts = {"samples": 0, "dropped": 0, "reads": 0, "empty_reads": 0}

    # -- time --------------------------------------------------------------------------
    def next_due_s(self) -> float:
        """Simulated time of the next sample instant, s (inf with ``rate_hz = 0``)."""
        return self._next_index * self._period_s if self._period_s else math.inf

    def due(self, t_s: float) -> bool:
        """Whether :meth:`sample` at ``t_s`` would take a sample (always, with ``rate_hz = 0``)."""
        return not self._period_s or t_s >= self._next_index * self._period_s - _EPS_S

    # -- sampling ----------------------------------------------------------------------
    def sample(self, t_s: float, x_true: Sequence[float] | np.ndarray) -> bool:
        """Offer the true state at simulated time ``t_s``; returns True when a sample was
        taken (whether or not it then drops out). Calls between sample instants are ignored."""
        if not self.due(t_s):
            return False
        if self._period_s:  # the first instant after t_s is the next one due
            self._next_index = int(math.floor(t_s / self._period_s + _EPS_S * self.cfg.rate_hz)) + 1
        x = np.array(x_true, dtype=float)  # a copy: the caller may reuse its array
        if x.shape != (len(self.units),):
            raise ValueError(f"x_true has shape {x.shape}: expected ({len(self.units)},), one entry per unit {self.units}")
        n = x.size
        white = self._rng_noise.standard_normal(n)
        steps = self._rng_bias.standard_normal(n)
        u_drop = self._rng_drop.random()
        dt = 0.0 if self._t_last_sample is None else max(0.0, t_s - self._t_last_sample)
        self._t_last_sample = t_s
        if self._any:
            t = self._touched
            self._bias = self._bias + steps * self._walk * math.sqrt(dt)
            x[t] = x[t] + self._bias[t] + white[t] * self._noise_std[t]
            q = self._quantised
            if q.any():
                x[q] = np.round(x[q] / self._quant[q]) * self._quant[q]
        self.counts["samples"] += 1
        if self.cfg.drop > 0:
            if self.cfg.burst > 1.0:
                self._missing = u_drop < (1.0 - self._p_out if self._missing else self._p_in)
            else:
                self._missing = u_drop < self.cfg.drop
            if self._missing:
                self.counts["dropped"] += 1
                return True
        x.setflags(write=False)
        self._queue.append((t_s + self.cfg.latency_s, x, t_s))
        return True

    def read(self, t_s: float) -> tuple[np.ndarray, float] | None:
        """The newest measurement available at ``t_s``: ``(x_measured, t_sample_s)`` (a
        read-only array), or None when none has become available yet."""
        q = self._queue
        while q and q[0][0] <= t_s + _EPS_S:
            _, x, t_sample = q.popleft()
            self._newest = (x, t_sample)
        self.counts["reads"] += 1
        if self._newest is None:
            self.counts["empty_reads"] += 1
        return self._newest

    def stats(self) -> dict:
        """Counts for the log header: samples taken, dropped, reads, reads with nothing yet."""
        return dict(self.counts)


__all__ = ["CLASSES", "ChannelNoise", "PRESETS", "Sensor", "SensorConfig", "UNIT_CLASS"]
