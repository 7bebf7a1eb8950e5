"""A deterministic in-process message bus, with seeded fault injection.

Each agent gets its own :class:`InProcessEndpoint` from :meth:`InProcessBus.endpoint`. A message
published through an endpoint is delivered to every open subscription whose prefix matches the
topic (see :mod:`dvmc.transport.base`), on every endpoint — except the publisher's own
subscriptions unless ``echo`` is set. Delivery is synchronous and single-threaded: nothing here is
thread-safe, and nothing depends on wall-clock time.

Timing model
------------
The bus has its own clock ``now`` (seconds), which only :meth:`InProcessBus.advance_to` moves.
A delivery of a message published at bus time ``t_pub`` to one subscription becomes visible at
``t_pub + delay`` with

    delay = latency_s + jitter_s * u,     u ~ U[0, 1) drawn from ``rng``, one per delivery,

and is dropped with probability ``drop_probability`` (one independent draw per delivery, i.e.
per message and receiving subscription, like independent network links). Deliveries whose time
has come are moved into the subscriptions' queues by ``advance_to`` (in order of delivery time,
ties in global publish order), or immediately at publish when ``delay == 0``. A subscription's
:meth:`~InProcessSubscription.drain` returns its queue, so:

- with zero latency and jitter a message is visible at the very next ``drain()`` of every
  matching subscription, and queues are in global publish order (``advance_to`` is optional);
- with a fixed latency, order is still publish order, held back until the clock reaches it;
- with jitter, deliveries may overtake each other (intended, to test receivers).

Random draws happen at publish time, in publish order and, within one publish, in subscription
creation order, so a seeded :class:`numpy.random.Generator` makes a run repeatable bit for bit.

With ``encode_roundtrip=True`` every published message goes through
:func:`~dvmc.transport.codec.encode` and :func:`~dvmc.transport.codec.decode` once (receivers get
the decoded copy), so in-process runs exercise the codec the network uses.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from operator import attrgetter

import numpy as np

from dvmc.errors import ConfigError, check_positive
from dvmc.interest import topic_category
from dvmc.messages import Message
from dvmc.transport.base import (
    _MESSAGE_TYPE_SET as _MESSAGE_TYPES,
)
from dvmc.transport.base import (
    TransportError,
    check_message,
    validate_prefix,
    validate_topic,
)
from dvmc.transport.codec import decode, encode

__all__ = ["BusStats", "InProcessBus", "InProcessEndpoint", "InProcessSubscription"]

_creation_order = attrgetter("_order")

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class BusStats:
    """Counters of one bus since construction (one delivery = one message to one subscription)."""

    published: int
    delivered: int    # moved into a subscription's queue
    dropped: int      # lost to drop_probability
    pending: int      # held back by latency, not yet delivered
    discarded: int    # due for a subscription that was closed before delivery


class InProcessSubscription:
    """Queue of the messages received under one prefix. Created by an endpoint's ``subscribe``."""

    __slots__ = ("_endpoint", "_prefix", "_prefixes", "queue", "_closed", "_category", "_order")

    #: the messages received and not drained yet, in arrival order: read it (``if sub.queue:``
    #: is a cheap test for something to drain), never change it; :meth:`drain` hands it over
    queue: list[Message]

    def __init__(self, endpoint: InProcessEndpoint, prefix: str,
                 more: tuple[str, ...] = ()) -> None:
        self._endpoint = endpoint
        self._prefix = prefix
        #: every prefix this queue receives (one, or several for ``subscribe_many``)
        self._prefixes = (prefix, *more)
        self.queue: list[Message] = []
        self._closed = False
        self._category = topic_category(prefix)
        self._order = 0   # creation rank on the bus (set by the bus): the order of delivery

    @property
    def prefix(self) -> str:
        return self._prefix

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def endpoint(self) -> InProcessEndpoint:
        return self._endpoint

    def __len__(self) -> int:
        """Number of messages queued (visible at the next drain)."""
        return len(self.queue)

    def drain(self) -> list[Message]:
        """Return every message received since the last drain, in arrival order (no copy)."""
        out = self.queue
        if not out:
            return []
        self.queue = []
        rx = self._endpoint._received
        rx[self._category] = rx.get(self._category, 0) + len(out)
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.queue = []
        self._endpoint._forget(self)
        self._endpoint._bus._remove_subscription(self)

    def __repr__(self) -> str:
        state = "closed" if self._closed else f"{len(self.queue)} queued"
        return f"InProcessSubscription({self._endpoint.name!r}, {self._prefix!r}, {state})"


