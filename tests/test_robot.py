"""Tests of dvmc.robot: the UR5 model, its body points and Jacobians, the virtual robot, the servo.

Kinematics are checked against finite differences and against Pinocchio's own frame placements
(the URDF's ``tool0`` frame), never against numbers printed by the code under test.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from helpers import assert_config_error

from dvmc.components import TanhSpring
from dvmc.errors import ConfigError
from dvmc.robot import (
    DEFAULT_BODY_POINTS,
    N_POINTS,
    NQ,
    Q_HOME,
    TOOL_INDEX,
    PositionServoArm,
    UR5Model,
    VirtualRobotParams,
    VirtualUR5,
)

NAN = math.nan
DOWN = np.array([0.0, 0.0, -1.0])


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return Q_HOME + rng.uniform(-1.2, 1.2, size=NQ)


def _fd_point_jacobians(model: UR5Model, data, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    J = np.zeros((N_POINTS, 3, NQ))
    for k in range(NQ):
        e = np.zeros(NQ)
        e[k] = h
        pp = model.kinematics(data, q + e).points
        pm = model.kinematics(data, q - e).points
        J[:, :, k] = (pp - pm) / (2 * h)
    return J


# --------------------------------------------------------------------------- kinematics


@pytest.mark.parametrize(("base", "yaw"), [((0.0, 0.0, 0.0), 0.0), ((0.5, -0.2, 0.1), 2.0)])
def test_point_jacobians_match_finite_differences(base, yaw) -> None:
    model = UR5Model(base, yaw)
    data = model.create_data()
    rng = np.random.default_rng(20)
    for _ in range(6):
        q = _random_q(rng)
        kin = model.kinematics(data, q)
        J = model.point_jacobians(kin)
        assert J.shape == (N_POINTS, 3, NQ)
        np.testing.assert_allclose(J, _fd_point_jacobians(model, data, q), atol=1e-8)
        np.testing.assert_allclose(model.tool_jacobian(kin), J[TOOL_INDEX], atol=1e-13)


def test_point_jacobians_respect_the_serial_chain(ur5: UR5Model) -> None:
    # a point on link j does not move with joints after j
    kin = ur5.kinematics(ur5.create_data(), _random_q(np.random.default_rng(21)))
    J = ur5.point_jacobians(kin)
    for i, (joint, _) in enumerate(DEFAULT_BODY_POINTS):
        np.testing.assert_array_equal(J[i, :, joint:], 0.0)
    # the base joint turns every point about the vertical base axis: J_i[:, 0] = ẑ × p_i
    P = kin.points
    np.testing.assert_allclose(J[:, :, 0], np.cross([0.0, 0.0, 1.0], P), atol=1e-12)


def test_tool_point_and_axis_match_the_urdf_tool0_frame() -> None:
    rng = np.random.default_rng(22)
    for tool_length in (0.0, 0.10, 0.15):
        model = UR5Model((0.3, 0.1, 0.0), 0.5, tool_length=tool_length)
        data = model.create_data()
        fid = model.model.getFrameId("tool0")
        for _ in range(4):
            q = _random_q(rng)
            kin = model.kinematics(data, q)
            pin.framesForwardKinematics(model.model, data, q)
            tool0 = data.oMf[fid]
            np.testing.assert_allclose(kin.tool_axis, tool0.rotation[:, 2], atol=1e-12)
            np.testing.assert_allclose(
                kin.tool, tool0.translation + tool_length * tool0.rotation[:, 2], atol=1e-12
            )
            assert np.linalg.norm(kin.tool_axis) == pytest.approx(1.0)


def test_shoulder_point_is_fixed_above_the_base(ur5: UR5Model) -> None:
    # UR5 DH d1 = 0.089159 m: the shoulder point does not move with any joint
    data = ur5.create_data()
    rng = np.random.default_rng(23)
    for _ in range(5):
        p = ur5.kinematics(data, _random_q(rng)).points
        np.testing.assert_allclose(p[0], [0.0, 0.0, 0.089159], atol=1e-9)


def test_base_pose_rotates_and_translates_the_points(ur5: UR5Model) -> None:
    moved = UR5Model((0.5, 0.0, 0.0), math.pi)
    R = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])  # yaw π
    t = np.array([0.5, 0.0, 0.0])
    d0, d1 = ur5.create_data(), moved.create_data()
    rng = np.random.default_rng(24)
    for q in [Q_HOME, *(_random_q(rng) for _ in range(4))]:
        k0, k1 = ur5.kinematics(d0, q), moved.kinematics(d1, q)
        np.testing.assert_allclose(k1.points, k0.points @ R.T + t, atol=1e-12)
        np.testing.assert_allclose(k1.tool_axis, R @ k0.tool_axis, atol=1e-12)
        np.testing.assert_allclose(moved.point_jacobians(k1),
                                   np.einsum("ab,nbk->nak", R, ur5.point_jacobians(k0)),
                                   atol=1e-12)
    np.testing.assert_array_equal(moved.base_position, t)
    np.testing.assert_allclose(moved.base_rotation, R, atol=1e-15)


def test_generalized_force_equals_sum_of_jacobian_transposes() -> None:
    model = UR5Model((0.2, -0.1, 0.05), -0.7)
    data = model.create_data()
    rng = np.random.default_rng(25)
    for _ in range(6):
        q = _random_q(rng)
        kin = model.kinematics(data, q)
        J = model.point_jacobians(kin)
        f = rng.normal(size=(N_POINTS, 3)) * 10
        m = rng.normal(size=3)
        # the last link's angular Jacobian, from Pinocchio directly
        pin.computeJointJacobians(model.model, data, q)
        Jw = pin.getJointJacobian(model.model, data, NQ, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[3:]
        expected = np.einsum("nak,na->k", J, f)
        np.testing.assert_allclose(model.generalized_force(kin, f), expected, rtol=1e-10,
                                   atol=1e-10)
        np.testing.assert_allclose(model.generalized_force(kin, f, m), expected + Jw.T @ m,
                                   rtol=1e-10, atol=1e-10)
        # one force on one point only
        g = np.zeros((N_POINTS, 3))
        g[5] = f[5]
        np.testing.assert_allclose(model.generalized_force(kin, g), J[5].T @ f[5], atol=1e-10)


def test_generalized_force_is_the_virtual_work_of_the_forces(ur5: UR5Model) -> None:
    # τ·δq = Σ f_i·δp_i for a small joint displacement (finite differences, no Jacobians)
    data = ur5.create_data()
    rng = np.random.default_rng(26)
    q = _random_q(rng)
    f = rng.normal(size=(N_POINTS, 3))
    dq = rng.normal(size=NQ) * 1e-6
    kin = ur5.kinematics(data, q)
    dp = ur5.kinematics(data, q + dq / 2).points - ur5.kinematics(data, q - dq / 2).points
    assert ur5.generalized_force(kin, f) @ dq == pytest.approx(np.sum(f * dp), rel=1e-6)


def test_mass_matrix_is_symmetric_positive_definite(ur5: UR5Model) -> None:
    data = ur5.create_data()
    rng = np.random.default_rng(27)
    for _ in range(4):
        q = _random_q(rng)
        M = ur5.mass_matrix(data, q)
        np.testing.assert_allclose(M, M.T, atol=0)
        assert np.all(np.linalg.eigvalsh(M) > 0)
        v = rng.normal(size=NQ)
        ke = pin.computeKineticEnergy(ur5.model, data, q, v)
        assert 0.5 * v @ M @ v == pytest.approx(ke, rel=1e-12)
        # armature is in the inertia: M ≥ diag(armature)
        assert np.all(np.diag(M) >= ur5.model.armature)


# --------------------------------------------------------------------------- IK

TARGETS = [(0.45, 0.0, 0.015), (0.25, -0.3, 0.3), (0.65, 0.3, 0.015), (0.65, -0.3, 0.1),
           (0.25, 0.3, 0.02), (0.4, 0.0, 0.5)]


@pytest.mark.parametrize("target", TARGETS)
def test_inverse_kinematics_reaches_with_the_tool_down(ur5: UR5Model, target) -> None:
    q = ur5.inverse_kinematics(np.array(target))
    kin = ur5.kinematics(ur5.create_data(), q)
    assert np.linalg.norm(kin.tool - target) < 1e-4
    assert math.degrees(math.acos(min(1.0, kin.tool_axis @ DOWN))) < 0.1
    assert np.all(q >= ur5.q_lower) and np.all(q <= ur5.q_upper)


def test_inverse_kinematics_with_a_placed_base() -> None:
    model = UR5Model((0.5, 0.0, 0.0), math.pi)
    target = np.array([0.1, 0.1, 0.05])  # 0.4 m in front of the rotated base
    q = model.inverse_kinematics(target)
    kin = model.kinematics(model.create_data(), q)
    assert np.linalg.norm(kin.tool - target) < 1e-4
    assert kin.tool_axis @ DOWN > math.cos(math.radians(0.1))


@pytest.mark.parametrize("target", [(2.0, 0.0, 0.3), (0.0, 0.0, 1.5), (-1.2, 0.8, 0.0)])
def test_inverse_kinematics_unreachable_raises(ur5: UR5Model, target) -> None:
    with pytest.raises(ConfigError) as exc:
        ur5.inverse_kinematics(np.array(target))
    assert_config_error(exc, "target", str(target[0]))


def test_inverse_kinematics_bad_input(ur5: UR5Model) -> None:
    with pytest.raises(ConfigError) as exc:
        ur5.inverse_kinematics(np.array([0.4, NAN, 0.1]))
    assert_config_error(exc, "target", "nan")
    with pytest.raises(ConfigError) as exc:
        ur5.inverse_kinematics(np.array([0.4, 0.0, 0.1]), q0=np.zeros(5))
    assert_config_error(exc, "q0", None)


# --------------------------------------------------------------------------- config errors


@pytest.mark.parametrize(
    ("kwargs", "field", "value_text"),
    [
        ({"base_position": (0.0, 0.0)}, "base_position", "(2,)"),
        ({"base_position": (0.0, NAN, 0.0)}, "base_position", "nan"),
        ({"base_position": "here"}, "base_position", "here"),
        ({"base_yaw": math.inf}, "base_yaw", "inf"),
        ({"tool_length": -0.1}, "tool_length", "-0.1"),
        ({"body_points": DEFAULT_BODY_POINTS[:11]}, "body_points", "11"),
        ({"body_points": ((7, (0.0, 0.0, 0.0)),) + DEFAULT_BODY_POINTS[1:]},
         "body_points[0].joint", "7"),
        ({"body_points": DEFAULT_BODY_POINTS[:3] + ((0, (0.0, 0.0, 0.0)),)
          + DEFAULT_BODY_POINTS[4:]}, "body_points[3].joint", "0"),
        ({"body_points": DEFAULT_BODY_POINTS[:3] + (("2", (0.0, 0.0, 0.0)),)
          + DEFAULT_BODY_POINTS[4:]}, "body_points[3].joint", "'2'"),
        ({"body_points": DEFAULT_BODY_POINTS[:5] + ((2,),) + DEFAULT_BODY_POINTS[6:]},
         "body_points[5]", "(2,)"),
        ({"body_points": DEFAULT_BODY_POINTS[:5] + ((2, (0.0, NAN, 0.0)),)
          + DEFAULT_BODY_POINTS[6:]}, "body_points[5].offset", "nan"),
        ({"body_points": DEFAULT_BODY_POINTS[:5] + ((2, (0.0, 0.1)),)
          + DEFAULT_BODY_POINTS[6:]}, "body_points[5].offset", "(2,)"),
        ({"armature": (0.6, 0.6, 0.4, 0.1, 0.1)}, "armature", None),
        ({"armature": (0.6, 0.6, 0.4, 0.1, 0.1, -0.05)}, "armature", "-0.05"),
    ],
)
def test_ur5_model_config_errors(kwargs: dict, field: str, value_text: str | None) -> None:
    with pytest.raises(ConfigError) as exc:
        UR5Model(**kwargs)
    assert_config_error(exc, field, value_text)


@pytest.mark.parametrize(
    ("kwargs", "field", "value_text"),
    [
        ({"joint_damping": (4.0, 4.0, 3.0, 1.0, 1.0)}, "joint_damping", None),
        ({"joint_damping": (4.0, 4.0, 3.0, -1.0, 1.0, 0.5)}, "joint_damping", "-1.0"),
        ({"joint_damping": (4.0, 4.0, 3.0, NAN, 1.0, 0.5)}, "joint_damping", "nan"),
        ({"limit_margin": -0.1}, "limit_margin", "-0.1"),
        ({"limit_stiffness": NAN}, "limit_stiffness", "nan"),
        ({"attitude_stiffness": -20.0}, "attitude_stiffness", "-20.0"),
        ({"attitude_damping": math.inf}, "attitude_damping", "inf"),
        ({"twin_stiffness": -1.0}, "twin_stiffness", "-1.0"),
        ({"substeps": 0}, "substeps", "0"),
        ({"substeps": 1.5}, "substeps", "1.5"),
    ],
)
def test_virtual_robot_params_config_errors(kwargs: dict, field: str, value_text) -> None:
    with pytest.raises(ConfigError) as exc:
        VirtualRobotParams(**kwargs)
    assert_config_error(exc, field, value_text)


def test_virtual_robot_and_servo_state_validation(ur5: UR5Model) -> None:
    with pytest.raises(ConfigError) as exc:
        VirtualUR5(ur5, np.zeros(5))
    assert_config_error(exc, "q", None)
    with pytest.raises(ConfigError) as exc:
        VirtualUR5(ur5, Q_HOME, v=np.full(NQ, NAN))
    assert_config_error(exc, "v", None)
    with pytest.raises(ConfigError) as exc:
        PositionServoArm(ur5, Q_HOME, gain=0.0)
    assert_config_error(exc, "gain", "0.0")
    with pytest.raises(ConfigError) as exc:
        PositionServoArm(ur5, Q_HOME, speed_scale=1.5)
    assert_config_error(exc, "speed_scale", "1.5")
    with pytest.raises(ConfigError) as exc:
        PositionServoArm(ur5, [0.0, NAN, 0.0, 0.0, 0.0, 0.0])
    assert_config_error(exc, "q", None)


# --------------------------------------------------------------------------- virtual robot


def _attitude_energy(k_att: float, tool_axis: np.ndarray) -> float:
    """Potential of ``m = k_att a × (-ẑ)``: ``k_att (1 - cos θ)``, ``cos θ = a·(-ẑ) = -a_z``.

    Derivation: ȧ = ω × a, so d(a_z)/dt = ẑ·(ω × a) = ω·(a × ẑ) and the moment's power is
    ``m·ω = -k_att ω·(a × ẑ) = -k_att d(a_z)/dt = -dE/dt`` with ``E = k_att (1 + a_z)``.
    """
    return k_att * (1.0 + float(tool_axis[2]))


def test_attitude_torque_is_minus_grad_of_attitude_energy(ur5: UR5Model) -> None:
    params = VirtualRobotParams(joint_damping=(0.0,) * NQ, attitude_damping=0.0,
                                limit_stiffness=0.0, attitude_stiffness=20.0)
    rng = np.random.default_rng(28)
    data = ur5.create_data()
    for _ in range(5):
        q = _random_q(rng)
        vr = VirtualUR5(ur5, q, params)
        tau = vr.total_torque(vr.kinematics(), np.zeros((N_POINTS, 3)))
        h = 1e-6
        grad = np.zeros(NQ)
        for k in range(NQ):
            e = np.zeros(NQ)
            e[k] = h
            grad[k] = (_attitude_energy(20.0, ur5.kinematics(data, q + e).tool_axis)
                       - _attitude_energy(20.0, ur5.kinematics(data, q - e).tool_axis)) / (2 * h)
        np.testing.assert_allclose(tau, -grad, atol=1e-7)
    # the energy is zero with the tool pointing down, 2 k_att pointing up
    kin = ur5.kinematics(data, ur5.inverse_kinematics(np.array([0.4, 0.0, 0.2])))
    assert _attitude_energy(20.0, kin.tool_axis) < 1e-8


def test_intrinsic_torque_damping_limits_and_twin(ur5: UR5Model) -> None:
    params = VirtualRobotParams(attitude_stiffness=0.0, attitude_damping=0.0,
                                limit_margin=0.1, limit_stiffness=200.0, twin_stiffness=50.0)
    v = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    vr = VirtualUR5(ur5, Q_HOME, params, v=v)
    q_meas = Q_HOME + 0.01
    zero = np.zeros((N_POINTS, 3))
    tau = vr.total_torque(vr.kinematics(), zero, q_meas)
    np.testing.assert_allclose(tau, -np.array(params.joint_damping) * v - 50.0 * (Q_HOME - q_meas))
    # no twin spring without a measurement
    np.testing.assert_allclose(vr.total_torque(vr.kinematics(), zero),
                               -np.array(params.joint_damping) * v)
    # dead zone: no torque inside [q_min + margin, q_max - margin], a spring outside
    q = Q_HOME.copy()
    q[2] = params.elbow_range[1] - 0.05  # 0.05 rad into the margin of the elbow (its range)
    q[0] = -params.pan_range + 0.02  # 0.08 rad into the margin of the base (its workcell range)
    vr.reset(q)
    tau = vr.total_torque(vr.kinematics(), zero)
    expected = np.zeros(NQ)
    expected[2] = -200.0 * 0.05
    expected[0] = 200.0 * 0.08
    np.testing.assert_allclose(tau, expected, atol=1e-9)
    # the pan range narrows the URDF's ±2π; without it, a pan of 1.4 rad feels no spring
    lo, hi = params.joint_range(ur5)
    assert hi[0] == params.pan_range == 1.4 and lo[0] == -1.4 and ur5.q_upper[0] > 6.0
    q[0] = 1.4
    vr.reset(q)
    assert vr.total_torque(vr.kinematics(), zero)[0] == pytest.approx(-200.0 * 0.1)
    free = VirtualUR5(ur5, q, replace(params, pan_range=None))
    assert free.total_torque(free.kinematics(), zero)[0] == pytest.approx(0.0, abs=1e-9)
    # the elbow range narrows the URDF's ±π to the elbow-up branch
    assert (lo[2], hi[2]) == params.elbow_range == (0.5, 2.7) and ur5.q_lower[2] < -3.0
    q[0], q[2] = 0.0, 0.55          # 0.05 rad into the lower margin of the elbow
    vr.reset(q)
    assert vr.total_torque(vr.kinematics(), zero)[2] == pytest.approx(200.0 * 0.05)
    free = VirtualUR5(ur5, q, replace(params, elbow_range=None))
    assert free.total_torque(free.kinematics(), zero)[2] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("bad", [(0.5,), (1.0, 0.5), (-4.0, 1.0), (0.5, 0.6), "ab", None])
def test_elbow_range_is_validated(bad) -> None:
    if bad is None:   # None is allowed: the URDF's range
        assert VirtualRobotParams(elbow_range=None).elbow_range is None
        return
    with pytest.raises(ConfigError) as err:
        VirtualRobotParams(elbow_range=bad)
    assert err.value.field == "elbow_range"


def test_hard_stop_holds_the_elbow_up_against_a_push(ur5: UR5Model) -> None:
    """A steady push on the tool that straightens the arm (up and back over the base, as the
    springs of several hands do to a yielding arm) stretches a spring-only elbow to the
    straight-arm singularity q_3 = 0, the gate to the elbow-down branch; with the hard stops the
    elbow ends on its stop (0.5 rad), at rest there, and never below it."""
    push = np.zeros((N_POINTS, 3))
    push[TOOL_INDEX] = (-150.0, 0.0, 150.0)   # the robot faces +x: back and up
    ends = {}
    for stops in (True, False):
        # (the spring-only elbow without the speed bound either, which slows the overshoot)
        params = VirtualRobotParams(hard_stops=stops, speed_bound=1.0 if stops else None)
        vr = VirtualUR5(ur5, Q_HOME, params)
        low = math.inf
        for _ in range(1500):                 # 3 s
            vr.integrate(vr.total_torque(vr.kinematics(), push), 0.002)
            low = min(low, vr.q[2])
        ends[stops] = (low, vr.q[2], vr.v[2])
    low, q3, v3 = ends[True]
    assert low >= 0.5 - 1e-12 and q3 == pytest.approx(0.5) and v3 >= 0.0
    # without stops the dead-zone spring alone (200 N m/rad from 0.6 rad) is overpowered: the
    # arm is stretched to the singularity, from which any sideways push flips the elbow
    assert ends[False][0] < 0.1


def _passive_energy(vr: VirtualUR5, spring: TanhSpring, target: np.ndarray) -> float:
    kin = vr.kinematics()
    p = vr.params
    q_min, q_max = p.joint_range(vr.model)
    lo, hi = q_min + p.limit_margin, q_max - p.limit_margin
    over = np.maximum(vr.q - hi, 0.0) + np.minimum(vr.q - lo, 0.0)
    return (vr.kinetic_energy() + float(spring.energy(target - kin.tool))
            + _attitude_energy(p.attitude_stiffness, kin.tool_axis)
            + 0.5 * p.limit_stiffness * float(over @ over))


@pytest.mark.parametrize("seed", [0, 1])
def test_passive_virtual_robot_never_gains_energy(ur5: UR5Model, seed: int) -> None:
    """Springs (goal, attitude, joint limits) and dampers only: E = T + V must not increase.

    Tolerance. One semi-implicit Euler step (v' = v + h a, M a = -∇V - D v, q' = q + h v') changes
    E by  ΔE = -h v'ᵀDv' + h²(½ v'ᵀ∇²V v' + aᵀDv' - ½ aᵀMa) + O(h²‖v‖³, h³)  (D: all dampers in
    joint space, here Jᵀ c J + D_joint + the attitude damper). Completing the square in a gives
    ΔE ≤ -h v'ᵀ[D - ½h(∇²V + D M⁻¹ D)]v', which is ≤ 0 while h(∇²V + D M⁻¹ D) < 2D: for the tool,
    h·k/(2c) = 0.002·2000/120 ≈ 0.03, so the scheme itself cannot gain energy. What is left is
    round-off (E is a sum of 1-20 J terms known to ~1e-15 relative) and the dropped O(h²‖v‖³)
    Coriolis/M(q) residual; we allow 1e-9·E(0) per step, several orders above the former and far
    below the ~1e-3·E(0) per step a genuinely non-passive element would produce at these speeds.
    """
    rng = np.random.default_rng(seed)
    q0 = Q_HOME + rng.uniform(-0.5, 0.5, size=NQ)  # tilted tool: attitude spring loaded
    vr = VirtualUR5(ur5, q0, v=rng.normal(scale=0.5, size=NQ))
    spring = TanhSpring(2000.0, 20.0)
    goal_damping = 60.0
    target = vr.kinematics().tool + rng.uniform(-0.15, 0.15, size=3)
    h = 0.002
    E = []
    for _ in range(1200):
        E.append(_passive_energy(vr, spring, target))
        kin = vr.kinematics()
        v_tool = ur5.tool_jacobian(kin) @ vr.v
        f = np.zeros((N_POINTS, 3))
        f[TOOL_INDEX] = spring.force(target - kin.tool) - goal_damping * v_tool
        vr.integrate(vr.total_torque(kin, f), h)
    E = np.array(E)
    assert E[0] > 1.0  # a meaningful amount of energy to lose
    assert np.all(np.diff(E) <= 1e-9 * E[0])
    assert E[-1] < 0.25 * E[0]  # and it was dissipated, not merely kept


def test_virtual_robot_at_rest_at_equilibrium_stays(ur5: UR5Model) -> None:
    # tool pointing down, no external force, inside the limits: q̈ = 0
    q = ur5.inverse_kinematics(np.array([0.45, 0.1, 0.2]))
    vr = VirtualUR5(ur5, q)
    for _ in range(100):
        vr.integrate(vr.total_torque(vr.kinematics(), np.zeros((N_POINTS, 3))), 0.002)
    np.testing.assert_allclose(vr.q, q, atol=1e-6)


# --------------------------------------------------------------------------- servo


@pytest.mark.parametrize(("dt", "speed_scale"), [(0.002, 1.0), (0.008, 0.5), (0.05, 1.0)])
def test_servo_respects_speed_limits_and_converges(ur5: UR5Model, dt: float,
                                                   speed_scale: float) -> None:
    arm = PositionServoArm(ur5, Q_HOME, speed_scale=speed_scale)
    q_d = Q_HOME + np.array([2.0, -1.0, 0.5, -3.0, 0.01, 1.5])
    v_max = ur5.v_max * speed_scale
    prev = arm.q.copy()
    for _ in range(int(3.0 / dt)):
        q = arm.step(q_d, dt).copy()
        speed = np.abs(q - prev) / dt
        assert np.all(speed <= v_max * (1 + 1e-12))
        assert np.all(np.abs(arm.dq) <= v_max * (1 + 1e-12))
        np.testing.assert_allclose(arm.dq, (q - prev) / dt, rtol=1e-9, atol=1e-12)
        # approaches monotonically, never overshoots
        assert np.all(np.abs(q_d - q) <= np.abs(q_d - prev) + 1e-15)
        assert np.all(np.sign(q_d - q) * np.sign(q_d - prev) >= 0)
        prev = q
    np.testing.assert_allclose(arm.q, q_d, atol=1e-9)
    # the joint that had the longest way (3 rad) moved at the speed limit early on
    arm2 = PositionServoArm(ur5, Q_HOME, speed_scale=speed_scale)
    arm2.step(q_d, dt)
    assert abs(arm2.dq[3]) == pytest.approx(v_max[3])


def test_servo_unsaturated_is_a_first_order_lag(ur5: UR5Model) -> None:
    arm = PositionServoArm(ur5, Q_HOME, gain=100.0)
    q_d = Q_HOME + 1e-3
    dt = 0.002
    arm.step(q_d, dt)
    # q̇ = K (q_d - q): one explicit step removes K·dt = 20 % of the error
    np.testing.assert_allclose(q_d - arm.q, 0.8 * 1e-3, rtol=1e-9)


def test_servo_enforces_joint_limits(ur5: UR5Model) -> None:
    arm = PositionServoArm(ur5, Q_HOME)
    q_d = Q_HOME.copy()
    q_d[2] = 10.0  # beyond the elbow's π limit
    for _ in range(2000):
        arm.step(q_d, 0.002)
    assert arm.q[2] == pytest.approx(ur5.q_upper[2])
    assert np.all(arm.q <= ur5.q_upper) and np.all(arm.q >= ur5.q_lower)
    # pinned at the limit, the arm does not move, and it reports so
    q_before = arm.q.copy()
    arm.step(q_d, 0.002)
    np.testing.assert_array_equal(arm.q, q_before)
    assert arm.dq[2] == 0.0


def test_urdf_speed_limits_are_the_ur5s(ur5: UR5Model) -> None:
    # UR5 datasheet: 180 °/s on every joint; the URDF rounds it to 3.15 / 3.2 rad/s
    np.testing.assert_allclose(ur5.v_max, math.pi, atol=0.06)
    assert np.all(ur5.q_upper > ur5.q_lower)
