"""The per-cycle fast paths give the floats of the general ones: the moving goal built from
float64 arrays, the goal that leads, the stale hands' compiled shift, a hand's pinned
keypoints and the camera's capture schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dvmc.agent.hands import MAX_STALE_SHIFT_M, STALE_TOOL_GAP_M
from dvmc.components import MovingGoal
from dvmc.controller import VMController
from dvmc.errors import ConfigError
from dvmc.human.hand import hand_keypoints
from dvmc.human.perception import HandPerception
from dvmc.human.source import HandState
from dvmc.kernels import stale_shift_kernel
from dvmc.robot import Q_HOME, UR5Model


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def test_moving_goal_from_arrays_equals_the_goal_from_lists() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        start, goal = rng.normal(size=3), rng.normal(size=3)
        speed, t0 = float(rng.uniform(0.05, 1.0)), float(rng.uniform(0.0, 5.0))
        fast = MovingGoal(start, goal, speed, t0, "minimum_jerk")
        slow = MovingGoal(start.tolist(), goal.tolist(), speed, t0, "minimum_jerk")
        assert _same(fast.start, slow.start) and _same(fast.goal, slow.goal)
        assert fast.duration == slow.duration
        assert not fast.start.flags.writeable and fast.start is not start
        t = t0 + 0.3 * fast.duration
        assert _same(fast.position(t), slow.position(t))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_moving_goal_refuses_a_non_finite_array(bad: float) -> None:
    for field in ("start", "goal"):
        ends = {"start": np.zeros(3), "goal": np.ones(3)}
        ends[field][1] = bad
        with pytest.raises(ConfigError, match=field):
            MovingGoal(ends["start"], ends["goal"], 0.5)


def test_moving_goal_refuses_ends_whose_sum_cancels() -> None:
    # +inf in one end and -inf in the other sum to NaN: refused all the same
    with pytest.raises(ConfigError, match="start"):
        MovingGoal(np.array([math.inf, 0.0, 0.0]), np.array([-math.inf, 0.0, 0.0]), 0.5)


def _controller() -> VMController:
    c = VMController(UR5Model(), Q_HOME)
    c.set_target(np.array([0.45, 0.1, 0.1]), 0.0)
    return c


def test_lead_goal_from_an_array_equals_the_lead_from_a_list() -> None:
    a, b = _controller(), _controller()
    for off in ([0.01, -0.02, 0.0], [0.0, 0.0, 0.0], [0.3, 0.2, 0.0]):
        a.lead_goal(np.array(off))
        b.lead_goal(off)
        ga, gb = a.moving_goal, b.moving_goal
        assert _same(ga.goal, gb.goal) and _same(ga.start, gb.start)
        assert ga.speed == gb.speed and ga.duration == gb.duration
        assert _same(a._goal_vec, b._goal_vec)
        # the closed form: the goal heads for target + offset, from the same start
        assert np.allclose(ga.goal, a.target + np.array(off), rtol=0.0, atol=1e-15)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_lead_goal_refuses_a_non_finite_offset(bad: float) -> None:
    c = _controller()
    before = c.moving_goal
    with pytest.raises(ConfigError, match="offset"):
        c.lead_goal(np.array([0.0, bad, 0.0]))
    assert c.moving_goal is before


def _numpy_stale_shift(kps, tool, shift, stale, floor_m):
    d = tool - kps
    dist = np.sqrt(np.add.reduce(d * d, axis=2, keepdims=True))
    step = np.minimum(shift[:, None, None], np.maximum(dist - floor_m, 0.0))
    moved = kps + step * d / np.maximum(dist, 1e-9)
    return np.where(stale[:, None, None], moved, kps)


def test_stale_shift_kernel_gives_the_floats_of_the_numpy_expression() -> None:
    rng = np.random.default_rng(11)
    for trial in range(300):
        h = int(rng.integers(1, 4))
        kps = rng.normal(size=(h, 21, 3)) * rng.choice([0.01, 0.1, 1.0])
        tool = rng.normal(size=3) * 0.3
        if trial % 5 == 0:
            kps[0, :2] = tool              # keypoints on the tool: ‖d‖ = 0
        ages = rng.uniform(0.0, 2.0, size=h)
        shift = np.array([min(0.8 * (a - 0.5), MAX_STALE_SHIFT_M) if a > 0.5 else 0.0
                          for a in ages])
        stale = ages > 0.5
        kps.setflags(write=False)
        out = np.empty(kps.shape)
        stale_shift_kernel(kps, tool, shift, stale, STALE_TOOL_GAP_M, out)
        assert _same(out, _numpy_stale_shift(kps, tool, shift, stale, STALE_TOOL_GAP_M))
        # the closed form: a stale keypoint farther than the floor comes closer by its shift
        d0 = np.linalg.norm(tool - kps, axis=2)
        d1 = np.linalg.norm(tool - out, axis=2)
        far = stale[:, None] & (d0 > STALE_TOOL_GAP_M + shift[:, None])
        assert np.allclose((d0 - d1)[far], np.broadcast_to(shift[:, None], d0.shape)[far])


def test_stale_shift_kernel_keeps_nan_as_numpy_does() -> None:
    kps = np.zeros((1, 21, 3))
    kps[0, 4, 1] = math.nan
    out = np.empty(kps.shape)
    stale_shift_kernel(kps, np.array([0.3, 0.0, 0.0]), np.array([0.1]), np.array([True]),
                       STALE_TOOL_GAP_M, out)
    ref = _numpy_stale_shift(kps, np.array([0.3, 0.0, 0.0]), np.array([0.1]),
                             np.array([True]), STALE_TOOL_GAP_M)
    assert np.array_equal(np.isnan(out), np.isnan(ref)) and np.isnan(out[0, 4]).all()
    assert _same(out[0, :4], ref[0, :4])


def _hand(pos) -> HandState:
    return HandState(np.asarray(pos, dtype=float), np.array([0.0, -0.6, 0.0]), 0.07, True)


def test_pinned_keypoints_are_those_a_read_at_the_pin_would_place() -> None:
    read, pinned = _hand([0.1, 0.2, 0.1]), _hand([0.1, 0.2, 0.1])
    now = read.keypoints_view()
    pinned.pin()
    for h in (read, pinned):
        h.pos = np.array([0.3, 0.0, 0.2])  # moved within the step: the cache stays
    assert _same(pinned.keypoints_view(), now)
    assert _same(read.keypoints_view(), now)
    yaw = math.atan2(0.2 + 0.6, 0.1)
    assert np.allclose(now, hand_keypoints(np.array([0.1, 0.2, 0.1]), yaw, 0.07), atol=1e-12)


def test_touch_drops_a_pin_as_it_drops_placed_keypoints() -> None:
    read, pinned = _hand([0.1, 0.2, 0.1]), _hand([0.1, 0.2, 0.1])
    read.keypoints_view()
    pinned.pin()
    for h in (read, pinned):
        h.pos = np.array([0.3, 0.0, 0.2])
        h.touch()                           # the end of a step: placed anew where it is
    assert _same(pinned.keypoints_view(), read.keypoints_view())
    assert np.allclose(read.keypoints_view(),
                       _hand([0.3, 0.0, 0.2]).keypoints_view(), rtol=0.0, atol=0.0)
    # a pin at an unchanged pose survives touch, and so do keypoints placed there
    same = _hand([0.1, 0.2, 0.1])
    same.pin()
    same.touch()
    assert _same(same.keypoints_view(), _hand([0.1, 0.2, 0.1]).keypoints_view())


def test_capture_due_says_when_update_reads_the_keypoints() -> None:
    cam = HandPerception(10.0, 0.05, 0.0, np.random.default_rng(0))
    kp = hand_keypoints(np.array([0.1, 0.2, 0.1]), 0.3, 0.07)
    due_at = []
    for k in range(200):
        t = k * 0.002 + 0.002
        due = cam.capture_due(t, 3)
        before = cam.captures
        cam.update_unchecked(t, 3, kp, True)
        assert (cam.captures > before) == due
        if due:
            due_at.append(round(t, 9))
    assert due_at == [0.002, 0.1, 0.2, 0.3, 0.4]   # t_k = k / rate_hz, the first at the first call


def test_near_sets_kernel_decides_as_neighbours_of_the_point_set_gaps() -> None:
    from dvmc import neighbourhood as nbh
    from dvmc.kernels import near_sets_kernel

    rng = np.random.default_rng(5)
    near = far = 0
    for trial in range(300):
        n = int(rng.integers(1, 4))
        sets = rng.normal(size=(n, 21, 3)) * rng.choice([0.1, 0.5, 1.0])
        own = rng.normal(size=(12, 3)) * 0.5
        if trial % 7 == 0:
            sets[0, 3, 1] = math.nan       # a NaN keypoint: that hand is not near
        layout = nbh.by_axis(sets)
        gaps = nbh.point_set_gaps_by_axis(own, layout)
        finite = gaps[np.isfinite(gaps)]
        # the radius on a gap itself: the boundary (<=) decides the same way
        r = float(finite[0]) if len(finite) and trial % 2 else float(rng.uniform(0.1, 1.0))
        ref = nbh.neighbours_by_axis(own, layout, r)
        out = np.empty(n, dtype=bool)
        near_sets_kernel(own, sets, r, out)
        assert np.array_equal(out, ref)
        near += int(out.sum())
        far += int((~out).sum())
    assert near > 50 and far > 50


def test_moving_goal_of_checked_fields_equals_the_constructed_goal() -> None:
    rng = np.random.default_rng(8)
    for law in ("linear", "minimum_jerk"):
        start, goal = rng.normal(size=3), rng.normal(size=3)
        start.setflags(write=False)
        goal.setflags(write=False)
        made = MovingGoal(start, goal, 0.4, 1.5, law)
        kept = MovingGoal.of_checked(start, goal, 0.4, 1.5, law)
        assert kept.start is start and kept.goal is goal     # kept, not copied
        assert kept.duration == made.duration
        for t in (1.0, 1.5 + 0.3 * made.duration, 1.5 + 2.0 * made.duration):
            assert _same(kept.position(t), made.position(t))
            assert _same(kept.velocity(t), made.velocity(t))
            assert kept.settled(t) == made.settled(t)


def test_moved_group_min_gaps_equals_the_gaps_of_the_moved_keypoints() -> None:
    from dvmc.human.gaps import group_min_gaps, moved_group_min_gaps

    rng = np.random.default_rng(13)
    for trial in range(200):
        a0 = rng.normal(size=(18, 3)) * 0.3
        a1 = a0 + rng.normal(size=(18, 3)) * 0.1
        ra = rng.uniform(0.03, 0.08, 18)
        at_base = rng.random(18) < 0.3
        kp = rng.normal(size=(21, 3)) * 0.05 + rng.normal(size=3) * 0.3
        rk = np.full(21, 0.01)
        d = rng.normal(size=3)
        n = math.sqrt(d.dot(d))
        s = min(0.02, n)
        off = d / n * s                       # the body rule's offset, in numpy
        floats = tuple(x / n * s for x in d.tolist())
        assert np.array(floats).tobytes() == off.tobytes()
        cuts = (0.05, 0.02) if trial % 2 else (math.inf, math.inf)
        ref, got = np.empty(2), np.empty(2)
        group_min_gaps(a0, a1, ra, at_base, kp + off, rk, *cuts, ref)
        moved_group_min_gaps(a0, a1, ra, at_base, kp, *floats, rk, *cuts, got)
        assert _same(got, ref)


def test_set_target_starts_at_the_tool_of_the_virtual_kinematics() -> None:
    rng = np.random.default_rng(21)
    for base, yaw in (((0.0, 0.0, 0.0), 0.0), ((0.3, 0.8, 0.0), np.pi)):
        c = VMController(UR5Model(base, yaw), Q_HOME)
        for _ in range(50):
            c.virtual.q = rng.uniform(-np.pi, np.pi, 6)
            tool = c.virtual.kinematics().tool.copy()
            c.set_target(tool + np.array([0.1, 0.0, -0.05]), 1.0)
            assert _same(c.moving_goal.start, tool)


def test_chains_points_kernel_gives_each_arms_points_of_its_own_call() -> None:
    from dvmc.body.points import fitted_tables
    from dvmc.kernels import chain_points_kernel, chains_points_kernel

    models = [UR5Model((0.0, 0.0, 0.0), 0.0), UR5Model((0.4, 0.9, 0.0), np.pi),
              UR5Model((-0.7, 0.2, 0.05), 0.5)]
    geo = np.ascontiguousarray(np.vstack([models[0].point_geometry, fitted_tables()[0]]))
    chains = np.stack([m.chain for m in models])
    bases = np.stack([m.base_placement for m in models])
    geos = np.stack([geo] * len(models))
    rng = np.random.default_rng(4)
    for _ in range(50):
        qs = rng.uniform(-np.pi, np.pi, (len(models), 6))
        block = np.empty((len(models), len(geo), 3))
        chains_points_kernel(chains, bases, qs, geos, block)
        for k, m in enumerate(models):
            one = np.empty((len(geo), 3))
            chain_points_kernel(m.chain, m.base_placement, qs[k], geo, one)
            assert _same(block[k], one)
        # and the body points are the model's (Pinocchio's frames, to rounding)
        pts = models[1].kinematics(models[1].create_data(), qs[1]).points
        assert np.allclose(block[1, :12], pts, rtol=0.0, atol=1e-12)
