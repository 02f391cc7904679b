"""The plant process's loop: step the world, publish the state, hold the command.

Time is owned here, never by a policy.

**Start.** The plant sends State 0 and re-sends it until the first command arrives (the
controller may still be starting, or its subscription not yet known to the plant's side,
and a state sent before then reaches no one): 2 ms after the first send, then at doubling
gaps up to ``handshake_resend_s``, so a controller that is up within milliseconds (a
persistent pair, :mod:`hil.lifecycle.pair`) is not kept waiting for a fixed interval. The re-sends
are counted in the log header (``handshake_resends``) since the link sees them as
duplicates.

**realtime.** Tick k starts at wall time T_k = T_0 + k·P. At T_k the plant integrates
the period [T_(k-1), T_k) with the commands that arrived during it, each taking effect
at the first physics substep after its arrival; then it observes and sends State k,
and waits for commands until T_(k+1) (sleep, then spin on the clock). Simulated time
therefore tracks the wall clock with the physics computed one period behind, and a
command's ``t_applied_ns`` is the wall time of the substep where it took effect.

**lockstep.** After sending State k the plant waits (wall clock) for the command that
answers it, then integrates period k. Link faults (both directions) are then applied
by the plant's channel in *simulated* time, seeded (:mod:`transport.channel`): a
command takes effect when the channel says it reaches the input, or never. A given
seed gives the same run every time. The loop itself never sees a fault: in realtime
the links apply them on their sending sides.

**What is applied.** A command reaches the input only if the link accepted it (its
checks bind it to this run: :mod:`transport.zenoh_codec`, :mod:`transport.can_codec`)
and it answers a state this plant has sent; anything else is refused, logged in
``plant_rx`` with status ``refused`` and a reason, and counted in the summary
(``refused``), so a foreign or stray command can neither steer the plant nor make the
genuine stream look stale.

**Zero-order hold and failsafe.** The newest command in force is held. When the
command in force is older than ``failsafe_silence_ticks`` control periods, the world's
failsafe input is applied instead and the tick is flagged ``failsafe``. Before the
first command takes effect (lockstep with a simulated link latency) the failsafe input
is held too, but that is start-up, not a failsafe: it is counted in the summary as
``startup_hold_substeps`` and the ``u_*`` columns show the input. The
plant keeps running when the controller dies; in lockstep it then waits only
``lost_wait_s`` per tick once one wait has timed out.

Why one module: both timing modes share the loop's state (the held command, the awaited
states, the failsafe count, the logs) tick by tick; the modes differ in a few lines of
:meth:`_PlantLoop.run`, which reads best with both in view.
"""

from __future__ import annotations

import collections
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from transport import MessageError, State
from transport.channel import Arrival, open_channel
from transport.faults import ChannelFaults
from transport.pacing import sleep_until
from transport.tick_log import TickLog

log = logging.getLogger(__name__)


HANDSHAKE_FIRST_GAP_NS = 2_000_000  # the first re-send of State 0; the gaps then double


@dataclass(frozen=True)
class PlantLoopConfig:
    """The plant loop's settings. ``faults`` are the lockstep channel's (both directions,
    simulated time); in realtime the links carry their own, so ``faults`` must be empty.
    ``fault_streams`` name the (state, command) fault streams, as the links name them."""

    rate_hz: float
    duration_s: float
    mode: str = "realtime"
    failsafe_silence_ticks: int = 3
    lockstep_timeout_s: float = 2.0
    lost_wait_s: float = 0.05
    handshake_resend_s: float = 0.1
    handshake_timeout_s: float = 60.0
    stop_on_success: bool = False
    faults: ChannelFaults = ChannelFaults()
    fault_streams: tuple[str, str] = ("plant", "controller")
    sensor: object = None  # plant.sensors.SensorConfig, or None: the controller gets the true state
    actuator: object = None  # plant.actuators.ActuatorConfig, or None: commands take effect as given

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz={self.rate_hz!r}: expected > 0")
        if not self.duration_s > 0:
            raise ValueError(f"duration_s={self.duration_s!r}: expected > 0")
        if self.mode not in ("realtime", "lockstep"):
            raise ValueError(f"mode={self.mode!r}: expected 'realtime' or 'lockstep'")
        if self.failsafe_silence_ticks < 1:
            raise ValueError(f"failsafe_silence_ticks={self.failsafe_silence_ticks!r}: expected >= 1")
        if not isinstance(self.faults, ChannelFaults):
            raise ValueError(f"faults={self.faults!r}: expected a ChannelFaults")
        if self.mode == "realtime" and self.faults.active:
            raise ValueError("faults: in realtime the links inject faults on their sending sides (LinkConfig.faults); "
                             "PlantLoopConfig.faults is the lockstep channel's")


