"""The controller process's clock against the plant's, and how to align them afterwards.

On the rig the planner ran on another computer: its clock was not the plant's. Here
both processes read one CLOCK_MONOTONIC, so timestamps are shared for free unless a
:class:`ClockModel` takes that away. The model maps the plant's (true) clock to the
controller's local clock,

    local(t) = t + offset + drift · (t − epoch),        drift = drift_ppm · 1e-6,

so at ``epoch`` the clocks differ by ``offset`` and the controller's clock gains
``drift_ppm`` microseconds per second after that (negative: it loses them). The
controller stamps its log and its messages with ``now_ns(time.monotonic_ns())``; the
analysis sees only what each side stamped, and recovers the model with
:func:`fit_clock` from round trips (NTP's method, RFC 5905 section 8):

    t1  plant sends State            (plant clock)
    t2  controller receives it       (controller clock)
    t3  controller sends its Command (controller clock)
    t4  plant receives the Command   (plant clock)

    offset_i = ((t2 − t1) + (t3 − t4)) / 2     (controller − plant, at the round trip)
    delay_i  = (t4 − t1) − (t3 − t2)           (time on the wires, both ways)

offset_i is exact when the two one-way delays are equal, and off by half their
difference otherwise; NTP therefore trusts the round trips with the smallest delay
(``keep``). A least-squares line through offset_i against the plant's time of each
round trip gives the drift (slope) and the offset at ``epoch`` (intercept).

:class:`ClockConfig` reads its spec with :mod:`transport.spec`, as the other run options do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from transport.spec import PPM, TIME, check_number, fmt, parse_spec, quantity

# ----------------------------------------------------------------------------- the clock model


@dataclass(frozen=True)
class ClockModel:
    """The controller's clock as a function of the plant's (true) clock.

    offset_s:   local − true at ``epoch_ns``, seconds (positive: the controller is ahead).
    drift_ppm:  rate error of the local clock, parts per million (positive: it runs fast).
    epoch_ns:   the true time at which the offset is ``offset_s``, ns (CLOCK_MONOTONIC).
    """

    offset_s: float = 0.0
    drift_ppm: float = 0.0
    epoch_ns: int = 0

    def __post_init__(self) -> None:
        check_number("ClockModel", "offset_s", self.offset_s, -1e6, 1e6)
        check_number("ClockModel", "drift_ppm", self.drift_ppm, -1e5, 1e5)
        if isinstance(self.epoch_ns, bool) or not isinstance(self.epoch_ns, int):
            raise ValueError(f"ClockModel.epoch_ns={self.epoch_ns!r}: expected an integer (ns)")

    @property
    def ideal(self) -> bool:
        return self.offset_s == 0.0 and self.drift_ppm == 0.0

    def now_ns(self, true_ns: int) -> int:
        """The local clock's reading (ns, rounded to an integer) at true time ``true_ns``.
        The identity, exactly, when offset and drift are 0."""
        if self.ideal:
            return int(true_ns)
        dt = int(true_ns) - self.epoch_ns
        return int(true_ns) + round(self.offset_s * 1e9 + self.drift_ppm * 1e-6 * dt)

    def to_true(self, local_ns: int) -> int:
        """The true time (ns) at which the local clock reads ``local_ns``: the inverse of
        :meth:`now_ns` (to within 1 ns of rounding)."""
        if self.ideal:
            return int(local_ns)
        d = self.drift_ppm * 1e-6
        since = (int(local_ns) - self.epoch_ns) - self.offset_s * 1e9  # = (1 + d)·(t − epoch)
        return self.epoch_ns + round(since / (1.0 + d))


@dataclass(frozen=True)
class ClockConfig:
    """The run configuration's clock: ``ClockConfig.from_spec("offset=5ms,drift=50ppm")``.

    offset_s:   controller − plant at the start of the run, seconds.
    drift_ppm:  the controller clock's rate error, ppm (a crystal: ±20-100 ppm).

    :meth:`model` anchors it at the run's start (``epoch_ns``, the plant's clock).
    """

    offset_s: float = 0.0
    drift_ppm: float = 0.0

    def __post_init__(self) -> None:
        check_number("ClockConfig", "offset_s", self.offset_s, -1e6, 1e6)
        check_number("ClockConfig", "drift_ppm", self.drift_ppm, -1e5, 1e5)

    @property
    def ideal(self) -> bool:
        return self.offset_s == 0.0 and self.drift_ppm == 0.0

    def model(self, epoch_ns: int = 0) -> ClockModel:
        return ClockModel(self.offset_s, self.drift_ppm, int(epoch_ns))

    @classmethod
    def from_spec(cls, spec: str | None) -> ClockConfig:
        """Parse ``"offset=5ms,drift=50ppm"`` (offset may be negative; empty/none: ideal)."""
        what = "clock"
        values = parse_spec(what, spec, {
            "offset": lambda t: quantity(what, "offset", t, TIME),
            "drift": lambda t: quantity(what, "drift", t, PPM),
        })
        kwargs = {"offset_s": values.get("offset", 0.0), "drift_ppm": values.get("drift", 0.0)}
        try:
            return cls(**kwargs)  # type: ignore[arg-type]
        except ValueError as exc:
            raise ValueError(f"{what}: {exc} (in {spec!r})") from None

    def to_spec(self) -> str:
        """The inverse of :meth:`from_spec` ("" for the ideal clock)."""
        parts = []
        if self.offset_s != 0.0:
            parts.append(f"offset={fmt(self.offset_s, 's')}")
        if self.drift_ppm != 0.0:
            parts.append(f"drift={fmt(self.drift_ppm, 'ppm')}")
        return ",".join(parts)


# ----------------------------------------------------------------------------- the analysis


@dataclass(frozen=True)
class ClockFit:
    """What :func:`fit_clock` recovered.

    model:       the fitted :class:`ClockModel` (offset at ``model.epoch_ns``, drift).
    n_used:      round trips used (the ``keep`` fraction with the smallest delay).
    n_total:     round trips given.
    residual_s:  RMS of the used offsets about the fitted line, s.
    delay_s:     median round-trip wire delay of the used round trips, s.
    """

    model: ClockModel
    n_used: int
    n_total: int
    residual_s: float
    delay_s: float

    def to_plant_ns(self, local_ns: np.ndarray | Sequence[int] | int) -> np.ndarray:
        """Controller timestamps mapped onto the plant's clock (int64 ns), for joining logs."""
        m = self.model
        local = np.asarray(local_ns, dtype=np.int64)
        d = m.drift_ppm * 1e-6
        since = (local - m.epoch_ns).astype(float) - m.offset_s * 1e9
        return m.epoch_ns + np.round(since / (1.0 + d)).astype(np.int64)


