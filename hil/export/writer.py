"""A run folder as one MCAP file (Foxglove SDK writer), channel by channel.

Channels (JSON with a JSON schema unless named otherwise; one message per row of the log
it comes from, every column of that row, ``x_`` / ``u_`` columns grouped under ``x`` / ``u``
with their units in the schema; a value that did not happen — the ``-1`` / NaN sentinels
of ``docs/logs.md`` — is left out):

========================  ===================================  ================================
topic                     one message per                      from
========================  ===================================  ================================
``/plant/state``          plant tick: observation ``x``, the   ``plant.parquet``
                          input held ``u`` (as applied,
                          clipped, failsafe)
``/plant/cmd_rx``         command the plant received, with     ``plant_rx.parquet``
                          its status and when it took effect
``/controller/tick``      controller tick: timing, deadline,   ``controller.parquet`` and the
                          action, latency stages               stages of ``logs.load().joined``
``/controller/cmd``       command sent: ``u`` as sent          ``controller.parquet``
``/scene``                plant tick (``foxglove.SceneUpdate``)  :mod:`hil.export.scene`
``/tf``                   plant tick (``foxglove.FrameTransforms``)
``/can/frames``           DBC frame on the bus (runs of the    the bus capture and the run's
                          DBC profile over CAN): name, ID,     ``bus.dbc``
                          signals under the task's names       (:func:`hil.logs.bus.dbc_frames`)
``/can/transfers``        DroneCAN transfer on the bus (runs   the bus capture
                          under ``--can-profile dronecan``):   (:func:`hil.logs.bus.dronecan_transfers`)
                          type, node, frames and its fields
``/run/info``             one, at the first tick: config,      the run folder's JSON files,
                          plant interface, run.json, metrics   the logs' headers
========================  ===================================  ================================

The same JSON documents, with the two process logs' ``hil.header`` (the plant's holds its
``summary`` and link statistics), are MCAP metadata records (``hil.config``,
``hil.plant_info``, ``hil.run``, ``hil.metrics``, ``hil.plant_header``,
``hil.controller_header``, ``hil.scene_geometry``, ``hil.export``: each key's value as JSON
text) and the files themselves are attachments (with a CAN run's ``bus.dbc``).

Log time (the clock a viewer plays by) is one of the two clocks of the logs:

* ``clock="sim"`` (default): simulated nanoseconds since the plant's reset. A plant tick is
  at ``t_sim_s``; a command at the simulated time it took effect (``t_applied_sim_s``);
  any other record at the simulated time of the plant tick in progress at its monotonic
  stamp (in realtime plus its offset into that period; in lockstep simulated time stands
  still while the plant waits, so the tick's own time).
* ``clock="mono"``: the ``CLOCK_MONOTONIC`` nanoseconds the processes logged (plant tick:
  ``t_tick_ns``; received command: ``t_rx_ns``; controller tick: ``t_state_rx_ns``;
  command sent: ``t_cmd_sent_ns``).

Every JSON message carries both: ``t_sim_s`` (as placed on the simulated clock) and the
``t_..._ns`` columns of its log. Messages are written in log-time order.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hil import logs
from hil.logs.bus import dbc_frames, dronecan_transfers

log = logging.getLogger(__name__)

CLOCKS = ("sim", "mono")
DEFAULT_FILE = "run.mcap"
JSON_FILES = {"config": "config.json", "plant_info": "plant_info.json", "run": "run.json", "metrics": "metrics.json"}
ATTACHED = ("config.json", "plant_info.json", "run.json", "metrics.json", "report.md", "bus.dbc")
_MEDIA = {".json": "application/json", ".md": "text/markdown", ".dbc": "text/plain"}

_JSON_TYPES = {"i": "integer", "u": "integer", "f": "number", "b": "boolean"}


# -- records --------------------------------------------------------------------------


def _is_missing(value: Any, integer: bool) -> bool:
    if value is None or value is pd.NA:
        return True
    if isinstance(value, float) and not math.isfinite(value):
        return True
    return integer and value == -1


def _native(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def _column_types(df: pd.DataFrame) -> dict[str, str]:
    out = {}
    for name, dtype in df.dtypes.items():
        kind = getattr(dtype, "kind", "O")
        if isinstance(dtype, pd.BooleanDtype):
            kind = "b"
        elif isinstance(dtype, pd.StringDtype):
            kind = "U"
        out[name] = _JSON_TYPES.get(kind, "string")
    return out


def _records(df: pd.DataFrame, t_sim_s: np.ndarray) -> list[dict]:
    """One JSON document per row: missing values left out, ``x_``/``u_`` grouped, ``t_sim_s`` set."""
    types = _column_types(df)
    integer = {c for c, t in types.items() if t == "integer"}
    columns = list(df.columns)
    out = []
    for row, t in zip(df.itertuples(index=False, name=None), t_sim_s):
        doc: dict[str, Any] = {}
        for name, value in zip(columns, row):
            value = _native(value)
            if _is_missing(value, name in integer):
                continue
            prefix = name[:2]
            if prefix in ("x_", "u_"):
                doc.setdefault(prefix[0], {})[name[2:]] = value
            else:
                doc[name] = value
        doc["t_sim_s"] = float(t)
        out.append(doc)
    return out


def _schema(title: str, df: pd.DataFrame, units: dict[str, dict[str, str]], description: str) -> dict:
    props: dict[str, Any] = {}
    for name, kind in _column_types(df).items():
        prefix = name[:2]
        if prefix in ("x_", "u_"):
            group = props.setdefault(prefix[0], {"type": "object", "properties": {}})
            group["properties"][name[2:]] = {"type": "number", "description": units.get(prefix[0], {}).get(name[2:], "")}
        else:
            props[name] = {"type": kind}
    props["t_sim_s"] = {"type": "number", "description": "s, simulated time this message is placed at"}
    return {"title": title, "description": description, "type": "object", "properties": props}


class _SimClock:
    """Monotonic ns -> simulated s: the plant tick in progress at that moment (see the module docstring)."""

    def __init__(self, plant: pd.DataFrame, realtime: bool) -> None:
        self.t_tick = plant["t_tick_ns"].to_numpy(dtype=np.int64)
        self.t_sim = plant["t_sim_s"].to_numpy(dtype=float)
        steps = np.diff(self.t_sim)
        self.period = np.append(steps, steps[-1] if steps.size else 0.0)
        self.realtime = realtime

    def __call__(self, mono_ns) -> np.ndarray:
        t = np.asarray(mono_ns, dtype=np.int64)
        if not len(self.t_tick):
            return np.zeros(t.shape)
        k = np.clip(np.searchsorted(self.t_tick, t, side="right") - 1, 0, len(self.t_tick) - 1)
        sim = self.t_sim[k].copy()
        if self.realtime:
            sim += np.clip((t - self.t_tick[k]) / 1e9, 0.0, self.period[k])
        return sim


def _log_ns(t_sim_s: np.ndarray, mono_ns: np.ndarray, clock: str) -> np.ndarray:
    if clock == "sim":
        return np.round(np.asarray(t_sim_s, dtype=float) * 1e9).astype(np.int64)
    return np.asarray(mono_ns, dtype=np.int64)


def _stages(run: logs.Run) -> pd.DataFrame:
    """The latency stages of each controller tick (from ``joined``), indexed by ``ctrl_tick``."""
    cols = ["latency_ns"] + [name for name, _ in logs.STAGES if name != "compute_ns"]
    j = run.joined.loc[run.joined["ctrl_tick"].notna(), ["ctrl_tick", *cols]]
    j = j.drop_duplicates("ctrl_tick").astype({"ctrl_tick": "int64"}).set_index("ctrl_tick")
    return j


def channels(run: logs.Run, clock: str = "sim") -> list[dict]:
    """The JSON channels of a run: each a dict of ``topic``, ``schema``, ``docs`` (list) and ``log_ns`` (array)."""
    if clock not in CLOCKS:
        raise ValueError(f"clock={clock!r}: expected one of {', '.join(CLOCKS)}")
    mode = run.config.get("mode")
    sim_at = _SimClock(run.plant, realtime=mode != "lockstep")
    units = {"x": dict(zip(run.obs_names, run.obs_units)), "u": dict(zip(run.cmd_names, run.cmd_units))}
    plant, rx, ctrl = run.plant, run.plant_rx, run.controller
    out = []

    t = plant["t_sim_s"].to_numpy(dtype=float)
    out.append({"topic": "/plant/state", "df": plant, "t_sim": t, "log_ns": _log_ns(t, plant["t_tick_ns"], clock),
                "title": "hil.PlantTick", "what": "one plant tick: the observation sent (x) and the input held (u)"})

    applied = rx["t_applied_sim_s"].to_numpy(dtype=float)
    t = np.where(np.isfinite(applied), applied, sim_at(rx["t_rx_ns"]))
    out.append({"topic": "/plant/cmd_rx", "df": rx, "t_sim": t, "log_ns": _log_ns(t, rx["t_rx_ns"], clock),
                "title": "hil.CommandReceived", "what": "one command the plant received, its status and when it took effect"})

    stages = _stages(run)
    ticks = ctrl.drop(columns=[c for c in ctrl.columns if c.startswith("u_")])
    ticks = ticks.join(stages, on="tick")
    t = sim_at(ctrl["t_state_rx_ns"])
    out.append({"topic": "/controller/tick", "df": ticks, "t_sim": t, "log_ns": _log_ns(t, ctrl["t_state_rx_ns"], clock),
                "title": "hil.ControllerTick", "what": "one controller tick: timing, deadline, action, latency stages (ns)"})

    sent = ctrl.loc[ctrl["cmd_seq"] >= 0, ["cmd_seq", "state_seq", "tick", "t_cmd_sent_ns", "action",
                                            *[c for c in ctrl.columns if c.startswith("u_")]]]
    t = sim_at(sent["t_cmd_sent_ns"])
    out.append({"topic": "/controller/cmd", "df": sent, "t_sim": t, "log_ns": _log_ns(t, sent["t_cmd_sent_ns"], clock),
                "title": "hil.CommandSent", "what": "one command as the controller sent it (tick: the controller tick)"})

    frames = dbc_frames(run)
    if frames is not None and len(frames[0]):
        df, can_units = frames
        t = sim_at(df["t_mono_ns"])
        out.append({"topic": "/can/frames", "df": df, "t_sim": t, "log_ns": _log_ns(t, df["t_mono_ns"], clock),
                    "title": "hil.CanFrame", "units": can_units,
                    "what": "one DBC frame on the bus, decoded with the run's DBC (bus.dbc): its name, ID and "
                            "signals (x / u: the task's state / command components, in their units)"})

    transfers = dronecan_transfers(run)
    if transfers is not None and len(transfers):
        t = sim_at(transfers["t_mono_ns"])
        out.append({"topic": "/can/transfers", "df": transfers, "t_sim": t,
                    "log_ns": _log_ns(t, transfers["t_mono_ns"], clock), "title": "hil.DroneCanTransfer",
                    "what": "one DroneCAN transfer on the bus, at its last frame's end: data type, source node, "
                            "frames and its fields (u in the command's units, x in the state's)"})

    for ch in out:
        ch["schema"] = _schema(ch.pop("title"), ch["df"], ch.pop("units", units), ch.pop("what"))
        ch["docs"] = _records(ch.pop("df"), ch.pop("t_sim"))
    return out


# -- the file -------------------------------------------------------------------------


def _read_json_files(run_dir: Path) -> dict[str, Any]:
    out = {}
    for key, name in JSON_FILES.items():
        path = run_dir / name
        if path.is_file():
            try:
                out[key] = json.loads(path.read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise logs.LogError(f"{path}: not valid JSON ({exc})") from None
    return out


def _metadata(values: dict) -> dict[str, str]:
    return {str(k): json.dumps(v) for k, v in values.items()}


def export_mcap(run_dir: str | Path, out_path: str | Path | None = None, *, clock: str = "sim") -> Path:
    """Write the run folder ``run_dir`` as one MCAP file; return its path.

    ``out_path`` defaults to ``run_dir/run.mcap`` (an existing file is replaced). ``clock``
    is the log time: ``"sim"`` (simulated time since reset) or ``"mono"`` (the monotonic
    clock the processes logged). Raises :class:`hil.logs.LogError` (a ValueError) for a
    folder that is not a readable run, ValueError for a bad ``clock``, OSError if the file
    cannot be written.
    """
    import foxglove
    from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

    from hil.export import scene

    if clock not in CLOCKS:
        raise ValueError(f"clock={clock!r}: expected one of {', '.join(CLOCKS)}")
    run_dir = Path(run_dir)
    run = logs.load(run_dir)
    out_path = Path(out_path) if out_path is not None else run_dir / DEFAULT_FILE
    if not out_path.parent.is_dir():
        raise OSError(f"{out_path}: folder {str(out_path.parent)!r} does not exist")
    if out_path.is_dir():
        raise OSError(f"{out_path}: is a folder; expected the name of the MCAP file to write")
    files = _read_json_files(run_dir)
    task = run.config.get("task")
    geo = scene.geometry(task) if isinstance(task, str) else None
    scene_note = None
    if geo is not None:
        expected = list(scene.observation_names(task))
        if run.obs_names != expected:
            geo, scene_note = None, (f"observation {run.obs_names} is not the {task} world's {expected}: "
                                     "no 3-D scene")
    elif task is not None:
        scene_note = (f"task {task!r} has no 3-D scene (the exporter draws {', '.join(scene.SCENE_TASKS)}; a task "
                      "draws its own through its declaration's scene)")
    if geo is not None and "declared_scene" in geo and len(run.X):
        try:  # a task's own scene function: a broken one costs the scene, not the export
            scene.tick(task, geo, dict(zip(run.obs_names, run.X[0].tolist())), 0)
        except Exception as exc:
            geo, scene_note = None, f"task {task!r}: its scene {geo['declared_scene']} failed: {type(exc).__name__}: {exc}"
            log.warning("hil export: %s", scene_note)
    if scene_note:
        log.info("hil export: %s", scene_note)

    json_channels = channels(run, clock)
    plant_log_ns = json_channels[0]["log_ns"]
    first_ns = int(min((int(ch["log_ns"].min()) for ch in json_channels if len(ch["log_ns"])), default=0))

    headers = {"plant_header": run.meta["plant_header"], "controller_header": run.meta["controller_header"]}
    info = {"task": task, "clock": clock, **files, **headers, "scene_geometry": geo, "scene_note": scene_note}
    export_meta = {"format": "hil run as MCAP", "clock": clock, "log_time": (
        "simulated ns since the plant's reset" if clock == "sim" else "CLOCK_MONOTONIC ns as logged"),
        "task": task, "scene": geo is not None, "scene_note": scene_note}

    # written next to the target and renamed when complete: a failed export leaves no half file
    partial = out_path.with_name(out_path.name + ".partial")
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(partial, allow_overwrite=True, context=ctx)
    done = False
    try:
        events: list[tuple[int, int, Any, Any]] = []  # (log ns, order, channel, message)
        order = 0
        for ch in json_channels:
            schema = foxglove.Schema(name=ch["schema"]["title"], encoding="jsonschema",
                                     data=json.dumps(ch["schema"]).encode())
            channel = foxglove.Channel(ch["topic"], schema=schema, message_encoding="json", context=ctx)
            for ns, doc in zip(ch["log_ns"], ch["docs"]):
                events.append((int(ns), order, channel, doc))
                order += 1
        info_channel = foxglove.Channel("/run/info", schema={"title": "hil.RunInfo", "type": "object"}, context=ctx)
        events.append((first_ns, -1, info_channel, _jsonable(info)))
        if geo is not None:
            scene_ch = SceneUpdateChannel("/scene", context=ctx)
            tf_ch = FrameTransformsChannel("/tf", context=ctx)
            names = run.obs_names
            for ns, row in zip(plant_log_ns, run.X):
                update, frames = scene.tick(task, geo, dict(zip(names, row.tolist())), int(ns))
                events.append((int(ns), order, tf_ch, frames))
                events.append((int(ns), order + 1, scene_ch, update))
                order += 2
        events.sort(key=lambda e: (e[0], e[1]))
        for ns, _, channel, msg in events:
            channel.log(msg, log_time=max(ns, 0))
        for key, value in (("config", files.get("config")), ("plant_info", files.get("plant_info")),
                           ("run", files.get("run")), ("metrics", files.get("metrics")),
                           ("plant_header", headers["plant_header"]),
                           ("controller_header", headers["controller_header"]),
                           ("scene_geometry", geo), ("export", export_meta)):
            if value:
                writer.write_metadata(f"hil.{key}", _metadata(_jsonable(value)))
        for name in ATTACHED:
            path = run_dir / name
            if path.is_file():
                media = _MEDIA[path.suffix]
                writer.attach(log_time=first_ns, create_time=first_ns, name=name, media_type=media,
                              data=path.read_bytes())
        done = True
    finally:
        writer.close()
        if done:
            partial.replace(out_path)
        else:
            partial.unlink(missing_ok=True)
    return out_path


def _jsonable(value: Any) -> Any:
    """NaN and infinities as None (JSON has neither), recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return _native(value)
