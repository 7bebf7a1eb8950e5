"""The simulated workcell: clock, physical arms, blocks, safety checks, logging.

Each cycle of ``dt`` the world

1. advances the message bus clock (messages published during the previous cycle become visible:
   every agent sees the same, one-cycle-old picture of the others — deterministic and symmetric);
2. steps every robot agent with its own arm's measured joints (the only thing it gets from the
   world directly, standing for the arm's hardware interface) and sends the returned ``q_d`` to
   that arm's position servo;
3. every ``collision_check_period`` cycles (the world's physical sampling, 100 Hz by default)
   reads the robots' latest published states to attach a block to a tool that reports holding it
   (if the physical tool really is at the block) and to drop it where the tool releases it,
   checks the physical arms for contact (capsules around the links, between robots and against
   the table) and records tool-to-tool distances;
4. logs a sample at ``log_rate_hz``.

Frozen robots (``[[freeze]]`` of the scenario, :class:`~dvmc.sim.scenario.FreezeSpec`): at
``at_s`` the robot's agent stops (it is no longer stepped, so it publishes nothing more) and its
arm holds its last joint target. The others see a silent robot, exactly as when its process is
killed in the multi-process runtime.

End of a run: all blocks placed (then 1 s more); or *no reachable work left* — blocks are left,
some robot is frozen or silent, and every living robot has been resting (nothing it may take)
for ``run.idle_end_s`` — then the
run ends at once and :func:`dvmc.sim.leftovers.settle` lists what was left and why
(``unreachable``) and decides ``deadlocked`` (false when every leftover is explained by a frozen
robot); or the no-progress timeout, the time cap or the wall-clock cap (deadlocked, with the
reason).

Link capsules (segments between consecutive body points of :mod:`dvmc.robot`, radius in m):
shoulder 0–1 (0.06), upper arm 1–4 (0.055), forearm 4–8 (0.045), wrist 8–9 and 9–10 (0.045),
tool 10–11 (0.03). The tool capsule may touch the table (grasping happens there); every other
capsule must stay above the table surface. Hand keypoints are 1 cm spheres; a capsule touching
one is a robot-human contact. d_min^RH is the smallest tool-to-closest-visible-keypoint distance
and T_<Sp the time (at the check rate) during which some tool was closer than S_p to some
visible hand.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dvmc.agent import AgentConfig, RobotAgent
from dvmc.errors import ConfigError
from dvmc.human import HandPerception
from dvmc.kernels import GROUPS, arm_clearances, capsule_gaps
from dvmc.messages import (
    Claim,
    ClaimAction,
    HandObservation,
    JointState,
    JointTarget,
    RobotState,
    Status,
)
from dvmc.metrics import protective_separation_distance
from dvmc.negotiation import Negotiator
from dvmc.robot import PositionServoArm, UR5Model
from dvmc.sim.humans import make_human
from dvmc.sim.leftovers import settle
from dvmc.sim.scenario import Scenario, home_configuration, rest_position, robot_model
from dvmc.task import Assignment, assign, placement_order
from dvmc.transport import InProcessBus

log = logging.getLogger(__name__)

CAPSULES = np.array([[0, 1], [1, 4], [4, 8], [8, 9], [9, 10], [10, 11]])
CAPSULE_RADII = np.array([0.06, 0.055, 0.045, 0.045, 0.045, 0.03])
_CAP0, _CAP1 = CAPSULES[:, 0].copy(), CAPSULES[:, 1].copy()
TOOL = 11  # the tool centre point's body-point index
CAPSULE_NAMES = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "tool")
GRASP_TOLERANCE_M = 0.025
HAND_KEYPOINT_RADIUS = 0.01  # a hand keypoint is a 1 cm sphere for contact checks


def segment_distances(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Closest distance between 3-D segments [a0, a1] and [b0, b1], broadcast over leading axes.

    Closed form (clamped line parameters, Ericson, Real-Time Collision Detection §5.1.9).
    """
    d1 = a1 - a0
    d2 = b1 - b0
    r = a0 - b0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    denom = a * e - b * b
    eps = 1e-12
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.maximum(denom, eps), 0.0, 1.0), 0.0)
    t = (b * s + f) / np.maximum(e, eps)
    t_c = np.clip(t, 0.0, 1.0)
    s = np.where(t < 0.0, np.clip(-c / np.maximum(a, eps), 0.0, 1.0),
                 np.where(t > 1.0, np.clip((b - c) / np.maximum(a, eps), 0.0, 1.0), s))
    s = np.where(a > eps, s, 0.0)
    t = np.where(e > eps, t_c, 0.0)
    p = a0 + s[..., None] * d1
    q = b0 + t[..., None] * d2
    return np.linalg.norm(p - q, axis=-1)


