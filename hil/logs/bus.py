"""The run's CAN bus: the virtual bus's figures (``vbus.json``) and its frame capture, under
the run's CAN profile (``config.can_profile``: the DBC, or DroneCAN transfers)."""

from __future__ import annotations

import json
import logging
import re

import pandas as pd

from hil.logs.schema import Run
from hil.rundir import BUS_DBC

log = logging.getLogger(__package__)  # one logger for the package: its warnings name hil.logs

# what a CAN link logs when it opens (transport.can_link): read even when the process died before its header
_NODE_LINE = re.compile(r"can link (plant|controller) on .* as node (\S+)")
_COLUMNS = ["t_s", "can_id", "extended", "dlc", "data", "message"]


def _capture_path(run: Run):
    name = (run.config or {}).get("bus_capture", "bus.log")
    name = "bus.log" if name is None else name
    path = run.run_dir / name if name else None
    return path if path is not None and path.is_file() else None


def run_dbc(run: Run):
    """The DBC the run's frames were laid out by, as a cantools database: the run folder's
    ``bus.dbc`` (the task's signal names and units, :mod:`transport.dbc`), else, for a run
    from before it was written, the generic ``transport/hil.dbc`` (the same wire)."""
    import cantools

    from transport.dbc import DBC_PATH

    path = run.run_dir / BUS_DBC
    if path.is_file():
        try:
            return cantools.database.load_file(str(path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            log.warning("%s: unreadable (%s); decoding with %s", path, exc, DBC_PATH.name)
    return cantools.database.load_file(str(DBC_PATH))


def _profile(run: Run) -> str:
    return (run.config or {}).get("can_profile") or "dbc"


def bus_capture(run: Run, decode: bool = False) -> pd.DataFrame | None:
    """The run's CAN bus capture (``config.bus_capture``, written by the virtual bus; any
    python-can log format) as a DataFrame: ``t_s`` (bus time, s), ``can_id``, ``extended``,
    ``dlc``, ``data`` (hex) and ``message``: under the DBC profile the frame's name in the
    run's DBC (:func:`run_dbc`; "" for an ID the DBC does not define: another node's), and
    with ``decode`` one column per DBC signal, named as the task names its components
    (cantools; NaN where a frame does not carry it);
    under DroneCAN the data type's full name ("" for a type neither ``dronecan`` nor our
    vendor DSDL defines, or a standard frame) with ``priority``, ``src`` (node ID) and the
    tail byte's ``start`` / ``end`` / ``transfer_id``. Error and remote frames are left out.
    None when the run has no capture (``bus_capture`` is "" or the file is not there)."""
    import can

    path = _capture_path(run)
    if path is None:
        return None
    if _profile(run) == "dronecan":
        return _dronecan_capture(path)
    db = run_dbc(run)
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
    return pd.DataFrame(rows, columns=None if rows else _COLUMNS)


def _dronecan_capture(path) -> pd.DataFrame:
    import can
    import dronecan

    from transport.dronecan.dsdl import types

    names = {(t.default_dtid, t.kind): name for name, t in dronecan.TYPENAMES.items() if t.default_dtid}
    kind_service, kind_message = dronecan.dsdl.CompoundType.KIND_SERVICE, dronecan.dsdl.CompoundType.KIND_MESSAGE
    ours = {lay.dtid: name for name, lay in types().items()}
    rows = []
    for msg in can.LogReader(str(path)):
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        cid, data = msg.arbitration_id, bytes(msg.data)
        row = {"t_s": msg.timestamp, "can_id": cid, "extended": msg.is_extended_id, "dlc": msg.dlc, "data": data.hex(),
               "message": ""}
        if msg.is_extended_id and data:
            service = bool(cid & 0x80)
            dtid = (cid >> 16) & 0xFF if service else (cid >> 8) & 0xFFFF
            row["message"] = ours.get(dtid, "") if not service else ""
            row["message"] = row["message"] or names.get((dtid, kind_service if service else kind_message), "")
            tail = data[-1]
            row.update(priority=(cid >> 24) & 0x1F, src=cid & 0x7F, start=bool(tail & 0x80), end=bool(tail & 0x40),
                       transfer_id=tail & 0x1F)
        rows.append(row)
    return pd.DataFrame(rows, columns=None if rows else _COLUMNS)


def _wall_minus_mono_s(run: Run) -> float | None:
    try:
        return float(json.loads((run.run_dir / "vbus.json").read_text())["wall_minus_mono_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def dbc_frames(run: Run) -> tuple[pd.DataFrame, dict[str, dict[str, str]]] | None:
    """The frames of a DBC run's capture, decoded with the run's DBC (:func:`run_dbc`), one
    row each, in wire order: ``t_mono_ns`` (the frame's end on the wire, on the processes'
    CLOCK_MONOTONIC, from ``vbus.json``'s ``wall_minus_mono_s``), ``can_id``, ``message``
    (the frame's name), its header signals under their DBC names (``SEQ``, ``N_X``, ...) and
    its value signals as ``x_<name>`` (a State frame's) or ``u_<name>`` (a Command frame's),
    named as the DBC names them. Returned with the value signals' units, ``{"x": {name:
    unit}, "u": {...}}``. Frames the DBC does not define are left out. None when the run is
    not a DBC run over CAN, or has no capture or no clock offset."""
    import can

    from transport.dbc import DIRECTIONS, TRAILER, value_frames

    path = _capture_path(run)
    offset_s = _wall_minus_mono_s(run)
    if _profile(run) != "dbc" or path is None or offset_s is None:
        return None
    db = run_dbc(run)
    values = {f.frame_id: ("x_" if direction == "state" else "u_")
              for direction, (_, third, _) in DIRECTIONS.items() for f in value_frames(db, third)}
    units: dict[str, dict[str, str]] = {"x": {}, "u": {}}
    for m in db.messages:
        if m.frame_id in values:
            units[values[m.frame_id][0]].update({s.name: s.unit or "" for s in m.signals if s.name not in TRAILER})
    names = {m.frame_id: m.name for m in db.messages}
    rows = []
    for msg in can.LogReader(str(path)):
        fid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or fid not in names:
            continue
        row = {"t_mono_ns": round((msg.timestamp - offset_s) * 1e9), "can_id": fid, "message": names[fid]}
        try:
            fields = db.decode_message(fid, bytes(msg.data), decode_choices=False)
        except Exception:  # cantools raises its own DecodeError, or struct's, for a frame it cannot read
            rows.append(row)
            continue
        prefix = values.get(fid, "")
        row.update({(prefix + k if prefix and k not in TRAILER else k): v for k, v in fields.items()})
        rows.append(row)
    df = pd.DataFrame(rows, columns=None if rows else ["t_mono_ns", "can_id", "message"])
    for name in df.columns[3:]:
        if not name.startswith(("x_", "u_")):  # the header and trailer signals are integers (unit scale)
            df[name] = df[name].astype("Int64")
    return df, units


def dronecan_transfers(run: Run) -> pd.DataFrame | None:
    """The transfers of a DroneCAN run's capture, one row each, in wire order: ``t_mono_ns``
    (its last frame's end on the wire, on the processes' CLOCK_MONOTONIC, from ``vbus.json``'s
    ``wall_minus_mono_s``), ``type``, ``src``, ``priority``, ``transfer_id``, ``frames``, and
    its fields: ``seq`` / ``state_seq`` / ``failsafe`` and ``x_<obs name>`` (hil.State,
    hil.CommandRef), ``u_<cmd name>`` (ArrayCommand, scaled back to the command's units),
    ``uptime_s`` / ``health`` / ``mode`` (NodeStatus); missing where a type has no such field.
    None when the run is not a DroneCAN run, or has no capture or no clock offset."""
    import can

    from transport.dronecan.dsdl import types
    from transport.dronecan.profile import ARRAY_COMMAND, COMMAND_REF, NODE_STATUS, STATE
    from transport.dronecan.wire import TransferReceiver

    path = _capture_path(run)
    offset_s = _wall_minus_mono_s(run)
    if _profile(run) != "dronecan" or path is None or offset_s is None:
        return None
    lays = {lay.dtid: lay for lay in types().values()}
    rx = TransferReceiver({dtid: lay.crc_seed for dtid, lay in lays.items()})
    header = run.meta.get("plant_header") or {}
    obs, cmd = list(header.get("obs_names") or []), list(header.get("cmd_names") or [])
    lo, hi = header.get("cmd_lo") or [], header.get("cmd_hi") or []
    rows = []
    for msg in can.LogReader(str(path)):
        t = rx.feed(msg.arbitration_id, bytes(msg.data), extended=msg.is_extended_id, remote=msg.is_remote_frame,
                    error=msg.is_error_frame)
        if t is None:
            continue
        lay = lays[t.dtid]
        row = {"t_mono_ns": round((msg.timestamp - offset_s) * 1e9), "type": lay.full_name, "src": t.src,
               "priority": t.priority, "transfer_id": t.transfer_id, "frames": t.frames}
        try:
            fixed, items = lay.unpack(t.payload)
        except ValueError:
            rows.append(row)
            continue
        if lay.full_name == NODE_STATUS:
            row.update(uptime_s=fixed[0], health=fixed[1][0], mode=fixed[1][1])
        elif lay.full_name == STATE:
            row.update(seq=fixed[0], failsafe=bool(fixed[3] & 1))
            row.update({f"x_{name}": v for name, (v,) in zip(obs, items)})
        elif lay.full_name == COMMAND_REF:
            row.update(seq=fixed[0], state_seq=fixed[1])
        elif lay.full_name == ARRAY_COMMAND and len(lo) == len(hi):
            for a, _, v in items:
                if a < len(cmd) and a < len(lo):
                    row[f"u_{cmd[a]}"] = (hi[a] + lo[a]) / 2 + v * (hi[a] - lo[a]) / 2
        rows.append(row)
    df = pd.DataFrame(rows)
    for name in ("seq", "state_seq", "uptime_s", "health", "mode"):
        if name in df:
            df[name] = df[name].astype("Int64")
    if "failsafe" in df:
        df["failsafe"] = df["failsafe"].astype("boolean")
    return df


def _frames(path):
    import can

    for msg in can.LogReader(str(path)):
        if not (msg.is_error_frame or msg.is_remote_frame):
            yield msg.arbitration_id, msg.is_extended_id, bytes(msg.data)


def _run_key(run: Run) -> bytes | None:
    """The run's key from ``ports.json`` (None without it: the capture cannot be judged)."""
    try:
        return bytes.fromhex(json.loads((run.run_dir / "ports.json").read_text()).get("key", ""))
    except (OSError, ValueError, AttributeError):
        return None


def our_nodes(run: Run) -> set[str]:
    """The bus addresses of the run's own CAN nodes: from the processes' log headers, and
    from the line each CAN link logs when it opens (there even when the process was killed
    before it wrote a header)."""
    ours = set()
    for header in (run.meta.get("plant_header") or {}, run.meta.get("controller_header") or {}):
        link = header.get("link_stats") or {}
        for d in (link, link.get("can") or {}):
            if d.get("node"):
                ours.add(d["node"])
    for role in ("plant", "controller"):
        try:
            text = (run.run_dir / f"{role}.log").read_text(errors="replace")
        except OSError:
            continue
        ours.update(node for who, node in _NODE_LINE.findall(text) if who == role and node != "None")
    return ours


def bus_figures(run: Run) -> dict | None:
    """The run's CAN bus as the virtual bus saw it (``vbus.json``), or None without one.

    channel, bitrate_bps, profile, load_pct (wire busy time over the bus's life), frames,
    arbitrations_contested / arbitration_losses (contests of two or more pending frames,
    and the frames that lost one), delivery_late_mean_us / _max_us (how late this
    process delivered frames against the modelled wire), and, where the bus names its
    nodes: foreign_nodes (nodes that sent frames and are not the run's, see
    :func:`our_nodes`), arbitration_losses_ours, nodes_known. frames_ours / frames_foreign,
    with a capture, judge every frame by the run's key (``ports.json``), so a sender that
    died before it named itself is still ours: ``frames_replayed`` (passes the key but
    repeats what was already on the bus) and ``frames_corrupt`` (a frame of the profile
    that no key makes, or no transfer assembles) are counted apart
    (:func:`transport.can_codec.account`, :func:`transport.dronecan.profile.account`);
    without a capture they count frames by node. With a capture also ``capture`` {file,
    frames, by_message}, and under DroneCAN ``transfers`` and ``frames_per_transfer`` by
    type, and ``nodestatus`` {by_node, frames, load_pct (their share of the wire's time)}.
    A key the bus did not report is None. None when ``vbus.json`` is missing, unreadable
    (logged as a warning) or has no entry for the run's channel.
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
    profile = _profile(run)
    out = {"channel": channel, "bitrate_bps": stats.get("bitrate_bps"), "profile": profile}
    for key in ("load_pct", "frames", "arbitrations_contested", "arbitration_losses", "delivery_late_mean_us",
                "delivery_late_max_us", "tx_overflow", "rx_overflow"):
        out[key] = ch.get(key)
    nodes = ch.get("per_node")
    if isinstance(nodes, dict):
        ours = our_nodes(run)
        mine = [n for name, n in nodes.items() if name in ours]
        other = {name: n for name, n in nodes.items() if name not in ours}
        out["frames_ours"] = sum(int(n.get("frames_sent", 0)) for n in mine)
        out["frames_foreign"] = sum(int(n.get("frames_sent", 0)) for n in other.values())
        out["foreign_nodes"] = sum(1 for n in other.values() if n.get("frames_sent", 0))
        out["arbitration_losses_ours"] = sum(int(n.get("arbitration_losses", 0)) for n in mine)
        out["nodes_known"] = len(mine)
    capture = _capture_path(run)
    key = _run_key(run)
    if capture is not None and key is not None:
        out.update(_judged(run, capture, key, profile, stats))
    frames = bus_capture(run)
    if frames is not None:
        label = "(not in the DBC)" if profile == "dbc" else "(not a known DroneCAN type)"
        counts = frames["message"].replace("", label).value_counts().sort_index()
        out["capture"] = {"file": run.config.get("bus_capture") or "bus.log", "frames": len(frames),
                          "by_message": {str(k): int(v) for k, v in counts.items()}}
    return out


def _judged(run: Run, capture, key: bytes, profile: str, stats: dict) -> dict:
    """frames_ours / _foreign / _replayed / _corrupt of the capture, judged by the run's key."""
    if profile == "dronecan":
        from transport.can_wire import frame_bits
        from transport.dronecan.profile import NODE_STATUS, account
        from transport.dronecan.dsdl import types

        cfg = run.config or {}
        a = account(_frames(capture), key, (cfg.get("plant_node_id", 10), cfg.get("controller_node_id", 20)))
        status = types()[NODE_STATUS].dtid
        bits = n = 0
        for can_id, extended, data in _frames(capture):
            if extended and not can_id & 0x80 and (can_id >> 8) & 0xFFFF == status:
                bits += frame_bits(can_id, data, True).total
                n += 1
        ch = (stats.get("channels") or {}).get(cfg.get("can_channel", "vcan0"), {})
        wire_s = ch.get("elapsed_s") or 0.0
        load = 100 * bits / stats["bitrate_bps"] / wire_s if wire_s and stats.get("bitrate_bps") else None
        return {**{f"frames_{k}": a[k] for k in ("ours", "foreign", "replayed", "corrupt")},
                "transfers": a["transfers"], "frames_per_transfer": a["frames_per_transfer"],
                "nodestatus": {"by_node": a["nodestatus"], "frames": n, "load_pct": load}}
    from transport.can_codec import account

    a = account(_frames(capture), key)
    return {f"frames_{k}": a[k] for k in ("ours", "foreign", "replayed", "corrupt")}
