"""The session between a launcher and a node: pairing, then framed, authenticated messages.

A node (``hil node plant|controller``) is a long-lived process that flies the runs a
launcher sends it. The launcher meets it over one TCP connection, the *session*:

1. **Pairing.** Both hold the same pairing key (``hil key new FILE``, readable by its owner
   only). The node speaks first: ``hello`` with the session protocol's version
   (:data:`PROTOCOL`, raised whenever a message changes), the package's version, its role
   and a fresh random challenge. The launcher answers with its versions, its own challenge
   and ``proof = HMAC(key, "launcher" | node's challenge | launcher's challenge)``; the node
   checks it and answers with ``HMAC(key, "node" | ...)``. Neither the key nor anything it
   could be recovered from crosses the wire, and a recorded session replayed later fails,
   because each side's challenge is new every session.
2. **Messages.** Every frame after pairing is a 4-byte length, a JSON body and a 32-byte
   HMAC-SHA256 tag made with a key derived from the pairing key and both challenges, over
   the direction and the frame's number: a frame that was altered, replayed, reordered or
   sent in another session is refused, and the session ends.
3. **The run key travels under it.** Each run's own key (the one that binds the run's two
   ends: Zenoh MACs, keyed CAN CRCs) is sent wrapped (:meth:`Channel.wrap`): XORed with a
   pad drawn from the session key, and covered by the frame's tag.

Pairing authenticates; it does not hide the run's configuration or logs from someone who
can read the network. For that, Zenoh's TLS endpoints and an encrypted tunnel for the
session are the tools (docs/deploy.md).
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import json
import os
import socket
import stat
import struct
from dataclasses import dataclass
from pathlib import Path

from hil.config import ConfigError, RunConfig

PROTOCOL = 4  # the session protocol's version: raise it whenever a message changes
KEY_BYTES = 32
MAX_FRAME = 256 * 1024 * 1024  # a run's logs travel in frames; larger than any run's files
TAG = 32
CONNECT_TIMEOUT_S = 5.0  # an unreachable node is named well within 10 s


class SessionError(ConnectionError):
    """The session failed: refused pairing, a bad frame, or the other end went away."""


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hil-learned-control")
    except PackageNotFoundError:
        return "0+unknown"


# -- endpoints and keys ------------------------------------------------------------------
@dataclass(frozen=True)
class Endpoint:
    """``tcp/ADDR:PORT``: where a node listens (ADDR an IPv4 address, or a host name resolved
    to one when parsed)."""

    host: str
    port: int

    @classmethod
    def parse(cls, text: str, option: str, *, listen: bool = False) -> "Endpoint":
        """Refuses, with one line naming ``option``, the value and what was expected, anything
        but ``tcp/ADDR:PORT``: another scheme (``udp/``, ``tls/``, ``tcp://``), an IPv6 address
        (the run's links are IPv4), a host name that does not resolve, no port, a port out of
        range; a listening node must name its address (not a wildcard), a connection a port."""
        text = str(text)
        expected = "expected tcp/ADDR:PORT, e.g. tcp/10.0.0.2:7447"
        scheme, sep, rest = text.partition("/")
        if not sep:
            raise ConfigError(f"{option} {text!r}: no scheme; {expected}")
        if rest.startswith("/"):
            raise ConfigError(f"{option} {text!r}: one slash after the scheme, as Zenoh writes endpoints; {expected}")
        if scheme == "udp":
            raise ConfigError(f"{option} {text!r}: a node's session runs over TCP (for a UDP Zenoh link: "
                              f"--zenoh-protocol udp); {expected}")
        if scheme in ("tls", "quic", "ws", "unixsock-stream"):
            raise ConfigError(f"{option} {text!r}: a node's session is TCP, authenticated by the pairing key; for "
                              f"encryption put both hosts in a tunnel (docs/deploy.md); {expected}")
        if scheme != "tcp":
            raise ConfigError(f"{option} {text!r}: unknown scheme {scheme!r}; {expected}")
        if rest.startswith("[") or rest.count(":") > 1:
            raise ConfigError(f"{option} {text!r}: IPv6 is not supported (the run's links are IPv4); "
                              "expected tcp/ADDR:PORT with an IPv4 address or a host name")
        host, colon, port = rest.rpartition(":")
        if not colon:
            raise ConfigError(f"{option} {text!r}: no port; expected tcp/ADDR:PORT, e.g. tcp/{rest or '10.0.0.2'}:7447")
        if not host:
            raise ConfigError(f"{option} {text!r}: no address; {expected}")
        lowest = 0 if listen else 1
        if not port.isdigit() or not lowest <= int(port) <= 65535:
            raise ConfigError(f"{option} {text!r}: port {port!r}: expected {lowest}..65535"
                              + ("" if listen else " (the port the node printed: `listening on tcp/ADDR:PORT`)"))
        addr = _ipv4(host, option, text)
        if listen and addr.is_unspecified:
            raise ConfigError(f"{option} {text!r}: a node listens on the address you name, not on every interface")
        return cls(str(addr), int(port))

    @property
    def family(self) -> int:
        return socket.AF_INET

    def __str__(self) -> str:
        return f"tcp/{self.host}:{self.port}"


def _ipv4(host: str, option: str, text: str) -> ipaddress.IPv4Address:
    """``host`` as an IPv4 address: a literal one, or a host name this host resolves to one."""
    try:
        return ipaddress.IPv4Address(host)
    except ValueError:
        pass
    if not all(part and part.replace("-", "").isalnum() for part in host.split(".")) or host.replace(".", "").isdigit():
        raise ConfigError(f"{option} {text!r}: {host!r} is neither an IPv4 address nor a host name; "
                          "expected tcp/ADDR:PORT, e.g. tcp/10.0.0.2:7447")
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        why = exc.strerror if isinstance(exc, socket.gaierror) else str(exc)
        raise ConfigError(f"{option} {text!r}: host name {host!r} does not resolve ({why}); expected an IPv4 "
                          "address, or a name this host resolves (/etc/hosts, DNS)") from None
    return ipaddress.IPv4Address(infos[0][4][0])


def new_key(path: Path, *, force: bool = False) -> Path:
    """Write a new pairing key to ``path``, readable by its owner only."""
    path = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    fd = os.open(path, flags, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(os.urandom(KEY_BYTES).hex() + "\n")
    os.chmod(path, 0o600)
    return path


def read_key(path: str | Path, option: str = "--key") -> bytes:
    """The pairing key in ``path``; refused, naming ``option``, if it is missing, readable by
    others than its owner, or not a key ``hil key new`` wrote."""
    path = Path(path)
    try:
        st = path.stat()
        text = path.read_text().strip()
    except OSError as exc:
        raise ConfigError(f"{option} {str(path)!r}: cannot read it ({exc.strerror}); `hil key new FILE` makes one") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"{option} {str(path)!r}: is readable by others (mode {stat.S_IMODE(st.st_mode):o}); "
                          f"expected 600: chmod 600 {path}")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ConfigError(f"{option} {str(path)!r}: not a pairing key (expected {2 * KEY_BYTES} hex digits, "
                          "as `hil key new FILE` writes)")
    return key


# -- framing -----------------------------------------------------------------------------
def _recv_exact(sock: socket.socket, n: int) -> bytes:
    chunks, got = [], 0
    while got < n:
        chunk = sock.recv(min(n - got, 1 << 20))
        if not chunk:
            raise SessionError("the other end closed the session")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def _send_plain(sock: socket.socket, msg: dict) -> None:
    body = json.dumps(msg).encode()
    sock.sendall(struct.pack(">I", len(body)) + body)


def _recv_plain(sock: socket.socket) -> dict:
    (n,) = struct.unpack(">I", _recv_exact(sock, 4))
    if n > 64 * 1024:
        raise SessionError(f"a pairing message of {n} bytes: expected a small one")
    try:
        return json.loads(_recv_exact(sock, n))
    except ValueError:
        raise SessionError("a pairing message that is not JSON") from None


def _proof(key: bytes, who: bytes, first: bytes, second: bytes) -> str:
    return hmac.new(key, who + b"|" + first + b"|" + second, hashlib.sha256).hexdigest()


class Channel:
    """An authenticated session over ``sock`` (after :func:`pair_as_launcher` /
    :func:`pair_as_node`): :meth:`send` / :meth:`recv` JSON messages, each tagged."""

    def __init__(self, sock: socket.socket, session_key: bytes, side: str, peer: dict) -> None:
        self.sock = sock
        self._key = session_key
        self._out = b"L" if side == "launcher" else b"N"
        self._in = b"N" if side == "launcher" else b"L"
        self._sent = self._received = 0
        self._pad = 0
        self.peer = peer  # the other side's hello: role, versions, pid

    def _tag(self, direction: bytes, n: int, body: bytes) -> bytes:
        return hmac.new(self._key, direction + struct.pack(">Q", n) + body, hashlib.sha256).digest()

    def send(self, msg: dict) -> None:
        body = json.dumps(msg, default=str).encode()
        if len(body) > MAX_FRAME:
            raise SessionError(f"a message of {len(body)} bytes: larger than a session frame ({MAX_FRAME})")
        tag = self._tag(self._out, self._sent, body)
        self._sent += 1
        self.sock.sendall(struct.pack(">I", len(body)) + body + tag)

    def recv(self, timeout_s: float | None = None) -> dict | None:
        """The next message; None if none came within ``timeout_s`` (None: wait for one).
        Raises :class:`SessionError` if the session ended or a frame fails its tag."""
        self.sock.settimeout(timeout_s)
        try:
            head = self.sock.recv(4, socket.MSG_PEEK)
        except (socket.timeout, BlockingIOError):
            return None
        except OSError as exc:
            raise SessionError(f"the session failed ({exc})") from None
        finally:
            self.sock.settimeout(None)
        if not head:
            raise SessionError("the other end closed the session")
        (n,) = struct.unpack(">I", _recv_exact(self.sock, 4))
        if n > MAX_FRAME:
            raise SessionError(f"a frame of {n} bytes: larger than a session frame")
        body = _recv_exact(self.sock, n)
        tag = _recv_exact(self.sock, TAG)
        if not hmac.compare_digest(tag, self._tag(self._in, self._received, body)):
            raise SessionError("a frame failed its tag (altered, replayed or from another session)")
        self._received += 1
        return json.loads(body)

    def wrap(self, secret: bytes) -> str:
        """``secret`` (a run key) as it travels in a message: XORed with a pad from the session key."""
        pad = hmac.new(self._key, b"pad" + self._out + struct.pack(">Q", self._pad), hashlib.sha256).digest()
        self._pad += 1
        if len(secret) > len(pad):
            raise ValueError("a wrapped secret is at most 32 bytes")
        return bytes(a ^ b for a, b in zip(secret, pad)).hex() + f":{self._pad - 1}"

    def unwrap(self, text: str) -> bytes:
        data, _, n = text.partition(":")
        pad = hmac.new(self._key, b"pad" + self._in + struct.pack(">Q", int(n)), hashlib.sha256).digest()
        return bytes(a ^ b for a, b in zip(bytes.fromhex(data), pad))

    def close(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


def _hello(role: str, challenge: bytes) -> dict:
    return {"hello": role, "protocol": PROTOCOL, "package": package_version(), "challenge": challenge.hex(),
            "pid": os.getpid()}


def _session_key(key: bytes, node_challenge: bytes, launcher_challenge: bytes) -> bytes:
    return hmac.new(key, b"session|" + node_challenge + b"|" + launcher_challenge, hashlib.sha256).digest()


def _versions_match(mine: dict, theirs: dict, who: str) -> str | None:
    for field in ("protocol", "package"):
        if theirs.get(field) != mine.get(field):
            return (f"{who} speaks {field} {theirs.get(field)!r}, this one {mine.get(field)!r}: "
                    "install the same version of hil-learned-control on both hosts")
    return None


def pair_as_node(sock: socket.socket, key: bytes, role: str, *, busy: str | None = None) -> Channel:
    """The node's side of pairing on an accepted connection. Raises :class:`SessionError`
    naming why the launcher was refused (the node logs it and keeps serving)."""
    sock.settimeout(CONNECT_TIMEOUT_S)
    challenge = os.urandom(16)
    mine = _hello(role, challenge)
    _send_plain(sock, dict(mine, busy=busy))
    if busy:
        raise SessionError(f"refused a launcher: busy with {busy}")
    theirs = _recv_plain(sock)
    mismatch = _versions_match(mine, theirs, "the launcher")
    if mismatch:
        _send_plain(sock, {"refused": mismatch})
        raise SessionError(f"refused a launcher: {mismatch}")
    try:
        theirs_challenge = bytes.fromhex(theirs["challenge"])
        proof = theirs["proof"]
    except (KeyError, ValueError, TypeError):
        raise SessionError("refused a launcher: its hello is not one") from None
    if len(theirs_challenge) != 16 or not hmac.compare_digest(str(proof), _proof(key, b"launcher", challenge, theirs_challenge)):
        _send_plain(sock, {"refused": "the launcher does not hold this node's pairing key"})
        raise SessionError("refused a launcher: it does not hold the pairing key")
    _send_plain(sock, {"proof": _proof(key, b"node", theirs_challenge, challenge)})
    sock.settimeout(None)
    return Channel(sock, _session_key(key, challenge, theirs_challenge), "node", theirs)


def pair_as_launcher(sock: socket.socket, key: bytes, endpoint: str) -> Channel:
    """The launcher's side of pairing on a connected socket. Raises :class:`SessionError`
    with one line naming the node and why."""
    sock.settimeout(CONNECT_TIMEOUT_S)
    try:
        theirs = _recv_plain(sock)
        if "hello" not in theirs:
            raise SessionError(f"the node at {endpoint} did not say hello: is it a hil node?")
        mine = _hello("launcher", os.urandom(16))
        if theirs.get("busy"):
            raise SessionError(f"the {theirs['hello']} node at {endpoint} is busy with {theirs['busy']}")
        mismatch = _versions_match(mine, theirs, f"the node at {endpoint}")
        if mismatch:
            raise SessionError(mismatch)
        node_challenge = bytes.fromhex(theirs["challenge"])
        challenge = bytes.fromhex(mine["challenge"])
        _send_plain(sock, dict(mine, proof=_proof(key, b"launcher", node_challenge, challenge)))
        answer = _recv_plain(sock)
    except socket.timeout:
        raise SessionError(f"the node at {endpoint} did not answer within {CONNECT_TIMEOUT_S:.0f} s") from None
    except (KeyError, ValueError, TypeError):
        raise SessionError(f"the node at {endpoint} sent a hello that is not one: is it a hil node?") from None
    if "refused" in answer:
        raise SessionError(f"the node at {endpoint} refused this launcher: {answer['refused']}")
    if not hmac.compare_digest(str(answer.get("proof")), _proof(key, b"node", challenge, node_challenge)):
        raise SessionError(f"the node at {endpoint} does not hold this pairing key")
    sock.settimeout(None)
    return Channel(sock, _session_key(key, node_challenge, challenge), "launcher", theirs)


def connect(endpoint: Endpoint, key: bytes, timeout_s: float = CONNECT_TIMEOUT_S) -> Channel:
    """A paired session with the node at ``endpoint``; :class:`SessionError` naming it otherwise."""
    try:
        sock = socket.create_connection((endpoint.host, endpoint.port), timeout=timeout_s)
    except OSError as exc:
        raise SessionError(f"no node at {endpoint}: {exc.strerror or exc}") from None
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    try:
        return pair_as_launcher(sock, key, str(endpoint))
    except BaseException:
        sock.close()
        raise


class Ends:
    """Where a run's two ends are: ``controller_at`` / ``plant_at`` (``tcp/ADDR:PORT``, with
    ``key_file``), None for a node the launcher starts on this host."""

    def __init__(self, controller_at: str | None = None, plant_at: str | None = None, key_file: str | None = None) -> None:
        self.at = {"controller": controller_at, "plant": plant_at}
        self.endpoints = {role: Endpoint.parse(a, f"--{role}-at") if a is not None else None for role, a in self.at.items()}
        self.key = None
        self.key_file = key_file
        if any(self.at.values()):
            if not key_file:
                raise ConfigError("--key: a remote end needs the pairing key file its node was started with")
            self.key = read_key(key_file)

    @classmethod
    def of(cls, cfg: RunConfig) -> "Ends":
        return cls(cfg.controller_at, cfg.plant_at, cfg.key_file)

    @property
    def remote(self) -> bool:
        return any(self.at.values())

    def __eq__(self, other) -> bool:
        return isinstance(other, Ends) and self.at == other.at and self.key == other.key
