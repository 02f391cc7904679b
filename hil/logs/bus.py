"""The run's CAN bus: the virtual bus's figures (``vbus.json``) and its frame capture."""

from __future__ import annotations

import json
import logging

import pandas as pd

from hil.logs.schema import Run

log = logging.getLogger(__package__)  # one logger for the package: its warnings name hil.logs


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
