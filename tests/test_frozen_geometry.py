"""A frozen robot as an obstacle of known geometry.

Unit tests: the approach column (the tool, gripper and held block swept down to an item) in
closed form and against a sampled reference, the frozen robot's capsules rebuilt from its 12
points, the rule (an item is unreachable exactly when its gap is below the margin), the
give-up timer that a clear item does not trip, the rise from a cell just filled judged by its
column, and the frozen robot left out of the avoidance (and then no reason for a prioritised
robot to keep avoiding the robots that yield). Whole-world tests: the survivors of a freeze
place every block whose approach clears, and ``unreachable`` lists exactly the items the
geometry rules out.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dvmc.agent import AgentConfig, Neighbours, Progress
from dvmc.agent.frozen import UNDER, FrozenReach, under_reason
from dvmc.agent.giveup import GiveUp
from dvmc.agent.negotiate import Negotiation
from dvmc.agent.pickplace import PutBack
from dvmc.body import MARGIN_M, BodyModel
from dvmc.body.clearance import (
    REBUILT_REACH_M,
    TOOL_PARTS,
    approach_column,
    body_gap,
    column_gaps,
    frozen_capsules,
    tool_column_parts,
)
from dvmc.body.fit import FLANGE_Y_M, TOOL_LENGTH_M
from dvmc.body.model import robot_robot_gaps
from dvmc.capsules import segment_distances
from dvmc.errors import ConfigError
from dvmc.events import EventKind
from dvmc.messages import RobotState, Status
from dvmc.robot import Q_HOME, UR5Model
from dvmc.sim import World, scenario_from_dict, summary_dict
from dvmc.task import Assignment, ClaimBook, Layout, TaskSelector
from dvmc.task.sequence import STEP_LIFT, STEP_RELEASE, STEP_RETREAT, STEP_TRANSFER

H = 0.10                                   # the default approach height
FROZEN = UR5Model((0.5, 0.0, 0.0), math.pi)  # the frozen robot, facing the grid at the origin
TOOL = np.array([0.1, 0.3, 0.015])        # its tool centre point, pointing down (off the grid)
_u = (TOOL - FROZEN.base_position)[:2]
AWAY = np.r_[_u / np.linalg.norm(_u), 0.0]  # horizontally away from its arm


def _pose(model: UR5Model, tool) -> np.ndarray:
    return model.inverse_kinematics(np.asarray(tool, float), Q_HOME)


def _points(model: UR5Model, q) -> np.ndarray:
    return model.kinematics(model.create_data(), q).points.copy()


@pytest.fixture(scope="module")
def frozen():
    q = _pose(FROZEN, TOOL)
    return q, _points(FROZEN, q)


def _names():
    return BodyModel.fitted().names


# ------------------------------------------------------------------ the approach column


def test_the_approach_column_is_the_tool_parts_swept_down():
    """Each tool part's axis ends sit at ``tcp - y`` above the tool centre point (the tool
    axis ``y`` of ``wrist_3_link`` points down): the palm, a sphere at y = 97.3 mm, at
    182.3 - 97.3 = 85 mm; its column runs from there to ``h`` higher."""
    b = BodyModel.fitted()
    names, lo, hi, r = tool_column_parts()
    assert names == TOOL_PARTS
    tcp = FLANGE_Y_M + TOOL_LENGTH_M
    for k, name in enumerate(names):
        c = b.names.index(name)
        ys = np.array([b.p0[c][1], b.p1[c][1]])
        assert lo[k] == pytest.approx(tcp - ys.max()) and hi[k] == pytest.approx(tcp - ys.min())
        off = max(math.hypot(p[0], p[2]) for p in (b.p0[c], b.p1[c]))   # off the tool axis
        assert r[k] == pytest.approx(b.radii[c] + off) and off < 3e-3
    x = np.array([0.2, -0.1, 0.015])
    c0, c1, rc = approach_column(x, H)
    k = names.index("palm")
    np.testing.assert_allclose(c0[k], x + [0.0, 0.0, 0.085], atol=1e-9)
    np.testing.assert_allclose(c1[k], x + [0.0, 0.0, 0.085 + H], atol=1e-9)
    with pytest.raises(ConfigError):
        approach_column(x, -0.1)


def test_beside_a_vertical_wrist_the_gap_is_the_horizontal_distance_less_the_radii(frozen):
    """The frozen tool points down, so its wrist 2 capsule is vertical; an item ``rho`` from
    the frozen tool, away from the arm, puts this robot's palm column beside it at the same
    heights: the gap is the horizontal distance between the two axes less both radii."""
    _, P = frozen
    a0, a1, ra = frozen_capsules(P)
    w = _names().index("wrist_2")
    assert abs(a0[w, 0] - a1[w, 0]) < 1e-3 and abs(a0[w, 1] - a1[w, 1]) < 1e-3
    r_palm = tool_column_parts()[3][TOOL_PARTS.index("palm")]
    for rho in (0.13, 0.15, 0.2):
        x = TOOL + rho * AWAY
        g = column_gaps(P, x, H)
        expected = math.hypot(a0[w, 0] - x[0], a0[w, 1] - x[1]) - r_palm - ra[w]
        assert (g.part, g.frozen_part) == ("palm", "wrist_2")
        assert g.gap_m == pytest.approx(expected, abs=2e-4)


def test_the_column_is_the_exact_sweep_of_the_tool_capsules(frozen):
    """Reference: this robot's own fitted tool capsules placed at 41 poses down the approach
    (inverse kinematics) against the frozen robot's rebuilt capsules; the column's gap is the
    smallest of them (the sweep contains every pose) to within the sampling step."""
    _, P = frozen
    me = UR5Model((-0.5, 0.0, 0.0), 0.0)
    body = BodyModel.fitted()
    tool = [body.names.index(n) for n in TOOL_PARTS]
    fc = frozen_capsules(P)
    for x in (np.array([-0.03, 0.0, 0.015]), np.array([0.09, 0.13, 0.015]),
              np.array([0.105, -0.19, 0.015])):
        q = _pose(me, x + [0.0, 0.0, H])
        qs = []
        for z in np.linspace(H, 0.0, 41):
            q = me.inverse_kinematics(x + [0.0, 0.0, z], q)
            qs.append(q)
        a0, a1, r = body.world_capsules(np.array(qs), me.base_position, me.base_yaw)
        g = robot_robot_gaps((a0[:, tool], a1[:, tool], r[tool]), fc)
        sampled = float(g.min())
        exact = column_gaps(P, x, H).gap_m
        assert exact <= sampled + 1e-4
        assert sampled - exact < 2e-3


def test_the_rebuilt_capsules_are_the_fitted_ones_and_hold_base_and_wrist_3(frozen):
    """From the 12 points: every capsule is the fitted one at the robot's pose, but the base
    and wrist 3 (their turn is not in the points), which are spheres holding the real ones."""
    q, P = frozen
    a0, a1, ra = frozen_capsules(P)
    b0, b1, rb = BodyModel.fitted().world_capsules(q, FROZEN.base_position, FROZEN.base_yaw)
    for c, name in enumerate(_names()):
        if name in ("base", "wrist_3"):
            for end in (b0[c], b1[c]):
                d = segment_distances(a0[c], a1[c], end, end)
                assert d + rb[c] <= ra[c] + 1e-9, name
        else:
            np.testing.assert_allclose([a0[c], a1[c]], [b0[c], b1[c]], atol=1e-6)
            assert ra[c] == rb[c]
    with pytest.raises(ConfigError):
        frozen_capsules(P[:11])


def test_rebuilt_capsules_lie_within_their_reach_of_the_body_points_and_the_broad_phase():
    """Over random poses every rebuilt capsule lies within ``REBUILT_REACH_M`` of one of the 12
    points (``min_p max(|a0 - p|, |a1 - p|) + r``), so :func:`body_gap` may answer with the
    points' distance less twice that; its answers are the exact gap, or a bound at least the
    asked-for value and below the exact gap."""
    m = UR5Model()
    d = m.create_data()
    rng = np.random.default_rng(11)
    other = UR5Model((0.8, 0.1, 0.0), math.pi)
    worst = 0.0
    for _ in range(300):
        q = rng.uniform(-math.pi, math.pi, 6)
        P = m.kinematics(d, q).points
        a0, a1, r = frozen_capsules(P)
        da = np.linalg.norm(a0[:, None] - P[None], axis=-1)
        db = np.linalg.norm(a1[:, None] - P[None], axis=-1)
        worst = max(worst, float((np.maximum(da, db).min(axis=1) + r).max()))
        Q = _points(other, rng.uniform(-math.pi, math.pi, 6))
        fc = frozen_capsules(Q)
        b0, b1, rb = fc
        g = segment_distances(a0[:, None, :], a1[:, None, :], b0[None, :, :], b1[None, :, :])
        exact = float((g - r[:, None] - rb[None, :]).min())
        for enough in (-1.0, 0.01, 0.3):
            got = body_gap(P, fc, Q, enough)
            assert got == pytest.approx(exact, abs=1e-12) or enough <= got <= exact
    assert worst <= REBUILT_REACH_M


# ------------------------------------------------------------------ the rule


class _Feed:
    """A neighbour feed that listens to every robot (no neighbour list)."""

    selective = False

    def update(self, own_points, points) -> bool:
        return False


class _Log:
    def __init__(self):
        self.events = []

    def __call__(self, t, kind, info):
        self.events.append((t, kind, info))


def _layout_at(rhos) -> Layout:
    """A paper grid with one block ``rho`` from the frozen tool (away from its arm) each."""
    base = Layout.paper_default()
    return Layout(base.grid, np.array([TOOL + rho * AWAY for rho in rhos]), base.block_size)


def _neighbours(layout, model=None, **cfg):
    n = len(layout.blocks)
    a = Assignment("robot/1", tuple(range(n)), tuple(range(n)))
    sel = TaskSelector("robot/1", a, list(range(layout.n_cells)))
    config = AgentConfig(robot_id=1, **cfg)
    return Neighbours(config, sel, ClaimBook(), layout, _Feed(), _Log(), model), sel


def _freeze(nbs, P, t=0.0):
    nbs.take(RobotState(2, t, 1, P, P[-1], Status.FROZEN, -1), t)
    (nb,) = list(nbs.expire(t))
    return nbs.mark_under(t, nb)


def test_an_item_is_unreachable_exactly_when_its_gap_is_below_the_margin(frozen):
    """A block whose palm column passes the frozen wrist 2 at a gap of margin ± 2 mm (closed
    form: ``rho = r_palm + r_wrist2 + gap``): below the margin it is marked, its gap in the
    reason; above, it is not, and the frozen robot is no reason to give it up."""
    _, P = frozen
    a0, _, ra = frozen_capsules(P)
    w = _names().index("wrist_2")
    r_sum = tool_column_parts()[3][TOOL_PARTS.index("palm")] + ra[w]
    off = math.hypot(a0[w, 0] - TOOL[0], a0[w, 1] - TOOL[1])   # the wrist's axis off the tool's
    for gap, margin, ruled_out in ((MARGIN_M - 0.002, MARGIN_M, True),
                                   (MARGIN_M + 0.002, MARGIN_M, False),
                                   (MARGIN_M + 0.002, 0.02, True), (-0.03, MARGIN_M, True)):
        lay = _layout_at([r_sum + gap - off])
        nbs, sel = _neighbours(lay, frozen_clearance_m=margin)
        marked, why = _freeze(nbs, P)
        assert why == "under frozen robot/2"
        assert (("block", 0) in marked) is ruled_out
        assert nbs.reach.clears([2], "block", 0) is not ruled_out
        assert not nbs.reach.clears([3], "block", 0)         # no table for robot 3
        if ruled_out:
            assert sel.unreachable_blocks[0] == (
                f"under frozen robot/2: gap {1000 * gap:.0f} mm < {1000 * margin:.0f} mm "
                "margin (palm-wrist_2)")
        else:
            assert sel.unreachable_blocks == {}


def test_with_a_model_the_arm_at_the_grasp_and_the_top_is_judged_too(frozen):
    """This robot's whole body at the two ends of the approach: the gap is never larger than
    the column's, and an item whose column clears but whose arm pose would pass through the
    frozen arm is ruled out by the arm."""
    _, P = frozen
    me = UR5Model((0.0, -0.5, 0.0), math.pi / 2)
    reach = FrozenReach(MARGIN_M, H, me)
    lay = Layout.paper_default()
    seen_arm = False
    for i, x in enumerate(lay.blocks):
        g = reach.gap(P, ("block", i), x)
        col = column_gaps(P, x, H)
        assert g.gap_m <= col.gap_m + 1e-12
        seen_arm |= g.part not in TOOL_PARTS and g.gap_m < MARGIN_M <= col.gap_m
    assert seen_arm


def test_the_reason_names_the_gap_the_margin_and_the_parts():
    from dvmc.body.clearance import Gap
    assert under_reason(3, Gap(-0.0044, "jaws", "forearm"), 0.01) == \
        "under frozen robot/3: gap -4 mm < 10 mm margin (jaws-forearm)"


# ------------------------------------------------------------------ timers and avoidance


def test_a_frozen_robot_the_approach_clears_trips_no_give_up_timer(frozen):
    """With the frozen tool near the tool, a block whose approach clears the frozen body is
    not given up after ``give_up_frozen_s``; one it rules out (or before the table exists) is."""
    _, P = frozen
    lay = _layout_at([0.20])
    nbs, sel = _neighbours(lay, give_up_frozen_s=5.0, frozen_guard_m=0.3)
    cfg = nbs.config
    _freeze(nbs, P)
    sel.next_pair(nbs.book, 0.0)
    assert sel.current.block == 0 and nbs.reach.clears([2], "block", 0)
    tool = lay.blocks[0] + [0.0, 0.0, 0.1]
    p = Progress(cfg, nbs, negotiating=False)
    p.due(1.0, 0, 0.5, False, tool)
    assert nbs.frozen_near(10.0, tool, 0.3) == [2]
    assert not p.due(10.0, 0, 0.5, False, tool)      # 9 s with no progress: not given up
    # the same stall with the block ruled out (its table says so): given up
    nbs.reach.robots[2].gaps[("block", 0)] = nbs.reach.robots[2].gaps[("block", 0)]._replace(
        gap_m=0.0)
    assert p.due(10.01, 0, 0.5, False, tool)


def test_the_frozen_robot_is_left_out_of_the_avoidance_while_the_body_keeps_the_margin(frozen):
    _, P = frozen
    lay = _layout_at([0.20])
    nbs, sel = _neighbours(lay)
    me = UR5Model((-0.5, 0.0, 0.0), 0.0)
    _freeze(nbs, P)
    np.testing.assert_array_equal(nbs.foreign_points(), P)   # no target: avoided
    sel.next_pair(nbs.book, 0.0)
    nbs.approach(0)                                          # the block clears
    far = _points(me, _pose(me, lay.blocks[0] + [0.0, 0.0, 0.1]))
    nbs.update_feed(far)
    assert nbs.reach.exempt == {2} and len(nbs.foreign_points()) == 0
    near = _points(me, _pose(me, TOOL + 0.13 * AWAY + [0.0, 0.0, 0.1]))   # palm 5 mm from it
    assert nbs.reach.body_gap(near, 2) < MARGIN_M
    nbs.update_feed(near)
    assert nbs.reach.exempt == frozenset()
    np.testing.assert_array_equal(nbs.foreign_points(), P)
    nbs.update_feed(far)
    nbs.approach(4)                                          # cell 0 of the grid: ruled out?
    nbs.update_feed(far)
    assert (2 in nbs.reach.exempt) == nbs.reach.clears([2], "cell", sel.current.cell)
    for _ in range(7):            # no sequence asks for the target any more: it lapses
        nbs.update_feed(far)
    assert nbs.reach.target is None and nbs.reach.exempt == frozenset()
    nbs.take(RobotState(2, 1.0, 2, P, P[-1], Status.MOVING, -1), 1.0)   # heard again
    assert nbs.reach.robots == {} and nbs.reach.exempt == frozenset()
    np.testing.assert_array_equal(nbs.foreign_points(), P)


def test_the_rise_from_a_cell_just_filled_is_judged_by_its_column_and_never_marked(frozen):
    """A robot rising from the cell it just filled (no pair left, the cell done) when a robot
    freezes: the cell is judged like any item (its approach column is the rise), never marked
    (it is filled); a cell that clears is no reason for the frozen-robot timer and leaves the
    frozen robot out of the avoidance, one that does not clear is both."""
    _, P = frozen
    lay = _layout_at([0.20])
    reach = FrozenReach(MARGIN_M, H)        # the approach columns only, as _neighbours has it
    centers = lay.cell_centers()
    gaps = [reach.gap(P, ("cell", c), x).gap_m for c, x in enumerate(centers)]
    clear_cell = int(np.argmax(gaps))
    ruled_cell = int(np.argmin(gaps))
    margin = 0.5 * (gaps[clear_cell] + gaps[ruled_cell])   # one cell clears it, one does not
    assert gaps[clear_cell] - gaps[ruled_cell] > 0.02
    me = UR5Model((-0.5, 0.0, 0.0), 0.0)
    for cell, clears in ((clear_cell, True), (ruled_cell, False)):
        nbs, _ = _neighbours(lay, frozen_clearance_m=margin)
        a = Assignment("robot/1", (cell,), (0,))
        sel = nbs.selector = TaskSelector("robot/1", a, [cell])
        sel.next_pair(nbs.book, 0.0)
        nbs.approach(STEP_RELEASE)                  # the sequence ran for this pair
        sel.complete(nbs.book, 0.1)                 # placed: no pair, the cell done
        marked, _ = _freeze(nbs, P, 0.2)
        assert ("cell", cell) not in marked and cell not in sel.unreachable_cells
        assert nbs.reach.robots[2].gaps[("cell", cell)].gap_m == pytest.approx(gaps[cell])
        assert nbs.clears([2], STEP_RETREAT) is clears
        assert not nbs.clears([2], STEP_LIFT)       # before the release: no item
        nbs.approach(STEP_RETREAT)
        nbs.update_feed(_points(me, _pose(me, centers[cell] + [0.0, 0.0, 0.1])))
        assert (nbs.reach.exempt == {2}) is clears


def test_a_block_put_back_is_judged_by_its_own_column_and_a_parked_one_not(frozen):
    """No cell left for the held block: put back where it was picked, it is set down in the
    column of its pick, so the block's gap decides (in the transfer, the descent and the rise
    after the release); parked off the grid there is no item, and the frozen-robot timer
    applies. The give-up part tells the neighbours which of the two it is."""
    _, P = frozen
    lay = _layout_at([0.20])
    nbs, sel = _neighbours(lay)
    stage = {"returning": True}
    nbs.returning = lambda: stage["returning"]
    sel.next_pair(nbs.book, 0.0)
    sel.hold_block()
    new, _ = sel.give_up_cell(nbs.book, 0.1, "no progress")
    assert new is None and sel.current.cell < 0           # holding it, no cell left
    _freeze(nbs, P, 0.2)
    assert nbs.reach.clears([2], "block", 0)
    for step in (STEP_TRANSFER, STEP_RELEASE):
        assert nbs.clears([2], step)
    nbs.approach(STEP_RELEASE)
    stage["returning"] = False                            # parked instead
    assert not nbs.clears([2], STEP_TRANSFER)
    stage["returning"] = True
    nbs.approach(STEP_RELEASE)
    sel.release_block(nbs.book, 0.3, "put back")          # set down: the rise
    assert sel.current is None and nbs.clears([2], STEP_RETREAT)
    # the wiring: GiveUp reads the task's put-back stage
    task = SimpleNamespace(putting_back=PutBack.RETURN)
    GiveUp(nbs.config, task, nbs, sel, nbs.book, None, _Log(), lambda msgs: None)
    assert nbs.returning()
    task.putting_back = PutBack.PARK
    assert not nbs.returning()


class _Prioritised:
    """A negotiator that grants this robot the priority (mode: goal on, robot avoidance off)."""

    holder = None
    prioritised = True
    params = SimpleNamespace(local_radius_m=None, lease_s=2.0, rest_tolerance_m=0.05)
    log: list = []
    exclusions: list = []

    def update(self, t, own, msgs, holder_alive=True):
        return (True, False), []


def test_a_frozen_robot_left_out_of_the_avoidance_keeps_no_avoidance_under_priority(frozen):
    """Prioritised, a robot keeps its robot avoidance on while a frozen robot it avoids is
    near the tool (that robot yields to nobody); a frozen robot left out of the avoidance
    pushes on nothing, so the priority drops the avoidance of the yielding robots as the
    paper has it, until this robot's body comes within the margin of the frozen one."""
    _, P = frozen
    lay = _layout_at([0.20])
    nbs, sel = _neighbours(lay)
    me = UR5Model((-0.5, 0.0, 0.0), 0.0)
    tool = lay.blocks[0] + [0.0, 0.0, 0.1]
    task = SimpleNamespace(sequence=None, finished=False, rest_position=tool,
                           leaving_block=lambda tool: False)
    ctrl = SimpleNamespace(target=lay.blocks[0])
    glue = Negotiation(nbs.config, _Prioritised(), SimpleNamespace(publish=lambda *a: None),
                       ctrl, nbs, task, _Log())
    assert glue.mode(0.0, tool, [], None) == (True, False)      # nobody frozen: as granted
    _freeze(nbs, P)
    assert nbs.frozen_near(0.0, tool, nbs.config.frozen_guard_m) == [2]
    assert glue.mode(0.01, tool, [], None) == (True, True)      # avoided, near: kept on
    sel.next_pair(nbs.book, 0.0)
    nbs.approach(0)                                             # the block clears robot 2
    nbs.update_feed(_points(me, _pose(me, tool)))
    assert nbs.reach.exempt == {2}
    assert glue.mode(0.02, tool, [], None) == (True, False)     # left out: as granted
    near = _points(me, _pose(me, TOOL + 0.13 * AWAY + [0.0, 0.0, 0.1]))
    nbs.update_feed(near)                                       # within the margin: avoided
    assert nbs.reach.exempt == frozenset()
    assert glue.mode(0.03, tool, [], None) == (True, True)


