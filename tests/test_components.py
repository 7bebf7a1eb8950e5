"""Tests of dvmc.components: the virtual components of the paper's Section III-A.

Every check compares the code with a closed form (a formula of the paper or a property it implies)
or with finite differences of the code's own energies; no test freezes an output of the code.

Sign convention (module docstring of dvmc.components): for a spring with offset
``x = x_goal - x_EE`` (or ``x_obj - x_EE``) the force on the end effector is
``F = -∂E/∂x_EE = +∂E/∂x``. The finite-difference tests differentiate with respect to ``x_EE``
so that they check the convention itself, not just ``∂E/∂x``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import assert_config_error

from dvmc.components import (
    SQRT_E,
    GaussianSpring,
    LinearDamper,
    LinearSpring,
    MovingGoal,
    PlaneBarrier,
    TanhSpring,
    UnilateralSaturatingDamper,
    stall_metric,
)
from dvmc.errors import ConfigError

NAN = math.nan
INF = math.inf

# Fig. 2 of the paper: the four avoidance spring profiles (f_max [N], sigma [m]).
FIG2_PROFILES = [(-40.0, 0.09), (-60.0, 0.09), (-40.0, 0.18), (-60.0, 0.18)]


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _grad_wrt_ee(energy, anchor: np.ndarray, x_ee: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central-difference ∂E/∂x_EE of ``E(anchor - x_EE)`` for a batch of x_EE (N, 3)."""
    g = np.zeros_like(x_ee)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        g[:, k] = (energy(anchor - (x_ee + e)) - energy(anchor - (x_ee - e))) / (2 * h)
    return g


# --------------------------------------------------------------------------- force = -∇E


