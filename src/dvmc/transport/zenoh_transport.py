"""A :class:`~dvmc.transport.base.Transport` over Zenoh: the same interface as the in-process bus.

Each :class:`ZenohTransport` owns one Zenoh session. A topic ``T`` is the Zenoh key
``<key_prefix>/<run_id>/T`` (``dvmc/default/state/robot/2`` by default) and its payload is one
:func:`~dvmc.transport.codec.encode` frame; nothing else travels with it (no attachment, no
Zenoh encoding). :meth:`ZenohTransport.subscribe` on prefix ``P`` declares one Zenoh subscriber
on ``<key_prefix>/<run_id>/P/**``; in Zenoh ``**`` matches zero or more chunks, so this receives
``P`` itself and every ``P/...`` but not ``P...`` (``state/robot`` gets ``state/robot/1``, not
``state/robots``), exactly :func:`~dvmc.transport.base.topic_matches`. The empty prefix
subscribes to ``<key_prefix>/<run_id>/**``.

Reception never runs Python on Zenoh's threads: each subscription's samples are queued by
Zenoh itself in a native ring channel (no GIL needed, so a busy control loop cannot delay
them), and :meth:`ZenohSubscription.drain` pops and decodes them on the caller's thread, in
arrival order. (A Python callback would have to win the GIL from the agent's loop for every
sample; with a busy loop that costs up to the interpreter's 5 ms switch interval per message,
which ``benchmarks/bench_zenoh_latency.py`` showed.) A payload
:func:`~dvmc.transport.codec.decode` refuses (garbage, truncated, wrong schema version,
NaN...) is dropped and counted in :attr:`ZenohStats.dropped_malformed`; the first such drop per
``(key, reason)`` logs one warning, repeats are counted and summarised at most once per
``warn_interval_s``. ``drain`` never raises because of what arrived.

Echo: with ``echo=False`` (the default, like :class:`~dvmc.transport.inprocess.InProcessBus`)
publishers are declared with ``allowed_destination=Locality.REMOTE`` and subscribers with
``allowed_origin=Locality.REMOTE``, so a transport never receives what it published itself
(Zenoh would otherwise deliver a session's own puts to its own matching subscribers). Other
transports in the same OS process have their own sessions and are remote to each other.

Ports: Zenoh 1.x cannot report the port it bound for a ``...:0`` listen endpoint. So before
opening the session, every listen endpoint ``tcp/<loopback>:0`` or ``udp/<loopback>:0``
(``127.x.x.x``, ``localhost``, ``[::1]``) is replaced by a free port picked by binding a socket
to ``<host>:0``, reading the port and closing the socket; if the port is taken in the short
window before Zenoh binds it, the open is retried with a new port.
:attr:`ZenohTransport.listen_endpoints` reports the endpoints actually used, for others to
``connect`` to. Port 0 on any other host is passed to Zenoh unchanged (and cannot be reported).

Key expressions, the frame, the defaults and multi-machine use are documented in
``docs/transport.md``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import ipaddress
import json
import logging
import re
import socket
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from dvmc.errors import ConfigError, MessageError, check_int, check_keys, check_positive
from dvmc.interest import topic_category
from dvmc.messages import Hello, Message
from dvmc.transport.base import (
    TransportError,
    check_message,
    topic_matches,
    validate_prefix,
    validate_topic,
)
from dvmc.transport.codec import decode, encode

__all__ = ["ZenohConfig", "ZenohStats", "ZenohSubscription", "ZenohTransport"]

logger = logging.getLogger(__name__)

_MODES = ("peer", "client")
_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial")
_ENDPOINT_RE = re.compile(r"^(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^\s#?]+)(?P<rest>[#?]\S*)?$")
_HOST_PORT_RE = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.]+\]|[^\[\]:/]+):(?P<port>\d{1,5})$")
_LOOPBACK_NAMES = frozenset({"localhost"})
_OPEN_ATTEMPTS = 5
_MAX_WARN_KEYS = 4096
_PUT = zenoh.SampleKind.PUT


def _check_no_verbatim(topic: str) -> str:
    """``topic`` unless a chunk starts with ``@`` (Zenoh verbatim chunks escape ``**``)."""
    if topic.startswith("@") or "/@" in topic:
        raise MessageError(
            f"topic {topic!r:.60}: a chunk starting with '@' is a Zenoh verbatim chunk, "
            "which prefix subscriptions would not receive"
        )
    return topic


def _check_endpoint(field: str, value: object) -> str:
    """Return ``value`` if it looks like a Zenoh endpoint ``<proto>/<address>``, else raise."""
    if not isinstance(value, str):
        raise ConfigError(field, value, "must be an endpoint string like 'tcp/127.0.0.1:7447'")
    m = _ENDPOINT_RE.match(value)
    if m is None or m["proto"] not in _PROTOCOLS:
        raise ConfigError(
            field, value,
            f"must be '<protocol>/<address>' with protocol one of {', '.join(_PROTOCOLS)}",
        )
    if m["proto"] in ("tcp", "udp", "tls", "quic", "ws"):
        hp = _HOST_PORT_RE.match(m["addr"])
        if hp is None or int(hp["port"]) > 65535:
            raise ConfigError(field, value, "must have the form '<protocol>/<host>:<port>'")
    return value


def _endpoint_tuple(field: str, value: object) -> tuple[str, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Iterable):
        raise ConfigError(field, value, "must be a sequence of endpoint strings")
    return tuple(_check_endpoint(f"{field}[{i}]", e) for i, e in enumerate(value))


def _is_loopback_host(host: str) -> bool:
    if host in _LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _free_port(proto: str, host: str) -> int:
    """A port free on ``host`` right now (bind ``host:0``, read the port, close)."""
    bare = host.strip("[]")
    family = socket.AF_INET6 if ":" in bare else socket.AF_INET
    kind = socket.SOCK_DGRAM if proto == "udp" else socket.SOCK_STREAM
    with socket.socket(family, kind) as s:
        s.bind(("127.0.0.1" if bare == "localhost" else bare, 0))
        return int(s.getsockname()[1])


def _check_identity(key: str, msg: Message) -> None:
    """With security on: a message naming a robot must be on that robot's key, and a
    :class:`Hello` on its participant's key ``…/runtime/hello/<name>`` (the key is what the
    access control authenticates)."""
    if isinstance(msg, Hello):
        if not key.endswith(f"/{msg.name}"):
            raise MessageError(f"hello of {msg.name} on another participant's key ({key})")
        return
    rid = getattr(msg, "robot_id", None)
    if rid is None:
        return
    last = key.rsplit("/", 1)[-1]
    if last.isdigit() and int(last) != rid:
        raise MessageError(f"robot_id {rid} on another robot's key (…/{last})")


def _resolve_port_zero(endpoint: str) -> str:
    """``endpoint`` with a loopback ``:0`` tcp/udp port replaced by a free port; else unchanged."""
    m = _ENDPOINT_RE.match(endpoint)
    if m is None or m["proto"] not in ("tcp", "udp", "tls"):
        return endpoint
    hp = _HOST_PORT_RE.match(m["addr"])
    if hp is None or int(hp["port"]) != 0 or not _is_loopback_host(hp["host"]):
        return endpoint
    port = _free_port(m["proto"], hp["host"])
    return f"{m['proto']}/{hp['host']}:{port}{m['rest'] or ''}"


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """How a :class:`ZenohTransport` joins the Zenoh network. Validated on construction.

    Parameters
    ----------
    mode:
        ``"peer"`` (default: sessions connect to each other directly) or ``"client"`` (the
        session connects to a router / peer in ``connect`` or ``router`` and does not listen).
    listen:
        Endpoints a peer listens on; default ``("tcp/127.0.0.1:0",)``, a free loopback port
        (see the module docstring). Ignored in client mode.
    connect:
        Endpoints to connect to, e.g. another peer's :attr:`ZenohTransport.listen_endpoints`.
    multicast_scouting:
        Zenoh's UDP multicast discovery; off by default (it would send datagrams on every
        interface). With it off, peers find each other only through ``connect`` and gossip.
    gossip:
        Zenoh's gossip scouting over already-open sessions (default on): peers that connected to
        a common peer learn each other's *listen* locators and link directly, which
        ``mode="peer"`` needs for a full mesh. It sends nothing to new addresses except the
        locators peers listen on (all loopback with the default ``listen``).
    router:
        Connect endpoint of a ``zenohd`` router for multi-machine runs (``tcp/10.0.0.5:7447``);
        added to ``connect``. Use with ``mode="client"`` or ``"peer"``.
    key_prefix:
        First chunk(s) of every key (default ``"dvmc"``); a valid topic (``/``-separated).
    run_id:
        One key chunk isolating one run from others on the same network (default
        ``"default"``).
    queue_maxlen:
        Capacity of each subscription's ring channel; when full the *oldest* sample is
        discarded (not counted: Zenoh does not report it).
    express:
        Zenoh's ``express`` flag: never batch a publication with others (default off). Zenoh
        batches only under back-pressure, so express buys little latency on an idle link, but
        each express message takes a whole slot of the link's small transmit queue (2 batches
        per priority by default), so a burst from a CPU-starved process overflows it and
        ``DROP`` topics lose messages (seen with parallel test runs).
    lossless_prefixes:
        Topic prefixes published with ``CongestionControl.BLOCK`` (a full link queue blocks the
        publisher instead of dropping); default ``("claim", "negotiation")``, the low-rate
        messages the protocol cannot lose; ``""`` makes every topic lossless. Every other
        topic uses ``DROP`` (streams where a newer sample supersedes a lost one): a put waits
        at most ``transport/link/tx/queue/congestion_control/drop/wait_before_drop`` (1 ms by
        default) for room in the transmit queue, then the message is dropped.
    warn_interval_s:
        Minimum interval between two warnings for the same ``(key, reason)`` of dropped
        malformed payloads.
    security:
        A :class:`dvmc.transport.tls.Security` (TLS identity + the run's access control), or
        None (default: plain TCP on loopback). With it every endpoint must be ``tls/...``,
        sessions authenticate each other (mutual TLS), every session refuses puts its
        identity may not make, and a message whose ``robot_id`` differs from its key's
        trailing id (a ``Hello`` whose name is not its key's) is dropped as malformed.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    router: str | None = None
    key_prefix: str = "dvmc"
    run_id: str = "default"
    queue_maxlen: int = 65536
    express: bool = False
    lossless_prefixes: tuple[str, ...] = ("claim", "negotiation")
    warn_interval_s: float = 10.0
    security: Any = None

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise ConfigError("mode", self.mode, f"must be one of {', '.join(_MODES)}")
        object.__setattr__(self, "listen", _endpoint_tuple("listen", self.listen))
        object.__setattr__(self, "connect", _endpoint_tuple("connect", self.connect))
        for name in ("multicast_scouting", "gossip", "express"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, getattr(self, name), "must be a bool")
        if self.router is not None:
            _check_endpoint("router", self.router)
        if self.mode == "peer" and not self.listen and not self.connect_endpoints:
            raise ConfigError("listen", self.listen, "and connect/router are all empty (a peer "
                              "with neither can reach nobody)")
        if self.mode == "client" and not self.connect_endpoints:
            raise ConfigError("connect", self.connect,
                              "must not be empty in client mode (or set router)")
        try:
            _check_no_verbatim(validate_topic(self.key_prefix))
        except MessageError:
            raise ConfigError(
                "key_prefix", self.key_prefix, "must be a valid topic like 'dvmc' or 'lab/dvmc'"
            ) from None
        try:
            _check_no_verbatim(validate_topic(self.run_id))
        except MessageError:
            raise ConfigError("run_id", self.run_id, "must be one key chunk like 'run-3'") from None
        if "/" in self.run_id:
            raise ConfigError("run_id", self.run_id, "must be one key chunk (no '/')")
        object.__setattr__(
            self, "queue_maxlen", check_int("queue_maxlen", self.queue_maxlen, minimum=1)
        )
        lp = self.lossless_prefixes
        if isinstance(lp, str | bytes) or not isinstance(lp, Iterable):
            raise ConfigError("lossless_prefixes", lp, "must be a sequence of topic prefixes")
        lp = tuple(lp)
        for p in lp:
            try:
                validate_prefix(p)
            except MessageError:
                raise ConfigError(
                    "lossless_prefixes", p, "must be a valid topic prefix ('' = every topic)"
                ) from None
        object.__setattr__(self, "lossless_prefixes", lp)
        object.__setattr__(
            self, "warn_interval_s",
            check_positive("warn_interval_s", self.warn_interval_s, allow_zero=True),
        )
        if self.security is not None:
            for name in ("listen", "connect"):
                for ep in getattr(self, name):
                    if not ep.startswith("tls/"):
                        raise ConfigError(name, ep, "must be a tls/ endpoint with security on")
            if self.router is not None and not self.router.startswith("tls/"):
                raise ConfigError("router", self.router, "must be a tls/ endpoint with security")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> ZenohConfig:
        """Build a config from a mapping (e.g. a TOML ``[zenoh]`` table); unknown keys raise."""
        if not isinstance(data, Mapping):
            raise ConfigError("zenoh", data, "must be a table")
        check_keys("zenoh", data, (f.name for f in dataclasses.fields(cls)))
        return cls(**dict(data))

    @property
    def namespace(self) -> str:
        """``<key_prefix>/<run_id>``: the key every topic of this run is under."""
        return f"{self.key_prefix}/{self.run_id}"

    @property
    def connect_endpoints(self) -> tuple[str, ...]:
        """``connect`` plus ``router`` (if set), without duplicates."""
        eps = list(self.connect)
        if self.router is not None and self.router not in eps:
            eps.append(self.router)
        return tuple(eps)

    def key(self, topic: str) -> str:
        """The Zenoh key of ``topic``: ``<key_prefix>/<run_id>/<topic>``.

        Raises :class:`~dvmc.errors.MessageError` for an invalid topic, including one with a
        chunk starting with ``@`` (a Zenoh *verbatim* chunk, which ``**`` does not match).
        """
        return f"{self.namespace}/{_check_no_verbatim(validate_topic(topic))}"

    def subscription_key(self, prefix: str) -> str:
        """The Zenoh key expression a subscription to ``prefix`` declares (``.../<prefix>/**``)."""
        prefix = _check_no_verbatim(validate_prefix(prefix))
        return f"{self.namespace}/{prefix}/**" if prefix else f"{self.namespace}/**"

    def with_free_ports(self) -> ZenohConfig:
        """A copy whose loopback ``tcp``/``udp`` ``:0`` listen endpoints name a free port."""
        return dataclasses.replace(self, listen=tuple(_resolve_port_zero(e) for e in self.listen))

    def to_zenoh_config(self) -> zenoh.Config:
        """The ``zenoh.Config`` of this configuration (endpoints exactly as given).

        Sets ``mode``, ``listen/endpoints`` (peer mode only), ``connect/endpoints``,
        ``scouting/multicast/enabled`` and ``scouting/gossip/enabled``; every other key keeps
        Zenoh's default (admin space off, no plugins). Port 0 is *not* resolved here; see
        :meth:`with_free_ports`.
        """
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen) if self.mode == "peer"
                                                        else []))
        cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect_endpoints)))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        cfg.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip))
        if self.security is not None:
            from dvmc.transport.tls import insert_security

            insert_security(cfg, self.security)
        return cfg


