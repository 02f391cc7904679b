"""The controller process's loop: receive state, decide within the deadline, send, log.

Event-driven, as a controller triggered by its sensor: every new ``State`` starts a
tick whose deadline is ``deadline_s`` after the state was received. If several
states are waiting, the newest is used and the others are counted as skipped.

Overrun policy (``ControllerLoopConfig.overrun``), applied when the compute of a tick
ends after its deadline:

- ``"late"``: send the command anyway, late (action ``"late"``).
- ``"skip"``: withhold it; the plant holds the previous command (action ``"skip"``).
- ``"fallback"``: send the late command, then run the cheap fallback controller for
  the next ``fallback_ticks`` ticks before retrying the main one (action
  ``"fallback"`` on those ticks).

A controller that raises, or returns a command of the wrong shape or with NaN/inf,
is logged per tick with action ``"error"`` and the command withheld. An
out-of-range command is clamped to the bounds (``out_of_range="clamp"``) or withheld
(``"withhold"``); either way the tick's ``error`` column says so.

In lockstep the plant waits for an answer to every state, so a withheld command is
sent as an explicit empty command (``u = ()``); in realtime nothing is sent.

**Cold and warm compute.** In realtime a decision starts after the process has been
idle for most of a period, with cold caches and a CPU that may have clocked down, so
its compute time is not what the same decision costs in a tight loop. After the run
(not in lockstep, where it would only lengthen each run) the loop therefore replays
``act`` (and the command check, as timed in the run) on the last ``replay_states``
states the main controller acted on, back to back, within ``replay_budget_s`` of wall
time, and reports both in its summary (``compute_replay``): the replayed p50/p99 against
the in-run p50/p99 of the same ticks. The decisions replayed are not sent anywhere.
"""

from __future__ import annotations

import collections
import logging
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.api import Controller, check_command
from transport import Command, State
from transport.tick_log import TickLog

log = logging.getLogger(__name__)

OVERRUN_POLICIES = ("late", "skip", "fallback")


@dataclass(frozen=True)
class Verdict:
    """What one tick does with the controller's output.

    u:              the command to send, or None to withhold it.
    action:         the log's ``action``: policy, fallback, late, skip or error.
    error:          what was wrong with the output ("" if nothing).
    fallback_left:  fallback ticks left for the ticks after this one.
    """

    u: np.ndarray | None
    action: str
    error: str
    fallback_left: int


def judge(u: np.ndarray | None, error: str, out_of_range: bool, met: bool, used_fallback: bool, fallback_left: int,
          cfg: "ControllerLoopConfig", lo: np.ndarray, hi: np.ndarray) -> Verdict:
    """The per-tick decision, a pure function of the checked output and the deadline.

    ``u, error, out_of_range`` are :func:`controller.api.check_command`'s answer (``u`` None:
    the output was unusable); ``met``: compute ended by the deadline; ``used_fallback``:
    this tick ran the fallback controller; ``fallback_left``: fallback ticks left before it.
    """
    action = "fallback" if used_fallback else "policy"
    if used_fallback:
        fallback_left -= 1
    if u is None:
        action = "error"
    elif out_of_range:
        if cfg.out_of_range == "clamp":
            error = f"out of range {u.tolist()}, clamped"
            u = np.clip(u, lo, hi)
        else:
            error = f"out of range {u.tolist()}, withheld"
            u, action = None, "error"
    if not met and action != "error":
        if cfg.overrun == "skip":
            u, action = None, "skip"
        else:
            action = "late"
            if cfg.overrun == "fallback" and not used_fallback:
                fallback_left = cfg.fallback_ticks
    return Verdict(u, action, error, fallback_left)


