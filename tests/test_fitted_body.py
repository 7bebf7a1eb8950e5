"""The fitted capsules as chain points, their rebuilding from body points, and the avoidance on
them (:mod:`dvmc.body.points`, :func:`dvmc.kernels.fitted_mechanism_kernel`)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from dvmc import kernels as K
from dvmc.body import HAND_RADIUS_M, BodyModel
from dvmc.body.points import (
    CONTACT_BAND_GAIN,
    CONTACT_BAND_M,
    HAND_EXEMPT_PARTS,
    HAND_FORCE_CAP,
    SURFACE_REACH_M,
    BodyParams,
    capsule_geometry,
    fitted_tables,
    foreign_geometry,
)
from dvmc.capsules import segment_distances
from dvmc.controller import (
    CAPSULE_TABLE_CLEARANCE_M,
    ControllerParams,
    Observation,
    VMController,
)
from dvmc.errors import ConfigError
from dvmc.kernels.fitted import (
    CSP_BAND,
    CSP_BAND_GAIN,
    _capsule_field,
    _capsule_table,
    band_force,
)
from dvmc.robot import Q_HOME, UR5Model

BASE, YAW = (0.3, -0.2, 0.05), 0.7


def _random_q(model: UR5Model, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(np.maximum(model.q_lower, -3.0), np.minimum(model.q_upper, 3.0))


def test_capsule_points_match_the_body_model_and_pinocchio_frames():
    body = BodyModel.fitted()
    geo = capsule_geometry(body)
    model = UR5Model(BASE, YAW)
    data = model.create_data()
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = _random_q(model, rng)
        E = model.capsule_points(data, q, geo)
        a0, a1, _ = body.world_capsules(q, BASE, YAW)
        assert np.abs(E[0::2] - a0).max() < 1e-12
        assert np.abs(E[1::2] - a1).max() < 1e-12
        # the same ends from the placed model's own frames (base folded into joint 1)
        pin.framesForwardKinematics(model.model, data, q)
        for c, name in enumerate(body.frames):
            f = model.model.getFrameId(name)
            M = data.oMf[f]
            if model.model.frames[f].parentJoint == 0:   # base_link: the world's base pose
                M = pin.SE3(model.base_placement[:3, :3], model.base_placement[:3, 3]) * M
            assert np.abs(M.act(body.p0[c]) - E[2 * c]).max() < 1e-12
            assert np.abs(M.act(body.p1[c]) - E[2 * c + 1]).max() < 1e-12


def test_foreign_capsules_rebuilt_from_the_body_points():
    fgeo, frad = foreign_geometry()
    geo, radii = capsule_geometry(), BodyModel.fitted().radii
    names = BodyModel.fitted().names
    rng = np.random.default_rng(4)
    for tool in (0.10, 0.0, 0.2):
        model = UR5Model(BASE, YAW, tool_length=tool)
        data = model.create_data()
        for _ in range(10):
            q = _random_q(model, rng)
            P = model.body_points(data, q)
            B = np.empty((len(fgeo), 3))
            K.foreign_capsules_kernel(P, fgeo, B)
            assert np.abs(B - model.capsule_points(data, q, fgeo)).max() < 1e-9
            # the two spheres hold their capsules at every turn of their frame
            E = model.capsule_points(data, q, geo)
            for c, n in enumerate(names):
                if n in ("base", "wrist_3"):
                    assert frad[c] > radii[c]
                    s = np.linspace(0, 1, 21)[:, None]
                    axis = E[2 * c] + s * (E[2 * c + 1] - E[2 * c])
                    d = np.linalg.norm(axis - B[2 * c], axis=1)
                    assert d.max() + radii[c] <= frad[c] + 1e-12
                else:
                    assert frad[c] == radii[c]
                    assert np.abs(B[2 * c:2 * c + 2] - E[2 * c:2 * c + 2]).max() < 1e-9


def test_every_capsule_surface_lies_within_the_reach_of_a_body_point():
    body = BodyModel.fitted()
    geo = capsule_geometry(body)
    model = UR5Model()
    data = model.create_data()
    rng = np.random.default_rng(5)
    s = np.linspace(0.0, 1.0, 101)[:, None]
    worst = 0.0
    for _ in range(100):
        q = rng.uniform(model.q_lower, model.q_upper)
        E = model.capsule_points(data, q, geo)
        P = model.body_points(data, q)
        for c in range(body.n):
            axis = E[2 * c] + s * (E[2 * c + 1] - E[2 * c])
            near = np.linalg.norm(axis[:, None] - P[None], axis=-1).min(axis=1)
            worst = max(worst, near.max() + body.radii[c])
    assert 0.15 < worst <= SURFACE_REACH_M


@pytest.mark.parametrize("kw", [{"figures": "mesh"}, {"avoidance": "x"}, {"sigma_scale": 0},
                                {"sigma_scale": "a"}, {"hand_sigma_scale": 11.0},
                                {"sigma_scale": True}])
def test_body_params_refuse_bad_values(kw):
    with pytest.raises(ConfigError, match="body"):
        BodyParams(**kw)


def test_gap_force_is_minus_the_energy_slope():
    k, sig = -900.0, 0.073
    for g in (-0.02, 0.0, 0.03, 0.073, 0.1, 0.2, 0.4):
        h = 1e-7
        slope = (K.gap_energy(g + h, k, sig) - K.gap_energy(g - h, k, sig)) / (2 * h)
        assert K.gap_force(g, k, sig) == pytest.approx(slope, rel=1e-6, abs=1e-9)
    # at and below σ the peak |f_max| = |k| σ e^{-1/2}
    assert K.gap_force(-0.01, k, sig) == pytest.approx(k * sig * np.exp(-0.5), rel=1e-12)


# ------------------------------------------------------------------ the avoidance kernel
def _controller(table_z: float = -2.0, base=BASE, yaw=YAW, q=None, scale: float = 1.0,
                hand_scale: float | None = None, **hand_rules):
    model = UR5Model(base, yaw)
    params = ControllerParams(table_z=table_z)
    ctrl = VMController(model, Q_HOME if q is None else q, params,
                        body=BodyParams.fitted(scale, hand_scale, **hand_rules))
    return model, params, ctrl


def _scene(seed: int, **hand_rules):
    """A robot, a second robot close by (its body points) and two hands."""
    rng = np.random.default_rng(seed)
    q = Q_HOME + rng.normal(0, 0.3, 6)
    model, params, ctrl = _controller(q=q, **hand_rules)
    other = UR5Model((BASE[0] + 0.55, BASE[1] + 0.2, BASE[2]), YAW + 2.6)
    q2 = Q_HOME + rng.normal(0, 0.3, 6)
    Q = other.body_points(other.create_data(), q2)
    tool = model.body_points(model.create_data(), q)[11]
    hands = tool + rng.normal(0, 0.12, (2, 21, 3))
    return model, params, ctrl, other, q2, Q, hands


def _reference_forces(E, radii, B, rb, hands, params, scale, csp, hand_scale=None,
                      exempt=HAND_EXEMPT_PARTS, cap=None):
    """NumPy reference of the capsule springs: forces on the ends (2C, 3); no hand springs on
    the capsules ``exempt``, one hand's springs scaled to a summed magnitude of at most
    ``cap |f_max|`` (a prioritised robot's, :data:`HAND_FORCE_CAP`; None: unbounded)."""
    FE = np.zeros_like(E)
    n_c = len(radii)

    def closest(a0, a1, b0, b1):
        d1, d2, r = a1 - a0, b1 - b0, a0 - b0
        a, e, f, c, b = d1 @ d1, d2 @ d2, d2 @ r, d1 @ r, d1 @ d2
        if a <= 1e-12 and e <= 1e-12:   # points (the palm, the foreign spheres)
            return 0.0, 0.0
        if a <= 1e-12:
            return 0.0, np.clip(f / e, 0, 1)
        if e <= 1e-12:
            return np.clip(-c / a, 0, 1), 0.0
        den = a * e - b * b
        s = np.clip((b * f - c * e) / den, 0, 1) if den > 1e-12 else 0.0
        t = (b * s + f) / e
        if t < 0:
            return np.clip(-c / a, 0, 1), 0.0
        if t > 1:
            return np.clip((b - c) / a, 0, 1), 1.0
        return s, t

    def force(g, k, sig):
        rho = max(g, sig)
        return k * rho * np.exp(-0.5 * rho * rho / sig ** 2)

    def band(g, f_peak):   # the contact band's barrier, repulsive (negative along y - x)
        b, gain = csp[CSP_BAND], csp[CSP_BAND_GAIN]
        return -gain * abs(f_peak) * (b - g) / b if g < b else 0.0

    k_r, s_r = params.robot_avoidance.stiffness / scale, params.robot_avoidance.sigma * scale
    peak_r = abs(k_r) * s_r * np.exp(-0.5)
    for a in range(n_c):
        for b in range(len(B) // 2):
            s, t = closest(E[2 * a], E[2 * a + 1], B[2 * b], B[2 * b + 1])
            x = E[2 * a] + s * (E[2 * a + 1] - E[2 * a])
            y = B[2 * b] + t * (B[2 * b + 1] - B[2 * b])
            d = np.linalg.norm(y - x)
            g = d - radii[a] - rb[b % n_c]
            if g > csp[K.CSP_CUT_ROB]:
                continue
            f = (force(g, k_r, s_r) + band(g, peak_r)) * (y - x) / d
            FE[2 * a] += (1 - s) * f
            FE[2 * a + 1] += s * f
    hs = scale if hand_scale is None else hand_scale
    k_h, s_h = params.human_avoidance.stiffness / hs, params.human_avoidance.sigma * hs
    names = BodyModel.fitted().names
    for h in range(len(hands)):
        springs = []   # (capsule, s, force)
        for a in range(n_c):
            if names[a] in exempt:
                continue
            a0, a1 = E[2 * a], E[2 * a + 1]
            dd = a1 - a0
            s = (np.clip((hands[h] - a0) @ dd / (dd @ dd), 0, 1) if dd @ dd > 1e-18
                 else np.zeros(len(hands[h])))
            x = a0 + s[:, None] * dd
            dist = np.linalg.norm(hands[h] - x, axis=1)
            m = int(np.argmin(dist))
            g = dist[m] - radii[a] - HAND_RADIUS_M
            if g > csp[K.CSP_CUT_HUM]:
                continue
            springs.append((a, s[m], force(g, k_h, s_h) * (hands[h, m] - x[m]) / dist[m]))
        total = sum(np.linalg.norm(f) for _, _, f in springs)
        bound = np.inf if cap is None else cap * abs(params.human_avoidance.f_max)
        lam = min(1.0, bound / total) if total > 0 else 1.0
        for a, s, f in springs:
            FE[2 * a] += (1 - s) * lam * f
            FE[2 * a + 1] += s * lam * f
    return FE


def _end_jacobians(model: UR5Model, q: np.ndarray, geo: np.ndarray, E: np.ndarray):
    data = model.create_data()
    J = pin.computeJointJacobians(model.model, data, q)
    out = np.zeros((len(E), 3, 6))
    for i, (j, p) in enumerate(zip(geo[:, 0].astype(int), E, strict=True)):
        for k in range(j):
            out[i, :, k] = J[:3, k] + np.cross(J[3:, k], p)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_capsule_springs_match_the_numpy_reference(seed):
    model, params, ctrl, other, q2, Q, hands = _scene(seed)
    geo, radii, fgeo, frad, _ = fitted_tables()
    obs = Observation(q_measured=ctrl.virtual.q, robot_points=Q, hands=hands, goal_active=False)
    tau = ctrl.torque(obs, 0.0)
    ends = ctrl.capsule_ends
    tau0 = ctrl.torque(Observation(q_measured=ctrl.virtual.q, goal_active=False), 0.0)
    n_e = len(geo)
    E = model.capsule_points(model.create_data(), ctrl.virtual.q, geo)
    assert np.abs(ends[:n_e] - E).max() < 1e-12
    B = other.capsule_points(other.create_data(), q2, fgeo)
    FE = _reference_forces(E, radii, B, frad, hands, params, 1.0, ctrl._csp)
    assert np.abs(FE).max() > 1.0   # the scene has springs that act
    assert np.abs(ends[n_e:] - FE).max() < 1e-9
    Je = _end_jacobians(model, ctrl.virtual.q, geo, E)
    tau_ref = np.einsum("iak,ia->k", Je, FE)
    assert np.abs((tau - tau0) - tau_ref).max() < 1e-9


def test_capsule_springs_are_minus_the_energy_gradient():
    # unbounded hand springs are a potential field (the bound scales them by a factor that
    # depends on q); the exempt capsules carry none
    model, params, ctrl, other, q2, Q, hands = _scene(7, hand_force_cap=None)
    acted = ~np.isin(BodyModel.fitted().names, HAND_EXEMPT_PARTS)
    geo, radii, fgeo, frad, _ = fitted_tables()
    B = other.capsule_points(other.create_data(), q2, fgeo)
    data = model.create_data()
    kr, sr = params.robot_avoidance.stiffness, params.robot_avoidance.sigma
    kh, sh = params.human_avoidance.stiffness, params.human_avoidance.sigma

    def energy(q):
        E = model.capsule_points(data, q, geo)
        g = (segment_distances(E[0::2][:, None], E[1::2][:, None], B[0::2][None],
                               B[1::2][None]) - radii[:, None] - frad[None])
        cut = ctrl._csp
        u = sum(K.gap_energy(x, kr, sr) for x in g.ravel() if x <= cut[K.CSP_CUT_ROB])
        # the contact band's barrier: U_b = gain f_peak (b - g)² / 2b below b
        b, gain, f_peak = cut[CSP_BAND], cut[CSP_BAND_GAIN], abs(kr) * sr * np.exp(-0.5)
        u += sum(gain * f_peak * (b - x) ** 2 / (2 * b) for x in g.ravel() if x < b)
        for h in hands:
            gh = (segment_distances(E[0::2][:, None], E[1::2][:, None], h[None], h[None])
                  - radii[:, None] - HAND_RADIUS_M).min(axis=1)[acted]
            u += sum(K.gap_energy(x, kh, sh) for x in gh if x <= cut[K.CSP_CUT_HUM])
        return u

    q = ctrl.virtual.q.copy()
    obs = Observation(q_measured=q, robot_points=Q, hands=hands, goal_active=False)
    tau = ctrl.torque(obs, 0.0) - ctrl.torque(Observation(q_measured=q, goal_active=False), 0.0)
    h = 1e-6
    grad = np.array([(energy(q + h * e) - energy(q - h * e)) / (2 * h) for e in np.eye(6)])
    assert np.abs(tau).max() > 1.0
    assert np.abs(tau + grad).max() < 1e-5 * max(1.0, np.abs(tau).max())


@pytest.mark.parametrize("lift", [0.004, -0.004])
def test_capsule_table_barrier_matches_the_reference(lift):
    # the upper arm near the table: put the table just under (lift > 0) its lowest judged
    # capsule, or so that the capsule is inside the clearance (the contact band)
    model, params, ctrl = _controller()
    geo, radii, _, _, mask = fitted_tables()
    E = model.capsule_points(model.create_data(), ctrl.virtual.q, geo)
    bottoms = E[:, 2] - np.repeat(radii, 2)
    judged = np.repeat(mask.astype(bool), 2)
    z_tab = bottoms[judged].min() - CAPSULE_TABLE_CLEARANCE_M - lift
    model, params, ctrl = _controller(table_z=z_tab)
    ctrl.torque(Observation(q_measured=ctrl.virtual.q, goal_active=False), 0.0)
    FE = ctrl.capsule_ends[len(geo):]
    h = bottoms - z_tab - CAPSULE_TABLE_CLEARANCE_M
    sig = params.table.sigma
    r = np.maximum(h, 0) / sig + 1
    g = h + CAPSULE_TABLE_CLEARANCE_M   # the contact gap (the band's barrier below 10 mm)
    fb = np.where(g < CONTACT_BAND_M,
                  CONTACT_BAND_GAIN * params.table.f_max * (CONTACT_BAND_M - g) / CONTACT_BAND_M,
                  0.0)
    ref = np.where(judged & (h < 6 * sig),
                   params.table.f_max * r * np.exp(0.5 - 0.5 * r * r) + fb, 0.0)
    assert ref.max() > (10.0 if lift > 0 else params.table.f_max)
    assert np.abs(FE[:, 2] - ref).max() < 1e-9
    assert np.abs(FE[:, :2]).max() == 0.0


def test_sigma_scale_keeps_the_peak_force():
    model, params, ctrl, other, q2, Q, hands = _scene(1)
    geo, radii, fgeo, frad, _ = fitted_tables()
    _, _, ctrl2 = _controller(q=ctrl.virtual.q, scale=0.5, hand_scale=0.8)
    ctrl2.torque(Observation(q_measured=ctrl2.virtual.q, robot_points=Q, hands=hands,
                             goal_active=False), 0.0)
    E = model.capsule_points(model.create_data(), ctrl.virtual.q, geo)
    B = other.capsule_points(other.create_data(), q2, fgeo)
    FE = _reference_forces(E, radii, B, frad, hands, params, 0.5, ctrl2._csp, 0.8)
    assert np.abs(ctrl2.capsule_ends[len(geo):] - FE).max() < 1e-9


# ------------------------------------------------------------------ the hand rules
def _hand_forces(ctrl, model, hands, prioritised=True):
    """Per capsule (C, 3): the hand springs' force on it (the table far; another robot out of
    reach of every spring, the robot ``prioritised`` or not: robot springs off, or on)."""
    other = UR5Model((BASE[0] + 3.0, BASE[1], BASE[2]), 0.0)
    Q = other.body_points(other.create_data(), Q_HOME)
    ctrl.torque(Observation(q_measured=ctrl.virtual.q, robot_points=Q, hands=hands,
                            goal_active=False, robot_avoidance_active=not prioritised), 0.0)
    n_e = len(fitted_tables()[0])
    FE = ctrl.capsule_ends[n_e:]
    return FE[0::2] + FE[1::2]


def _hand_at_the_shoulder(model):
    """A hand 0.15 m beside the shoulder, within reach of every capsule of the arm."""
    P = model.body_points(model.create_data(), Q_HOME)
    rng = np.random.default_rng(3)
    return P[1] + np.array([0.0, 0.0, 0.25]) + rng.normal(0, 0.03, (1, 21, 3))


def test_the_exempt_capsules_feel_no_hand_and_the_rest_the_unbounded_springs():
    model, params, free = _controller(hand_exempt_parts=(), hand_force_cap=None)
    _, _, ctrl = _controller(hand_force_cap=None)
    hands = _hand_at_the_shoulder(model)
    f_all, f = _hand_forces(free, model, hands), _hand_forces(ctrl, model, hands)
    exempt = np.isin(BodyModel.fitted().names, HAND_EXEMPT_PARTS)
    assert exempt.sum() == 3 and np.linalg.norm(f_all[exempt], axis=1).min() > 1.0
    assert np.abs(f[exempt]).max() == 0.0
    # the other capsules' springs are those of the unrestricted model, bit for bit
    assert np.array_equal(f[~exempt], f_all[~exempt])
    # and the reference without the rules is the kernel without them
    geo, radii, _, _, _ = fitted_tables()
    E = model.capsule_points(model.create_data(), free.virtual.q, geo)
    FE = _reference_forces(E, radii, np.zeros((0, 3)), radii, hands, params, 1.0, free._csp,
                           exempt=(), cap=None)
    assert np.abs(free.capsule_ends[len(geo):] - FE).max() < 1e-9


@pytest.mark.parametrize("cap", [0.5, 1.0, 2.0])
def test_one_hands_summed_force_is_bounded_by_the_cap(cap):
    model, params, ctrl = _controller(hand_force_cap=cap)
    _, _, free = _controller(hand_force_cap=None)
    hands = _hand_at_the_shoulder(model)
    f, f_free = _hand_forces(ctrl, model, hands), _hand_forces(free, model, hands)
    bound = cap * abs(params.human_avoidance.f_max)
    total = np.linalg.norm(f_free, axis=1).sum()
    assert total > bound    # the bound binds: the springs add up to more
    # the closed form: every spring scaled by λ = bound / Σ‖f‖, the sum equal to the bound
    lam = bound / total
    assert np.linalg.norm(f, axis=1).sum() == pytest.approx(bound, rel=1e-12)
    assert np.abs(f - lam * f_free).max() < 1e-12 * total
    # a robot that is not prioritised (its robot springs on) has its hand springs unbounded
    assert np.array_equal(_hand_forces(ctrl, model, hands, prioritised=False), f_free)
    # and so has one with no other robot about (nothing to be pushed into)
    ctrl.torque(Observation(q_measured=ctrl.virtual.q, hands=hands, goal_active=False,
                            robot_avoidance_active=False), 0.0)
    FE = ctrl.capsule_ends[len(fitted_tables()[0]):]
    assert np.array_equal(FE[0::2] + FE[1::2], f_free)


def test_the_cap_scales_each_hand_on_its_own():
    cap = 2.0
    model, params, ctrl = _controller(hand_force_cap=cap)
    near = _hand_at_the_shoulder(model)
    far = near + np.array([0.0, 0.0, 0.75])       # a hand whose springs stay below the bound
    _, _, free = _controller(hand_force_cap=None)
    f_far = _hand_forces(free, model, far)
    bound = cap * abs(params.human_avoidance.f_max)
    assert 0.1 < np.linalg.norm(f_far, axis=1).sum() < bound
    f_near = _hand_forces(free, model, near)
    both = _hand_forces(ctrl, model, np.concatenate([near, far]))
    lam = bound / np.linalg.norm(f_near, axis=1).sum()
    assert np.abs(both - (lam * f_near + f_far)).max() < 1e-9
    geo, radii, _, _, _ = fitted_tables()
    E = model.capsule_points(model.create_data(), ctrl.virtual.q, geo)
    FE = _reference_forces(E, radii, np.zeros((0, 3)), radii, np.concatenate([near, far]),
                           params, 1.0, ctrl._csp, cap=cap)   # (as _hand_forces left it)
    assert np.abs(ctrl.capsule_ends[len(geo):] - FE).max() < 1e-9


@pytest.mark.parametrize("kw", [{"hand_exempt_parts": ("elbow",)},
                                {"hand_exempt_parts": "base"},
                                {"hand_force_cap": 0.0}, {"hand_force_cap": -1.0},
                                {"hand_force_cap": "a"}, {"hand_force_cap": 101.0}])
def test_body_params_refuse_bad_hand_rules(kw):
    with pytest.raises(ConfigError, match=r"body\.hand_"):
        BodyParams(**kw)


def test_the_hand_rules_are_read_from_a_scenario_file(tmp_path):
    from dvmc.sim import load_scenario
    f = tmp_path / "s.toml"
    f.write_text('robots = 1\n[body]\nhand_exempt_parts = ["base"]\nhand_force_cap = 1.5\n')
    sc = load_scenario(f)
    body = sc.body
    assert body.hand_exempt_parts == ("base",) and body.hand_force_cap == 1.5
    assert body.hand_exempt_mask == 1
    # and written back to a scenario file that reads to the same rules
    from dvmc.sim.scenario.write import scenario_to_toml
    back = tmp_path / "back.toml"
    back.write_text(scenario_to_toml(sc))
    assert load_scenario(back).body == body
    assert BodyParams().hand_exempt_mask == 0b111
    assert BodyParams().hand_force_cap == HAND_FORCE_CAP == 1.0


def test_the_cutoffs_are_where_the_spring_is_below_the_threshold():
    from dvmc.neighbourhood import FORCE_THRESHOLD_N
    _, params, ctrl = _controller(scale=0.5)
    csp, sp = ctrl._csp, ctrl._sp_fit
    for i_cut, k, sig in ((K.CSP_CUT_ROB, sp[K.SP_ROB_K], sp[K.SP_ROB_SIGMA]),
                          (K.CSP_CUT_SAFE, sp[K.SP_SAFE_K], sp[K.SP_SAFE_SIGMA]),
                          (K.CSP_CUT_HUM, csp[K.CSP_HUM_K], csp[K.CSP_HUM_SIGMA])):
        cut = csp[i_cut]
        assert cut > sig
        assert abs(K.gap_force(cut, k, sig)) == pytest.approx(FORCE_THRESHOLD_N, rel=1e-6)
    assert sp[K.SP_ROB_SIGMA] == pytest.approx(0.5 * params.robot_avoidance.sigma)
    assert sp[K.SP_SAFE_SIGMA] == pytest.approx(0.5 * params.priority_safety.sigma)
    ctrl = VMController(UR5Model(), Q_HOME, body=BodyParams.fitted(0.3, 1.0, 2.0))
    sp = ctrl._sp_fit
    assert sp[K.SP_ROB_SIGMA] == pytest.approx(0.3 * params.robot_avoidance.sigma)
    assert sp[K.SP_SAFE_SIGMA] == pytest.approx(2.0 * params.priority_safety.sigma)
    assert sp[K.SP_SAFE_K] == pytest.approx(params.priority_safety.stiffness / 2.0)
    assert ctrl._csp[K.CSP_HUM_SIGMA] == pytest.approx(params.human_avoidance.sigma)


def test_the_default_controller_avoids_on_the_fitted_capsules_and_points_is_a_choice():
    ctrl = VMController(UR5Model(), Q_HOME)
    assert ctrl.body == BodyParams() == BodyParams.fitted() and ctrl.body.fitted_avoidance
    assert (ctrl.body.sigma_scale, ctrl.body.hand_sigma_scale) == (0.3, 1.0)
    ctrl.torque(Observation(q_measured=Q_HOME), 0.0)
    assert ctrl.capsule_ends is not None
    ctrl = VMController(UR5Model(), Q_HOME, body=BodyParams.points())
    assert not ctrl.body.fitted_avoidance and not ctrl.body.fitted_figures
    ctrl.torque(Observation(q_measured=Q_HOME), 0.0)
    assert ctrl.capsule_ends is None
    with pytest.raises(ConfigError, match="body"):
        VMController(UR5Model(), Q_HOME, body="fitted")


# ------------------------------------------------------------------ the contact band
def test_band_force_is_linear_in_the_depth_inside_the_band():
    f_peak, b, gain = -40.0, 0.01, 4.0
    assert band_force(b, f_peak, b, gain) == 0.0
    assert band_force(0.02, f_peak, b, gain) == 0.0
    assert band_force(0.0, f_peak, b, gain) == pytest.approx(160.0)
    assert band_force(0.0025, f_peak, b, gain) == pytest.approx(4.0 * 40.0 * 0.75)
    assert band_force(-0.005, f_peak, b, gain) == pytest.approx(240.0)
    assert band_force(0.0, f_peak, b, 0.0) == 0.0
    assert band_force(0.0, f_peak, 0.0, gain) == 0.0


@pytest.mark.parametrize("gap", [0.004, 0.012, -0.002])
def test_a_robot_pair_in_the_band_pushes_with_the_peak_plus_the_band(gap):
    # two spheres (zero-length capsules) on the x axis, surface gap ``gap``
    k, sig, b, gain = -3000.0, 0.022, 0.01, 4.0
    r_a, r_b = 0.06, 0.05
    E = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    B = np.array([[r_a + r_b + gap, 0.0, 0.0]] * 2)
    FE, g = np.zeros((2, 3)), np.zeros(3)
    tot = _capsule_field(E, np.array([r_a]), B, np.array([r_b]), k, sig, 0.1, b, gain, True,
                         FE, g, E, 0.0, 0.0, 0.0, 0.0)
    f_peak = abs(k) * sig * np.exp(-0.5)
    expect = abs(K.gap_force(gap, k, sig)) + (gain * f_peak * (b - gap) / b if gap < b else 0)
    if gap < sig:
        assert abs(K.gap_force(gap, k, sig)) == pytest.approx(f_peak)
    assert FE.sum(axis=0) == pytest.approx([-expect, 0.0, 0.0])
    assert g == pytest.approx([-expect, 0.0, 0.0])
    assert tot == pytest.approx(expect)


def test_the_table_band_adds_to_the_barrier_peak_below_the_clearance():
    sp = np.zeros(K.SP_SIZE)
    sp[K.SP_TABLE_FMAX], sp[K.SP_TABLE_SIGMA], sp[K.SP_TABLE_Z] = 150.0, 0.005, 0.0
    clear, b, gain, r = 0.01, 0.01, 4.0, 0.05
    for gc in (0.015, 0.01, 0.006, 0.0, -0.003):   # the contact gap of the capsule's bottom
        E = np.array([[0.0, 0.0, r + gc], [0.2, 0.0, r + gc]])
        FE, g = np.zeros((2, 3)), np.zeros(3)
        acted, tot = _capsule_table(E, np.array([r]), np.array([1.0]), sp, clear, b, gain, FE,
                                    g)
        rr = max(gc - clear, 0.0) / 0.005 + 1.0
        fz = 150.0 * rr * np.exp(0.5 - 0.5 * rr * rr) + max(0.0, gain * 150.0 * (b - gc) / b)
        assert acted
        assert FE[:, 2] == pytest.approx([fz, fz])
        assert tot == pytest.approx(2 * fz)


def test_the_contact_band_is_a_body_parameter():
    ctrl = VMController(UR5Model(), Q_HOME)
    assert ctrl._csp[CSP_BAND] == CONTACT_BAND_M == 0.01
    assert ctrl._csp[CSP_BAND_GAIN] == CONTACT_BAND_GAIN == 4.0
    off = VMController(UR5Model(), Q_HOME, body=BodyParams(band_gain=0.0))
    assert off._csp[CSP_BAND_GAIN] == 0.0
    with pytest.raises(ConfigError, match="band_gain"):
        BodyParams(band_gain=-1.0)
    with pytest.raises(ConfigError, match="contact_band"):
        BodyParams(contact_band=0.5)
