"""A run folder as typed pandas DataFrames, and the usual questions asked of it.

``load(run_dir)`` reads the three Parquet logs a run leaves behind (``plant.parquet``,
``plant_rx.parquet``, ``controller.parquet``), its ``config.json`` and, when the
launcher lived to write it, ``run.json``; it checks every column against the schema
documented in ``docs/logs.md`` and returns a :class:`Run`. The helpers below answer
the questions ``hil report`` answers: latency percentiles, deadline misses over time,
dropouts (periods with no new command at the plant, like pyulog's dropout summary),
lost messages and the task metrics of the CAFVI paper's Table III.

All timestamps are ``CLOCK_MONOTONIC`` nanoseconds (shared by every process on one
Linux host, so stamps from the two processes can be subtracted); simulated times are
seconds since reset. A controller that ran on a clock of its own (``hil run --clock``)
logged its stamps on that clock; :func:`load` maps them onto the plant's.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from controller.process import log_columns as _controller_log_columns
from plant.process import RX_COLUMNS as _PLANT_RX_COLUMNS
from plant.process import log_columns as _plant_log_columns
from transport.tick_log import HEADER_KEY

log = logging.getLogger(__name__)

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

# Keys every task's ``metrics(t_s, X)`` returns (CAFVI Table III).
TASK_METRIC_KEYS = ("completed", "time_to_goal_s", "final_distance_m", "final_swing_deg", "max_swing_deg")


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


CONTROLLER_CLOCK_COLUMNS = ("t_state_rx_ns", "t_compute_start_ns", "t_compute_end_ns", "t_cmd_sent_ns", "deadline_ns")


def _align_clocks(plant: pd.DataFrame, rx: pd.DataFrame, ctrl: pd.DataFrame):
    """The controller ran on its own clock (``--clock``): fit it against the plant's from the
    round trips (transport.clocks.fit_clock: plant send t1, controller receive t2 and send t3,
    plant receive t4, joined on the state) and map its stamps onto the plant's clock. The
    raw stamps stay as ``<column>_local``."""
    from transport.clocks import fit_clock

    sent = ctrl.loc[ctrl["cmd_seq"] >= 0, ["state_seq", "cmd_seq", "t_state_sent_ns", "t_state_rx_ns", "t_cmd_sent_ns"]]
    got = rx.loc[~rx["status"].isin(("refused", "duplicate"))].drop_duplicates("cmd_seq")[["cmd_seq", "t_rx_ns"]]
    trips = sent.merge(got, on="cmd_seq")
    if trips.empty:
        return ctrl, rx, None
    fit = fit_clock(trips["t_state_sent_ns"].to_numpy(), trips["t_state_rx_ns"].to_numpy(), trips["t_cmd_sent_ns"].to_numpy(),
                    trips["t_rx_ns"].to_numpy())
    ctrl = ctrl.copy()
    for col in CONTROLLER_CLOCK_COLUMNS:
        raw = ctrl[col].to_numpy()
        ctrl[f"{col}_local"] = raw
        ctrl[col] = np.where(raw >= 0, fit.to_plant_ns(raw), raw)
    ctrl["state_age_ns"] = ctrl["t_compute_start_ns"] - ctrl["t_state_sent_ns"]
    rx = rx.copy()
    rx["t_cmd_sent_ns_local"] = rx["t_cmd_sent_ns"].to_numpy()
    rx["t_cmd_sent_ns"] = fit.to_plant_ns(rx["t_cmd_sent_ns"].to_numpy()) if len(rx) else rx["t_cmd_sent_ns"]
    return ctrl, rx, {"offset_s": fit.model.offset_s, "drift_ppm": fit.model.drift_ppm, "epoch_ns": fit.model.epoch_ns,
                      "round_trips_used": fit.n_used, "round_trips": fit.n_total, "residual_s": fit.residual_s,
                      "delay_s": fit.delay_s}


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


# -- questions ----------------------------------------------------------------------------


def latency_percentiles(run: Run, q: Iterable[float] = (50, 99, 100)) -> pd.DataFrame:
    """Percentiles (linear interpolation) of the per-state latency and of each stage, in µs.

    Index ``q``; columns ``latency_us`` (state sent -> command applied) and one
    ``<stage>_us`` per entry of :data:`STAGES`. Each is taken over the states for which
    it exists (``latency_us``: states whose command was applied); NaN when none.
    """
    qs = _check_q(q)
    out = {}
    for col in ["latency_ns", *(name for name, _ in STAGES)]:
        values = run.joined[col].dropna().to_numpy(dtype=float) / 1e3
        out[col[:-3] + "_us"] = np.percentile(values, qs) if values.size else np.full(len(qs), np.nan)
    return pd.DataFrame(out, index=pd.Index(qs, name="q"))


def _check_q(q: Iterable[float]) -> list[float]:
    try:
        qs = [float(v) for v in q]
    except (TypeError, ValueError):
        raise LogError(f"q={q!r}: expected an iterable of percentiles in [0, 100]") from None
    if not qs or not all(0.0 <= v <= 100.0 for v in qs):
        raise LogError(f"q={q!r}: expected one or more percentiles in [0, 100]")
    return qs


def controller_t_s(run: Run, clock: str = "sim") -> pd.Series:
    """Time of each controller tick, in seconds.

    ``clock="sim"``: simulated time of the state acted on (the plant's ``t_sim_s``; for a
    state missing from the plant log, extrapolated at one period per sequence number).
    ``clock="mono"``: compute start on the monotonic clock, from the plant's first tick.
    A float Series named ``t_s``, one value per row of ``run.controller``, in its order.
    """
    ctrl, plant = run.controller, run.plant
    if clock == "mono":
        t0 = plant["t_tick_ns"].iat[0] if len(plant) else (ctrl["t_state_rx_ns"].min() if len(ctrl) else 0)
        return ((ctrl["t_compute_start_ns"] - t0) / 1e9).rename("t_s")
    if clock != "sim":
        raise LogError(f"clock={clock!r}: expected 'sim' or 'mono'")
    t = ctrl["state_seq"].map(plant.set_index("state_seq")["t_sim_s"])
    if t.isna().any():
        if run.period_s is None:
            raise LogError(f"{run.run_dir}: cannot place controller ticks in simulated time: no rate_hz in {CONFIG_FILE} and too few plant ticks to infer it")
        seq0, t0 = (int(plant["state_seq"].iat[0]), float(plant["t_sim_s"].iat[0])) if len(plant) else (0, 0.0)
        t = t.fillna(t0 + (ctrl["state_seq"] - seq0) * run.period_s)
    return t.astype("float64").rename("t_s")


def deadline_misses(run: Run, window_s: float = 1.0, clock: str = "sim") -> pd.DataFrame:
    """Deadline misses of the controller over time, in windows of ``window_s`` seconds.

    One row per window from t = 0 to the last controller tick (empty windows included):
    ``t_start_s``, ``t_end_s``, ``ticks`` (controller ticks in the window), ``misses``
    (ticks with ``deadline_met`` false) and ``miss_rate`` (NaN for an empty window).
    ``clock`` as in :func:`controller_t_s`.
    """
    if isinstance(window_s, bool) or not isinstance(window_s, (int, float)) or not math.isfinite(window_s) or window_s <= 0:
        raise LogError(f"window_s={window_s!r}: expected a positive number of seconds")
    columns = {"t_start_s": "float64", "t_end_s": "float64", "ticks": "int64", "misses": "int64", "miss_rate": "float64"}
    if run.controller.empty:
        return pd.DataFrame({c: pd.Series(dtype=d) for c, d in columns.items()})
    t = controller_t_s(run, clock).to_numpy()
    # A tick on a window boundary belongs to the later window (1e-9 absorbs float error in k·P).
    k = np.floor(np.clip(t, 0.0, None) / window_s + 1e-9).astype(np.int64)
    n = int(k.max()) + 1
    ticks = np.bincount(k, minlength=n)
    misses = np.bincount(k, weights=(~run.controller["deadline_met"]).to_numpy(dtype=float), minlength=n).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(ticks > 0, misses / np.maximum(ticks, 1), np.nan)
    start = np.arange(n) * float(window_s)
    return pd.DataFrame({"t_start_s": start, "t_end_s": start + window_s, "ticks": ticks, "misses": misses, "miss_rate": rate}).astype(columns)


def dropouts(run: Run, min_ticks: int = 1) -> pd.DataFrame:
    """Intervals in which no new command took effect at the plant (``new_cmds == 0``).

    One row per maximal run of at least ``min_ticks`` such ticks: ``start_tick``,
    ``end_tick`` (last tick of the run, inclusive), ``ticks``, ``start_s`` and ``end_s``
    (simulated time: start of the first period, end of the last), ``duration_s``,
    ``wall_s`` (the same span on the monotonic clock), ``failsafe_ticks`` (ticks of the
    run with the failsafe input applied) and ``at_end`` (the run lasted to the last tick).
    """
    if isinstance(min_ticks, bool) or not isinstance(min_ticks, (int, np.integer)) or min_ticks < 1:
        raise LogError(f"min_ticks={min_ticks!r}: expected an integer >= 1")
    plant = run.plant
    columns = {"start_tick": "int64", "end_tick": "int64", "ticks": "int64", "start_s": "float64", "end_s": "float64",
               "duration_s": "float64", "wall_s": "float64", "failsafe_ticks": "int64", "at_end": "bool"}
    silent = (plant["new_cmds"] == 0).to_numpy()
    edges = np.diff(np.concatenate([[0], silent.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    keep = (ends - starts + 1) >= min_ticks
    starts, ends = starts[keep], ends[keep]
    if not starts.size:
        return pd.DataFrame({c: pd.Series(dtype=d) for c, d in columns.items()})
    period = run.period_s if run.period_s is not None else 0.0
    t_sim = plant["t_sim_s"].to_numpy()
    t_mono = plant["t_tick_ns"].to_numpy()
    n = len(plant)
    nxt = ends + 1
    at_end = nxt >= n
    end_s = np.where(at_end, t_sim[np.minimum(ends, n - 1)] + period, t_sim[np.minimum(nxt, n - 1)])
    end_ns = np.where(at_end, t_mono[np.minimum(ends, n - 1)] + period * 1e9, t_mono[np.minimum(nxt, n - 1)])
    failsafe = np.concatenate([[0], np.cumsum(plant["failsafe"].to_numpy(dtype=np.int64))])
    return pd.DataFrame({
        "start_tick": plant["tick"].to_numpy()[starts],
        "end_tick": plant["tick"].to_numpy()[ends],
        "ticks": ends - starts + 1,
        "start_s": t_sim[starts],
        "end_s": end_s,
        "duration_s": end_s - t_sim[starts],
        "wall_s": (end_ns - t_mono[starts]) / 1e9,
        "failsafe_ticks": failsafe[ends + 1] - failsafe[starts],
        "at_end": at_end,
    }).astype(columns)


def dropout_summary(run: Run, min_ticks: int = 1) -> dict:
    """pyulog-style summary of :func:`dropouts`: ``count``, and the ``total_s``, ``max_s`` and
    ``mean_s`` of their durations in simulated seconds (all 0 when there is none)."""
    d = dropouts(run, min_ticks)
    if d.empty:
        return {"count": 0, "total_s": 0.0, "max_s": 0.0, "mean_s": 0.0}
    return {"count": len(d), "total_s": float(d["duration_s"].sum()), "max_s": float(d["duration_s"].max()), "mean_s": float(d["duration_s"].mean())}


@dataclass(frozen=True)
class LostMessages:
    """Messages sent and never received, per direction.

    states_sent:              plant ticks (one State each; start-up re-sends of state 0 not counted).
    states_processed:         states the controller acted on (a controller row each).
    states_skipped:           states received but passed over for a newer one (sum of ``states_skipped``).
    states_lost:              states sent while the controller was alive, never received:
                              not processed and not accounted for as skipped.
    states_unanswered_at_end: states sent after the controller's last logged activity (it
                              had stopped or died): not counted as lost.
    commands_sent:            commands the controller sent (rows with ``cmd_seq >= 0``).
    commands_received:        distinct commands in ``plant_rx`` that the plant received
                              (status not in :data:`NOT_RECEIVED_STATUSES`).
    commands_lost:            commands sent while the plant was running, never received
                              (including those a lockstep run's simulated link dropped).
    commands_after_plant_end: commands sent after the plant's last period ended.
    lost_command_seqs:        the ``cmd_seq`` of each lost command.
    """

    states_sent: int
    states_processed: int
    states_skipped: int
    states_lost: int
    states_unanswered_at_end: int
    commands_sent: int
    commands_received: int
    commands_lost: int
    commands_after_plant_end: int
    lost_command_seqs: tuple[int, ...]

    @property
    def total(self) -> int:
        """``states_lost + commands_lost``: what never arrived while both ends were running."""
        return self.states_lost + self.commands_lost

    def as_dict(self) -> dict:
        """The fields as JSON types (``lost_command_seqs`` a list), plus ``total``."""
        d = asdict(self)
        d["lost_command_seqs"] = list(self.lost_command_seqs)
        d["total"] = self.total
        return d


def lost_messages(run: Run) -> LostMessages:
    """Count states the controller never received and commands the plant never received.

    A state is lost if it was sent no later than the controller's last logged activity
    and never acted on, less those the controller reports as skipped; states sent after
    that are ``states_unanswered_at_end``. If the controller logged nothing, every state
    counts as lost, unless ``run.json`` says it died (then as unanswered). A command is
    lost if it was sent no later than the end of the plant's last period and no
    ``plant_rx`` row shows it received (a status outside :data:`NOT_RECEIVED_STATUSES`);
    later ones are ``commands_after_plant_end``.
    """
    plant, ctrl, rx = run.plant, run.controller, run.plant_rx

    if len(ctrl):
        ctrl_last_ns = max(ctrl["t_state_rx_ns"].max(), ctrl["t_compute_end_ns"].max(), ctrl["t_cmd_sent_ns"].max())
    else:  # no sign of life at all: lost if it was meant to be running, else unanswered
        ctrl_last_ns = -math.inf if _controller_died(run) else math.inf
    in_life = plant["t_state_sent_ns"] <= ctrl_last_ns
    missing = int((in_life & ~plant["state_seq"].isin(ctrl["state_seq"])).sum())
    skipped = int(ctrl["states_skipped"].sum())
    if skipped > missing:
        log.warning("%s: controller reports %d skipped states but only %d sent states are unprocessed", run.run_dir, skipped, missing)

    sent = ctrl.loc[ctrl["cmd_seq"] >= 0, ["cmd_seq", "t_cmd_sent_ns"]].drop_duplicates("cmd_seq")
    received = rx.loc[~rx["status"].isin(NOT_RECEIVED_STATUSES), "cmd_seq"].unique()
    plant_end_ns = -math.inf
    if len(plant):
        plant_end_ns = plant["t_tick_ns"].max() + (run.period_s or 0.0) * 1e9
    if len(rx):
        plant_end_ns = max(plant_end_ns, rx["t_rx_ns"].max(), rx["t_applied_ns"].max())
    not_received = sent[~sent["cmd_seq"].isin(received)]
    late = not_received["t_cmd_sent_ns"] > plant_end_ns
    return LostMessages(
        states_sent=len(plant),
        states_processed=len(ctrl),
        states_skipped=skipped,
        states_lost=max(0, missing - skipped),
        states_unanswered_at_end=int((~in_life).sum()),
        commands_sent=len(sent),
        commands_received=int(len(received)),
        commands_lost=int((~late).sum()),
        commands_after_plant_end=int(late.sum()),
        lost_command_seqs=tuple(int(s) for s in not_received.loc[~late, "cmd_seq"]),
    )


def message_accounting(run: Run) -> dict:
    """Every message of the run, per direction: sent, delivered, lost, refused (by reason).

    ``state`` is plant -> controller, ``command`` controller -> plant. Per direction:

    sent:        messages the sender's link accepted, less the start-up re-sends of state 0
                 (``handshake_resends``: how many depends on when the controller came up; the
                 receiver drops those it gets as ``duplicates``).
    delivered:   messages the receiver's link passed on (after its checks, duplicates dropped).
    rejected:    by reason, what the receiver refused: the link's checks (``truncated``,
                 ``bad_crc``, ``foreign`` (not signed / sealed with this run's key),
                 ``unknown_id``, ``wrong_direction``, ``bad_counter``, ``incomplete``...) and,
                 for commands, the plant's own (``answers_unsent_state``, ``bad_length``,
                 ``answers_undelivered_state``) plus, in lockstep, the simulated corruptions.
    rejected_total, duplicates (dropped by the receiver), faults (what the channel injected),
    and ``lost``: from :func:`lost_messages`.
    """
    ph = run.meta.get("plant_header") or {}
    ch = run.meta.get("controller_header") or {}
    p_link, c_link = ph.get("link_stats") or {}, ch.get("link_stats") or {}
    summary = ph.get("summary") or {}
    channel = summary.get("channel") or {}
    lost = lost_messages(run)

    def direction(tx: dict, rx: dict, extra_rejected: dict, injected: dict, lost_n: int) -> dict:
        rejected: dict[str, int] = {}
        for src in (rx.get("rejected") or {}, extra_rejected):
            for reason, n in src.items():
                if n:
                    rejected[reason] = rejected.get(reason, 0) + int(n)
        faults = {k: int(v) for k, v in {**{k: v for k, v in tx.items() if k.startswith("fault_")}, **injected}.items() if v}
        return {"sent": int(tx.get("sent", 0)), "delivered": int(rx.get("received", 0)), "lost": lost_n,
                "rejected": dict(sorted(rejected.items())), "rejected_total": sum(rejected.values()),
                "duplicates": int(rx.get("duplicates", 0)), "faults": faults}

    kept = summary.get("kept_from_input") or {}
    cmd_extra = dict(summary.get("refused") or {})
    if kept.get("corrupted"):  # lockstep: the channel stands in for the plant's CRC check
        cmd_extra["bad_crc"] = cmd_extra.get("bad_crc", 0) + int(kept["corrupted"])
    state = direction(p_link, c_link, {}, channel.get("state") or {}, lost.states_lost)
    resends = int(summary.get("handshake_resends", 0))
    state["sent"] = max(0, state["sent"] - resends)
    state["handshake_resends"] = resends
    return {
        "state": state,
        "command": direction(c_link, p_link, cmd_extra, channel.get("command") or {}, lost.commands_lost),
    }


def bus_capture(run: Run, decode: bool = False) -> pd.DataFrame | None:
    """The run's CAN bus capture (``config.bus_capture``, written by the virtual bus; any
    python-can log format) as a DataFrame: ``t_s`` (bus time, s), ``can_id``, ``extended``,
    ``dlc``, ``data`` (hex), ``message`` (its name in ``transport/hil.dbc``, "" for an ID the
    DBC does not define: another node's), and with ``decode`` one column per DBC signal
    (cantools; NaN where a frame does not carry it). Error and remote frames are left out.
    None when the run has no capture (``bus_capture`` is "" or the file is not there)."""
    import can
    import cantools

    from transport.can_codec import DBC_PATH

    name = (run.config or {}).get("bus_capture", "bus.log")
    name = "bus.log" if name is None else name
    path = run.run_dir / name if name else None
    if path is None or not path.is_file():
        return None
    db = cantools.database.load_file(str(DBC_PATH))
    names = {m.frame_id: m.name for m in db.messages}
    rows = []
    for msg in can.LogReader(str(path)):
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        row = {"t_s": msg.timestamp, "can_id": msg.arbitration_id, "extended": msg.is_extended_id, "dlc": msg.dlc,
               "data": bytes(msg.data).hex(), "message": "" if msg.is_extended_id else names.get(msg.arbitration_id, "")}
        if decode and row["message"]:
            row.update(db.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False))
        rows.append(row)
    return pd.DataFrame(rows, columns=None if rows else ["t_s", "can_id", "extended", "dlc", "data", "message"])


def bus_figures(run: Run) -> dict | None:
    """The run's CAN bus as the virtual bus saw it (``vbus.json``), or None without one.

    channel, bitrate_bps, load_pct (wire busy time over the bus's life), frames,
    arbitrations_contested / arbitration_losses (contests of two or more pending frames,
    and the frames that lost one), delivery_late_mean_us / _max_us (how late this
    process delivered frames against the modelled wire), and, where the bus names its
    nodes: frames_ours / frames_foreign (by the plant's and the controller's node
    addresses, which their CAN links report), foreign_nodes, arbitration_losses_ours,
    nodes_known, and with a capture ``capture`` {file, frames, by_message}. A key the bus
    did not report is None. None when ``vbus.json`` is missing, unreadable (logged as a
    warning) or has no entry for the run's channel.
    """
    path = run.run_dir / "vbus.json"
    if not path.is_file():
        return None
    try:
        stats = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        log.warning("%s: unreadable (%s)", path, exc)
        return None
    channel = (run.config or {}).get("can_channel", "vcan0")
    ch = (stats.get("channels") or {}).get(channel)
    if ch is None:
        return None
    out = {"channel": channel, "bitrate_bps": stats.get("bitrate_bps")}
    for key in ("load_pct", "frames", "arbitrations_contested", "arbitration_losses", "delivery_late_mean_us",
                "delivery_late_max_us", "tx_overflow", "rx_overflow"):
        out[key] = ch.get(key)
    nodes = ch.get("per_node")
    if isinstance(nodes, dict):
        ours = set()
        for header in (run.meta.get("plant_header") or {}, run.meta.get("controller_header") or {}):
            link = header.get("link_stats") or {}
            for d in (link, link.get("can") or {}):
                if d.get("node"):
                    ours.add(d["node"])
        mine = [n for name, n in nodes.items() if name in ours]
        other = {name: n for name, n in nodes.items() if name not in ours}
        out["frames_ours"] = sum(int(n.get("frames_sent", 0)) for n in mine)
        out["frames_foreign"] = sum(int(n.get("frames_sent", 0)) for n in other.values())
        out["foreign_nodes"] = sum(1 for n in other.values() if n.get("frames_sent", 0))
        out["arbitration_losses_ours"] = sum(int(n.get("arbitration_losses", 0)) for n in mine)
        out["nodes_known"] = len(mine)
    frames = bus_capture(run)
    if frames is not None:
        counts = frames["message"].replace("", "(not in the DBC)").value_counts().sort_index()
        out["capture"] = {"file": run.config.get("bus_capture") or "bus.log", "frames": len(frames),
                          "by_message": {str(k): int(v) for k, v in counts.items()}}
    return out


def _controller_died(run: Run) -> bool:
    info = run.meta.get("run") or {}
    code = (info.get("exit") or {}).get("controller") if isinstance(info.get("exit"), dict) else None
    return bool(info.get("controller_died")) or (code not in (None, 0))


# -- the harness's own share ----------------------------------------------------------

OVERHEAD_COLUMNS = ("wire_state_ns", "injected_state_ns", "overhead_state_ns", "wire_cmd_ns", "injected_cmd_ns",
                    "quantisation_ns", "overhead_cmd_ns")


def harness_overhead(run: Run) -> pd.DataFrame | None:
    """What the harness itself adds to each direction of a realtime run, per plant tick (ns).

    One row per plant tick, aligned with ``run.joined``. The measured stages hold time
    the run models on purpose; taking that out leaves the harness's own cost (encoding,
    the link's software path, waking the receiving process, the loops' bookkeeping):

    - ``overhead_state_ns`` = ``uplink_ns`` − ``wire_state_ns`` − ``injected_state_ns``;
    - ``overhead_cmd_ns`` = ``downlink_ns`` − ``wire_cmd_ns`` − ``injected_cmd_ns``
      + (``apply_ns`` − ``quantisation_ns``).

    ``wire_*``: the message's frames on the CAN wire (:func:`transport.can_wire.frame_bits`
    of each frame as the codec lays it out, over the bus bitrate; 0 over Zenoh).
    ``injected_*``: the latency the run's fault injector gave that message (its seeded
    decision replayed: latency plus the drawn jitter, never earlier than the message
    before it, a reorder hold until the next message); 0 without faults.
    ``quantisation_ns``: from the plant's receipt to the next physics substep, where a
    command takes effect by design. A value is NaN where its stage did not happen (no
    answer, a dropped message). None for a lockstep run, where faults act in simulated time
    and the wall-clock stages are all the two processes' own, and for a run with no ticks.
    """
    cfg = run.config
    if cfg.get("mode", "realtime") != "realtime" or run.plant.empty:
        return None
    j = run.joined
    n = len(j)
    out = pd.DataFrame(index=j.index)
    state_kind, cmd_kind = {"zenoh": ("zenoh", "zenoh"), "can": ("can", "can"), "both": ("zenoh", "can")}.get(
        cfg.get("link") or "zenoh", ("zenoh", "zenoh"))
    bitrate = _bus_bitrate(run)
    faults = _channel_faults(cfg)
    header = run.meta.get("plant_header") or {}
    resends = int(((header.get("summary") or {}).get("handshake_resends")) or 0)

    # the states: one fault decision per send; state 0 is sent 1 + resends times (the last one logged)
    t_state = j["t_state_sent_ns"].to_numpy(dtype=np.int64)
    state_index = np.arange(n) + resends
    injected_state = _replay_injection(faults.state if faults else None, f"plant/{state_kind}", state_index, t_state)
    out["injected_state_ns"] = injected_state
    out["wire_state_ns"] = _state_wire_ns(run, bitrate) if state_kind == "can" else 0.0
    out["overhead_state_ns"] = j["uplink_ns"].astype("float64") - out["wire_state_ns"] - out["injected_state_ns"]

    # the commands: one decision per command sent, in cmd_seq order
    sent = run.controller.loc[run.controller["cmd_seq"] >= 0, ["cmd_seq", "t_cmd_sent_ns"]].sort_values("cmd_seq")
    inj = _replay_injection(faults.command if faults else None, f"controller/{cmd_kind}",
                            sent["cmd_seq"].to_numpy(dtype=np.int64), sent["t_cmd_sent_ns"].to_numpy(dtype=np.int64))
    by_seq = pd.Series(inj, index=sent["cmd_seq"].to_numpy())
    rx_seq = j["rx_cmd_seq"]
    out["injected_cmd_ns"] = rx_seq.map(by_seq).astype("float64").where(rx_seq.notna()).fillna(0.0)
    out["wire_cmd_ns"] = _command_wire_ns(run, bitrate) if cmd_kind == "can" else 0.0
    out["quantisation_ns"] = _quantisation_ns(run)
    out["overhead_cmd_ns"] = (j["downlink_ns"].astype("float64") - out["wire_cmd_ns"] - out["injected_cmd_ns"]
                              + j["apply_ns"].astype("float64") - out["quantisation_ns"])
    return out[list(OVERHEAD_COLUMNS)]


def _channel_faults(cfg: dict):
    from transport.faults import parse_channel_faults

    spec = cfg.get("faults")
    if not spec or not isinstance(spec, str):
        return None
    try:
        return parse_channel_faults(spec, seed=cfg.get("seed"))
    except ValueError:
        return None


def _replay_injection(fc, stream: str, index: np.ndarray, t_submit_ns: np.ndarray) -> np.ndarray:
    """The latency the realtime injector (:class:`transport.faults.FaultInjector`) gave each message:
    decision ``index[i]`` of ``stream``, submitted at ``t_submit_ns[i]``; NaN for a dropped one."""
    from transport.faults import FaultModel

    out = np.zeros(len(index), dtype=float)
    if fc is None or not fc.active or not len(index):
        return out
    if not fc.needs_delay_thread:  # drop / duplicate / corrupt only: sent at once
        return out
    model = FaultModel(fc, stream=stream)
    decisions = [model.decide() for _ in range(int(index.max()) + 1)]
    hold_ns = round(fc.reorder_hold_s * 1e9)
    last_due = 0
    held: tuple[int, int] | None = None  # (row, release-by ns)
    for i in np.argsort(index, kind="stable"):
        d = decisions[int(index[i])]
        t = int(t_submit_ns[i])
        if held is not None and t >= held[1]:  # nothing came in time: released at its hold's end
            out[held[0]] = held[1] - t_submit_ns[held[0]]
            held = None
        if d.drop:
            out[i] = math.nan
            continue
        due = max(t + round(d.delay_s * 1e9), last_due)
        last_due = due
        if held is not None:
            out[held[0]] = due - t_submit_ns[held[0]]
            held = None
            out[i] = due - t
        elif d.reorder:
            held = (i, due + hold_ns)
        else:
            out[i] = due - t
    if held is not None:
        out[held[0]] = held[1] - t_submit_ns[held[0]]
    return out


def _bus_bitrate(run: Run) -> float:
    """The virtual bus's bitrate (``vbus.json``), else the configured one."""
    vbus = _read_json(run.run_dir / "vbus.json", required=False) or {}
    return float(vbus.get("bitrate_bps") or run.config.get("can_bitrate") or 1_000_000)


