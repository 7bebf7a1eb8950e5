"""The simulated workcell: clock, physical arms, blocks, safety checks, logging.

Each cycle of ``dt`` the world

1. advances the message bus clock (messages published during the previous cycle become visible:
   every agent sees the same, one-cycle-old picture of the others — deterministic and symmetric);
2. steps every robot agent with its own arm's measured joints (the only thing it gets from the
   world directly, standing for the arm's hardware interface) and sends the returned ``q_d`` to
   that arm's position servo;
3. reads the robots' published states to attach a block to a tool that reports holding it (if the
   physical tool really is at the block) and to drop it where the tool releases it;
4. every ``collision_check_period`` cycles, checks the physical arms for contact (capsules around
   the links, between robots and against the table) and records tool-to-tool distances;
5. logs a sample at ``log_rate_hz``.

Link capsules (segments between consecutive body points of :mod:`dvmc.robot`, radius in m):
shoulder 0–1 (0.06), upper arm 1–4 (0.055), forearm 4–8 (0.045), wrist 8–9 and 9–10 (0.045),
tool 10–11 (0.03). The tool capsule may touch the table (grasping happens there); every other
capsule must stay above the table surface. A held block is a sphere of the block's half
diagonal around its centre for robot-robot checks.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dvmc.agent import AgentConfig, RobotAgent
from dvmc.messages import RobotState
from dvmc.negotiation import Negotiator
from dvmc.robot import PositionServoArm, UR5Model
from dvmc.sim.scenario import Scenario, home_configuration, rest_position, robot_model
from dvmc.task import Assignment, assign, placement_order
from dvmc.transport import InProcessBus

log = logging.getLogger(__name__)

CAPSULES = np.array([[0, 1], [1, 4], [4, 8], [8, 9], [9, 10], [10, 11]])
CAPSULE_RADII = np.array([0.06, 0.055, 0.045, 0.045, 0.045, 0.03])
CAPSULE_NAMES = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "tool")
GRASP_TOLERANCE_M = 0.025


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

    @property
    def realtime_factor(self) -> float:
        return self.t_end / self.wall_time_s if self.wall_time_s > 0 else float("inf")


class World:
    """The in-process workcell of a :class:`Scenario` (robots as independent agents)."""

    def __init__(self, scenario: Scenario, *, bus: InProcessBus | None = None) -> None:
        self.scenario = scenario
        self.dt = scenario.run.dt
        self.bus = bus or InProcessBus(latency_s=self.dt / 2)
        self.t = 0.0
        lay = scenario.layout
        self.layout = lay
        self.block_pos = lay.blocks.copy()
        self.block_held_by = np.full(lay.n_blocks, -1)
        self.block_cell = np.full(lay.n_blocks, -1)
        self.cell_filled_by = np.full(lay.n_cells, -1)
        self.models: dict[int, UR5Model] = {}
        self.arms: dict[int, PositionServoArm] = {}
        self.agents: dict[int, RobotAgent] = {}
        self.events: list[tuple[float, str, str, dict]] = []
        self.collisions: list[CollisionEvent] = []
        self._in_contact: set[tuple[str, str]] = set()
        self.double_takes = 0
        self._last_holding: dict[int, int] = {}
        self._held_offset: dict[int, np.ndarray] = {}

        anchors = {s.agent_id: np.asarray(s.base) for s in scenario.robots}
        assignment = assign(lay, anchors, scenario.scenario)
        for s in scenario.robots:
            if s.blocks is not None:
                assignment[s.agent_id] = Assignment(s.agent_id, tuple(sorted(s.cells)), s.blocks)
            model = robot_model(s)
            rest = rest_position(s, lay)
            q0 = model.inverse_kinematics(rest, home_configuration(model))
            self.models[s.id] = model
            self.arms[s.id] = PositionServoArm(model, q0)
            rng = np.random.default_rng([scenario.seed, s.id])
            order = (list(s.cells) if s.cells is not None
                     else placement_order(lay.grid, assignment[s.agent_id].cells, rng))
            cfg = AgentConfig(robot_id=s.id, controller=s.params, task=scenario.task, dt=self.dt)
            negotiator = self._make_negotiator(s) if scenario.negotiation else None
            self.agents[s.id] = RobotAgent(
                cfg, model, q0, lay, assignment[s.agent_id], order,
                self.bus.endpoint(s.agent_id), rest_position=rest, negotiator=negotiator,
            )
            self._last_holding[s.id] = -1
        self._world_ep = self.bus.endpoint("world")
        self._states = self._world_ep.subscribe(RobotState.TOPIC)
        self._data = {i: m.create_data() for i, m in self.models.items()}
        self._phys_points: dict[int, np.ndarray] = {}
        self._update_physical_points()
        self.d_min_rr = float("inf")

    def _make_negotiator(self, spec) -> Negotiator:
        return Negotiator(spec.id, self.scenario.negotiation_params, seed=self.scenario.seed)

    # ------------------------------------------------------------------ physics
    def _update_physical_points(self) -> None:
        for i, m in self.models.items():
            self._phys_points[i] = m.kinematics(self._data[i], self.arms[i].q).points

    def _blocks(self) -> None:
        """Attach / release blocks according to the robots' published holding state."""
        latest: dict[int, RobotState] = {}
        for msg in self._states.drain():
            latest[msg.robot_id] = msg
        for rid, msg in latest.items():
            prev = self._last_holding[rid]
            now = msg.holding
            if now == prev:
                continue
            tool = self._phys_points[rid][11]
            if prev >= 0:
                self._release(rid, prev, tool)
            if now >= 0:
                self._grasp(rid, now, tool)
            self._last_holding[rid] = now

    def _grasp(self, rid: int, b: int, tool: np.ndarray) -> None:
        if self.block_held_by[b] >= 0 or self.block_cell[b] >= 0:
            self.double_takes += 1
            self.events.append((self.t, f"robot/{rid}", "double_take", {"block": int(b)}))
            return
        off = self.block_pos[b] - tool
        if np.linalg.norm(off) > GRASP_TOLERANCE_M:
            self.events.append((self.t, f"robot/{rid}", "grasp_missed",
                                {"block": int(b), "miss_m": float(np.linalg.norm(off))}))
            return
        self.block_held_by[b] = rid
        self._held_offset[b] = np.zeros(3)
        self.events.append((self.t, f"robot/{rid}", "grasped", {"block": int(b)}))

    def _release(self, rid: int, b: int, tool: np.ndarray) -> None:
        if self.block_held_by[b] != rid:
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
                self.events.append((self.t, f"robot/{rid}", "cell_taken_twice", info))
            else:
                self.cell_filled_by[cell] = b
                self.block_cell[b] = cell
                self.events.append((self.t, f"robot/{rid}", "placed", info))
                return
        self.events.append((self.t, f"robot/{rid}", "dropped", info))

    def _safety(self) -> None:
        ids = list(self.models)
        caps = {i: (self._phys_points[i][CAPSULES[:, 0]], self._phys_points[i][CAPSULES[:, 1]])
                for i in ids}
        table_z = self.layout.grid.center[2]
        contacts: set[tuple[str, str]] = set()
        for i in ids:
            a0, a1 = caps[i]
            low = np.minimum(a0[:, 2], a1[:, 2])[:-1] - CAPSULE_RADII[:-1]
            tip = self._phys_points[i][11][2]
            for k in np.flatnonzero(low < table_z - 1e-3):
                self._contact(f"robot/{i}/{CAPSULE_NAMES[k]}", "table", low[k] - table_z,
                              contacts)
            if tip < table_z:
                self._contact(f"robot/{i}/tool_tip", "table", tip - table_z, contacts)
        for x, i in enumerate(ids):
            for j in ids[x + 1:]:
                ti, tj = self._phys_points[i][11], self._phys_points[j][11]
                self.d_min_rr = min(self.d_min_rr, float(np.linalg.norm(ti - tj)))
                a0, a1 = caps[i]
                b0, b1 = caps[j]
                dist = segment_distances(a0[:, None], a1[:, None], b0[None], b1[None])
                gap = dist - CAPSULE_RADII[:, None] - CAPSULE_RADII[None, :]
                for ka, kb in zip(*np.nonzero(gap < 0.0), strict=True):
                    self._contact(f"robot/{i}/{CAPSULE_NAMES[ka]}",
                                  f"robot/{j}/{CAPSULE_NAMES[kb]}", gap[ka, kb], contacts)
        self._in_contact = contacts

    def _contact(self, a: str, b: str, gap: float, contacts: set[tuple[str, str]]) -> None:
        contacts.add((a, b))
        if (a, b) not in self._in_contact:  # a new contact (not the same one continuing)
            self.collisions.append(CollisionEvent(self.t, a, b, float(gap)))
            self.events.append((self.t, "world", "collision",
                                {"a": a, "b": b, "gap_m": float(gap)}))
            log.warning("collision at t=%.3f s: %s / %s (gap %.3f m)", self.t, a, b, gap)

    # ------------------------------------------------------------------ loop
    def step(self) -> None:
        self.bus.advance_to(self.t)
        for rid, agent in self.agents.items():
            q_d = agent.step(self.t, self.arms[rid].q)
            self.arms[rid].step(q_d, self.dt)
        self.t += self.dt

    def run(self, progress: Callable[[float], None] | None = None) -> RunResult:
        sc = self.scenario
        run = sc.run
        n_max = int(round(run.max_time_s / self.dt))
        log_every = max(1, int(round(1.0 / (run.log_rate_hz * self.dt))))
        rec = _Recorder(self)
        wall0 = time.perf_counter()
        last_progress_t = 0.0
        reason = ""
        completion = None
        n_blocks = self.layout.n_blocks
        end_at = None
        n_placed = 0
        for k in range(n_max):
            self.step()
            holding_any = any(v >= 0 for v in self._last_holding.values())
            if k % run.collision_check_period == 0 or holding_any:
                self._update_physical_points()
            self._blocks()
            for b in np.flatnonzero(self.block_held_by >= 0):
                self.block_pos[b] = self._phys_points[int(self.block_held_by[b])][11]
            if k % run.collision_check_period == 0:
                self._safety()
            if k % log_every == 0:
                rec.sample()
            placed = int((self.block_cell >= 0).sum())
            if placed > n_placed:
                n_placed = placed
                last_progress_t = self.t
                if placed == n_blocks and completion is None:
                    completion = self.t
                    end_at = self.t + 1.0
            if end_at is not None and self.t >= end_at:
                break
            if self.t - last_progress_t > run.no_progress_timeout_s:
                reason = f"no block placed for {run.no_progress_timeout_s:g} s"
                break
            if progress is not None and k % 500 == 0:
                progress(self.t)
            if run.wall_clock_limit_s and time.perf_counter() - wall0 > run.wall_clock_limit_s:
                reason = f"wall-clock limit of {run.wall_clock_limit_s:g} s reached"
                break
        else:
            if completion is None:
                reason = f"simulated-time cap of {run.max_time_s:g} s reached"
        wall = time.perf_counter() - wall0
        rec.sample()
        for a in self.agents.values():
            for t, kind, info in a.events:
                self.events.append((t, a.agent_id, f"agent_{kind}", info))
        self.events.sort(key=lambda e: e[0])
        placed = int((self.block_cell >= 0).sum())
        return RunResult(
            scenario=sc, t_end=self.t, completion_time_s=completion, blocks_placed=placed,
            deadlocked=completion is None, deadlock_reason=reason if completion is None else "",
            collisions=self.collisions, d_min_rr_m=self.d_min_rr, events=self.events,
            series=rec.arrays(), wall_time_s=wall,
            placements={int(b): int(c) for b, c in enumerate(self.block_cell) if c >= 0},
            double_takes=self.double_takes,
            agents_info={a.agent_id: self._agent_info(a) for a in self.agents.values()},
        )

    @staticmethod
    def _agent_info(a: RobotAgent) -> dict:
        info = {"dropped_messages": a.dropped_messages, "finished": a.finished}
        if a.negotiator is not None:
            info.update(a.negotiator.summary())
        return info


