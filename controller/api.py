"""The controller interface the controller process runs.

A controller is anything with

    reset(info: dict) -> None
    act(observation: np.ndarray, t_s: float) -> np.ndarray

or a plain callable ``f(observation, t_s) -> command`` (:class:`Controller` says what
holds for both calls). The built-in policies (CAFVI with any action selector, the
quadruped's LMDP policies) are wrapped in the same interface, so a user's controller gets
exactly the same deadline accounting, overrun policy and logging
(:mod:`controller.process`). ``hil run --controller SPEC`` loads one with
:func:`load_controller`; docs/byo-controller.md walks through writing and testing one.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Controller(Protocol):
    """What the controller process calls, and what it does with the answers.

    Both methods are called from one thread of the controller process (a process of its
    own, apart from the plant; the two only meet through ``transport`` messages).

    ``reset(info)`` is called once, before the first ``act``. ``info`` is the plant's
    declared interface (:class:`plant.world.PlantInterface`, as ``plant_info.json``
    holds it) plus the run's control rate:

    - ``task`` (str); ``obs_names``, ``obs_units``, ``cmd_names``, ``cmd_units`` (lists
      of str, in vector order); ``cmd_lo``, ``cmd_hi`` (lists of float, the command
      bounds); ``physics_hz`` and ``rate_hz`` (float, Hz);
    - ``params``: the parsed JSON of ``hil run --params FILE``, present only when the
      run was given one.

    Raise from ``reset`` to refuse a plant the controller was not written for: the
    run's controller side then fails before its first tick, with that error as the
    line the launcher repeats.

    ``act(observation, t_s)`` decides one tick. ``observation`` is a new float64 array
    of shape ``(len(obs_names),)``, in ``obs_names`` order and ``obs_units`` (with a
    sensor model, what the sensor measured); ``t_s`` is the simulated time, in seconds
    since the plant's reset, at which that observation was true. Time is the runtime
    loop's: a controller neither sleeps nor reads a clock to pace itself.

    What the loop guarantees and expects:

    - Event-driven: each new ``State`` from the plant starts a tick, and ``act`` is
      called at most once per state. When several states are waiting only the newest
      is acted on (the others are counted as ``states_skipped``); a state older than one
      already acted on is ignored, so ``t_s`` never decreases.
    - Return one command: anything ``np.asarray(u, dtype=float)`` turns into shape
      ``(len(cmd_names),)`` with finite entries, in ``cmd_names`` order and
      ``cmd_units``. A command outside ``[cmd_lo, cmd_hi]`` is clamped to the bounds
      (``out_of_range="clamp"``, the default) or withheld (``"withhold"``).
    - The deadline is ``deadline_s`` after the state was received (one control period
      unless the run sets ``--deadline``); compute time is ``act`` plus the check of its
      answer, on the wall clock. ``act`` is never interrupted: a tick that ends late is
      handled by the overrun policy (``late``: sent anyway; ``skip``: withheld;
      ``fallback``: sent, then the fallback controller decides the next
      ``fallback_ticks`` ticks and this one is not called on them).
    - An exception from ``act``, or a command of the wrong shape, not numeric or with a
      NaN or inf, is not fatal: the tick is logged with ``action = "error"`` and the
      ``error`` column saying what was wrong, the command is withheld (the plant holds
      the previous one, and applies its failsafe input once the command in force is
      older than ``failsafe_silence_ticks`` periods), and the next state is acted on as
      usual.
    - A withheld command is not sent in realtime; in lockstep, where the plant waits
      for an answer to every state, an empty command is sent in its place.
    - After a realtime run, ``act`` is called again on up to ``replay_states`` of the
      last states it acted on, back to back, to time its warm compute against the
      in-run one (``compute_replay`` in the log's summary); those answers are
      discarded. So ``act`` should have no effect outside the controller.

    ``runtime_checkable``: ``isinstance(obj, Controller)`` only checks that ``reset``
    and ``act`` exist.
    """

    def reset(self, info: dict) -> None: ...

    def act(self, observation: np.ndarray, t_s: float) -> np.ndarray: ...


@dataclass
class CallableController:
    """Adapts a plain ``f(observation, t_s) -> command`` to :class:`Controller`.

    ``reset`` ignores ``info``; ``act`` returns ``fn``'s answer as it is (the loop checks
    it, as it checks any controller's). ``fn`` keeps whatever state it needs itself.
    """

    fn: Callable[[np.ndarray, float], Any]

    def reset(self, info: dict) -> None:
        pass

    def act(self, observation: np.ndarray, t_s: float) -> np.ndarray:
        return self.fn(observation, t_s)


@dataclass
class ZeroController:
    """Commands zero input every tick: the cheapest fallback there is (``fallback_policy``
    ``"zero"``, the default).

    ``reset`` takes the command's length from ``info["cmd_names"]``; ``act`` returns a new
    float64 array of that many zeros, whatever the observation. Zero is inside every
    built-in plant's bounds; what it means is the plant's (the quadrotor's zero
    acceleration is hover thrust; under zero hip offsets the quadruped's CPG walks on).
    """

    n_cmd: int = 0

    def reset(self, info: dict) -> None:
        self.n_cmd = len(info["cmd_names"])

    def act(self, observation: np.ndarray, t_s: float) -> np.ndarray:
        return np.zeros(self.n_cmd)


def as_controller(obj: Any) -> Controller:
    """Return ``obj`` as a :class:`Controller`.

    A class is instantiated with no arguments first. An object with ``reset`` and
    ``act`` is returned as it is; any other callable is wrapped in
    :class:`CallableController` (so an object with ``act`` but no ``reset`` is used only
    if it is callable, through ``__call__``). Anything else raises TypeError.
    """
    if isinstance(obj, type):
        obj = obj()
    if isinstance(obj, Controller):
        return obj
    if callable(obj):
        return CallableController(obj)
    raise TypeError(f"{obj!r} is not a controller: expected reset(info) and act(observation, t_s), or a callable")


def load_controller(spec: str) -> Controller:
    """Load ``package.module:Name`` or ``path/to/file.py:Name`` (a class, an instance or a
    callable) as a :class:`Controller` (:func:`as_controller`).

    The text after the last ``:`` is the attribute. A ``.py`` path (``~`` expanded,
    relative to the current folder) is executed as a fresh module; a module name is
    imported from the controller process's ``sys.path``, which holds the folder
    ``hil run`` was started in. Either way the module's top-level code runs here, in the
    process that calls this. Raises ValueError naming the spec and what went wrong (not
    of that form, no such file, the import failed, no such attribute), and TypeError
    when the attribute is not a controller.
    """
    module_name, sep, attr = spec.rpartition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"controller spec {spec!r}: expected 'package.module:Name' or 'path/to/file.py:Name'")
    if module_name.endswith(".py"):
        path = Path(module_name).expanduser().resolve()
        if not path.is_file():
            raise ValueError(f"controller spec {spec!r}: no such file {str(path)!r}")
        mod_spec = importlib.util.spec_from_file_location(f"hil_plugin_{path.stem}", path)
        module = importlib.util.module_from_spec(mod_spec)
        try:
            mod_spec.loader.exec_module(module)
        except Exception as exc:
            raise ValueError(f"controller spec {spec!r}: importing {str(path)!r} failed ({type(exc).__name__}: {exc})") from None
    else:
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise ValueError(f"controller spec {spec!r}: cannot import module {module_name!r} ({exc}); "
                             "is it on the controller process's sys.path (the current folder is)?") from None
    try:
        obj = getattr(module, attr)
    except AttributeError:
        raise ValueError(f"controller spec {spec!r}: module {module_name!r} has no attribute {attr!r}") from None
    return as_controller(obj)


def check_command(u: Any, n_cmd: int, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray | None, str, bool]:
    """Validate one command. Returns (command or None, error text or "", out_of_range).

    A command of the wrong shape or with non-finite entries is an error (None returned);
    an out-of-range command is returned unclipped with ``out_of_range`` True so the caller
    applies its configured policy (clamp or withhold).
    """
    try:
        arr = np.asarray(u, dtype=float)
    except (TypeError, ValueError) as exc:
        return None, f"command {u!r} is not numeric ({exc})", False
    if arr.shape != (n_cmd,):
        return None, f"command has shape {arr.shape}: expected ({n_cmd},)", False
    if not np.all(np.isfinite(arr)):
        return None, f"command {arr.tolist()} has non-finite entries", False
    out = bool(np.any(arr < lo) or np.any(arr > hi))
    return arr, "", out
