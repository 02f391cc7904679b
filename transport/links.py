"""Links between the plant and the controller process, chosen by configuration.

The contract (configs, the :class:`~transport.link.Link` protocol, ``LinkBase``)
lives in :mod:`transport.link`; this module registers the kinds and opens them, as
python-can's ``BACKENDS`` maps interface names to classes::

    with open_link(LinkConfig(kind="zenoh"), role="plant") as link:
        link.send(State(...))
        cmd = link.recv(timeout_s=0.01)

``"both"`` is the hardware-like split: State over Zenoh (the network), Command over
CAN (the actuator bus). ``"shm"`` is shared memory between two processes on one host.
"""

from __future__ import annotations

import importlib

from transport.link import (KINDS, ROLES, CanConfig, Link, LinkBase, LinkConfig, ShmConfig, SplitLink,
                            ZenohConfig, _types)

# kind -> (module, class) of a link carrying both directions
BACKENDS: dict[str, tuple[str, str]] = {
    "zenoh": ("transport.zenoh_link", "ZenohLink"),
    "can": ("transport.can_link", "CanLink"),
    "shm": ("transport.shm_link", "ShmLink"),
}
# split kinds: kind -> (what the plant sends over, what the controller sends over)
SPLITS: dict[str, tuple[str, str]] = {"both": ("zenoh", "can")}
# kind -> the link kinds that name its (state, command) fault streams (``plant/<kind>``, ``controller/<kind>``):
# shm stands in for the network link on one host, so it draws the Zenoh link's faults
FAULT_STREAM_KINDS: dict[str, tuple[str, str]] = {"zenoh": ("zenoh", "zenoh"), "can": ("can", "can"),
                                                   "both": ("zenoh", "can"), "shm": ("zenoh", "zenoh")}


def fault_streams(kind: str) -> tuple[str, str]:
    """The (state, command) fault streams' names of a run over link ``kind``, as its links name them."""
    state_kind, cmd_kind = FAULT_STREAM_KINDS[kind]
    return f"plant/{state_kind}", f"controller/{cmd_kind}"


def _backend(kind: str) -> type:
    module, name = BACKENDS[kind]
    return getattr(importlib.import_module(module), name)


def open_link(cfg: LinkConfig, role: str) -> Link:
    """Open this ``role``'s end (``"plant"`` or ``"controller"``) of the link ``cfg`` describes."""
    if not isinstance(cfg, LinkConfig):
        raise ValueError(f"cfg={cfg!r}: expected a LinkConfig")
    _types(role)
    if cfg.kind in BACKENDS:
        return _backend(cfg.kind)(cfg, role)
    state_kind, cmd_kind = SPLITS[cfg.kind]
    tx_kind, rx_kind = (state_kind, cmd_kind) if role == "plant" else (cmd_kind, state_kind)
    tx = _backend(tx_kind)(cfg, role, rx=False)
    try:
        return SplitLink(tx_link=tx, rx_link=_backend(rx_kind)(cfg, role, tx=False))
    except BaseException:
        tx.close()
        raise


__all__ = ["BACKENDS", "FAULT_STREAM_KINDS", "KINDS", "ROLES", "SPLITS", "CanConfig", "Link", "LinkBase", "LinkConfig",
           "ShmConfig", "SplitLink", "ZenohConfig", "fault_streams", "open_link"]