class _Recorder:
    """Time series sampled at the log rate (see :mod:`dvmc.sim.output` for the format)."""

    GROUPS = ("goal", "robot_avoidance", "priority_safety", "human_avoidance", "human_damper",
              "table")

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
        for rid, a in w.agents.items():
            out = a.last
            tools.append(w._phys_points[rid][11])
            pts.append(w._phys_points[rid])
            qs.append(w.arms[rid].q.copy())
            if out is None:
                goals.append(np.full(3, np.nan))
                qds.append(w.arms[rid].q.copy())
                rho.append(0.0)
                forces.append(np.zeros((len(self.GROUPS), 3)))
            else:
                goals.append(out.goal)
                qds.append(out.q_d)
                rho.append(out.rho)
                forces.append(np.array([out.forces.get(g, np.zeros(3)) for g in self.GROUPS]))
            targets.append(a.ctrl.target)
            st.append(_STATUS_CODES[a.status.value])
            neg = a.negotiator
            pri.append(bool(neg is not None and neg.prioritised))
            yld.append(bool(neg is not None and neg.yielding))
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

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.rows.items()}
        out["robot_ids"] = np.array(list(self.w.agents))
        out["force_groups"] = np.array(self.GROUPS)
        out["status_names"] = np.array(list(_STATUS_CODES))
        return out


_STATUS_CODES = {"idle": 0, "moving": 1, "grasping": 2, "releasing": 3, "holding": 4,
                 "resting": 5}