def _frames_wire_ns(msgs, bitrate: float, key: bytes) -> np.ndarray:
    """Wire time of each message's frames (None: no message), as the CAN codec lays them out."""
    from transport.can_codec import default_codec, key_byte
    from transport.can_wire import frame_bits

    codec, kb, counters = default_codec(), key_byte(key), {}
    out = np.zeros(len(msgs), dtype=float)
    for i, msg in enumerate(msgs):
        if msg is None:
            continue
        try:
            frames = codec.encode(msg, counters, kb)
        except Exception:  # a value the layout cannot carry was never sent either
            continue
        out[i] = sum(frame_bits(fid, data).total for fid, data in frames) / bitrate * 1e9
    return out


def _run_key(run: Run) -> bytes:
    ports = _read_json(run.run_dir / "ports.json", required=False) or {}
    try:
        return bytes.fromhex(ports.get("key") or "")
    except ValueError:
        return b""


def _state_wire_ns(run: Run, bitrate: float) -> np.ndarray:
    from transport.messages import State

    p = run.plant
    names = run.obs_names
    cols = [f"xm_{n}" for n in names] if f"xm_{names[0]}" in p else [f"x_{n}" for n in names]
    X = p[cols].to_numpy(dtype=float)
    t_s = (p["t_sample_s"] if "t_sample_s" in p else p["t_sim_s"]).to_numpy(dtype=float)
    failsafe = np.concatenate([[False], p["failsafe"].to_numpy(dtype=bool)[:-1]])
    t_sent = p["t_state_sent_ns"].to_numpy(dtype=np.int64)
    msgs = []
    for k in range(len(p)):
        try:
            msgs.append(State(seq=k, t_mono_ns=int(t_sent[k]), t_sim_ns=round(t_s[k] * 1e9), x=X[k], failsafe=bool(failsafe[k])))
        except Exception:
            msgs.append(None)
    return _frames_wire_ns(msgs, bitrate, _run_key(run))


