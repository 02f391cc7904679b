"""``hil report RUN_DIR``: metrics.json, plots and a Markdown summary of one run.

Built on :mod:`hil.logs`. :func:`build` is what the launcher and ``hil demo`` call; it
writes into the run folder

- ``metrics.json``: the figures below (NaN and missing values as null);
- ``trajectory.png``: observations grouped by unit, and the inputs, against simulated time;
- each task's own plots (its declaration's ``plots``, :data:`TASK_PLOT_NAMES`): ``swing.png``, the load's angles in degrees
  (cargo, rendezvous); ``path.png``, the ground robot's path to the goal; ``rendezvous.png``,
  both robots' paths and the load's distance to the hand-over point; ``landmarks.png``, the
  quadruped's position toward its landmarks; ``hips.png``, its hip angles;
- ``latency.png``: histogram of state-sent -> command-applied latency;
- ``compute.png``: compute time per controller tick against the deadline budget;
- ``report.md``: a short summary linking the plots.

Why one module: metrics.json, the summary text, report.md and the plots are views of one
dict (:func:`metrics`), whose keys they all read; the analysis behind it lives in
:mod:`hil.logs`.
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Any

from hil.fmt import si, sig

log = logging.getLogger(__name__)

HELP = "summarise a run folder: metrics.json, plots and report.md"

METRICS_FILE = "metrics.json"
REPORT_FILE = "report.md"


def add_arguments(parser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", help="run folder written by `hil run`")
    parser.add_argument("--no-plots", action="store_true", help="write metrics.json and report.md only")
    parser.add_argument("--json", action="store_true", help="print metrics.json to stdout instead of the summary")


def main(args) -> int:
    import sys

    from hil.logs import LogError

    try:
        metrics = build(args.run_dir, plots=not args.no_plots)
    except LogError as exc:
        print(f"hil report: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(_jsonable(metrics), indent=2, allow_nan=False))
    else:
        print(summary_text(metrics))
        print(f"report: {Path(args.run_dir) / REPORT_FILE}")
    return 0


def build(run_dir: str | Path, plots: bool = True, task: Any = None) -> dict:
    """Load ``run_dir``, write metrics.json, the plots (unless ``plots=False``) and
    report.md into it, and return the metrics (as written: NaN -> None).

    ``task`` overrides the task object whose ``metrics(t_s, X)`` is used (default:
    ``plant.registry.get_task(config["task"])``). Raises :class:`hil.logs.LogError` for a
    bad run folder.
    """
    from hil import logs

    run = logs.load(run_dir)
    result = metrics(run, task=task)
    result["plots"] = write_plots(run, result) if plots else []
    result = _jsonable(result)
    _write_atomic(run.run_dir / METRICS_FILE, json.dumps(result, indent=2, allow_nan=False) + "\n")
    _write_atomic(run.run_dir / REPORT_FILE, markdown(result))
    return result


def metrics(run, task: Any = None) -> dict:
    """The figures of metrics.json for a loaded :class:`hil.logs.Run` (may hold NaN)."""
    from hil import logs

    cfg, plant, ctrl = run.config, run.plant, run.controller
    info = run.meta.get("run") or {}
    n = len(plant)
    lat = logs.latency_percentiles(run, (50, 99, 100))
    stage_names = ["latency_us"] + [name[:-3] + "_us" for name, _ in logs.STAGES]
    sent = plant["t_state_sent_ns"].to_numpy()[1:]  # tick 0's stamp is the start-up handshake's
    rate = (len(sent) - 1) / ((sent[-1] - sent[0]) / 1e9) if len(sent) > 1 and sent[-1] > sent[0] else math.nan
    t_sim = plant["t_sim_s"].to_numpy()
    t_tick = plant["t_tick_ns"].to_numpy()
    rtf = (t_sim[-1] - t_sim[0]) / ((t_tick[-1] - t_tick[0]) / 1e9) if n > 1 and t_tick[-1] > t_tick[0] else math.nan
    misses = int((~ctrl["deadline_met"]).sum())
    lost = logs.lost_messages(run)
    messages = logs.message_accounting(run)
    by_reason: dict[str, int] = {}
    for d in messages.values():
        for reason, k in d["rejected"].items():
            by_reason[reason] = by_reason.get(reason, 0) + k
    out: dict[str, Any] = {
        "run_dir": str(run.run_dir),
        "task": cfg.get("task"),
        "policy": cfg.get("controller") or cfg.get("policy"),
        "mode": cfg.get("mode"),
        "link": cfg.get("link"),
        "seed": cfg.get("seed"),
        "stopped_by": info.get("stopped_by"),
        "controller_died": info.get("controller_died"),
        "exit": info.get("exit"),
        "run_json_present": run.meta.get("run") is not None,
        "recovered_logs": [p for p in ("plant", "plant_rx", "controller") if (run.meta.get(f"{p}_header") or {}).get("recovered")],
        "ticks": n,
        "controller_ticks": len(ctrl),
        "rate_hz": (1.0 / run.period_s) if run.period_s else None,
        "control_rate_hz": rate,
        "real_time_factor": rtf,
        "duration_sim_s": (t_sim[-1] - t_sim[0] + (run.period_s or 0.0)) if n else 0.0,
        "wall_s": info.get("wall_s"),
        "deadline_s": (run.meta.get("controller_header") or {}).get("deadline_s", cfg.get("deadline_s")),
        "deadline_misses": misses,
        "deadline_miss_rate": misses / len(ctrl) if len(ctrl) else math.nan,
        "latency_us": {"p50": lat.at[50.0, "latency_us"], "p99": lat.at[99.0, "latency_us"],
                       "max": lat.at[100.0, "latency_us"], "count": int(run.joined["latency_ns"].notna().sum())},
        "sim_latency_us": _sim_latency_us(run.joined),
        "stage_latency_us": {s[:-3]: {"p50": lat.at[50.0, s], "p99": lat.at[99.0, s], "max": lat.at[100.0, s]} for s in stage_names[1:]},
        "jitter_us": _jitter_us(sent, run.period_s) if cfg.get("mode", "realtime") == "realtime" else None,
        "lost_messages": lost.total,
        "lost": lost.as_dict(),
        "rejected_messages": sum(by_reason.values()),
        "rejected_by_reason": dict(sorted(by_reason.items())),
        "messages": messages,
        "bus": logs.bus_figures(run),
        "failsafe_ticks": int(plant["failsafe"].sum()),
        "clipped_ticks": int(plant["clipped"].sum()),
        "dropouts": logs.dropout_summary(run),
        "actions": {str(k): int(v) for k, v in ctrl["action"].value_counts().sort_index().items()},
        "controller_errors": int((ctrl["error"] != "").sum()),
        "states_skipped": int(ctrl["states_skipped"].sum()),
        "state_age_us": {"p50": _pct(ctrl["state_age_ns"], 50) / 1e3, "p99": _pct(ctrl["state_age_ns"], 99) / 1e3},
        "compute_us": {"p50": _pct(ctrl["compute_ns"], 50) / 1e3, "p99": _pct(ctrl["compute_ns"], 99) / 1e3,
                       "max": _pct(ctrl["compute_ns"], 100) / 1e3},
    }
    out["harness_overhead_us"] = _harness_overhead_us(run)
    out["compute_replay"] = ((run.meta.get("controller_header") or {}).get("summary") or {}).get("compute_replay")
    out["realism"] = _realism(run)
    out.update(logs.task_metrics(run, task=task))
    return out


def _harness_overhead_us(run) -> dict | None:
    """The harness's own share of each direction (:func:`hil.logs.harness_overhead`), µs, over the
    ticks after tick 0 (whose stamps are the start-up handshake's); None in lockstep."""
    import numpy as np

    from hil import logs

    h = logs.harness_overhead(run)
    if h is None:
        return None
    h = h.iloc[1:]

    def pct(col: str) -> dict:
        v = h[col].to_numpy(dtype=float) / 1e3
        v = v[np.isfinite(v)]
        if not v.size:
            return {"p50": math.nan, "p99": math.nan, "max": math.nan, "count": 0}
        return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "max": float(v.max()), "count": int(v.size)}

    sub = {name: pct(col)["p50"] for name, col in (("wire_state", "wire_state_ns"), ("injected_state", "injected_state_ns"),
                                                     ("wire_command", "wire_cmd_ns"), ("injected_command", "injected_cmd_ns"),
                                                     ("quantisation", "quantisation_ns"))}
    return {"state": pct("overhead_state_ns"), "command": pct("overhead_cmd_ns"), "subtracted_p50": sub}