def log_columns(obs_names: list[str], cmd_names: list[str], sensor: bool = False, actuator: bool = False) -> dict[str, str]:
    """The plant log's columns; with a sensor model also what it gave (``xm_*``, ``t_sample_s``),
    with an actuator model the realised input at the period's end (``ur_*``)."""
    cols = {"tick": "int64", "state_seq": "int64", "t_sim_s": "float64", "t_tick_ns": "int64", "t_state_sent_ns": "int64"}
    cols.update({f"x_{n}": "float64" for n in obs_names})
    cols.update({f"u_{n}": "float64" for n in cmd_names})
    cols.update({"cmd_state_seq": "int64", "new_cmds": "int64", "failsafe": "bool", "clipped": "bool", "silence_ticks": "int64"})
    if sensor:
        cols.update({f"xm_{n}": "float64" for n in obs_names})
        cols["t_sample_s"] = "float64"
    if actuator:
        cols.update({f"ur_{n}": "float64" for n in cmd_names})
    return cols


RX_COLUMNS = {
    "cmd_seq": "int64",
    "state_seq": "int64",
    "t_cmd_sent_ns": "int64",
    "t_rx_ns": "int64",
    "t_applied_ns": "int64",
    "t_applied_sim_s": "float64",
    "status": "string",
    "reason": "string",
}


class _Unsendable(Exception):
    """The plant's observation can no longer be sent: the run ends, logged as such."""


class _Rx:
    """One received command and what became of it."""

    __slots__ = ("cmd", "t_rx_ns", "t_eff_sim_s", "after", "t_applied_ns", "t_applied_sim_s", "status", "reason")

    def __init__(self, a: Arrival) -> None:
        self.cmd = a.cmd
        self.t_rx_ns = a.t_rx_ns
        self.t_eff_sim_s = a.t_due_sim_s
        self.after = a.after
        self.t_applied_ns = -1
        self.t_applied_sim_s = math.nan
        self.status = "pending"
        self.reason = ""

    def row(self) -> dict:
        return {
            "cmd_seq": self.cmd.seq,
            "state_seq": self.cmd.state_seq,
            "t_cmd_sent_ns": self.cmd.t_mono_ns,
            "t_rx_ns": self.t_rx_ns,
            "t_applied_ns": self.t_applied_ns,
            "t_applied_sim_s": self.t_applied_sim_s,
            "status": self.status,
            "reason": self.reason,
        }


def run_plant(
    world,
    link,
    cfg: PlantLoopConfig,
    log_dir: Path,
    header: dict,
    done: Callable[[np.ndarray], bool] | None = None,
    stop: threading.Event | None = None,
    progress: Callable[[int, int], None] | None = None,
    telemetry: Callable[[dict], None] | None = None,
) -> dict:
    """Run the plant loop; write ``plant.parquet`` and ``plant_rx.parquet`` in ``log_dir``.

    ``progress(tick, n_ticks)`` is called about twice a second, from the loop, if given;
    ``telemetry(row)`` with each tick's log row (it runs in the loop: it must not block)."""
    return _PlantLoop(world, link, cfg, Path(log_dir), header, done, stop, progress, telemetry).run()