@dataclass(frozen=True)
class ControllerLoopConfig:
    rate_hz: float
    deadline_s: float
    mode: str = "realtime"  # or "lockstep"
    overrun: str = "late"
    fallback_ticks: int = 10
    out_of_range: str = "clamp"  # or "withhold"
    idle_timeout_s: float = 30.0  # exit after this long with no state at all
    max_ticks: int | None = None
    clock: object = None  # transport.clocks.ClockModel: this process's own clock; None: the shared monotonic one
    replay_states: int = 1000  # realtime: replay act on up to this many of the last states after the run (0: off)
    replay_budget_s: float = 1.0  # ... within this much wall time

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz={self.rate_hz!r}: expected > 0")
        if not self.deadline_s > 0:
            raise ValueError(f"deadline_s={self.deadline_s!r}: expected > 0")
        if self.mode not in ("realtime", "lockstep"):
            raise ValueError(f"mode={self.mode!r}: expected 'realtime' or 'lockstep'")
        if self.overrun not in OVERRUN_POLICIES:
            raise ValueError(f"overrun={self.overrun!r}: expected one of {OVERRUN_POLICIES}")
        if self.out_of_range not in ("clamp", "withhold"):
            raise ValueError(f"out_of_range={self.out_of_range!r}: expected 'clamp' or 'withhold'")
        if isinstance(self.replay_states, bool) or not isinstance(self.replay_states, int) or self.replay_states < 0:
            raise ValueError(f"replay_states={self.replay_states!r}: expected an integer >= 0")
        if not self.replay_budget_s >= 0:
            raise ValueError(f"replay_budget_s={self.replay_budget_s!r}: expected >= 0")


def log_columns(cmd_names: list[str]) -> dict[str, str]:
    cols = {
        "tick": "int64",
        "state_seq": "int64",
        "t_state_sent_ns": "int64",
        "t_state_rx_ns": "int64",
        "t_compute_start_ns": "int64",
        "t_compute_end_ns": "int64",
        "compute_ns": "int64",
        "deadline_ns": "int64",
        "deadline_met": "bool",
        "t_cmd_sent_ns": "int64",
        "cmd_seq": "int64",
        "action": "string",
        "states_skipped": "int64",
        "state_age_ns": "int64",
        "error": "string",
    }
    cols.update({f"u_{n}": "float64" for n in cmd_names})
    return cols


def run_controller(
    controller: Controller,
    fallback: Controller,
    link,
    cfg: ControllerLoopConfig,
    info: dict,
    log_path: Path,
    header: dict,
    stop: threading.Event | None = None,
    telemetry=None,
) -> dict:
    """Run until ``stop`` is set (SIGTERM/SIGINT set it too), the link goes idle or
    ``max_ticks`` ticks are done. Returns a summary dict (also stored in the log header)."""
    return ControllerLoop(controller, fallback, link, cfg, info, log_path, header, stop, telemetry).run()


