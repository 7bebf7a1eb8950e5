"""A robot agent: one robot's controller, task logic and negotiation, fed only by messages.

:class:`RobotAgent` is what runs on each robot (in-process in :mod:`dvmc.sim`, or as its own
process in the distributed runtime). Each control cycle, :meth:`RobotAgent.step` takes the
measured joint state of *its own* arm and returns the joint target ``q_d``; everything it knows
of other agents comes from the messages it drains from its transport handle:

* ``state/robot/<id>`` — other robots' 12 body points, tool, status (:class:`RobotState`);
* ``claim`` — block and cell claims of every agent, robot or human (:class:`Claim`);
* ``negotiation/...`` — priority rounds (:mod:`dvmc.negotiation`);
* ``perception/hand/<id>`` — perceived hand keypoints (:class:`HandObservation`);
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

Stale neighbours: a robot whose state has not been heard for ``neighbour_timeout_s`` is not
forgotten: its last published body points stay in the avoidance springs (it may still be there);
after ``lease_s`` its block and cell claims are released in this agent's claim book
(:meth:`dvmc.task.ClaimBook.drop_agent`) so the remaining agents can finish its share — except a
block it last reported holding, which stays in its gripper and is marked used instead.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from dvmc.controller import ControllerParams, ControlOutput, Observation, VMController
from dvmc.errors import ConfigError, MessageError, check_positive
from dvmc.interest import SLOW_TOPIC, InterestParams, NeighbourFeed
from dvmc.messages import (
    N_HAND_KEYPOINTS,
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
from dvmc.task.sequence import STEP_PLACE_DESCENT, STEP_RELEASE

log = logging.getLogger(__name__)

MAX_STALE_SHIFT_M = 0.15
GRIPPER_EMPTY_MARGIN_M = 0.01  # a closed gripper this much narrower than a block holds nothing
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

    def __post_init__(self) -> None:
        for name in ("approach_height", "reach_tolerance_m"):
            check_positive(name, getattr(self, name))
        for name in ("grasp_time_s", "release_time_s", "holding_table_lift"):
            check_positive(name, getattr(self, name), allow_zero=True)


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

    def __post_init__(self) -> None:
        if not isinstance(self.robot_id, int) or self.robot_id < 1:
            raise ConfigError("robot_id", self.robot_id, "must be an integer >= 1")
        check_positive("dt", self.dt)
        for name in ("state_period", "supervisor_period"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(name, v, "must be an integer >= 1")
        for name in ("neighbour_timeout_s", "lease_s", "hand_timeout_s", "hand_forget_s",
                     "workspace_radius_m"):
            check_positive(name, getattr(self, name))
        check_positive("hand_stale_growth", self.hand_stale_growth, allow_zero=True)

    @property
    def agent_id(self) -> str:
        return f"robot/{self.robot_id}"


@dataclass
class _Neighbour:
    state: RobotState
    t_heard: float
    agent_id: str = ""


@dataclass
class _Hand:
    obs: HandObservation
    velocity: np.ndarray
    t_heard: float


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
    ) -> None:
        self.config = config
        self.id = config.robot_id
        self.agent_id = config.agent_id
        self.model = model
        self.layout = layout
        self.ctrl = VMController(model, q0, config.controller)
        self.book = ClaimBook(settle_s=claim_settle_s)
        self.selector = TaskSelector(self.agent_id, assignment, order)
        self.transport = transport
        # the other robots' states and negotiation: by neighbour list (dvmc.interest), or every
        # robot with candidates=None
        self.interest = interest if interest is not None else InterestParams(
            enabled=candidates is not None)
        self.feed = NeighbourFeed(transport, self.id, candidates, self.interest, config.dt)
        self._sub_claim = transport.subscribe(Claim.TOPIC)
        self._sub_hand = transport.subscribe(HandObservation.TOPIC)
        self._sub_gripper = transport.subscribe(f"{GripperState.TOPIC}/{self.id}")
        self.gripper: GripperState | None = None
        self.negotiator = negotiator
        self.neighbours: dict[int, _Neighbour] = {}
        self.hands: dict[int, _Hand] = {}
        self.heard: dict[str, float] = {}
        self.sequence: PickPlaceSequence | None = None
        self.rest_position = (
            self.ctrl.virtual.kinematics().tool.copy() if rest_position is None
            else np.asarray(rest_position, dtype=float)
        )
        self.status = Status.IDLE
        self.finished = False
        self.events: list[tuple[float, str, dict]] = []
        self.cycle = 0
        self.dropped_messages = 0
        self.last: ControlOutput | None = None
        self._foreign = np.zeros((0, 3))
        self._foreign_dirty = True
        self._goal_was_active = True
        self._mode = (True, True)
        self._holding = -1
        self._z_tool: float | None = None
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
             "gripper/state"), 0)
        self.t_first: float | None = None
        self.t_last: float | None = None

    # ---------------------------------------------------------------- messages
    def _drain(self, t: float) -> tuple[list[NegotiationBid | PriorityRelease], bool]:
        changed = False
        rx = self.received
        states, n_slow = self.feed.drain_states()
        rx["state/robot"] += len(states) - n_slow
        rx["state/slow"] += n_slow
        for msg in states:
            if not isinstance(msg, RobotState):
                self.dropped_messages += 1
                continue
            if msg.robot_id == self.id:
                continue
            nb = self.neighbours.get(msg.robot_id)
            if nb is None:
                self.neighbours[msg.robot_id] = nb = _Neighbour(msg, t, f"robot/{msg.robot_id}")
            elif msg.seq <= nb.state.seq:
                continue  # late or duplicated: keep the newest
            nb.state = msg
            nb.t_heard = t
            self.heard[nb.agent_id] = t
            changed = True
        claims = self._sub_claim.drain()
        rx["claim"] += len(claims)
        for msg in claims:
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
            if msg.t_capture > t + 1.0:
                self.dropped_messages += 1
                log.warning("robot %d dropped a hand observation from the future (t_capture="
                            "%.3f s at t=%.3f s)", self.id, msg.t_capture, t)
                continue
            old = self.hands.get(msg.human_id)
            if old is not None and msg.t_capture <= old.obs.t_capture:
                continue
            vel = np.zeros((N_HAND_KEYPOINTS, 3))
            if old is not None:
                vel = (msg.keypoints - old.obs.keypoints) / (msg.t_capture - old.obs.t_capture)
            self.hands[msg.human_id] = _Hand(msg, vel, t)
        grip = self._sub_gripper.drain()
        rx["gripper/state"] += len(grip)
        for msg in grip:
            if isinstance(msg, GripperState) and msg.robot_id == self.id and (
                    self.gripper is None or msg.t >= self.gripper.t):
                self.gripper = msg
        neg = self.feed.drain_negotiation()
        if neg:
            rx["negotiation"] += len(neg)
            neg = [m for m in neg if isinstance(m, NegotiationBid | PriorityRelease)]
        return neg, changed

    def _expire(self, t: float) -> None:
        lease = self.config.lease_s
        for agent, t_heard in list(self.heard.items()):
            if t - t_heard > lease:
                log.info("robot %d: no message from %s for %.2f s: releasing its claims",
                         self.id, agent, t - t_heard)
                self.book.drop_agent(agent)
                self.events.append((t, "lease_expired", {"agent": agent}))
                del self.heard[agent]
                # a block the silent robot last reported holding is still in its gripper: no one
                # else can take it, so it is marked used (not freed) in this agent's book
                nb = self.neighbours.get(int(agent.split("/")[1])) if agent.startswith(
                    "robot/") else None
                if nb is not None and nb.state.holding >= 0:
                    self.book.ingest(Claim(agent, nb.state.t, ClaimKind.BLOCK,
                                           nb.state.holding, ClaimAction.DONE))
                    self.events.append((t, "block_stranded",
                                        {"agent": agent, "block": nb.state.holding}))

    def _publish(self, msgs) -> None:
        for m in msgs:
            self.transport.publish(Claim.TOPIC, m)

    # ---------------------------------------------------------------- task
    def _task(self, t: float, tool: np.ndarray) -> None:
        if self.finished:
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
            if res.state is PairState.CONFIRMED:
                b, c = res.pair.block, res.pair.cell
                p = self.config.task
                self.sequence = PickPlaceSequence(
                    self.layout.blocks[b], self.layout.cell_centers()[c], p.approach_height,
                    p.grasp_time_s, p.release_time_s, p.reach_tolerance_m,
                )
                self.ctrl.set_target(self.sequence.target, t)
                self.events.append((t, "pair", {"block": b, "cell": c}))
            return
        seq = self.sequence
        if seq.holding and self._gripper_empty():
            self._lose_block(t)
            return
        before = seq.step
        upd = seq.update(t, tool, self.ctrl.goal_settled(t))
        for ev in upd.events:
            pair = self.selector.current
            info = {"block": pair.block, "cell": pair.cell} if pair else {}
            self.events.append((t, ev.value, info))
            if ev.value == "released":
                self._publish(self.selector.complete(self.book, t))
        if seq.done:
            self.sequence = None
        elif seq.step != before and not np.array_equal(upd.target, self.ctrl.target):
            self.ctrl.set_target(upd.target, t)

    def _gripper_empty(self) -> bool:
        g = self.gripper
        return (g is not None and g.closed
                and g.width_m < self.layout.block_size - GRIPPER_EMPTY_MARGIN_M)

    def _lose_block(self, t: float) -> None:
        """The gripper holds nothing although the sequence holds a block (see the module
        docstring): mark the block used, release the cell, drop the sequence."""
        pair = self.selector.current
        g = self.gripper
        self.events.append((t, "block_lost", {"block": pair.block, "cell": pair.cell,
                                              "width_m": round(g.width_m, 4)}))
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
        self.events.append((t, "finished", {}))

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
        if self.sequence is not None and self.sequence.holding and self.selector.current:
            return self.selector.current.block
        return -1

    def current_status(self) -> Status:
        if self.finished:
            return Status.RESTING
        if self.sequence is None:
            return Status.IDLE
        return self.sequence.status

    # ---------------------------------------------------------------- negotiation
    def _negotiate(self, t: float, tool: np.ndarray, msgs) -> tuple[bool, bool]:
        neg = self.negotiator
        last = self.last
        # the tool's distance to the closest foreign point, as the controller measured it in the
        # last cycle (the same one-cycle-old picture as ρ)
        nearest = last.nearest_robot_m if last is not None else math.inf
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
            self.events.append((t, "negotiation", neg.log[self._n_logged]))
            self._n_logged += 1
        return mode

    # ---------------------------------------------------------------- control
    def foreign_points(self) -> np.ndarray:
        if self._foreign_dirty:
            pts = [nb.state.points for nb in self.neighbours.values()]
            if len(pts) == 1:
                self._foreign = pts[0]  # read-only already: no copy needed
            else:
                self._foreign = np.concatenate(pts) if pts else np.zeros((0, 3))
            self._foreign_dirty = False
        return self._foreign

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
                wrist = h.obs.keypoints[0, :2] - self.layout.grid.center_array[:2]
                if float(np.hypot(*wrist)) > cfg.workspace_radius_m:
                    del self.hands[hid]
                    self.events.append((t, "hand_forgotten", {"human": hid}))
        if not self.hands:
            return _NO_HANDS, None
        kps = np.stack([h.obs.keypoints for h in self.hands.values()])
        vel = np.stack([h.velocity for h in self.hands.values()])
        ages = np.array([t - h.obs.t_capture for h in self.hands.values()])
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
            if goal_active and not self._goal_was_active:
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
            self._z_tool = self.config.controller.table_z + self.config.task.holding_table_lift
        self.status = self.current_status()
        self._prioritised = self.negotiator is not None and self.negotiator.prioritised

    def step(self, t: float, q_measured: np.ndarray) -> np.ndarray:
        """One control cycle at time ``t`` with the arm at ``q_measured``; returns ``q_d``."""
        q_measured = np.asarray(q_measured, dtype=float)
        # a sum is non-finite iff some entry is (or it overflows: equally unusable)
        if q_measured.shape != (NQ,) or not math.isfinite(sum(q_measured.tolist())):
            raise ConfigError("q_measured", q_measured, "must be 6 finite joint angles")
        neg_msgs, changed = self._drain(t)
        if changed:
            self._foreign_dirty = True
        cycle = self.cycle
        if self.t_first is None:
            self.t_first = t
        self.t_last = t
        if cycle % 50 == 0:
            self._expire(t)
        if cycle % self._eval_period == 0 and self.last is not None and self.neighbours:
            self.feed.update(self.last.points, {j: nb.state.points
                                                for j, nb in self.neighbours.items()})
        if cycle % self._supervisor_period == 0 or neg_msgs:
            self._supervise(t, neg_msgs)
        goal_active, avoid_active = self._mode
        hands, hand_vel = self.hand_arrays(t)
        obs = Observation(q_measured, self.foreign_points(), hands, hand_vel, goal_active,
                          avoid_active, self._z_tool)
        # the controller refuses a non-finite observation or a diverging virtual robot (its
        # output is finite), so nothing non-finite is ever published as a state
        out = self.ctrl.step(obs, t, self._dt)
        self.last = out
        if cycle % self._state_period == 0:
            state = RobotState.unchecked(self.id, float(t), cycle, out.points, out.tool,
                                         self.status, self._holding, self._prioritised)
            self.transport.publish(self._state_topic, state)
            if self._slow_period and cycle % self._slow_period == 0:
                self.transport.publish(self._slow_topic, state)
        self.cycle += 1
        return out.q_d
