"""The robot agent: one robot's controller, fed by messages, composing the agent's parts.

:class:`RobotAgent` owns the controller (:class:`dvmc.controller.VMController`), the claim book
and the task selector, and each control cycle (:meth:`RobotAgent.step`) calls its parts in a
fixed order: drain the messages (:class:`~dvmc.agent.neighbours.Neighbours`,
:class:`~dvmc.agent.hands.Hands`, the claims, the gripper and the block tracker of
:class:`~dvmc.agent.pickplace.PickPlace`, the negotiation messages), the lease every 50 cycles,
the neighbour feed and the hands' classification every ``interest.eval_period`` cycles, the
supervisor every ``supervisor_period`` cycles (the task, the give-up rule of
:mod:`dvmc.agent.giveup`, the negotiation of :mod:`dvmc.agent.negotiate`, the floors), then the
controller, then its own state. The behaviour is described in :mod:`dvmc.agent`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from typing import Any, Protocol

import numpy as np

from dvmc.body.points import BodyParams
from dvmc.controller import ControlOutput, Observation, VMController
from dvmc.errors import ConfigError, MessageError, check_positive
from dvmc.events import Event, EventKind, Origin
from dvmc.interest import SLOW_TOPIC, InterestParams, NeighbourFeed
from dvmc.messages import (
    BlockObservation,
    Claim,
    ClaimKind,
    GripperState,
    HandObservation,
    NegotiationBid,
    PriorityRelease,
    RobotState,
    Status,
)
from dvmc.robot import NQ, UR5Model
from dvmc.task import Assignment, ClaimBook, Layout, PickPlaceSequence, TaskSelector

from .giveup import GiveUp, Progress
from .hands import _NO_HANDS, Hands, _Hand
from .negotiate import FULL, Mode, Negotiation
from .neighbours import Neighbours, _Neighbour
from .params import AgentConfig
from .pickplace import PickPlace

log = logging.getLogger(__name__)
_F64 = np.dtype(np.float64)
_NEVER = 1 << 62   # a cycle no run reaches (periodic work that is off)
_new_tuple = tuple.__new__  # an Observation without the NamedTuple constructor's Python frame


class _Transport(Protocol):  # structural: dvmc.transport.Transport satisfies it
    def publish(self, topic: str, msg: Any) -> None: ...
    def subscribe(self, topic_prefix: str) -> Any: ...


class RobotAgent:
    """One robot: controller + task + negotiation, talking to others only through messages.

    The parts are built from ``config`` once, at construction: they keep that configuration
    (replacing ``agent.config`` later does not reach them). ``body`` goes to the controller
    (:class:`dvmc.body.points.BodyParams`: which body model its avoidance acts on)."""

    def __init__(
        self,
        config: AgentConfig,
        model: UR5Model,
        q0: np.ndarray,
        layout: Layout,
        assignment: Assignment,
        order: list[int] | tuple[int, ...],
        transport: _Transport,
        *,
        rest_position: np.ndarray | None = None,
        negotiator: Any | None = None,
        claim_settle_s: float = 0.05,
        candidates: tuple[int, ...] | list[int] | None = None,
        interest: InterestParams | None = None,
        hand_radius_m: float | None = None,
        negotiation_candidates: tuple[int, ...] | list[int] | None = None,
        body: BodyParams | None = None,
    ) -> None:
        self.config = config
        self.id = config.robot_id
        self.agent_id = config.agent_id
        self.model = model
        self.layout = layout
        self.ctrl = VMController(model, q0, config.controller, body=body)
        self.book = ClaimBook(settle_s=claim_settle_s)
        self.selector = TaskSelector(self.agent_id, assignment, order)
        #: with a neighbourhood, only claims on this agent's own blocks and cells are kept (the
        #: claim book decides each item from that item's claims alone)
        self._my_items: set[tuple[ClaimKind, int]] | None = None if candidates is None else (
            {(ClaimKind.BLOCK, b) for b in assignment.blocks}
            | {(ClaimKind.CELL, c) for c in assignment.cells})
        self.transport = transport
        # the other robots' states and negotiation: by neighbour list (dvmc.interest), or every
        # robot with candidates=None
        self.interest = interest if interest is not None else InterestParams(
            enabled=candidates is not None)
        self.feed = NeighbourFeed(transport, self.id, candidates, self.interest, config.dt,
                                  negotiation_candidates=negotiation_candidates)
        #: hands farther than this from every body point are left out of the mechanism until the
        #: next evaluation (None: every hand; dvmc.neighbourhood gives the radius)
        self.hand_radius_m = None if hand_radius_m is None else check_positive(
            "hand_radius_m", hand_radius_m)
        self._sub_claim = transport.subscribe(Claim.TOPIC)
        self._sub_hand = transport.subscribe(HandObservation.TOPIC)
        self._sub_gripper = transport.subscribe(f"{GripperState.TOPIC}/{self.id}")
        self._sub_block = transport.subscribe(BlockObservation.TOPIC)
        self.negotiator = negotiator
        self.rest_position = (
            self.ctrl.virtual.kinematics().tool.copy() if rest_position is None
            else np.asarray(rest_position, dtype=float)
        )
        self.status = Status.IDLE
        #: what this agent did and noticed (:class:`dvmc.events.Event`, origin ``AGENT``)
        self.events: list[Event] = []
        # ---- the parts (each one concept; they share the book, the selector, the controller)
        log_event = self.log_event
        self._neighbours = Neighbours(config, self.selector, self.book, layout, self.feed,
                                      log_event, model)
        #: the centre of the grid this robot works at (the nearest to its base)
        home_grid = layout.grid_near(model.base_position).center_array
        self._hands = Hands(config, home_grid, self.hand_radius_m, log_event)
        self._progress = Progress(config, self._neighbours, negotiator is not None)
        self._pickplace = PickPlace(config, layout, self.selector, self.book, self.ctrl,
                                    self.rest_position, self._progress, log_event,
                                    self._publish)
        self._giveup = GiveUp(config, self._pickplace, self._neighbours, self.selector,
                              self.book, self.ctrl, log_event, self._publish)
        self._negotiation = Negotiation(config, negotiator, transport, self.ctrl,
                                        self._neighbours, self._pickplace, log_event)
        # what every cycle calls, bound once
        self._take_states = self._neighbours.take_all
        self._heard = self._neighbours.heard
        self._foreign_points = self._neighbours.foreign_points
        self._hand_arrays = self._hands.arrays
        self._drain_claims = self._sub_claim.drain
        self._drain_hands = self._sub_hand.drain
        self._drain_gripper = self._sub_gripper.drain
        self._drain_blocks = self._sub_block.drain
        #: a transport whose subscriptions show their queue (``queue``: the in-process bus) is
        #: drained only where something is queued
        self._peek = all(isinstance(getattr(s, "queue", None), list) for s in (
            self._sub_claim, self._sub_hand, self._sub_gripper, self._sub_block))
        self._drain_states = self.feed.drain_states
        self._drain_negotiation = self.feed.drain_negotiation
        #: the cycle number of the next ``step`` (a process agent sets it to the world's tick,
        #: which may skip numbers under load)
        self.cycle = 0
        self._prev_cycle = -1    # the cycle of the previous step (when periodic work is due)
        self._due: tuple[int, ...] | None = None   # (_due_after; built at the first step)
        self._eval_due = True
        self._dropped_claims = 0
        self.last: ControlOutput | None = None
        self._mode: Mode = FULL
        self._holding = -1
        self._z_tool: float | None = None
        self._prioritised = False
        self._dt = config.dt
        self._supervisor_period = config.supervisor_period
        self._state_period = config.state_period
        self._state_topic = f"{RobotState.TOPIC}/{self.id}"
        self._slow_topic = f"{SLOW_TOPIC}/{self.id}"
        self._slow_period = self.interest.slow_period if self.interest.enabled else 0
        self._eval_period = self.interest.eval_period
        #: every message delivered into this agent's subscriptions (states, claims, negotiation,
        #: hands, gripper, blocks), counted when drained, by topic category
        #: (dvmc.interest.topic_category)
        self.received: dict[str, int] = dict.fromkeys(
            ("state/robot", "state/slow", "claim", "negotiation", "perception/hand",
             "gripper/state", "perception/block"), 0)
        self.t_first: float | None = None
        self.t_last: float | None = None

    # ---------------------------------------------------------------- what the parts hold
    @property
    def neighbours(self) -> dict[int, _Neighbour]:
        """The other robots heard: robot id -> its latest state and when it was heard."""
        return self._neighbours.by_id

    @property
    def heard(self) -> dict[str, float]:
        """Agent id -> when it was last heard (states and claims)."""
        return self._neighbours.heard

    @property
    def hands(self) -> dict[int, _Hand]:
        """Human id -> the latest observation of its hand and its velocity."""
        return self._hands.by_id

    @property
    def hand_observations(self) -> dict[int, int]:
        """Accepted hand observations per human id."""
        return self._hands.observations

    @property
    def far_hands(self) -> set[int]:
        """Hands classified far (a new hand counts as near)."""
        return self._hands.far

    @property
    def blocks_seen(self) -> dict[int, tuple[float, np.ndarray]]:
        """Where each block was last seen (block id -> (t_capture, (3,) centre))."""
        return self._pickplace.blocks_seen

    @property
    def gripper(self) -> GripperState | None:
        """The newest reading of this robot's gripper (None: no physical gripper)."""
        return self._pickplace.gripper

    @property
    def sequence(self) -> PickPlaceSequence | None:
        """The waypoint sequence of the current pair (None between pairs)."""
        return self._pickplace.sequence

    @property
    def finished(self) -> bool:
        """No item left this robot may take: it rests."""
        return self._pickplace.finished

    @property
    def dropped_messages(self) -> int:
        """Messages dropped as malformed, unknown or from the future."""
        return (self._neighbours.dropped + self._dropped_claims + self._hands.dropped
                + self._pickplace.dropped)

    @property
    def holding(self) -> int:
        """The block in the gripper (-1: none)."""
        return self._pickplace.holding

    @property
    def holding_pending(self) -> bool:
        """The block is in the gripper and the robot is settling a (new) cell for it."""
        return self._pickplace.holding_pending

    def current_status(self) -> Status:
        return self._pickplace.current_status()

    def pick_position(self, b: int) -> np.ndarray:
        """Where to pick block ``b`` (:meth:`dvmc.agent.pickplace.PickPlace.pick_position`)."""
        return self._pickplace.pick_position(b)

    def frozen_neighbours(self, t: float, point: np.ndarray, radius: float) -> list[int]:
        """Ids of the robots not heard for ``neighbour_timeout_s`` with a body point within
        ``radius`` of ``point``."""
        return self._neighbours.frozen_near(t, point, radius)

    def foreign_points(self) -> np.ndarray:
        """The body points of the other robots in the mechanism
        (:meth:`dvmc.agent.neighbours.Neighbours.foreign_points`)."""
        return self._neighbours.foreign_points()

    def hand_arrays(self, t: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Perceived hands (H, 21, 3) and velocities (H, 21, 3) for the controller
        (:meth:`dvmc.agent.hands.Hands.arrays`)."""
        return self._hands.arrays(t, self.last)

    # ---------------------------------------------------------------- messages
    def _drain(self, t: float) -> list[NegotiationBid | PriorityRelease]:
        rx = self.received
        # the slow tier only on the cycles that re-evaluate the near set (NeighbourFeed)
        states, n_slow = self._drain_states(self._eval_due)
        if states:
            rx["state/robot"] += len(states) - n_slow
            if n_slow:
                rx["state/slow"] += n_slow
            self._take_states(states, t)
        # (with queues to read, the in-process bus's, a drain only where one holds something)
        every = not self._peek
        if every or self._sub_claim.queue:
            claims = self._drain_claims()
            if claims:
                rx["claim"] += len(claims)
                self._take_claims(claims, t)
        if every or self._sub_hand.queue:
            hands = self._drain_hands()
            if hands:
                rx["perception/hand"] += len(hands)
                self._hands.take(hands, t)
        if every or self._sub_gripper.queue:
            grip = self._drain_gripper()
            if grip:
                rx["gripper/state"] += len(grip)
                self._pickplace.take_gripper(grip)
        if every or self._sub_block.queue:
            blocks = self._drain_blocks()
            if blocks:
                rx["perception/block"] += len(blocks)
                self._pickplace.take_blocks(blocks, t)
        neg = self._drain_negotiation()
        if neg:
            rx["negotiation"] += len(neg)
            neg = [m for m in neg if isinstance(m, NegotiationBid | PriorityRelease)]
        return neg

    def _take_claims(self, claims: list, t: float) -> None:
        """Claims into the claim book (those on items this agent may take), their senders heard
        at ``t``; a malformed claim is dropped, counted and logged."""
        mine = self._my_items
        heard = self._heard
        for msg in claims:
            if mine is not None and type(msg) is Claim and (msg.kind, msg.item) not in mine:
                continue   # an item this agent may never take: its claims cannot matter here
            try:
                self.book.ingest(msg)
            except (MessageError, ConfigError) as exc:
                self._dropped_claims += 1
                log.warning("robot %d dropped a bad claim: %s", self.id, exc)
                continue
            heard[msg.agent_id] = max(heard.get(msg.agent_id, t), t)

    def _expire(self, t: float) -> None:
        """The lease (:meth:`dvmc.agent.neighbours.Neighbours.expire`), and the items under each
        silent robot's arm marked unreachable — the current pair given up if it uses one."""
        for nb in self._neighbours.expire(t):
            marked, why = self._neighbours.mark_under(t, nb)
            if marked:
                self._giveup.give_up_marked(t, marked, why, self.last)

    def report_frozen(self, t: float) -> None:
        """A protective stop: publish one last state with status ``frozen`` (the others need not
        wait for the lease); the caller then stops stepping this agent."""
        out = self.last
        if out is None:
            return
        self.status = Status.FROZEN
        self.transport.publish(self._state_topic, RobotState.unchecked(
            self.id, float(t), self.cycle, out.points, out.tool, Status.FROZEN, self._holding,
            False))

    def log_event(self, t: float, kind: EventKind, info: dict[str, Any]) -> None:
        self.events.append(Event(t, self.agent_id, kind, info, Origin.AGENT))

    def _publish(self, msgs: Iterable[Claim]) -> None:
        for m in msgs:
            self.transport.publish(Claim.TOPIC, m)

    def traffic(self) -> dict[str, Any]:
        """Messages this agent received from the other agents (what its controller, task,
        negotiation and gripper handling drained), in total and per simulated second, by topic
        category, and its neighbour feed (:meth:`dvmc.interest.NeighbourFeed.summary`)."""
        span = (self.t_last - self.t_first + self._dt) if self.t_first is not None else 0.0
        total = sum(self.received.values())
        return {"messages_received": total,
                "messages_per_s": round(total / span, 3) if span > 0 else None,
                "received_by_topic": dict(self.received), "span_s": round(span, 6),
                **self.feed.summary()}

    # ---------------------------------------------------------------- supervisor
    def _task(self, t: float, tool: np.ndarray) -> None:
        """The task's supervisor cycle, then the give-up when the give-up rule says so."""
        if self._pickplace.task(t, tool, not self._mode.goal_active):
            self._giveup.give_up(t, tool)

    def _unyielding_near(self, t: float) -> bool:
        """While prioritised: a living robot that does not yield to this robot is near
        (:meth:`dvmc.agent.negotiate.Negotiation.unyielding_near`)."""
        return self._negotiation.unyielding_near(t, self.last)

    def _supervise(self, t: float, neg_msgs: list) -> None:
        """The supervisor (every ``supervisor_period`` cycles): task, claims, negotiation, and
        what the control cycles in between use of them (mode, held block, floor, status)."""
        tool = self.ctrl.virtual.kinematics().tool if self.last is None else self.last.tool
        self._task(t, tool)
        self._mode = self._negotiation.mode(t, tool, neg_msgs, self.last)
        self._holding = holding = self._pickplace.holding
        self._z_tool = self._pickplace.tool_floor(tool, holding)
        self.status = self._pickplace.current_status()
        self._prioritised = self.negotiator is not None and self.negotiator.prioritised

    # ---------------------------------------------------------------- control
    def step(self, t: float, q_measured: np.ndarray) -> np.ndarray:
        """One control cycle at time ``t`` with the arm at ``q_measured``; returns ``q_d``."""
        if type(q_measured) is not np.ndarray or q_measured.dtype != _F64:
            q_measured = np.asarray(q_measured, dtype=float)
        # a sum is non-finite iff some entry is (or it overflows: equally unusable)
        if q_measured.shape != (NQ,) or not math.isfinite(sum(q_measured.tolist())):
            raise ConfigError("q_measured", q_measured, "must be 6 finite joint angles")
        return self.step_unchecked(t, q_measured)

    def _due_after(self, prev: int) -> tuple[int, ...]:
        """The first cycle after ``prev`` at which each periodic work is due (a multiple of its
        period: the near set's evaluation, the lease, the supervisor, the state, the slow
        tier), and the first at which any of them but a state every cycle is due; kept in
        ``_due``."""
        due = [(prev // p + 1) * p for p in (self._eval_period, 50, self._supervisor_period,
                                              self._state_period)]
        sp = self._slow_period
        due.append((prev // sp + 1) * sp if sp else _NEVER)
        due.append(min(due[:3] + due[4:]) if self._state_period == 1 else min(due))
        self._due = out = tuple(due)
        return out

    def step_unchecked(self, t: float, q_measured: np.ndarray) -> np.ndarray:
        """:meth:`step` for a caller whose ``q_measured`` is a finite float64 ``(6,)`` array it
        made itself (the world's arm: its servo's output); the same cycle, without the check."""
        # Periodic work ("every p-th cycle") is due when a multiple of p was reached since the
        # previous step: cycle // p > prev // p. With consecutive cycles this is cycle % p == 0;
        # with cycle numbers that skip (a process agent follows the world's ticks, which a loaded
        # machine skips), work is never skipped with them.
        cycle = self.cycle
        due = self._due
        prev = self._prev_cycle if self._prev_cycle < cycle else cycle - 1
        if due is None or prev != self._prev_cycle:
            due = self._due_after(prev)
        self._prev_cycle = cycle
        self._eval_due = eval_due = cycle >= due[0]
        neg_msgs = self._drain(t)
        if self.t_first is None:
            self.t_first = t
        self.t_last = t
        if cycle >= due[1]:
            self._expire(t)
        last = self.last
        if eval_due and last is not None:
            self._neighbours.update_feed(last.points)
            if self.hand_radius_m is not None:
                self._hands.classify(last.points)
        if cycle >= due[2] or neg_msgs:
            self._supervise(t, neg_msgs)
        goal_active, avoid_active = self._mode
        if self._hands.by_id:
            hands, hand_vel = self._hand_arrays(t, last)
        else:   # (no hand held: what Hands.arrays returns then)
            hands, hand_vel = _NO_HANDS, None
        obs = _new_tuple(Observation, (q_measured, self._foreign_points(), hands, hand_vel,
                                       goal_active, avoid_active, self._z_tool))
        # the controller refuses a non-finite observation or a diverging virtual robot (its
        # output is finite), so nothing non-finite is ever published as a state
        self.last = out = self.ctrl.step(obs, t, self._dt)
        if self._state_period == 1 or cycle >= due[3]:
            state = RobotState.unchecked(self.id, float(t), cycle, out.points, out.tool,
                                         self.status, self._holding, self._prioritised)
            self.transport.publish(self._state_topic, state)
            if self._slow_period and cycle >= due[4]:
                self.transport.publish(self._slow_topic, state)
        if cycle >= due[5]:
            self._due = self._due_after(cycle)
        self.cycle = cycle + 1
        return out.q_d
