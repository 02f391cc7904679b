"""The run folder's files and columns, and :func:`load`, which reads a folder and checks it against them.

The writers (the two process loops) own the schema; the reader takes the columns from
them, checks every one and raises a :class:`LogError` that names the file, the column and
the value. Column by column: ``docs/logs.md``.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from controller.process import log_columns as _controller_log_columns
from hil.logs.clocks import _align_clocks
from plant.process import RX_COLUMNS as _PLANT_RX_COLUMNS
from plant.process import log_columns as _plant_log_columns
from transport.tick_log import HEADER_KEY

log = logging.getLogger(__package__)  # one logger for the package: its warnings name hil.logs

PLANT_FILE = "plant.parquet"
PLANT_RX_FILE = "plant_rx.parquet"
CONTROLLER_FILE = "controller.parquet"
CONFIG_FILE = "config.json"
RUN_FILE = "run.json"

# Fixed columns of each log, name -> dtype. Plant logs add ``x_<obs_name>`` and
# ``u_<cmd_name>`` float64 columns, the controller log ``u_<cmd_name>``, in the
# order of the names in the file's ``hil.header``.
# The writers (the two process loops) own the schema; the reader takes it from them.
PLANT_COLUMNS: dict[str, str] = _plant_log_columns([], [])
PLANT_RX_COLUMNS: dict[str, str] = dict(_PLANT_RX_COLUMNS)
CONTROLLER_COLUMNS: dict[str, str] = _controller_log_columns([])

# plant_rx ``status`` values meaning the command never reached the plant's input:
# lockstep runs apply link faults in simulated time at the plant and log the victims.
LOST_STATUSES = ("dropped", "corrupted")
# plant_rx rows that are not one of the controller's commands reaching the plant: refused
# (foreign, or answering no state the plant sent; ``reason`` says which) and the extra
# copies of a duplicated command.
NOT_RECEIVED_STATUSES = LOST_STATUSES + ("refused", "duplicate")

# The stages of state-sent -> command-applied, in order; they sum to ``latency_ns`` when
# ``compute_ns`` is the wall time from compute start to end, as the controller loop logs it
# (except in lockstep on a ``--target-cpu`` model, where it logs the target's compute).
STAGES: tuple[tuple[str, str], ...] = (
    ("uplink_ns", "plant sent the state -> controller received it"),
    ("wait_ns", "controller received the state -> compute started"),
    ("compute_ns", "compute"),
    ("send_ns", "compute ended -> command sent"),
    ("downlink_ns", "controller sent the command -> plant received it"),
    ("apply_ns", "plant received the command -> it took effect"),
)


class LogError(ValueError):
    """A run folder, one of its files or one of its columns is missing or malformed."""


@dataclass(frozen=True, eq=False)
class Run:
    """One run folder, loaded and checked.

    plant:       one row per control tick (``plant.parquet``).
    plant_rx:    one row per command the plant received (``plant_rx.parquet``).
    controller:  one row per state the controller acted on (``controller.parquet``).
    joined:      one row per plant tick, with the controller tick that acted on its
                 state, the command that answered it and the latency stages.
    meta:        ``config`` (config.json), ``run`` (run.json or None),
                 ``plant_header``, ``plant_rx_header``, ``controller_header``.
    Column by column: ``docs/logs.md``.
    """

    run_dir: Path
    plant: pd.DataFrame
    plant_rx: pd.DataFrame
    controller: pd.DataFrame
    joined: pd.DataFrame
    meta: dict

    @property
    def config(self) -> dict:
        """``config.json``: the configuration the run was started with."""
        return self.meta["config"]

    @property
    def obs_names(self) -> list[str]:
        """The observation's names, in vector order (the plant log's header)."""
        return list(self.meta["plant_header"]["obs_names"])

    @property
    def obs_units(self) -> list[str]:
        """One unit per observation name ("" each when the header names none)."""
        return list(self.meta["plant_header"]["obs_units"])

    @property
    def cmd_names(self) -> list[str]:
        """The command's names, in vector order (the plant log's header)."""
        return list(self.meta["plant_header"]["cmd_names"])

    @property
    def cmd_units(self) -> list[str]:
        """One unit per command name ("" each when the header names none)."""
        return list(self.meta["plant_header"]["cmd_units"])

    @property
    def period_s(self) -> float | None:
        """The control period, s: 1 / ``rate_hz`` of the config, else the median step of
        ``t_sim_s``; None when neither gives one (no rate and fewer than two ticks)."""
        return self.meta["period_s"]

    @property
    def X(self) -> np.ndarray:
        """The observations, shape (ticks, len(obs_names)), columns in ``obs_names`` order."""
        return self.plant[[f"x_{n}" for n in self.obs_names]].to_numpy(dtype=float)


# -- loading ---------------------------------------------------------------------------


def load(run_dir: str | Path) -> Run:
    """Load and check a run folder: its three Parquet logs, ``config.json`` and ``run.json``.

    Every column the writers declare (:data:`PLANT_COLUMNS`, :data:`PLANT_RX_COLUMNS`,
    :data:`CONTROLLER_COLUMNS`, plus ``x_<obs>`` / ``u_<cmd>`` for the names in each
    header) is checked: a missing file or column, a wrong type, a null outside a float
    column, ticks that are not 0, 1, 2, ..., a state logged twice, or a ``status`` that
    disagrees with ``t_applied_ns`` raises :class:`LogError` naming the file, the column
    and the value. Integer columns of any width are widened to int64; columns a newer
    writer added are kept, unchecked. ``run.meta``: ``config``, ``run`` (None without
    ``run.json``), ``plant_header``, ``plant_rx_header`` (None when that log has none),
    ``controller_header``, ``period_s`` and ``clock_fit``: None, unless the controller ran
    on its own clock and round trips were logged; then its stamps are mapped onto the
    plant's (the raw ones kept as ``<column>_local``) and ``clock_fit`` says how (offset,
    drift, residual).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise LogError(f"run folder {str(run_dir)!r}: not a directory")
    config = _read_json(run_dir / CONFIG_FILE, required=True)
    run_json = _read_json(run_dir / RUN_FILE, required=False)

    plant_table, plant_header = _read_parquet(run_dir / PLANT_FILE, header_required=True)
    obs_names = _header_names(plant_header, "obs_names", run_dir / PLANT_FILE)
    cmd_names = _header_names(plant_header, "cmd_names", run_dir / PLANT_FILE)
    for key, names in (("obs_units", obs_names), ("cmd_units", cmd_names)):
        plant_header[key] = _header_units(plant_header, key, len(names), run_dir / PLANT_FILE)
    plant = _to_frame(plant_table, run_dir / PLANT_FILE, _with_vectors(PLANT_COLUMNS, obs_names, cmd_names))

    rx_table, rx_header = _read_parquet(run_dir / PLANT_RX_FILE, header_required=False)
    if "reason" not in rx_table.column_names:  # an older writer's log: no command was refused with a reason
        rx_table = rx_table.append_column("reason", pa.array([""] * rx_table.num_rows, pa.string()))
    plant_rx = _to_frame(rx_table, run_dir / PLANT_RX_FILE, dict(PLANT_RX_COLUMNS))

    ctrl_table, ctrl_header = _read_parquet(run_dir / CONTROLLER_FILE, header_required=True)
    ctrl_cmd_names = _header_names(ctrl_header, "cmd_names", run_dir / CONTROLLER_FILE)
    controller = _to_frame(ctrl_table, run_dir / CONTROLLER_FILE, _with_vectors(CONTROLLER_COLUMNS, [], ctrl_cmd_names))

    _check_rows(plant, plant_rx, controller, run_dir)
    clock_fit = None
    if (ctrl_header or {}).get("clock") and len(controller):
        controller, plant_rx, clock_fit = _align_clocks(plant, plant_rx, controller)
    meta = {
        "run_dir": str(run_dir),
        "config": config,
        "run": run_json,
        "plant_header": plant_header,
        "plant_rx_header": rx_header,
        "controller_header": ctrl_header,
        "period_s": _period_s(config, plant_header, plant),
        "clock_fit": clock_fit,
    }
    joined = _join(plant, plant_rx, controller, ctrl_cmd_names)
    return Run(run_dir=run_dir, plant=plant, plant_rx=plant_rx, controller=controller, joined=joined, meta=meta)