def _realism(run) -> dict | None:
    """What the robot's own hardware did to the loop: the sensor against the true state (RMS
    error per channel, age of the sample sent), the realised against the commanded input
    (RMS difference per channel), the target CPU's scale; None when no model was on."""
    import numpy as np

    cfg, plant = run.config, run.plant
    specs = {k: cfg.get(k) or "" for k in ("sensor", "actuator", "target_cpu", "clock", "controller_at")}
    if not any(specs.values()):
        return None
    out: dict[str, Any] = dict(specs)
    if run.meta.get("clock_fit"):
        out["clock_fit"] = run.meta["clock_fit"]
    sync = run.run_dir / "clock_sync.json"
    if sync.exists():  # a controller on another host: its clock measured over the session too
        from hil.logs.clocks import session_clock

        out["clock_session"] = session_clock(json.loads(sync.read_text()))
    if "t_sample_s" in plant:
        err = {n: float(np.sqrt(np.mean((plant[f"xm_{n}"] - plant[f"x_{n}"]) ** 2))) for n in run.obs_names}
        age = (plant["t_sim_s"] - plant["t_sample_s"]).to_numpy() * 1e3
        out["sensor_rms_error"] = err
        out["sensor_age_ms"] = {"p50": float(np.percentile(age, 50)), "max": float(age.max())}
        out["sensor_stats"] = ((run.meta.get("plant_header") or {}).get("summary") or {}).get("sensor")
    if any(c.startswith("ur_") for c in plant.columns):
        out["actuator_rms_lag"] = {n: float(np.sqrt(np.mean((plant[f"u_{n}"] - plant[f"ur_{n}"]) ** 2))) for n in run.cmd_names}
    return out