class _PlantLoop:
    def __init__(self, world, link, cfg, log_dir, header, done, stop, progress, telemetry=None) -> None:
        self.world, self.link, self.cfg, self.done = world, link, cfg, done
        self.progress = progress
        self.telemetry = telemetry
        self.stop = stop or threading.Event()
        self._old_handlers = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old_handlers[sig] = signal.signal(sig, lambda *_: self.stop.set())
        self.period_s = 1.0 / cfg.rate_hz
        self.n_sub = world.physics_hz / cfg.rate_hz
        if abs(self.n_sub - round(self.n_sub)) > 1e-9:
            raise ValueError(
                f"physics rate {world.physics_hz} Hz / control rate {cfg.rate_hz} Hz = {self.n_sub}: "
                "expected an integer number of physics substeps per control period"
            )
        self.n_sub = int(round(self.n_sub))
        self.dt_phys = 1.0 / world.physics_hz
        self.obs_names = list(world.obs_names)
        self.cmd_names = list(world.cmd_names)
        self.failsafe_u = np.asarray(world.failsafe_command(), dtype=float)
        self.sensor = self.actuator = None
        if cfg.sensor is not None and not cfg.sensor.ideal:
            from plant.sensors import Sensor

            self.sensor = Sensor.for_world(cfg.sensor, world)  # seeded by its config
        if cfg.actuator is not None and not cfg.actuator.ideal:
            from plant.actuators import Actuator

            self.actuator = Actuator.for_world(cfg.actuator, world, u0=self.failsafe_u)
        self._step = self._step_models if (self.sensor or self.actuator) else self._step_plain
        self.tick_log = TickLog(log_dir / "plant", log_columns(self.obs_names, self.cmd_names, self.sensor is not None,
                                                               self.actuator is not None), header)
        self.rx_log = TickLog(log_dir / "plant_rx", RX_COLUMNS, header)
        self.channel = open_channel(link, cfg.mode, cfg.faults, self.period_s, cfg.fault_streams)
        self.pending: list[_Rx] = []  # received, not yet in force
        self.in_force: _Rx | None = None
        self.newest_state_seq_applied = -1
        self.lost_controller = False
        self.last_sent_seq = -1
        self.awaiting: set[int] = set()  # lockstep: states the controller will answer, not answered yet
        self._unlogged: tuple | None = None  # the last integrated tick's _log_tick arguments, until it is logged
        self.refused: collections.Counter[str] = collections.Counter()
        self.fates: collections.Counter[str] = collections.Counter()  # lockstep channel: kept from the input
        self.counts = {"ticks": 0, "failsafe_ticks": 0, "clipped_ticks": 0, "handshake_resends": 0, "lockstep_timeouts": 0,
                       "commands_rx": 0, "withheld_rx": 0, "startup_hold_substeps": 0}

    # -- receiving -----------------------------------------------------------------
    def _receive(self, timeout_s: float) -> int:
        """Take what the channel delivers within ``timeout_s``; return how many commands."""
        got = self.channel.receive(timeout_s)
        for a in got:
            self._admit(a)
        for seq in self.channel.held_answers():  # answered, though the channel holds the command back
            self.awaiting.discard(seq)
        return len(got)

    def _admit(self, a: Arrival) -> None:
        rx = _Rx(a)
        cmd = rx.cmd
        self.counts["commands_rx"] += 1
        if cmd.state_seq > self.last_sent_seq:  # not an answer to anything this plant said
            return self._refuse(rx, "answers_unsent_state")
        self.awaiting.discard(cmd.state_seq)
        if a.fate:  # the lockstep channel kept it from the input
            rx.status = "refused" if a.fate == "answers_undelivered_state" else a.fate
            if rx.status == "refused":
                return self._refuse(rx, a.fate)
            self.fates[a.fate] += 1
            self.rx_log.append(rx.row())
            return
        if len(cmd.u) == 0:
            rx.status = "withheld"
            self.counts["withheld_rx"] += 1
            self.rx_log.append(rx.row())
            return
        if len(cmd.u) != len(self.cmd_names):
            return self._refuse(rx, "bad_length")
        self.pending.append(rx)

    def _refuse(self, rx: _Rx, reason: str) -> None:
        rx.status, rx.reason = "refused", reason
        self.refused[reason] += 1
        if self.refused[reason] in (1, 100, 10_000):
            log.warning("refused command %d (answers state %d): %s (%d so far)", rx.cmd.seq, rx.cmd.state_seq, reason,
                        self.refused[reason])
        self.rx_log.append(rx.row())

    # -- integrating one period ------------------------------------------------------
    def _integrate(self, k: int, t_tick_ns: int, arrival_substep) -> dict:
        """Advance period k (sim time [kP, (k+1)P]). ``arrival_substep(rx)`` gives the substep
        index in 0..n_sub at which a pending command takes effect (n_sub: not this period)."""
        schedule = sorted(((arrival_substep(rx), rx) for rx in self.pending), key=lambda e: (e[0], e[1].after, e[1].cmd.state_seq))
        self.pending = [rx for j, rx in schedule if j >= self.n_sub]
        changes = [(j, rx) for j, rx in schedule if j < self.n_sub]
        silence_limit_s = self.cfg.failsafe_silence_ticks * self.period_s
        t0_sim = k * self.period_s
        failsafe = clipped = False
        new_count = 0
        j = 0
        while j < self.n_sub:
            batch = []
            while changes and changes[0][0] <= j:
                batch.append(changes.pop(0)[1])
            if batch:
                newest = max(batch, key=lambda rx: rx.cmd.state_seq)
                for rx in batch:
                    if rx.cmd.state_seq <= self.newest_state_seq_applied:
                        rx.status = "stale"
                    elif rx is not newest:
                        rx.status = "superseded"
                    else:
                        self.in_force = rx
                        rx.t_applied_sim_s = t0_sim + j * self.dt_phys
                        if self.cfg.mode == "realtime":
                            rx.t_applied_ns = t_tick_ns + int(round(j * self.dt_phys * 1e9))
                        else:
                            rx.t_applied_ns = time.monotonic_ns()
                        rx.status = "applied"
                        self.newest_state_seq_applied = rx.cmd.state_seq
                        new_count += 1
                    self.rx_log.append(rx.row())
            # hold until the next change, the failsafe boundary or the period's end
            j_end = changes[0][0] if changes else self.n_sub
            t_j = t0_sim + j * self.dt_phys
            if self.in_force is None:  # no command yet (lockstep with link latency): hold the failsafe input
                u = self.failsafe_u
                self.counts["startup_hold_substeps"] += j_end - j
            elif t_j - self.in_force.t_applied_sim_s >= silence_limit_s - 1e-12:
                u = self.failsafe_u
                failsafe = True
            else:
                u = np.asarray(self.in_force.cmd.u)
                boundary = self.in_force.t_applied_sim_s + silence_limit_s
                j_fs = math.ceil((boundary - t0_sim) / self.dt_phys - 1e-9)
                if j < j_fs < j_end:
                    j_end = j_fs
            clipped = self._step(u, j_end - j) or clipped
            j = j_end
        return {"u": u, "new_cmds": new_count, "failsafe": failsafe, "clipped": clipped}

    def _step_plain(self, u: np.ndarray, n: int) -> bool:
        return bool(getattr(self.world.step(u, n * self.dt_phys), "clipped", False))

    def _step_models(self, u: np.ndarray, n: int) -> bool:
        """Through the actuator, the sensor sampling at its own instants (plant.actuators.step_through)."""
        from plant.actuators import step_through

        return bool(step_through(self.world, u, n, self.actuator, self.sensor).clipped)

    def _measure(self, t_s: float, obs: np.ndarray) -> tuple[np.ndarray, float]:
        """What the controller is sent at ``t_s``: the sensor's newest available sample and its
        time (the true state and ``t_s`` without a sensor). Until the first sample has come
        through the latency, the one taken at t = 0: the robot rested at its start state
        before the run, so an earlier measurement would have seen the same state."""
        if self.sensor is None:
            return obs, t_s
        if self.sensor.due(t_s):
            self.sensor.sample(t_s, obs)
        got = self.sensor.read(t_s) or self.sensor.read(t_s + self.sensor.cfg.latency_s)
        return np.asarray(got[0], dtype=float), float(got[1])

    def _log_tick(self, k: int, t_tick_ns: int, t_sent_ns: int, obs: np.ndarray, res: dict,
                  measured: tuple[np.ndarray, float] | None = None) -> None:
        row = {"tick": k, "state_seq": k, "t_sim_s": k * self.period_s, "t_tick_ns": t_tick_ns, "t_state_sent_ns": t_sent_ns}
        for name, v in zip(self.obs_names, obs):
            row[f"x_{name}"] = float(v)
        if self.sensor is not None:
            for name, v in zip(self.obs_names, measured[0]):
                row[f"xm_{name}"] = float(v)
            row["t_sample_s"] = measured[1]
        if self.actuator is not None:
            for name, v in zip(self.cmd_names, self.actuator.y):
                row[f"ur_{name}"] = float(v)
        for name, v in zip(self.cmd_names, res["u"]):
            row[f"u_{name}"] = float(v)
        in_force = self.in_force
        row["cmd_state_seq"] = in_force.cmd.state_seq if in_force is not None else -1
        row["new_cmds"] = int(res["new_cmds"])
        row["failsafe"] = bool(res["failsafe"])
        row["clipped"] = bool(res["clipped"])
        silence = (k + 1) * self.period_s - (in_force.t_applied_sim_s if in_force else 0.0)
        row["silence_ticks"] = int(math.floor(silence / self.period_s + 1e-9)) if in_force else k + 1
        self.counts["failsafe_ticks"] += int(res["failsafe"])
        self.counts["clipped_ticks"] += int(res["clipped"])
        self.tick_log.append(row)
        if self.telemetry is not None:
            self.telemetry(row)

    def _send_state(self, k: int, measured: tuple[np.ndarray, float], failsafe: bool, first: bool = False) -> int:
        """Send state k (``measured``: what the controller gets and its simulated time); ``first``:
        the start-up handshake's, which bypasses the channel's faults (it is re-sent until
        answered, a wall-clock-dependent number of times)."""
        t = time.monotonic_ns()
        x, t_s = measured
        try:
            msg = State(seq=k, t_mono_ns=t, t_sim_ns=round(t_s * 1e9), x=tuple(x.tolist()), failsafe=failsafe)
            self.last_sent_seq = max(self.last_sent_seq, k)
            if first:
                self.link.send(msg)
                answered = self.channel.handshake(msg)
            else:
                answered = self.channel.send_state(msg, k * self.period_s)
        except MessageError as exc:  # e.g. NaN from diverged physics, or a value the CAN signals cannot carry
            raise _Unsendable(f"state {k} cannot be sent ({exc}); the plant stops the run") from exc
        if first or self.cfg.mode == "lockstep":
            self.awaiting.update(answered)
        return t

    # -- the loop --------------------------------------------------------------------
    def run(self) -> dict:
        n_ticks = max(1, int(round(self.cfg.duration_s * self.cfg.rate_hz)))
        stopped_by = "duration"
        try:
            obs = np.asarray(self.world.observe(), dtype=float)
            measured = self._measure(0.0, obs)
            t_tick = time.monotonic_ns()
            t_sent = self._handshake(measured)
            if t_sent is None:
                stopped_by = "no_controller" if not self.stop.is_set() else "stop"
                return self._finish(stopped_by)
            last_failsafe = False
            period_ns = int(round(self.period_s * 1e9))
            t_origin = time.monotonic_ns()  # realtime: T_0
            next_progress = t_origin
            for k in range(n_ticks):
                if k > 0:
                    obs = np.asarray(self.world.observe(), dtype=float)
                    measured = self._measure(k * self.period_s, obs)
                    t_sent = self._send_state(k, measured, last_failsafe)
                    self._log_tick(*self._unlogged)  # tick k-1, while the controller works on state k
                    self._unlogged = None
                if self.cfg.mode == "realtime":
                    t_tick_k = t_origin + k * period_ns
                    t_next = t_tick_k + period_ns
                    while True:
                        remaining = t_next - time.monotonic_ns() - 400_000
                        if remaining <= 0:
                            break
                        self._receive(remaining / 1e9)
                    sleep_until(t_next)
                    self._receive(0)

                    def substep(rx, t_k=t_tick_k):
                        return min(self.n_sub, max(0, math.ceil((rx.t_rx_ns - t_k) / (self.dt_phys * 1e9))))
                else:
                    t_tick_k = t_tick if k == 0 else t_sent
                    self._await_answer(k)
                    for a in self.channel.due_before((k + 1) * self.period_s):
                        self._admit(a)

                    def substep(rx, t0=k * self.period_s):
                        return min(self.n_sub, max(0, math.ceil((rx.t_eff_sim_s - t0) / self.dt_phys - 1e-9)))

                res = self._integrate(k, t_tick_k, substep)
                # logged once State k+1 is out (or when the loop ends): nothing the row holds
                # changes before the next _integrate, and the controller need not wait for it
                self._unlogged = (k, t_tick_k if k else t_tick, t_sent, obs, res, measured)
                last_failsafe = res["failsafe"]
                self.counts["ticks"] += 1
                if self.progress is not None and time.monotonic_ns() >= next_progress:
                    self.progress(k + 1, n_ticks)
                    next_progress = time.monotonic_ns() + 500_000_000
                if self.stop.is_set():
                    stopped_by = "stop"
                    break
                if self.done is not None and self.cfg.stop_on_success and self.done(obs):
                    stopped_by = "success"
                    break
            return self._finish(stopped_by)
        except _Unsendable as exc:
            log.error("%s", exc)
            self.counts["unsendable"] = str(exc)
            return self._finish("state_unsendable")
        except BaseException:
            self._finish("error")
            raise

    def _handshake(self, measured: tuple[np.ndarray, float]) -> int | None:
        deadline = time.monotonic_ns() + int(self.cfg.handshake_timeout_s * 1e9)
        t_sent = self._send_state(0, measured, False, first=True)
        longest_gap_ns = int(self.cfg.handshake_resend_s * 1e9)
        gap_ns = min(HANDSHAKE_FIRST_GAP_NS, longest_gap_ns)
        next_resend = t_sent + gap_ns
        while not self.stop.is_set():
            wait_s = min(max(0, next_resend - time.monotonic_ns()), 10_000_000) / 1e9
            if self._receive(wait_s) and self.last_sent_seq >= 0 and 0 not in self.awaiting:
                return t_sent
            now = time.monotonic_ns()
            if now > deadline:
                log.error("no command within %.1f s of start: is the controller running?", self.cfg.handshake_timeout_s)
                return None
            if now >= next_resend:
                t_sent = self._send_state(0, measured, False, first=True)
                self.counts["handshake_resends"] += 1
                gap_ns = min(2 * gap_ns, longest_gap_ns)
                next_resend = t_sent + gap_ns
        return None

    def _await_answer(self, k: int) -> None:
        """Lockstep: wait until every state up to k that the controller will answer is answered (or give up)."""
        def answered() -> bool:
            return not any(s <= k for s in self.awaiting)

        wait_s = self.cfg.lost_wait_s if self.lost_controller else self.cfg.lockstep_timeout_s
        deadline = time.monotonic_ns() + int(wait_s * 1e9)
        while not answered() and not self.stop.is_set():
            remaining = (deadline - time.monotonic_ns()) / 1e9
            if remaining <= 0:
                self.counts["lockstep_timeouts"] += 1
                if not self.lost_controller:
                    log.warning("lockstep: no answer to state %d within %.2f s; holding and waiting less from now on", k, wait_s)
                self.lost_controller = True
                self.awaiting = {s for s in self.awaiting if s > k}
                return
            self._receive(min(remaining, 0.05))
        if answered():
            self.lost_controller = False

    def _finish(self, stopped_by: str) -> dict:
        if self._unlogged is not None:
            self._log_tick(*self._unlogged)
            self._unlogged = None
        for rx in self.pending:
            rx.status = "unapplied"
            self.rx_log.append(rx.row())
        self.pending = []
        try:
            link_stats = self.link.stats()
        except Exception as exc:
            link_stats = {"error": str(exc)}
        summary = dict(self.counts, stopped_by=stopped_by, controller_lost=self.lost_controller,
                       refused=dict(self.refused), refused_total=sum(self.refused.values()),
                       kept_from_input=dict(self.fates), channel=self.channel.stats(),
                       sensor=self.sensor.stats() if self.sensor is not None else None)
        self.rx_log.close({"summary": summary})
        self.tick_log.close({"summary": summary, "link_stats": link_stats})
        for sig, handler in self._old_handlers.items():  # a caller running many episodes keeps its own
            signal.signal(sig, handler)
        return summary
