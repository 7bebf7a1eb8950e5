"""Teams of 1-4 robots and 0-4 humans: default places, refusals, participant
behaviour near arms, the generalised splits, and whole runs of bigger mixed teams."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from dvmc.errors import ConfigError
from dvmc.human import BRISK, SimulatedHuman
from dvmc.messages import RobotState, Status
from dvmc.sim import World, scenario_from_dict
from dvmc.sim.scenario import (
    HUMAN_REACH_M,
    HUMAN_ROBOT_CLEARANCE_M,
    HUMAN_SEPARATION_M,
    human_place_problem,
)
from dvmc.sim.world import build_assignment
from dvmc.task import Assignment, Layout, assign
from dvmc.transport import InProcessBus


def _xy_dist(a, b) -> float:
    return math.dist(a[:2], b[:2])


@pytest.mark.parametrize("robots", [1, 2, 3, 4])
def test_every_team_gets_room_by_default(robots: int) -> None:
    lay = Layout.paper_default()
    cells = lay.cell_centers()
    for humans, scen in itertools.product(range(5), ("A", "B", "checkerboard")):
        sc = scenario_from_dict({"robots": robots, "humans": humans, "scenario": scen})
        assert len(sc.humans) == humans
        anchors = [h.anchor for h in sc.humans]
        for k, a in enumerate(anchors):
            assert human_place_problem(a, sc.robots, sc.layout) is None
            for r in sc.robots:
                assert _xy_dist(a, r.base) >= HUMAN_ROBOT_CLEARANCE_M
            assert max(_xy_dist(a, c) for c in cells) <= HUMAN_REACH_M
            for b in anchors[:k]:
                assert _xy_dist(a, b) >= HUMAN_SEPARATION_M
        # free sides first: with two robots on the x axis, the paper's two places
        if robots <= 2 and humans:
            assert sc.humans[0].anchor[:2] == pytest.approx((0.0, -0.6))
        # every cell and every block has someone in every scenario
        a = build_assignment(sc)
        assert set().union(*(x.cells for x in a.values())) == set(range(16))
        assert set().union(*(x.blocks for x in a.values())) == set(range(16))


def test_four_robots_put_people_at_the_corners_and_refuse_a_fifth() -> None:
    sc = scenario_from_dict({"robots": 4, "humans": 4})
    for h in sc.humans:
        x, y, _ = h.anchor
        assert abs(abs(x) - abs(y)) < 1e-9 and math.hypot(x, y) == pytest.approx(0.6)
    with pytest.raises(ConfigError) as err:
        scenario_from_dict({"robots": 4, "humans": 5})
    assert err.value.field == "humans" and "no room" in str(err.value)
    with pytest.raises(ConfigError) as err:
        scenario_from_dict({"robots": 4, "human": [{"id": k} for k in range(1, 6)]})
    assert err.value.field == "humans"


@pytest.mark.parametrize(("anchor", "why"), [
    ((0.0, 0.6, 0.0), "base/shoulder"),       # robot 4's base is at (0, 0.5)
    ((0.0, 0.15, 0.0), "on the table"),
    ((0.0, 0.95, 0.0), "out of reach"),
    ((0.3, 0.55, 0.0), "base/shoulder"),      # its hand at rest is in robot 4's zone
])
def test_bad_anchor_is_refused_naming_it(anchor, why) -> None:
    with pytest.raises(ConfigError) as err:
        scenario_from_dict({"robots": 4, "human": [{"id": 1, "anchor": list(anchor)}]})
    assert err.value.field == "human[0].anchor" and why in str(err.value)


def test_people_do_not_stand_on_each_other() -> None:
    with pytest.raises(ConfigError) as err:
        scenario_from_dict({"robots": 2, "human": [{"id": 1, "anchor": [0.0, -0.6, 0.0]},
                                                   {"id": 2, "anchor": [0.2, -0.6, 0.0]}]})
    assert err.value.field == "human[1].anchor" and "human[0]" in str(err.value)
    # a given anchor takes its place first; a default person goes to the next free one
    sc = scenario_from_dict({"robots": 2, "human": [{"id": 1}, {"id": 2, "anchor": [0, -0.6, 0]}]})
    assert sc.humans[1].anchor == (0.0, -0.6, 0.0)
    assert sc.humans[0].anchor[:2] == pytest.approx((0.0, 0.6))


def test_checkerboard_and_b_split_any_team() -> None:
    lay = Layout.paper_default()
    robots_only = assign(lay, {"robot/1": (-0.5, 0, 0), "robot/2": (0.5, 0, 0)}, "checkerboard")
    assert all(x.cells == tuple(range(16)) for x in robots_only.values())
    sc = scenario_from_dict({"robots": 3, "humans": 3, "scenario": "checkerboard"})
    a = build_assignment(sc)
    for aid, x in a.items():
        want = 0 if aid.startswith("robot") else 1
        assert all(sum(lay.grid.row_col(c)) % 2 == want for c in x.cells) and len(x.cells) == 8
    sc = scenario_from_dict({"robots": 4, "humans": 3, "scenario": "B"})
    a = build_assignment(sc)
    sizes = sorted(len(x.cells) for x in a.values())
    assert sizes == [2, 2, 2, 2, 2, 3, 3] and sum(sizes) == 16   # balanced: ⌊16/7⌋ or +1
    cells = [c for x in a.values() for c in x.cells]
    assert sorted(cells) == list(range(16))                      # a partition


# ---------------------------------------------------------------------------------------------
# the participant keeps its hand off the arms


def _bar(y: float, z: float, x0: float = 0.0) -> np.ndarray:
    """Body points of a fake arm: a straight bar along x (from x0 - 0.3 to x0 + 0.3) at y, z."""
    pts = np.zeros((12, 3))
    pts[:, 0] = x0 + np.linspace(-0.3, 0.3, 12)
    pts[:, 1] = y
    pts[:, 2] = z
    return pts


@pytest.mark.world
def test_hand_waits_for_an_arm_in_its_way_and_goes_around() -> None:
    """An arm lies over the cell the person must fill: the hand never comes closer to it than
    the body margin while moving toward it, waits, backs off after its patience, and places
    the block once the arm has gone."""
    bus = InProcessBus(latency_s=0.0)
    lay = Layout.paper_default()
    a = Assignment("human/1", (12,), (8,))     # block 8 at (-0.105, 0.19), cell 12 (-0.09, 0.09)
    h = SimulatedHuman(1, (0.0, 0.6, 0.0), lay, a, [12], bus.endpoint("human/1"), BRISK,
                       np.random.default_rng(0))
    robot = bus.endpoint("robot/9")
    dt, t, seq = 0.002, 0.0, 0
    arm_gone_at = 12.0
    toward = []
    while t < 30.0 and not h.finished:
        pts = _bar(0.09, 0.095) if t < arm_gone_at else _bar(0.09, 0.095, x0=3.0)
        seq += 1
        robot.publish(RobotState.TOPIC, RobotState(9, t, seq, pts, pts[-1], Status.IDLE))
        bus.advance_to(t)
        before = h.body_gap()
        h.step(t, dt)
        t += dt
        after = h.body_gap()
        if t < arm_gone_at and after < before - 1e-12:   # the hand moved toward the arm
            toward.append(after)
    kinds = [e.kind for e in h.events]
    assert h.finished and h.placed == 1, kinds
    assert "blocked" in kinds and "back_off" in kinds
    # (to within what a straight 3 cm look-ahead can miss of a convex gap: a few mm)
    assert toward and min(toward) >= BRISK.body_margin_m - 0.005
    t_released = next(e.t for e in h.events if e.kind == "released")
    assert t_released > arm_gone_at


# ---------------------------------------------------------------------------------------------
# whole runs: bigger mixed teams complete without any contact


def _team_run(robots: int, humans: int, scen: str, seed: int):
    """The whole run of a mixed team, capped at 200 s of simulated time (the cap only bounds the
    number of cycles: a run that completes before it is the same run under any longer cap)."""
    sc = scenario_from_dict({"robots": robots, "humans": humans, "scenario": scen,
                             "seed": seed, "run": {"max_time_s": 200.0}})
    return World(sc).run()


#: 4 robots in B, people at the corners (seed 14): a case of the team sizes below and the case of
#: the person reaching between two bases, one run shared by both
B14 = (4, 2, "B", 14)


@pytest.fixture(scope="module")
def b14_run():
    return _team_run(*B14)


@pytest.mark.world
@pytest.mark.parametrize(("robots", "humans", "scen", "seed"), [
    (3, 1, "A", 11), (3, 1, "B", 12), (4, 2, "A", 13), B14, (3, 1, "A", 15),
    (4, 2, "B", 16),
    # crowded teams that deadlocked before the elbow-up range and hard stops of the virtual
    # robot (an arm pushed through the straight-arm singularity, trapped elbow-down)
    (3, 4, "A", 301), (4, 4, "A", 301),
])
def test_bigger_mixed_teams_complete_without_contact(robots, humans, scen, seed,
                                                     request) -> None:
    key = (robots, humans, scen, seed)
    res = request.getfixturevalue("b14_run") if key == B14 else _team_run(*key)
    assert res.blocks_placed == 16 and not res.deadlocked, res.deadlock_reason
    assert res.collisions == [], [vars(c) for c in res.collisions[:3]]
    assert res.double_takes == 0
    s = res.safety
    assert s is not None and s.d_min_rr_body_m > 0 and s.d_min_rh_body_m > 0
    by_human = sum(1 for e in res.events if e.label == "placed" and e.source.startswith("human/"))
    assert by_human >= 1            # the people really took part


@pytest.mark.world
def test_a_person_reaching_between_two_bases_is_not_stood_off(b14_run) -> None:
    """4 robots in B, people at the corners: the person at (-0.42, -0.42) reaches for blocks
    between robot 1's and robot 3's bases, within the body margin of robot 3's shoulder. It
    reaches past the shoulder keeping the base margin (instead of hovering beside it, held
    back for ever, while its hand's springs hold both arms folded), places its blocks within
    seconds, and the robots complete the task without contact, within 90 s."""
    res = b14_run
    assert res.blocks_placed == 16 and not res.deadlocked, res.deadlock_reason
    assert res.completion_time_s is not None and res.completion_time_s < 90.0
    assert res.collisions == [] and res.double_takes == 0
    s = res.safety
    assert s is not None and s.d_min_rh_body_m > 0 and s.d_min_rr_body_m > 0
    mine = [e for e in res.events if e.source == "human/1"]
    placed = [e.t for e in res.events if e.source == "human/1" and e.label == "placed"]
    assert len(placed) == 3 and max(placed) < 30.0
    assert sum(1 for e in mine if e.label == "human_back_off") <= 2
