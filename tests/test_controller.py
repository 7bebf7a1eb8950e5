"""Tests of dvmc.controller: one robot's virtual mechanism and its closed loop with a servo arm.

The mechanism's forces are compared with the components of dvmc.components applied pair by pair
(brute force, no vectorisation), the priority switches are checked by their effect on the forces,
and two short simulations check passivity and reaching. Simulated horizons are a few seconds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import assert_config_error, points_controller

from dvmc.components import (
    GaussianSpring,
    PlaneBarrier,
    TanhSpring,
    UnilateralSaturatingDamper,
    stall_metric,
)
from dvmc.controller import SELF_CLEARANCE_POINTS, ControllerParams, Observation, VMController
from dvmc.errors import ConfigError
from dvmc.robot import (
    N_POINTS,
    NQ,
    Q_HOME,
    TOOL_INDEX,
    PositionServoArm,
    UR5Model,
    VirtualRobotParams,
)

NAN = math.nan
DT = 0.002


def _obs(ctrl: VMController, **kw) -> Observation:
    return Observation(q_measured=ctrl.virtual.q.copy(), **kw)


def _hand_near(point: np.ndarray, rng: np.random.Generator, radius: float) -> np.ndarray:
    """21 keypoints scattered within ``radius`` of ``point`` (one MediaPipe hand)."""
    u = rng.normal(size=(21, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return point + u * rng.uniform(0.3, 1.0, size=(21, 1)) * radius


# --------------------------------------------------------------------------- parameters


def test_default_parameters_are_the_papers_medium_set() -> None:
    p = ControllerParams()
    assert (p.goal_spring.stiffness, p.goal_spring.f_max) == (2000.0, 20.0)  # Table II, Medium
    assert p.goal_speed == 0.4
    assert (p.robot_avoidance.stiffness, p.robot_avoidance.f_max) == (-900.0, -40.0)
    assert p.robot_avoidance.sigma == pytest.approx(40.0 * math.exp(0.5) / 900.0)
    assert (p.human_avoidance.sigma, p.human_avoidance.f_max) == (0.18, -60.0)  # Table III


@pytest.mark.parametrize(
    ("kwargs", "field", "value_text"),
    [
        ({"robot_avoidance": GaussianSpring(stiffness=900.0, f_max=40.0)},
         "robot_avoidance.stiffness", "900.0"),
        ({"human_avoidance": GaussianSpring(sigma=0.18, f_max=60.0)},
         "human_avoidance.stiffness", None),
        ({"human_avoidance": None}, "human_avoidance", "None"),
        ({"robot_avoidance": TanhSpring(900.0, 40.0)}, "robot_avoidance", "TanhSpring"),
        ({"goal_spring": GaussianSpring(stiffness=900.0, f_max=40.0)}, "goal_spring", None),
        ({"goal_damping": -1.0}, "goal_damping", "-1.0"),
        ({"brake_damping": NAN}, "brake_damping", "nan"),
        ({"goal_speed": 0.0}, "goal_speed", "0.0"),
        ({"goal_speed": NAN}, "goal_speed", "nan"),
        ({"time_law": "cubic"}, "time_law", "cubic"),
        ({"table_clearance": -0.05}, "table_clearance", "-0.05"),
        ({"table_z": math.inf}, "table_z", "inf"),
    ],
)
def test_controller_params_config_errors(kwargs: dict, field: str, value_text) -> None:
    with pytest.raises(ConfigError) as exc:
        ControllerParams(**kwargs)
    assert_config_error(exc, field, value_text)


def test_controller_input_validation(ur5: UR5Model) -> None:
    with pytest.raises(ConfigError) as exc:
        points_controller(ur5, np.zeros(5))
    assert_config_error(exc, "q0", None)
    ctrl = points_controller(ur5, Q_HOME)
    with pytest.raises(ConfigError) as exc:
        ctrl.set_target(np.array([0.4, NAN, 0.1]), 0.0)
    assert_config_error(exc, "target", "nan")
    with pytest.raises(ConfigError) as exc:
        ctrl.set_target(np.array([0.4, 0.1]), 0.0)
    assert_config_error(exc, "target", "(2,)")


# --------------------------------------------------------------------------- goal spring


def test_goal_force_is_the_filtered_spring_damper(ur5: UR5Model) -> None:
    ctrl = points_controller(ur5, Q_HOME)
    kin = ctrl.virtual.kinematics()
    target = kin.tool + np.array([0.2, -0.1, -0.15])
    ctrl.set_target(target, 1.0)
    mg = ctrl.moving_goal
    np.testing.assert_allclose(mg.start, kin.tool)
    np.testing.assert_array_equal(ctrl.target, target)
    p = ctrl.params
    assert mg.duration == pytest.approx(np.linalg.norm(target - kin.tool) / p.goal_speed)
    t = 1.0 + 0.4 * mg.duration  # goal moving; robot at rest, so ẋ_EE = 0
    x_g, v_g = mg.state(t)
    F, groups = ctrl.mechanism(kin, _obs(ctrl), t)
    f_damp = p.goal_damping * v_g
    f_damp *= min(1.0, p.goal_spring.f_max / np.linalg.norm(f_damp))  # damper saturates at f_max
    expected = p.goal_spring.force(x_g - kin.tool) + f_damp
    np.testing.assert_allclose(groups["goal"], expected, rtol=1e-12)
    # nothing else acts on the tool here but the table barrier, which only pushes up
    np.testing.assert_allclose(F[TOOL_INDEX, :2], expected[:2], rtol=1e-12)
    assert F[TOOL_INDEX, 2] >= expected[2]
    assert not ctrl.goal_settled(t) and ctrl.goal_settled(1.0 + mg.duration)
    # before the filter starts the goal sits on the tool: no spring force at all
    _, g0 = ctrl.mechanism(kin, _obs(ctrl), 0.5)
    np.testing.assert_allclose(g0["goal"], 0.0, atol=1e-12)


def test_goal_damping_opposes_tool_velocity(ur5: UR5Model) -> None:
    ctrl = points_controller(ur5, Q_HOME)  # goal = current tool, at rest
    ctrl.virtual.v = np.array([0.3, -0.2, 0.1, 0.4, -0.3, 0.2])
    kin = ctrl.virtual.kinematics()
    v_tool = ur5.tool_jacobian(kin) @ ctrl.virtual.v
    _, groups = ctrl.mechanism(kin, _obs(ctrl), 0.0)
    f = -ctrl.params.goal_damping * v_tool
    f_max = ctrl.params.goal_spring.f_max
    # the damper opposes the tool velocity and saturates at the goal spring's f_max
    np.testing.assert_allclose(groups["goal"], f * min(1.0, f_max / np.linalg.norm(f)),
                               rtol=1e-10)
    slow = points_controller(ur5, Q_HOME)
    slow.virtual.v = 1e-3 * ctrl.virtual.v
    kin_s = slow.virtual.kinematics()
    _, g_s = slow.mechanism(kin_s, _obs(slow), 0.0)
    np.testing.assert_allclose(g_s["goal"], -slow.params.goal_damping
                               * (ur5.tool_jacobian(kin_s) @ slow.virtual.v), rtol=1e-10)


# --------------------------------------------------------------------------- avoidance


def test_foreign_point_5cm_away_repels_that_point(ur5: UR5Model) -> None:
    ctrl = points_controller(ur5, Q_HOME)
    kin = ctrl.virtual.kinematics()
    P = kin.points
    j = 6  # middle of the forearm
    u = np.array([0.0, -1.0, 0.0])
    x_obj = P[j] + 0.05 * u
    F0, _ = ctrl.mechanism(kin, _obs(ctrl), 0.0)
    F1, groups = ctrl.mechanism(kin, _obs(ctrl, robot_points=x_obj[None, :]), 0.0)
    f_j = (F1 - F0)[j]
    s = ctrl.params.robot_avoidance
    # closed form of eq. 3: k (x_obj - x_j) exp(-‖·‖²/2σ²), |f| = 900·0.05·exp(-0.05²/2σ²)
    expected = s.stiffness * (x_obj - P[j]) * math.exp(-(0.05**2) / (2 * s.sigma**2))
    np.testing.assert_allclose(f_j, expected, rtol=1e-9)
    assert f_j @ (x_obj - P[j]) < 0  # pushed away from the foreign point
    assert np.linalg.norm(f_j) == pytest.approx(45.0 * math.exp(-0.00125 / s.sigma**2), rel=1e-9)
    assert "robot_avoidance" in groups


def test_robot_avoidance_is_the_sum_over_all_pairs(ur5: UR5Model) -> None:
    ctrl = points_controller(ur5, Q_HOME)
    kin = ctrl.virtual.kinematics()
    rng = np.random.default_rng(30)
    other = kin.points[rng.integers(0, N_POINTS, size=24)] + rng.normal(scale=0.08, size=(24, 3))
    F0, _ = ctrl.mechanism(kin, _obs(ctrl), 0.0)
    F1, groups = ctrl.mechanism(kin, _obs(ctrl, robot_points=other), 0.0)
    s = ctrl.params.robot_avoidance
    brute = np.array([sum(s.force(q - p) for q in other) for p in kin.points])
    np.testing.assert_allclose(F1 - F0, brute, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(groups["robot_avoidance"], brute.sum(axis=0), rtol=1e-9, atol=1e-9)


def test_human_avoidance_uses_the_nearest_keypoint_per_hand(ur5: UR5Model) -> None:
    ctrl = points_controller(ur5, Q_HOME)
    kin = ctrl.virtual.kinematics()
    rng = np.random.default_rng(31)
    hands = np.stack([_hand_near(kin.points[7], rng, 0.15), _hand_near(kin.tool, rng, 0.2)])
    F0, _ = ctrl.mechanism(kin, _obs(ctrl), 0.0)
    F1, groups = ctrl.mechanism(kin, _obs(ctrl, hands=hands), 0.0)
    s = ctrl.params.human_avoidance
    brute = np.zeros((N_POINTS, 3))
    for i, p in enumerate(kin.points):
        for hand in hands:
            nearest = hand[np.argmin(np.linalg.norm(hand - p, axis=1))]
            brute[i] += s.force(nearest - p)
    np.testing.assert_allclose(F1 - F0, brute, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(groups["human_avoidance"], brute.sum(axis=0), rtol=1e-9, atol=1e-9)


def test_human_avoidance_is_bounded_by_twelve_f_max(ur5: UR5Model) -> None:
    ctrl = points_controller(ur5, Q_HOME)
    kin = ctrl.virtual.kinematics()
    f_max = abs(ctrl.params.human_avoidance.f_max)
    sigma = ctrl.params.human_avoidance.sigma
    rng = np.random.default_rng(32)
    for trial in range(20):
        centre = kin.points[rng.integers(0, N_POINTS)]
        hand = _hand_near(centre, rng, 0.3)[None]
        F0, _ = ctrl.mechanism(kin, _obs(ctrl), 0.0)
        F1, groups = ctrl.mechanism(kin, _obs(ctrl, hands=hand), 0.0)
        per_point = np.linalg.norm(F1 - F0, axis=1)
        assert np.all(per_point <= f_max * (1 + 1e-12)), trial
        assert per_point.sum() <= N_POINTS * f_max
        assert np.linalg.norm(groups["human_avoidance"]) <= N_POINTS * f_max
    # the worst case for a sum over keypoints: all 21 at σ from the tool, nearly the same way.
    # Summing them would give ~21 |f_max| on the tool; the nearest keypoint gives |f_max|.
    u = np.array([0.0, 0.6, 0.8])
    jitter = rng.uniform(-2e-4, 2e-4, size=(21, 3))  # |jitter·u| < 3.5e-4 m
    hand = kin.tool + (sigma + 0.002) * u + jitter
    hand[0] = kin.tool + sigma * u  # the nearest: the others are ≥ 1.6 mm further
    F0, _ = ctrl.mechanism(kin, _obs(ctrl), 0.0)
    F1, groups = ctrl.mechanism(kin, _obs(ctrl, hands=hand[None]), 0.0)
    f_tool = (F1 - F0)[TOOL_INDEX]
    assert np.linalg.norm(f_tool) == pytest.approx(f_max, rel=1e-9)
    assert f_tool @ u < 0  # away from the hand
    assert np.linalg.norm(groups["human_avoidance"]) <= N_POINTS * f_max


def test_human_damper_brakes_an_approaching_hand_only(ur5: UR5Model) -> None:
    damper = UnilateralSaturatingDamper(c0=150.0, radius=0.5, f_max=50.0)
    ctrl = points_controller(ur5, Q_HOME, ControllerParams(human_damper=damper))
    kin = ctrl.virtual.kinematics()
    u = np.array([1.0, 0.0, 0.0])
    hand = np.broadcast_to(kin.tool + 0.3 * u, (21, 3)).copy()
    hand[1:] += 0.05 * u  # keypoint 0 is the nearest
    approaching = np.broadcast_to(-0.2 * u, (21, 3))
    _, g = ctrl.mechanism(kin, _obs(ctrl, hands=hand[None], hand_velocities=approaching[None]), 0.)
    # c(0.3) = 150 (1 - 0.3/0.5) = 60 N s/m; ṙ = -0.2 m/s → 12 N away from the hand
    np.testing.assert_allclose(g["human_damper"], -12.0 * u, rtol=1e-9)
    _, g = ctrl.mechanism(kin, _obs(ctrl, hands=hand[None], hand_velocities=-approaching[None]),
                          0.0)
    np.testing.assert_array_equal(g["human_damper"], 0.0)
    # no velocity estimate: no damper (the spring still acts)
    _, g = ctrl.mechanism(kin, _obs(ctrl, hands=hand[None]), 0.0)
    assert "human_damper" not in g and "human_avoidance" in g


# --------------------------------------------------------------------------- priority modes


def _scene(ctrl: VMController) -> dict:
    kin = ctrl.virtual.kinematics()
    rng = np.random.default_rng(33)
    return {
        "robot_points": kin.points + rng.normal(scale=0.05, size=(N_POINTS, 3)) + [0, -0.1, 0],
        "hands": _hand_near(kin.points[8], rng, 0.15)[None],
    }


@pytest.mark.parametrize(
    ("goal_active", "robot_avoidance_active"), [(True, True), (False, True), (True, False)]
)
def test_priority_modes_switch_components(ur5: UR5Model, goal_active: bool,
                                          robot_avoidance_active: bool) -> None:
    strict = ControllerParams(priority_safety=None)  # the paper's rule: no robot avoidance at all
    ctrl = points_controller(ur5, Q_HOME, strict)
    kin = ctrl.virtual.kinematics()
    ctrl.set_target(kin.tool + np.array([0.1, 0.1, -0.1]), 0.0)
    scene = _scene(ctrl)
    obs = _obs(ctrl, goal_active=goal_active, robot_avoidance_active=robot_avoidance_active,
               **scene)
    out = ctrl.step(obs, 0.1, DT)
    assert ("goal" in out.forces) == goal_active
    assert ("robot_avoidance" in out.forces) == robot_avoidance_active
    # human avoidance has no switch: present in every mode
    assert np.linalg.norm(out.forces["human_avoidance"]) > 1.0
    # the point forces are exactly the sum of the active groups' point forces
    ref = points_controller(ur5, Q_HOME, strict)
    ref.set_target(kin.tool + np.array([0.1, 0.1, -0.1]), 0.0)
    F_none, _ = ref.mechanism(kin, _obs(ref, goal_active=False, robot_avoidance_active=False,
                                        hands=scene["hands"]), 0.1)
    F_all, g_all = ref.mechanism(kin, _obs(ref, **scene), 0.1)
    F_goal = np.zeros((N_POINTS, 3))
    F_goal[TOOL_INDEX] = g_all["goal"]
    F_robots = F_all - F_none - F_goal
    expected = F_none + goal_active * F_goal + robot_avoidance_active * F_robots
    np.testing.assert_allclose(out.point_forces, expected, rtol=1e-12, atol=1e-12)
    # ρ is the stall metric (eq. 5) of the group forces
    assert out.rho == pytest.approx(float(stall_metric(np.array(list(out.forces.values())))))


def test_robot_avoidance_off_ignores_foreign_points(ur5: UR5Model) -> None:
    ctrl = points_controller(ur5, Q_HOME, ControllerParams(priority_safety=None))
    kin = ctrl.virtual.kinematics()
    near = kin.points + 0.03  # every body point has a foreign point 5 cm away
    F_off, g_off = ctrl.mechanism(kin, _obs(ctrl, robot_points=near,
                                            robot_avoidance_active=False), 0.0)
    F_none, _ = ctrl.mechanism(kin, _obs(ctrl), 0.0)
    np.testing.assert_array_equal(F_off, F_none)
    assert "robot_avoidance" not in g_off
    # an "aggressive" robot without robot avoidance spring behaves the same
    aggressive = points_controller(ur5, Q_HOME, ControllerParams(robot_avoidance=None))
    F_agg, g_agg = aggressive.mechanism(kin, _obs(aggressive, robot_points=near), 0.0)
    np.testing.assert_array_equal(F_agg, F_none)
    assert "robot_avoidance" not in g_agg


def test_priority_safety_spring_is_short_range(ur5: UR5Model) -> None:
    """By default a prioritised robot keeps a short-range safety spring instead of the full one."""
    ctrl = points_controller(ur5, Q_HOME)
    kin = ctrl.virtual.kinematics()
    full = ctrl.params.robot_avoidance
    safe = ctrl.params.priority_safety
    assert safe.sigma < full.sigma and abs(safe.f_max) <= abs(full.f_max)
    for offset, expect_force in ((0.03, True), (0.25, False)):
        foreign = kin.points[TOOL_INDEX][None, :] + np.array([[offset, 0.0, 0.0]])
        F, g = ctrl.mechanism(kin, _obs(ctrl, robot_points=foreign,
                                        robot_avoidance_active=False), 0.0)
        assert "robot_avoidance" not in g
        f_tool = g["priority_safety"]
        expected = safe.force(foreign[0] - kin.points)  # every body point vs the one foreign point
        np.testing.assert_allclose(f_tool, expected.sum(axis=0), rtol=1e-9, atol=1e-12)
        assert (np.linalg.norm(f_tool) > 1.0) == expect_force
        assert f_tool[0] <= 0.0  # pushes the robot away from the foreign point (at +x)


def test_yielding_robot_only_avoids(ur5: UR5Model) -> None:
    # goal suspended, nothing around: the virtual robot at rest stays at rest
    ctrl = points_controller(ur5, ur5.inverse_kinematics(np.array([0.45, 0.0, 0.2])))
    ctrl.set_target(np.array([0.3, 0.2, 0.1]), 0.0)
    q0 = ctrl.virtual.q.copy()
    for i in range(50):
        out = ctrl.step(_obs(ctrl, goal_active=False), i * DT, DT)
    np.testing.assert_allclose(out.q_d, q0, atol=1e-6)


def test_table_barrier_lifts_the_tool_under_a_held_block(ur5: UR5Model) -> None:
    ctrl = points_controller(ur5, ur5.inverse_kinematics(np.array([0.45, 0.0, 0.05])))
    kin = ctrl.virtual.kinematics()
    _, g_free = ctrl.mechanism(kin, _obs(ctrl), 0.0)
    z_eff = kin.tool[2] - 0.005  # a held block puts the effective surface 5 mm below the tool
    F, g = ctrl.mechanism(kin, _obs(ctrl, tool_table_z=z_eff), 0.0)
    table = ctrl.params.table
    assert F[TOOL_INDEX, 2] == pytest.approx(float(table.force_z(0.005)))
    assert g["table"][2] > g_free.get("table", np.zeros(3))[2] + 1.0
    np.testing.assert_array_equal(g["table"][:2], 0.0)


# --------------------------------------------------------------------------- passivity


def _table_energy(barrier: PlaneBarrier, h: np.ndarray) -> float:
    """Potential of the barrier: its energy above the surface, linear (F = |f_max|) below."""
    above = barrier.energy(np.maximum(h, 0.0))
    return float(np.sum(np.where(h > 0, above, barrier.energy(0.0) - barrier.f_max * h)))


def _mechanism_energy(ctrl: VMController, target: np.ndarray) -> float:
    vr = ctrl.virtual
    p = ctrl.params
    kin = vr.kinematics()
    q_min, q_max = p.virtual.joint_range(vr.model)
    lo = q_min + p.virtual.limit_margin
    hi = q_max - p.virtual.limit_margin
    over = np.maximum(vr.q - hi, 0.0) + np.minimum(vr.q - lo, 0.0)
    z_eff = p.table_z + ctrl.table_lift
    ia, ib = SELF_CLEARANCE_POINTS
    keep = (0.0 if p.self_clearance is None else
            float(p.self_clearance.energy(kin.points[TOOL_INDEX], kin.points[ia], kin.points[ib])))
    return (
        vr.kinetic_energy()
        + float(p.goal_spring.energy(target - kin.tool))
        # attitude spring m = k_att a × (-ẑ): potential k_att (1 - cos θ) = k_att (1 + a_z)
        + p.virtual.attitude_stiffness * (1.0 + float(kin.tool_axis[2]))
        + 0.5 * p.virtual.limit_stiffness * float(over @ over)
        + _table_energy(p.table, kin.points[:, 2] - z_eff)
        + keep
    )


@pytest.mark.world
@pytest.mark.parametrize(("spring", "seed"), [(TanhSpring(2000.0, 20.0), 0),
                                              (TanhSpring(3000.0, 30.0), 1)])
def test_passive_controller_never_gains_energy(ur5: UR5Model, spring: TanhSpring,
                                               seed: int) -> None:
    """A fixed goal (the filter long settled) leaves only springs and dampers: E(t) non-increasing.

    Tolerance (derivation in tests/test_robot.py): one semi-implicit Euler step changes E by at
    most -h v'ᵀ[D - ½h(∇²V + D M⁻¹ D)]v' up to O(h²‖v‖³) and round-off, D collecting the joint,
    attitude and goal dampers. At the tool h·k/(2c) = 0.002·3000/300 = 0.02 ≪ 1, so no step may
    gain energy beyond round-off (~1e-15 E(0)): we allow 1e-9 E(0) per step.
    """
    rng = np.random.default_rng(seed)
    # the URDF's elbow range: a random target 0.2 m away may need a straighter elbow than the
    # workcell's elbow-up range allows (the goal is then not reached and E stays up)
    ctrl = points_controller(ur5, Q_HOME + rng.uniform(-0.4, 0.4, size=NQ),
                        ControllerParams(goal_spring=spring,
                                         virtual=VirtualRobotParams(elbow_range=None)))
    ctrl.virtual.v = rng.normal(scale=0.5, size=NQ)
    target = ctrl.virtual.kinematics().tool + rng.uniform(-0.2, 0.2, size=3)
    ctrl.set_target(target, 0.0)
    t0 = 10.0 + ctrl.moving_goal.duration  # long after the filter settled
    # 5 s: far from the settled goal the saturated spring (f_max) against the goal damper
    # moves the tool at about f_max / c = 20 N / 177 N s/m = 0.11 m/s
    E = np.empty(2500)
    for i in range(E.size):
        E[i] = _mechanism_energy(ctrl, target)
        out = ctrl.step(_obs(ctrl), t0 + i * DT, DT)
        np.testing.assert_allclose(out.goal, target)
    assert E[0] > 1.0
    assert np.all(np.diff(E) <= 1e-9 * E[0])
    assert E[-1] < 0.1 * E[0]


# --------------------------------------------------------------------------- reaching

GOALS = [(0.25, -0.3, 0.015), (0.25, 0.3, 0.015), (0.65, -0.3, 0.015), (0.65, 0.3, 0.015),
         (0.45, 0.0, 0.015), (0.45, 0.0, 0.3), (0.25, 0.0, 0.3), (0.65, 0.3, 0.3),
         (0.35, -0.15, 0.15)]


@pytest.mark.parametrize("goal", GOALS)
def test_ur5_reaches_goals_over_the_table(ur5: UR5Model, goal) -> None:
    goal = np.array(goal)
    ctrl = points_controller(ur5, Q_HOME)  # default = the paper's Medium set
    arm = PositionServoArm(ur5, Q_HOME)
    data = ur5.create_data()
    ctrl.set_target(goal, 0.0)
    t = 0.0
    lowest_tool = math.inf
    for _ in range(1500):  # 3 s
        out = ctrl.step(Observation(q_measured=arm.q.copy()), t, DT)
        arm.step(out.q_d, DT)
        t += DT
        lowest_tool = min(lowest_tool, float(ur5.kinematics(data, arm.q).tool[2]))
    kin = ur5.kinematics(data, arm.q)
    assert np.linalg.norm(kin.tool - goal) < 0.005
    tilt = math.degrees(math.acos(min(1.0, -float(kin.tool_axis[2]))))
    assert tilt < 5.0
    assert lowest_tool > 0.0  # never into the table top (z = 0)
    assert ctrl.goal_settled(t)


# --------------------------------------------------------------------------- table stop


def _z_gradient(ur5: UR5Model, q: np.ndarray, i: int, eps: float = 1e-6) -> np.ndarray:
    """∂z_i/∂q of body point ``i`` by central differences."""
    data = ur5.create_data()
    g = np.empty(NQ)
    for k in range(NQ):
        dq = np.zeros(NQ)
        dq[k] = eps
        up, down = ur5.body_points(data, q + dq), ur5.body_points(data, q - dq)
        g[k] = (up[i, 2] - down[i, 2]) / (2 * eps)
    return g


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_table_stop_removes_exactly_the_crossing_speed_along_the_finite_difference_row(
        ur5: UR5Model, seed: int) -> None:
    """One point watched by the stop (its stop set just below it): after
    :func:`~dvmc.kernels.table_stop_kernel` its vertical speed (the finite-difference gradient
    of its height times q̇') is exactly the bound ``min((s - z)/h, 0)`` if it was below it, the
    change of q̇' is parallel to that gradient (least norm), and nothing changes otherwise."""
    import pinocchio as pin

    from dvmc.kernels import table_stop_kernel

    rng = np.random.default_rng(seed)
    ctrl = points_controller(ur5, Q_HOME + rng.uniform(-0.5, 0.5, size=NQ))
    q = ctrl.virtual.q
    data = ur5.create_data()
    pin.computeJointJacobians(ur5.model, data, q)
    poses = tuple(data.oMi[k].homogeneous for k in range(1, 7))
    P = ur5.body_points(data, q)
    h = 0.002
    for i in (3, 4, 7, 9):
        geo = ctrl._geo.copy()
        geo[:, 5] = -np.inf
        geo[i, 5] = P[i, 2] - 0.004      # 4 mm above its stop: it may descend 2 m/s this step
        grad = _z_gradient(ur5, q, i)
        bound = -0.004 / h
        for sign in (-1.0, 1.0):
            v = rng.normal(size=NQ)
            a = sign * 4000.0 * grad / (grad @ grad) + rng.normal(size=NQ)  # ± ~8 m/s at the point
            before = v + h * a
            a_out = a.copy()
            changed = table_stop_kernel(*poses, P, geo, 0.0, ur5.joint_axes, v, h, a_out)
            after = v + h * a_out
            if grad @ before < bound:
                assert changed
                assert grad @ after == pytest.approx(bound, abs=1e-5)
                d = after - before
                assert abs(d @ grad) == pytest.approx(np.linalg.norm(d) * np.linalg.norm(grad),
                                                      rel=1e-6)
            else:
                assert not changed and np.array_equal(a_out, a)


def test_table_stop_keeps_an_arm_shoved_at_the_table_off_it(ur5: UR5Model) -> None:
    """Three hands 12 cm above the upper arm, elbow and forearm with springs of 250 N each shove
    the arm down at speeds the barrier (150 N, σ 5 mm) cannot stop: without the stop (and
    without the virtual joints' speed bound) its links go deep into the table; with it every
    link capsule (but the tool's) stays above it. The speed bound alone (the default) slows the
    shove enough for the barrier to hold it."""
    from dvmc.capsules import CAPSULE_RADII, CAPSULES, TABLE_TOLERANCE_M, TOOL_POINT

    lowest = {}
    for margin, bound in ((None, None), (0.005, None), ("bound", 1.0)):
        p = ControllerParams(human_avoidance=GaussianSpring(sigma=0.18, f_max=-250.0),
                             table_stop_margin=margin if margin != "bound" else None,
                             virtual=VirtualRobotParams(speed_bound=bound))
        ctrl = points_controller(ur5, Q_HOME, p)
        kin = ctrl.virtual.kinematics()
        hands = np.stack([np.repeat(kin.points[i][None] + [0, 0, 0.12], 21, 0) for i in (3, 4, 6)])
        low = np.inf
        for k in range(750):
            out = ctrl.step(_obs(ctrl, hands=hands), k * DT, DT)
            P = out.points
            low = min(low, min(min(P[a, 2], P[b, 2]) - r for (a, b), r in
                               zip(CAPSULES, CAPSULE_RADII, strict=True) if b != TOOL_POINT))
        lowest[margin] = low
    assert lowest[None] < -0.05, lowest          # the shove is real: through the table
    assert lowest[0.005] > -TABLE_TOLERANCE_M, lowest
    assert lowest["bound"] > -TABLE_TOLERANCE_M, lowest


def test_table_stop_margin_is_checked() -> None:
    with pytest.raises(ConfigError) as exc:
        ControllerParams(table_stop_margin=-0.01)
    assert_config_error(exc, "table_stop_margin", "-0.01")


def _rest_offset(ur5: UR5Model, q0: np.ndarray, params: ControllerParams) -> float:
    """A 10 cm descent of the virtual UR5 (arm = ideal servo): the tool's distance to the target
    when it first meets the pick sequence's rest criterion (within the 1 cm reach tolerance,
    slower than 0.02 m/s for 0.05 s: ``TaskParams.settle_*``), where the gripper is commanded."""
    ctrl = points_controller(ur5, q0, params)
    target = ctrl.virtual.kinematics().tool - np.array([0.0, 0.0, 0.10])
    ctrl.set_target(target, 0.0)
    prev, slow_since = ctrl.virtual.kinematics().tool, None
    for i in range(1, 1500):
        t = i * DT
        ctrl.step(_obs(ctrl), t, DT)
        tool = ctrl.virtual.kinematics().tool
        err = float(np.linalg.norm(tool - target))
        if err <= 0.01 and np.linalg.norm(tool - prev) <= 0.02 * DT:
            slow_since = t if slow_since is None else slow_since
            if t - slow_since >= 0.05 - 1e-9:
                return err
        else:
            slow_since = None
        prev = tool
    raise AssertionError("the tool never came to rest")


#: joint offsets from Q_HOME: poses over the workspace where a descent ends
REST_POSES = ([0, 0, 0, 0, 0, 0], [0, -0.25, 0, 0, 0, 0], [0, 0.2, 0, 0, 0, 0],
              [0, 0, 0.3, 0, 0, 0], [0, 0.15, -0.3, 0, 0, 0], [0, -0.1, 0.2, 0.2, 0, 0])


def test_the_default_goal_damper_lets_the_tool_rest_nearer_its_target(ur5: UR5Model) -> None:
    """With the goal damper tuned for the virtual UR5's tool mass (ζ 0.7 for 8 kg) the tool
    meets the rest criterion nearer the target than with the old 2 kg reference (ζ ≈ 0.4 on
    the real mass), which meets it at a turning point of its ringing: in every pose, and by half
    in the median (README, "The MuJoCo world": where a gripper closes; measured 0.6-5.1 mm
    against 1.6-6.4 mm)."""
    old = ControllerParams(goal_damping=2 * 0.7 * math.sqrt(2000.0 * 2.0))
    got = np.array([[_rest_offset(ur5, Q_HOME + np.array(dq, float), p)
                     for p in (ControllerParams(), old)] for dq in REST_POSES])
    assert (got[:, 0] < got[:, 1]).all(), got
    assert np.median(got[:, 0]) < 0.5 * np.median(got[:, 1]), got
