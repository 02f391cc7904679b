"""The harness's own share of each direction of a realtime run: measured stages less the modelled wire,
the injected faults and the physics grid's quantisation."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from hil.logs.schema import Run, _read_json
from transport.links import FAULT_STREAM_KINDS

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
    of each frame as the codec lays it out, over the bus bitrate; 0 over Zenoh or shm).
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
    state_kind, cmd_kind = FAULT_STREAM_KINDS.get(cfg.get("link") or "zenoh", ("zenoh", "zenoh"))  # shm: Zenoh's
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