def _read_json(path: Path, required: bool) -> dict | None:
    if not path.is_file():
        if required:
            raise LogError(f"{path}: missing (every run folder holds the config it ran with)")
        return None
    try:
        value = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LogError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise LogError(f"{path}: holds a {type(value).__name__}, expected a JSON object")
    return value


def _read_parquet(path: Path, header_required: bool) -> tuple[pa.Table, dict | None]:
    if not path.is_file():
        stream = path.with_suffix(".arrows")
        if stream.is_file():
            raise LogError(f"{path}: missing, but {stream.name} is there: the process died before closing its log "
                           "(transport.tick_log.recover turns the stream into the Parquet file)")
        raise LogError(f"{path}: missing (expected the {path.stem} log of the run)")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise LogError(f"{path}: not a readable Parquet file ({exc})") from None
    raw = (table.schema.metadata or {}).get(HEADER_KEY)
    if raw is None:
        if header_required:
            raise LogError(f"{path}: no {HEADER_KEY.decode()!r} key in the Parquet key-value metadata")
        return table, None
    try:
        header = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LogError(f"{path}: metadata {HEADER_KEY.decode()!r} is not valid JSON ({exc})") from None
    if not isinstance(header, dict):
        raise LogError(f"{path}: metadata {HEADER_KEY.decode()!r} holds a {type(header).__name__}, expected a JSON object")
    return table, header