@dataclass
class CollisionEvent:
    t: float
    body_a: str
    body_b: str
    distance: float   # capsule surface distance (negative: penetration) [m]


@dataclass
class RunResult:
    """What a run produced; :mod:`dvmc.sim.output` writes it to files."""

    scenario: Scenario
    t_end: float
    completion_time_s: float | None
    blocks_placed: int
    deadlocked: bool
    deadlock_reason: str
    collisions: list[CollisionEvent]
    d_min_rr_m: float
    events: list[tuple[float, str, str, dict]]
    series: dict[str, np.ndarray]
    wall_time_s: float
    placements: dict[int, int]
    double_takes: int
    agents_info: dict[str, dict] = field(default_factory=dict)
    d_min_rh_m: float = float("inf")
    t_below_sp_s: float = 0.0
    s_p_m: float = float("nan")
    no_work_left: bool = False                 # ended because no reachable work was left
    frozen: dict[str, float] = field(default_factory=dict)   # robot -> time it froze / went silent
    held_at_end: dict[int, str] = field(default_factory=dict)  # block -> who holds it
    unreachable: dict[str, dict[str, str]] = field(default_factory=dict)  # see leftovers.settle

    @property
    def realtime_factor(self) -> float:
        return self.t_end / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def build_assignment(scenario: Scenario) -> dict[str, Assignment]:
    """Every agent's share of the task (robots and humans), as each agent computes it itself."""
    anchors = {s.agent_id: np.asarray(s.base) for s in scenario.robots}
    anchors.update({h.agent_id: np.asarray(h.anchor) for h in scenario.humans
                    if h.kind == "task"})
    assignment = assign(scenario.layout, anchors, scenario.scenario)
    for s in scenario.robots:
        if s.blocks is not None:
            assignment[s.agent_id] = Assignment(s.agent_id, tuple(sorted(s.cells)), s.blocks)
    return assignment


def initial_configuration(scenario: Scenario, robot_id: int) -> tuple[UR5Model, np.ndarray]:
    spec = next(s for s in scenario.robots if s.id == robot_id)
    model = robot_model(spec)
    rest = rest_position(spec, scenario.layout)
    try:
        q0 = model.inverse_kinematics(rest, home_configuration(model))
    except ConfigError as exc:
        raise ConfigError(f"robot[{robot_id}].hold", rest.round(3).tolist(),
                          "is out of the robot's reach") from exc
    return model, q0


def build_agent(scenario: Scenario, robot_id: int, transport) -> RobotAgent:
    """The agent of robot ``robot_id`` exactly as every runtime builds it (same code in-process
    and in the multi-process runtime; only ``transport`` differs)."""
    spec = next((s for s in scenario.robots if s.id == robot_id), None)
    if spec is None:
        raise ConfigError("robot", robot_id, f"is not in the scenario (robots: "
                          f"{[s.id for s in scenario.robots]})")
    lay = scenario.layout
    assignment = build_assignment(scenario)
    model, q0 = initial_configuration(scenario, robot_id)
    rng = np.random.default_rng([scenario.seed, robot_id])
    order = (list(spec.cells) if spec.cells is not None
             else placement_order(lay.grid, assignment[spec.agent_id].cells, rng))
    cfg = AgentConfig(robot_id=robot_id, controller=spec.params, task=scenario.task,
                      dt=scenario.run.dt)
    negotiator = (Negotiator(robot_id, scenario.negotiation_params, seed=scenario.seed)
                  if scenario.negotiation else None)
    return RobotAgent(cfg, model, q0, lay, assignment[spec.agent_id], order, transport,
                      rest_position=rest_position(spec, lay), negotiator=negotiator)


