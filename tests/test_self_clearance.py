"""Tests of the self-clearance spring: the unilateral keep-out that holds the tool (and a block
in its gripper) away from the robot's own upper arm.

The reference is :class:`dvmc.components.SegmentKeepOut` (closed form ``f = k (R - d) u`` on the
point inside, zero outside, ``-(1 - s) f`` and ``-s f`` on the segment's ends, energy
``k (R - d)² / 2``); the compiled section and the controller are checked against it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import points_controller

from dvmc import kernels as K
from dvmc.components import SegmentKeepOut
from dvmc.controller import (
    SELF_CLEARANCE_POINTS,
    ControllerParams,
    Observation,
    VMController,
    _kernel_params,
)
from dvmc.errors import ConfigError
from dvmc.robot import Q_HOME, TOOL_INDEX, UR5Model

A = np.array([0.0, 0.1, 0.09])
B = np.array([0.3, 0.1, 0.4])


def test_zero_outside_the_keep_out() -> None:
    s = SegmentKeepOut(stiffness=4000.0, radius=0.15)
    pts = np.array([[0.0, 0.1 + 0.15, 0.09], [0.5, 0.5, 0.5], [-0.2, 0.1, 0.0]])
    for f in s.forces(pts, A, B):
        np.testing.assert_array_equal(f, 0.0)
    np.testing.assert_array_equal(s.energy(pts, A, B), 0.0)


def test_pushes_off_the_segment_with_the_closed_form_inside() -> None:
    s = SegmentKeepOut(stiffness=4000.0, radius=0.15)
    c = A + 0.25 * (B - A)                      # the closest point, s = 1/4
    p = c + np.array([0.0, 0.1, 0.0])           # d = 0.1, perpendicular to the segment
    f, fa, fb = s.forces(p, A, B)
    np.testing.assert_allclose(f, [0.0, 4000.0 * 0.05, 0.0], atol=1e-9)
    np.testing.assert_allclose(fa, -0.75 * f, atol=1e-12)
    np.testing.assert_allclose(fb, -0.25 * f, atol=1e-12)
    assert float(s.energy(p, A, B)) == pytest.approx(0.5 * 4000.0 * 0.05**2)


def test_beyond_an_end_it_pushes_off_that_end() -> None:
    s = SegmentKeepOut(stiffness=1000.0, radius=0.2)
    p = B + np.array([0.06, 0.0, 0.08])         # past b: d = 0.1 from b
    f, fa, fb = s.forces(p, A, B)
    np.testing.assert_allclose(f, 1000.0 * 0.1 * np.array([0.6, 0.0, 0.8]), atol=1e-9)
    np.testing.assert_array_equal(fa, 0.0)
    np.testing.assert_allclose(fb, -f, atol=1e-12)


def test_forces_are_minus_the_energy_gradient() -> None:
    s = SegmentKeepOut(stiffness=2500.0, radius=0.3)
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(20):
        p, a, b = (rng.uniform(-0.2, 0.2, 3) for _ in range(3))
        forces = s.forces(p, a, b)
        for j, f in enumerate(forces):
            grad = np.zeros(3)
            for i, e in enumerate(np.eye(3)):
                xp = [p, a, b]
                xm = [p, a, b]
                xp[j] = xp[j] + h * e
                xm[j] = xm[j] - h * e
                grad[i] = (s.energy(*xp) - s.energy(*xm)) / (2 * h)
            np.testing.assert_allclose(f, -grad, atol=1e-4)
        np.testing.assert_allclose(sum(forces), 0.0, atol=1e-9)   # an internal pair


@pytest.mark.parametrize(("kwargs", "field"), [({"stiffness": -1.0}, "stiffness"),
                                                ({"radius": 0.0}, "radius"),
                                                ({"radius": math.nan}, "radius")])
def test_bad_parameters_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        SegmentKeepOut(**kwargs)


def test_controller_refuses_a_non_keep_out() -> None:
    with pytest.raises(ConfigError, match="self_clearance"):
        ControllerParams(self_clearance=0.15)


def _sp(k: float, radius: float) -> np.ndarray:
    sp = np.zeros(K.SP_SIZE)
    sp[K.SP_SELF_K], sp[K.SP_SELF_R] = k, radius
    sp[K.SP_SELF_A], sp[K.SP_SELF_B] = SELF_CLEARANCE_POINTS
    return sp


def test_compiled_section_matches_the_component() -> None:
    s = SegmentKeepOut(stiffness=3000.0, radius=0.25)
    ia, ib = SELF_CLEARANCE_POINTS
    tool = K.N_POINTS - 1
    rng = np.random.default_rng(7)
    acted_any = False
    for _ in range(40):
        P = rng.uniform(-0.3, 0.3, (K.N_POINTS, 3))
        F = np.zeros((K.N_POINTS, 3))
        g = np.zeros(3)
        acted, mag = K._self_clearance(P, _sp(3000.0, 0.25), tool, F, g)
        f, fa, fb = s.forces(P[tool], P[ia], P[ib])
        np.testing.assert_allclose(F[tool], f, atol=1e-12)
        np.testing.assert_allclose(F[ia], fa, atol=1e-12)
        np.testing.assert_allclose(F[ib], fb, atol=1e-12)
        others = [i for i in range(K.N_POINTS) if i not in (ia, ib, tool)]
        np.testing.assert_array_equal(F[others], 0.0)
        np.testing.assert_allclose(g, 0.0, atol=1e-12)
        assert acted == bool(np.any(f != 0.0))
        assert mag == pytest.approx(float(np.linalg.norm(f)))
        acted_any |= acted
    assert acted_any


def test_compiled_section_is_off_at_zero_stiffness() -> None:
    P = np.zeros((K.N_POINTS, 3))
    P[-1] = [0.01, 0.0, 0.0]
    F = np.zeros((K.N_POINTS, 3))
    assert K._self_clearance(P, _sp(0.0, 0.15), K.N_POINTS - 1, F, np.zeros(3)) == (False, 0.0)
    np.testing.assert_array_equal(F, 0.0)


def test_kernel_parameters_carry_the_spring_and_its_switch() -> None:
    model = UR5Model()
    sp = _kernel_params(ControllerParams(self_clearance=SegmentKeepOut(1500.0, 0.2)), model)
    assert (sp[K.SP_SELF_K], sp[K.SP_SELF_R]) == (1500.0, 0.2)
    assert (sp[K.SP_SELF_A], sp[K.SP_SELF_B]) == SELF_CLEARANCE_POINTS
    assert model.point_geometry[SELF_CLEARANCE_POINTS[0], 0] == 2.0   # the upper arm's link
    assert model.point_geometry[SELF_CLEARANCE_POINTS[1], 0] == 2.0
    assert _kernel_params(ControllerParams(self_clearance=None), model)[K.SP_SELF_K] == 0.0


def _folded(model: UR5Model) -> np.ndarray:
    """A configuration with the tool 0.23 m from the upper arm (inside a 0.3 m keep-out)."""
    return model.inverse_kinematics(np.array([0.2, 0.0, 0.25]))


def _seg_d(P: np.ndarray) -> float:
    ia, ib = SELF_CLEARANCE_POINTS
    a, b, p = P[ia], P[ib], P[TOOL_INDEX]
    s = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(p - a - s * (b - a)))


@pytest.mark.parametrize("fitted", [False, True])
def test_controller_adds_exactly_the_keep_out_forces(fitted: bool) -> None:
    model = UR5Model()
    q = _folded(model)
    res = {}
    for on in (True, False):
        p = ControllerParams(self_clearance=SegmentKeepOut(radius=0.3) if on else None)
        ctrl = VMController(model, q, p) if fitted else points_controller(model, q, p)
        kin = ctrl.virtual.kinematics()
        F, _ = ctrl.mechanism(kin, Observation(q_measured=q.copy(), goal_active=False), 0.0)
        res[on] = (np.array(F), np.array(kin.points))
    P = res[True][1]
    assert _seg_d(P) < 0.3
    ia, ib = SELF_CLEARANCE_POINTS
    f, fa, fb = SegmentKeepOut(radius=0.3).forces(P[TOOL_INDEX], P[ia], P[ib])
    dF = res[True][0] - res[False][0]
    np.testing.assert_allclose(dF[TOOL_INDEX], f, atol=1e-9)
    np.testing.assert_allclose(dF[ia], fa, atol=1e-9)
    np.testing.assert_allclose(dF[ib], fb, atol=1e-9)
    assert np.linalg.norm(f) > 1.0


def test_keep_out_pushes_a_yielding_tool_off_the_upper_arm() -> None:
    model = UR5Model()
    q = _folded(model)
    keep = SegmentKeepOut(radius=0.3)
    ctrl = points_controller(model, q, ControllerParams(self_clearance=keep))
    d0 = _seg_d(ctrl.virtual.kinematics().points)
    assert d0 < keep.radius - 0.02
    for i in range(1500):
        out = ctrl.step(Observation(q_measured=ctrl.virtual.q.copy(), goal_active=False),
                        i * 0.002, 0.002)
    assert keep.radius - 0.005 < _seg_d(out.points) < keep.radius + 0.03


def test_the_profiles_and_the_scenario_keys_set_the_self_clearance(tmp_path):
    """dvmc's profile has the spring, the paper's has none; the preset keys tune it, turn it
    off or on, and the resolved scenario file reads back the same spring."""
    from dvmc.sim.scenario import load_scenario, scenario_from_dict
    from dvmc.sim.scenario.write import scenario_to_toml

    assert scenario_from_dict({}).robots[0].params.self_clearance == SegmentKeepOut()
    assert scenario_from_dict({"profile": "paper"}).robots[0].params.self_clearance is None
    sc = scenario_from_dict({"robot": [
        {"id": 1, "base": [-0.5, 0.0, 0.0], "self_clearance_radius": 0.12},
        {"id": 2, "base": [0.5, 0.0, 0.0], "self_clearance": False}]})
    assert sc.robots[0].params.self_clearance == SegmentKeepOut(radius=0.12)
    assert sc.robots[1].params.self_clearance is None
    p = tmp_path / "scenario.toml"
    p.write_text(scenario_to_toml(sc))
    back = load_scenario(p)
    assert back.robots[0].params.self_clearance == SegmentKeepOut(radius=0.12)
    assert back.robots[1].params.self_clearance is None
    paper_on = scenario_from_dict({"profile": "paper", "robot": [
        {"id": 1, "base": [-0.5, 0.0, 0.0], "self_clearance_stiffness": 2000.0}]})
    assert paper_on.robots[0].params.self_clearance == SegmentKeepOut(stiffness=2000.0)
    with pytest.raises(ConfigError) as e:
        scenario_from_dict({"robot": [{"id": 1, "base": [-0.5, 0.0, 0.0],
                                       "self_clearance": False,
                                       "self_clearance_radius": 0.1}]})
    assert e.value.field == "robot[0].self_clearance_radius"
    with pytest.raises(ConfigError) as e:
        scenario_from_dict({"robot": [{"id": 1, "base": [-0.5, 0.0, 0.0],
                                       "self_clearance_radius": 2.0}]})
    assert e.value.field == "robot[0].self_clearance_radius"


# ---- the tool end kept off the own shoulder (SegmentPairKeepOut)

def _brute_params(p0, p1, a, b, n=401):
    t = np.linspace(0.0, 1.0, n)
    P = p0 + t[:, None] * (p1 - p0)
    C = a + t[:, None] * (b - a)
    d = np.linalg.norm(P[:, None] - C[None], axis=-1)
    return float(d.min())


def test_closest_segment_params_give_the_smallest_distance() -> None:
    from dvmc.components import closest_segment_params

    rng = np.random.default_rng(3)
    for k in range(60):
        p0, p1, a, b = rng.uniform(-0.5, 0.5, (4, 3))
        if k % 10 == 0:
            p1 = p0.copy()      # a degenerate segment
        t, s = closest_segment_params(p0, p1, a, b)
        d = float(np.linalg.norm(p0 + t * (p1 - p0) - a - s * (b - a)))
        assert 0.0 <= t <= 1.0 and 0.0 <= s <= 1.0
        assert d <= _brute_params(p0, p1, a, b) + 1e-12
        assert d >= _brute_params(p0, p1, a, b) - 2e-3   # the grid's resolution


def test_segment_pair_forces_are_minus_the_energy_gradient() -> None:
    from dvmc.components import SegmentPairKeepOut

    s = SegmentPairKeepOut(stiffness=3000.0, radius=0.3)
    rng = np.random.default_rng(4)
    seen = 0
    for _ in range(40):
        X = rng.uniform(-0.2, 0.2, (4, 3))
        f = np.array(s.forces(*X))
        if not np.any(f):
            continue
        seen += 1
        np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-9)   # an internal pair
        h = 1e-6
        for i in range(4):
            for c in range(3):
                Xp, Xm = X.copy(), X.copy()
                Xp[i, c] += h
                Xm[i, c] -= h
                g = (s.energy(*Xp) - s.energy(*Xm)) / (2 * h)
                assert f[i, c] == pytest.approx(-g, abs=1e-4)
    assert seen > 10


def test_segment_pairs_sum_their_forces_and_energies() -> None:
    """Several pairs at once are the pairs one by one (radius per pair), and a scalar radius is
    every pair's."""
    from dvmc.components import SegmentPairKeepOut

    rng = np.random.default_rng(5)
    X = rng.uniform(-0.15, 0.15, (4, 3, 3))       # 3 pairs of segments
    radii = (0.3, 0.25, 0.2)
    many = SegmentPairKeepOut(stiffness=2000.0, radius=radii)
    f = many.forces(*X)
    e = 0.0
    for i, r in enumerate(radii):
        one = SegmentPairKeepOut(stiffness=2000.0, radius=r)
        for got, want in zip(f, one.forces(*X[:, i]), strict=True):
            np.testing.assert_array_equal(got[i], want)
        e += one.energy(*X[:, i])
    assert many.energy(*X) == pytest.approx(e)
    assert e > 0.0
    flat = SegmentPairKeepOut(stiffness=2000.0, radius=0.3).forces(*X)
    np.testing.assert_array_equal(flat[0][0], f[0][0])
    with pytest.raises(ConfigError, match="radius"):
        many.forces(*X[:, :2])
    with pytest.raises(ConfigError, match="radius"):
        SegmentPairKeepOut(radius=(0.2, -0.1))


