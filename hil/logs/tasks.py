"""The task's own metrics of a run (the CAFVI paper's Table III), as each task defines them."""

from __future__ import annotations

import logging
from typing import Any, Mapping

from hil.logs.schema import CONFIG_FILE, Run

log = logging.getLogger(__package__)  # one logger for the package: its warnings name hil.logs

# Keys every task's ``metrics(t_s, X)`` returns (CAFVI Table III).
TASK_METRIC_KEYS = ("completed", "time_to_goal_s", "final_distance_m", "final_swing_deg", "max_swing_deg")


def task_metrics(run: Run, task: Any = None) -> dict:
    """The task's own metrics of the run plus ``compute_s`` (total controller compute time).

    ``task``: an object with ``metrics(t_s, X) -> dict``; by default the declaration of
    ``config["task"]`` (:func:`plant.registry.get_task`; a task's own ``judge`` gives its metrics). ``X`` holds the observations in
    ``obs_names`` order, ``t_s`` their simulated times. Returns the keys of
    :data:`TASK_METRIC_KEYS` (None when unavailable), ``compute_s``, ``task_extra``
    (any further keys the task returned) and ``task_metrics_note`` (None, or why the
    task metrics are missing: no task named, unknown task, a task without metrics).
    """
    out: dict[str, Any] = {k: None for k in TASK_METRIC_KEYS}
    out["compute_s"] = float(run.controller["compute_ns"].sum()) / 1e9
    out["task_extra"] = {}
    out["task_metrics_note"] = None
    if task is None:
        task, note = _find_task(run.config)
        if task is None:
            out["task_metrics_note"] = note
            return out
    metrics = getattr(task, "metrics", None)
    name = getattr(task, "name", None) or run.config.get("task") or type(task).__name__
    if metrics is None:
        out["task_metrics_note"] = f"task {name!r} defines no metrics"
        return out
    if run.plant.empty:
        out["task_metrics_note"] = "no plant ticks were logged"
        return out
    try:
        result = metrics(run.plant["t_sim_s"].to_numpy(dtype=float), run.X)
    except NotImplementedError:
        out["task_metrics_note"] = f"task {name!r} defines no metrics"
        return out
    except Exception as exc:  # the report still reports everything else
        log.warning("metrics of task %r failed: %s: %s", name, type(exc).__name__, exc)
        log.debug("metrics of task %r failed", name, exc_info=True)
        out["task_metrics_note"] = f"metrics of task {name!r} failed: {type(exc).__name__}: {exc}"
        return out
    if not isinstance(result, Mapping):
        out["task_metrics_note"] = f"metrics of task {name!r} returned a {type(result).__name__}, expected a dict"
        return out
    absent = [k for k in TASK_METRIC_KEYS if k not in result]
    for k, v in result.items():
        if k in TASK_METRIC_KEYS:
            out[k] = v
        elif k != "compute_s":
            out["task_extra"][k] = v
    if absent:
        out["task_metrics_note"] = f"task {name!r} does not report {absent}"
    return out


def _find_task(config: dict) -> tuple[Any, str | None]:
    name = config.get("task")
    if not isinstance(name, str) or not name:
        return None, f"{CONFIG_FILE} names no task (task={name!r})"
    try:
        from plant.registry import get_task
        from plant.tasks import TaskError
    except ImportError as exc:
        return None, f"task metrics unavailable: cannot import plant.registry ({exc})"
    try:
        return get_task(name), None
    except TaskError as exc:
        return None, f"unknown task {name!r}: {exc}"
