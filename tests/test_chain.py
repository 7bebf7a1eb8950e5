"""The compiled kinematics and dynamics of the virtual UR5 (:mod:`dvmc.kernels.chain`) against
Pinocchio's own ``oMi``, ``computeJointJacobians`` and ``aba``, and the compiled control step
(:func:`dvmc.kernels.robot_step_kernel`) against the step built from Pinocchio's calls around
the mechanism kernels."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from helpers import assert_config_error

from dvmc import kernels as K
from dvmc.body import BodyParams
from dvmc.components import GaussianSpring, UnilateralSaturatingDamper
from dvmc.controller import ControllerParams, Observation, VMController
from dvmc.errors import ConfigError
from dvmc.robot import NQ, Q_HOME, UR5Model, chain_table

DT = 0.002


@pytest.fixture(scope="module")
def placed() -> UR5Model:
    """A UR5 off the origin and turned (every term of the base placement matters)."""
    return UR5Model((0.31, -0.12, 0.02), 0.7)


def _states(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield (rng.uniform(-3.0, 3.0, NQ), rng.uniform(-3.0, 3.0, NQ),
               rng.uniform(-80.0, 80.0, NQ))


def test_placements_and_jacobian_are_pinocchios(placed: UR5Model) -> None:
    data = placed.create_data()
    for q, _, _ in _states(100):
        Hs, J = placed.placements(q)
        J_ref = pin.computeJointJacobians(placed.model, data, q)
        for k in range(1, NQ + 1):
            np.testing.assert_allclose(Hs[k], data.oMi[k].homogeneous, rtol=0, atol=1e-12)
        np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(Hs[0], placed.base_placement)


def test_forward_dynamics_is_pinocchios_aba(placed: UR5Model) -> None:
    """Random states and torques (armature included): ``q̈`` to 1e-9 of ``pin.aba``, and
    ``M q̈ + C q̇ = τ`` with Pinocchio's CRBA and RNEA."""
    data = placed.create_data()
    for q, v, tau in _states(100, seed=1):
        a = placed.forward_dynamics(q, v, tau)
        a_ref = pin.aba(placed.model, data, q, v, tau)
        np.testing.assert_allclose(a, a_ref, rtol=0, atol=1e-9 * max(1.0, np.abs(a_ref).max()))
        tau_back = pin.rnea(placed.model, data, q, v, a)  # (armature included)
        np.testing.assert_allclose(tau_back, tau, rtol=0, atol=1e-9)


def test_chain_table_refuses_gravity(placed: UR5Model) -> None:
    model = placed.model.copy()
    model.gravity = pin.Motion(np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.0]))
    with pytest.raises(ConfigError) as exc:
        chain_table(model)
    assert_config_error(exc, "model.gravity", "-9.81")


def _reference_step(ctrl: VMController, obs: Observation, t: float, h: float):
    """The step from Pinocchio's ``computeJointJacobians`` and ``aba`` around the mechanism
    kernel, the table stop and the integration kernel (one substep)."""
    vr = ctrl.virtual
    model, data = vr.model.model, vr.model.create_data()
    q, v = vr.q.copy(), vr.v.copy()
    J = pin.computeJointJacobians(model, data, q)
    poses = tuple(data.oMi[k].homogeneous for k in range(1, NQ + 1))
    tau = np.empty(NQ)
    out, rho, mask, nearest = ctrl._run_kernel(poses, J, ctrl._kernel_args(obs), t, tau)
    a = pin.aba(model, data, q, v, tau)
    if mask & K.TABLE_STOP_BIT:
        K.table_stop_kernel(*poses, out[K.ROW_POINTS:K.ROW_POINTS + K.N_POINTS], ctrl._geo,
                            ctrl._sp[K.SP_TABLE_Z], vr.model.joint_axes, v, h, a)
    q_new, v_new = np.empty(NQ), np.empty(NQ)
    assert K.integrate_kernel(q, v, a, h, vr.stop_lo, vr.stop_hi, vr.speed_max, q_new, v_new)
    return q_new, v_new, out.copy(), rho, mask & ~K.TABLE_STOP_BIT, nearest