@dataclass(frozen=True, slots=True)
class ZenohStats:
    """Counters of one :class:`ZenohTransport` since it was opened.

    ``received`` and ``dropped_malformed`` are counted when a subscription is drained, per
    subscription (a sample matching two subscriptions counts twice), like the in-process
    bus's deliveries. Samples a full ring channel discarded are not counted (Zenoh does not
    report them).
    """

    published: int          # successful publish() and publish_raw() calls
    received: int           # valid messages returned by drain()
    dropped_malformed: int  # payloads decode() refused (or non-PUT samples)


class _WarnLimiter:
    """One warning per ``(key, reason)``, then at most one summary per ``interval_s``."""

    __slots__ = ("_interval", "_seen", "_lock")

    def __init__(self, interval_s: float) -> None:
        self._interval = interval_s
        self._seen: dict[tuple[str, str], list[float | int]] = {}  # -> [last_logged, suppressed]
        self._lock = threading.Lock()

    @staticmethod
    def reason_of(exc: BaseException) -> str:
        """The error text with numbers and quoted content blanked, so repeats share a reason."""
        text = re.sub(r"b?'(?:[^'\\]|\\.)*'|\"(?:[^\"\\]|\\.)*\"|\d+", "…", str(exc))
        return text[:120]

    def warn(self, name: str, key: str, reason: str) -> None:
        now = time.monotonic()
        with self._lock:
            slot = (key, reason)
            if slot not in self._seen and len(self._seen) >= _MAX_WARN_KEYS:
                slot = ("<other keys>", "<any reason>")  # bounded memory whatever arrives
            entry = self._seen.get(slot)
            if entry is None:
                self._seen[slot] = [now, 0]
                repeats = 0
            elif now - entry[0] >= self._interval:
                repeats = int(entry[1]) + 1  # the suppressed ones and this one
                entry[0], entry[1] = now, 0
            else:
                entry[1] += 1
                return
        if repeats == 0:
            logger.warning("zenoh %r: dropped malformed payload on %s: %s", name, slot[0], slot[1])
        else:
            logger.warning(
                "zenoh %r: dropped malformed payload on %s: %s (%d drops since the last warning)",
                name, slot[0], slot[1], repeats,
            )