# ------------------------------------------------------------------ whole worlds


def _judge(res, frozen_robot: int):
    """The geometry's verdict on every block and cell, from the frozen robot's last recorded
    points, for each survivor (a fresh :class:`FrozenReach` with the survivor's model):
    ``(ruled out for every survivor, survivor id -> what it clears)``, sets of (kind, id)."""
    sc = res.scenario
    s = res.series
    k = list(s["robot_ids"]).index(frozen_robot)
    P = s["points"][-1, k]
    lay = sc.layout
    items = [("block", b, lay.blocks[b]) for b in sc.task_blocks]
    items += [("cell", c, x) for c, x in enumerate(lay.cell_centers())]
    out, clear = None, {}
    for spec in sc.robots:
        if spec.id == frozen_robot:
            continue
        m = UR5Model(spec.base, spec.yaw)
        ruled = set(FrozenReach(MARGIN_M, H, m).judge(frozen_robot, P, items))
        clear[spec.id] = {(kd, i) for kd, i, _ in items} - ruled
        out = ruled if out is None else out & ruled
    return out, clear


@pytest.mark.world
@pytest.mark.parametrize(("robots", "robot", "at_s", "seed"), [
    (3, 2, 12.0, 0),     # a prioritised survivor beside the frozen arm, a yielding one beside
    (3, 3, 20.0, 4),
    (4, 2, 18.0, 5),     # a survivor rising from the cell it just filled when robot 2 froze
    pytest.param(4, 1, 15.3, 375, marks=pytest.mark.xfail(strict=True, reason=(
        "robot 2, drawn 14 cm off the column of the cell it filled before the freeze, rises "
        "back toward it beside the frozen arm, whose springs the column's verdict keeps on: "
        "the 5 s frozen timer gives the rise up (docs/limitations.md, dead robots)"))),
])
def test_survivors_place_every_block_the_geometry_clears(robots, robot, at_s, seed):
    """Scenario A, one robot frozen mid-task: the run ends with no reachable work left
    (not deadlocked, no contact); every item left is stranded in the frozen gripper, ruled
    out by the geometry, or left for want of a partner the geometry clears; every item the
    geometry rules out for all survivors and that was not used before the freeze is listed
    with its gap; nothing is given up by a timer."""
    sc = scenario_from_dict({"robots": robots, "scenario": "A", "seed": seed,
                             "freeze": [{"robot": robot, "at_s": at_s}],
                             "run": {"max_time_s": 200.0}})
    res = World(sc).run()
    s = summary_dict(res)
    assert res.no_work_left and not s["deadlocked"], s["deadlock_reason"]
    timers = [(e.t, e.source, e.info["reason"]) for e in res.events
              if e.kind is EventKind.GAVE_UP and not e.info["reason"].startswith(UNDER)]
    assert timers == []
    assert s["contacts"]["robot_robot"] == 0 and s["collisions"] == 0
    ruled, clear = _judge(res, robot)
    un = s["unreachable"]
    left = {("block", int(b)): r for b, r in un.get("blocks", {}).items()}
    left |= {("cell", int(c)): r for c, r in un.get("cells", {}).items()}
    for (kind, item), r in left.items():
        assert "no progress" not in r and "blocked by" not in r, (kind, item, r)
    # no survivor is left with a block and a cell that the geometry clears for it
    for rid, mine in clear.items():
        blocks = {i for k, i in left if k == "block" and (k, i) in mine
                  and not left[(k, i)].startswith("stranded")}
        cells = {i for k, i in left if k == "cell" and (k, i) in mine}
        assert not (blocks and cells), (rid, blocks, cells, un)
    # the items left with a gap as their reason are exactly the ones left that the geometry
    # rules out for every survivor
    geo = {key for key, r in left.items() if f"under frozen robot/{robot}: gap" in r}
    assert geo == {key for key in left if key in ruled and not left[key].startswith("stranded")}
    assert geo, "the case rules nothing out"