@pytest.mark.parametrize("body", [BodyParams(), BodyParams.points()], ids=["fitted", "points"])
def test_compiled_step_is_the_pinocchio_step(placed: UR5Model, body: BodyParams) -> None:
    """400 cycles of a robot reaching down to the table (barrier and table stop acting) past a
    second robot's body points and two hands (springs and the unilateral damper): from the same
    state, every cycle's new state, body points, forces, ρ and group mask agree with the
    Pinocchio-built step to 1e-9."""
    p = ControllerParams(human_damper=UnilateralSaturatingDamper(150.0, 0.5, 50.0),
                         human_avoidance=GaussianSpring(sigma=0.18, f_max=-120.0))
    ctrl = VMController(placed, Q_HOME, p, body=body)
    other = UR5Model((0.31, 0.55, 0.02), -0.9)
    Q = other.body_points(other.create_data(), Q_HOME)
    kin = ctrl.virtual.kinematics()
    ctrl.set_target(kin.tool + [0.05, 0.15, -kin.tool[2] + 0.001], 0.0)
    rng = np.random.default_rng(3)
    seen = 0
    for k in range(400):
        t = k * DT
        hands = kin.points[[4, 7]][:, None, :] + rng.normal(0.0, 0.02, (2, 21, 3)) + [0, 0, 0.1]
        obs = Observation(q_measured=ctrl.virtual.q, robot_points=Q, hands=hands,
                          hand_velocities=rng.normal(0.0, 0.3, (2, 21, 3)))
        q_r, v_r, out_r, rho_r, mask_r, near_r = _reference_step(ctrl, obs, t, DT)
        res = ctrl.step(obs, t, DT)
        np.testing.assert_allclose(ctrl.virtual.q, q_r, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ctrl.virtual.v, v_r, rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.points, out_r[:K.N_POINTS], rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.point_forces, out_r[K.ROW_FORCES:K.ROW_GROUPS], rtol=0,
                                   atol=1e-9)
        assert res.rho == pytest.approx(rho_r, abs=1e-9)
        assert res.group_mask == mask_r and res.nearest_robot_m == pytest.approx(near_r)
        seen |= mask_r
        kin = ctrl.virtual.kinematics()
    for g in ("goal", "robot_avoidance", "human_avoidance", "human_damper", "table"):
        assert seen >> K.GROUPS.index(g) & 1, g


def test_body_points_and_capsule_ends_are_pinocchios_placements(placed: UR5Model) -> None:
    """The compiled points equal, bit for bit, the points placed with Pinocchio's ``oMi``."""
    from dvmc.body.points import fitted_tables

    geo = fitted_tables()[0]
    data = placed.create_data()
    for q, _, _ in _states(200, seed=2):
        pin.forwardKinematics(placed.model, data, q)
        H = tuple(data.oMi[k].homogeneous for k in range(1, NQ + 1))
        P, E = np.empty((K.N_POINTS, 3)), np.empty((len(geo), 3))
        K.points_kernel(*H, placed.point_geometry, P)
        K.frame_points_kernel(placed.base_placement, *H, geo, E)
        np.testing.assert_array_equal(placed.body_points(None, q), P)
        np.testing.assert_array_equal(placed.capsule_points(None, q, geo), E)
    with pytest.raises(ConfigError) as exc:
        placed.body_points(None, np.zeros(5))
    assert_config_error(exc, "q", "(5,)")


@pytest.mark.world
def test_the_worlds_sampled_points_are_those_of_the_arms_joints() -> None:
    """After the world's physical sampling its body points and capsule ends are those of the
    arms' joints; once the arms moved, the capsule ends are computed anew, not the sampled."""
    from dvmc.body.points import fitted_tables
    from dvmc.sim import World, default_scenario

    w = World(default_scenario(robots=2, seed=0, max_time_s=1.0))
    geo = fitted_tables()[0]

    def expected():
        return np.stack([w.models[i].capsule_points(None, w.arms[i].q, geo) for i in w.drivers])

    for _ in range(3):
        for _ in range(40):
            w.step()
        w._sample_physics(0.01)
        np.testing.assert_array_equal(w.capsule_points(), expected())
        np.testing.assert_array_equal(w.body_points_block(),
                                      np.stack([w._phys_points[i] for i in w.drivers]))
        for i in w.drivers:
            np.testing.assert_array_equal(w._phys_points[i],
                                          w.models[i].body_points(None, w.arms[i].q))
        w.step()
        assert w.body_points_block() is None
        np.testing.assert_array_equal(w.capsule_points(), expected())
