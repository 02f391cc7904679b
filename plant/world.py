"""The interface every plant world follows (quadrotor, ground robot, rendezvous, quadruped).

A world is a physics simulation with declared ports and nothing else (Drake's
systems, STYLE.md): the controller sees ``observe()`` (a vector named by
``obs_names`` in ``obs_units``) and acts through ``step(command, dt_s)`` (a vector
named by ``cmd_names`` in ``cmd_units``, box-bounded by ``cmd_lo`` / ``cmd_hi``).

Time: the physics runs at ``physics_hz``, independent of the control rate.
``step(command, dt_s)`` holds ``command`` (zero-order hold) for ``dt_s`` seconds of
simulated time, which must be a whole number of physics substeps
(``dt_s * physics_hz``); anything else is refused with :class:`ValueError`.

Commands: a command of the wrong length or with a NaN / infinite entry is refused
with :class:`ValueError` *before* anything changes, so the world is left exactly as
it was. A finite command outside the box is clipped to it and the step is flagged
(``StepResult.clipped``).

:class:`World` implements all of that once; a concrete world provides the physics in
four small hooks (``_apply`` / ``_advance`` / ``_read`` / ``_write``) plus its start
sampler. Every world owns its own PyBullet client (``DIRECT`` unless ``gui=True``),
so several worlds in one process never interfere.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import numpy as np

# Relative tolerance when deciding whether dt_s * physics_hz is a whole number:
# 7 * (1/1000) * 1000 = 7.000000000000001 must count as 7 substeps.
_SUBSTEP_RTOL = 1e-9


@dataclass(frozen=True)
class StepResult:
    """What one call to :meth:`World.step` did.

    clipped:   True when the command was outside [cmd_lo, cmd_hi] and was clipped.
    command:   the command actually applied (after clipping), in ``cmd_units``.
    substeps:  physics steps taken (``dt_s * physics_hz``).
    t_sim_s:   simulated time after the step, s since reset.
    """

    clipped: bool
    command: np.ndarray
    substeps: int
    t_sim_s: float


@dataclass(frozen=True)
class PlantInterface:
    """A world's declared interface, what a datasheet or a DBC tells the controller side:
    names and units of the observation and command vectors, the command bounds and the
    physics rate. The one description of it: the launcher writes it to
    ``plant_info.json``, the plant log's header carries it, controllers get it in
    ``reset(info)``."""

    task: str
    obs_names: tuple[str, ...]
    obs_units: tuple[str, ...]
    cmd_names: tuple[str, ...]
    cmd_units: tuple[str, ...]
    cmd_lo: tuple[float, ...]
    cmd_hi: tuple[float, ...]
    physics_hz: float

    @classmethod
    def of(cls, world: "World", task: str) -> "PlantInterface":
        return cls(task=task, obs_names=tuple(world.obs_names), obs_units=tuple(world.obs_units),
                   cmd_names=tuple(world.cmd_names), cmd_units=tuple(world.cmd_units),
                   cmd_lo=tuple(float(v) for v in world.cmd_lo), cmd_hi=tuple(float(v) for v in world.cmd_hi),
                   physics_hz=float(world.physics_hz))

    def as_dict(self) -> dict:
        return {"task": self.task, "obs_names": list(self.obs_names), "obs_units": list(self.obs_units),
                "cmd_names": list(self.cmd_names), "cmd_units": list(self.cmd_units),
                "cmd_lo": list(self.cmd_lo), "cmd_hi": list(self.cmd_hi), "physics_hz": self.physics_hz}


def readonly(values: object) -> np.ndarray:
    """A float array that cannot be modified in place (for class-level bounds)."""
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


def substeps_for(dt_s: float, physics_hz: float) -> int:
    """Number of physics steps in ``dt_s``; ValueError unless it is a whole number >= 1."""
    try:
        dt = float(dt_s)
    except (TypeError, ValueError):
        raise ValueError(f"dt_s={dt_s!r}: expected a duration in seconds (a float)") from None
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt_s={dt_s!r}: expected a finite duration > 0 s")
    ratio = dt * physics_hz
    n = round(ratio)
    if n < 1 or abs(ratio - n) > _SUBSTEP_RTOL * max(1.0, ratio):
        raise ValueError(
            f"dt_s={dt_s!r} at physics_hz={physics_hz:g} is {ratio:.9g} physics substeps: expected a "
            f"whole number >= 1 (dt_s must be a multiple of 1/physics_hz = {1.0 / physics_hz:.9g} s)"
        )
    return n


def check_physics_hz(physics_hz: float) -> float:
    """Validate a physics rate in Hz (finite, > 0) and return it as a float."""
    try:
        hz = float(physics_hz)
    except (TypeError, ValueError):
        raise ValueError(f"physics_hz={physics_hz!r}: expected a rate in Hz (a float)") from None
    if not (math.isfinite(hz) and hz > 0):
        raise ValueError(f"physics_hz={physics_hz!r}: expected a finite rate > 0 Hz")
    return hz


def as_vector(name: str, value: object, names: tuple[str, ...]) -> np.ndarray:
    """``value`` as a finite float vector with one entry per ``names``; ValueError otherwise."""
    try:
        vec = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r}: expected {len(names)} numbers ({', '.join(names)})") from None
    if vec.shape != (len(names),):
        raise ValueError(
            f"{name} has shape {vec.shape}: expected ({len(names)},), one entry per {', '.join(names)}"
        )
    bad = np.flatnonzero(~np.isfinite(vec))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{name}[{i}] ({names[i]}) = {vec[i]!r}: expected a finite number")
    return vec


class World(abc.ABC):
    """Base class of the plant worlds: validation, clipping, substepping and time.

    Subclasses set the class attributes below and implement the hooks. Users call
    only the public methods: ``reset``, ``step``, ``observe``, ``failsafe_command``,
    ``close`` (or use the world as a context manager).
    """

    obs_names: tuple[str, ...] = ()
    obs_units: tuple[str, ...] = ()
    cmd_names: tuple[str, ...] = ()
    cmd_units: tuple[str, ...] = ()
    cmd_lo: np.ndarray
    cmd_hi: np.ndarray

    def __init__(self, *, physics_hz: float = 1000.0, gui: bool = False) -> None:
        self.physics_hz = check_physics_hz(physics_hz)
        self.gui = bool(gui)
        self._n_steps = 0
        self._closed = False
        self._substeps: dict[float, int] = {}  # dt_s -> substeps, for the accepted durations
        self._bounds: tuple[list[float], list[float]] | None = None  # cmd_lo, cmd_hi as lists

    # ------------------------------------------------------------------ public

    @property
    def t_sim_s(self) -> float:
        """Simulated time since the last reset, s."""
        return self._n_steps / self.physics_hz

    @property
    def obs_dim(self) -> int:
        return len(self.obs_names)

    @property
    def cmd_dim(self) -> int:
        return len(self.cmd_names)

    def reset(self, state: np.ndarray | None = None, seed: int | None = None) -> np.ndarray:
        """Put the world in ``state`` (in ``obs_names`` order), or in a start state
        drawn from the world's start distribution with ``seed``; returns the observation.

        ``seed`` is used only when ``state`` is None. Simulated time restarts at 0. A
        state the world cannot represent raises ValueError and leaves the world unchanged.
        """
        self._check_open()
        if state is None:
            x = as_vector("start state", self._sample_start(np.random.default_rng(seed)), self.obs_names)
        else:
            x = as_vector("state", state, self.obs_names)
        self._check_state(x)
        self._write(x)
        self._n_steps = 0
        return self.observe()

    def step(self, command: object, dt_s: float) -> StepResult:
        """Hold ``command`` for ``dt_s`` s of simulated time (a whole number of substeps)."""
        if self._closed:
            self._check_open()
        n = self._substeps.get(dt_s) if type(dt_s) is float else None
        if n is None:
            n = substeps_for(dt_s, self.physics_hz)
            if len(self._substeps) < 64:
                self._substeps[float(dt_s)] = n
        u = self._fast_command(command)
        if u is None:  # not a plain finite vector of the right length: say why
            u = as_vector("command", command, self.cmd_names).tolist()
        if self._bounds is None:
            self._bounds = ([float(v) for v in self.cmd_lo], [float(v) for v in self.cmd_hi])
        los, his = self._bounds
        applied = [lo if v < lo else hi if v > hi else v for v, lo, hi in zip(u, los, his)]
        clipped = applied != u
        applied = np.array(applied)
        self._apply(applied)
        self._advance(n)
        self._n_steps += n
        return StepResult(clipped=clipped, command=applied, substeps=n, t_sim_s=self.t_sim_s)

    def _fast_command(self, command: object) -> list[float] | None:
        """``command`` as a list of finite floats of the right length, or None (then
        :func:`as_vector` explains the problem). Pure Python: numpy's per-call overhead
        dominates for 2-5 entries, and ``step`` runs at up to the physics rate."""
        if isinstance(command, (str, bytes)):
            return None
        if type(command) is np.ndarray:
            if command.ndim != 1:
                return None
            command = command.tolist()
        try:
            u = [float(c) for c in command]  # type: ignore[union-attr]
        except (TypeError, ValueError):
            return None
        if len(u) != len(self.cmd_names):
            return None
        total = sum(u)
        if total - total != 0.0:  # NaN or +-inf somewhere
            return None
        return u

    def observe(self) -> np.ndarray:
        """The state vector the controller may see, in ``obs_names`` order and ``obs_units``."""
        if self._closed:
            self._check_open()
        return self._read()

    failsafe: np.ndarray | None = None  # the task's declared failsafe input (plant.make_world sets it)

    def failsafe_command(self) -> np.ndarray:
        """The input applied when commands stop arriving: the task's declared ``failsafe``, else
        zero (zero acceleration for the built-ins)."""
        return np.zeros(self.cmd_dim) if self.failsafe is None else np.array(self.failsafe, dtype=float)

    def close(self) -> None:
        """Release the physics client. Idempotent."""
        if not self._closed:
            self._closed = True
            self._disconnect()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # best effort; close() is the real API
        try:
            self.close()
        except Exception:
            pass

    def render_rgb(self, width: int = 320, height: int = 240) -> np.ndarray:
        """An RGB picture of the world, shape (height, width, 3), uint8 (optional)."""
        raise NotImplementedError(f"{type(self).__name__} does not render pictures")

    def units(self) -> dict[str, str]:
        """``{name: unit}`` for observations then commands (for logs and reports)."""
        return {**dict(zip(self.obs_names, self.obs_units)), **dict(zip(self.cmd_names, self.cmd_units))}

    # ------------------------------------------------------------------ hooks

    @abc.abstractmethod
    def _sample_start(self, rng: np.random.Generator) -> np.ndarray:
        """A start state (used by ``reset`` without an explicit state)."""

    def _check_state(self, x: np.ndarray) -> None:
        """Raise ValueError if finite ``x`` is not a state this world can take."""

    @abc.abstractmethod
    def _write(self, x: np.ndarray) -> None:
        """Set the physics to state ``x`` (already validated)."""

    @abc.abstractmethod
    def _read(self) -> np.ndarray:
        """Read the observation from the physics."""

    @abc.abstractmethod
    def _apply(self, u: np.ndarray) -> None:
        """Latch the (clipped) command ``u`` for the coming substeps."""

    @abc.abstractmethod
    def _advance(self, n: int) -> None:
        """Run ``n`` physics substeps under the latched command."""

    def _disconnect(self) -> None:
        """Release resources (the PyBullet client)."""

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{type(self).__name__} is closed")