def _header_names(header: dict, key: str, path: Path) -> list[str]:
    names = header.get(key)
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        raise LogError(f"{path}: header {key}={names!r}: expected a list of non-empty strings")
    if len(set(names)) != len(names):
        raise LogError(f"{path}: header {key}={names!r}: expected distinct names")
    return names


def _header_units(header: dict, key: str, n: int, path: Path) -> list[str]:
    units = header.get(key)
    if units is None:
        log.warning("%s: header has no %s; plots will show no units", path, key)
        return [""] * n
    if not isinstance(units, list) or len(units) != n or not all(isinstance(u, str) for u in units):
        raise LogError(f"{path}: header {key}={units!r}: expected a list of {n} strings (one per name)")
    return units


def _with_vectors(fixed: dict[str, str], obs_names: list[str], cmd_names: list[str]) -> dict[str, str]:
    cols = dict(fixed)
    cols.update({f"x_{n}": "float64" for n in obs_names})
    cols.update({f"u_{n}": "float64" for n in cmd_names})
    return cols


def _to_frame(table: pa.Table, path: Path, columns: dict[str, str]) -> pd.DataFrame:
    """Check ``table`` against ``columns`` (name -> dtype) and convert it, columns in that order."""
    present = set(table.column_names)
    missing = [c for c in columns if c not in present]
    if missing:
        raise LogError(f"{path}: missing column(s) {missing}: expected {list(columns)}")
    undeclared = [c for c in table.column_names if c[:2] in ("x_", "u_") and c not in columns]
    if undeclared:
        raise LogError(f"{path}: column(s) {undeclared} are not named in the header's obs_names/cmd_names")
    data = {}
    for name in table.column_names:  # in the file's order
        if name in columns:
            data[name] = _convert(table.column(name), name, columns[name], path)
        else:  # a column a newer writer added: kept, not checked
            data[name] = table.column(name).to_pandas()
    return pd.DataFrame(data)


def _convert(col: pa.ChunkedArray, name: str, dtype: str, path: Path):
    t = col.type
    where = f"{path}: column {name!r}"
    if dtype == "float64":
        if not (pa.types.is_floating(t) or pa.types.is_integer(t)):
            raise LogError(f"{where} has type {t}: expected float64")
        return col.cast(pa.float64()).to_numpy()  # nulls become NaN
    if col.null_count:
        first = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
        raise LogError(f"{where} has {col.null_count} null value(s), first at row {first}: expected no nulls ({dtype})")
    if dtype == "int64":
        if not pa.types.is_integer(t):
            raise LogError(f"{where} has type {t}: expected int64")
        try:
            return col.cast(pa.int64(), safe=True).to_numpy()
        except pa.ArrowInvalid as exc:
            raise LogError(f"{where}: values do not fit int64 ({exc})") from None
    if dtype == "bool":
        if not pa.types.is_boolean(t):
            raise LogError(f"{where} has type {t}: expected bool")
        return col.to_numpy(zero_copy_only=False).astype(bool)
    if dtype == "string":
        if not (pa.types.is_string(t) or pa.types.is_large_string(t)):
            raise LogError(f"{where} has type {t}: expected string")
        return pd.array(col.to_pylist(), dtype="string")
    raise AssertionError(f"unknown schema dtype {dtype!r}")


def _check_rows(plant: pd.DataFrame, rx: pd.DataFrame, ctrl: pd.DataFrame, run_dir: Path) -> None:
    for frame, file in ((plant, PLANT_FILE), (ctrl, CONTROLLER_FILE)):
        ticks = frame["tick"].to_numpy()
        bad = np.flatnonzero(ticks != np.arange(len(ticks)))
        if bad.size:
            i = int(bad[0])
            raise LogError(f"{run_dir / file}: column 'tick' is {int(ticks[i])} at row {i}: expected 0, 1, 2, ... (one row per tick)")
        dup = frame["state_seq"].duplicated()
        if dup.any():
            i = int(np.flatnonzero(dup.to_numpy())[0])
            raise LogError(
                f"{run_dir / file}: column 'state_seq' repeats {int(frame['state_seq'].iat[i])} at row {i}: "
                "expected each state at most once"
            )
    applied = rx["status"] == "applied"
    bad = applied & (rx["t_applied_ns"] < 0)
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise LogError(f"{run_dir / PLANT_RX_FILE}: row {i} has status 'applied' but t_applied_ns={int(rx['t_applied_ns'].iat[i])}: expected >= 0")
    bad = ~applied & (rx["t_applied_ns"] >= 0)
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise LogError(f"{run_dir / PLANT_RX_FILE}: row {i} has status {rx['status'].iat[i]!r} but t_applied_ns={int(rx['t_applied_ns'].iat[i])}: expected -1 (never applied)")