def _command_wire_ns(run: Run, bitrate: float) -> np.ndarray:
    from transport.messages import Command

    j = run.joined
    U = j[[f"ctrl_u_{n}" for n in run.cmd_names]].to_numpy(dtype=float)
    msgs = []
    for i, (seq, t_sent, state_seq) in enumerate(zip(j["rx_cmd_seq"], j["t_cmd_sent_ns"], j["state_seq"])):
        try:
            msgs.append(Command(seq=int(seq), t_mono_ns=int(t_sent), state_seq=int(state_seq), u=U[i]))
        except Exception:  # no command, or none received
            msgs.append(None)
    return _frames_wire_ns(msgs, bitrate, _run_key(run))


def _quantisation_ns(run: Run) -> np.ndarray:
    """Receipt -> the next physics substep on the plant's realtime grid (T_k = T_0 + k·P; the
    substeps of period k at T_k + j·dt), as the plant loop places a command; NaN if none."""
    j, period_s = run.joined, run.period_s
    hz = (run.meta.get("plant_header") or {}).get("physics_hz") or run.config.get("physics_hz")
    out = np.full(len(j), np.nan)
    if not hz or not period_s or len(j) < 2:
        return out
    period_ns = int(round(period_s * 1e9))
    n_sub = int(round(float(hz) * period_s))
    dt_ns = period_ns / n_sub
    t_origin = int(run.plant["t_tick_ns"].iloc[1]) - period_ns  # tick 0 logs its pre-handshake stamp
    rx = j["t_cmd_rx_ns"].astype("float64").to_numpy()
    for i, t in enumerate(rx):
        if not np.isfinite(t):
            continue
        rel = int(t) - t_origin
        if rel < 0:  # before the first tick: it takes effect at T_0
            out[i] = -rel
            continue
        k, within = divmod(rel, period_ns)
        sub = min(n_sub, math.ceil(within / dt_ns))
        out[i] = t_origin + k * period_ns + int(round(sub * dt_ns)) - int(t)
    return out