class ControllerLoop:
    """The controller process's loop: read the newest state, decide within the deadline,
    send the command (or withhold it, as the overrun policy says), log the tick."""

    def __init__(self, controller: Controller, fallback: Controller, link, cfg: ControllerLoopConfig, info: dict,
                 log_path: Path, header: dict, stop: threading.Event | None = None, telemetry=None) -> None:
        from controller.target_cpu import TargetCPU

        self.controller, self.fallback, self.link, self.cfg, self.telemetry = controller, fallback, link, cfg, telemetry
        self.stop = stop or threading.Event()
        self.cmd_names = list(info["cmd_names"])
        self.lo = np.asarray(info["cmd_lo"], dtype=float)
        self.hi = np.asarray(info["cmd_hi"], dtype=float)
        self.deadline_ns = int(cfg.deadline_s * 1e9)
        # Every stamp this process takes (its log, its commands' t_mono_ns) is on its own clock;
        # with a clock model that is not the plant's (hil.logs aligns them afterwards).
        clock = cfg.clock
        self.now = (lambda: clock.now_ns(time.monotonic_ns())) if clock is not None else time.monotonic_ns
        # lockstep on a slower target: compute and the deadline check use the target's time
        # (realtime waits it out for real inside TargetCPU.act)
        self.lockstep_target = isinstance(controller, TargetCPU) and cfg.mode == "lockstep"
        self.counts = {"ticks": 0, "deadline_misses": 0, "errors": 0, "withheld": 0, "states_skipped": 0,
                       "old_states_ignored": 0}
        self.last_seq = -1
        self.cmd_seq = 0
        self.fallback_left = 0
        n_replay = cfg.replay_states if cfg.mode == "realtime" else 0
        self.recent: collections.deque = collections.deque(maxlen=n_replay)  # (x, t_s, compute_ns) of the main controller
        self.info, self.log_path, self.header = info, Path(log_path), header

    def run(self) -> dict:
        old_handlers = _install_stop_signals(self.stop)
        self.controller.reset(self.info)
        self.fallback.reset(self.info)
        tick_log = TickLog(self.log_path, log_columns(self.cmd_names), self.header)
        finished = threading.Event()
        if hasattr(self.link, "interrupt"):
            threading.Thread(target=self._interrupt_on_stop, args=(finished,), name="controller-stop", daemon=True).start()
        stopped_by, replay = "stop", None
        try:
            stopped_by = self._loop(tick_log)
            if self.recent:
                replay = replay_compute(self.controller, list(self.recent), len(self.cmd_names), self.lo, self.hi,
                                        self.cfg.replay_budget_s)
        finally:
            finished.set()
            summary = dict(self.counts, stopped_by=stopped_by, link_stats=_stats(self.link), compute_replay=replay)
            tick_log.close({"summary": summary, "link_stats": summary["link_stats"]})
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
        return summary

    def _interrupt_on_stop(self, finished: threading.Event) -> None:
        """A stop ends the wait for a state now, not at its 50 ms timeout."""
        while not self.stop.wait(0.25):
            if finished.is_set():
                return
        if not finished.is_set():
            self.link.interrupt()

    def _loop(self, tick_log: TickLog) -> str:
        """Ticks until the loop ends; how it ended."""
        cfg, counts = self.cfg, self.counts
        last_state_ns = self.now()
        while not self.stop.is_set():
            if cfg.max_ticks is not None and counts["ticks"] >= cfg.max_ticks:
                return "max_ticks"
            msg = self.link.recv(timeout_s=0.05)
            if msg is None:
                if self.now() - last_state_ns > cfg.idle_timeout_s * 1e9:
                    return "idle"
                continue
            t_rx = self.now()
            if not isinstance(msg, State):
                continue
            msg, t_rx, skipped = self._newest(msg, t_rx)
            if msg.seq <= self.last_seq:
                counts["old_states_ignored"] += 1
                continue
            self.last_seq = msg.seq
            last_state_ns = t_rx
            row = self._tick(msg, t_rx, skipped)
            tick_log.append(row)
            if self.telemetry is not None:  # hil run --live: a non-blocking send, thinned to 50 Hz
                self.telemetry(row)
            counts["ticks"] += 1
        return "stop"

    def _newest(self, msg: State, t_rx: int) -> tuple[State, int, int]:
        """The newest state waiting (newest state wins), its arrival, and how many not yet acted on it passed over."""
        skipped = 0
        while True:
            newer = self.link.recv(timeout_s=0)
            if newer is None:
                return msg, t_rx, skipped
            if not isinstance(newer, State):
                continue
            if newer.seq > msg.seq:
                if msg.seq > self.last_seq:  # a state not yet acted on, passed over for a newer one
                    skipped += 1
                else:
                    self.counts["old_states_ignored"] += 1
                msg, t_rx = newer, self.now()
            else:
                self.counts["old_states_ignored"] += 1

    def _tick(self, msg: State, t_rx: int, skipped: int) -> dict:
        """Decide on ``msg`` within the deadline, send (or withhold) the command; the tick's log row."""
        cfg, counts, now = self.cfg, self.counts, self.now
        use_fallback = self.fallback_left > 0
        active = self.fallback if use_fallback else self.controller
        t0 = now()
        try:
            raw = active.act(np.array(msg.x), msg.t_sim_ns / 1e9)
            u, error, out_of_range = check_command(raw, len(self.cmd_names), self.lo, self.hi)
        except Exception as exc:  # a user's controller must not crash the run
            u, error, out_of_range = None, f"{type(exc).__name__}: {exc}", False
        t1 = now()
        compute_ns = t1 - t0
        if self.recent.maxlen and active is self.controller:
            self.recent.append((msg.x, msg.t_sim_ns / 1e9, compute_ns))
        if self.lockstep_target and active is self.controller and self.controller.last is not None:
            compute_ns = self.controller.last.target_ns  # as long as the target's CPU would have taken
        met = t0 + compute_ns <= t_rx + self.deadline_ns
        verdict = judge(u, error, out_of_range, met, use_fallback, self.fallback_left, cfg, self.lo, self.hi)
        u, action, error, self.fallback_left = verdict.u, verdict.action, verdict.error, verdict.fallback_left
        counts["errors"] += action == "error"
        counts["deadline_misses"] += not met

        t_sent = sent_seq = -1
        if u is not None or cfg.mode == "lockstep":  # lockstep: the plant waits for an answer to every state
            if u is None:
                counts["withheld"] += 1
            t_sent = now()
            self.link.send(Command(seq=self.cmd_seq, t_mono_ns=t_sent, state_seq=msg.seq,
                                   u=tuple(u.tolist()) if u is not None else ()))
            sent_seq, self.cmd_seq = self.cmd_seq, self.cmd_seq + 1
        else:
            counts["withheld"] += 1
        counts["states_skipped"] += skipped
        row = {
            "tick": counts["ticks"],
            "state_seq": msg.seq,
            "t_state_sent_ns": msg.t_mono_ns,
            "t_state_rx_ns": t_rx,
            "t_compute_start_ns": t0,
            "t_compute_end_ns": t1,
            "compute_ns": compute_ns,
            "deadline_ns": t_rx + self.deadline_ns,
            "deadline_met": met,
            "t_cmd_sent_ns": t_sent,
            "cmd_seq": sent_seq,
            "action": action,
            "states_skipped": skipped,
            "state_age_ns": t0 - msg.t_mono_ns,
            "error": error,
        }
        for i, name in enumerate(self.cmd_names):
            row[f"u_{name}"] = float(u[i]) if u is not None else float("nan")
        return row