_NO_FORCES = np.zeros((len(GROUPS), 3))
#: _ACTIVE[mask] (6, 1): 1 for the groups whose bit is set in a ControlOutput.group_mask
_ACTIVE = np.array([[[float(m >> g & 1)] for g in range(len(GROUPS))]
                    for m in range(1 << len(GROUPS))])


class InProcessDriver:
    """Drives an arm from an agent running in this process (the agent's hardware interface)."""

    remote = False

    def __init__(self, agent: RobotAgent) -> None:
        self.agent = agent
        self.frozen_at: float | None = None
        self._hold: np.ndarray | None = None

    def freeze(self, t: float) -> None:
        """From now on the agent is not stepped; the arm holds the last ``q_d``."""
        self.frozen_at = t
        self._hold = None if self.agent.last is None else self.agent.last.q_d

    def command(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray | None:
        if self.frozen_at is not None:
            return self._hold
        return self.agent.step(t, q)

    def liveness(self) -> str:
        """``"dead"`` (frozen), ``"resting"`` (nothing left it may take) or ``"working"``."""
        if self.frozen_at is not None:
            return "dead"
        return "resting" if self.agent.finished else "working"

    def view(self) -> dict:
        a = self.agent
        out = a.last
        neg = a.negotiator
        return {
            "goal": None if out is None else out.goal,
            "target": a.ctrl.target,
            "q_d": None if out is None else out.q_d,
            "rho": 0.0 if out is None else out.rho,
            # (6, 3) in the order of _Recorder.GROUPS (= dvmc.kernels.GROUPS), inactive ones 0
            "forces": _NO_FORCES if out is None else _ACTIVE[out.group_mask] * out.group_forces,
            "status": a.status.value,
            "prioritised": bool(neg is not None and neg.prioritised),
            "yielding": bool(neg is not None and neg.yielding),
        }

    def info(self) -> dict:
        a = self.agent
        info = {"dropped_messages": a.dropped_messages, "finished": a.finished}
        if self.frozen_at is not None:
            info["frozen_at_s"] = round(self.frozen_at, 6)
        if a.negotiator is not None:
            info.update(a.negotiator.summary())
        return info

    def agent_events(self) -> list[tuple[float, str, dict]]:
        return self.agent.events


class RemoteDriver:
    """Drives an arm from an agent in another process: publishes the measured joints
    (``arm/state/<id>``) and follows the latest joint target (``arm/target/<id>``).

    A controller not heard from for ``hold_after_s`` is treated as gone: the arm holds its last
    target (or, with none, its current position) until a target arrives again.
    """

    remote = True

    def __init__(self, robot_id: int, transport, hold_after_s: float = 0.2) -> None:
        self.id = robot_id
        self.transport = transport
        self.hold_after_s = hold_after_s
        self._sub = transport.subscribe(f"{JointTarget.TOPIC}/{robot_id}")
        self.target: JointTarget | None = None
        self.t_heard = -math.inf
        self.state: RobotState | None = None
        self.silent = False
        self.events: list[tuple[float, str, dict]] = []

    def command(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray | None:
        self.transport.publish(f"{JointState.TOPIC}/{self.id}", JointState(self.id, t, q, dq))
        for m in self._sub.drain():
            if isinstance(m, JointTarget) and m.robot_id == self.id and (
                    self.target is None or m.t >= self.target.t):
                self.target = m
                self.t_heard = t
        if self.target is None:
            return None
        if t - self.t_heard > self.hold_after_s:
            if not self.silent:
                self.silent = True
                self.events.append((t, "controller_silent", {"robot": self.id}))
            return self.target.q_d  # hold the last target
        if self.silent:
            self.silent = False
            self.events.append((t, "controller_back", {"robot": self.id}))
        return self.target.q_d

    def liveness(self) -> str:
        """``"dead"`` (its controller is silent), ``"resting"`` (its last state says so) or
        ``"working"`` (also: not heard yet)."""
        if self.silent:
            return "dead"
        st = self.state
        return "resting" if st is not None and st.status is Status.RESTING else "working"

    def view(self) -> dict:
        st = self.state
        return {
            "goal": None, "target": None if st is None else st.tool,
            "q_d": None if self.target is None else self.target.q_d,
            "rho": math.nan, "forces": _NO_FORCES,
            "status": "idle" if st is None else st.status.value,
            "prioritised": bool(st is not None and st.prioritised), "yielding": False,
        }

    def info(self) -> dict:
        return {"remote": True, "silent_at_end": self.silent}

    def agent_events(self) -> list[tuple[float, str, dict]]:
        return self.events


class World:
    """The workcell of a :class:`Scenario`: physical arms, blocks, humans, perception, safety.

    By default every robot's agent runs in this process on the deterministic in-process bus
    (``dvmc run``); with ``remote_agents=True`` the world only publishes joint states and
    follows joint targets from agents elsewhere (``dvmc world`` over Zenoh).
    """

    def __init__(self, scenario: Scenario, *, bus=None, remote_agents: bool = False) -> None:
        self.scenario = scenario
        self.dt = scenario.run.dt
        self.bus = bus if bus is not None else InProcessBus(latency_s=self.dt / 2)
        self.t = 0.0
        lay = scenario.layout
        self.layout = lay
        self.block_pos = lay.blocks.copy()
        self.block_held_by = np.full(lay.n_blocks, -1)     # robot id, or -(human id) - 1000
        self.block_cell = np.full(lay.n_blocks, -1)
        self.cell_filled_by = np.full(lay.n_cells, -1)
        self.models: dict[int, UR5Model] = {}
        self.arms: dict[int, PositionServoArm] = {}
        self.drivers: dict[int, InProcessDriver | RemoteDriver] = {}
        self.events: list[tuple[float, str, str, dict]] = []
        self.collisions: list[CollisionEvent] = []
        self._in_contact: set[tuple[str, str]] = set()
        self.double_takes = 0
        self.n_placed = 0
        self._last_holding: dict[str, int] = {}
        # remote agents: ``dvmc launch`` kills the agent process instead
        self._freeze_at = {} if remote_agents else {f.robot: f.at_s for f in scenario.freezes}
        self.frozen: dict[str, float] = {}
        self._task_humans = [h.id for h in scenario.humans if h.kind == "task"]

        for s in scenario.robots:
            model, q0 = initial_configuration(scenario, s.id)
            self.models[s.id] = model
            self.arms[s.id] = PositionServoArm(model, q0)
            self._last_holding[s.agent_id] = -1
        self._world_ep = self.bus.endpoint("world")
        for s in scenario.robots:
            if remote_agents:
                self.drivers[s.id] = RemoteDriver(s.id, self._world_ep)
            else:
                self.drivers[s.id] = InProcessDriver(
                    build_agent(scenario, s.id, self.bus.endpoint(s.agent_id)))
        self._states = self._world_ep.subscribe(RobotState.TOPIC)
        self._claims = self._world_ep.subscribe(Claim.TOPIC)

        # humans (never controlled: the world only moves them and lets the camera see them)
        self.humans: dict[int, Any] = {}
        self.perception: dict[int, HandPerception] = {}
        assignment = build_assignment(scenario) if scenario.humans else {}
        for h in scenario.humans:
            rng = np.random.default_rng([scenario.seed, 1000 + h.id])
            self.humans[h.id] = make_human(h, scenario, assignment, rng,
                                           self.bus.endpoint(h.agent_id))
            p = scenario.perception
            self.perception[h.id] = HandPerception(p.rate_hz, p.latency_s, p.noise_std_m,
                                                   np.random.default_rng([scenario.seed,
                                                                          2000 + h.id]))
            self._last_holding[h.agent_id] = -1
        self.s_p = protective_separation_distance(**scenario.ssm).total
        self.d_min_rh = float("inf")
        self.t_below_sp = 0.0

        self._data = {i: m.create_data() for i, m in self.models.items()}
        self._phys_points: dict[int, np.ndarray] = {}
        self._update_physical_points()
        self.d_min_rr = float("inf")

    @property
    def agents(self) -> dict[int, RobotAgent]:
        """The in-process agents (empty with remote agents)."""
        return {i: d.agent for i, d in self.drivers.items() if isinstance(d, InProcessDriver)}

    # ------------------------------------------------------------------ physics
    def _update_physical_points(self) -> None:
        for i, m in self.models.items():
            self._phys_points[i] = m.body_points(self._data[i], self.arms[i].q)

    def _blocks(self) -> None:
        """Attach / release blocks according to the agents' holding state (robots: their
        published state; humans: the world's own simulated people)."""
        latest: dict[int, RobotState] = {}
        for msg in self._states.drain():
            if isinstance(msg, RobotState) and msg.robot_id in self.drivers:
                latest[msg.robot_id] = msg
        for rid, msg in latest.items():
            drv = self.drivers[rid]
            if isinstance(drv, RemoteDriver):
                drv.state = msg
            self._holding_change(f"robot/{rid}", msg.holding, self._phys_points[rid][11])
        for hid, h in self.humans.items():
            self._holding_change(f"human/{hid}", h.holding, h.grasp_point)

    def _holding_change(self, who: str, now: int, tool: np.ndarray) -> None:
        prev = self._last_holding[who]
        if now == prev:
            return
        if prev >= 0:
            self._release(who, prev, tool)
        if now >= 0:
            self._grasp(who, now, tool)
        self._last_holding[who] = now

    def _holder_code(self, who: str) -> int:
        kind, num = who.split("/")
        return int(num) if kind == "robot" else -1000 - int(num)

    def _holder_point(self, code: int) -> np.ndarray:
        if code >= 0:
            return self._phys_points[code][11]
        return self.humans[-1000 - code].grasp_point

    def _grasp(self, who: str, b: int, tool: np.ndarray) -> None:
        if not 0 <= b < self.layout.n_blocks:
            self.events.append((self.t, who, "grasp_unknown_block", {"block": int(b)}))
            return
        if self.block_held_by[b] != -1 or self.block_cell[b] >= 0:
            self.double_takes += 1
            self.events.append((self.t, who, "double_take", {"block": int(b)}))
            return
        off = self.block_pos[b] - tool
        if np.linalg.norm(off) > GRASP_TOLERANCE_M:
            self.events.append((self.t, who, "grasp_missed",
                                {"block": int(b), "miss_m": float(np.linalg.norm(off))}))
            return
        self.block_held_by[b] = self._holder_code(who)
        self.events.append((self.t, who, "grasped", {"block": int(b)}))

    def _release(self, who: str, b: int, tool: np.ndarray) -> None:
        if not 0 <= b < self.layout.n_blocks or self.block_held_by[b] != self._holder_code(who):
            return
        self.block_held_by[b] = -1
        half = self.layout.block_size / 2
        pos = np.array([tool[0], tool[1], self.layout.grid.center[2] + half])
        self.block_pos[b] = pos
        cell = int(self.layout.grid.cell_of(pos))
        info = {"block": int(b), "cell": cell}
        if cell >= 0:
            if self.cell_filled_by[cell] >= 0:
                self.double_takes += 1
                self.events.append((self.t, who, "cell_taken_twice", info))
            else:
                self.cell_filled_by[cell] = b
                self.block_cell[b] = cell
                self.n_placed += 1
                self.events.append((self.t, who, "placed", info))
                return
        self.events.append((self.t, who, "dropped", info))

    def _safety(self, dt_check: float) -> None:
        ids = list(self.models)
        P = np.stack([self._phys_points[i] for i in ids])
        n, n_caps = len(ids), len(CAPSULES)
        gaps = np.empty((n, n, n_caps, n_caps))
        low = np.empty((n, n_caps))
        table_z = float(self.layout.grid.center[2])
        worst, d_tools = arm_clearances(P, _CAP0, _CAP1, CAPSULE_RADII, table_z, TOOL, gaps, low)
        self.d_min_rr = min(self.d_min_rr, d_tools)
        contacts: set[tuple[str, str]] = set()
        if worst < 0.0:  # something touches: find and name it
            for x, i in enumerate(ids):
                # the tool capsule may touch the table (grasping happens there), its tip may not
                for k in np.flatnonzero(low[x, :-1] < -1e-3):
                    self._contact(f"robot/{i}/{CAPSULE_NAMES[k]}", "table", float(low[x, k]),
                                  contacts)
                tip = float(P[x, TOOL, 2])
                if tip < table_z:
                    self._contact(f"robot/{i}/tool_tip", "table", tip - table_z, contacts)
                for y in range(x + 1, n):
                    for ka, kb in zip(*np.nonzero(gaps[x, y] < 0.0), strict=True):
                        self._contact(f"robot/{i}/{CAPSULE_NAMES[ka]}",
                                      f"robot/{ids[y]}/{CAPSULE_NAMES[kb]}",
                                      float(gaps[x, y, ka, kb]), contacts)
        # robot-human: separation of the tool to the closest tracked keypoint, S_p, contacts
        below = False
        for hid, h in self.humans.items():
            if not h.visible:
                continue
            kp = np.ascontiguousarray(h.keypoints, dtype=float)
            for i in ids:
                d_tool = float(np.sqrt(((kp - self._phys_points[i][11]) ** 2).sum(axis=1)).min())
                self.d_min_rh = min(self.d_min_rh, d_tool)
                below = below or d_tool < self.s_p
                a0, a1 = self._phys_points[i][_CAP0], self._phys_points[i][_CAP1]
                gap = np.empty((len(CAPSULES), len(kp)))
                capsule_gaps(a0, a1, CAPSULE_RADII, kp, kp, np.full(len(kp), HAND_KEYPOINT_RADIUS),
                             gap)
                for ka in np.flatnonzero((gap < 0.0).any(axis=1)):
                    self._contact(f"robot/{i}/{CAPSULE_NAMES[ka]}", f"human/{hid}/hand",
                                  float(gap[ka].min()), contacts)
        if below:
            self.t_below_sp += dt_check
        self._in_contact = contacts

    def _contact(self, a: str, b: str, gap: float, contacts: set[tuple[str, str]]) -> None:
        contacts.add((a, b))
        if (a, b) not in self._in_contact:  # a new contact (not the same one continuing)
            self.collisions.append(CollisionEvent(self.t, a, b, float(gap)))
            self.events.append((self.t, "world", "collision",
                                {"a": a, "b": b, "gap_m": float(gap)}))
            log.warning("collision at t=%.3f s: %s / %s (gap %.3f m)", self.t, a, b, gap)

    # ------------------------------------------------------------------ loop
    def _freeze_due(self) -> None:
        for rid, at in list(self._freeze_at.items()):
            drv = self.drivers[rid]
            if self.t >= at - 1e-9 and isinstance(drv, InProcessDriver):
                del self._freeze_at[rid]
                drv.freeze(self.t)
                a = drv.agent
                self.events.append((self.t, f"robot/{rid}", "frozen", {
                    "robot": rid, "holding": int(a.holding), "status": a.status.value,
                    "prioritised": bool(a.negotiator is not None and a.negotiator.prioritised)}))
                log.info("robot %d frozen at t=%.3f s", rid, self.t)

    def _released_work(self) -> bool:
        """A claim was released since the last call (an agent gave something up, or lost a
        race): for the no-progress timeout this is progress — each agent gives an item up at
        most once, so it cannot hide a deadlock for ever."""
        return any(isinstance(m, Claim) and m.action is ClaimAction.RELEASE
                   for m in self._claims.drain())

    def no_work_left(self) -> bool:
        """Some robot is dead, every other one rests and every task human finished (blocks
        may be left)."""
        states = {rid: d.liveness() for rid, d in self.drivers.items()}
        for rid, st in states.items():
            if st == "dead":
                at = getattr(self.drivers[rid], "frozen_at", None)
                self.frozen.setdefault(f"robot/{rid}", self.t if at is None else at)
        if "working" in states.values() or self._freeze_at or "dead" not in states.values():
            return False  # (nobody dead: resting robots with blocks left are a deadlock, or
            #              robots without a task -- the run goes on to its timeout or cap)
        return all(bool(getattr(self.humans[h], "finished", True)) for h in self._task_humans)

    def step(self) -> None:
        """One control cycle: every arm follows its agent's ``q_d``; humans move and are seen."""
        if self._freeze_at:
            self._freeze_due()
        self.bus.advance_to(self.t)
        for rid, drv in self.drivers.items():
            arm = self.arms[rid]
            q_d = drv.command(self.t, arm.q, arm.dq)
            arm.step(arm.q if q_d is None else q_d, self.dt)
        for hid, h in self.humans.items():
            h.step(self.t, self.dt)
            vis = bool(h.visible)
            for obs in self.perception[hid].update(self.t + self.dt, hid,
                                                   h.keypoints if vis else None, vis):
                self._world_ep.publish(f"{HandObservation.TOPIC}/{hid}", obs)
        self.t += self.dt

    def run(self, progress: Callable[[float], None] | None = None,
            stop: Callable[[], bool] | None = None) -> RunResult:
        sc = self.scenario
        run = sc.run
        n_max = int(round(run.max_time_s / self.dt))
        log_every = max(1, int(round(1.0 / (run.log_rate_hz * self.dt))))
        check = run.collision_check_period
        rec = _Recorder(self)
        wall0 = time.perf_counter()
        last_progress_t = 0.0
        reason = ""
        completion = None
        n_blocks = self.layout.n_blocks
        end_at = None
        n_placed = 0
        idle_since: float | None = None
        no_work = False
        last_placed_t = 0.0
        for k in range(n_max):
            self.step()
            if k % check == 0:  # the world's physical sampling: points, blocks, safety
                if self._released_work():
                    last_progress_t = self.t  # work given up: what is left shrank
                self._update_physical_points()
                self._blocks()
                for b in np.flatnonzero(self.block_held_by != -1):  # held blocks follow
                    self.block_pos[b] = self._holder_point(int(self.block_held_by[b]))
                self._safety(check * self.dt)
            if k % log_every == 0:
                rec.sample()
            placed = self.n_placed
            if placed > n_placed:
                n_placed = placed
                last_progress_t = last_placed_t = self.t
                if placed == n_blocks and completion is None:
                    completion = self.t
                    end_at = self.t + 1.0
            if end_at is not None and self.t >= end_at:
                break
            if completion is None and k % 50 == 0:  # 10 Hz: is any reachable work left?
                if self.no_work_left():
                    idle_since = self.t if idle_since is None else idle_since
                    if self.t - idle_since >= run.idle_end_s - 1e-9:
                        no_work = True
                        break
                else:
                    idle_since = None
            if self.t - last_progress_t > run.no_progress_timeout_s:
                reason = f"no block placed or given up for {run.no_progress_timeout_s:g} s"
                break
            if progress is not None and k % 500 == 0:
                progress(self.t)
            if run.wall_clock_limit_s and time.perf_counter() - wall0 > run.wall_clock_limit_s:
                reason = f"wall-clock limit of {run.wall_clock_limit_s:g} s reached"
                break
            if stop is not None and k % 50 == 0 and stop():
                reason = "stopped"
                break
        else:
            if completion is None:
                reason = f"simulated-time cap of {run.max_time_s:g} s reached"
        if no_work:
            self.no_work_left()  # the final liveness picture
            completion = last_placed_t if n_placed else None
            reason = "no reachable work left"
        wall = time.perf_counter() - wall0
        rec.sample()
        for rid, drv in self.drivers.items():
            for t, kind, info in drv.agent_events():
                self.events.append((t, f"robot/{rid}", f"agent_{kind}", info))
        for hid, h in self.humans.items():
            for t, kind, info in h.events:
                self.events.append((t, f"human/{hid}", f"human_{kind}", info))
        self.events.sort(key=lambda e: e[0])
        placed = int((self.block_cell >= 0).sum())
        res = RunResult(
            scenario=sc, t_end=self.t, completion_time_s=completion, blocks_placed=placed,
            deadlocked=completion is None, deadlock_reason=reason if completion is None else "",
            collisions=self.collisions, d_min_rr_m=self.d_min_rr, events=self.events,
            series=rec.arrays(), wall_time_s=wall,
            placements={int(b): int(c) for b, c in enumerate(self.block_cell) if c >= 0},
            double_takes=self.double_takes,
            agents_info={f"robot/{i}": d.info() for i, d in self.drivers.items()},
            d_min_rh_m=self.d_min_rh, t_below_sp_s=self.t_below_sp, s_p_m=self.s_p,
            no_work_left=no_work, frozen=dict(self.frozen),
            held_at_end={int(b): self._holder_name(int(self.block_held_by[b]))
                         for b in np.flatnonzero(self.block_held_by != -1)},
        )
        if no_work:
            res.deadlock_reason = reason
        return settle(res, build_assignment(sc))

    def _holder_name(self, code: int) -> str:
        return f"robot/{code}" if code >= 0 else f"human/{-1000 - code}"


class _Recorder:
    """Time series sampled at the log rate (see :mod:`dvmc.sim.output` for the format)."""

    GROUPS = GROUPS  # the controller's component groups, in its order

    def __init__(self, world: World) -> None:
        self.w = world
        self.rows: dict[str, list] = {k: [] for k in (
            "t", "tool", "tool_goal", "tool_target", "q", "q_d", "status", "rho", "prioritised",
            "yielding", "forces", "block_pos", "points")}

    def sample(self) -> None:
        w = self.w
        r = self.rows
        r["t"].append(w.t)
        tools, goals, targets, qs, qds, st, rho, pri, yld, forces, pts = ([] for _ in range(11))
        nan3 = np.full(3, np.nan)
        for rid, drv in w.drivers.items():
            v = drv.view()
            tools.append(w._phys_points[rid][11])
            pts.append(w._phys_points[rid])
            qs.append(w.arms[rid].q.copy())
            goals.append(nan3 if v["goal"] is None else v["goal"])
            targets.append(nan3 if v["target"] is None else v["target"])
            qds.append(w.arms[rid].q.copy() if v["q_d"] is None else v["q_d"])
            rho.append(v["rho"])
            forces.append(v["forces"])
            st.append(_STATUS_CODES[v["status"]])
            pri.append(v["prioritised"])
            yld.append(v["yielding"])
        r["tool"].append(tools)
        r["points"].append(pts)
        r["tool_goal"].append(goals)
        r["tool_target"].append(targets)
        r["q"].append(qs)
        r["q_d"].append(qds)
        r["status"].append(st)
        r["rho"].append(rho)
        r["prioritised"].append(pri)
        r["yielding"].append(yld)
        r["forces"].append(forces)
        r["block_pos"].append(w.block_pos.copy())
        if w.humans:
            r.setdefault("hands", []).append([
                np.asarray(h.keypoints) if h.visible else np.full((21, 3), np.nan)
                for h in w.humans.values()])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.rows.items()}
        out["robot_ids"] = np.array(list(self.w.drivers))
        if self.w.humans:
            out["human_ids"] = np.array(list(self.w.humans))
        out["force_groups"] = np.array(self.GROUPS)
        out["status_names"] = np.array(list(_STATUS_CODES))
        return out


_STATUS_CODES = {"idle": 0, "moving": 1, "grasping": 2, "releasing": 3, "holding": 4,
                 "resting": 5}