def round_trip_offsets(t1_ns, t2_ns, t3_ns, t4_ns) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per round trip: (offset_ns, delay_ns, plant time of the round trip's midpoint, ns).

    offset = ((t2 − t1) + (t3 − t4)) / 2 (controller − plant), delay = (t4 − t1) − (t3 − t2).
    Differences are taken in int64 before any float, so large monotonic times lose nothing.
    """
    t1, t2, t3, t4 = (np.asarray(t, dtype=np.int64) for t in (t1_ns, t2_ns, t3_ns, t4_ns))
    if not (t1.shape == t2.shape == t3.shape == t4.shape) or t1.ndim != 1:
        raise ValueError(f"t1..t4 have shapes {t1.shape}, {t2.shape}, {t3.shape}, {t4.shape}: expected four equal 1-D arrays")
    offset = ((t2 - t1) + (t3 - t4)).astype(float) / 2.0
    delay = ((t4 - t1) - (t3 - t2)).astype(float)
    mid = t1 + (t4 - t1) // 2
    return offset, delay, mid


def fit_clock(t1_ns, t2_ns, t3_ns, t4_ns, *, keep: float = 0.5, epoch_ns: int | None = None) -> ClockFit:
    """Recover the controller clock's offset and drift from round trips (module docstring).

    t1_ns, t4_ns: the plant's send / receive stamps; t2_ns, t3_ns: the controller's
    receive / send stamps, one entry per round trip (join the logs on ``state_seq``).
    ``keep``: the fraction of round trips with the smallest delay to fit (NTP's clock
    filter; 1.0 keeps all). ``epoch_ns``: where to report the offset (default: the first
    round trip's t1). With one round trip kept the drift is reported as 0.
    """
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep={keep!r}: expected a fraction in (0, 1]")
    offset, delay, mid = round_trip_offsets(t1_ns, t2_ns, t3_ns, t4_ns)
    n = offset.size
    if n == 0:
        raise ValueError("fit_clock: no round trips given: expected at least one")
    if epoch_ns is None:
        epoch_ns = int(np.asarray(t1_ns, dtype=np.int64)[0])
    n_used = max(1, int(math.ceil(keep * n)))
    order = np.argsort(delay, kind="stable")[:n_used]
    y = offset[order]
    x = (mid[order] - epoch_ns).astype(float)  # ns since the epoch
    if n_used >= 2 and np.ptp(x) > 0:
        x_mean = x.mean()
        slope, intercept_at_mean = np.polyfit(x - x_mean, y, 1)
        intercept = intercept_at_mean - slope * x_mean
    else:
        slope, intercept = 0.0, float(y.mean())
    residual = y - (intercept + slope * x)
    model = ClockModel(offset_s=float(intercept) / 1e9, drift_ppm=float(slope) * 1e6, epoch_ns=int(epoch_ns))
    return ClockFit(model=model, n_used=n_used, n_total=n, residual_s=float(np.sqrt(np.mean(residual**2))) / 1e9,
                    delay_s=float(np.median(delay[order])) / 1e9)


__all__ = ["ClockConfig", "ClockFit", "ClockModel", "fit_clock", "round_trip_offsets"]
