"""The run's CAN bus: the virtual bus's figures (``vbus.json``) and its frame capture, under
the run's CAN profile (``config.can_profile``: the DBC, or DroneCAN transfers).

On a bus the launcher does not run (a real rig's ``socketcan`` adapters, or a socketcand bus
someone else serves) there is no capture: each end recorded what it sent and received
(``bus-plant.log``, ``bus-controller.log``, :mod:`transport.can_link`), each on its own
host's clock, and :func:`merged_wire` makes one view of the wire from the two
(:func:`bus_figures` then says so in ``source``)."""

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
# what a recording CAN link logs when it opens and closes (transport.can_link)
_REC_OPEN = re.compile(r"can link (plant|controller) recording the frames .* from t_mono ([0-9.]+) s"
                       r"(?: \(attached at t_mono ([0-9.]+) s\))?")
_REC_CLOSE = re.compile(r"can link (plant|controller) recorded (\d+) frames into \S+ until t_mono ([0-9.]+) s \((\d+) dropped\)")
MATCH_WINDOW_S = 1.0  # a frame one end saw and the other: their stamps (on one clock) differ by less
SPAN_SLACK_S = 0.005  # an end's recording span, widened by this for the other host's stamps (clock error)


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

    A run on a bus the launcher did not run has no ``vbus.json``: its figures are built from
    both ends' logs instead (:func:`ends_figures`, ``source`` says so).
    """
    path = run.run_dir / "vbus.json"
    if not path.is_file():
        return ends_figures(run)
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
    out = {"source": "bus capture", "channel": channel, "bitrate_bps": stats.get("bitrate_bps"), "profile": profile}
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
        ch_stats = (stats.get("channels") or {}).get(channel, {})
        out.update(_judged(run, list(_frames(capture)), key, profile, ch_stats.get("elapsed_s"), stats.get("bitrate_bps")))
    frames = bus_capture(run)
    if frames is not None:
        label = "(not in the DBC)" if profile == "dbc" else "(not a known DroneCAN type)"
        counts = frames["message"].replace("", label).value_counts().sort_index()
        out["capture"] = {"file": run.config.get("bus_capture") or "bus.log", "frames": len(frames),
                          "by_message": {str(k): int(v) for k, v in counts.items()}}
    return out


def _judged(run: Run, frames: list, key: bytes, profile: str, wire_s: float | None, bitrate: int | None) -> dict:
    """frames_ours / _foreign / _replayed / _corrupt of ``frames`` ((id, extended, data) in
    wire order), judged by the run's key; under DroneCAN also the transfers and NodeStatus's
    share of ``wire_s`` seconds of a ``bitrate`` wire."""
    if profile == "dronecan":
        from transport.can_wire import frame_bits
        from transport.dronecan.profile import NODE_STATUS, account
        from transport.dronecan.dsdl import types

        cfg = run.config or {}
        a = account(iter(frames), key, (cfg.get("plant_node_id", 10), cfg.get("controller_node_id", 20)))
        status = types()[NODE_STATUS].dtid
        bits = n = 0
        for can_id, extended, data in frames:
            if extended and not can_id & 0x80 and (can_id >> 8) & 0xFFFF == status:
                bits += frame_bits(can_id, data, True).total
                n += 1
        load = 100 * bits / bitrate / wire_s if wire_s and bitrate else None
        return {**{f"frames_{k}": a[k] for k in ("ours", "foreign", "replayed", "corrupt")},
                "transfers": a["transfers"], "frames_per_transfer": a["frames_per_transfer"],
                "nodestatus": {"by_node": a["nodestatus"], "frames": n, "load_pct": load}}
    from transport.can_codec import account

    a = account(iter(frames), key)
    return {f"frames_{k}": a[k] for k in ("ours", "foreign", "replayed", "corrupt")}


# -- a bus the launcher did not run: one view of the wire from both ends' logs ------------------
ROLES = ("plant", "controller")


def end_logs(run: Run) -> dict:
    """The ends' own recordings in the run folder (``bus-plant.log``, ``bus-controller.log``), by role."""
    from hil.rundir import end_record

    return {role: run.run_dir / end_record(role) for role in ROLES if (run.run_dir / end_record(role)).is_file()}