def _sim_latency_us(joined) -> dict:
    """State observed -> command in force, in *simulated* time (µs). In lockstep this is the
    link latency the run simulated; in realtime it equals the wall-clock latency rounded up
    to the physics substep at which the command took effect."""
    import numpy as np

    lat = (joined["t_applied_sim_s"].astype(float) - joined["t_sim_s"].astype(float)).to_numpy() * 1e6
    lat = lat[np.isfinite(lat)]
    if lat.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "count": 0}
    return {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max()), "count": int(lat.size)}


def _pct(series, q: float) -> float:
    import numpy as np

    values = series.to_numpy(dtype=float)
    return float(np.percentile(values, q)) if values.size else math.nan


def _jitter_us(sent_ns, period_s: float | None) -> dict | None:
    """State-send interval against the nominal period (realtime runs), µs."""
    import numpy as np

    if period_s is None or len(sent_ns) < 3:
        return None
    dev = np.diff(sent_ns) / 1e3 - period_s * 1e6
    return {"std": float(np.std(dev)), "p99_abs": float(np.percentile(np.abs(dev), 99)), "max_abs": float(np.max(np.abs(dev)))}


def _ended(m: dict) -> str:
    """How the run ended, in hil.signals' words (not whether the task was completed)."""
    from hil.signals import describe

    if not m.get("stopped_by"):
        return "unknown (no run.json: the launcher did not finish)"
    return describe(m["stopped_by"])


def summary_text(m: dict) -> str:
    """A few lines for a terminal."""
    lat = m["latency_us"]
    lines = [
        f"{m.get('task')} / {m.get('policy')} / {m.get('mode')} over {m.get('link')}: {m['ticks']} ticks at "
        f"{_fmt(m.get('rate_hz'), '.1f')} Hz (measured {_fmt(m.get('control_rate_hz'), '.1f')} Hz), "
        f"ended: {_ended(m)}",
        f"deadline misses {m['deadline_misses']} / {m['controller_ticks']} ({_pct_text(m['deadline_miss_rate'])}); "
        f"latency (wall clock) p50 {_fmt(lat['p50'], '.0f')} µs, p99 {_fmt(lat['p99'], '.0f')} µs, max {_fmt(lat['max'], '.0f')} µs"
        + (f"; in simulated time {_sim_latency_text(m)}" if m.get("mode") == "lockstep" and m.get("sim_latency_us") else ""),
        f"lost messages {m['lost_messages']} (states {m['lost']['states_lost']}, commands {m['lost']['commands_lost']}); "
        f"refused messages {m.get('rejected_messages', 0)}{_reasons(m)}; "
        f"failsafe ticks {m['failsafe_ticks']}; dropouts {m['dropouts']['count']} (max {_seconds(m['dropouts']['max_s'])})",
    ]
    if m.get("bus"):
        lines.append(_bus_text(m["bus"]))
    if m.get("harness_overhead_us") or m.get("compute_replay"):
        lines.append(_harness_text(m))
    lines.append(task_text(m))
    return "\n".join(lines)


def task_text(m: dict) -> str:
    """The task's line of the summary (also report.md's "task" row): the task's own figures."""
    extra = m.get("task_extra") or {}
    if m.get("task_metrics_note"):
        return f"task metrics: {m['task_metrics_note']}; compute {_seconds(m['compute_s'])}"
    if "distance_to_landmark_m" in extra:  # the quadruped's navigation task
        return (f"task: reached the landmark row {'yes' if m['completed'] else 'no'}, ended at "
                f"({extra['final_position_m'][0]:.3f}, {extra['final_position_m'][1]:.3f}) m: "
                f"{sig(_times(m['final_distance_m'], 100))} cm from the composite target, landmarks "
                + ", ".join(sig(100 * d) for d in extra["distance_to_landmark_m"])
                + f" cm; g' {sig(extra['terminal_cost_composite'])}; compute {_seconds(m['compute_s'])}")
    swing = (f"final swing {_deg(m['final_swing_deg'])}, max swing {_deg(m['max_swing_deg'])}, "
             if m["final_swing_deg"] is not None or m["max_swing_deg"] is not None else "")  # a task without a load: none
    return (f"task: {'completed' if m['completed'] else 'not completed (its success set was not reached)'}, time to goal {_fmt(m['time_to_goal_s'], '.2f')} s, "
            f"final distance {sig(_times(m['final_distance_m'], 100))} cm, {swing}compute {_seconds(m['compute_s'])}")


def _pct_text(rate) -> str:
    """A rate (0..1) as a percentage to 3 significant digits (1 miss in 10^5 ticks is 0.00100%, not 0.00%)."""
    v = _times(rate, 100)
    return "n/a" if v is None else f"{sig(v)}%"


def _seconds(value) -> str:
    """Seconds with an SI prefix below 1 s (0.4 ms, not 0.000 s); ``n/a`` when missing."""
    return si(value, "s", largest=0)


def _deg(value) -> str:
    return "n/a" if _times(value, 1) is None else f"{sig(value)}°"


def _sim_latency_text(m: dict) -> str:
    s = m["sim_latency_us"]
    return f"p50 {_fmt(s['p50'], '.0f')} µs, max {_fmt(s['max'], '.0f')} µs"