def _random_offsets(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    """Random 3-vectors with lengths spread over (0, 3·scale], random directions."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(0.02, 3.0, size=(n, 1)) * scale


@pytest.mark.parametrize("k", [250.0, 2000.0, -900.0])
def test_linear_spring_force_is_minus_grad_energy(k: float) -> None:
    rng = _rng(1)
    spring = LinearSpring(k)
    anchor = rng.normal(size=3)
    x_ee = anchor - _random_offsets(rng, 50, 0.2)
    f = spring.force(anchor - x_ee)
    g = _grad_wrt_ee(spring.energy, anchor, x_ee)
    np.testing.assert_allclose(f, -g, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize(("k", "f_max"), [(1000.0, 10.0), (2000.0, 15.0), (2000.0, 20.0),
                                          (3000.0, 30.0)])
def test_tanh_spring_force_is_minus_grad_energy(k: float, f_max: float) -> None:
    rng = _rng(2)
    spring = TanhSpring(k, f_max)
    anchor = rng.normal(size=3)
    # lengths from 0.2 mm (linear regime) to 6 cm (saturated: f_max/k is 5-10 mm)
    x_ee = anchor - _random_offsets(rng, 80, 0.02)
    f = spring.force(anchor - x_ee)
    g = _grad_wrt_ee(spring.energy, anchor, x_ee, h=1e-7)
    np.testing.assert_allclose(f, -g, rtol=1e-5, atol=1e-5 * f_max)


@pytest.mark.parametrize(("f_max", "sigma"), FIG2_PROFILES + [(40.0, 0.05)])
def test_gaussian_spring_force_is_minus_grad_energy(f_max: float, sigma: float) -> None:
    rng = _rng(3)
    spring = GaussianSpring(f_max=f_max, sigma=sigma)
    anchor = rng.normal(size=3)
    x_ee = anchor - _random_offsets(rng, 80, sigma)
    f = spring.force(anchor - x_ee)
    g = _grad_wrt_ee(spring.energy, anchor, x_ee, h=1e-7)
    np.testing.assert_allclose(f, -g, rtol=1e-5, atol=1e-5 * abs(f_max))
    # the hot-path variant is the same function
    np.testing.assert_array_equal(spring.force_unchecked(anchor - x_ee), f)


@pytest.mark.parametrize(("f_max", "sigma"), [(15.0, 0.01), (40.0, 0.05), (-60.0, 0.09)])
def test_plane_barrier_force_is_minus_grad_energy(f_max: float, sigma: float) -> None:
    rng = _rng(4)
    barrier = PlaneBarrier(f_max=f_max, sigma=sigma)
    h = rng.uniform(0.01 * sigma, 5.0 * sigma, size=100)  # above the effective surface
    step = 1e-7 * sigma
    dE_dh = (barrier.energy(h + step) - barrier.energy(h - step)) / (2 * step)
    np.testing.assert_allclose(barrier.force_z(h), -dE_dh, rtol=1e-5, atol=1e-6 * abs(f_max))


# --------------------------------------------------------------------------- LinearDamper


def test_linear_damper_force_and_power() -> None:
    rng = _rng(5)
    damper = LinearDamper(60.0)
    v = rng.normal(size=(20, 3))
    f = damper.force(v)
    np.testing.assert_allclose(f, 60.0 * v)
    np.testing.assert_allclose(damper.power(v), np.einsum("ij,ij->i", f, v))
    assert np.all(damper.power(v) >= 0)
    assert LinearDamper(0.0).damping == 0.0


# --------------------------------------------------------------------------- TanhSpring


def test_tanh_spring_is_linear_near_zero_and_zero_at_zero() -> None:
    rng = _rng(6)
    spring = TanhSpring(2000.0, 20.0)
    np.testing.assert_array_equal(spring.force(np.zeros(3)), np.zeros(3))
    np.testing.assert_array_equal(spring.energy(np.zeros(3)), 0.0)
    # ‖x‖ = 1 µm: tanh(u)/u = 1 - u²/3 + ..., u = k‖x‖/f_max = 1e-4 → relative error 3e-9
    x = _unit(rng, 20) * 1e-6
    np.testing.assert_allclose(spring.force(x), 2000.0 * x, rtol=1e-8)
    # on both sides of the series switch at ‖x‖ = 1e-9 the gain is k
    for r in (0.5e-9, 2e-9):
        x = np.array([r, 0.0, 0.0])
        np.testing.assert_allclose(spring.force(x), 2000.0 * x, rtol=1e-12)
    # energy ≈ ½ k ‖x‖² near zero: ln cosh u = u²/2 (1 - u²/6 + ...), u = 3.7e-4 here
    x = np.array([1e-6, -2e-6, 3e-6])
    np.testing.assert_allclose(spring.energy(x), 0.5 * 2000.0 * (x @ x), rtol=1e-7)
    # closed form E = (f_max²/k) ln cosh(k‖x‖/f_max) where cosh does not overflow
    x = _random_offsets(rng, 50, 0.02)
    u = 2000.0 * np.linalg.norm(x, axis=1) / 20.0
    np.testing.assert_allclose(spring.energy(x), 0.2 * np.log(np.cosh(u)), rtol=1e-9)
    # and it stays finite far away, where E ≈ f_max ‖x‖ - (f_max²/k) ln 2
    far = np.array([1e3, 0.0, 0.0])
    np.testing.assert_allclose(spring.energy(far), 20.0 * 1e3 - 0.2 * math.log(2.0), rtol=1e-12)


def test_tanh_spring_is_bounded_and_along_x() -> None:
    rng = _rng(7)
    spring = TanhSpring(3000.0, 30.0)
    x = rng.normal(size=(500, 3)) * np.exp(rng.uniform(-12, 4, size=(500, 1)))  # 6e-6 m to 50 m
    f = spring.force(x)
    mag = np.linalg.norm(f, axis=1)
    r = np.linalg.norm(x, axis=1)
    assert np.all(mag <= 30.0 * (1 + 1e-15))  # up to the rounding of the norm
    # closed form of the magnitude
    np.testing.assert_allclose(mag, 30.0 * np.tanh(3000.0 * r / 30.0), rtol=1e-12)
    # direction: parallel to x and pointing the same way (toward the goal)
    cross = np.cross(f, x)
    np.testing.assert_allclose(cross, 0.0, atol=1e-9 * 30.0)
    assert np.all(np.einsum("ij,ij->i", f, x) > 0)
    # far away the spring is saturated: |F| → f_max
    np.testing.assert_allclose(np.linalg.norm(spring.force(np.array([5.0, 0.0, 0.0]))), 30.0)


def test_tanh_spring_batched_shape() -> None:
    spring = TanhSpring(1000.0, 10.0)
    x = _rng(8).normal(size=(4, 5, 3)) * 0.01
    f = spring.force(x)
    assert f.shape == (4, 5, 3)
    np.testing.assert_allclose(f[2, 3], spring.force(x[2, 3]))
    assert spring.energy(x).shape == (4, 5)


# --------------------------------------------------------------------------- GaussianSpring


@pytest.mark.parametrize(("f_max", "sigma"), FIG2_PROFILES)
def test_gaussian_peak_is_at_sigma_with_value_f_max(f_max: float, sigma: float) -> None:
    spring = GaussianSpring(f_max=f_max, sigma=sigma)
    rng = _rng(9)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    r = np.linspace(0.0, 5 * sigma, 50001)
    mag = np.linalg.norm(spring.force(r[:, None] * u), axis=1)
    i = int(np.argmax(mag))
    assert abs(r[i] - sigma) <= r[1] - r[0]
    # value at the peak: |k| σ e^{-1/2} = |f_max|
    np.testing.assert_allclose(np.linalg.norm(spring.force(sigma * u)), abs(f_max), rtol=1e-12)
    assert mag.max() <= abs(f_max) * (1 + 1e-12)
    # d|F|/dr = 0 at σ, > 0 before, < 0 after
    h = 1e-6 * sigma
    def m(rr: float) -> float:
        return float(np.linalg.norm(spring.force(rr * u)))
    assert abs(m(sigma + h) - m(sigma - h)) / (2 * h) < 1e-4 * abs(f_max) / sigma
    assert m(0.9 * sigma) < m(sigma) > m(1.1 * sigma)
    # magnitude() is the signed profile of Fig. 2
    np.testing.assert_allclose(np.abs(spring.magnitude(r)), mag, rtol=1e-12, atol=1e-12)
    assert np.all(spring.magnitude(r[1:]) < 0)  # repulsive: negative along x̂


@pytest.mark.parametrize(("k", "f_max", "sigma"), [(-1000.0, -40.0, 0.066),  # Table I
                                                   (-900.0, -40.0, 0.073)])  # Tables II, III
def test_gaussian_widths_implied_by_the_tables(k: float, f_max: float, sigma: float) -> None:
    spring = GaussianSpring(stiffness=k, f_max=f_max)
    assert spring.sigma == pytest.approx(f_max * math.exp(0.5) / k, rel=1e-12)
    assert spring.sigma == pytest.approx(sigma, abs=5e-4)  # the paper rounds to 1 mm


def test_gaussian_any_two_of_three_agree() -> None:
    rng = _rng(10)
    for _ in range(20):
        sign = rng.choice([-1.0, 1.0])
        k = sign * rng.uniform(100.0, 5000.0)
        sigma = rng.uniform(0.01, 0.3)
        f_max = k * sigma / math.exp(0.5)
        a = GaussianSpring(stiffness=k, f_max=f_max)
        b = GaussianSpring(stiffness=k, sigma=sigma)
        c = GaussianSpring(f_max=f_max, sigma=sigma)
        d = GaussianSpring(stiffness=k, f_max=f_max, sigma=sigma)  # consistent three
        for s in (a, b, c, d):
            assert s.stiffness == pytest.approx(k, rel=1e-12)
            assert s.f_max == pytest.approx(f_max, rel=1e-12)
            assert s.sigma == pytest.approx(sigma, rel=1e-12)
            assert s.repulsive == (k < 0)
        x = rng.normal(size=(10, 3)) * sigma
        np.testing.assert_allclose(a.force(x), c.force(x), rtol=1e-12)
        np.testing.assert_allclose(b.energy(x), c.energy(x), rtol=1e-12)


def test_gaussian_inconsistent_three_raises() -> None:
    with pytest.raises(ConfigError) as exc:
        GaussianSpring(stiffness=-900.0, f_max=-40.0, sigma=0.09)
    assert_config_error(exc, "sigma", "0.09")


def test_gaussian_repulsive_force_points_away_from_obstacle() -> None:
    rng = _rng(11)
    spring = GaussianSpring(stiffness=-900.0, f_max=-40.0)
    x_obj = rng.normal(size=(100, 3))
    x_ee = x_obj + _random_offsets(rng, 100, spring.sigma)
    f = spring.force(x_obj - x_ee)
    away = x_ee - x_obj  # from obj to EE
    norms = np.linalg.norm(f, axis=1) * np.linalg.norm(away, axis=1)
    cos = np.einsum("ij,ij->i", f, away) / norms
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    # an attractive Gaussian (k > 0) pulls instead
    g = GaussianSpring(stiffness=900.0, f_max=40.0)
    assert np.all(np.einsum("ij,ij->i", g.force(x_obj - x_ee), away) < 0)
    # energy: a well (k > 0) or a hill (k < 0) of depth |k| σ², zero at infinity
    np.testing.assert_allclose(spring.energy(np.zeros(3)), 900.0 * spring.sigma**2)
    assert abs(float(spring.energy(np.array([50 * spring.sigma, 0, 0])))) < 1e-12


# --------------------------------------------------------------------------- PlaneBarrier


def test_plane_barrier_profile() -> None:
    barrier = PlaneBarrier(f_max=15.0, sigma=0.01)
    # saturated at f_max on and below the effective surface, decaying above it
    np.testing.assert_allclose(barrier.force_z(np.array([-1.0, -0.01, -1e-9, 0.0])), 15.0)
    h = np.linspace(0.0, 0.1, 1001)
    fz = barrier.force_z(h)
    assert np.all(np.diff(fz) < 0)
    assert np.all(fz > 0)
    # closed form: the Gaussian spring of the same |f_max|, σ anchored σ below the surface
    g = GaussianSpring(f_max=-15.0, sigma=0.01)
    np.testing.assert_allclose(fz, -g.magnitude(h + 0.01), rtol=1e-12)
    # continuity of the force at h = 0
    assert barrier.force_z(1e-12) == pytest.approx(15.0, rel=1e-9)
    # sign of f_max is irrelevant (it is a barrier)
    np.testing.assert_allclose(PlaneBarrier(f_max=-15.0, sigma=0.01).force_z(h), fz)


def test_plane_barrier_force_vector() -> None:
    barrier = PlaneBarrier(f_max=20.0, sigma=0.02)
    pts = _rng(12).uniform(-0.5, 0.5, size=(30, 3))
    f = barrier.force(pts, z_eff=0.1)
    np.testing.assert_array_equal(f[:, :2], 0.0)
    np.testing.assert_allclose(f[:, 2], barrier.force_z(pts[:, 2] - 0.1))
    # per-point effective heights broadcast
    z_eff = np.linspace(-0.2, 0.2, 30)
    np.testing.assert_allclose(barrier.force(pts, z_eff)[:, 2], barrier.force_z(pts[:, 2] - z_eff))


# --------------------------------------------------------------------------- damper (eq. 4)

DAMPER = UnilateralSaturatingDamper(c0=150.0, radius=0.5, f_max=50.0)  # the paper's values


def test_damper_coefficient_is_linear_from_c0_to_zero() -> None:
    c = DAMPER.coefficient
    assert c(0.0) == pytest.approx(150.0)
    assert c(0.25) == pytest.approx(75.0)
    assert c(0.5) == 0.0
    assert c(0.7) == 0.0
    d = np.linspace(0.0, 0.49, 50)
    np.testing.assert_allclose(np.diff(c(d), 2), 0.0, atol=1e-9)  # straight line
    np.testing.assert_allclose(np.diff(c(d)) / np.diff(d), -150.0 / 0.5)


def test_damper_zero_when_receding_or_beyond_radius() -> None:
    rng = _rng(13)
    u = _unit(rng, 200)
    dist = rng.uniform(0.01, 0.49, size=(200, 1))
    d = u * dist
    # receding: ḋ has a non-negative radial part (plus any tangential part)
    tangential = np.cross(u, rng.normal(size=(200, 3)))
    d_dot = u * rng.uniform(0.0, 2.0, size=(200, 1)) + tangential
    np.testing.assert_array_equal(DAMPER.force(d, d_dot), 0.0)
    # purely tangential motion: ṙ = 0 → no force
    np.testing.assert_allclose(DAMPER.force(d, tangential), 0.0, atol=1e-12)
    # approaching but beyond R
    d_far = u * rng.uniform(0.5, 3.0, size=(200, 1))
    np.testing.assert_array_equal(DAMPER.force(d_far, -u * 2.0), 0.0)


def test_damper_closed_form_direction_and_saturation() -> None:
    rng = _rng(14)
    n = 300
    u = _unit(rng, n)
    dist = rng.uniform(0.001, 0.499, size=n)
    d = u * dist[:, None]
    d_dot = rng.normal(size=(n, 3)) * rng.uniform(0.01, 3.0, size=(n, 1))
    f = DAMPER.force(d, d_dot)
    r_dot = np.einsum("ij,ij->i", d, d_dot) / dist
    expected_mag = np.where(r_dot < 0, np.minimum(-150.0 * (1 - dist / 0.5) * r_dot, 50.0), 0.0)
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), expected_mag, rtol=1e-12, atol=1e-12)
    assert np.all(np.linalg.norm(f, axis=1) <= 50.0 * (1 + 1e-12))
    active = expected_mag > 0
    assert active.sum() > 50
    # pushes the tool away from the hand: f · d < 0, and parallel to d
    assert np.all(np.einsum("ij,ij->i", f[active], d[active]) < 0)
    np.testing.assert_allclose(np.cross(f[active], d[active]), 0.0, atol=1e-10)


def test_damper_grows_with_approach_speed_until_saturation() -> None:
    u = np.array([0.6, 0.0, 0.8])
    d = 0.2 * u
    speeds = np.linspace(0.0, 3.0, 301)
    f = DAMPER.force(np.broadcast_to(d, (301, 3)), -speeds[:, None] * u)
    mag = np.linalg.norm(f, axis=1)
    assert np.all(np.diff(mag) >= 0)
    c = 150.0 * (1 - 0.2 / 0.5)  # 90 N s/m → saturates at 50/90 m/s
    unsat = speeds < 50.0 / c
    assert np.all(np.diff(mag[unsat]) > 0)
    np.testing.assert_allclose(mag[unsat], c * speeds[unsat], rtol=1e-12)
    np.testing.assert_allclose(mag[~unsat], 50.0)
    # closer hands are braked harder at the same speed (c decreases with distance)
    near = np.linalg.norm(DAMPER.force(0.1 * u, -0.2 * u))
    far = np.linalg.norm(DAMPER.force(0.4 * u, -0.2 * u))
    assert near > far > 0


# --------------------------------------------------------------------------- MovingGoal


@pytest.mark.parametrize("law", ["linear", "minimum_jerk"])
def test_moving_goal_time_law(law: str) -> None:
    start = np.array([0.3, -0.2, 0.25])
    goal = np.array([0.55, 0.1, 0.015])
    speed, t0 = 0.4, 1.5
    mg = MovingGoal(start, goal, speed, t0, law)
    dist = float(np.linalg.norm(goal - start))
    T = dist / speed
    assert mg.duration == pytest.approx(T, rel=1e-12)
    assert mg.s(t0) == 0.0
    assert mg.s(t0 + T) == pytest.approx(1.0, abs=1e-12)
    t = np.linspace(t0, t0 + T, 2001)
    s = mg.s(t)
    assert np.all(np.diff(s) > 0)  # strictly monotone
    np.testing.assert_allclose(mg.position(t0), start, atol=1e-15)
    np.testing.assert_allclose(mg.position(t0 + T), goal, atol=1e-12)
    # position = start + s(t) (goal - start), on the segment
    for ti in t[::97]:
        np.testing.assert_allclose(mg.position(ti), start + mg.s(ti) * (goal - start), atol=1e-12)
    # velocity = finite difference of position (interior points)
    h = 1e-6
    for ti in np.linspace(t0 + 0.01 * T, t0 + 0.99 * T, 37):
        fd = (mg.position(ti + h) - mg.position(ti - h)) / (2 * h)
        np.testing.assert_allclose(mg.velocity(ti), fd, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(mg.s_dot(ti), (mg.s(ti + h) - mg.s(ti - h)) / (2 * h),
                                   rtol=1e-6)
        p, v = mg.state(ti)
        np.testing.assert_array_equal(p, mg.position(ti))
        np.testing.assert_array_equal(v, mg.velocity(ti))
    # before the start: at rest at the start; after T: settled at rest on the goal
    np.testing.assert_allclose(mg.position(t0 - 1.0), start)
    np.testing.assert_array_equal(mg.velocity(t0 - 1.0), 0.0)
    assert not mg.settled(t0 + 0.999 * T)
    for ti in (t0 + T, t0 + T + 0.1, t0 + 100.0):
        assert mg.settled(ti)
        np.testing.assert_allclose(mg.position(ti), goal, atol=1e-15)
        np.testing.assert_array_equal(mg.velocity(ti), 0.0)
    # mean speed over [t0, t0+T] is `speed` for both laws
    assert dist / mg.duration == pytest.approx(speed)


def test_moving_goal_linear_law_moves_at_exactly_speed() -> None:
    rng = _rng(15)
    for _ in range(5):
        start, goal = rng.uniform(-0.5, 0.5, size=(2, 3))
        speed = rng.uniform(0.1, 1.0)
        mg = MovingGoal(start, goal, speed)
        for ti in np.linspace(1e-3, mg.duration - 1e-3, 11):
            assert np.linalg.norm(mg.velocity(ti)) == pytest.approx(speed, rel=1e-12)


def test_moving_goal_minimum_jerk_peak_speed() -> None:
    start, goal = np.zeros(3), np.array([0.4, 0.0, 0.0])
    mg = MovingGoal(start, goal, 0.4, 0.0, "minimum_jerk")
    # s = 10τ³ - 15τ⁴ + 6τ⁵ peaks at τ = ½ with ṡ T = 30/16 = 1.875
    assert np.linalg.norm(mg.velocity(0.5 * mg.duration)) == pytest.approx(1.875 * 0.4)
    # rest-to-rest: zero velocity at both ends
    assert np.linalg.norm(mg.velocity(1e-9)) < 1e-12
    assert np.linalg.norm(mg.velocity(mg.duration - 1e-9)) < 1e-12


def test_moving_goal_zero_distance_is_settled() -> None:
    p = np.array([0.1, 0.2, 0.3])
    mg = MovingGoal(p, p, 0.4, 2.0)
    assert mg.duration == 0.0
    assert mg.settled(2.0)
    np.testing.assert_array_equal(mg.position(0.0), p)
    np.testing.assert_array_equal(mg.velocity(2.0), 0.0)
    assert mg.s(1.0) == 1.0


def test_moving_goal_is_immutable() -> None:
    start = np.array([0.0, 0.0, 0.0])
    mg = MovingGoal(start, np.array([1.0, 0.0, 0.0]), 0.5)
    start[0] = 9.0  # the goal keeps its own copy
    assert mg.position(0.0)[0] == 0.0
    with pytest.raises(ValueError):
        mg.start[0] = 1.0


# --------------------------------------------------------------------------- stall metric


def test_stall_metric_closed_forms() -> None:
    opposite = np.array([[20.0, 0.0, 0.0], [-20.0, 0.0, 0.0]])
    aligned = np.array([[3.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    perpendicular = np.array([[3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    assert stall_metric(opposite) == pytest.approx(40.0)
    assert stall_metric(aligned) == pytest.approx(0.0, abs=1e-12)
    assert stall_metric(perpendicular) == pytest.approx(2.0)  # 7 - 5
    # batched over robots: (R, N, 3) -> (R,)
    batch = np.stack([opposite, perpendicular, np.zeros((2, 3))])
    rho = stall_metric(batch)
    assert rho.shape == (3,)
    np.testing.assert_allclose(rho, [40.0, 2.0, 0.0])


def test_stall_metric_random_properties() -> None:
    rng = _rng(16)
    f = rng.normal(size=(7, 5, 3)) * 10
    rho = stall_metric(f)
    tot = np.linalg.norm(f, axis=-1).sum(axis=-1)
    net = np.linalg.norm(f.sum(axis=-2), axis=-1)
    np.testing.assert_allclose(rho, tot - net)  # triangle inequality: tot ≥ net
    assert np.all(rho >= 0) and np.all(rho <= tot)
    # invariant under a rotation of all forces
    c, s = math.cos(0.7), math.sin(0.7)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(stall_metric(f @ R.T), rho)
    # 2-D batches (robots × time samples)
    assert stall_metric(f.reshape(7, 1, 5, 3)).shape == (7, 1)


def test_stall_metric_bad_input() -> None:
    with pytest.raises(ConfigError) as exc:
        stall_metric(np.zeros((4, 2)))
    assert_config_error(exc, "forces", "(4, 2)")
    with pytest.raises(ConfigError) as exc:
        stall_metric(np.zeros(3))
    assert_config_error(exc, "forces", None)
    with pytest.raises(ConfigError) as exc:
        stall_metric(np.array([[1.0, NAN, 0.0]]))
    assert_config_error(exc, "forces", None)


# --------------------------------------------------------------------------- ConfigError


@pytest.mark.parametrize(
    ("kwargs", "field", "value_text"),
    [
        ({"sigma": 0.1}, "GaussianSpring", "0.1"),
        ({"stiffness": -900.0}, "GaussianSpring", "-900.0"),
        ({}, "GaussianSpring", None),
        ({"f_max": -40.0, "sigma": 0.0}, "sigma", "0.0"),
        ({"f_max": -40.0, "sigma": -0.1}, "sigma", "-0.1"),
        ({"stiffness": -900.0, "f_max": 40.0}, "f_max", "40.0"),
        ({"stiffness": 900.0, "f_max": -40.0}, "f_max", "-40.0"),
        ({"stiffness": 0.0, "sigma": 0.1}, "stiffness", "0.0"),
        ({"f_max": 0.0, "sigma": 0.1}, "f_max", "0.0"),
        ({"stiffness": NAN, "f_max": -40.0}, "stiffness", "nan"),
        ({"stiffness": -900.0, "f_max": -INF}, "f_max", "-inf"),
        ({"f_max": -40.0, "sigma": INF}, "sigma", "inf"),
        ({"f_max": -40.0, "sigma": NAN}, "sigma", "nan"),
        ({"f_max": "forty", "sigma": 0.1}, "f_max", "forty"),
    ],
)
def test_gaussian_spring_config_errors(kwargs: dict, field: str, value_text: str | None) -> None:
    with pytest.raises(ConfigError) as exc:
        GaussianSpring(**kwargs)
    assert_config_error(exc, field, value_text)


@pytest.mark.parametrize(
    ("args", "field", "value_text"),
    [
        ((-1000.0, 10.0), "stiffness", "-1000.0"),  # attraction required
        ((0.0, 10.0), "stiffness", "0.0"),
        ((1000.0, -10.0), "f_max", "-10.0"),
        ((1000.0, 0.0), "f_max", "0.0"),
        ((NAN, 10.0), "stiffness", "nan"),
        ((1000.0, INF), "f_max", "inf"),
    ],
)
def test_tanh_spring_config_errors(args: tuple, field: str, value_text: str) -> None:
    with pytest.raises(ConfigError) as exc:
        TanhSpring(*args)
    assert_config_error(exc, field, value_text)


@pytest.mark.parametrize(
    ("make", "field", "value_text"),
    [
        (lambda: LinearSpring(NAN), "stiffness", "nan"),
        (lambda: LinearDamper(-1.0), "damping", "-1.0"),
        (lambda: PlaneBarrier(f_max=0.0, sigma=0.01), "f_max", "0.0"),
        (lambda: PlaneBarrier(f_max=15.0, sigma=0.0), "sigma", "0.0"),
        (lambda: PlaneBarrier(f_max=INF, sigma=0.01), "f_max", "inf"),
        (lambda: UnilateralSaturatingDamper(-150.0, 0.5, 50.0), "c0", "-150.0"),
        (lambda: UnilateralSaturatingDamper(150.0, 0.0, 50.0), "radius", "0.0"),
        (lambda: UnilateralSaturatingDamper(150.0, 0.5, NAN), "f_max", "nan"),
        (lambda: MovingGoal(np.zeros(3), np.ones(3), 0.0), "speed", "0.0"),
        (lambda: MovingGoal(np.zeros(3), np.ones(3), -0.4), "speed", "-0.4"),
        (lambda: MovingGoal(np.zeros(3), np.ones(3), 0.4, NAN), "t0", "nan"),
        (lambda: MovingGoal(np.zeros(3), np.ones(3), 0.4, 0.0, "cubic"), "time_law", "cubic"),
        (lambda: MovingGoal(np.zeros(2), np.ones(3), 0.4), "start", "(2,)"),
        (lambda: MovingGoal(np.zeros(3), [0.0, NAN, 0.0], 0.4), "goal", "nan"),
    ],
)
def test_other_component_config_errors(make, field: str, value_text: str) -> None:
    with pytest.raises(ConfigError) as exc:
        make()
    assert_config_error(exc, field, value_text)


@pytest.mark.parametrize(
    "call",
    [
        lambda x: TanhSpring(1000.0, 10.0).force(x),
        lambda x: TanhSpring(1000.0, 10.0).energy(x),
        lambda x: GaussianSpring(stiffness=-900.0, f_max=-40.0).force(x),
        lambda x: GaussianSpring(stiffness=-900.0, f_max=-40.0).energy(x),
        lambda x: LinearSpring(100.0).force(x),
        lambda x: LinearSpring(100.0).energy(x),
    ],
)
def test_spring_input_validation(call) -> None:
    with pytest.raises(ConfigError) as exc:
        call(np.zeros((5, 2)))
    assert_config_error(exc, "x", "(5, 2)")
    with pytest.raises(ConfigError) as exc:
        call(np.zeros(()))
    assert_config_error(exc, "x", None)
    bad = np.zeros((3, 3))
    bad[1, 2] = NAN
    with pytest.raises(ConfigError) as exc:
        call(bad)
    assert_config_error(exc, "x", "nan")
    with pytest.raises(ConfigError) as exc:
        call(np.full((10, 3), INF))  # > 12 values: the message summarises the array
    assert_config_error(exc, "x", "30 values")


def test_damper_and_barrier_input_validation() -> None:
    with pytest.raises(ConfigError) as exc:
        DAMPER.force(np.zeros((2, 2)), np.zeros((2, 3)))
    assert_config_error(exc, "d", "(2, 2)")
    with pytest.raises(ConfigError) as exc:
        DAMPER.force(np.ones(3), [0.0, NAN, 0.0])
    assert_config_error(exc, "d_dot", "nan")
    with pytest.raises(ConfigError) as exc:
        PlaneBarrier(15.0, 0.01).force(np.zeros((4, 4)), 0.0)
    assert_config_error(exc, "points", "(4, 4)")


def test_parameters_are_frozen() -> None:
    spring = GaussianSpring(stiffness=-900.0, f_max=-40.0)
    with pytest.raises(AttributeError):
        spring.sigma = 0.2  # type: ignore[misc]
    with pytest.raises(AttributeError):
        TanhSpring(1000.0, 10.0).f_max = 5.0  # type: ignore[misc]
    # SQRT_E is e^{1/2}, the factor in σ = f_max e^{0.5} / k
    assert SQRT_E == pytest.approx(math.sqrt(math.e))