class InProcessEndpoint:
    """One agent's :class:`~dvmc.transport.base.Transport` on an :class:`InProcessBus`."""

    __slots__ = ("_bus", "_name", "_echo", "_closed", "_subscriptions", "_received", "_targets")

    def __init__(self, bus: InProcessBus, name: str, echo: bool) -> None:
        self._bus = bus
        self._name = name
        self._echo = echo
        self._closed = False
        self._subscriptions: list[InProcessSubscription] = []
        self._received: dict[str, int] = {}
        #: topic -> the subscriptions a publication of it reaches (InProcessBus._targets_of),
        #: emptied by the bus whenever a subscription opens or closes
        self._targets: dict[str, tuple[InProcessSubscription, ...]] = {}

    @property
    def name(self) -> str:
        return self._name

    @property
    def echo(self) -> bool:
        """Whether this endpoint's own subscriptions receive what it publishes."""
        return self._echo

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def received_by_topic(self) -> dict[str, int]:
        """Messages drained from this endpoint's subscriptions, by topic category (the
        subscription prefix without a trailing id: ``state/robot``, ``claim``, ...)."""
        return dict(self._received)

    def publish(self, topic: str, msg: Message) -> None:
        if self._closed:
            raise TransportError(f"endpoint {self._name!r} is closed")
        bus = self._bus
        targets = self._targets.get(topic)
        if targets is not None and type(msg) in _MESSAGE_TYPES:
            # a topic published before (valid, routed) on a bus without jitter, drops or codec
            # pass: what InProcessBus._publish does, without its look-ups
            if bus._direct:
                for sub in targets:
                    sub.queue.append(msg)
                bus._published += 1
                bus._delivered += len(targets)
                return
            if bus._fixed_direct:
                if targets:
                    bus._fifo.append((bus._now + bus._latency, targets, msg))
                    bus._fifo_n += len(targets)
                bus._published += 1
                return
        bus._publish(self, topic, msg)

    def subscribe(self, topic_prefix: str) -> InProcessSubscription:
        if self._closed:
            raise TransportError(f"endpoint {self._name!r} is closed")
        prefix = validate_prefix(topic_prefix)
        sub = self._bus._add_subscription(self, prefix)
        self._subscriptions.append(sub)
        return sub

    def subscribe_many(self, topic_prefixes: Sequence[str]) -> InProcessSubscription:
        """One queue for the messages under any of ``topic_prefixes`` (in arrival order; a
        message matching several prefixes is queued once): one drain per cycle however many
        sparse topics an agent listens to (:class:`dvmc.interest.NeighbourFeed`). Counted under
        the first prefix's category."""
        if self._closed:
            raise TransportError(f"endpoint {self._name!r} is closed")
        prefixes = [validate_prefix(p) for p in topic_prefixes]
        if not prefixes:
            raise ConfigError("topic_prefixes", topic_prefixes, "must name at least one prefix")
        sub = self._bus._add_subscription(self, prefixes[0], tuple(prefixes[1:]))
        self._subscriptions.append(sub)
        return sub

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for sub in list(self._subscriptions):
            sub.close()
        self._bus._remove_endpoint(self)
        logger.debug("in-process endpoint %r closed", self._name)

    def _forget(self, sub: InProcessSubscription) -> None:
        if sub in self._subscriptions:
            self._subscriptions.remove(sub)

    def __repr__(self) -> str:
        return f"InProcessEndpoint({self._name!r}{', closed' if self._closed else ''})"