def _transport_hint(m: dict) -> str:
    """The command that measures the transport alone after the run's idle gap ('' without a rate)."""
    period_ms = 1e3 / m["rate_hz"] if m.get("rate_hz") else 0
    return f"`hil bench transport --gap-ms {period_ms:g}`" if period_ms else ""


def _harness_text(m: dict) -> str:
    """The harness's own share (one way, after what is modelled or injected) and cold vs warm compute."""
    parts = []
    h = m.get("harness_overhead_us")
    if h:
        hint = _transport_hint(m)
        floor = f"; the transport alone after the same idle: {hint}" if hint else ""
        parts.append("harness overhead one way (measured minus wire, injected latency and substep wait; the link's "
                     "library and the kernel's loopback included): "
                     f"state p50 {_fmt(h['state']['p50'], '.0f')} µs, p99 {_fmt(h['state']['p99'], '.0f')} µs; "
                     f"command p50 {_fmt(h['command']['p50'], '.0f')} µs, p99 {_fmt(h['command']['p99'], '.0f')} µs"
                     + floor)
    r = m.get("compute_replay")
    if r and r.get("states"):
        parts.append(f"compute in the run p50 {_fmt(r['in_run_us']['p50'], '.0f')} µs, p99 {_fmt(r['in_run_us']['p99'], '.0f')} µs; "
                     f"the same {r['states']} decisions replayed back to back p50 {_fmt(r['replayed_us']['p50'], '.0f')} µs, "
                     f"p99 {_fmt(r['replayed_us']['p99'], '.0f')} µs")
    return "; ".join(parts)


def _reasons(m: dict) -> str:
    by = m.get("rejected_by_reason") or {}
    return f" ({', '.join(f'{r} {k}' for r, k in by.items())})" if by else ""


def _ends_bus_text(bus: dict) -> str:
    """A bus the launcher did not run: its figures come from both ends' logs (hil.logs.bus.ends_figures)."""
    files = " and ".join(bus.get("files", {}).values()) or "none"
    load = "n/a" if bus.get("load_pct") is None else f"{sig(bus['load_pct'])}%"
    judged = "" if bus.get("frames_ours") is None else (
        f" ({bus['frames_ours']} ours, {bus['frames_foreign']} foreign, {bus['frames_replayed']} replayed, "
        f"{bus['frames_corrupt']} corrupt)")
    seen = bus.get("seen_by", {})
    why = ", ".join(f"{n} {k}" for k, n in sorted(bus.get("one_end_why", {}).items()))
    return (f"CAN bus {bus['channel']} at {bus['bitrate_bps'] / 1e3:g} kbit/s, built from both ends' logs ({files}), "
            f"not from a bus capture: load {load}, {bus['frames']} frames{judged}; seen by both ends {seen.get('both', 0)}, "
            f"by the plant only {seen.get('plant', 0)}, by the controller only {seen.get('controller', 0)}"
            + (f" ({why})" if why else "")
            + "".join(f"; the {role}'s recording dropped {n} frames" for role, n in bus.get("recording_dropped", {}).items() if n)
            + "; arbitration and delivery times are the wire's, not seen from the ends")


def _bus_text(bus: dict) -> str:
    if bus.get("source") == "ends' logs":
        return _ends_bus_text(bus)
    ours, foreign = bus.get("frames_ours"), bus.get("frames_foreign")
    repeated, corrupt = bus.get("frames_replayed") or 0, bus.get("frames_corrupt") or 0
    # every frame is one of these: ours, our repeats (a start-up re-send, a replay), corrupt, foreign
    extra = (f", {repeated} repeated" if repeated else "") + (f", {corrupt} corrupt" if corrupt else "")
    who = f" ({ours} ours{extra}, {foreign} from {bus.get('foreign_nodes', 0)} foreign node(s))" if ours is not None else ""
    load = "n/a" if bus.get("load_pct") is None else f"{sig(bus['load_pct'])}%"
    return (f"CAN bus {bus['channel']} at {bus['bitrate_bps'] / 1e3:g} kbit/s: load {load}, "
            f"{bus['frames']} frames{who}; arbitration contests {bus['arbitrations_contested']}, "
            f"losses {bus['arbitration_losses']}" + (f" (ours {bus['arbitration_losses_ours']})" if bus.get("arbitration_losses_ours") is not None else "")
            + f"; delivery late by mean {_us(bus['delivery_late_mean_us'])}, max {_us(bus['delivery_late_max_us'])}")


def _us(value_us) -> str:
    """µs as seconds with an SI prefix (0.4 µs, not 0 µs; 12.3 ms rather than 12345 µs)."""
    return si(None if _times(value_us, 1) is None else value_us * 1e-6, "s", largest=0)


def _times(value, k: float):
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else value * k


def _fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return format(value, spec)


def _ms(value_ms) -> str:
    return si(None if _times(value_ms, 1) is None else value_ms * 1e-3, "s", largest=0)


