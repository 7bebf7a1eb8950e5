"""A robot agent: one robot's controller, task logic and negotiation, fed only by messages.

:class:`RobotAgent` is what runs on each robot (in-process in :mod:`dvmc.sim`, or as its own
process in the distributed runtime). Each control cycle, :meth:`RobotAgent.step` takes the
measured joint state of *its own* arm and returns the joint target ``q_d``; everything it knows
of other agents comes from the messages it drains from its transport handle:

* ``state/robot/<id>`` — other robots' 12 body points, tool, status (:class:`RobotState`);
* ``claim`` — block and cell claims of every agent, robot or human (:class:`Claim`);
* ``negotiation/...`` — priority rounds (:mod:`dvmc.negotiation`);
* ``perception/hand/<id>`` — perceived hand keypoints (:class:`HandObservation`);
* ``perception/block/<id>`` — where a block was seen (:class:`BlockObservation`), sent only by a
  world whose blocks can be pushed (MuJoCo's block tracker). The agent picks a block where it
  was last seen resting on the table (else at the layout's position); a block seen more than
  ``BLOCK_MOVED_M`` from where the current pick aims, before the grasp is commanded, re-aims
  the pick (``block_moved`` event; a descent first goes back above the block);
* ``gripper/state/<own id>`` — its own gripper's reading (:class:`GripperState`), sent only by a
  world with a physical gripper (MuJoCo). While the agent holds a block, a closed gripper
  narrower than the block by more than ``GRIPPER_EMPTY_MARGIN_M`` holds nothing: the block
  slipped or was never caught. The agent then reports ``block_lost``, marks the block used
  (it is no longer where anyone would look for it: a DONE claim), releases the cell for another
  block and goes on with the next pair.

It publishes its own :class:`RobotState` every ``state_period`` cycles and its claims when it
makes them. The transport is any object with ``publish(topic, msg)`` and ``subscribe(prefix)``
(see :class:`dvmc.transport.Transport`); this module does not import a transport.

Two rates. The virtual model controller runs every control cycle (500 Hz); the *supervisor* —
the pick-and-place state machine, claims and the negotiation (stall detection included) — runs
every ``supervisor_period`` cycles (default 5: 100 Hz), and at once on any cycle that brings a
negotiation message. Everything the supervisor decides on is slower than 10 ms (claims settle in
50 ms, bids close after 70 ms, a stall is 0.3 s of ρ > 4 N, a grasp takes 0.5 s), so the slower
rate changes no decision; it saves the per-cycle Python work the workcell benchmark measures.
``supervisor_period = 1`` runs everything every cycle.

Neighbourhood (issue 12): with ``candidates`` (the robots whose reach spheres meet this one's,
:func:`dvmc.interest.candidate_sets`) the agent listens by neighbour list through a
:class:`dvmc.interest.NeighbourFeed`: full-rate states of the robots within ``D_on`` of its body
points, 20 Hz states of the other candidates, nothing from the rest; its controller applies the
springs of the full-rate robots only (the others are beyond every spring's cut-off) and of the
hands within ``hand_radius_m`` (:mod:`dvmc.neighbourhood`), both re-evaluated every
``interest.eval_period`` cycles; it keeps only claims on its own blocks and cells. Negotiation
messages come from ``negotiation_candidates`` (default: the candidates; local rounds need every
robot within twice their radius). Without candidates it listens to every robot and applies all
pairs.

Stale neighbours: a robot whose state has not been heard for ``neighbour_timeout_s`` is not
forgotten: its last published body points stay in the avoidance springs (it may still be there);
after ``lease_s`` its block and cell claims are released in this agent's claim book
(:meth:`dvmc.task.ClaimBook.drop_agent`) so the remaining agents can finish its share — except a
block it last reported holding, which stays in its gripper and is marked used instead.

Frozen neighbours and work this robot cannot reach (a robot in a protective stop, crashed or
paused in the middle of the table):

* **A static obstacle.** A neighbour not heard for ``neighbour_timeout_s`` is *frozen* for this
  agent: its last body points stay in the avoidance springs; it is not negotiated with (the
  negotiator gets the distance to the closest *living* robot only, so a stall against a frozen
  arm alone sends no bid); and while this robot holds the priority it keeps its full robot
  avoidance whenever a frozen robot is within ``frozen_guard_m`` of its tool, or a living robot
  that does not yield to it (local rounds: its tool beyond ``local_radius_m`` of the winner's
  bid position) within ``frozen_guard_m`` of its body points (priority drops avoidance only
  toward robots that yield).
* **Giving up.** The supervisor tracks the distance ``d`` from the tool to the current
  waypoint. Progress is a new waypoint, or ``d`` shrinking ``progress_m`` below its best since
  the waypoint began. With no progress for ``give_up_s`` (with or without priority, yielding
  included; ``give_up_frozen_s`` when a frozen robot is within ``frozen_guard_m`` of the tool,
  counted from the end of the last yield: waiting for a living robot's priority period is not
  being blocked by the frozen one)
  the robot gives the target up (without negotiation — the paper's baseline, where a stall
  between living robots is meant to stay a deadlock — only the frozen-robot case applies):
  before the grasp, the *block* is marked unreachable
  for this robot and block and cell are released; with the block in the gripper, the *cell* is
  marked unreachable, released, and another free cell is claimed for the block — or, with no
  cell left, the block is put back where it was picked and released. Marks are this robot's
  own (:class:`dvmc.task.TaskSelector`); another robot may still take the item. A mark caused
  by a frozen robot is for good; one with no frozen robot near (a living robot or a person in
  the way, who may move on) expires after ``retry_s``, so the item is tried again once the
  rest is done — at most ``max_tries`` times, then the mark is for good. Event
  ``gave_up`` (block, cell, reason, the frozen robots near the tool).
* **Under a frozen arm.** When a neighbour's lease expires, every block and cell of this
  robot's share with a frozen link (capsule axis) closer than ``frozen_clearance_m`` to its
  approach (the item and the points up to ``approach_height`` above it) is marked unreachable
  for this robot at once (reason ``under frozen robot/N``), and a pair in hand that uses one is
  given up. If that robot is heard again (a restart), its marks are lifted.
* **Reported stops.** A neighbour whose state says ``frozen`` (a protective stop reported by
  its controller, :meth:`RobotAgent.report_frozen`) is frozen at once: no 0.5 s / 2 s wait.
* **Resuming.** A finished robot looks again every ``recheck_s`` for a free item it may take
  (released by a silent robot's lease, or given up by another), and goes back to work.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from dvmc import neighbourhood as nbh
from dvmc.controller import ControllerParams, ControlOutput, Observation, VMController
from dvmc.errors import ConfigError, MessageError, check_positive
from dvmc.events import Event, EventKind, Origin
from dvmc.ids import AgentId
from dvmc.interest import SLOW_TOPIC, InterestParams, NeighbourFeed
from dvmc.messages import (
    N_HAND_KEYPOINTS,
    BlockObservation,
    Claim,
    ClaimAction,
    ClaimKind,
    GripperState,
    HandObservation,
    NegotiationBid,
    PriorityRelease,
    RobotState,
    Status,
)
from dvmc.negotiation import OwnInfo
from dvmc.robot import NQ, UR5Model
from dvmc.task import Assignment, ClaimBook, Layout, PairState, PickPlaceSequence, TaskSelector
from dvmc.task.sequence import (
    STEP_APPROACH,
    STEP_DESCEND,
    STEP_GRASP,
    STEP_PLACE_DESCENT,
    STEP_RELEASE,
    STEP_RETREAT,
    STEP_TRANSFER,
    WP_CELL,
)

log = logging.getLogger(__name__)

MAX_STALE_SHIFT_M = 0.15
GRIPPER_EMPTY_MARGIN_M = 0.01  # a closed gripper this much narrower than a block holds nothing
#: a block seen farther than this (xy) from where the pick aims re-aims it (perception/block)
BLOCK_MOVED_M = 0.005
#: a seen block rests on the table when its centre is this close to the layout's block height
BLOCK_REST_TOLERANCE_M = 0.005
#: re-aims per pick at most (a block the jaws keep pushing is then grasped where it is aimed)
MAX_REAIMS = 3
#: the carry floor trails the tool by this much [m]: 3 σ of the table barrier (σ = 5 mm), where
#: its force is 150 N · 4 e^-7.5 = 0.3 N
CARRY_FLOOR_BELOW_M = 0.015
def _trailing_floor(prev: float | None, tool_z: float, top: float) -> float:
    """A floor under the tool that only rises: ``CARRY_FLOOR_BELOW_M`` under the highest tool
    height so far (``prev``: the floor until now, None at the start), at most ``top``."""
    z = tool_z - CARRY_FLOOR_BELOW_M
    if prev is not None:
        z = max(z, prev)
    return min(z, top)


_NO_HANDS = np.zeros((0, N_HAND_KEYPOINTS, 3))
_NO_HANDS.setflags(write=False)


class _Transport(Protocol):  # structural: dvmc.transport.Transport satisfies it
    def publish(self, topic: str, msg: Any) -> None: ...
    def subscribe(self, topic_prefix: str) -> Any: ...


@dataclass(frozen=True)
class TaskParams:
    """Pick-and-place timing and geometry (Section IV)."""

    approach_height: float = 0.10
    grasp_time_s: float = 0.5
    release_time_s: float = 0.5
    reach_tolerance_m: float = 0.01
    holding_table_lift: float = 0.02
    #: the gripper is commanded once the tool is at rest in the grasp/release dwell (speed ≤
    #: settle_speed_mps [m/s] for settle_time_s), and gets grip_time_s before the dwell ends
    #: (:class:`dvmc.task.PickPlaceSequence`)
    settle_speed_mps: float = 0.02
    settle_time_s: float = 0.05
    grip_time_s: float = 0.3
    #: leaving a block it set down, a yield does not suspend the goal until the tool is this far
    #: above the place position (block top 1.5 cm above it, jaws 0.6 cm below the tool, margin);
    #: with ``descent_yield_rise``, a yield low in a descent backs it off and rises this far
    #: above its position first
    lift_clear_m: float = 0.04
    #: a yield within ``lift_clear_m`` above the grasp (place) position in its descent backs the
    #: descent off and rises before yielding (README, "The MuJoCo world")
    descent_yield_rise: bool = True
    #: the held block's floor: once lifted, the tool's table barrier follows it up to
    #: ``table + 1.5·block_size + carry_margin_m`` (the held block's bottom ``carry_margin_m``
    #: above the tops of the blocks standing on the table) and keeps it there until the place
    #: descent; None: only ``holding_table_lift``
    carry_margin_m: float | None = 0.015
    #: goal speed [m/s] of the descents to the grasp and place positions (None: the
    #: controller's goal_speed, 0.4): slower, so the tool does not overshoot and ring with the
    #: open jaws around the block (they push it) or the held block on the table (it slides in
    #: the grip); off by default (README, "The MuJoCo world")
    descent_speed_mps: float | None = None
    #: the open gripper's floor: away from a grasp or a release (moving to above a block, the
    #: retreat from a cell, no pick), the tool's table barrier trails CARRY_FLOOR_BELOW_M under
    #: the highest tool height up to ``lift_clear_m`` above the blocks' centres, so a yield or
    #: another robot's push does not sink the open jaws onto the grid and sweep the blocks
    #: there (seen in MuJoCo; README, "The MuJoCo world"); False: the table only
    empty_floor: bool = True

    def __post_init__(self) -> None:
        for name in ("approach_height", "reach_tolerance_m", "settle_speed_mps",
                     "lift_clear_m"):
            check_positive(name, getattr(self, name))
        if self.carry_margin_m is not None:
            check_positive("carry_margin_m", self.carry_margin_m, allow_zero=True)
        for name in ("descent_yield_rise", "empty_floor"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, getattr(self, name), "must be true or false")
        for name in ("grasp_time_s", "release_time_s", "holding_table_lift", "settle_time_s",
                     "grip_time_s"):
            check_positive(name, getattr(self, name), allow_zero=True)
        if self.descent_speed_mps is not None:
            check_positive("descent_speed_mps", self.descent_speed_mps)


@dataclass(frozen=True)
class AgentConfig:
    """Everything one robot agent is configured with."""

    robot_id: int
    controller: ControllerParams = field(default_factory=ControllerParams)
    task: TaskParams = field(default_factory=TaskParams)
    dt: float = 0.002
    state_period: int = 1
    supervisor_period: int = 5
    neighbour_timeout_s: float = 0.5
    lease_s: float = 2.0
    hand_timeout_s: float = 0.5
    hand_stale_growth: float = 0.8
    hand_forget_s: float = 2.0
    workspace_radius_m: float = 0.3
    give_up_s: float = 20.0
    give_up_frozen_s: float = 5.0
    retry_s: float = 30.0
    max_tries: int = 3
    frozen_clearance_m: float = 0.12
    progress_m: float = 0.01
    recheck_s: float = 0.5
    frozen_guard_m: float = 0.3

    def __post_init__(self) -> None:
        if not isinstance(self.robot_id, int) or self.robot_id < 1:
            raise ConfigError("robot_id", self.robot_id, "must be an integer >= 1")
        check_positive("dt", self.dt)
        for name in ("state_period", "supervisor_period", "max_tries"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(name, v, "must be an integer >= 1")
        for name in ("neighbour_timeout_s", "lease_s", "hand_timeout_s", "hand_forget_s",
                     "workspace_radius_m", "give_up_s", "progress_m", "recheck_s",
                     "frozen_guard_m", "give_up_frozen_s", "frozen_clearance_m", "retry_s"):
            check_positive(name, getattr(self, name))
        check_positive("hand_stale_growth", self.hand_stale_growth, allow_zero=True)

    @property
    def agent_id(self) -> AgentId:
        return AgentId.robot(self.robot_id)


@dataclass
class _Neighbour:
    state: RobotState
    t_heard: float
    agent_id: AgentId


@dataclass
class _Hand:
    obs: HandObservation
    velocity: np.ndarray
    t_heard: float


def _point_segment_distances(p: np.ndarray, a0: np.ndarray, a1: np.ndarray) -> np.ndarray:
    """``‖p_i - closest point of segment [a0_j, a1_j]‖`` for points (N, 3), segments (S, 3):
    (N, S), with ``s = clip((p - a0)·(a1 - a0) / ‖a1 - a0‖², 0, 1)``."""
    d = a1 - a0                                                    # (S, 3)
    L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    w = p[:, None, :] - a0[None, :, :]                             # (N, S, 3)
    s = np.clip(np.einsum("nsj,sj->ns", w, d) / L2, 0.0, 1.0)
    return np.linalg.norm(w - s[..., None] * d[None], axis=-1)


class RobotAgent:
    """One robot: controller + task + negotiation, talking to others only through messages."""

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
    ) -> None:
        self.config = config
        self.id = config.robot_id
        self.agent_id = config.agent_id
        self.model = model
        self.layout = layout
        #: the centre of the grid this robot works at (the nearest to its base)
        self._home_grid = layout.grid_near(model.base_position).center_array
        self.ctrl = VMController(model, q0, config.controller)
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
        self.far_hands: set[int] = set()   # hands classified far (a new hand counts as near)
        self._sub_claim = transport.subscribe(Claim.TOPIC)
        self._sub_hand = transport.subscribe(HandObservation.TOPIC)
        self._sub_gripper = transport.subscribe(f"{GripperState.TOPIC}/{self.id}")
        self._sub_block = transport.subscribe(BlockObservation.TOPIC)
        #: where each block was last seen (block id -> (t_capture, (3,) centre)); empty
        #: without a block tracker (the kinematic world)
        self.blocks_seen: dict[int, tuple[float, np.ndarray]] = {}
        self.gripper: GripperState | None = None
        self.negotiator = negotiator
        self.neighbours: dict[int, _Neighbour] = {}
        self.hands: dict[int, _Hand] = {}
        self.hand_observations: dict[int, int] = {}   # accepted observations per human id
        self.heard: dict[str, float] = {}
        self.sequence: PickPlaceSequence | None = None
        self.rest_position = (
            self.ctrl.virtual.kinematics().tool.copy() if rest_position is None
            else np.asarray(rest_position, dtype=float)
        )
        self.status = Status.IDLE
        self.finished = False
        #: what this agent did and noticed (:class:`dvmc.events.Event`, origin ``AGENT``)
        self.events: list[Event] = []
        #: the cycle number of the next ``step`` (a process agent sets it to the world's tick,
        #: which may skip numbers under load)
        self.cycle = 0
        self._prev_cycle = -1    # the cycle of the previous step (when periodic work is due)
        self._eval_due = True
        self.dropped_messages = 0
        #: every message delivered into this agent's subscriptions (states, claims, negotiation,
        #: hands), counted when drained
        self.last: ControlOutput | None = None
        self._foreign = np.zeros((0, 3))
        self._foreign_dirty = True
        #: the neighbours whose points are in the mechanism (foreign_points), in the order they
        #: were first heard; None: to be rebuilt (a new neighbour, or the near set changed)
        self._in_field: list[_Neighbour] | None = None
        self._goal_was_active = True
        self._mode = (True, True)
        self._holding = -1
        self._z_tool: float | None = None
        self._carry_z: float | None = None   # the held block's floor, raised as the tool rises
        self._empty_z: float | None = None   # the open gripper's floor (TaskParams.empty_floor)
        self._rise_to: float | None = None   # a yield backed a descent off: rise to this first
        self._prioritised = False
        self._dt = config.dt
        self._supervisor_period = config.supervisor_period
        self._state_period = config.state_period
        self._n_logged = 0
        self._state_topic = f"{RobotState.TOPIC}/{self.id}"
        self._slow_topic = f"{SLOW_TOPIC}/{self.id}"
        self._slow_period = self.interest.slow_period if self.interest.enabled else 0
        self._eval_period = self.interest.eval_period
        #: messages this agent drained, by topic category (dvmc.interest.topic_category)
        self.received: dict[str, int] = dict.fromkeys(
            ("state/robot", "state/slow", "claim", "negotiation", "perception/hand",
             "gripper/state", "perception/block"), 0)
        self.t_first: float | None = None
        self.t_last: float | None = None
        self._prog_step = -1           # progress toward the current waypoint (give-up rule)
        self._prog_best = math.inf
        self._prog_t = 0.0
        self._prog_wait_t = -math.inf  # last time this robot yielded (the frozen give-up waits)
        self._putting_back = 0         # 1: the held block goes back where it was picked; 2: parked
        self._park_why = ""
        self._carried: int | None = None   # block in the gripper while a new cell is settled
        self._recheck_t = -math.inf
        self._n_excl = 0
        self._marked_under: dict[int, list[tuple[str, int]]] = {}
        self._tries: dict[tuple[int, int, bool], int] = {}
        self._reaims = 0               # re-aims of the current pick (perception/block)

    # ---------------------------------------------------------------- messages
    def _take_state(self, msg: Any, t: float) -> bool:
        """Keep ``msg`` if it is the newest state of another robot; True if it was."""
        if not isinstance(msg, RobotState):
            self.dropped_messages += 1
            return False
        if msg.robot_id == self.id:
            return False
        nb = self.neighbours.get(msg.robot_id)
        if nb is None:
            self.neighbours[msg.robot_id] = nb = _Neighbour(msg, t, AgentId.robot(msg.robot_id))
            self._in_field = None
        elif msg.seq <= nb.state.seq:
            return False  # late or duplicated: keep the newest
        nb.state = msg
        nb.t_heard = t
        self.heard[nb.agent_id] = t
        if msg.status is Status.FROZEN:
            # it reports its own stop: frozen now, its lease ends at the next check
            nb.t_heard = -math.inf
            self.heard[nb.agent_id] = -math.inf
            self.log_event(t, EventKind.NEIGHBOUR_REPORTED_FROZEN, {"robot": msg.robot_id})
        if self._marked_under and msg.robot_id in self._marked_under:
            self._unmark_under(t, msg.robot_id)
        return True

    def _drain(self, t: float) -> tuple[list[NegotiationBid | PriorityRelease], bool]:
        changed = False
        rx = self.received
        # the slow tier only on the cycles that re-evaluate the near set (NeighbourFeed)
        states, n_slow = self.feed.drain_states(self._eval_due)
        rx["state/robot"] += len(states) - n_slow
        rx["state/slow"] += n_slow
        for msg in states:
            changed |= self._take_state(msg, t)
        claims = self._sub_claim.drain()
        rx["claim"] += len(claims)
        mine = self._my_items
        for msg in claims:
            if mine is not None and type(msg) is Claim and (msg.kind, msg.item) not in mine:
                continue   # an item this agent may never take: its claims cannot matter here
            try:
                self.book.ingest(msg)
            except (MessageError, ConfigError) as exc:
                self.dropped_messages += 1
                log.warning("robot %d dropped a bad claim: %s", self.id, exc)
                continue
            self.heard[msg.agent_id] = max(self.heard.get(msg.agent_id, t), t)
        hands = self._sub_hand.drain()
        rx["perception/hand"] += len(hands)
        for msg in hands:
            if not isinstance(msg, HandObservation):
                self.dropped_messages += 1
                log.warning("robot %d dropped a malformed hand observation: %r", self.id,
                            type(msg).__name__)
                continue
            if self._from_future("hand", msg.t_capture, t):
                continue
            old = self.hands.get(msg.human_id)
            if old is not None and msg.t_capture <= old.obs.t_capture:
                continue
            vel = np.zeros((N_HAND_KEYPOINTS, 3))
            if old is not None:
                vel = (msg.keypoints - old.obs.keypoints) / (msg.t_capture - old.obs.t_capture)
            self.hands[msg.human_id] = _Hand(msg, vel, t)
            self.hand_observations[msg.human_id] = self.hand_observations.get(msg.human_id, 0) + 1
        grip = self._sub_gripper.drain()
        rx["gripper/state"] += len(grip)
        for msg in grip:
            if isinstance(msg, GripperState) and msg.robot_id == self.id and (
                    self.gripper is None or msg.t >= self.gripper.t):
                self.gripper = msg
        blocks = self._sub_block.drain()
        if blocks:
            rx["perception/block"] += len(blocks)
            self._take_blocks(blocks, t)
        neg = self.feed.drain_negotiation()
        if neg:
            rx["negotiation"] += len(neg)
            neg = [m for m in neg if isinstance(m, NegotiationBid | PriorityRelease)]
        return neg, changed

    def _from_future(self, what: str, t_capture: float, t: float) -> bool:
        """True (the message dropped, counted and logged) for an observation captured more
        than 1 s after ``t``: a camera's clock off from the world's."""
        if t_capture <= t + 1.0:
            return False
        self.dropped_messages += 1
        log.warning("robot %d dropped a %s observation from the future (t_capture=%.3f s at "
                    "t=%.3f s)", self.id, what, t_capture, t)
        return True

    def _take_blocks(self, msgs: list, t: float) -> None:
        n_blocks = self.layout.n_blocks
        seen = self.blocks_seen
        for msg in msgs:
            if not isinstance(msg, BlockObservation) or msg.block_id >= n_blocks:
                self.dropped_messages += 1
                log.warning("robot %d dropped a block observation that is malformed or of an "
                            "unknown block: %r", self.id, msg if isinstance(
                                msg, BlockObservation) else type(msg).__name__)
                continue
            if self._from_future("block", msg.t_capture, t):
                continue
            old = seen.get(msg.block_id)
            if old is None or msg.t_capture >= old[0]:
                seen[msg.block_id] = (msg.t_capture, msg.position)

    def pick_position(self, b: int) -> np.ndarray:
        """Where to pick block ``b``: where it was last seen if it rests on the table there
        (its centre within ``BLOCK_REST_TOLERANCE_M`` of the layout's block height), else the
        layout's position (no tracker, or the block in a gripper or a hand)."""
        home = self.layout.blocks[b]
        seen = self.blocks_seen.get(b)
        if seen is not None and abs(float(seen[1][2]) - float(home[2])) <= BLOCK_REST_TOLERANCE_M:
            return seen[1]
        return home

    def _follow_block(self, t: float, seq: PickPlaceSequence) -> None:
        """Re-aim the pick at the block where it is seen (``perception/block``)."""
        pair = self.selector.current
        if pair is None or pair.block not in self.blocks_seen:
            return
        p = self.pick_position(pair.block)
        aim = seq.block_position
        moved = math.hypot(float(p[0] - aim[0]), float(p[1] - aim[1]))
        if moved <= BLOCK_MOVED_M or self._reaims >= MAX_REAIMS:
            return
        step = seq.step
        if seq.move_block(p):
            self._reaims += 1
            self.ctrl.set_target(seq.target, t)
            self._prog_step = -1
            self.log_event(t, EventKind.BLOCK_MOVED, {
                "block": pair.block, "moved_m": round(moved, 4), "step": step,
                "at": [round(float(x), 4) for x in p]})

    def _expire(self, t: float) -> None:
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
                nb = self.neighbours.get(aid.num) if aid is not None and aid.is_robot else None
                if nb is not None and nb.state.holding >= 0:
                    self.book.ingest(Claim(agent, nb.state.t, ClaimKind.BLOCK,
                                           nb.state.holding, ClaimAction.DONE))
                    self.log_event(t, EventKind.BLOCK_STRANDED,
                                  {"agent": agent, "block": nb.state.holding})
                if nb is not None:
                    self._mark_under(t, nb)

    def _mark_under(self, t: float, nb: _Neighbour) -> None:
        """Mark this robot's items under the frozen arm of ``nb`` (module docstring)."""
        rid = nb.state.robot_id
        why = f"under frozen robot/{rid}"
        P = nb.state.points
        a0, a1 = P[:-1], P[1:]                                     # the arm's link axes
        h = self.config.task.approach_height
        sel = self.selector
        marked: list[tuple[str, int]] = []
        items = [("block", b, self.layout.blocks[b]) for b in sel.assignment.blocks
                 if b not in sel.unreachable_blocks and not self.book.done(ClaimKind.BLOCK, b)]
        centers = self.layout.cell_centers()
        items += [("cell", c, centers[c]) for c in sel.order
                  if c not in sel.unreachable_cells and not self.book.done(ClaimKind.CELL, c)]
        for kind, item, pos in items:
            probe = pos + np.outer(np.linspace(0.0, 1.0, 4), [0.0, 0.0, h])   # (4, 3)
            d = _point_segment_distances(probe, a0, a1)
            if float(d.min()) < self.config.frozen_clearance_m:
                (sel.unreachable_blocks if kind == "block" else sel.unreachable_cells)[item] = why
                marked.append((kind, item))
        if not marked:
            return
        self._marked_under.setdefault(rid, []).extend(marked)
        self.log_event(t, EventKind.MARKED_UNREACHABLE, {
            "reason": why, "blocks": [i for k, i in marked if k == "block"],
            "cells": [i for k, i in marked if k == "cell"]})
        pair = sel.current
        if pair is None or self.finished:
            return
        holding = self.holding >= 0
        if (not holding and ("block", pair.block) in marked) or ("cell", pair.cell) in marked:
            tool = self.last.tool if self.last is not None else self.ctrl.virtual.kinematics().tool
            if self.sequence is None:
                # not moving yet: a plain release of the pair (or a new cell for a held block)
                if holding:
                    new, msgs = sel.give_up_cell(self.book, t, why)
                    self._publish(msgs)
                    if new is None:
                        self._put_back(t)
                else:
                    self._publish(sel.abandon(self.book, t))
                self.log_event(t, EventKind.GAVE_UP, {"block": None if holding else pair.block,
                                                     "cell": pair.cell, "reason": why})
            else:
                self._give_up(t, tool, why)

    def _unmark_under(self, t: float, rid: int) -> None:
        """Robot ``rid`` is heard again: lift the marks made when it froze."""
        sel = self.selector
        why = f"under frozen robot/{rid}"
        for kind, item in self._marked_under.pop(rid, []):
            book = sel.unreachable_blocks if kind == "block" else sel.unreachable_cells
            if book.get(item) == why:
                del book[item]
        self.log_event(t, EventKind.UNMARKED, {"robot": rid})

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

    def _publish(self, msgs) -> None:
        for m in msgs:
            self.transport.publish(Claim.TOPIC, m)

    # ---------------------------------------------------------------- task
    def _task(self, t: float, tool: np.ndarray) -> None:
        if self.finished:
            if self._carried is not None or t - self._recheck_t < self.config.recheck_s:
                return  # (a robot stuck holding a block does not resume)
            self._recheck_t = t
            pair = self.selector.next_pair(self.book, t)
            if pair is None:
                return
            self.finished = False  # something became free (a lease, another's give-up)
            self.log_event(t, EventKind.RESUMED, {"block": pair.block, "cell": pair.cell})
            self._publish(pair.claims)
            return
        if self.sequence is None:
            res = self.selector.resolve(self.book, t)
            if res.state is PairState.IDLE:
                pair = self.selector.next_pair(self.book, t)
                if pair is None:  # nothing left this agent may take: go to rest
                    self._finish(t)
                    return
                self._publish(pair.claims)
                return
            self._publish(res.claims)
            if res.state is PairState.LOST and res.pair is None and self.holding_pending:
                self._put_back(t)  # the block is in the gripper and no cell is left for it
            elif res.state is PairState.CONFIRMED:
                self._start(t, res.pair.block, res.pair.cell)
            return
        seq = self.sequence
        if seq.holding and self._gripper_empty():
            self._lose_block(t)
            return
        if self.blocks_seen and not seq.holding and seq.step <= STEP_GRASP:
            self._follow_block(t, seq)
        before = seq.step
        upd = seq.update(t, tool, self.ctrl.goal_settled(t))
        for ev in upd.events:
            pair = self.selector.current
            info = {"block": pair.block, "cell": pair.cell} if pair else {}
            if ev is EventKind.GRASPED:
                self.selector.hold_block()
            if ev is EventKind.RELEASED and self._putting_back:
                parked = self._putting_back == 2
                self._putting_back = 0
                if parked:
                    # off its pick position no one else finds it: used, with the reason
                    self.log_event(t, EventKind.PARKED, info | {
                        "reason": f"parked beside robot/{self.id}: no cell it can reach, and "
                                  f"its pick position blocked ({self._park_why})"})
                    msgs = self.selector.release_block(self.book, t, "parked")
                    done = Claim(self.agent_id, t, ClaimKind.BLOCK, info["block"],
                                 ClaimAction.DONE)
                    self.book.ingest(done)
                    self._publish(msgs + (done,))
                else:
                    self.log_event(t, EventKind.PUT_BACK, info)
                    self._publish(self.selector.release_block(
                        self.book, t, "no cell left that this robot can reach"))
                continue
            self.log_event(t, ev, info)
            if ev is EventKind.RELEASED:
                self._publish(self.selector.complete(self.book, t))
        if seq.done:
            self.sequence = None
        else:
            if seq.step != before and not np.array_equal(upd.target, self.ctrl.target):
                self.ctrl.set_target(upd.target, t, self.config.task.descent_speed_mps
                                     if seq.step in (STEP_DESCEND, STEP_PLACE_DESCENT) else None)
            self._progress(t, tool)

    @property
    def holding_pending(self) -> bool:
        """The block is in the gripper and the robot is settling a (new) cell for it."""
        return self.sequence is None and self._carried is not None

    def _start(self, t: float, b: int, c: int) -> None:
        p = self.config.task
        carried = self._carried is not None
        self.sequence = PickPlaceSequence(
            self.pick_position(b), self.layout.cell_centers()[c], p.approach_height,
            p.grasp_time_s, p.release_time_s, p.reach_tolerance_m, start_holding=carried,
            settle_speed_mps=p.settle_speed_mps, settle_time_s=p.settle_time_s,
            grip_time_s=p.grip_time_s,
        )
        self._carried = None
        self._rise_to = None
        self._reaims = 0
        self.ctrl.set_target(self.sequence.target, t)
        self._prog_step = -1
        self.log_event(t, EventKind.PAIR, {"block": b, "cell": c} | (
            {"carried": True} if carried else {}))

    def _put_back(self, t: float, park: bool = False) -> None:
        """No cell left for the held block: put it down where it was picked — or, when that
        failed too (``park``), on the table below this robot's rest position, off the grid."""
        b = self._carried
        assert b is not None
        p = self.config.task
        spot = self.layout.blocks[b].copy()
        if park:
            spot[:2] = self.rest_position[:2]
        self.sequence = PickPlaceSequence(spot, spot, p.approach_height, p.grasp_time_s,
                                          p.release_time_s, p.reach_tolerance_m,
                                          start_holding=True,
                                          settle_speed_mps=p.settle_speed_mps,
                                          settle_time_s=p.settle_time_s,
                                          grip_time_s=p.grip_time_s)
        self._carried = None
        self._rise_to = None
        self._putting_back = 2 if park else 1
        self.ctrl.set_target(self.sequence.target, t)
        self._prog_step = -1
        self.log_event(t, EventKind.PARKING if park else EventKind.PUTTING_BACK,
                      {"block": b, "at": spot.round(4).tolist()})

    def _progress(self, t: float, tool: np.ndarray) -> None:
        """The give-up rule (module docstring): no progress toward the waypoint for
        ``give_up_s`` gives the target up."""
        seq = self.sequence
        assert seq is not None
        d = math.dist(tool.tolist(), seq.target.tolist())
        if not self._mode[0]:
            self._prog_wait_t = t  # yielding to a living robot: not blocked by a frozen one
        if seq.step != self._prog_step:
            self._prog_step, self._prog_best, self._prog_t = seq.step, d, t
        elif d < self._prog_best - self.config.progress_m:
            self._prog_best, self._prog_t = d, t
        elif t - max(self._prog_t, self._prog_wait_t) > self.config.give_up_frozen_s and \
                self.frozen_neighbours(t, tool, self.config.frozen_guard_m):
            self._give_up(t, tool)
        elif t - self._prog_t > self.config.give_up_s and self.negotiator is not None:
            self._give_up(t, tool)

    def frozen_neighbours(self, t: float, point: np.ndarray, radius: float) -> list[int]:
        """Ids of the robots not heard for ``neighbour_timeout_s`` with a body point within
        ``radius`` of ``point``."""
        out = []
        for rid, nb in self.neighbours.items():
            if t - nb.t_heard > self.config.neighbour_timeout_s:
                d = float(np.min(np.linalg.norm(nb.state.points - point, axis=1)))
                if d <= radius:
                    out.append(rid)
        return sorted(out)

    def _give_up(self, t: float, tool: np.ndarray, why: str | None = None) -> None:
        seq = self.sequence
        pair = self.selector.current
        assert seq is not None
        blockers = self.frozen_neighbours(t, tool, self.config.frozen_guard_m)
        if why is None:
            why = (f"blocked by frozen robot(s) {', '.join(f'robot/{i}' for i in blockers)}"
                   if blockers else f"no progress for {self.config.give_up_s:g} s")
        retry = None
        if "frozen" not in why and pair is not None:
            # a living obstacle may move on: try again later, a few times at most
            key = (pair.block, pair.cell, seq.holding)
            n = self._tries.get(key, 0) + 1
            self._tries[key] = n
            if n < self.config.max_tries:
                retry = t + self.config.retry_s
        info: dict[str, Any] = {"step": seq.step, "reason": why,
                                "frozen_near": [f"robot/{i}" for i in blockers]}
        self.sequence = None
        self._prog_step = -1
        if pair is None or self._putting_back:
            # stuck putting the block back (or after the release): keep what is in hand
            info["block"] = None if pair is None else pair.block
            self.log_event(t, EventKind.GAVE_UP, info | {"putting_back": True})
            stage = self._putting_back
            self._putting_back = 0
            if stage and pair is not None:
                self._carried = pair.block
                if stage == 1:           # its pick position is blocked: park it off the grid
                    self._park_why = why
                    self._put_back(t, park=True)
                else:                    # nowhere to put it: stop, holding it
                    self.log_event(t, EventKind.STUCK_HOLDING, {"block": pair.block,
                                                               "reason": why})
                    self._finish(t)
            return
        if not seq.holding:
            if seq.step >= STEP_RETREAT:  # released (placed): only the last rise is stuck
                self.log_event(t, EventKind.GAVE_UP, info | {"block": None})
                return
            info |= {"block": pair.block, "cell": None}
            self.log_event(t, EventKind.GAVE_UP, info)
            self._publish(self.selector.give_up_block(self.book, t, why, retry))
            self.ctrl.set_target(self.rest_position, t)
            return
        info |= {"block": None, "cell": pair.cell, "holding": pair.block}
        self.log_event(t, EventKind.GAVE_UP, info)
        self._carried = pair.block
        new, msgs = self.selector.give_up_cell(self.book, t, why, retry)
        self._publish(msgs)
        if new is None:
            self._put_back(t)

    def _gripper_empty(self) -> bool:
        g = self.gripper
        return (g is not None and g.closed
                and g.width_m < self.layout.block_size - GRIPPER_EMPTY_MARGIN_M)

    def _lose_block(self, t: float) -> None:
        """The gripper holds nothing although the sequence holds a block (see the module
        docstring): mark the block used, release the cell, drop the sequence."""
        pair = self.selector.current
        g = self.gripper
        self.log_event(t, EventKind.BLOCK_LOST, {"block": pair.block, "cell": pair.cell,
                                                "width_m": round(g.width_m, 4)})
        log.warning("robot %d lost block %d (gripper width %.4f m)", self.id, pair.block,
                    g.width_m)
        msgs = self.selector.abandon(self.book, t)
        lost = Claim(self.agent_id, max(t, pair.t), ClaimKind.BLOCK, pair.block, ClaimAction.DONE)
        self.book.ingest(lost)
        self._publish((*msgs, lost))
        self.sequence = None

    def _finish(self, t: float) -> None:
        self.finished = True
        self.ctrl.set_target(self.rest_position, t)
        self.log_event(t, EventKind.FINISHED, {})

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

    @property
    def holding(self) -> int:
        if self._carried is not None:
            return self._carried
        if self.sequence is not None and self.sequence.holding and self.selector.current:
            return self.selector.current.block
        return -1

    def _leaving_block(self, tool: np.ndarray) -> bool:
        """True while the open gripper is still around a block just set down: the release
        dwell once the gripper is commanded open, and the retreat until the tool is
        ``lift_clear_m`` above the place position. A yield then does not suspend the goal
        spring (the avoidance springs stay): pushed sideways there, a robot drags the block out
        of its cell (seen in MuJoCo; the kinematic world has no block contact to show it), so
        it first finishes the short vertical lift."""
        seq = self.sequence
        if seq is None or seq.step not in (STEP_RELEASE, STEP_RETREAT):
            return False
        if seq.step == STEP_RELEASE and not seq.commanded:
            return False
        place = seq.waypoints[WP_CELL]
        return float(tool[2]) < float(place[2]) + self.config.task.lift_clear_m

    def _entering_block(self, t: float, tool: np.ndarray) -> bool:
        """A yield low in a descent: True while the open jaws (or the held block) are still
        within ``lift_clear_m`` above the grasp (place) position in the descent to it, or in
        its dwell before the gripper is commanded. The first time, the descent is backed off
        (the target goes back above the block, the cell): the robot rises vertically, its
        avoidance springs on, up to ``lift_clear_m`` above that position, then yields. Pushed
        sideways with the jaws at block height, a yielding robot dragged the block (seen in
        MuJoCo, 2 robots A 3; the kinematic world has no block contact to show it)."""
        seq = self.sequence
        if seq is None:
            self._rise_to = None
            return False
        if self._rise_to is not None:
            if seq.step in (STEP_APPROACH, STEP_TRANSFER) and float(tool[2]) < self._rise_to:
                return True
            self._rise_to = None
            return False
        low = seq.step in (STEP_DESCEND, STEP_PLACE_DESCENT) or (
            seq.step in (STEP_GRASP, STEP_RELEASE) and not seq.commanded)
        if not low:
            return False
        z = float(seq.target[2]) + self.config.task.lift_clear_m
        if float(tool[2]) >= z:
            return False
        step = seq.step
        if not seq.back_off():
            return False
        self._rise_to = z
        self.ctrl.set_target(seq.target, t)
        self.log_event(t, EventKind.BACKED_OFF, {"step": step, "reason": "yield"})
        return True

    def current_status(self) -> Status:
        if self.finished:
            return Status.RESTING
        if self.sequence is None:
            return Status.HOLDING if self._carried is not None else Status.IDLE
        return self.sequence.status

    # ---------------------------------------------------------------- negotiation
    def _negotiate(self, t: float, tool: np.ndarray, msgs) -> tuple[bool, bool]:
        neg = self.negotiator
        last = self.last
        # the tool's distance to the closest foreign point, as the controller measured it in the
        # last cycle (the same one-cycle-old picture as ρ) -- over living robots only when some
        # neighbour is frozen (frozen robots are not negotiated with)
        nearest = last.nearest_robot_m if last is not None else math.inf
        frozen_near = False
        timeout = self.config.neighbour_timeout_s
        if any(t - nb.t_heard > timeout for nb in self.neighbours.values()):
            nearest = math.inf
            for nb in self.neighbours.values():
                d = float(np.min(np.linalg.norm(nb.state.points - tool, axis=1)))
                if t - nb.t_heard > timeout:
                    frozen_near = frozen_near or d <= self.config.frozen_guard_m
                else:
                    nearest = min(nearest, d)
            if frozen_near and nearest > self.config.frozen_guard_m:
                nearest = math.inf  # the stall is against the frozen arm: nobody to ask
        target = self.ctrl.target
        own = OwnInfo(
            rho=last.rho if last is not None else 0.0,
            resting=self.finished,
            handling=self.sequence is not None and self.sequence.handling,
            nearest_robot_m=nearest,
            target=target,
            target_distance_m=math.dist(target.tolist(), tool.tolist()),
            position=tool,
        )
        holder_alive = True
        if neg.holder is not None and neg.holder != self.id:
            nb = self.neighbours.get(neg.holder)
            holder_alive = nb is not None and t - nb.t_heard <= neg.params.lease_s
        mode, out = neg.update(t, own, msgs, holder_alive=holder_alive)
        for m in out:
            topic = (f"negotiation/bid/{self.id}" if isinstance(m, NegotiationBid)
                     else f"negotiation/release/{self.id}")
            self.transport.publish(topic, m)
        while self._n_logged < len(neg.log):
            self.log_event(t, EventKind.NEGOTIATION, neg.log[self._n_logged])
            self._n_logged += 1
        while self._n_excl < len(neg.exclusions):
            self.log_event(t, EventKind.PRIORITY_EXCLUDED, neg.exclusions[self._n_excl])
            self._n_excl += 1
        if mode == (True, False) and (frozen_near or self._unyielding_near(t)):
            mode = (True, True)  # a frozen or non-yielding robot is near: keep avoiding it
        return mode

    def _unyielding_near(self, t: float) -> bool:
        """While prioritised: is a living robot that does not yield to this robot's priority
        within ``frozen_guard_m`` of this robot's body points? A robot does not yield when its
        tool is beyond ``local_radius_m`` of this robot's bid position
        (:meth:`dvmc.negotiation.Negotiator.yields_to_me`), or when it holds a priority of its
        own (its state says ``prioritised``: a round of another group granted it, e.g. one
        decided a moment before this robot's own; two winners must keep avoiding each other).
        Priority drops robot avoidance only toward robots that yield (module docstring); with
        the paper's global epochs there is one winner, every robot yields and this is never
        true."""
        neg = self.negotiator
        if neg is None or neg.params.local_radius_m is None or self.last is None:
            return False
        timeout = self.config.neighbour_timeout_s
        others = [nb.state.points for nb in self.neighbours.values()
                  if t - nb.t_heard <= timeout
                  and (nb.state.prioritised or not neg.yields_to_me(nb.state.tool))]
        if not others:
            return False
        gaps = nbh.point_set_gaps(self.last.points, np.stack(others))
        return bool((gaps <= self.config.frozen_guard_m).any())

    # ---------------------------------------------------------------- control
    def foreign_points(self) -> np.ndarray:
        """The body points of the other robots in the mechanism: every robot heard (no neighbour
        list), or the robots the feed listens to at full rate (``feed.near``: a robot farther
        than ``D_on`` applies no spring above the threshold, :mod:`dvmc.interest`)."""
        if self._foreign_dirty:
            field = self._in_field
            if field is None:   # rebuilt only when the near set or the neighbours change
                if not self.feed.selective:
                    field = list(self.neighbours.values())
                else:
                    near = self.feed.near_set
                    field = [nb for j, nb in self.neighbours.items() if j in near]
                self._in_field = field
            pts = [nb.state.points for nb in field]
            if len(pts) == 1:
                self._foreign = pts[0]  # read-only already: no copy needed
            else:
                self._foreign = np.concatenate(pts) if pts else np.zeros((0, 3))
            self._foreign_dirty = False
        return self._foreign

    def _classify_hands(self, own: np.ndarray) -> None:
        """Hands whose keypoints all stay farther than ``hand_radius_m`` from this robot's body
        points are left out of the mechanism until the next evaluation (a new hand is near)."""
        if not self.hands:
            self.far_hands = set()
            return
        hids = list(self.hands)
        kps = np.stack([self.hands[h].obs.keypoints for h in hids])
        mask = nbh.neighbours(own, kps, self.hand_radius_m)
        self.far_hands = {h for h, m in zip(hids, mask.tolist(), strict=True) if not m}

    def hand_arrays(self, t: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Perceived hands (H, 21, 3) and velocities (H, 21, 3) for the controller.

        A stale hand is not simply forgotten. While a hand's last observation is younger than
        ``hand_timeout_s`` it is used as perceived. Beyond that the robot assumes the worst: the
        hand may have come closer at ``hand_stale_growth`` m/s, so its keypoints are moved toward
        the tool by ``hand_stale_growth · (age - hand_timeout_s)`` (at most
        ``MAX_STALE_SHIFT_M``, and never closer than 5 cm to the tool), which makes the robot back
        off further the longer the camera is silent. A fresh observation restores it.

        A hand last seen *outside* the workspace (its wrist farther than ``workspace_radius_m``
        from the grid centre in xy: the person withdrew out of the camera's view) is forgotten
        after ``hand_forget_s``; a hand that vanished inside the workspace is kept, because there
        the silence is a perception failure, not a person leaving.
        """
        if not self.hands:
            return _NO_HANDS, None
        cfg = self.config
        for hid, h in list(self.hands.items()):
            if t - h.obs.t_capture > cfg.hand_forget_s:
                wrist = h.obs.keypoints[0, :2] - self._home_grid[:2]
                if float(np.hypot(*wrist)) > cfg.workspace_radius_m:
                    del self.hands[hid]
                    self.log_event(t, EventKind.HAND_FORGOTTEN, {"human": hid})
        if not self.hands:
            return _NO_HANDS, None
        hands = list(self.hands.values())
        if self.far_hands:
            hands = [h for hid, h in self.hands.items() if hid not in self.far_hands]
            if not hands:
                return _NO_HANDS, None
        kps = np.stack([h.obs.keypoints for h in hands])
        vel = np.stack([h.velocity for h in hands])
        ages = np.array([t - h.obs.t_capture for h in hands])
        stale = ages > self.config.hand_timeout_s
        if stale.any() and self.last is not None:
            tool = self.last.tool
            for k in np.flatnonzero(stale):
                shift = min(self.config.hand_stale_growth
                            * (ages[k] - self.config.hand_timeout_s), MAX_STALE_SHIFT_M)
                d = tool - kps[k]
                dist = np.linalg.norm(d, axis=1, keepdims=True)
                step = np.minimum(shift, np.maximum(dist - 0.05, 0.0))
                kps[k] = kps[k] + step * d / np.maximum(dist, 1e-9)
                vel[k] = 0.0
        return kps, vel

    def _supervise(self, t: float, neg_msgs: list) -> None:
        """The supervisor (every ``supervisor_period`` cycles): task, claims, negotiation, and
        what the control cycles in between use of them (mode, held block, status)."""
        tool = self.ctrl.virtual.kinematics().tool if self.last is None else self.last.tool
        self._task(t, tool)
        goal_active, avoid_active = True, True
        if self.negotiator is not None:
            goal_active, avoid_active = self._negotiate(t, tool, neg_msgs)
            if not goal_active and self._leaving_block(tool):
                goal_active = True  # lift the open jaws clear of the block before yielding
            elif (not goal_active and self.config.task.descent_yield_rise
                  and self._entering_block(t, tool)):
                goal_active = True  # ... and out of a descent, before yielding
            if goal_active and not self._goal_was_active:
                seq = self.sequence
                if (seq is not None and math.dist(tool[:2].tolist(), seq.target[:2].tolist())
                        > 2 * self.config.task.reach_tolerance_m and seq.back_off()):
                    # pushed sideways off a descent: back up above the block (the cell) first
                    self.ctrl.set_target(seq.target, t)
                    self.log_event(t, EventKind.BACKED_OFF, {"step": seq.step})
                else:
                    self.ctrl.restart_goal(t)  # resume: filter again from where the tool is
        self._goal_was_active = goal_active
        self._mode = (goal_active, avoid_active)
        self._holding = holding = self.holding
        self._z_tool = None
        # the held block clears the table, except on the way down to the place position and
        # while releasing it there: a barrier raised during the release dwell would lift the
        # block off the table before the gripper opens
        if holding >= 0 and (self.sequence is None
                             or self.sequence.step not in (STEP_PLACE_DESCENT, STEP_RELEASE)):
            task = self.config.task
            z_table = self.config.controller.table_z
            self._z_tool = z_table + task.holding_table_lift
            if task.carry_margin_m is not None:
                # the carry floor: CARRY_FLOOR_BELOW_M under the highest tool height since the
                # grasp (a barrier force of < 0.5 N there: it follows the lift, never pushes
                # up), at most 1.5 block sizes + the margin above the table
                top = z_table + 1.5 * self.layout.block_size + task.carry_margin_m
                self._carry_z = _trailing_floor(self._carry_z, float(tool[2]), top)
                self._z_tool = max(self._z_tool, self._carry_z)
            self._empty_z = None
        else:
            self._carry_z = None
            seq = self.sequence
            if holding < 0 and self.config.task.empty_floor and (
                    seq is None or seq.step in (STEP_APPROACH, STEP_RETREAT)):
                # the open gripper's floor (away from a grasp or a release): as the carry
                # floor, at most lift_clear_m above the blocks' centres, so a yield or a push
                # does not sweep the jaws through them
                top = (self.config.controller.table_z + 0.5 * self.layout.block_size
                       + self.config.task.lift_clear_m)
                self._empty_z = self._z_tool = _trailing_floor(self._empty_z, float(tool[2]), top)
            else:
                self._empty_z = None
        self.status = self.current_status()
        self._prioritised = self.negotiator is not None and self.negotiator.prioritised

    def step(self, t: float, q_measured: np.ndarray) -> np.ndarray:
        """One control cycle at time ``t`` with the arm at ``q_measured``; returns ``q_d``."""
        q_measured = np.asarray(q_measured, dtype=float)
        # a sum is non-finite iff some entry is (or it overflows: equally unusable)
        if q_measured.shape != (NQ,) or not math.isfinite(sum(q_measured.tolist())):
            raise ConfigError("q_measured", q_measured, "must be 6 finite joint angles")
        # Periodic work ("every p-th cycle") is due when a multiple of p was reached since the
        # previous step: cycle // p > prev // p. With consecutive cycles this is cycle % p == 0;
        # with cycle numbers that skip (a process agent follows the world's ticks, which a loaded
        # machine skips), work is never skipped with them.
        cycle = self.cycle
        prev = self._prev_cycle if self._prev_cycle < cycle else cycle - 1
        self._prev_cycle = cycle
        self._eval_due = eval_due = cycle // self._eval_period > prev // self._eval_period
        neg_msgs, changed = self._drain(t)
        if changed:
            self._foreign_dirty = True
        if self.t_first is None:
            self.t_first = t
        self.t_last = t
        if cycle // 50 > prev // 50:
            self._expire(t)
        if eval_due and self.last is not None:
            if self.neighbours and self.feed.update(
                    self.last.points, {j: nb.state.points for j, nb in self.neighbours.items()}):
                self._foreign_dirty = True
                self._in_field = None
            if self.hand_radius_m is not None:
                self._classify_hands(self.last.points)
        if cycle // self._supervisor_period > prev // self._supervisor_period or neg_msgs:
            self._supervise(t, neg_msgs)
        goal_active, avoid_active = self._mode
        hands, hand_vel = self.hand_arrays(t)
        obs = Observation(q_measured, self.foreign_points(), hands, hand_vel, goal_active,
                          avoid_active, self._z_tool)
        # the controller refuses a non-finite observation or a diverging virtual robot (its
        # output is finite), so nothing non-finite is ever published as a state
        out = self.ctrl.step(obs, t, self._dt)
        self.last = out
        if cycle // self._state_period > prev // self._state_period:
            state = RobotState.unchecked(self.id, float(t), cycle, out.points, out.tool,
                                         self.status, self._holding, self._prioritised)
            self.transport.publish(self._state_topic, state)
            if self._slow_period and cycle // self._slow_period > prev // self._slow_period:
                self.transport.publish(self._slow_topic, state)
        self.cycle += 1
        return out.q_d
