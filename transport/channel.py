"""The plant's end of the channel to its controller, the same to the plant loop in both timing modes.

The plant loop sends states and takes arrivals; it never sees a fault. What goes
wrong on the way is the channel's business, by one model (:class:`~transport.faults.FaultModel`,
the same seeded decisions in both modes, for both directions):

* :class:`RealtimeChannel`: each link applies its faults on its sending side in
  wall-clock time (:class:`~transport.faults.FaultInjector`); a command arrives
  when the link delivers it.
* :class:`LockstepChannel`: both directions are decided here, on the plant side, in
  *simulated* time, so that a seed gives the same run every time. The link itself
  runs clean. For state ``k`` sent at ``t_k``:

  - drop: not transmitted; the controller never sees it (its receiver counts a gap);
  - corrupt: transmitted with one bit flipped, so the controller's decoder refuses it
    (``bad_crc``); a clean duplicate, if one is drawn, still gets through;
  - duplicate: transmitted twice; the controller's receiver drops the copy;
  - latency / jitter: it reaches the controller at ``a_k = max(t_k + delay, a_(k-1))``
    in simulated time (jitter never reorders, as on the realtime side);
  - reorder: held back and transmitted right after the next state that goes out, so
    the controller sees it as old and ignores it. (Realtime releases a held message
    after ``reorder_hold_s`` if nothing follows; states follow every period, so
    lockstep holds until the next one when ``reorder_hold_s`` >= one period, and
    otherwise delays the state by ``reorder_hold_s``.)

  A command answering state ``s`` leaves the controller at ``a_s`` (compute takes no
  simulated time) and reaches the plant's input at ``max(a_s + delay, previous
  arrival)``; drop and corrupt keep it from the input (logged as ``dropped`` /
  ``corrupted``), duplicate adds a copy the plant logs as ``duplicate``, reorder
  delivers it right after the next command (so the newer one wins) or after
  ``reorder_hold_s``, whichever is first (the answer to the start-up state, which
  nothing can follow, is only delayed by ``reorder_hold_s``).

``send_state`` tells the loop which states will be answered (lockstep waits for
exactly those); ``receive`` returns :class:`Arrival` records.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from transport.faults import ChannelFaults, FaultModel
from transport.messages import Command, State

NAN = math.nan
FAULT_COUNTS = ("fault_dropped", "fault_corrupted", "fault_duplicated", "fault_reordered", "fault_delayed")


@dataclass(slots=True)
class Arrival:
    """One command as it reaches the plant's input.

    cmd:          the command.
    t_rx_ns:      ``time.monotonic_ns()`` when the link delivered it.
    t_due_sim_s:  lockstep: simulated time it reaches the input; NaN in realtime
                  (it takes effect at the first physics substep after ``t_rx_ns``).
    fate:         ``""`` when it reaches the input; otherwise why the channel kept it
                  from it: ``"dropped"``, ``"corrupted"``, ``"duplicate"`` or
                  ``"answers_undelivered_state"`` (lockstep knows which states got through).
    after:        lockstep reorder: sort it after commands due at the same time.
    """

    cmd: Command
    t_rx_ns: int
    t_due_sim_s: float = NAN
    fate: str = ""
    after: bool = False


def _commands(link, timeout_s: float):
    """The commands ``link`` delivers now, waiting up to ``timeout_s`` for the first, each with its receive time."""
    msg = link.recv(timeout_s=max(timeout_s, 0.0))
    while msg is not None:
        if type(msg) is Command:
            yield msg, time.monotonic_ns()
        msg = link.recv(timeout_s=0)


class RealtimeChannel:
    """Realtime: the links fault on their sending sides; arrivals are what the link delivers."""

    mode = "realtime"

    def __init__(self, link) -> None:
        self.link = link

    def handshake(self, state: State) -> tuple[int, ...]:
        """The start-up state, sent by the caller straight on the link: answered if it gets through."""
        return (state.seq,)

    def send_state(self, state: State, t_sim_s: float) -> tuple[int, ...]:
        self.link.send(state)
        return (state.seq,)

    def receive(self, timeout_s: float) -> list[Arrival]:
        """Everything the link has, waiting up to ``timeout_s`` for the first."""
        return [Arrival(cmd, t_rx_ns) for cmd, t_rx_ns in _commands(self.link, timeout_s)]

    def due_before(self, t_sim_s: float) -> list[Arrival]:
        return []

    def held_answers(self) -> list[int]:
        return []

    def stats(self) -> dict:
        return {"mode": "realtime", "faults_applied_by": "each link's sending side"}


@dataclass
class _Direction:
    model: FaultModel
    counts: dict = field(default_factory=lambda: dict.fromkeys(FAULT_COUNTS, 0))
    last_arrival: float = -math.inf


class LockstepChannel:
    """Lockstep: both directions' faults decided here, in simulated time (see the module docstring).

    link:      the plant's end of a link with no faults of its own.
    faults:    both directions' faults.
    period_s:  the control period (states go out once per period).
    streams:   the fault streams' names, (state, command); the realtime injectors of the
               same link use the same names, so one seed decides alike in both modes.
    """

    mode = "lockstep"

    def __init__(self, link, faults: ChannelFaults, period_s: float, streams: tuple[str, str] = ("plant", "controller")) -> None:
        self.link = link
        self.faults = faults
        self.period_s = period_s
        self.state = _Direction(FaultModel(faults.state, stream=streams[0]))
        self.command = _Direction(FaultModel(faults.command, stream=streams[1]))
        self._arrived: dict[int, float] = {}  # state seq -> simulated time it reached the controller
        self._held_state: tuple[State, object] | None = None  # (state, decision) waiting for the next state
        self._held_cmd: tuple[Arrival, float] | None = None  # (arrival, latest release) waiting for the next command
        self._transmit = getattr(link, "transmit", None)
        self._handshake_seq: int | None = None
        self._held_answers: list[int] = []  # states whose answer arrived but is held back (reorder)

    # -- states ----------------------------------------------------------------------
    def handshake(self, state: State) -> tuple[int, ...]:
        """The start-up state, re-sent by the caller straight on the (clean) link until it is
        answered: it draws no fault, since how often it is re-sent depends on the wall clock."""
        self._arrived[state.seq] = state.t_sim_ns / 1e9
        self._handshake_seq = state.seq
        return (state.seq,)

    def send_state(self, state: State, t_sim_s: float) -> tuple[int, ...]:
        """Send ``state`` (observed at ``t_sim_s``) through the faults; return the seqs of the
        states the controller will answer because of it (lockstep waits for those)."""
        d = self.state.model.decide()
        counts = self.state.counts
        if d.drop:
            counts["fault_dropped"] += 1
            return ()
        arrival = max(t_sim_s + d.delay_s, self.state.last_arrival)
        if d.delay_s > 0:
            counts["fault_delayed"] += 1
        if d.reorder and self._held_state is None:
            hold = self.faults.state.reorder_hold_s
            if hold >= self.period_s:
                self._held_state = (state, d)
                return ()
            arrival += hold  # released alone before the next state: only late
        self.state.last_arrival = arrival
        self._put(state, d.corrupt)
        if d.duplicate:
            counts["fault_duplicated"] += 1
            self._put(state, None)
        if d.corrupt is not None:
            counts["fault_corrupted"] += 1
        intact = d.corrupt is None or d.duplicate
        answered: tuple[int, ...] = ()
        if intact:
            self._arrived[state.seq] = arrival
            answered = (state.seq,)
        if self._held_state is not None:  # it goes out right after this one
            held, hd = self._held_state
            self._held_state = None
            self._put(held, hd.corrupt)
            counts["fault_reordered"] += 1
            if hd.corrupt is not None:
                counts["fault_corrupted"] += 1
            elif not intact:  # the controller has not seen the newer one, so it answers this one
                self._arrived[held.seq] = arrival
                answered = (held.seq,)
        return answered

    def _put(self, state: State, corrupt: int | None) -> None:
        if self._transmit is not None:
            self._transmit(state, corrupt)
        elif corrupt is None:  # a link that cannot flip bits (in-process): a corrupted copy is simply refused
            self.link.send(state)

    # -- commands --------------------------------------------------------------------
    def receive(self, timeout_s: float) -> list[Arrival]:
        """What the link delivered, each with the simulated time it reaches the plant's input."""
        out: list[Arrival] = []
        for cmd, t_rx_ns in _commands(self.link, timeout_s):
            self._admit(Arrival(cmd, t_rx_ns), out)
        return out

    def _admit(self, a: Arrival, out: list[Arrival]) -> None:
        sent_at = self._arrived.get(a.cmd.state_seq)
        if sent_at is None:  # it answers a state that never reached the controller intact
            a.fate, a.t_due_sim_s = "answers_undelivered_state", a.cmd.state_seq * self.period_s
            out.append(a)
            return
        if not a.cmd.u:  # an explicit "no command" (lockstep's answer to a withheld one): not on a real wire
            a.t_due_sim_s = sent_at
            out.append(a)
            return
        d = self.command.model.decide()
        counts = self.command.counts
        if d.drop:
            counts["fault_dropped"] += 1
            a.fate, a.t_due_sim_s = "dropped", sent_at
            out.append(a)
            return
        if d.delay_s > 0:
            counts["fault_delayed"] += 1
        due = max(sent_at + d.delay_s, self.command.last_arrival)
        a.t_due_sim_s = due
        if d.corrupt is not None:
            counts["fault_corrupted"] += 1
            a.fate = "corrupted"
        copy = None
        if d.duplicate:
            counts["fault_duplicated"] += 1
            copy = Arrival(a.cmd, a.t_rx_ns, due, "duplicate", True)
        if self._held_cmd is not None:  # the held one arrives right after this one
            held, latest = self._held_cmd
            self._held_cmd = None
            held.t_due_sim_s, held.after = min(latest, due), latest >= due
            counts["fault_reordered"] += int(held.after)
        else:
            held = None
        if d.reorder and held is None and a.cmd.state_seq == self._handshake_seq:
            # the plant starts ticking only once this has arrived, so nothing can follow it: only late
            a.t_due_sim_s = due = due + self.faults.command.reorder_hold_s
            self.command.last_arrival = due
        elif d.reorder and held is None:
            hold = self.faults.command.reorder_hold_s
            self._held_cmd = (a, due + hold)
            self._held_answers.append(a.cmd.state_seq)
            a = None
        else:
            self.command.last_arrival = due
        for item in (a, copy, held):
            if item is not None:
                out.append(item)

    def held_answers(self) -> list[int]:
        """The states answered by commands this channel holds back (reorder) since the last call:
        the controller did answer them, so lockstep need not wait for them."""
        out, self._held_answers = self._held_answers, []
        return out

    def due_before(self, t_sim_s: float) -> list[Arrival]:
        """A held (reordered) command whose hold ends before ``t_sim_s`` with no command after it."""
        if self._held_cmd is None or self._held_cmd[1] >= t_sim_s:
            return []
        held, latest = self._held_cmd
        self._held_cmd = None
        held.t_due_sim_s = latest
        self.command.last_arrival = max(self.command.last_arrival, latest)
        return [held]

    def stats(self) -> dict:
        return {"mode": "lockstep", "faults_applied_by": "the plant's channel, in simulated time",
                "state": dict(self.state.counts), "command": dict(self.command.counts)}


def open_channel(link, mode: str, faults: ChannelFaults, period_s: float, streams: tuple[str, str] = ("plant", "controller")):
    """The plant's channel for ``mode``: realtime leaves faults to the links, lockstep applies ``faults`` itself."""
    if mode == "realtime":
        return RealtimeChannel(link)
    if mode == "lockstep":
        return LockstepChannel(link, faults, period_s, streams)
    raise ValueError(f"mode={mode!r}: expected 'realtime' or 'lockstep'")