def _task_extra_rows(extra: dict) -> list[tuple[str, str]]:
    """report.md's rows of a task's further figures: the quadruped's landmarks (position,
    distance and terminal cost g_i of each, eq. 14) and its composite target."""
    rows = []
    if "distance_to_landmark_m" in extra:
        n = len(extra["distance_to_landmark_m"])
        costs = extra.get("terminal_cost_landmark") or [None] * n
        places = extra.get("landmarks_m") or [None] * n
        for i, (d, g, at) in enumerate(zip(extra["distance_to_landmark_m"], costs, places)):
            where = f"at ({at[0]:g}, {at[1]:g}) m, " if at else ""
            rows.append((f"landmark {i + 1}", f"{where}{sig(100 * d)} cm away at the end; terminal cost g_{i + 1} {sig(g)}"))
    if extra.get("composite_target_m") is not None:
        x, y = extra["composite_target_m"]
        rows.append(("composite target", f"({x:g}, {y:g}) m; terminal cost g' {sig(extra.get('terminal_cost_composite'))}"))
    return rows


def markdown(m: dict) -> str:
    """report.md for metrics ``m`` (as returned by :func:`build`)."""
    lat, lost = m["latency_us"], m["lost"]
    rows = [
        ("ticks", f"{m['ticks']} plant, {m['controller_ticks']} controller"),
        ("control rate", f"{_fmt(m.get('rate_hz'), '.1f')} Hz configured, {_fmt(m.get('control_rate_hz'), '.1f')} Hz measured"
                         f" (real-time factor {_fmt(m.get('real_time_factor'), '.2f')})"),
        ("deadline misses", f"{m['deadline_misses']} ({_pct_text(m['deadline_miss_rate'])})"),
        ("latency, state sent -> command applied", f"p50 {_fmt(lat['p50'], '.0f')} µs, p99 {_fmt(lat['p99'], '.0f')} µs, "
                                                   f"max {_fmt(lat['max'], '.0f')} µs ({lat['count']} states)"),
        *((("latency in simulated time (lockstep)", _sim_latency_text(m)),) if m.get("mode") == "lockstep" and m.get("sim_latency_us") else ()),
        ("lost messages", f"{m['lost_messages']}: {lost['states_lost']} states, {lost['commands_lost']} commands "
                          f"({lost['states_unanswered_at_end']} states unanswered and {lost['commands_after_plant_end']} "
                          "commands sent after the other side stopped, not counted)"),
        ("refused messages", f"{m.get('rejected_messages', 0)}{_reasons(m)}" + "".join(
            f"; {label}: " + (", ".join(f"{r} {k}" for r, k in d["rejected"].items()) or "none")
            for label, d in (("states", (m.get("messages") or {}).get("state")), ("commands", (m.get("messages") or {}).get("command"))) if d)),
        ("failsafe ticks", str(m["failsafe_ticks"])),
        ("dropouts", f"{m['dropouts']['count']}, total {_seconds(m['dropouts']['total_s'])}, max {_seconds(m['dropouts']['max_s'])}"),
        ("controller actions", ", ".join(f"{k} {v}" for k, v in m["actions"].items()) or "none"),
        ("compute time (total)", _seconds(m["compute_s"])),
    ]
    if m.get("bus"):
        rows.append(("CAN bus", _bus_text(m["bus"]).removeprefix("CAN bus ")))
    h = m.get("harness_overhead_us")
    if h:
        sub = h["subtracted_p50"]
        for label, key in (("state (plant -> controller)", "state"), ("command (controller -> plant)", "command")):
            d = h[key]
            rows.append((f"harness overhead, {label}", f"p50 {_fmt(d['p50'], '.0f')} µs, p99 {_fmt(d['p99'], '.0f')} µs, "
                                                      f"max {_fmt(d['max'], '.0f')} µs ({d['count']} messages)"))
        if _transport_hint(m):
            rows.append(("the transport alone after the same idle", _transport_hint(m)))
        rows.append(("taken out as modelled or injected (p50)",
                     f"wire: state {_fmt(sub['wire_state'], '.0f')} µs, command {_fmt(sub['wire_command'], '.0f')} µs; "
                     f"injected latency: state {_fmt(sub['injected_state'], '.0f')} µs, command {_fmt(sub['injected_command'], '.0f')} µs; "
                     f"substep wait {_fmt(sub['quantisation'], '.0f')} µs"))
    rep = m.get("compute_replay")
    if rep and rep.get("states"):
        rows.append(("compute, in the run / replayed warm", f"p50 {_fmt(rep['in_run_us']['p50'], '.0f')} / {_fmt(rep['replayed_us']['p50'], '.0f')} µs, "
                     f"p99 {_fmt(rep['in_run_us']['p99'], '.0f')} / {_fmt(rep['replayed_us']['p99'], '.0f')} µs "
                     f"(the last {rep['states']} decisions, replayed back to back after the run)"))
    r = m.get("realism")
    if r:
        rows.append(("robot models", ", ".join(f"{k} `{v}`" for k, v in r.items()
                                               if k in ("sensor", "actuator", "target_cpu", "clock", "controller_at") and v)))
        if r.get("clock_session"):
            c = r["clock_session"]
            rows.append(("controller host's clock, from the session", f"offset {c['offset_s'] * 1e3:.3f} ms ± "
                         f"{c['uncertainty_s'] * 1e6:.0f} µs, drift {c['drift_ppm']:.1f} ppm ({c['exchanges']} exchanges over "
                         f"{c['span_s']:.1f} s; the logs are put on the plant's clock by the fit below)"))
        if r.get("clock_fit"):
            f = r["clock_fit"]
            rows.append(("controller clock, as fitted from the logs", f"offset {si(f['offset_s'], 's', largest=0)}, drift {sig(f['drift_ppm'])} ppm "
                         f"({f['round_trips_used']} of {f['round_trips']} round trips; residual {si(f['residual_s'], 's', largest=0)})"))
        if r.get("sensor_rms_error"):
            rows.append(("sensor − true state (RMS)", ", ".join(f"{k} {v:.3g}" for k, v in r["sensor_rms_error"].items())
                         + f"; sample age p50 {_ms(r['sensor_age_ms']['p50'])}, max {_ms(r['sensor_age_ms']['max'])}"))
        if r.get("actuator_rms_lag"):
            rows.append(("commanded − realised input (RMS)", ", ".join(f"{k} {v:.3g}" for k, v in r["actuator_rms_lag"].items())))
    rows.append(("task", task_text(m).removeprefix("task: ")))
    for key, label, text in (("completed", "task completed", str), ("time_to_goal_s", "time to goal", lambda v: f"{_fmt(v, '.2f')} s"),
                             ("final_distance_m", "final distance", lambda v: f"{sig(100 * v)} cm"),
                             ("final_swing_deg", "final swing", _deg), ("max_swing_deg", "max swing", _deg)):
        if m.get(key) is not None:
            rows.append((label, text(m[key])))
    rows += _task_extra_rows(m.get("task_extra") or {})
    title = f"# Run report: {m.get('task')} / {m.get('policy')} / {m.get('mode')} over {m.get('link')}"
    head = [title, "", f"Run folder `{m['run_dir']}`, ended: {_ended(m)}"]
    if m.get("controller_died"):
        head.append("The controller died during the run.")
    if m.get("recovered_logs"):
        head.append(f"Recovered after a crash: {', '.join(m['recovered_logs'])} log(s).")
    table = ["", "| | |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows]
    pics = ["", *(f"![{p[:-4]}]({p})" for p in m.get("plots", []))]
    return "\n".join(head + table + pics) + "\n"


# -- plots -----------------------------------------------------------------------------


COMMON_PLOTS = ("trajectory.png", "latency.png", "compute.png")
"""Every run's plots; a task's own (its declaration's ``plots``) go between the first and the others."""
TASK_PLOT_NAMES = ("swing", "path", "rendezvous", "landmarks", "hips")
"""The report's plots a task can name in its ``plots``: the load's swing (cargo, rendezvous),
a planar path to the goal (ground), two robots closing in (rendezvous), the quadruped's
position toward its landmarks and its hip angles."""


def plot_names(task: str | None) -> tuple[str, ...]:
    """The plots a run of ``task`` gets (a plot whose data the run lacks is left out when drawn):
    the common ones with the task's own between them; only the common ones for a task that
    names none or cannot be loaded."""
    decl = _declaration(task)
    if decl is None:
        return COMMON_PLOTS
    own = tuple(p if ":" in p else f"{p}.png" for p in decl.plots)
    return COMMON_PLOTS[:1] + own + COMMON_PLOTS[1:]


def _declaration(task):
    if not isinstance(task, str):
        return None
    from plant.registry import get_task
    from plant.tasks import TaskError

    try:
        return get_task(task)
    except TaskError as exc:
        log.warning("report: %s; only the common plots", exc)
        return None


def _task_plot(spec: str):
    """A task's own plot ``"module:function"``: its file name and its drawing function."""
    from plant.registry import import_named

    return f"{spec.rpartition(':')[2]}.png", import_named(spec, f"plot {spec!r}")


def figures(run, m: dict):
    """Yield ``(file name, matplotlib figure)`` for each plot of the run's task that its logs can
    draw (:func:`plot_names`); the caller closes each figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for name in plot_names(run.config.get("task")):
        if ":" in name:  # the task's own plot
            try:
                name, draw = _task_plot(name)
                fig = draw(run, m, plt)
            except Exception as exc:  # the report still draws everything else
                log.warning("report: the task's plot %s failed: %s: %s", name, type(exc).__name__, exc)
                continue
        else:
            fig = _DRAW[name](run, m, plt)
        if fig is not None:
            yield name, fig


def write_plots(run, m: dict) -> list[str]:
    """Write the PNG plots into the run folder; return their file names."""
    import matplotlib.pyplot as plt

    written = []
    for name, fig in figures(run, m):
        try:
            fig.savefig(run.run_dir / name, dpi=100)
        finally:
            plt.close(fig)
        written.append(name)
    for name in set(_DRAW) - set(written):  # a plot an earlier report of this folder drew, and this one did not
        (run.run_dir / name).unlink(missing_ok=True)
    return written


def _plot_trajectory(run, m, plt):
    plant = run.plant
    t = plant["t_sim_s"].to_numpy()
    groups: dict[str, list[str]] = {}
    for name, unit in zip(run.obs_names, run.obs_units):
        groups.setdefault(unit, []).append(name)
    n_axes = len(groups) + 1
    fig, axes = plt.subplots(n_axes, 1, sharex=True, figsize=(8, 1.9 * n_axes + 0.6), squeeze=False)
    axes = axes[:, 0]
    for ax, (unit, names) in zip(axes, groups.items()):
        for name in names:
            ax.plot(t, plant[f"x_{name}"].to_numpy(), label=name, lw=1)
        ax.set_ylabel(unit or "(no unit)")
        ax.legend(loc="upper right", fontsize=7, ncol=min(len(names), 5))
        ax.grid(alpha=0.3)
    ax = axes[-1]
    for name, unit in zip(run.cmd_names, run.cmd_units):
        ax.step(t, plant[f"u_{name}"].to_numpy(), where="post", label=f"{name} [{unit}]", lw=1)
    _shade(ax, t, plant["failsafe"].to_numpy(), run.period_s, "failsafe")
    ax.set_ylabel("input held")
    ax.set_xlabel("simulated time (s)")
    ax.legend(loc="upper right", fontsize=7, ncol=min(len(run.cmd_names) + 1, 5))
    ax.grid(alpha=0.3)
    fig.suptitle(f"{m.get('task')} / {m.get('policy')}: observations and inputs")
    fig.tight_layout()
    return fig


def _shade(ax, t, flags, period_s, label) -> None:
    import numpy as np

    if not flags.any():
        return
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    dt = period_s or 0.0
    for i, (a, b) in enumerate(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1)):
        ax.axvspan(t[a], t[b] + dt, color="tab:red", alpha=0.15, label=label if i == 0 else None)


def swing_names(run) -> list[str]:
    """Observations that are load angles: named theta/phi, in rad or deg."""
    return [n for n, u in zip(run.obs_names, run.obs_units)
            if any(k in n.lower() for k in ("theta", "phi")) and u.strip().lower() in ("rad", "deg", "°")]


def _plot_swing(run, m, plt):
    import numpy as np

    names = swing_names(run)
    if not names:
        return None
    units = dict(zip(run.obs_names, run.obs_units))
    t = run.plant["t_sim_s"].to_numpy()
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for name in names:
        v = run.plant[f"x_{name}"].to_numpy()
        ax.plot(t, np.degrees(v) if units[name].strip().lower() == "rad" else v, label=name, lw=1)
    if m.get("max_swing_deg") is not None:
        ax.set_title(f"load swing (max {_deg(m['max_swing_deg'])}, final {_deg(m.get('final_swing_deg'))})")
    else:
        ax.set_title("load swing")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("load angle (°)")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _columns(run, names) -> list[str]:
    """Those of the observation ``names`` the run logged (``x_<name>`` columns)."""
    return [n for n in names if f"x_{n}" in run.plant]


def _plot_path(run, m, plt):
    """ground: the robot's path in the plane to the goal at the origin."""
    if len(_columns(run, ("px", "py"))) < 2:
        return None
    x, y = run.plant["x_px"].to_numpy(), run.plant["x_py"].to_numpy()
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(x, y, lw=1.2, label="path")
    ax.plot(x[:1], y[:1], "o", color="tab:green", label="start")
    ax.plot(x[-1:], y[-1:], "s", color="tab:red", label="end")
    ax.plot([0], [0], "*", ms=14, color="k", label="goal")
    return _plan_view(fig, ax, f"ground robot's path to the goal (final distance {sig(_times(m.get('final_distance_m'), 100))} cm)")


def _plan_view(fig, ax, title: str):
    """A path seen from above: equal axes in metres, ``title``, the legend and a grid."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _plot_rendezvous(run, m, plt):
    """rendezvous: the quadrotor's and the ground robot's paths seen from above, and the load's
    distance to the hand-over point on the ground robot against time."""
    import numpy as np

    if len(_columns(run, ("px", "py", "gx", "gy"))) < 4:
        return None
    plant = run.plant
    fig, (top, dist) = plt.subplots(1, 2, figsize=(11, 4.5))
    for prefix, label in (("p", "quadrotor"), ("g", "ground robot")):
        x, y = plant[f"x_{prefix}x"].to_numpy(), plant[f"x_{prefix}y"].to_numpy()
        (line,) = top.plot(x, y, lw=1.2, label=label)
        top.plot(x[:1], y[:1], "o", color=line.get_color())
        top.plot(x[-1:], y[-1:], "s", color=line.get_color())
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title("paths from above (o start, ■ end)")
    top.legend(loc="best", fontsize=8)
    top.grid(alpha=0.3)
    t = plant["t_sim_s"].to_numpy()
    try:
        from plant.registry import get_task

        d = get_task("rendezvous").distance_m(run.X)
    except (ImportError, ValueError):
        d = np.full(t.size, np.nan)
    dist.plot(t, d, lw=1.2)
    if np.all(np.isfinite(d)) and d.min() > 0 and d.max() / d.min() > 50:
        dist.set_yscale("log")
    dist.set_xlabel("simulated time (s)")
    dist.set_ylabel("load to hand-over point (m)")
    dist.set_title(f"closing in (final {sig(_times(m.get('final_distance_m'), 100))} cm)")
    dist.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _plot_landmarks(run, m, plt):
    """quadruped: its position seen from above, walking toward the landmarks (eq. 14), with
    the composite target and the landmark row that ends an episode."""
    if len(_columns(run, ("p_x_m", "p_y_m"))) < 2:
        return None
    extra = m.get("task_extra") or {}
    x, y = run.plant["x_p_x_m"].to_numpy(), run.plant["x_p_y_m"].to_numpy()
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.plot(x, y, lw=1.2, label="body position")
    ax.plot(x[:1], y[:1], "o", color="tab:green", label="start")
    ax.plot(x[-1:], y[-1:], "s", color="tab:red", label="end")
    marks = extra.get("landmarks_m") or []
    for i, (lx, ly) in enumerate(marks):
        ax.plot([lx], [ly], "^", ms=10, color="tab:purple", label="landmarks" if i == 0 else None)
        ax.annotate(f"{i + 1}", (lx, ly), textcoords="offset points", xytext=(6, 4))
    if marks:
        ax.axvline(min(lx for lx, _ in marks), color="tab:purple", ls=":", lw=1, label="landmark row")
    if extra.get("composite_target_m"):
        tx, ty = extra["composite_target_m"]
        ax.plot([tx], [ty], "*", ms=14, color="k", label="composite target")
    return _plan_view(fig, ax, f"position toward the landmarks (end {sig(_times(m.get('final_distance_m'), 100))} cm from the target)")


def _plot_hips(run, m, plt):
    """quadruped: the four hip angles (CPG plus the policy's offset u) and the offsets u."""
    import numpy as np

    hips = [n for n in run.obs_names if n.startswith("theta_hip_")]
    cmds = [n for n in run.cmd_names if n.startswith("u_hip_")]
    if not hips:
        return None
    t = run.plant["t_sim_s"].to_numpy()
    fig, (ax, au) = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    for n in hips:
        ax.plot(t, np.degrees(run.plant[f"x_{n}"].to_numpy()), lw=0.8, label=n.removeprefix("theta_hip_").removesuffix("_rad"))
    ax.set_ylabel("hip angle (°)")
    ax.set_title("hip angles")
    ax.legend(loc="upper right", fontsize=7, ncol=len(hips))
    ax.grid(alpha=0.3)
    for n in cmds:
        au.step(t, np.degrees(run.plant[f"u_{n}"].to_numpy()), where="post", lw=0.8,
                label=n.removeprefix("u_hip_").removesuffix("_rad"))
    au.set_ylabel("hip offset u (°)")
    au.set_xlabel("simulated time (s)")
    if cmds:
        au.legend(loc="upper right", fontsize=7, ncol=len(cmds))
    au.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _plot_latency(run, m, plt):
    lat = run.joined["latency_ns"].dropna().to_numpy(dtype=float) / 1e3
    fig, ax = plt.subplots(figsize=(7, 3.5))
    if lat.size:
        import numpy as np

        n_bins = min(100, max(10, lat.size // 10))
        if lat.min() > 0 and lat.max() / lat.min() > 20:  # stalls far out: log bins keep the bulk readable
            ax.hist(lat, bins=np.geomspace(lat.min(), lat.max(), n_bins + 1), color="tab:blue", alpha=0.8)
            ax.set_xscale("log")
        else:
            ax.hist(lat, bins=n_bins, color="tab:blue", alpha=0.8)
        for key, style in (("p50", "--"), ("p99", ":")):
            ax.axvline(m["latency_us"][key], color="k", ls=style, label=f"{key} {_fmt(m['latency_us'][key], '.0f')} µs")
        ax.legend()
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no command was applied", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("state sent -> command applied (µs)")
    ax.set_ylabel("states")
    ax.set_title(f"latency over {lat.size} states")
    fig.tight_layout()
    return fig


def _plot_compute(run, m, plt):
    ctrl = run.controller
    fig, ax = plt.subplots(figsize=(8, 3.5))
    if ctrl.empty:
        ax.text(0.5, 0.5, "the controller logged no ticks", ha="center", va="center", transform=ax.transAxes)
    else:
        k = ctrl["tick"].to_numpy()
        compute = ctrl["compute_ns"].to_numpy() / 1e3
        budget = (ctrl["deadline_ns"] - ctrl["t_compute_start_ns"]).to_numpy() / 1e3
        missed = ~ctrl["deadline_met"].to_numpy()
        ax.plot(k, compute, lw=0.8, label="compute")
        ax.plot(k, budget, lw=0.8, color="tab:orange", label="deadline (from compute start)")
        if missed.any():
            ax.scatter(k[missed], compute[missed], s=10, color="tab:red", zorder=3, label=f"missed ({int(missed.sum())})")
        if compute.min() > 0 and max(compute.max(), budget.max()) / compute.min() > 50:
            ax.set_yscale("log")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("controller tick")
    ax.set_ylabel("µs")
    ax.set_title("compute time per tick against the deadline")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


_DRAW = {"trajectory.png": _plot_trajectory, "swing.png": _plot_swing, "path.png": _plot_path,
         "rendezvous.png": _plot_rendezvous, "landmarks.png": _plot_landmarks, "hips.png": _plot_hips,
         "latency.png": _plot_latency, "compute.png": _plot_compute}
"""Each plot file and the function that draws it (None when the run lacks its data)."""


# -- output ----------------------------------------------------------------------------


def _jsonable(value: Any) -> Any:
    """Plain JSON types: numpy scalars -> Python, NaN/inf/<NA> -> None."""
    import numpy as np
    import pandas as pd

    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in value]
    if value is None or value is pd.NA:
        return None
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (str, Path)):
        return str(value)
    return str(value)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
