"""The transport interface every message bus implements, and the topic rules they share.

A :class:`Transport` is one agent's handle on the bus: it publishes message objects on topics and
opens :class:`Subscription` s on topic prefixes. Messages on the bus are the frozen dataclasses
of :mod:`dvmc.messages`; a networked transport encodes them with :mod:`dvmc.transport.codec`.
The transport does not own time: a simulated bus is advanced by the simulator (see
:class:`~dvmc.transport.inprocess.InProcessBus`), a networked one runs on wall-clock arrival.

Topics
------
A topic is a relative key expression of ``/``-separated, non-empty segments, e.g.
``"state/robot/1"``, ``"claim"``, ``"negotiation/bid"``. No leading, trailing or doubled ``/``,
no whitespace and none of the wildcard/reserved characters ``* ? # $`` (so that a topic maps
one-to-one onto a Zenoh key expression).

A subscription to a prefix receives every topic equal to it or starting with it followed by
``/``: ``"state/robot"`` matches ``"state/robot"`` and ``"state/robot/1"`` but not
``"state/robots"``. The empty prefix ``""`` matches every topic.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from dvmc.errors import DvmcError, MessageError
from dvmc.messages import MESSAGE_TYPES, Message

__all__ = [
    "Subscription",
    "Transport",
    "TransportError",
    "check_message",
    "topic_matches",
    "validate_prefix",
    "validate_topic",
]

_FORBIDDEN_CHARS = frozenset("*?#$")
_MESSAGE_TYPE_SET = frozenset(MESSAGE_TYPES)


class TransportError(DvmcError):
    """A transport was used wrongly (e.g. publishing through a closed endpoint)."""


def validate_topic(topic: object) -> str:
    """Return ``topic`` if it is a valid topic, else raise :class:`~dvmc.errors.MessageError`."""
    if not isinstance(topic, str) or not topic:
        raise MessageError(f"topic: must be a non-empty string, got {topic!r:.60}")
    for segment in topic.split("/"):
        if not segment:
            raise MessageError(f"topic {topic!r:.60}: empty segment (leading, trailing or '//')")
        if any(c in _FORBIDDEN_CHARS or c.isspace() for c in segment):
            raise MessageError(f"topic {topic!r:.60}: whitespace or one of '*?#$'")
        if segment.startswith("@"):
            # Zenoh treats '@' chunks as verbatim: a '**' subscription would never match them
            raise MessageError(f"topic {topic!r:.60}: a segment may not start with '@' "
                               "(verbatim chunk)")
    return topic


def validate_prefix(prefix: object) -> str:
    """Return ``prefix`` if it is ``""`` or a valid topic, else raise ``MessageError``."""
    if prefix == "":
        return ""
    return validate_topic(prefix)


def topic_matches(prefix: str, topic: str) -> bool:
    """True iff a subscription to ``prefix`` receives ``topic`` (prefix on ``/`` boundaries)."""
    if not prefix:
        return True
    return topic == prefix or (topic.startswith(prefix) and topic[len(prefix)] == "/")


def check_message(msg: object) -> Message:
    """Return ``msg`` if it is a message of :data:`dvmc.messages.MESSAGE_TYPES`.

    Raises :class:`~dvmc.errors.MessageError` otherwise (exact type check: the codec has no
    layout for subclasses).
    """
    if type(msg) not in _MESSAGE_TYPE_SET:
        raise MessageError(f"cannot publish {type(msg).__name__}: not a dvmc message")
    return msg  # type: ignore[return-value]


@runtime_checkable
class Subscription(Protocol):
    """Messages received on every topic under one prefix, queued until drained."""

    @property
    def prefix(self) -> str:
        """The topic prefix this subscription was opened on."""
        ...

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called (or the owning transport was closed)."""
        ...

    def drain(self) -> list[Message]:
        """Return every message received since the last drain, in arrival order; never blocks.

        A closed subscription drains to ``[]``.
        """
        ...

    def close(self) -> None:
        """Stop receiving and discard anything queued. Idempotent."""
        ...


@runtime_checkable
class Transport(Protocol):
    """One agent's handle on a message bus."""

    @property
    def name(self) -> str:
        """The agent/endpoint name (for logs; not part of any message)."""
        ...

    @property
    def closed(self) -> bool:
        ...

    def publish(self, topic: str, msg: Message) -> None:
        """Send ``msg`` on ``topic``.

        Raises :class:`~dvmc.errors.MessageError` for an invalid topic or a non-message object,
        :class:`TransportError` if the transport is closed.
        """
        ...

    def subscribe(self, topic_prefix: str) -> Subscription:
        """Open a subscription receiving every later message on a topic under ``topic_prefix``."""
        ...

    def close(self) -> None:
        """Close every subscription of this transport; later publish/subscribe raise. Idempotent."""
        ...