def _pk_sp(k: float, rows: list[tuple[float, int, int, float, float, float, float]]
           ) -> np.ndarray:
    """Kernel parameters with the tool end's keep-outs ``rows`` (R, a, b, μ0, μ1, λ0, λ1) on the
    tool axis points 10, 11."""
    sp = np.zeros(K.SP_SIZE)
    sp[K.SP_PK_K] = k
    sp[K.SP_PK_P0], sp[K.SP_PK_P1] = 10, 11
    for j, row in enumerate(rows):
        sp[K.SP_PK_ROWS + j * K.PK_ROW:K.SP_PK_ROWS + (j + 1) * K.PK_ROW] = row
    return sp


def _on_line(P: np.ndarray, i: int, j: int, lo: float, hi: float) -> np.ndarray:
    """The segment ``P[i] + λ (P[j] - P[i])``, ``λ`` in [lo, hi], as its two ends (2, 3)."""
    return np.array([P[i] + lo * (P[j] - P[i]), P[i] + hi * (P[j] - P[i])])


def _wrench(points: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """Net force and moment about the origin (6,) of ``forces`` at ``points``."""
    return np.concatenate([forces.sum(axis=0), np.cross(points, forces).sum(axis=0)])


def test_compiled_keep_outs_match_the_component() -> None:
    """Two rows (a shoulder-like segment [P0, P1] and a forearm-like one on the line P5, P7 with
    μ beyond [0, 1]) against the component's pairs: on each link's two points the same force
    and moment as the component's forces at the segments' ends."""
    from dvmc.components import SegmentPairKeepOut

    rows = [(0.3, 0, 1, 0.0, 1.0, 0.2, 1.1), (0.25, 5, 7, -0.1, 1.4, 0.4, 0.95)]
    s = SegmentPairKeepOut(stiffness=2500.0, radius=(0.3, 0.25))
    rng = np.random.default_rng(8)
    acted_rows = np.zeros(2, dtype=int)
    for _ in range(60):
        P = rng.uniform(-0.3, 0.3, (K.N_POINTS, 3))
        F = np.zeros((K.N_POINTS, 3))
        g = np.zeros(3)
        acted, mag = K._pair_clearances(P, _pk_sp(2500.0, rows), F, g)
        tool = np.array([_on_line(P, 10, 11, r[5], r[6]) for r in rows])
        arm = np.array([_on_line(P, r[1], r[2], r[3], r[4]) for r in rows])
        f0, f1, fa, fb = s.forces(tool[:, 0], tool[:, 1], arm[:, 0], arm[:, 1])
        want_tool = sum(_wrench(tool[j], np.array([f0[j], f1[j]])) for j in range(2))
        np.testing.assert_allclose(_wrench(P[[10, 11]], F[[10, 11]]), want_tool, atol=1e-9)
        for j, r in enumerate(rows):
            np.testing.assert_allclose(_wrench(P[[r[1], r[2]]], F[[r[1], r[2]]]),
                                       _wrench(arm[j], np.array([fa[j], fb[j]])), atol=1e-9)
        others = [i for i in range(K.N_POINTS) if i not in (0, 1, 5, 7, 10, 11)]
        np.testing.assert_array_equal(F[others], 0.0)
        np.testing.assert_allclose(g, 0.0, atol=1e-9)
        on = np.any(f0 != 0.0, axis=1) | np.any(f1 != 0.0, axis=1)
        acted_rows += on
        assert acted == bool(on.any())
        assert mag == pytest.approx(float(np.linalg.norm(f0 + f1, axis=1).sum()))
    assert np.all(acted_rows > 0)
    F = np.zeros((K.N_POINTS, 3))
    assert K._pair_clearances(P, _pk_sp(0.0, rows), F, np.zeros(3)) == (False, 0.0)
    rows_off = [(0.0, *rows[0][1:]), rows[1]]      # a row of radius 0 is off
    F_off, F_one = np.zeros((K.N_POINTS, 3)), np.zeros((K.N_POINTS, 3))
    K._pair_clearances(P, _pk_sp(2500.0, rows_off), F_off, np.zeros(3))
    K._pair_clearances(P, _pk_sp(2500.0, [rows[1]]), F_one, np.zeros(3))
    np.testing.assert_array_equal(F_off[[0, 1]], 0.0)
    np.testing.assert_allclose(F_off, F_one, atol=0.0)


def _row_clearance(geo, P: np.ndarray) -> np.ndarray:
    """The distance of a keep-out's two segments (:class:`dvmc.body.selfpairs.SegmentClearance`)
    minus its two radii, for body points ``P`` (..., 12, 3)."""
    from dvmc.capsules import segment_distances

    tool = P[..., geo.p1, :] - P[..., geo.p0, :]
    arm = P[..., geo.b, :] - P[..., geo.a, :]
    return segment_distances(P[..., geo.p0, :] + geo.lam0 * tool,
                             P[..., geo.p0, :] + geo.lam1 * tool,
                             P[..., geo.a, :] + geo.mu0 * arm,
                             P[..., geo.a, :] + geo.mu1 * arm) - geo.radii


@pytest.mark.parametrize(("part", "tool_parts", "arm_parts"), [
    ("shoulder", ("wrist_3", "palm", "jaws"), ("shoulder", "upper_arm_shoulder")),
    ("forearm", ("palm", "jaws"), ("forearm", "forearm_wrist"))])
def test_the_keep_outs_hold_the_capsules(part: str, tool_parts: tuple, arm_parts: tuple
                                         ) -> None:
    """At random poses the keep-out's clearance is never above the smallest capsule gap of the
    parts it stands for (the two segments' capsules hold them), and the kernel parameters carry
    the geometry, the margins and their switches."""
    from dvmc.body import BodyModel
    from dvmc.body.model import robot_robot_gaps
    from dvmc.body.selfpairs import forearm_clearance_geometry, shoulder_clearance_geometry

    model = UR5Model()
    geometry = {"shoulder": shoulder_clearance_geometry, "forearm": forearm_clearance_geometry}
    geo = geometry[part](model)
    assert (geo.a, geo.b, geo.p0, geo.p1) == ((0, 1) if part == "shoulder" else (5, 7)) + (10, 11)
    body = BodyModel.fitted()
    tool = [body.names.index(n) for n in tool_parts]
    arm = [body.names.index(n) for n in arm_parts]
    rng = np.random.default_rng(9)
    d = model.create_data()
    Q = rng.uniform(model.q_lower, model.q_upper, (300, 6))
    P = np.array([model.body_points(d, q) for q in Q])
    clear = _row_clearance(geo, P)
    gaps = np.array([robot_robot_gaps(c, c)[np.ix_(tool, arm)].min()
                     for c in (body.world_capsules(q) for q in Q)])
    assert np.all(clear <= gaps + 1e-9)
    assert np.any(gaps < 0.0)                  # the poses bring the parts into contact
    j = 0 if part == "shoulder" else 1
    row = K.SP_PK_ROWS + j * K.PK_ROW
    margin = {"shoulder": 0.02, "forearm": 0.01}[part]
    sp = _kernel_params(ControllerParams(), model)
    assert sp[K.SP_PK_K] == SegmentKeepOut().stiffness
    assert (sp[K.SP_PK_P0], sp[K.SP_PK_P1]) == (10, 11)
    assert sp[row + K.PK_R] == pytest.approx(geo.radii + margin)
    np.testing.assert_array_equal(sp[row + K.PK_A:row + K.PK_ROW],
                                  [geo.a, geo.b, geo.mu0, geo.mu1, geo.lam0, geo.lam1])
    off = SegmentKeepOut(**{f"{part}_margin": None})
    sp_off = _kernel_params(ControllerParams(self_clearance=off), model)
    assert sp_off[row + K.PK_R] == 0.0
    other = K.SP_PK_ROWS + (1 - j) * K.PK_ROW
    np.testing.assert_array_equal(sp_off[other:other + K.PK_ROW], sp[other:other + K.PK_ROW])
    both = SegmentKeepOut(shoulder_margin=None, forearm_margin=None)
    assert _kernel_params(ControllerParams(self_clearance=both), model)[K.SP_PK_K] == 0.0
    assert _kernel_params(ControllerParams(self_clearance=None), model)[K.SP_PK_K] == 0.0
    with pytest.raises(ConfigError, match=f"{part}_margin"):
        SegmentKeepOut(**{f"{part}_margin": -0.01})


def test_the_tool_end_never_reaches_the_elbow_housing() -> None:
    """The forearm keep-out leaves the forearm's elbow housing out: the palm and the jaws never
    reach it at any pose in the joint limits."""
    from dvmc.body import BodyModel
    from dvmc.body.model import robot_robot_gaps

    model = UR5Model()
    body = BodyModel.fitted()
    tool = [body.names.index(n) for n in ("palm", "jaws")]
    elbow = body.names.index("forearm_elbow")
    rng = np.random.default_rng(10)
    Q = rng.uniform(model.q_lower, model.q_upper, (2000, 6))
    gaps = [robot_robot_gaps(c, c)[tool, elbow].min() for c in map(body.world_capsules, Q)]
    assert min(gaps) > 0.02


def _grasp_poses(scenario: str, robots: int) -> tuple[list[UR5Model], list[np.ndarray]]:
    """Each robot's start pose, and its poses with the tool pointing down at every block and
    cell it reaches and above them at the approach height."""
    from dvmc.errors import ConfigError
    from dvmc.sim import scenario_from_dict
    from dvmc.sim.agents import initial_configuration
    from dvmc.sim.scenario.reach import REACH_BOUND_M, home_configuration, robot_model

    sc = scenario_from_dict({"robots": robots, "humans": 0, "scenario": scenario, "seed": 1})
    targets = np.concatenate([sc.layout.blocks, sc.layout.cell_centers()])
    models, poses = [], []
    for spec in sc.robots:
        model = robot_model(spec)
        qs = [initial_configuration(sc, spec.id)[1]]
        for p in targets:
            if np.hypot(*(p[:2] - np.asarray(spec.base)[:2])) > REACH_BOUND_M:
                continue
            for z in (0.0, sc.task.approach_height):
                try:
                    qs.append(model.inverse_kinematics(p + [0.0, 0.0, z],
                                                       home_configuration(model)))
                except ConfigError:
                    continue
        models.append(model)
        poses.append(np.array(qs))
    return models, poses


@pytest.mark.parametrize("scenario", ["A", "B", "checkerboard"])
def test_the_tool_end_keep_outs_are_zero_at_the_start_and_grasp_poses(scenario: str) -> None:
    """With the tool pointing down (every start pose, every grasp and approach pose of every
    block and cell) the shoulder's and the forearm's keep-outs exert nothing: the mechanism's
    forces are those without them."""
    from dvmc.body.selfpairs import forearm_clearance_geometry, shoulder_clearance_geometry

    for robots in (1, 2, 4):
        models, poses = _grasp_poses(scenario, robots)
        for model, Q in zip(models, poses, strict=True):
            sp = _kernel_params(ControllerParams(), model)
            d = model.create_data()
            P = np.array([model.body_points(d, q) for q in Q])
            for j, geo in enumerate((shoulder_clearance_geometry(model),
                                     forearm_clearance_geometry(model))):
                R = sp[K.SP_PK_ROWS + j * K.PK_ROW + K.PK_R]
                assert np.all(_row_clearance(geo, P) + geo.radii > R)
            for Pk in P:
                F = np.zeros((K.N_POINTS, 3))
                assert K._pair_clearances(Pk, sp, F, np.zeros(3)) == (False, 0.0)
                np.testing.assert_array_equal(F, 0.0)


def test_every_grasp_pose_lies_below_the_elbow_limits_dead_zone() -> None:
    """Every start, grasp and approach pose (tool pointing down) of A, B and the checkerboard
    keeps the elbow below the default range's dead zone: the elbow's stop never acts on a
    robot reaching its own blocks and cells."""
    from dvmc.robot import ELBOW_RANGE_RAD, VirtualRobotParams

    free_top = ELBOW_RANGE_RAD[1] - VirtualRobotParams().limit_margin
    for scenario in ("A", "B", "checkerboard"):
        for robots in (1, 4):
            _, poses = _grasp_poses(scenario, robots)
            for Q in poses:
                assert np.all((Q[:, 2] > ELBOW_RANGE_RAD[0]) & (Q[:, 2] < free_top))


def _self_gap(model: UR5Model, q: np.ndarray) -> float:
    """The smallest fitted-capsule gap [m] over the pairs of one robot judged for self contact."""
    from dvmc.body.model import BodyModel
    from dvmc.body.selfpairs import self_capsule_pairs
    from dvmc.components import closest_segment_params

    body = BodyModel.fitted()
    a0, a1, r = body.world_capsules(q, model.base_position, model.base_yaw)
    gaps = []
    for i, j in self_capsule_pairs(body.names):
        t, s = closest_segment_params(a0[i], a1[i], a0[j], a1[j])
        w = a0[i] + t * (a1[i] - a0[i]) - a0[j] - s * (a1[j] - a0[j])
        gaps.append(float(np.linalg.norm(w)) - r[i] - r[j])
    return min(gaps)


def test_the_elbow_stop_keeps_a_tool_pulled_in_off_the_own_shoulder() -> None:
    """A tool pointing down, pulled toward the robot's own base along the table (a yield's or
    a hand's push): while the elbow is within its default range the fitted wrist never enters
    the shoulder's capsules; folded past the stop it does (the stop is what holds it)."""
    from dvmc.robot import ELBOW_RANGE_RAD

    model = UR5Model((0.0, 0.0, 0.0), 0.0)
    q = Q_HOME.copy()
    inside, beyond = [], []
    for reach in np.linspace(0.36, 0.18, 19):
        for z in (0.013, 0.04, 0.07):
            q = model.inverse_kinematics(np.array([reach, 0.0, z]), q)
            (inside if q[2] <= ELBOW_RANGE_RAD[1] else beyond).append(_self_gap(model, q))
    assert len(inside) > 20 and min(inside) > 0.0
    assert beyond and min(beyond) < 0.0


def _fold_onto_the_forearm(model: UR5Model) -> np.ndarray:
    """A pose (wrist 1 bent back) with the gripper 1 cm inside the forearm keep-out's margin."""
    from dvmc.body.selfpairs import forearm_clearance_geometry

    geo = forearm_clearance_geometry(model)
    d = model.create_data()
    q = Q_HOME.copy()
    for w1 in np.linspace(Q_HOME[3], Q_HOME[3] + 1.6, 400):
        q[3] = w1
        if _row_clearance(geo, model.body_points(d, q)) < 0.0:
            return q
    raise AssertionError("no folded pose found")


def test_the_forearm_keep_out_torque_is_minus_the_energy_gradient() -> None:
    """On the robot the forearm keep-out's forces (on wrist 3's two tool-axis points and the
    forearm's two axis points) give the joint torque ``-∂E/∂q`` of its energy
    ``k (R - d)² / 2``, and no torque on the joints before the forearm (an internal pair)."""
    from dvmc.body.selfpairs import forearm_clearance_geometry
    from dvmc.components import SegmentPairKeepOut

    model = UR5Model()
    q = _fold_onto_the_forearm(model)
    keep = SegmentKeepOut(shoulder_margin=None)
    sp = _kernel_params(ControllerParams(self_clearance=keep), model)
    sp[K.SP_SELF_K] = 0.0                       # the forearm keep-out alone
    geo = forearm_clearance_geometry(model)
    pair = SegmentPairKeepOut(keep.stiffness, geo.radii + keep.forearm_margin)
    d = model.create_data()

    def energy(qq: np.ndarray) -> float:
        P = model.body_points(d, qq)
        tool, arm = P[11] - P[10], P[7] - P[5]
        return pair.energy(P[10] + geo.lam0 * tool, P[10] + geo.lam1 * tool,
                           P[5] + geo.mu0 * arm, P[5] + geo.mu1 * arm)

    kin = model.kinematics(d, q)
    F = np.zeros((K.N_POINTS, 3))
    acted, _ = K._pair_clearances(np.ascontiguousarray(kin.points), sp, F, np.zeros(3))
    assert acted
    J = model.point_jacobians(kin)                 # (12, 3, 6)
    tau = np.einsum("pij,pi->j", J, F)
    h = 1e-7
    grad = np.array([(energy(q + h * e) - energy(q - h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(tau, -grad, atol=1e-5 * max(1.0, np.abs(grad).max()))
    np.testing.assert_allclose(tau[:3], 0.0, atol=1e-9)
    assert np.abs(tau[3:]).max() > 0.1


def test_the_scenario_keys_set_the_shoulder_keep_out() -> None:
    from dvmc.sim.scenario import scenario_from_dict

    base = {"id": 1, "base": [-0.5, 0.0, 0.0]}
    sc = scenario_from_dict({"robot": [
        {**base, "self_clearance_shoulder_margin": 0.05},
        {"id": 2, "base": [0.5, 0.0, 0.0], "self_clearance_shoulder": False}]})
    assert sc.robots[0].params.self_clearance == SegmentKeepOut(shoulder_margin=0.05)
    assert sc.robots[1].params.self_clearance == SegmentKeepOut(shoulder_margin=None)
    assert scenario_from_dict({"profile": "paper"}).robots[0].params.self_clearance is None
    with pytest.raises(ConfigError) as e:
        scenario_from_dict({"robot": [{**base, "self_clearance_shoulder": False,
                                       "self_clearance_shoulder_margin": 0.05}]})
    assert e.value.field == "robot[0].self_clearance_shoulder_margin"
    with pytest.raises(ConfigError) as e:
        scenario_from_dict({"robot": [{**base, "self_clearance": False,
                                       "self_clearance_shoulder": True}]})
    assert e.value.field == "robot[0].self_clearance_shoulder"


def test_the_scenario_keys_set_the_forearm_keep_out(tmp_path) -> None:
    from dvmc.sim.scenario import load_scenario, scenario_from_dict
    from dvmc.sim.scenario.write import scenario_to_toml

    base = {"id": 1, "base": [-0.5, 0.0, 0.0]}
    sc = scenario_from_dict({"robot": [
        {**base, "self_clearance_forearm_margin": 0.005},
        {"id": 2, "base": [0.5, 0.0, 0.0], "self_clearance_forearm": False}]})
    assert sc.robots[0].params.self_clearance == SegmentKeepOut(forearm_margin=0.005)
    assert sc.robots[1].params.self_clearance == SegmentKeepOut(forearm_margin=None)
    assert scenario_from_dict({}).robots[0].params.self_clearance.forearm_margin == 0.01
    paper = scenario_from_dict({"profile": "paper", "robot": [
        {**base, "self_clearance_forearm": True}]})
    assert paper.robots[0].params.self_clearance == SegmentKeepOut()
    p = tmp_path / "scenario.toml"
    p.write_text(scenario_to_toml(sc))
    back = load_scenario(p)
    assert [r.params.self_clearance for r in back.robots] == [
        SegmentKeepOut(forearm_margin=0.005), SegmentKeepOut(forearm_margin=None)]
    for bad, field in (({"self_clearance_forearm": False, "self_clearance_forearm_margin": 0.05},
                        "self_clearance_forearm_margin"),
                       ({"self_clearance": False, "self_clearance_forearm": True},
                        "self_clearance_forearm"),
                       ({"self_clearance": False, "self_clearance_forearm_margin": 0.01},
                        "self_clearance_forearm_margin"),
                       ({"self_clearance_forearm_margin": -0.01},
                        "self_clearance_forearm_margin"),
                       ({"self_clearance_forearm": "yes"}, "self_clearance_forearm")):
        with pytest.raises(ConfigError) as e:
            scenario_from_dict({"robot": [{**base, **bad}]})
        assert e.value.field == f"robot[0].{field}"


@pytest.mark.world
def test_the_forearm_keep_out_stays_zero_through_a_run_without_people() -> None:
    """Four robots picking and placing without people (grasps, carries, releases at every reach
    of layout A): the forearm's keep-out is entered at no sample."""
    from dvmc.body.selfpairs import forearm_clearance_geometry
    from dvmc.sim import World, scenario_from_dict

    sc = scenario_from_dict({"robots": 4, "humans": 0, "scenario": "A", "seed": 0,
                             "run": {"max_time_s": 30.0}})
    res = World(sc).run()
    status = list(res.series["status_names"])
    assert np.any(res.series["status"] == status.index("grasping"))
    model = UR5Model()
    R = _kernel_params(ControllerParams(), model)[K.SP_PK_ROWS + K.PK_ROW + K.PK_R]
    geo = forearm_clearance_geometry(model)
    assert float((_row_clearance(geo, res.series["body_points"]) + geo.radii).min()) > R
