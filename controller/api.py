"""The controller interface the controller process runs.

A controller is anything with

    reset(info: dict) -> None
    act(observation: np.ndarray, t_s: float) -> np.ndarray

or a plain callable ``f(observation, t_s) -> command``. ``info`` carries the
observation and command names and units, the command bounds, the control rate
and the task name, so a controller can check it is plugged into the plant it
expects, and ``params`` (the parsed JSON of ``hil run --params FILE``) when the run
was given parameters. The built-in policies (CAFVI with any action selector) are wrapped in
the same interface, so a user's controller gets exactly the same deadline
accounting, overrun policy and logging.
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
    def reset(self, info: dict) -> None: ...

    def act(self, observation: np.ndarray, t_s: float) -> np.ndarray: ...


@dataclass
class CallableController:
    """Adapts a plain ``f(observation, t_s) -> command`` to :class:`Controller`."""

    fn: Callable[[np.ndarray, float], Any]

    def reset(self, info: dict) -> None:
        pass

    def act(self, observation: np.ndarray, t_s: float) -> np.ndarray:
        return self.fn(observation, t_s)


@dataclass
class ZeroController:
    """Commands zero input every tick: the cheapest fallback there is."""

    n_cmd: int = 0

    def reset(self, info: dict) -> None:
        self.n_cmd = len(info["cmd_names"])

    def act(self, observation: np.ndarray, t_s: float) -> np.ndarray:
        return np.zeros(self.n_cmd)


def as_controller(obj: Any) -> Controller:
    """Return ``obj`` as a :class:`Controller`: instances pass through, classes are instantiated
    with no arguments, plain callables are wrapped."""
    if isinstance(obj, type):
        obj = obj()
    if isinstance(obj, Controller):
        return obj
    if callable(obj):
        return CallableController(obj)
    raise TypeError(f"{obj!r} is not a controller: expected reset(info) and act(observation, t_s), or a callable")


def load_controller(spec: str) -> Controller:
    """Load ``package.module:Name`` or ``path/to/file.py:Name`` (a class, an instance or a
    callable) as a :class:`Controller`."""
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