def _period_s(config: dict, plant_header: dict, plant: pd.DataFrame) -> float | None:
    for source, cfg in ((CONFIG_FILE, config), (f"{PLANT_FILE} header config", plant_header.get("config") or {})):
        rate = cfg.get("rate_hz") if isinstance(cfg, dict) else None
        if rate is None:
            continue
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
            raise LogError(f"{source}: rate_hz={rate!r}: expected a positive number (Hz)")
        return 1.0 / float(rate)
    steps = np.diff(plant["t_sim_s"].to_numpy())
    steps = steps[np.isfinite(steps) & (steps > 0)]
    return float(np.median(steps)) if steps.size else None


def _nullable(frame: pd.DataFrame, sentinel_cols: Iterable[str] = ()) -> pd.DataFrame:
    """int64 -> Int64 and bool -> boolean (but the join key), so a join can say <NA>;
    -1 sentinels -> <NA>."""
    out = frame.astype({c: "Int64" for c, d in frame.dtypes.items() if d == "int64" and c != "state_seq"})
    out = out.astype({c: "boolean" for c, d in frame.dtypes.items() if d == "bool"})
    for c in sentinel_cols:
        out[c] = out[c].mask(out[c] < 0)
    return out


def _join(plant: pd.DataFrame, rx: pd.DataFrame, ctrl: pd.DataFrame, ctrl_cmd_names: list[str]) -> pd.DataFrame:
    joined = plant.copy()  # the plant's own columns keep their dtypes: every tick has them
    joined["cmd_state_seq"] = joined["cmd_state_seq"].astype("Int64").mask(joined["cmd_state_seq"] < 0)

    c = ctrl.rename(columns={"tick": "ctrl_tick", "t_state_sent_ns": "t_state_sent_acted_ns"})
    c = c.rename(columns={f"u_{n}": f"ctrl_u_{n}" for n in ctrl_cmd_names})
    c = _nullable(c, ["t_cmd_sent_ns", "cmd_seq"])
    joined = joined.merge(c, on="state_seq", how="left", validate="one_to_one")

    # Per state, the command that answered it: the one applied if any, else the first received
    # (refused commands and duplicated copies answer nothing).
    rx = rx.loc[~rx["status"].isin(("refused", "duplicate"))]
    r = rx.assign(_unapplied=rx["t_applied_ns"] < 0).sort_values(["state_seq", "_unapplied", "t_rx_ns"], kind="stable")
    counts = r.groupby("state_seq").size().rename("cmd_rx_count")
    r = r.drop_duplicates("state_seq", keep="first").drop(columns="_unapplied")
    r = r.rename(columns={"cmd_seq": "rx_cmd_seq", "t_cmd_sent_ns": "rx_t_cmd_sent_ns", "t_rx_ns": "t_cmd_rx_ns", "status": "cmd_status"})
    r = _nullable(r, ["t_applied_ns"]).join(counts, on="state_seq")
    joined = joined.merge(r, on="state_seq", how="left", validate="one_to_one")
    joined["cmd_rx_count"] = joined["cmd_rx_count"].fillna(0).astype("int64")

    # The send stamp on the copy of the state the controller acted on (the plant re-sends
    # state 0 until the controller answers, and its log keeps the last send).
    stamp = joined["t_state_sent_acted_ns"].fillna(joined["t_state_sent_ns"].astype("Int64"))
    t_cmd_sent = joined["rx_t_cmd_sent_ns"].fillna(joined["t_cmd_sent_ns"])
    joined["t_state_sent_acted_ns"] = stamp
    joined["latency_ns"] = joined["t_applied_ns"] - stamp
    joined["uplink_ns"] = joined["t_state_rx_ns"] - stamp
    joined["wait_ns"] = joined["t_compute_start_ns"] - joined["t_state_rx_ns"]
    joined["send_ns"] = joined["t_cmd_sent_ns"] - joined["t_compute_end_ns"]
    joined["downlink_ns"] = joined["t_cmd_rx_ns"] - t_cmd_sent
    joined["apply_ns"] = joined["t_applied_ns"] - joined["t_cmd_rx_ns"]
    return joined.drop(columns="rx_t_cmd_sent_ns")
