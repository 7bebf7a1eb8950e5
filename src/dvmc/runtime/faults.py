"""Injected message faults: a transport wrapper that delays and drops what one process publishes.

:class:`FaultyTransport` wraps the transport a controller (or the world's perception / humans)
publishes through. On ``publish``:

* a message on a **lossy** topic (``state/robot``, ``perception`` — streams where the next
  sample supersedes a lost one) is dropped with probability ``loss`` (seeded generator);
* a message on a **delayed** topic (the lossy ones plus ``claim`` and ``negotiation``, which are
  never dropped: the protocol cannot lose them) is held back for ``delay_s`` and published when
  the wrapper's clock, advanced by the process with :meth:`FaultyTransport.advance`, reaches
  ``t_publish + delay_s``. The clock is the *simulated* time of the process (the lockstep tick
  or the real-time estimate), so a delay means the same in lockstep and real-time runs.
  Delayed messages keep their order.

Everything else (``arm/state``, ``arm/target``, ``clock``, ``runtime/...``: the arm's hardware
link and the runtime's own signalling) passes through untouched. Subscriptions are not affected.

Safety margin: block claims are confirmed after ``settle_s`` (50 ms) and negotiation rounds close
after their ``settle_s`` (20 ms); both assume every message arrives within that time. A delay at
or above 20 ms can therefore let two robots both win a round; ``dvmc launch`` warns about it.
"""

from __future__ import annotations

import heapq
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from dvmc.errors import ConfigError, check_finite
from dvmc.transport.base import topic_matches

log = logging.getLogger(__name__)

LOSSY_PREFIXES = ("state/robot", "state/slow", "perception")
DELAYED_PREFIXES = ("state/robot", "state/slow", "perception", "claim", "negotiation")
#: below this delay the protocol's settle windows still hold (negotiation settle_s)
SAFE_DELAY_S = 0.02


@dataclass(frozen=True)
class FaultConfig:
    """Injected faults of one process's publications (see the module docstring)."""

    delay_s: float = 0.0
    loss: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        d = check_finite("delay_s", self.delay_s)
        if not 0.0 <= d <= 1.0:
            raise ConfigError("delay_s", d, "must be in [0, 1] s")
        p = check_finite("loss", self.loss)
        if not 0.0 <= p < 1.0:
            raise ConfigError("loss", p, "must be in [0, 1)")

    @property
    def active(self) -> bool:
        return self.delay_s > 0.0 or self.loss > 0.0


class FaultyTransport:
    """A transport whose publications suffer :class:`FaultConfig` faults; otherwise ``inner``."""

    def __init__(self, inner: Any, faults: FaultConfig, rng: np.random.Generator) -> None:
        self.inner = inner
        self.faults = faults
        self._rng = rng
        self._now = 0.0
        self._seq = 0
        self._pending: list[tuple[float, int, str, Any]] = []
        self._routes: dict[str, tuple[bool, bool]] = {}
        self.dropped = 0
        self.delayed = 0

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def closed(self) -> bool:
        return self.inner.closed

    def _route(self, topic: str) -> tuple[bool, bool]:
        r = self._routes.get(topic)
        if r is None:
            r = (any(topic_matches(p, topic) for p in LOSSY_PREFIXES),
                 any(topic_matches(p, topic) for p in DELAYED_PREFIXES))
            self._routes[topic] = r
        return r

    def publish(self, topic: str, msg: Any) -> None:
        lossy, delayed = self._route(topic)
        f = self.faults
        if lossy and f.loss > 0.0 and self._rng.random() < f.loss:
            self.dropped += 1
            return
        if delayed and f.delay_s > 0.0:
            self._seq += 1
            self.delayed += 1
            heapq.heappush(self._pending, (self._now + f.delay_s, self._seq, topic, msg))
            return
        self.inner.publish(topic, msg)

    def advance(self, now: float) -> None:
        """Set the clock to ``now`` and publish every held-back message that is due."""
        self._now = now
        pending = self._pending
        while pending and pending[0][0] <= now + 1e-12:
            _, _, topic, msg = heapq.heappop(pending)
            self.inner.publish(topic, msg)

    def subscribe(self, topic_prefix: str, **kw: Any) -> Any:
        return self.inner.subscribe(topic_prefix, **kw)

    def close(self) -> None:
        self.inner.close()

    def stats(self) -> dict[str, int]:
        return {"injected_drops": self.dropped, "injected_delays": self.delayed,
                "held_back_at_end": len(self._pending)}
