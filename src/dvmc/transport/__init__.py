"""Message transport: the bus interface, the deterministic in-process bus and the wire codec.

- :class:`Transport` / :class:`Subscription`: the interface every bus implements
  (:mod:`dvmc.transport.base`, which also holds the topic rules).
- :class:`InProcessBus`: deterministic in-process bus with seeded latency, jitter and drops
  (:mod:`dvmc.transport.inprocess`).
- :func:`encode` / :func:`decode`: the versioned binary frame of every message
  (:mod:`dvmc.transport.codec`, whose docstring documents the layout).

This layer imports only :mod:`dvmc.messages` and :mod:`dvmc.errors`.
"""

from dvmc.transport.base import (
    Subscription,
    Transport,
    TransportError,
    topic_matches,
    validate_prefix,
    validate_topic,
)
from dvmc.transport.codec import decode, encode
from dvmc.transport.inprocess import (
    BusStats,
    InProcessBus,
    InProcessEndpoint,
    InProcessSubscription,
)
from dvmc.transport.zenoh_transport import (
    ZenohConfig,
    ZenohStats,
    ZenohSubscription,
    ZenohTransport,
)

__all__ = [
    "BusStats",
    "InProcessBus",
    "InProcessEndpoint",
    "InProcessSubscription",
    "Subscription",
    "Transport",
    "TransportError",
    "decode",
    "encode",
    "topic_matches",
    "validate_prefix",
    "validate_topic",
    "ZenohConfig",
    "ZenohStats",
    "ZenohSubscription",
    "ZenohTransport",
]
