"""A run's user Zenoh configuration (``hil run --zenoh-config``), laid under the run's endpoint:
its settings kept, the run's defaults filling what it leaves out, its endpoints replaced."""

from __future__ import annotations

import json
import time
import uuid

import pytest

from tests.transport.peers import free_port
from transport.links import LinkConfig, ZenohConfig, open_link
from transport.messages import State
from transport.zenoh_link import overlay, read_user_config, session_config


def test_the_overlay_keeps_the_users_settings_and_replaces_the_endpoints():
    user = {"namespace": "rig7", "transport": {"link": {"tx": {"lease": 4321}}},
            "listen": {"endpoints": ["tcp/10.254.0.9:1"]}, "connect": {"endpoints": ["tcp/10.254.0.9:2"], "timeout_ms": 500}}
    plant = overlay(user, 7001, listen=True, host="10.254.0.1")
    ctrl = overlay(user, 7001, listen=False, host="10.254.0.1")
    assert plant["listen"]["endpoints"] == ["tcp/10.254.0.1:7001"] and plant["connect"]["endpoints"] == []
    assert ctrl["connect"]["endpoints"] == ["tcp/10.254.0.1:7001"] and ctrl["listen"]["endpoints"] == []
    assert ctrl["connect"]["timeout_ms"] == 500 and "retry" in ctrl["connect"]  # its own kept, the run's retry added
    assert plant["namespace"] == "rig7" and plant["transport"]["link"]["tx"]["lease"] == 4321
    # what the file leaves out is the run's: scouting off, peer mode, low latency with QoS off
    assert plant["scouting"]["multicast"]["enabled"] is False and plant["scouting"]["gossip"]["enabled"] is False
    assert plant["mode"] == "peer" and plant["transport"]["unicast"]["lowlatency"] is True
    assert user["listen"]["endpoints"] == ["tcp/10.254.0.9:1"]  # the user's own tree is left as it was


def test_what_the_file_sets_stays_as_it_says():
    user = {"scouting": {"multicast": {"enabled": True}}, "transport": {"unicast": {"qos": {"enabled": True}}}}
    tree = overlay(user, 7001, listen=True)
    assert tree["scouting"]["multicast"]["enabled"] is True  # the user asked for it
    assert tree["scouting"]["gossip"]["enabled"] is False  # not this: still off
    # QoS on: low-latency mode (which Zenoh refuses with QoS) is not added behind the user's back
    assert "lowlatency" not in tree["transport"]["unicast"] and tree["transport"]["unicast"]["qos"] == {"enabled": True}
    session_config(ZenohConfig(port=7001, user_config=user), listen=True)  # and Zenoh takes it


def test_a_lease_the_run_sets_yields_to_the_files():
    tree = overlay({"transport": {"link": {"tx": {"lease": 4321}}}}, 7001, listen=True, protocol="udp", lease_ms=1000)
    assert tree["transport"]["link"]["tx"]["lease"] == 4321 and tree["listen"]["endpoints"] == ["udp/127.0.0.1:7001"]
    tree = overlay({}, 7001, listen=True, protocol="udp", lease_ms=1000)
    assert tree["transport"]["link"]["tx"]["lease"] == 1000


@pytest.mark.parametrize("text, named", [
    (None, "no such file"),
    ("{ mode: 'peer', no_such_key: 1 }", "not a valid Zenoh config"),
    ("{ mode: 'peer',, }", "not JSON5"),
    ("[1, 2]", "expected a JSON5 object"),
    ("{ transport: { link: { tx: { lease: 'soon' } } } }", "not a valid Zenoh config"),
])
def test_a_file_zenoh_or_json5_refuses_is_named(tmp_path, text, named):
    path = tmp_path / "z.json5"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ValueError, match=named) as exc:
        read_user_config(path)
    assert str(path) in str(exc.value)


def test_a_json5_file_is_read_as_its_content(tmp_path):
    path = tmp_path / "z.json5"
    path.write_text("// comments, unquoted keys and trailing commas\n{ namespace: 'rig7', transport: { link: { tx: "
                    "{ lease: 4321, }, }, }, }\n")
    assert read_user_config(path) == {"namespace": "rig7", "transport": {"link": {"tx": {"lease": 4321}}}}
    json.dumps(read_user_config(path))  # it travels with the run as JSON


def _state(seq: int) -> State:
    return State(seq=seq, t_mono_ns=time.monotonic_ns(), t_sim_ns=seq, x=(0.0,) * 10, failsafe=False)


def test_both_ends_open_with_the_users_settings_in_effect():
    """A namespace set in the user's configuration acts on each end's session: a controller of
    the same namespace gets the plant's states, one connected to the same plant under another
    namespace gets none. (So a run flown with a namespace in --zenoh-config proves both ends
    opened their sessions with it.)"""
    port, rig = free_port(), f"t{uuid.uuid4().hex[:10]}"

    def link(role, namespace):
        return open_link(LinkConfig(kind="zenoh", rig=rig, zenoh=ZenohConfig(port=port, user_config={"namespace": namespace})),
                         role=role)

    plant = link("plant", "rig7")
    same, other = link("controller", "rig7"), link("controller", "elsewhere")
    try:
        t_end = time.monotonic() + 20
        while not (list(other._session.info.peers_zid()) and list(same._session.info.peers_zid())):
            assert time.monotonic() < t_end, "the controllers never connected to the plant"
            time.sleep(0.05)
        got, seq = 0, 0
        while got < 5 and time.monotonic() < t_end:
            plant.send(_state(seq))
            seq += 1
            got += same.recv(timeout_s=0.1) is not None
        assert got == 5
        assert other.recv(timeout_s=0.5) is None and other.counts["received"] == 0
    finally:
        for end in (plant, same, other):
            end.close()
