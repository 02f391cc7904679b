"""Two hosts on this machine for cross-host tests: two network namespaces made by the test,
joined by its own veth pair, with addresses from 10.254.0.0/24 on that veth only and no
default route. They are deleted at the end, also when the test fails; the test is skipped,
with the reason, where ``ip netns`` is not permitted."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import uuid
from dataclasses import dataclass

import pytest


@dataclass(frozen=True)
class Hosts:
    a: str  # the launcher's (and the plant's) namespace
    b: str  # the controller node's namespace
    addr_a: str = "10.254.0.1"
    addr_b: str = "10.254.0.2"
    veth_a: str = ""
    veth_b: str = ""

    def cmd(self, ns: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", ns, *argv]

    def link(self, up: bool) -> None:
        """Cut (or restore) the link between the two hosts, from host A's end."""
        _ip("-n", self.a, "link", "set", self.veth_a, "up" if up else "down")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@contextlib.contextmanager
def two_hosts():
    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("needs `ip netns` as root (network namespaces and a veth pair)")
    tag = uuid.uuid4().hex[:6]
    hosts = Hosts(a=f"hil-a-{tag}", b=f"hil-b-{tag}", veth_a=f"hva{tag}", veth_b=f"hvb{tag}")
    made: list[str] = []
    try:
        try:
            for ns in (hosts.a, hosts.b):
                _ip("netns", "add", ns)
                made.append(ns)
            _ip("link", "add", hosts.veth_a, "netns", hosts.a, "type", "veth", "peer", "name", hosts.veth_b,
                "netns", hosts.b)
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"cannot make network namespaces here: {exc.stderr.decode().strip()}")
        for ns, dev, addr in ((hosts.a, hosts.veth_a, hosts.addr_a), (hosts.b, hosts.veth_b, hosts.addr_b)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield hosts
    finally:
        for ns in made:  # deleting a namespace deletes its end of the veth, and so the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