class InProcessBus:
    """Deterministic in-process transport with optional latency, jitter, drops and codec pass.

    Parameters
    ----------
    latency_s:
        Fixed delay of every delivery [s], ``>= 0``.
    jitter_s:
        Width of the uniform extra delay ``U[0, jitter_s)`` [s], ``>= 0``; needs ``rng``.
    drop_probability:
        Probability in ``[0, 1]`` that one delivery is lost; needs ``rng`` if ``> 0``.
    rng:
        The only source of randomness (jitter and drops).
    encode_roundtrip:
        Pass every published message through the wire codec.
    echo:
        Default for endpoints: deliver an endpoint's messages to its own subscriptions too.
    start_time:
        Initial bus clock [s].
    """

    def __init__(
        self,
        *,
        latency_s: float = 0.0,
        jitter_s: float = 0.0,
        drop_probability: float = 0.0,
        rng: np.random.Generator | None = None,
        encode_roundtrip: bool = False,
        echo: bool = False,
        start_time: float = 0.0,
    ) -> None:
        self._latency = check_positive("latency_s", latency_s, allow_zero=True)
        self._jitter = check_positive("jitter_s", jitter_s, allow_zero=True)
        p = check_positive("drop_probability", drop_probability, allow_zero=True)
        if p > 1.0:
            raise ConfigError("drop_probability", drop_probability, "must be <= 1")
        self._drop = p
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise ConfigError("rng", rng, "must be a numpy.random.Generator")
        if rng is None and (self._jitter > 0 or self._drop > 0):
            raise ConfigError("rng", rng, "is required when jitter_s > 0 or drop_probability > 0")
        self._rng = rng
        self._roundtrip = bool(encode_roundtrip)
        self._echo = bool(echo)
        if isinstance(start_time, bool) or not isinstance(
            start_time, int | float | np.floating | np.integer
        ) or not math.isfinite(start_time):
            raise ConfigError("start_time", start_time, "must be a finite number")
        self._now = float(start_time)
        self._immediate = self._latency == 0.0 and self._jitter == 0.0 and self._drop == 0.0
        # a fixed latency delivers in publication order: a FIFO queue does what the heap does
        self._fixed = self._latency > 0.0 and self._jitter == 0.0 and self._drop == 0.0
        #: a message is queued as published, at once, or after the fixed latency, in order
        #: (InProcessEndpoint.publish's short paths)
        self._direct = self._immediate and not self._roundtrip
        self._fixed_direct = self._fixed and not self._roundtrip
        #: (due, subscriptions, message): one entry per publication
        self._fifo: deque[tuple[float, tuple[InProcessSubscription, ...], Message]] = deque()
        self._fifo_n = 0   # deliveries held in the FIFO
        #: a subscription was closed while the FIFO held deliveries (some may be for it)
        self._fifo_closed = False

        self._endpoints: dict[str, InProcessEndpoint] = {}
        self._subscriptions: dict[InProcessSubscription, None] = {}  # ordered set
        #: prefix -> the open subscriptions receiving under it (ordered sets): a new topic's
        #: routes are the subscriptions under its "/"-ancestors, not a scan of every one
        self._by_prefix: dict[str, dict[InProcessSubscription, None]] = {}
        self._n_subscriptions = 0
        self._routes: dict[str, tuple[InProcessSubscription, ...]] = {}
        #: every prefix that receives a cached topic ("" and each "/"-ancestor) -> those topics,
        #: so a new or closed subscription updates only the routes it matches
        self._under: dict[str, list[str]] = {}
        self._valid_topics: set[str] = set()
        self._pending: list[tuple[float, int, InProcessSubscription, Message]] = []
        self._seq = 0
        self._published = 0
        self._delivered = 0
        self._dropped = 0
        self._discarded = 0

    # ---------------------------------------------------------------- public API

    @property
    def now(self) -> float:
        """The bus clock [s]; moved only by :meth:`advance_to`."""
        return self._now

    @property
    def latency_s(self) -> float:
        return self._latency

    @property
    def jitter_s(self) -> float:
        return self._jitter

    @property
    def drop_probability(self) -> float:
        return self._drop

    @property
    def encode_roundtrip(self) -> bool:
        return self._roundtrip

    @property
    def stats(self) -> BusStats:
        return BusStats(
            published=self._published,
            delivered=self._delivered,
            dropped=self._dropped,
            pending=len(self._pending) + self._fifo_n,
            discarded=self._discarded,
        )

    def endpoint(self, name: str, *, echo: bool | None = None) -> InProcessEndpoint:
        """Return a new endpoint named ``name`` (unique among open endpoints).

        ``echo`` overrides the bus default for this endpoint.
        """
        if not isinstance(name, str) or not name:
            raise ConfigError("name", name, "must be a non-empty string")
        if name in self._endpoints:
            raise ConfigError("name", name, "is already an open endpoint of this bus")
        ep = InProcessEndpoint(self, name, self._echo if echo is None else bool(echo))
        self._endpoints[name] = ep
        logger.debug("in-process endpoint %r opened (echo=%s)", name, ep.echo)
        return ep

    def advance_to(self, t: float) -> None:
        """Move the bus clock to ``t`` (non-decreasing) and deliver everything due by then."""
        if type(t) is float and self._now <= t < math.inf:  # the per-cycle case, cheaply
            self._now = t
            self._deliver_due(t)
            return
        if isinstance(t, bool) or not isinstance(t, int | float | np.floating | np.integer):
            raise ConfigError("t", t, "must be a number")
        t = float(t)
        if not math.isfinite(t):
            raise ConfigError("t", t, "must be finite")
        if t < self._now:
            raise ConfigError("t", t, f"must be >= the bus clock {self._now!r}")
        self._now = t
        self._deliver_due(t)

    def _deliver_due(self, t: float) -> None:
        fifo = self._fifo
        if fifo and fifo[0][0] <= t:
            popleft = fifo.popleft
            n = discarded = 0
            if self._fifo_closed:   # a subscription closed since the FIFO was last empty
                while fifo and fifo[0][0] <= t:
                    _, subs, msg = popleft()
                    n += len(subs)
                    for sub in subs:
                        if sub._closed:
                            discarded += 1
                        else:
                            sub.queue.append(msg)
            else:   # every target is open
                while fifo and fifo[0][0] <= t:
                    _, subs, msg = popleft()
                    n += len(subs)
                    for sub in subs:
                        sub.queue.append(msg)
            if not fifo:
                self._fifo_closed = False
            self._fifo_n -= n
            self._delivered += n - discarded
            self._discarded += discarded
        pending = self._pending
        while pending and pending[0][0] <= t:
            _, _, sub, msg = heapq.heappop(pending)
            if sub._closed:
                self._discarded += 1
            else:
                sub.queue.append(msg)
                self._delivered += 1

    # ---------------------------------------------------------------- internals

    def _publish(self, source: InProcessEndpoint, topic: str, msg: Message) -> None:
        if topic not in self._valid_topics:
            validate_topic(topic)
            self._valid_topics.add(topic)
        check_message(msg)
        if self._roundtrip:
            msg = decode(encode(msg))
        targets = source._targets.get(topic)
        if targets is None:
            targets = self._targets_of(topic, source)
        self._published += 1
        if self._immediate:
            for sub in targets:
                sub.queue.append(msg)
            self._delivered += len(targets)
            return
        if self._fixed:
            if targets:
                # one entry per publication: its deliveries, in route order, are due together
                self._fifo.append((self._now + self._latency, targets, msg))
                self._fifo_n += len(targets)
            return
        if not targets:
            return
        rng = self._rng
        n = len(targets)
        if self._drop > 0.0:
            assert rng is not None
            keep = rng.random(n) >= self._drop
        else:
            keep = None
        if self._jitter > 0.0:
            assert rng is not None
            delays = (self._latency + self._jitter * rng.random(n)).tolist()
        else:
            delays = [self._latency] * n
        now = self._now
        for i, sub in enumerate(targets):
            if keep is not None and not keep[i]:
                self._dropped += 1
                continue
            due = now + delays[i]
            if due <= now:  # nothing pending is due by now (flushed below / by advance_to)
                sub.queue.append(msg)
                self._delivered += 1
            else:
                self._seq += 1
                heapq.heappush(self._pending, (due, self._seq, sub, msg))

    def _targets_of(self, topic: str, source: InProcessEndpoint
                    ) -> tuple[InProcessSubscription, ...]:
        """Cache and return the subscriptions a publication of ``topic`` by ``source`` reaches:
        its routes (:meth:`_route`) without ``source``'s own unless it echoes. The cache is
        emptied whenever a subscription opens or closes."""
        routes = self._routes.get(topic)
        if routes is None:
            routes = self._route(topic)
        targets = routes if source._echo else tuple(
            s for s in routes if s._endpoint is not source)
        source._targets[topic] = targets
        return targets

    def _route(self, topic: str) -> tuple[InProcessSubscription, ...]:
        """Cache and return the subscriptions receiving ``topic``, in creation order: those
        whose prefix is ``""`` or a ``/``-ancestor of the topic (or the topic itself), which is
        exactly :func:`~dvmc.transport.base.topic_matches` -- looked up per ancestor, so the
        cost does not grow with the number of subscriptions on the bus."""
        parts = topic.split("/")
        ancestors = ["", *("/".join(parts[:k]) for k in range(1, len(parts) + 1))]
        found: dict[InProcessSubscription, None] = {}
        by_prefix = self._by_prefix
        under = self._under
        for a in ancestors:
            subs = by_prefix.get(a)
            if subs:
                found.update(subs)
            under.setdefault(a, []).append(topic)
        routes = tuple(sorted(found, key=_creation_order)) if len(found) > 1 else tuple(found)
        self._routes[topic] = routes
        return routes

    def _add_subscription(self, endpoint: InProcessEndpoint, prefix: str,
                          more: tuple[str, ...] = ()) -> InProcessSubscription:
        sub = InProcessSubscription(endpoint, prefix, more)
        self._forget_targets()
        sub._order = self._n_subscriptions
        self._n_subscriptions += 1
        self._subscriptions[sub] = None
        for p in sub._prefixes:
            self._by_prefix.setdefault(p, {})[sub] = None
        # only the cached routes of topics under the new prefix change (agents re-subscribe
        # while they move, dvmc.interest): the newest subscription goes last, as in a rebuild
        routes = self._routes
        for topic in self._topics_under(sub):
            routes[topic] = (*routes[topic], sub)
        return sub

    def _topics_under(self, sub: InProcessSubscription) -> list[str]:
        """The cached topics ``sub`` receives (each once, in first-cached order)."""
        under = self._under
        if len(sub._prefixes) == 1:
            return under.get(sub._prefix, [])
        seen: dict[str, None] = {}
        for p in sub._prefixes:
            for topic in under.get(p, ()):
                seen[topic] = None
        return list(seen)

    def _remove_subscription(self, sub: InProcessSubscription) -> None:
        if self._subscriptions.pop(sub, 0) is not None:  # pragma: no cover - idempotent close
            return
        self._forget_targets()
        if self._fifo:
            self._fifo_closed = True
        for p in sub._prefixes:
            subs = self._by_prefix.get(p)
            if subs is not None:
                subs.pop(sub, None)
                if not subs:
                    del self._by_prefix[p]
        routes = self._routes
        for topic in self._topics_under(sub):
            routes[topic] = tuple(s for s in routes[topic] if s is not sub)

    def _forget_targets(self) -> None:
        """Empty every endpoint's cache of targets (a subscription opened or closed)."""
        for ep in self._endpoints.values():
            ep._targets.clear()

    def _remove_endpoint(self, endpoint: InProcessEndpoint) -> None:
        if self._endpoints.get(endpoint.name) is endpoint:
            del self._endpoints[endpoint.name]

    def __repr__(self) -> str:
        return (
            f"InProcessBus(now={self._now!r}, endpoints={list(self._endpoints)}, "
            f"latency_s={self._latency}, jitter_s={self._jitter}, "
            f"drop_probability={self._drop}, encode_roundtrip={self._roundtrip})"
        )

