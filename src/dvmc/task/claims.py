"""Claims on blocks and cells without a central allocator.

Every agent keeps its own :class:`ClaimBook` and feeds it every :class:`~dvmc.messages.Claim` it
sees, its own included. Because the book is a pure function of the *set* of claims it has seen,
all books that have seen the same claims agree on every owner, whatever the arrival order.

The rule
--------
For an item (a block or a cell):

* a ``CLAIM`` by agent ``a`` at time ``t`` is **active** unless ``a`` has sent a ``RELEASE`` for
  the item with ``t_r ≥ t``, or ``a`` was dropped (:meth:`ClaimBook.drop_agent`) after its claim;
* among the active claims the one with the smallest ``(t, agent_id)`` **wins** (ties in ``t``
  go to the smaller agent id in string order: ``"robot/1" < "robot/2"``);
* a ``DONE`` (by anyone) marks the item used forever: it is never free again and no claim on it
  wins any more; its owner is then the maker of the earliest ``(t, agent_id)`` DONE;
* a claim is **confirmed** for its maker at ``now`` when it still wins and
  ``now - t ≥ settle_s``.

Why confirmation is safe: assume every claim reaches every book within a latency ``L < settle_s``
and that the agents' clocks agree (the simulated clock, or a skew counted inside ``L``). A claim
that could beat ``(t, a)`` has a time ``t' ≤ t`` and therefore arrived by ``t' + L < t + settle_s``;
so once ``now - t ≥ settle_s`` no unseen claim can overturn the winner, and two agents can never
both be confirmed on one item. ``settle_s`` (default 0.05 s) must exceed the worst message latency;
the book cannot check this.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from dvmc.errors import ConfigError, MessageError, check_finite, check_int, check_positive
from dvmc.messages import Claim, ClaimAction, ClaimKind

log = logging.getLogger(__name__)

_EPS = 1e-9  # slack on the confirmation window against float round-off in now - t
Key = tuple[ClaimKind, int]


@dataclass(slots=True)
class _Item:
    claims: dict[str, set[float]] = field(default_factory=dict)    # agent -> claim times
    released: dict[str, float] = field(default_factory=dict)       # agent -> latest RELEASE t
    done: tuple[float, str] | None = None                           # earliest (t, agent) DONE


def _kind(kind: object) -> ClaimKind:
    try:
        return ClaimKind(kind)
    except ValueError as exc:
        raise ConfigError("kind", kind, "must be 'block' or 'cell'") from exc


class ClaimBook:
    """One agent's view of who holds which block and cell (rule in the module docstring).

    ``settle_s`` [s] > 0: the confirmation window; it must exceed the worst message latency.
    """

    def __init__(self, settle_s: float = 0.05) -> None:
        self.settle_s = check_positive("settle_s", settle_s)
        self._items: dict[Key, _Item] = {}
        self._latest: dict[str, float] = {}    # agent -> latest t seen from it
        self._horizon: dict[str, float] = {}   # agent -> claims at or before this t are dropped

    # -- feeding -----------------------------------------------------------------------------

    def ingest(self, claim: Claim) -> None:
        """Record one claim message (idempotent; arrival order does not matter).

        Raises :class:`~dvmc.errors.MessageError` if ``claim`` is not a :class:`Claim`.
        """
        if not isinstance(claim, Claim):
            raise MessageError(f"claim: expected a Claim, got {type(claim).__name__}")
        rec = self._items.setdefault((claim.kind, claim.item), _Item())
        a, t = claim.agent_id, claim.t
        if claim.action is ClaimAction.CLAIM:
            rec.claims.setdefault(a, set()).add(t)
        elif claim.action is ClaimAction.RELEASE:
            rec.released[a] = max(t, rec.released.get(a, -math.inf))
        else:
            rec.done = (t, a) if rec.done is None else min(rec.done, (t, a))
        self._latest[a] = max(t, self._latest.get(a, -math.inf))
        log.debug("claim book: %s %s %s/%d at t=%.4f", a, claim.action, claim.kind, claim.item, t)

    def drop_agent(self, agent_id: str) -> None:
        """Lease expiry of a silent agent: release all its claims seen so far.

        Every CLAIM by ``agent_id`` with ``t`` up to the latest time seen from it becomes inactive
        (as if it had sent RELEASE for each at that time); its DONE records stay. A claim it makes
        later (``t`` beyond that horizon, e.g. a human re-entering) counts again.
        """
        if not isinstance(agent_id, str) or not agent_id:
            raise ConfigError("agent_id", agent_id, "must be a non-empty string")
        if agent_id not in self._latest:
            log.debug("claim book: drop of unknown agent %s ignored", agent_id)
            return
        self._horizon[agent_id] = self._latest[agent_id]
        log.info("claim book: dropped %s (claims up to t=%.4f released)", agent_id,
                 self._horizon[agent_id])

    # -- queries -----------------------------------------------------------------------------

    def _rec(self, kind: object, item: object) -> _Item | None:
        return self._items.get((_kind(kind), check_int("item", item, minimum=0)))

    def _winner(self, rec: _Item) -> tuple[float, str] | None:
        best: tuple[float, str] | None = None
        for a, times in rec.claims.items():
            cut = max(rec.released.get(a, -math.inf), self._horizon.get(a, -math.inf))
            active = [t for t in times if t > cut]
            if active:
                cand = (min(active), a)
                if best is None or cand < best:
                    best = cand
        return best

    def winner(self, kind: ClaimKind | str, item: int) -> tuple[float, str] | None:
        """The winning active claim ``(t, agent_id)``, or ``None`` (no active claim or DONE)."""
        rec = self._rec(kind, item)
        if rec is None or rec.done is not None:
            return None
        return self._winner(rec)

    def owner(self, kind: ClaimKind | str, item: int) -> str | None:
        """Agent owning the item: the DONE maker if done, else the winning claimant, else None."""
        rec = self._rec(kind, item)
        if rec is None:
            return None
        if rec.done is not None:
            return rec.done[1]
        w = self._winner(rec)
        return None if w is None else w[1]

    def is_free(self, kind: ClaimKind | str, item: int) -> bool:
        """True when the item is not done and no active claim is on it."""
        rec = self._rec(kind, item)
        return rec is None or (rec.done is None and self._winner(rec) is None)

    def done(self, kind: ClaimKind | str, item: int) -> bool:
        """True once any agent has marked the item DONE."""
        rec = self._rec(kind, item)
        return rec is not None and rec.done is not None

    def holds(self, agent_id: str, kind: ClaimKind | str, item: int, now: float) -> bool:
        """True if ``agent_id``'s claim wins and is confirmed: ``now - t ≥ settle_s``.

        False on a DONE item (there is nothing left to hold).
        """
        now = check_finite("now", now)
        w = self.winner(kind, item)
        return w is not None and w[1] == agent_id and now - w[0] >= self.settle_s - _EPS

    def held_by(self, agent_id: str) -> list[Key]:
        """Items (kind, id) whose winning active claim is ``agent_id``'s (confirmed or not)."""
        out: list[Key] = []
        for key in sorted(self._items):
            rec = self._items[key]
            if rec.done is None:
                w = self._winner(rec)
                if w is not None and w[1] == agent_id:
                    out.append(key)
        return out

    def done_items(self, kind: ClaimKind | str) -> list[int]:
        """Ids of the items of ``kind`` marked DONE, ascending."""
        k = _kind(kind)
        return sorted(i for (kk, i), rec in self._items.items() if kk is k and rec.done is not None)