def _same_clock(t: float) -> float:
    return t


def _to_launcher(run: Run, role: str):
    """``role``'s host CLOCK_MONOTONIC (s) onto the launcher's, from the session's clock
    exchanges with that node (``clock_sync.json``: offset θ = node - launcher, fitted over
    time on the quarter with the shortest round trips, as :func:`hil.logs.clocks.session_clock`
    does); unchanged for a node on the launcher's host (it has no exchanges)."""
    import numpy as np

    try:
        samples = json.loads((run.run_dir / "clock_sync.json").read_text())
    except (OSError, ValueError):
        samples = []
    rows = [r for r in samples if isinstance(r, dict) and r.get("node") == role]
    if len(rows) < 2:
        return _same_clock
    t1, t2, t3, t4 = (np.array([r[k] for r in rows], dtype=np.float64) / 1e9 for k in ("t1_ns", "t2_ns", "t3_ns", "t4_ns"))
    theta, delta = ((t2 - t1) + (t3 - t4)) / 2.0, (t4 - t1) - (t3 - t2)
    best = np.argsort(delta)[: max(2, len(rows) // 4)]
    x0 = float(t1[0])
    x = t1[best] - x0
    if np.ptp(x) > 1.0:
        drift, offset = (float(v) for v in np.polyfit(x, theta[best], 1))
    else:
        drift, offset = 0.0, float(np.median(theta[best]))
    return lambda t: t - (offset + drift * (t - offset - x0))


def _spans(run: Run, convert: dict) -> dict:
    """Each end's recording span on the launcher's clock, from its process log
    (:mod:`transport.can_link` logs it): ``open`` (it began to attach: no frame that ended
    before reached it), ``attached`` (every frame that ended later reached it), ``close``;
    a side it did not log is None."""
    out = {}
    for role in ROLES:
        try:
            text = (run.run_dir / f"{role}.log").read_text(errors="replace")
        except OSError:
            text = ""
        opened = [(float(t), float(a or t)) for who, t, a in _REC_OPEN.findall(text) if who == role]
        closed = [(float(t), int(d)) for who, _, t, d in _REC_CLOSE.findall(text) if who == role]
        f = convert.get(role, _same_clock)
        out[role] = {"open": f(opened[-1][0]) if opened else None, "attached": f(opened[-1][1]) if opened else None,
                     "close": f(closed[-1][0]) if closed else None, "dropped": closed[-1][1] if closed else None}
    return out


def _read_end(path, convert) -> list[tuple]:
    import can

    return [(convert(m.timestamp), m.arbitration_id, m.is_extended_id, bytes(m.data), bool(m.is_rx))
            for m in can.LogReader(str(path)) if not (m.is_error_frame or m.is_remote_frame)]


def _residual_shift(p: list, c: list) -> float:
    """What is left of the clock offset (controller minus plant, s) after the session's
    estimate (asked only when an end is on another host): the median stamp difference of the frames of an ID and data each end saw once
    (at least 5 of them; else 0). One end's send and the other's receipt straddle the
    frame's time on the wire, so the median over both directions leaves out most of the delay."""
    import collections
    import statistics

    once_p = collections.Counter((r[1], r[2], r[3]) for r in p)
    once_c = collections.Counter((r[1], r[2], r[3]) for r in c)
    tc = {(r[1], r[2], r[3]): r[0] for r in c if once_c[(r[1], r[2], r[3])] == 1}
    d = [tc[k] - r[0] for r in p if once_p[(k := (r[1], r[2], r[3]))] == 1 and k in tc and abs(tc[k] - r[0]) < 5.0]
    return statistics.median(d) if len(d) >= 5 else 0.0


def _pairs(p: list, c: list, spans: dict, slack_s: float = 0.0) -> dict[int, int]:
    """Which of the controller's rows (index in ``c``) is the same wire frame as which of the
    plant's (index in ``p``). A frame one end saw before the other attached or after it left
    (``spans``, give or take ``slack_s``: :data:`SPAN_SLACK_S` across hosts) has no partner. The others of one ID and
    data are paired in the order each end saw them (a bus delivers every frame to every
    node in one order), the earlier of the two passed over when they are more than
    :data:`MATCH_WINDOW_S` apart; so the counts are exact, and a frame lost on the wire in a
    burst of equal frames may be named one of that burst later. Two sends are never one
    frame. The stamps only bound the pairing; they never pair frames of different ID or data."""
    import collections

    def inside(t: float, role: str) -> bool:
        span = spans.get(role) or {}
        lo, hi = span.get("open"), span.get("close")
        return (lo is None or t >= lo - slack_s) and (hi is None or t <= hi + slack_s)

    keys_p: dict = collections.defaultdict(list)
    keys_c: dict = collections.defaultdict(list)
    for i, r in enumerate(p):
        if inside(r[0], "controller"):
            keys_p[(r[1], r[2], r[3])].append(i)
    for j, r in enumerate(c):
        if inside(r[0], "plant"):
            keys_c[(r[1], r[2], r[3])].append(j)
    out: dict[int, int] = {}
    for k, pi in keys_p.items():
        ci = keys_c.get(k)
        if not ci:
            continue
        i = j = 0
        while i < len(pi) and j < len(ci):
            a, b = p[pi[i]], c[ci[j]]
            d = abs(b[0] - a[0])
            if d > MATCH_WINDOW_S or not (a[4] or b[4]):
                if a[0] <= b[0]:
                    i += 1
                else:
                    j += 1
                continue
            out[pi[i]] = ci[j]
            i += 1
            j += 1
    return out


_WIRE_COLUMNS = ["t_s", "can_id", "extended", "dlc", "data", "sender", "seen_by", "why"]


def merged_wire(run: Run) -> pd.DataFrame | None:
    """One view of the wire from both ends' recordings (:func:`end_logs`), for a run whose
    bus the launcher did not run: a row per frame, in wire order: ``t_s`` (on the launcher's
    CLOCK_MONOTONIC, each end's stamps mapped by the session's clock estimate, then by the
    residual of :func:`_residual_shift`), ``can_id``, ``extended``, ``dlc``, ``data`` (hex),
    ``sender`` ("plant", "controller", or "" for another node's), ``seen_by`` ("both",
    "plant", "controller") and, for a frame one end alone saw, ``why`` the other did not:
    "before the other attached", "after the other left", "the other only sends" (the
    controller on ``--link both`` reads nothing) or "lost on the wire" (both were attached).
    A frame one end sent and the other received is one row (:func:`_pairs`). None without
    either log."""
    paths = end_logs(run)
    if not paths:
        return None
    convert = {role: _to_launcher(run, role) for role in ROLES}
    seen = {role: _read_end(paths[role], convert[role]) if role in paths else [] for role in ROLES}
    p, c = seen["plant"], seen["controller"]
    two_clocks = any(f is not _same_clock for f in convert.values())
    shift = _residual_shift(p, c) if two_clocks else 0.0
    if shift:
        c = [(r[0] - shift, *r[1:]) for r in c]
    spans = _spans(run, convert)
    for role, rows in (("plant", p), ("controller", c)):
        span = spans[role]
        if role == "controller" and shift:
            span.update({k: span[k] - shift for k in ("open", "attached", "close") if span[k] is not None})
        if rows:  # a log line missing (the process was killed): its first and last frame bound it
            span["open"] = span["open"] if span["open"] is not None else rows[0][0]
            span["attached"] = span["attached"] if span["attached"] is not None else span["open"]
            span["close"] = span["close"] if span["close"] is not None else rows[-1][0]
    pairs = _pairs(p, c, spans, SPAN_SLACK_S if two_clocks else 0.0)
    only_sends = {"controller": (run.config or {}).get("link") == "both", "plant": False}

    def why(t: float, other: str, received: bool) -> str:
        span = spans[other]
        if other not in paths or span["attached"] is None or t < span["attached"]:
            return "before the other attached"
        if span["close"] is not None and t > span["close"]:
            return "after the other left"
        if only_sends[other] and received:
            return "the other only sends"
        return "lost on the wire"

    rows = []
    for i, (t, cid, ext, data, rx) in enumerate(p):
        j = pairs.get(i)
        if j is None:
            rows.append((t, cid, ext, len(data), data.hex(), "" if rx else "plant", "plant", why(t, "controller", rx)))
        else:
            sender = "plant" if not rx else ("controller" if not c[j][4] else "")
            rows.append((min(t, c[j][0]), cid, ext, len(data), data.hex(), sender, "both", ""))
    paired = set(pairs.values())
    for j, (t, cid, ext, data, rx) in enumerate(c):
        if j not in paired:
            rows.append((t, cid, ext, len(data), data.hex(), "" if rx else "controller", "controller", why(t, "plant", rx)))
    rows.sort(key=lambda r: r[0])
    df = pd.DataFrame(rows, columns=_WIRE_COLUMNS)
    df.attrs.update(spans=spans, shift_s=shift, files={role: path.name for role, path in paths.items()})
    return df


def ends_figures(run: Run) -> dict | None:
    """The run's CAN bus from both ends' logs (:func:`merged_wire`), for a bus the launcher did
    not run; None without them. ``source`` "ends' logs" (never a bus capture), ``files``;
    ``frames`` (one per frame on the wire, a frame one end sent and the other received once)
    judged by the run's key exactly as a capture is (``frames_ours`` / ``_foreign`` /
    ``_replayed`` / ``_corrupt``); ``seen_by`` {both, plant, controller} and ``one_end_why``
    (why the other end has no record of a frame one end saw); ``by_sender`` {plant,
    controller, others}; ``load_pct``: the frames' bits (stuff bits and intermission
    included, :func:`transport.can_wire.frame_bits`) at ``can_bitrate`` over ``duration_s``,
    from the first end's attach to the last end's close; ``clock_shift_ms``: the residual
    clock offset the frames showed beyond the session's estimate. What only the wire knows
    (arbitration, how late delivery was, which node sent a foreign frame) is None."""
    from transport.can_wire import frame_bits

    wire = merged_wire(run)
    if wire is None:
        return None
    cfg = run.config or {}
    profile = _profile(run)
    bitrate = int(cfg.get("can_bitrate") or 1_000_000)
    frames = [(int(i), bool(e), bytes.fromhex(d)) for i, e, d in zip(wire["can_id"], wire["extended"], wire["data"])]
    spans = wire.attrs["spans"]
    opens = [s["open"] for s in spans.values() if s["open"] is not None]
    closes = [s["close"] for s in spans.values() if s["close"] is not None]
    duration = (max(closes) - min(opens)) if opens and closes else None
    bits = sum(frame_bits(i, d, e).total for i, e, d in frames)
    out = {"source": "ends' logs", "files": wire.attrs["files"], "channel": cfg.get("can_channel", "vcan0"),
           "bitrate_bps": bitrate, "profile": profile, "frames": len(frames), "duration_s": duration,
           "load_pct": 100.0 * bits / bitrate / duration if duration else None,
           "seen_by": {k: int((wire["seen_by"] == k).sum()) for k in ("both", *ROLES)},
           "one_end_why": {str(k): int(v) for k, v in wire.loc[wire["seen_by"] != "both", "why"].value_counts().items()},
           "by_sender": {"plant": int((wire["sender"] == "plant").sum()), "controller": int((wire["sender"] == "controller").sum()),
                         "others": int((wire["sender"] == "").sum())},
           "recording_dropped": {role: s["dropped"] for role, s in spans.items() if role in wire.attrs["files"]},
           "clock_shift_ms": 1e3 * wire.attrs["shift_s"],
           "arbitrations_contested": None, "arbitration_losses": None, "delivery_late_mean_us": None,
           "delivery_late_max_us": None, "foreign_nodes": None}
    key = _run_key(run)
    if key is not None:
        out.update(_judged(run, frames, key, profile, duration, bitrate))
    return out
