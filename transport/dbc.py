"""The DBC of one task: ``hil.dbc``'s frames and bit layout, with the task's own signal names.

``hil.dbc`` (beside this module) is generic: its value frames carry ``X0 .. X15`` and
``U0 .. U5``, without units, so a CAN tool shows ``X3`` where the task means ``vx [m/s]``.
:func:`build_database` makes the DBC of one task from its declared interface
(:class:`CanSignals`, plain values: transport knows no plant), with cantools' database
objects, and :func:`dbc_text` writes it with cantools' own DBC writer. What holds:

* the header frames (``CMD_HDR``, ``CMD_TMONO``, ``CMD_REF``, ``STATE_HDR``, ``STATE_TMONO``,
  ``STATE_TSIM``) are ``hil.dbc``'s, unchanged;
* the value frames are ``hil.dbc``'s first ``ceil(n/2)`` of each direction (same IDs, the
  same 24-bit signed fixed point at 1e-4 per bit in bits 0-23 and 24-47), so the wire does
  not change: for the same message both DBCs give the same bytes; only the last frame of
  an odd count carries one value instead of a zero second one;
* each value signal is named after the task's component (made a DBC identifier, unique in
  the database: :func:`dbc_names`), carries its unit, and a command signal's minimum and
  maximum are the command box (a state signal's: the fixed-point range);
* the task's name is in the database comment (cantools: the bus comment, DBC ``CM_ "..."``),
  and each value frame's comment names its components.

Which frames are value frames is told by position, the rule the codec uses too
(:func:`value_frames`): the frames whose IDs follow the direction's third frame
(``CMD_REF`` / ``STATE_TSIM``) one by one.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

DBC_PATH = Path(__file__).with_name("hil.dbc")
TRAILER = ("COUNTER", "SEQ_FRAG", "CRC")  # bytes 6-7 of every frame
# (header frame, third frame, value frame name prefix) per direction
DIRECTIONS = {"command": ("CMD_HDR", "CMD_REF", "CMD_U"), "state": ("STATE_HDR", "STATE_TSIM", "STATE_X")}
NAME_MAX = 32  # the DBC identifier length every tool reads (longer ones need a vendor attribute)
_NOT_IDENT = re.compile(r"[^A-Za-z0-9_]")
# identifiers a DBC parser takes for a keyword at the start of a line
_KEYWORDS = frozenset({"VERSION", "NS_", "BS_", "BU_", "BO_", "SG_", "CM_", "BA_", "BA_DEF_", "BA_DEF_DEF_",
                       "VAL_", "VAL_TABLE_", "EV_", "SIG_GROUP_", "SIG_VALTYPE_", "BO_TX_BU_", "SG_MUL_VAL_"})


def _strings(field: str, values: object) -> tuple[str, ...]:
    if isinstance(values, str) or not all(isinstance(v, str) for v in values):
        raise ValueError(f"{field}={values!r}: expected a sequence of strings")
    return tuple(values)


@dataclass(frozen=True)
class CanSignals:
    """What a task's DBC is made from: the plant's declared interface as plain values.

    task:            the task's name (goes into the DBC's comment).
    state_names / state_units:       the observation's components and their units, in order.
    command_names / command_units:   the command's components and their units, in order.
    command_lo / command_hi:         the command box (empty: none declared), in command units.
    """

    task: str
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    command_names: tuple[str, ...]
    command_units: tuple[str, ...]
    command_lo: tuple[float, ...] = ()
    command_hi: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.task, str) or not self.task:
            raise ValueError(f"task={self.task!r}: expected a task name")
        for name in ("state_names", "state_units", "command_names", "command_units"):
            object.__setattr__(self, name, _strings(name, getattr(self, name)))
        for names, units in (("state_names", "state_units"), ("command_names", "command_units")):
            if len(getattr(self, units)) != len(getattr(self, names)):
                raise ValueError(f"{units}={getattr(self, units)!r}: expected one unit per name of {names} "
                                 f"({len(getattr(self, names))})")
        for name in ("command_lo", "command_hi"):
            try:
                values = tuple(float(v) for v in getattr(self, name))
            except (TypeError, ValueError):
                raise ValueError(f"{name}={getattr(self, name)!r}: expected a sequence of numbers") from None
            if values and (len(values) != len(self.command_names) or not all(math.isfinite(v) for v in values)):
                raise ValueError(f"{name}={values!r}: expected {len(self.command_names)} finite bounds, one per command")
            object.__setattr__(self, name, values)
        if bool(self.command_lo) != bool(self.command_hi) or any(lo > hi for lo, hi in zip(self.command_lo, self.command_hi)):
            raise ValueError(f"command_lo={self.command_lo!r}, command_hi={self.command_hi!r}: expected a box, lo <= hi")

    @classmethod
    def of(cls, info) -> "CanSignals":
        """From a plant's declared interface as a mapping (``plant_info.json``'s keys: task,
        obs_names, obs_units, cmd_names, cmd_units, cmd_lo, cmd_hi). ValueError naming a
        missing key."""
        try:
            return cls(task=info["task"], state_names=info["obs_names"], state_units=info["obs_units"],
                       command_names=info["cmd_names"], command_units=info["cmd_units"],
                       command_lo=info.get("cmd_lo") or (), command_hi=info.get("cmd_hi") or ())
        except KeyError as exc:
            raise ValueError(f"plant interface: has no {exc.args[0]!r}; expected task, obs_names, obs_units, "
                             "cmd_names and cmd_units") from None


def dbc_names(names: tuple[str, ...], taken: set[str]) -> list[str]:
    """DBC identifiers for ``names``, in order: characters outside ``[A-Za-z0-9_]`` become
    ``_``, a leading digit (or an empty name) gets an ``s_`` prefix, at most
    :data:`NAME_MAX` characters, and a name already in ``taken`` (compared without case,
    as some tools do; ``taken`` grows) gets ``_2``, ``_3``, ... Deterministic."""
    out = []
    seen = {t.casefold() for t in taken}
    for name in names:
        base = _NOT_IDENT.sub("_", name)
        if not base or base[0].isdigit() or base in _KEYWORDS:
            base = "s_" + base
        base = base[:NAME_MAX]
        candidate, k = base, 1
        while candidate.casefold() in seen:
            k += 1
            suffix = f"_{k}"
            candidate = base[: NAME_MAX - len(suffix)] + suffix
        seen.add(candidate.casefold())
        taken.add(candidate)
        out.append(candidate)
    return out


def _text(s: str) -> str:
    """A DBC string's text: cantools writes it between double quotes without escaping."""
    return s.replace('"', "'").replace("\r", " ").replace("\n", " ")


