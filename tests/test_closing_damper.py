"""The closing damper between fitted capsules (:attr:`dvmc.body.points.BodyParams.closing_damping`,
:func:`dvmc.kernels.fitted.closing_force`): its closed form, the capsule ends' velocities it
reads, and that it only brakes an approach."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from dvmc.body.points import BodyParams, fitted_tables
from dvmc.controller import ControllerParams, Observation, VMController
from dvmc.errors import ConfigError
from dvmc.kernels.fitted import _capsule_field, _ends_velocity, closing_force
from dvmc.robot import Q_HOME, UR5Model

BASE, YAW = (0.3, -0.2, 0.05), 0.7


@pytest.mark.parametrize("g, r_dot, expect", [
    (0.05, 0.4, 150.0 * 0.5 * 0.4),     # c(g) = c0 (1 - g/R), linear in the closing speed
    (0.025, 0.2, 150.0 * 0.75 * 0.2),
    (0.05, 2.0, 60.0),                  # saturated at f_max
    (-0.01, 0.1, 150.0 * 0.1),          # in contact: c0
    (0.05, -0.4, 0.0),                  # separating: no force
    (0.12, 0.4, 0.0),                   # beyond the radius
])
def test_closing_force_is_the_unilateral_saturating_damper(g, r_dot, expect):
    assert closing_force(g, r_dot, 150.0, 0.1, 60.0, 0.0) == pytest.approx(expect, rel=1e-12)


def test_the_closing_speed_below_the_free_speed_goes_undamped():
    # the same damper on the closing speed in excess of v_free = 0.3 m/s
    assert closing_force(0.05, 0.5, 150.0, 0.1, 60.0, 0.3) == pytest.approx(150.0 * 0.5 * 0.2)
    assert closing_force(0.05, 0.3, 150.0, 0.1, 60.0, 0.3) == 0.0
    assert closing_force(0.05, 0.25, 150.0, 0.1, 60.0, 0.3) == 0.0


def test_the_capsule_ends_velocities_are_the_time_derivative_of_the_ends():
    model = UR5Model(BASE, YAW)
    data = model.create_data()
    geo = fitted_tables()[0]
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = Q_HOME + rng.normal(0.0, 0.5, 6)
        v = rng.normal(0.0, 1.0, 6)
        J = pin.computeJointJacobians(model.model, data, q).copy()
        E = model.capsule_points(data, q, geo)
        VE = np.empty_like(E)
        _ends_velocity(J, E, v, geo, VE)
        h = 1e-6
        fd = (model.capsule_points(data, q + h * v, geo)
              - model.capsule_points(data, q - h * v, geo)) / (2 * h)
        assert np.abs(fd).max() > 0.1
        assert np.abs(VE - fd).max() < 1e-6


def _pair(gap: float, ve: np.ndarray, c0: float):
    """Two spheres on the x axis (zero-length capsules), the own at the origin moving at
    ``ve``; returns the force on the own ends and the summed magnitude."""
    k, sig, r_a, r_b = -3000.0, 0.022, 0.06, 0.05
    E = np.zeros((2, 3))
    B = np.array([[r_a + r_b + gap, 0.0, 0.0]] * 2)
    VE = np.array([ve, ve], dtype=float)
    FE, g = np.zeros((2, 3)), np.zeros(3)
    tot = _capsule_field(E, np.array([r_a]), B, np.array([r_b]), k, sig, 0.1, 0.0, 0.0, True,
                         FE, g, VE, c0, 0.1, 60.0, 0.0)
    return FE.sum(axis=0), tot


@pytest.mark.parametrize("gap", [0.03, 0.08])
def test_the_pair_field_adds_the_damper_only_to_an_approach(gap):
    spring, _ = _pair(gap, np.zeros(3), 0.0)
    toward, tot = _pair(gap, np.array([0.5, 0.3, 0.0]), 150.0)
    away, _ = _pair(gap, np.array([-0.5, 0.3, 0.0]), 150.0)
    # the closing speed is the component along the direction to the other robot (+x)
    fc = closing_force(gap, 0.5, 150.0, 0.1, 60.0, 0.0)
    assert fc > 1.0
    assert toward == pytest.approx(spring + np.array([-fc, 0.0, 0.0]), abs=1e-12)
    assert tot == pytest.approx(abs(spring[0]) + fc, rel=1e-12)
    assert np.array_equal(away, spring)


def test_a_pair_beyond_the_radius_feels_no_damper():
    spring, _ = _pair(0.15, np.zeros(3), 0.0)
    toward, _ = _pair(0.15, np.array([1.0, 0.0, 0.0]), 150.0)
    assert np.array_equal(toward, spring)


def _robots():
    model = UR5Model(BASE, YAW)
    other = UR5Model((BASE[0] + 0.55, BASE[1] + 0.2, BASE[2]), YAW + 2.6)
    Q = other.body_points(other.create_data(), Q_HOME + np.array([0.3, 0, 0, 0, 0, 0]))
    return model, Q


def test_the_controllers_damper_takes_power_out_of_every_motion_and_none_at_rest():
    model, Q = _robots()
    p = ControllerParams(table_z=-2.0)
    q = Q_HOME + np.array([0.9, 0.2, -0.3, 0.0, 0.0, 0.0])
    on = VMController(model, q, p, body=BodyParams(closing_damping=150.0, closing_radius=0.3,
                                                  closing_free_speed=0.0))
    off = VMController(model, q, p, body=BodyParams(closing_damping=0.0))
    obs = Observation(q_measured=q, robot_points=Q, goal_active=False)

    def damper_torque(v):
        for c in (on, off):
            c.virtual.v = np.asarray(v, dtype=float).copy()
        return on.torque(obs, 0.0) - off.torque(obs, 0.0)

    # the pan toward the other robot: braked (its power tau . v = -sum f_c r_dot < 0)
    v = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert damper_torque(v) @ v < -1.0
    # any motion: the damper never adds power
    rng = np.random.default_rng(2)
    for _ in range(20):
        v = rng.normal(0.0, 1.0, 6)
        assert damper_torque(v) @ v <= 1e-12
    # at rest it is silent
    assert np.array_equal(damper_torque(np.zeros(6)), np.zeros(6))


@pytest.mark.parametrize("kw, field", [
    ({"closing_damping": -1.0}, "body.closing_damping"),
    ({"closing_radius": 0.0}, "body.closing_radius"),
    ({"closing_force_max": 0.0}, "body.closing_force_max"),
    ({"closing_free_speed": -0.1}, "body.closing_free_speed"),
])
def test_body_params_refuse_bad_closing_damper_values(kw, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        BodyParams(**kw)


def test_the_broad_phase_reaches_as_far_as_a_wide_closing_damper():
    from dvmc.body.points import SURFACE_REACH_M
    from dvmc.sim.scenario import scenario_from_options
    from dvmc.sim.world import build_interest

    sc = scenario_from_options(None, robots=3, seed=1)
    default = build_interest(sc, 1)["interest"].margin_m
    # the default damper (0.1 m) lies within the springs' reach: no wider margin
    assert build_interest(sc, 1, BodyParams(closing_damping=0.0))["interest"].margin_m == default
    wide = build_interest(sc, 1, BodyParams(closing_radius=0.9))["interest"].margin_m
    assert wide == pytest.approx(0.9 + 2 * SURFACE_REACH_M, abs=1e-12) and wide > default
