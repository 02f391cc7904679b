"""The one message schema both links carry.

Every message has a per-sender sequence number (``seq``, uint32, starting at 0 and
incremented by one per message sent), the sender's monotonic timestamp
(``t_mono_ns``, ``time.monotonic_ns()`` at send; CLOCK_MONOTONIC is shared by all
processes on one Linux host) and a payload. Sequence numbers make loss,
duplication and reordering visible at the receiver.

Validation happens once, here, at construction: a bad field raises
:class:`MessageError` naming the field, the bad value and what was expected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

UINT32_MAX = 2**32 - 1
MAX_VECTOR = 32  # longest state or command vector a message may carry


class MessageError(ValueError):
    """A message field or an encoded payload is malformed."""


class DecodeError(MessageError):
    """An encoded payload or frame is malformed; ``reason`` is a short key for counting.

    Receivers count rejections by ``reason`` (``truncated``, ``bad_crc``, ``unknown_id``...)
    so a run's statistics say *what* went wrong, not just how often.
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def _check_uint(name: str, value: object, hi: int) -> None:
    if type(value) is int and 0 <= value <= hi:  # the common case, checked first: messages are built per tick
        return
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= hi:
        raise MessageError(f"{name}={value!r}: expected an integer in [0, {hi}]")


def _check_vector(name: str, values: object) -> tuple[float, ...]:
    try:
        vec = tuple(map(float, values))  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise MessageError(f"{name}={values!r}: expected a sequence of floats ({exc})") from None
    if len(vec) > MAX_VECTOR:
        raise MessageError(f"{name} has {len(vec)} entries: expected at most {MAX_VECTOR}")
    if not all(map(math.isfinite, vec)):
        bad = next(i for i, v in enumerate(vec) if not math.isfinite(v))
        raise MessageError(f"{name}[{bad}]={vec[bad]!r}: expected a finite float")
    return vec


@dataclass(frozen=True, slots=True)
class State:
    """Plant -> controller: the observed state at one control tick.

    seq:        plant's sequence number (uint32), one per control period.
    t_mono_ns:  plant's ``time.monotonic_ns()`` when the message was sent.
    t_sim_ns:   simulated time of the observation, ns since reset.
    x:          the observation vector, in the world's ``obs_names`` order and units.
    failsafe:   True when the plant is applying its failsafe input at this tick.
    """

    seq: int
    t_mono_ns: int
    t_sim_ns: int
    x: tuple[float, ...]
    failsafe: bool = False

    def __post_init__(self) -> None:
        _check_uint("seq", self.seq, UINT32_MAX)
        _check_uint("t_mono_ns", self.t_mono_ns, 2**63 - 1)
        _check_uint("t_sim_ns", self.t_sim_ns, 2**63 - 1)
        object.__setattr__(self, "x", _check_vector("x", self.x))
        if not isinstance(self.failsafe, bool):
            raise MessageError(f"failsafe={self.failsafe!r}: expected a bool")


@dataclass(frozen=True, slots=True)
class Command:
    """Controller -> plant: the input computed for one state.

    seq:        controller's sequence number (uint32), one per command sent.
    t_mono_ns:  controller's ``time.monotonic_ns()`` when the message was sent.
    state_seq:  the ``State.seq`` this command answers (lockstep pairs on it).
    u:          the input vector, in the world's ``cmd_names`` order and units.
    """

    seq: int
    t_mono_ns: int
    state_seq: int
    u: tuple[float, ...]

    def __post_init__(self) -> None:
        _check_uint("seq", self.seq, UINT32_MAX)
        _check_uint("t_mono_ns", self.t_mono_ns, 2**63 - 1)
        _check_uint("state_seq", self.state_seq, UINT32_MAX)
        object.__setattr__(self, "u", _check_vector("u", self.u))


Message = State | Command

_set = object.__setattr__


def trusted_state(seq: int, t_mono_ns: int, t_sim_ns: int, x: tuple[float, ...], failsafe: bool) -> State:
    """A State from fields a decoder has already validated (skips ``__post_init__``).

    For codecs only: every field must already hold what ``State`` would accept (``x`` a
    tuple of finite floats). Saves about half the cost of decoding a message.
    """
    msg = object.__new__(State)
    _set(msg, "seq", seq)
    _set(msg, "t_mono_ns", t_mono_ns)
    _set(msg, "t_sim_ns", t_sim_ns)
    _set(msg, "x", x)
    _set(msg, "failsafe", failsafe)
    return msg


def trusted_command(seq: int, t_mono_ns: int, state_seq: int, u: tuple[float, ...]) -> Command:
    """A Command from fields a decoder has already validated (see :func:`trusted_state`)."""
    msg = object.__new__(Command)
    _set(msg, "seq", seq)
    _set(msg, "t_mono_ns", t_mono_ns)
    _set(msg, "state_seq", state_seq)
    _set(msg, "u", u)
    return msg