def value_frames(db, third: str) -> list:
    """The value frames of one direction, by position: the frames whose IDs follow frame
    ``third``'s (``CMD_REF`` or ``STATE_TSIM``) one by one, in ID order (KeyError if the
    database has no frame ``third``)."""
    by_id = {m.frame_id: m for m in db.messages}
    headers = {db.get_message_by_name(hdr).frame_id for hdr, _, _ in DIRECTIONS.values() if _has(db, hdr)}
    out, fid = [], db.get_message_by_name(third).frame_id + 1
    while fid in by_id and fid not in headers:
        out.append(by_id[fid])
        fid += 1
    return out


def _has(db, name: str) -> bool:
    try:
        db.get_message_by_name(name)
    except KeyError:
        return False
    return True


@lru_cache(maxsize=1)
def _template_text() -> str:
    return DBC_PATH.read_text()


def build_database(signals: CanSignals):
    """The task's DBC as a cantools database (see the module docstring). ValueError when
    the task has more state or command values than ``hil.dbc``'s layout carries."""
    import cantools  # heavy; only the links, the tools and the tests need it
    from cantools.database.can import Bus, Database, Message, Signal

    template = cantools.database.load_string(_template_text(), database_format="dbc")
    messages = []
    for name in ("CMD_HDR", "CMD_TMONO", "CMD_REF", "STATE_HDR", "STATE_TMONO", "STATE_TSIM"):
        messages.append(copy.deepcopy(template.get_message_by_name(name)))
    used = {s.name for m in messages for s in m.signals}
    box = list(zip(signals.command_lo, signals.command_hi))  # empty: no box declared
    for direction, (_, third, prefix) in DIRECTIONS.items():
        names = signals.state_names if direction == "state" else signals.command_names
        units = signals.state_units if direction == "state" else signals.command_units
        frames = value_frames(template, third)
        slots = [(f, s) for f in frames for s in sorted((s for s in f.signals if s.name not in TRAILER), key=lambda s: s.start)]
        if len(names) > len(slots):
            raise ValueError(f"task {signals.task!r}: {len(names)} {direction} values; the CAN layout "
                             f"({DBC_PATH.name}) carries at most {len(slots)}")
        idents = dbc_names(names, used)
        for k in range(0, len(names), 2):
            frame = slots[k][0]
            sigs = []
            for i in range(k, min(k + 2, len(names))):
                slot = slots[i][1]
                lo, hi = slot.minimum, slot.maximum
                if direction == "command" and box:
                    lo, hi = max(lo, box[i][0]), min(hi, box[i][1])
                label = names[i] if names[i] == idents[i] else f"{idents[i]} ({names[i]})"
                sigs.append(Signal(name=idents[i], start=slot.start, length=slot.length, byte_order=slot.byte_order,
                                   is_signed=slot.is_signed, conversion=copy.deepcopy(slot.conversion),
                                   minimum=lo, maximum=hi, unit=_text(units[i]), receivers=list(slot.receivers),
                                   comment=_text(f"{direction} value {i} of task {signals.task}: {label} [{units[i]}]")))
            trailer = [copy.deepcopy(s) for s in frame.signals if s.name in TRAILER]
            last = k + len(sigs) - 1
            name = f"{prefix}{k}_{last}" if last > k else f"{prefix}{k}"
            listed = ", ".join(f"{s.name} [{s.unit}]" if s.unit else s.name for s in sigs)
            messages.append(Message(frame_id=frame.frame_id, name=name, length=frame.length, signals=sigs + trailer,
                                    senders=list(frame.senders),
                                    comment=_text(f"{direction.capitalize()} values {k}-{last} of task {signals.task}: {listed}.")))
    comment = (f"Task {signals.task}: {len(signals.state_names)} state values ({', '.join(signals.state_names)}), "
               f"{len(signals.command_names)} command values ({', '.join(signals.command_names)}); generated from the "
               f"task's declared interface by transport/dbc.py, laid out as {DBC_PATH.name}. " + template.buses[0].comment)
    return Database(messages=sorted(messages, key=lambda m: m.frame_id), nodes=copy.deepcopy(template.nodes),
                    buses=[Bus("", comment=_text(comment))], version=template.version)


def dbc_text(signals: CanSignals) -> str:
    """The task's DBC as text (cantools' DBC writer)."""
    return build_database(signals).as_dbc_string()


def write_dbc(signals: CanSignals, path: Path | str) -> Path:
    """Write the task's DBC to ``path`` (OSError if it cannot be written); return the path."""
    path = Path(path)
    path.write_text(dbc_text(signals))
    return path