def task_metrics(run: Run, task: Any = None) -> dict:
    """The task's own metrics of the run plus ``compute_s`` (total controller compute time).

    ``task``: an object with ``metrics(t_s, X) -> dict``; by default
    ``plant.tasks.get_task(config["task"])``. ``X`` holds the observations in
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


class QuadrupedNavigation:
    """The quadruped's navigation task as a report sees it (``plant.quadruped_tasks.task_metrics``
    at the last tick): ``completed`` is whether it reached the landmark row, ``final_distance_m``
    the distance to the composite target (eq. 14's weighted landmarks); the per-landmark
    distances, terminal costs g_i and g' go to ``task_extra``. Times to goal and swings do
    not apply (None)."""

    name = "quadruped"

    def metrics(self, t_s, X) -> dict:
        from plant.quadruped import OBS_NAMES
        from plant.quadruped_tasks import task_metrics

        p = X[-1, [OBS_NAMES.index("p_x_m"), OBS_NAMES.index("p_y_m")]]
        m = task_metrics(p)
        return {"completed": bool(m["reached_row"]), "time_to_goal_s": None,
                "final_distance_m": float(m["distance_to_composite_target_m"]), "final_swing_deg": None,
                "max_swing_deg": None, **m}


def _find_task(config: dict) -> tuple[Any, str | None]:
    name = config.get("task")
    if not isinstance(name, str) or not name:
        return None, f"{CONFIG_FILE} names no task (task={name!r})"
    if name == "quadruped":
        return QuadrupedNavigation(), None
    try:
        from plant.tasks import get_task
    except ImportError as exc:
        return None, f"task metrics unavailable: cannot import plant.tasks.get_task ({exc})"
    try:
        return get_task(name), None
    except (KeyError, ValueError, LookupError) as exc:
        return None, f"unknown task {name!r}: {exc}"
