"""The other robots as one agent hears them: their latest states, the lease, frozen robots.

:class:`Neighbours` keeps the newest :class:`~dvmc.messages.RobotState` of every other robot
(late or duplicated states are ignored), the time each agent was last heard (states and claims),
and the body points its controller avoids (:meth:`Neighbours.foreign_points`).

* **Frozen.** A robot not heard for ``neighbour_timeout_s`` — or whose state says ``frozen`` (a
  protective stop it reported: frozen at once) — is frozen: its last points stay in the
  avoidance springs (:meth:`Neighbours.frozen_near` lists those near a point).
* **Lease.** An agent not heard for ``lease_s`` has its claims released in this agent's claim
  book (:meth:`Neighbours.expire`); a block it last reported holding is marked used instead.
* **An obstacle of known geometry.** When a robot's lease expires, every item of this robot's
  share is judged against that robot's fitted capsules rebuilt from its last points
  (:mod:`dvmc.agent.frozen`): an item whose approach (the tool, gripper and held block swept
  from ``approach_height`` down to it, and this robot's body at the two ends) passes closer than
  ``frozen_clearance_m`` (the body margin, 10 mm) to them is marked unreachable
  (:meth:`Neighbours.mark_under`, reason ``under frozen robot/N: gap ...``); heard again, the
  robot's marks are lifted. While this robot works on an item that clears a frozen robot and
  its body keeps the margin from that robot's, that robot is left out of the avoidance
  (:meth:`Neighbours.approach`, :meth:`Neighbours.update_feed`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from dvmc.events import EventKind
from dvmc.ids import AgentId
from dvmc.interest import NeighbourFeed
from dvmc.messages import Claim, ClaimAction, ClaimKind, RobotState, Status
from dvmc.robot import UR5Model
from dvmc.task import ClaimBook, Layout, Pair, TaskSelector
from dvmc.task.sequence import STEP_LIFT, STEP_RELEASE

from .frozen import UNDER, FrozenReach, under_reason
from .params import AgentConfig

log = logging.getLogger(__name__)

LogEvent = Callable[[float, EventKind, dict[str, Any]], None]


def _never() -> bool:
    return False


@dataclass
class _Neighbour:
    state: RobotState
    t_heard: float
    agent_id: AgentId


class Neighbours:
    """The other robots' states, when each agent was last heard, and the marks made under
    frozen arms (module docstring). ``by_id``: robot id -> its neighbour record, in the order
    first heard; ``heard``: agent id -> time last heard (``-inf``: reported frozen).
    ``model``: this robot's model, for the arm's poses in the reach judgement (None: the
    approach columns only, :class:`dvmc.agent.frozen.FrozenReach`)."""

    def __init__(self, config: AgentConfig, selector: TaskSelector, book: ClaimBook,
                 layout: Layout, feed: NeighbourFeed, log_event: LogEvent,
                 model: UR5Model | None = None) -> None:
        self.config = config
        self.id = config.robot_id
        self.selector = selector
        self.book = book
        self.layout = layout
        self.feed = feed
        self.log_event = log_event
        self.by_id: dict[int, _Neighbour] = {}
        self.heard: dict[str, float] = {}
        self.dropped = 0           # messages that were not robot states
        self.foreign = np.zeros((0, 3))
        #: the foreign points are rebuilt at the next call (a new state, the near set changed)
        self.foreign_dirty = True
        #: the neighbours whose points are in the mechanism (foreign_points), in the order they
        #: were first heard; None: to be rebuilt (a new neighbour, or the near set changed)
        self.in_field: list[_Neighbour] | None = None
        #: robot id -> the items marked unreachable when its lease expired (kind, item)
        self.marked_under: dict[int, list[tuple[str, int]]] = {}
        #: the frozen robots' reach tables and the ones left out of the avoidance
        self.reach = FrozenReach(config.frozen_clearance_m, config.task.approach_height, model)
        self._centers: np.ndarray | None = None   # the layout's cell centres, once needed
        self._updates = 0         # calls of update_feed so far
        self._fresh_until = 0     # the reach target lapses after this many (approach)
        #: the last pair a sequence ran for (approach), and whether its block was being put
        #: back where it was picked then: where the rise after its release starts
        self._last_pair: Pair | None = None
        self._returned = False
        #: True while the held block goes back where it was picked (not parked off the grid);
        #: the give-up part sets it from the pick-and-place task (GiveUp)
        self.returning: Callable[[], bool] = _never

    # ------------------------------------------------------------ states
    def take(self, msg: Any, t: float) -> bool:
        """Keep ``msg`` if it is the newest state of another robot; True if it was."""
        if type(msg) is not RobotState and not isinstance(msg, RobotState):
            self.dropped += 1
            return False
        rid = msg.robot_id
        if rid == self.id:
            return False
        nb = self.by_id.get(rid)
        if nb is None:
            self.by_id[rid] = nb = _Neighbour(msg, t, AgentId.robot(rid))
            self.in_field = None
        elif msg.seq <= nb.state.seq:
            return False  # late or duplicated: keep the newest
        nb.state = msg
        nb.t_heard = t
        self.heard[nb.agent_id] = t
        if msg.status is Status.FROZEN:
            # it reports its own stop: frozen now, its lease ends at the next check
            nb.t_heard = -math.inf
            self.heard[nb.agent_id] = -math.inf
            self.log_event(t, EventKind.NEIGHBOUR_REPORTED_FROZEN, {"robot": rid})
        if self.marked_under and rid in self.marked_under:
            self.unmark_under(t, rid)
        reach = self.reach
        if reach.robots and rid in reach.robots:
            reach.forget(rid)
            self.in_field = None
        self.foreign_dirty = True
        return True

    def take_all(self, msgs: list, t: float) -> None:
        """:meth:`take` of each of ``msgs`` in turn (a cycle's states in one call)."""
        by_id = self.by_id
        heard = self.heard
        me = self.id
        reach = self.reach
        for msg in msgs:
            if type(msg) is not RobotState and not isinstance(msg, RobotState):
                self.dropped += 1
                continue
            rid = msg.robot_id
            if rid == me:
                continue
            nb = by_id.get(rid)
            if nb is None:
                by_id[rid] = nb = _Neighbour(msg, t, AgentId.robot(rid))
                self.in_field = None
            elif msg.seq <= nb.state.seq:
                continue   # late or duplicated: keep the newest
            nb.state = msg
            nb.t_heard = t
            heard[nb.agent_id] = t
            if msg.status is Status.FROZEN:
                nb.t_heard = -math.inf
                heard[nb.agent_id] = -math.inf
                self.log_event(t, EventKind.NEIGHBOUR_REPORTED_FROZEN, {"robot": rid})
            if self.marked_under and rid in self.marked_under:
                self.unmark_under(t, rid)
            if reach.robots and rid in reach.robots:
                reach.forget(rid)
                self.in_field = None
            self.foreign_dirty = True

    def update_feed(self, own_points: np.ndarray) -> None:
        """Re-evaluate the neighbour feed's near set from this robot's body points, and which
        frozen robots are left out of the avoidance (:meth:`FrozenReach.update`)."""
        if self.by_id and self.feed.update(
                own_points, {j: nb.state.points for j, nb in self.by_id.items()}):
            self.foreign_dirty = True
            self.in_field = None
        self._updates += 1
        if self.reach.robots:
            if self._updates > self._fresh_until:
                self.reach.set_target(None)     # no sequence asked for it lately
            if self.reach.update(own_points):
                self.foreign_dirty = True
                self.in_field = None

    def _located(self, kind: str, item: int) -> tuple[str, int, np.ndarray]:
        """``(kind, item, position)``: a block's layout position, a cell's centre."""
        if kind == "block":
            return kind, item, self.layout.blocks[item]
        if self._centers is None:
            self._centers = self.layout.cell_centers()
        return kind, item, self._centers[item]

    @staticmethod
    def _set_down(pair: Pair, returned: bool) -> tuple[str, int] | None:
        """Where ``pair``'s block is set down: its cell, or (put back where it was picked,
        ``returned``) the block's own place; None: parked off the grid."""
        if pair.cell >= 0:
            return "cell", pair.cell
        return ("block", pair.block) if returned else None

    def _item(self, step: int) -> tuple[str, int, np.ndarray] | None:
        """The item this robot works on at ``step`` of its sequence (:mod:`dvmc.task.sequence`):
        the current pair's block up to the lift, then where the block is set down (its cell;
        put back where it was picked, the block's own place, whose column is the same; none
        while it is parked off the grid); with no pair after the release, where the last
        pair's block was set down: the rise from there is its approach column."""
        pair = self.selector.current
        if pair is None:
            if step < STEP_RELEASE or self._last_pair is None:
                return None
            key = self._set_down(self._last_pair, self._returned)
        elif step <= STEP_LIFT:
            return "block", pair.block, self.layout.blocks[pair.block]
        else:
            key = self._set_down(pair, pair.cell < 0 and self.returning())
        return None if key is None else self._located(*key)

    def approach(self, step: int) -> None:
        """This robot's sequence is at ``step`` (called every supervisor cycle while it runs):
        the item it works on (:meth:`_item`; in the retreat after a release, the cell just
        filled) is the target of :class:`FrozenReach`, whose approach may leave a frozen robot
        out of the avoidance; with no such call for a supervisor period the target lapses
        (:meth:`update_feed`: the sequence ended or was given up)."""
        pair = self.selector.current
        if pair is not None:
            self._last_pair = pair
            self._returned = pair.cell < 0 and self.returning()
        if not self.reach.robots:
            return
        item = self._item(step)
        self.reach.set_target(*(item if item is not None else (None,)))
        period = getattr(getattr(self.feed, "params", None), "eval_period", 1)
        self._fresh_until = self._updates + math.ceil(self.config.supervisor_period / period) + 1

    def clears(self, rids: list[int], step: int) -> bool:
        """True when the approach of the item at ``step`` (:meth:`_item`) clears every frozen
        robot of ``rids`` by the margin: they are no reason to give it up."""
        item = self._item(step) if self.reach.robots else None
        return item is not None and self.reach.clears(rids, item[0], item[1])

    def foreign_points(self) -> np.ndarray:
        """The body points of the other robots in the mechanism: every robot heard (no neighbour
        list), or the robots the feed listens to at full rate (``feed.near``: a robot farther
        than ``D_on`` applies no spring above the threshold, :mod:`dvmc.interest`)."""
        if self.foreign_dirty:
            field = self.in_field
            if field is None:   # rebuilt only when the near set or the neighbours change
                if not self.feed.selective:
                    field = list(self.by_id.values())
                else:
                    near = self.feed.near_set
                    field = [nb for j, nb in self.by_id.items() if j in near]
                if self.reach.exempt:
                    field = [nb for nb in field if nb.state.robot_id not in self.reach.exempt]
                self.in_field = field
            pts = [nb.state.points for nb in field]
            if len(pts) == 1:
                self.foreign = pts[0]  # read-only already: no copy needed
            else:
                self.foreign = np.concatenate(pts) if pts else np.zeros((0, 3))
            self.foreign_dirty = False
        return self.foreign

    def frozen_near(self, t: float, point: np.ndarray, radius: float) -> list[int]:
        """Ids of the robots not heard for ``neighbour_timeout_s`` with a body point within
        ``radius`` of ``point``."""
        out = []
        for rid, nb in self.by_id.items():
            if t - nb.t_heard > self.config.neighbour_timeout_s:
                d = float(np.min(np.linalg.norm(nb.state.points - point, axis=1)))
                if d <= radius:
                    out.append(rid)
        return sorted(out)

    # ------------------------------------------------------------ the lease
    def expire(self, t: float) -> Iterator[_Neighbour]:
        """Release the claims of every agent not heard for ``lease_s``; yields each such agent
        that is a known robot (the caller marks its items under the frozen arm before the next
        agent's claims are released)."""
        lease = self.config.lease_s
        for agent, t_heard in list(self.heard.items()):
            if t - t_heard > lease:
                log.info("robot %d: no message from %s for %.2f s: releasing its claims",
                         self.id, agent, t - t_heard)
                self.book.drop_agent(agent)
                self.log_event(t, EventKind.LEASE_EXPIRED, {"agent": agent})
                del self.heard[agent]
                # a block the silent robot last reported holding is still in its gripper: no one
                # else can take it, so it is marked used (not freed) in this agent's book
                aid = AgentId.parse(agent)
                nb = self.by_id.get(aid.num) if aid is not None and aid.is_robot else None
                if nb is not None and nb.state.holding >= 0:
                    self.book.ingest(Claim(agent, nb.state.t, ClaimKind.BLOCK,
                                           nb.state.holding, ClaimAction.DONE))
                    self.log_event(t, EventKind.BLOCK_STRANDED,
                                   {"agent": agent, "block": nb.state.holding})
                if nb is not None:
                    yield nb

    def mark_under(self, t: float, nb: _Neighbour) -> tuple[list[tuple[str, int]], str]:
        """Judge this robot's items beside the frozen robot ``nb`` and mark those its body
        rules out unreachable (module docstring); returns the marked ``(kind, item)`` (kind
        ``"block"`` or ``"cell"``) and the reason's start, ``under frozen robot/N``."""
        rid = nb.state.robot_id
        why = f"{UNDER}{rid}"
        sel = self.selector
        items = [("block", b, self.layout.blocks[b]) for b in sel.assignment.blocks
                 if b not in sel.unreachable_blocks and not self.book.done(ClaimKind.BLOCK, b)]
        centers = self.layout.cell_centers()
        items += [("cell", c, centers[c]) for c in sel.order
                  if c not in sel.unreachable_cells and not self.book.done(ClaimKind.CELL, c)]
        # where the last block was set down (a cell just filled, or put back), which this
        # robot may still be rising from: judged (the rise is its approach column), never
        # marked
        last = self._last_pair
        rise = (self._set_down(last, self._returned)
                if sel.current is None and last is not None else None)
        if rise is not None and all((k, i) != rise for k, i, _ in items):
            items.append(self._located(*rise))
        else:
            rise = None
        out = self.reach.judge(rid, nb.state.points, items)
        if rise is not None:
            out.pop(rise, None)
        self.in_field = None
        marked: list[tuple[str, int]] = []
        reasons: dict[str, str] = {}
        for (kind, item), gap in out.items():
            r = under_reason(rid, gap, self.reach.margin_m)
            (sel.unreachable_blocks if kind == "block" else sel.unreachable_cells)[item] = r
            sel.retry_at.pop((kind, item), None)
            marked.append((kind, item))
            reasons[f"{kind}/{item}"] = r
        if not marked:
            return marked, why
        self.marked_under.setdefault(rid, []).extend(marked)
        self.log_event(t, EventKind.MARKED_UNREACHABLE, {
            "reason": why, "blocks": [i for k, i in marked if k == "block"],
            "cells": [i for k, i in marked if k == "cell"], "gaps": reasons})
        return marked, why

    def unmark_under(self, t: float, rid: int) -> None:
        """Robot ``rid`` is heard again: lift the marks made when it froze."""
        sel = self.selector
        why = f"{UNDER}{rid}:"
        for kind, item in self.marked_under.pop(rid, []):
            book = sel.unreachable_blocks if kind == "block" else sel.unreachable_cells
            if book.get(item, "").startswith(why):
                del book[item]
        self.log_event(t, EventKind.UNMARKED, {"robot": rid})