class ZenohSubscription:
    """Messages received under one prefix, queued until drained. Made by ``subscribe``.

    The queue is a Zenoh-native ring channel (:class:`zenoh.handlers.RingChannel`): Zenoh's
    network thread pushes raw samples into it without taking the GIL, and :meth:`drain`
    decodes them on the caller's thread. When the channel holds ``queue_maxlen`` samples the
    oldest is discarded (silently: Zenoh does not report it).
    """

    __slots__ = ("_transport", "_prefix", "_key_expr", "_lock", "_closed", "_subscriber",
                 "_try_recv", "_category")

    def __init__(self, transport: ZenohTransport, prefix: str, key_expr: str) -> None:
        self._transport = transport
        self._prefix = prefix
        self._key_expr = key_expr
        self._lock = threading.Lock()  # one drain at a time; close waits for a running drain
        self._closed = False
        self._subscriber: Any = None
        self._try_recv: Any = None
        self._category = topic_category(prefix)

    @property
    def prefix(self) -> str:
        return self._prefix

    @property
    def key_expr(self) -> str:
        """The Zenoh key expression this subscription is declared on."""
        return self._key_expr

    @property
    def closed(self) -> bool:
        return self._closed

    def drain(self) -> list[Message]:
        """Return every message received since the last drain, in arrival order; never blocks
        (except behind a concurrent drain of the same subscription) and never raises.

        Payloads :func:`~dvmc.transport.codec.decode` refuses are dropped, counted and logged
        (rate-limited) here.
        """
        out: list[Message] = []
        with self._lock:
            if self._closed:
                return out
            recv = self._try_recv
            t = self._transport
            bind_ids = t.config.security is not None
            malformed: list[tuple[str, str]] = []
            while True:
                try:
                    sample = recv()
                except Exception as exc:  # zenoh.ZError once the session is gone; never raise
                    if not self._closed and not t.closed:
                        malformed.append(("?", f"receive failed: {type(exc).__name__}"))
                    break
                if sample is None:
                    break
                try:
                    if sample.kind != _PUT:
                        raise MessageError("not a PUT sample")
                    msg = decode(sample.payload.to_bytes())
                    if bind_ids:
                        _check_identity(str(sample.key_expr), msg)
                    out.append(msg)
                except MessageError as exc:
                    malformed.append((str(sample.key_expr), _WarnLimiter.reason_of(exc)))
                except Exception as exc:  # defensive: drain never raises on received data
                    malformed.append(
                        (str(sample.key_expr), f"internal error {type(exc).__name__}: {exc}"[:120])
                    )
        t._count_received(len(out), malformed, self._category)
        return out

    def close(self) -> None:
        """Undeclare the Zenoh subscriber and discard anything queued. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            sub, self._subscriber, self._try_recv = self._subscriber, None, None
        if sub is not None:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        self._transport._forget(self)

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"ZenohSubscription({self._transport.name!r}, {self._prefix!r}, {state})"


class ZenohTransport:
    """One agent's :class:`~dvmc.transport.base.Transport` over its own Zenoh session.

    Parameters
    ----------
    name:
        Endpoint name, for logs.
    config:
        :class:`ZenohConfig`; the default is a loopback peer listening on a free port with
        multicast scouting off.
    echo:
        Deliver this transport's own publications to its own subscriptions (default off).

    Raises :class:`~dvmc.transport.base.TransportError` if the session cannot be opened.
    """

    def __init__(
        self, name: str, config: ZenohConfig | None = None, *, echo: bool = False
    ) -> None:
        if not isinstance(name, str) or not name:
            raise ConfigError("name", name, "must be a non-empty string")
        if config is None:
            config = ZenohConfig()
        if not isinstance(config, ZenohConfig):
            raise ConfigError("config", config, "must be a ZenohConfig")
        if not isinstance(echo, bool):
            raise ConfigError("echo", echo, "must be a bool")
        self._name = name
        self._echo = echo
        self._closed = False
        self._lock = threading.Lock()          # publishers, subscriptions, close
        self._stats_lock = threading.Lock()
        self._published = 0
        self._received = 0
        self._malformed = 0
        self._by_topic: dict[str, int] = {}
        self._publishers: dict[str, Any] = {}
        self._subscriptions: list[ZenohSubscription] = []
        self._warn = _WarnLimiter(config.warn_interval_s)
        self._locality = zenoh.Locality.ANY if echo else zenoh.Locality.REMOTE
        self._session, self._config = self._open(config)
        logger.debug(
            "zenoh %r opened: zid %s, mode %s, listen %s, connect %s",
            name, self.zid, self._config.mode, self.listen_endpoints,
            self._config.connect_endpoints,
        )

    @staticmethod
    def _open(config: ZenohConfig) -> tuple[zenoh.Session, ZenohConfig]:
        last: Exception | None = None
        for _ in range(_OPEN_ATTEMPTS):
            resolved = config.with_free_ports()
            try:
                return zenoh.open(resolved.to_zenoh_config()), resolved
            except zenoh.ZError as exc:  # e.g. the picked port was taken meanwhile
                last = exc
                if resolved.listen == config.listen:
                    break  # nothing was picked: retrying cannot help
        raise TransportError(f"cannot open a zenoh session: {last}") from last

    # ---------------------------------------------------------------- properties

    @property
    def name(self) -> str:
        return self._name

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def echo(self) -> bool:
        return self._echo

    @property
    def config(self) -> ZenohConfig:
        """The configuration in use (listen ports resolved)."""
        return self._config

    @property
    def listen_endpoints(self) -> tuple[str, ...]:
        """The endpoints this session listens on (``()`` in client mode): give them to
        another transport's ``ZenohConfig(connect=...)``."""
        return self._config.listen if self._config.mode == "peer" else ()

    @property
    def zid(self) -> str:
        """This session's Zenoh id (hex)."""
        return str(self._session.zid())

    @property
    def stats(self) -> ZenohStats:
        with self._stats_lock:
            return ZenohStats(self._published, self._received, self._malformed)

    @property
    def received_by_topic(self) -> dict[str, int]:
        """Valid messages drained, by topic category (the subscription prefix without a
        trailing id: ``state/robot``, ``claim``, ``clock``, ...), as the in-process bus."""
        with self._stats_lock:
            return dict(self._by_topic)

    def peers(self) -> list[str]:
        """Zenoh ids of the peers and routers this session is connected to now."""
        if self._closed:
            return []
        info = self._session.info
        return [str(z) for z in (*info.peers_zid(), *info.routers_zid())]

    # ---------------------------------------------------------------- Transport protocol

    def publish(self, topic: str, msg: Message) -> None:
        """Encode ``msg`` and put it on ``<key_prefix>/<run_id>/<topic>``.

        Raises :class:`~dvmc.errors.MessageError` for an invalid topic or a non-message,
        :class:`~dvmc.transport.base.TransportError` if closed or if Zenoh refuses the put.
        """
        if self._closed:
            raise TransportError(f"zenoh transport {self._name!r} is closed")
        publisher = self._publisher(topic)
        self._put(publisher, encode(check_message(msg)))

    def publish_raw(self, topic: str, data: bytes) -> None:
        """Put ``data`` as-is on ``topic``'s key (for tests: inject malformed payloads)."""
        if self._closed:
            raise TransportError(f"zenoh transport {self._name!r} is closed")
        if not isinstance(data, bytes | bytearray | memoryview):
            raise MessageError(f"publish_raw: expected bytes, got {type(data).__name__}")
        self._put(self._publisher(topic), bytes(data))

    def subscribe(
        self, topic_prefix: str, *, queue_maxlen: int | None = None
    ) -> ZenohSubscription:
        """Open a subscription to every later message on a topic under ``topic_prefix``.

        ``queue_maxlen`` overrides the config's ring-channel capacity for this subscription
        (e.g. ``1`` keeps only the latest sample). Zenoh propagates the declaration to remote
        publishers asynchronously: messages put before it reached them are not delivered (see
        :meth:`wait_for_subscribers`).
        """
        if self._closed:
            raise TransportError(f"zenoh transport {self._name!r} is closed")
        capacity = self._config.queue_maxlen if queue_maxlen is None else check_int(
            "queue_maxlen", queue_maxlen, minimum=1
        )
        key_expr = self._config.subscription_key(topic_prefix)
        sub = ZenohSubscription(self, topic_prefix, key_expr)
        with self._lock:
            if self._closed:
                raise TransportError(f"zenoh transport {self._name!r} is closed")
            try:
                sub._subscriber = self._session.declare_subscriber(
                    key_expr,
                    zenoh.handlers.RingChannel(capacity),
                    allowed_origin=self._locality,
                )
            except zenoh.ZError as exc:
                raise TransportError(f"cannot subscribe to {key_expr!r}: {exc}") from exc
            sub._try_recv = sub._subscriber.try_recv
            self._subscriptions.append(sub)
        return sub

    def close(self) -> None:
        """Close every subscription, undeclare publishers and close the session. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            subs, self._subscriptions = self._subscriptions, []
            pubs, self._publishers = self._publishers, {}
        for sub in subs:
            sub.close()
        for pub in pubs.values():
            with contextlib.suppress(zenoh.ZError):
                pub.undeclare()
        with contextlib.suppress(zenoh.ZError):
            self._session.close()
        logger.debug("zenoh %r closed (%s)", self._name, self.stats)

    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ---------------------------------------------------------------- synchronisation helpers

    def wait_for_peers(self, n: int = 1, timeout_s: float = 5.0) -> bool:
        """Poll until at least ``n`` peers/routers are connected or ``timeout_s`` passed."""
        deadline = time.monotonic() + check_positive("timeout_s", timeout_s, allow_zero=True)
        while True:
            if len(self.peers()) >= n:
                return True
            if self._closed or time.monotonic() >= deadline:
                return False
            time.sleep(0.002)

    def wait_for_subscribers(self, topic: str, timeout_s: float = 5.0) -> bool:
        """Poll until a subscriber matching ``topic`` is known to this session's publisher
        (with ``echo=False`` only remote ones count) or ``timeout_s`` passed.

        "Known" means a subscription declared elsewhere has reached this session; the message
        after it is routed to that subscriber.
        """
        deadline = time.monotonic() + check_positive("timeout_s", timeout_s, allow_zero=True)
        if self._closed:
            return False
        publisher = self._publisher(topic)
        while True:
            try:
                status = publisher.matching_status
            except zenoh.ZError:
                return False
            if bool(getattr(status, "matching", status)):
                return True
            if self._closed or time.monotonic() >= deadline:
                return False
            time.sleep(0.002)

    # ---------------------------------------------------------------- internals

    def _publisher(self, topic: str) -> Any:
        pub = self._publishers.get(topic)
        if pub is not None:
            return pub
        key = self._config.key(topic)  # validates the topic (MessageError)
        lossless = any(topic_matches(p, topic) for p in self._config.lossless_prefixes)
        with self._lock:
            if self._closed:
                raise TransportError(f"zenoh transport {self._name!r} is closed")
            pub = self._publishers.get(topic)
            if pub is None:
                try:
                    pub = self._session.declare_publisher(
                        key,
                        congestion_control=(
                            zenoh.CongestionControl.BLOCK if lossless
                            else zenoh.CongestionControl.DROP
                        ),
                        express=self._config.express,
                        allowed_destination=self._locality,
                    )
                except zenoh.ZError as exc:
                    raise TransportError(f"cannot declare a publisher on {key!r}: {exc}") from exc
                self._publishers[topic] = pub
        return pub

    def _put(self, publisher: Any, data: bytes) -> None:
        try:
            publisher.put(data)
        except zenoh.ZError as exc:
            if self._closed:
                raise TransportError(f"zenoh transport {self._name!r} is closed") from exc
            raise TransportError(f"zenoh put on {publisher.key_expr} failed: {exc}") from exc
        with self._stats_lock:
            self._published += 1

    def _count_received(self, n_valid: int, malformed: list[tuple[str, str]],
                        category: str = "*") -> None:
        if not n_valid and not malformed:
            return
        with self._stats_lock:
            self._received += n_valid
            if n_valid:
                self._by_topic[category] = self._by_topic.get(category, 0) + n_valid
            self._malformed += len(malformed)
        for key, reason in malformed:
            try:
                self._warn.warn(self._name, key, reason)
            except Exception:  # pragma: no cover - logging must not break a drain
                pass

    def _forget(self, sub: ZenohSubscription) -> None:
        with self._lock:
            if sub in self._subscriptions:
                self._subscriptions.remove(sub)

    def __repr__(self) -> str:
        state = "closed" if self._closed else f"zid {self.zid}"
        return f"ZenohTransport({self._name!r}, {self._config.namespace!r}, {state})"
