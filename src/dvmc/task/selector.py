"""Choosing the next (block, cell) pair and settling the claims on it."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

from dvmc.errors import ConfigError, check_finite, check_int
from dvmc.messages import Claim, ClaimAction, ClaimKind
from dvmc.task.assignment import Assignment
from dvmc.task.claims import ClaimBook

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Pair:
    """A chosen block and cell, the time ``t`` of the claims on them and the messages to publish
    (``claims`` is empty when nothing new has to be sent)."""

    block: int
    cell: int
    t: float
    claims: tuple[Claim, ...] = ()

    @property
    def ids(self) -> tuple[int, int]:
        """``(block_id, cell_id)``."""
        return (self.block, self.cell)


class PairState(StrEnum):
    IDLE = "idle"            # no pair in hand: call next_pair
    PENDING = "pending"      # claimed, settle window not over (or not yet won)
    CONFIRMED = "confirmed"  # both claims won and confirmed: go and pick
    LOST = "lost"            # lost at least one claim: both released, a new pair tried


@dataclass(frozen=True, slots=True)
class Resolution:
    """Outcome of :meth:`TaskSelector.resolve`: the state, the pair now in hand (``None`` when
    none) and every message to publish (releases, then the new pair's claims)."""

    state: PairState
    pair: Pair | None
    claims: tuple[Claim, ...] = ()


class TaskSelector:
    """One agent's choice of work.

    ``next_pair`` takes the first cell of ``order`` that is allowed (in ``assignment.cells``) and
    free in the book, and the first free block of ``assignment.blocks``; it claims both at
    ``t = now`` and ingests the two claims into the book itself (ingesting is idempotent, so
    receiving them back from the bus is harmless). The caller publishes ``pair.claims``.

    ``resolve`` is called on later cycles: if the agent no longer owns either item (someone's
    claim beat it, or the item was marked DONE) it releases **both** and immediately tries again;
    when it holds both confirmed the pair is ``CONFIRMED``. ``complete`` marks both DONE after the
    placement; ``abandon`` releases both.

    New claims are stamped strictly after the agent's own latest release, so a claim made in the
    same instant as a release (``t_claim == t_release`` would be cancelled by the rule
    ``t_r ≥ t``) is stamped one float ulp later.

    Giving up (an item this agent cannot reach, see :class:`dvmc.agent.RobotAgent`):
    :meth:`give_up_block` releases the pair and marks the block unreachable *for this agent*;
    :meth:`give_up_cell` (the block is already in the gripper) releases only the cell, marks it
    unreachable for this agent and claims another free cell for the same block (``resolve`` then
    settles only the cell: a held block is never released by a lost cell claim);
    :meth:`release_block` gives the held block back after it was put down again. Marked items
    are skipped by ``next_pair`` and count as done for :meth:`finished`; the marks live only in
    this selector, so every other agent may still take the item. A mark given with
    ``retry_at`` expires then: the item is a candidate again (after every unmarked one in the
    order it would come anyway), and its mark is lifted when it is claimed again.
    """

    def __init__(self, agent_id: str, assignment: Assignment, order: Sequence[int]) -> None:
        if not isinstance(agent_id, str) or not agent_id:
            raise ConfigError("agent_id", agent_id, "must be a non-empty string")
        if not isinstance(assignment, Assignment):
            raise ConfigError("assignment", assignment, "must be an Assignment")
        if assignment.agent_id != agent_id:
            raise ConfigError("assignment", assignment.agent_id, f"is not for agent {agent_id}")
        try:
            seq = [check_int(f"order[{k}]", c, minimum=0) for k, c in enumerate(order)]
        except TypeError as exc:
            raise ConfigError("order", order, "must be a sequence of cell ids") from exc
        if len(set(seq)) != len(seq):
            raise ConfigError("order", order, "must not contain duplicates")
        missing = sorted(set(assignment.cells) - set(seq))
        if missing:
            raise ConfigError("order", missing, "misses these allowed cells")
        self.agent_id = agent_id
        self.assignment = assignment
        allowed = set(assignment.cells)
        self.order: tuple[int, ...] = tuple(c for c in seq if c in allowed)
        self._current: Pair | None = None
        self._last_release = -math.inf
        self.unreachable_blocks: dict[int, str] = {}   # block id -> why (for this agent only)
        self.unreachable_cells: dict[int, str] = {}
        self._held = False   # the current pair's block is in the gripper: only the cell may move
        self.retry_at: dict[tuple[str, int], float] = {}  # a mark that expires (then retried)

    @property
    def current(self) -> Pair | None:
        """The pair in hand (claimed, maybe not yet confirmed), or ``None``."""
        return self._current

    def _stamp(self, now: float) -> float:
        return now if now > self._last_release else math.nextafter(self._last_release, math.inf)

    def _send(self, book: ClaimBook, t: float, action: ClaimAction) -> tuple[Claim, ...]:
        assert self._current is not None
        msgs = (
            Claim(self.agent_id, t, ClaimKind.BLOCK, self._current.block, action),
            Claim(self.agent_id, t, ClaimKind.CELL, self._current.cell, action),
        )
        for m in msgs:
            book.ingest(m)
        return msgs

    @staticmethod
    def _check(book: object, now: object) -> float:
        if not isinstance(book, ClaimBook):
            raise ConfigError("book", book, "must be a ClaimBook")
        return check_finite("now", now)

    def next_pair(self, book: ClaimBook, now: float) -> Pair | None:
        """Claim the next (block, cell) pair; ``None`` when no allowed cell or no block is free.

        If a pair is already in hand it is returned again with ``claims=()`` (nothing new).
        """
        now = self._check(book, now)
        if self._current is not None:
            c = self._current
            return Pair(c.block, c.cell, c.t)
        cell = self._free_cell(book, now)
        block = next((b for b in self.assignment.blocks if self._open("block", b, now)
                      and book.is_free(ClaimKind.BLOCK, b)), None)
        if cell is None or block is None:
            return None
        t = self._stamp(now)
        self._unmark("block", block)
        self._unmark("cell", cell)
        self._current = Pair(block, cell, t)
        msgs = self._send(book, t, ClaimAction.CLAIM)
        self._current = Pair(block, cell, t, msgs)
        log.debug("%s claims block %d and cell %d at t=%.4f", self.agent_id, block, cell, t)
        return self._current

    def _free_cell(self, book: ClaimBook, now: float) -> int | None:
        return next((c for c in self.order if self._open("cell", c, now)
                     and book.is_free(ClaimKind.CELL, c)), None)

    def _open(self, kind: str, item: int, now: float) -> bool:
        """Not marked unreachable, or its mark has expired (then it is tried again)."""
        marks = self.unreachable_blocks if kind == "block" else self.unreachable_cells
        if item not in marks:
            return True
        until = self.retry_at.get((kind, item))
        return until is not None and now >= until

    def _unmark(self, kind: str, item: int) -> None:
        if self.retry_at.pop((kind, item), None) is not None:
            (self.unreachable_blocks if kind == "block" else self.unreachable_cells).pop(item)

    def _mark(self, kind: str, item: int, reason: str, retry_at: float | None) -> None:
        (self.unreachable_blocks if kind == "block" else self.unreachable_cells)[item] = reason
        if retry_at is None:
            self.retry_at.pop((kind, item), None)
        else:
            self.retry_at[(kind, item)] = retry_at

    def resolve(self, book: ClaimBook, now: float) -> Resolution:
        """Settle the pair in hand (see the class docstring for the states)."""
        now = self._check(book, now)
        cur = self._current
        if cur is None:
            return Resolution(PairState.IDLE, None)
        if self._held:
            return self._resolve_cell(book, now, cur)
        items = ((ClaimKind.BLOCK, cur.block), (ClaimKind.CELL, cur.cell))
        lost = any(book.done(k, i) or book.owner(k, i) != self.agent_id for k, i in items)
        if lost:
            t = max(now, cur.t)
            releases = self._send(book, t, ClaimAction.RELEASE)
            self._last_release = t
            self._current = None
            log.debug("%s lost block %d / cell %d; retrying", self.agent_id, cur.block, cur.cell)
            new = self.next_pair(book, now)
            return Resolution(PairState.LOST, new, releases + (new.claims if new else ()))
        if all(book.holds(self.agent_id, k, i, now) for k, i in items):
            return Resolution(PairState.CONFIRMED, Pair(cur.block, cur.cell, cur.t))
        return Resolution(PairState.PENDING, Pair(cur.block, cur.cell, cur.t))

    def _resolve_cell(self, book: ClaimBook, now: float, cur: Pair) -> Resolution:
        """The block is in the gripper: settle (or replace) only the cell claim."""
        if cur.cell < 0:
            return Resolution(PairState.LOST, None)
        if book.done(ClaimKind.CELL, cur.cell) or book.owner(ClaimKind.CELL, cur.cell) != \
                self.agent_id:
            msgs = self._release_cell(book, now, cur)
            new = self._claim_cell(book, now, cur.block)
            return Resolution(PairState.LOST if new is None else PairState.PENDING, new,
                              msgs + (new.claims if new else ()))
        if book.holds(self.agent_id, ClaimKind.CELL, cur.cell, now):
            return Resolution(PairState.CONFIRMED, Pair(cur.block, cur.cell, cur.t))
        return Resolution(PairState.PENDING, Pair(cur.block, cur.cell, cur.t))

    def _release_cell(self, book: ClaimBook, now: float, cur: Pair) -> tuple[Claim, ...]:
        t = max(now, cur.t)
        m = Claim(self.agent_id, t, ClaimKind.CELL, cur.cell, ClaimAction.RELEASE)
        book.ingest(m)
        self._last_release = t
        self._current = Pair(cur.block, -1, cur.t)
        return (m,)

    def _claim_cell(self, book: ClaimBook, now: float, block: int) -> Pair | None:
        cell = self._free_cell(book, now)
        if cell is None:
            return None
        self._unmark("cell", cell)
        t = self._stamp(now)
        m = Claim(self.agent_id, t, ClaimKind.CELL, cell, ClaimAction.CLAIM)
        book.ingest(m)
        self._current = Pair(block, cell, t, (m,))
        return self._current

    def give_up_block(self, book: ClaimBook, now: float, reason: str,
                      retry_at: float | None = None) -> tuple[Claim, ...]:
        """The block of the pair cannot be reached: mark it unreachable for this agent (until
        ``retry_at``, or for good) and release block and cell; returns the messages."""
        if self._current is None:
            raise ConfigError("pair", None, "no pair in hand to give up")
        self._mark("block", self._current.block, reason, retry_at)
        self._held = False
        return self.abandon(book, now)

    def give_up_cell(self, book: ClaimBook, now: float, reason: str,
                     retry_at: float | None = None) -> tuple[Pair | None, tuple[Claim, ...]]:
        """The cell cannot be reached with the block in the gripper: mark it unreachable for
        this agent, release it and claim the next free cell for the same block. Returns the new
        pair (``None``: no cell left; the block stays claimed, see :meth:`release_block`) and
        the messages."""
        cur = self._current
        if cur is None:
            raise ConfigError("pair", None, "no pair in hand to give up")
        now = self._check(book, now)
        self._held = True
        msgs: tuple[Claim, ...] = ()
        if cur.cell >= 0:
            self._mark("cell", cur.cell, reason, retry_at)
            msgs = self._release_cell(book, now, cur)
        new = self._claim_cell(book, now, cur.block)
        return new, msgs + (new.claims if new else ())

    def hold_block(self) -> None:
        """The pair's block is now in the gripper (only its cell may change from here)."""
        self._held = self._current is not None

    def release_block(self, book: ClaimBook, now: float, reason: str,
                      retry_at: float | None = None) -> tuple[Claim, ...]:
        """The held block was put down again where it was picked (no cell for it): release its
        claim and mark it unreachable for this agent (another may still place it)."""
        cur = self._current
        if cur is None:
            raise ConfigError("pair", None, "no block in hand to release")
        now = self._check(book, now)
        t = max(now, cur.t)
        m = Claim(self.agent_id, t, ClaimKind.BLOCK, cur.block, ClaimAction.RELEASE)
        book.ingest(m)
        msgs: tuple[Claim, ...] = (m,)
        if cur.cell >= 0:
            m2 = Claim(self.agent_id, t, ClaimKind.CELL, cur.cell, ClaimAction.RELEASE)
            book.ingest(m2)
            msgs += (m2,)
        self._mark("block", cur.block, reason, retry_at)
        self._last_release = t
        self._current = None
        self._held = False
        return msgs

    def complete(self, book: ClaimBook, now: float) -> tuple[Claim, ...]:
        """The block is placed: mark block and cell DONE, drop the pair; returns the messages."""
        return self._finish(book, now, ClaimAction.DONE)

    def abandon(self, book: ClaimBook, now: float) -> tuple[Claim, ...]:
        """Give the pair up: release block and cell, drop the pair; returns the messages."""
        return self._finish(book, now, ClaimAction.RELEASE)

    def _finish(self, book: ClaimBook, now: float, action: ClaimAction) -> tuple[Claim, ...]:
        now = self._check(book, now)
        if self._current is None:
            raise ConfigError("pair", None, f"no pair in hand to {action.value}")
        t = max(now, self._current.t)
        msgs = self._send(book, t, action)
        if action is ClaimAction.RELEASE:
            self._last_release = t
        self._current = None
        self._held = False
        return msgs

    def finished(self, book: ClaimBook) -> bool:
        """True when nothing is left for this agent: every allowed cell or every block in its
        preference list is DONE (and no pair is in hand)."""
        if not isinstance(book, ClaimBook):
            raise ConfigError("book", book, "must be a ClaimBook")
        if self._current is not None:
            return False
        cells_left = any(not book.done(ClaimKind.CELL, c) for c in self.order
                         if c not in self.unreachable_cells)
        blocks_left = any(not book.done(ClaimKind.BLOCK, b) for b in self.assignment.blocks
                          if b not in self.unreachable_blocks)
        return not (cells_left and blocks_left)