def replay_compute(controller: Controller, states: list[tuple[tuple, float, int]], n_cmd: int, lo: np.ndarray,
                   hi: np.ndarray, budget_s: float) -> dict:
    """Re-run ``act`` and the command check on ``states`` ((x, t_s, in-run compute_ns), oldest
    first) back to back, for at most ``budget_s`` of wall time; the replayed compute times
    against the in-run ones of the same states (µs: ``p50``, ``p99``, ``max``).

    The replay uses the main controller as flown, except that a target-CPU model
    (:class:`controller.target_cpu.TargetCPU`) is replayed without its slow-down: what is
    asked is what the decisions cost on this host, warm. A controller that raises during
    the replay ends it (``error``); decisions are not checked against the run's."""
    from controller.target_cpu import TargetCPU

    host = controller.controller if isinstance(controller, TargetCPU) else controller
    replayed: list[int] = []
    error = ""
    clock = time.perf_counter_ns
    t_end = clock() + int(budget_s * 1e9)
    for x, t_s, _ in states:
        if clock() >= t_end:
            break
        t0 = clock()
        try:
            check_command(host.act(np.array(x), t_s), n_cmd, lo, hi)  # timed as in the run
        except Exception as exc:  # the run is over; say why the replay stopped
            error = f"{type(exc).__name__}: {exc}"
            break
        replayed.append(clock() - t0)
    in_run = [c for _, _, c in states[:len(replayed)]]

    def pct(values: list[int]) -> dict:
        if not values:
            return {"p50": None, "p99": None, "max": None}
        a = np.asarray(values, dtype=float) / 1e3
        return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

    return {"states": len(replayed), "of": len(states), "budget_s": budget_s, "error": error,
            "target_cpu_removed": host is not controller, "replayed_us": pct(replayed), "in_run_us": pct(in_run)}


def _stats(link) -> dict:
    try:
        return link.stats()
    except Exception as exc:  # stats are diagnostics; never lose the log over them
        return {"error": str(exc)}


def _install_stop_signals(stop: threading.Event) -> dict:
    """SIGTERM / SIGINT set ``stop``; returns the handlers they replaced (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
