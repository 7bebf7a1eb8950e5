"""Compiled kernels of the fitted body model of :mod:`dvmc.body` (numba): the capsule ends as
points of the kinematic chain, another robot's capsules rebuilt from its 12 body points, and
:func:`fitted_mechanism_kernel`, the mechanism of :func:`dvmc.kernels.mechanism_kernel` with the
avoidance springs on the fitted capsules' surface gaps (checked against a NumPy reference and
finite differences of the energy in ``tests/test_fitted_body.py``).

A capsule end is ``a = H_j · o`` (j = 0: the base placement, 1..6: ``oMi[j]``); a force ``f`` at
a capsule's closest point ``(1 - s) a_0 + s a_1`` acts on the two ends as ``(1 - s) f`` and
``s f`` (the closest point's Jacobian is that interpolation of the ends'), and the joint torque
of the ends' forces is ``Σ_i J_iᵀ f_i`` (:func:`_ends_torque`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from dvmc.kernels import (  # the core kernel's helpers and constants
    _B,
    _EPS,
    _F,
    _I,
    _R1,
    _R2,
    _R3,
    _W1,
    _W2,
    G_HUMAN,
    G_ROBOT,
    G_SAFETY,
    G_TABLE,
    N_GROUPS,
    N_POINTS,
    ROBOT_FULL,
    ROBOT_OFF,
    ROBOT_SAFETY,
    ROW_FORCES,
    ROW_GROUPS,
    ROW_POINTS,
    SP_RHO_COMPONENTS,
    SP_ROB_K,
    SP_ROB_SIGMA,
    SP_SAFE_K,
    SP_SAFE_SIGMA,
    SP_TABLE_FMAX,
    SP_TABLE_SIGMA,
    SP_TABLE_Z,
    TABLE_STOP_BIT,
    _frame_points,
    _joint_torque,
    _mechanism_start,
    _points_hands,
    _rho,
    _self_springs,
    _stack_frames,
    _table_section,
)

#: the capsule parameter vector ``csp`` of :func:`fitted_mechanism_kernel`
(CSP_KP_RADIUS, CSP_HUM_K, CSP_HUM_SIGMA, CSP_TABLE_CLEAR, CSP_CUT_ROB, CSP_CUT_SAFE,
 CSP_CUT_HUM, CSP_HUM_EXEMPT, CSP_HUM_CAP, CSP_BAND, CSP_BAND_GAIN, CSP_CLOSE_C0, CSP_CLOSE_R,
 CSP_CLOSE_FMAX, CSP_CLOSE_FREE) = range(15)
CSP_SIZE = 15
#: body point offsets the rebuilding of another robot's frames reads (dvmc.robot's defaults)
_SHOULDER_Z = 0.089159
_FOREARM_P5 = 0.10
_FLANGE_P10 = 0.04


@njit(types.void(_R2, _R2, _R2, _R2, _R2, _R2, _R2, _R2, _W2), cache=True)
def frame_points_kernel(H0, H1, H2, H3, H4, H5, H6, geo, P):
    """Points fixed in joint frames into ``P`` (N, 3): ``P[i] = H_j · o_i`` for the rows
    ``[j, o_i]`` of ``geo`` (N, ≥4), ``H0`` the base placement and ``H1..H6`` ``oMi[1..6]``
    (the fitted capsules' ends, :func:`dvmc.body.points.capsule_geometry`)."""
    _frame_points(_stack_frames(H0, H1, H2, H3, H4, H5, H6), geo, P)


@njit(cache=True)
def _unit(x, y, z):
    n = math.sqrt(x * x + y * y + z * z)
    if n < _EPS:
        return 0.0, 0.0, 0.0
    return x / n, y / n, z / n


@njit(cache=True)
def _set_frame(H, xa, ya, za, o):
    """``H`` ← the frame of axes ``xa, ya, za`` (3-tuples) at origin ``o``."""
    for a in range(3):
        H[a, 0] = xa[a]
        H[a, 1] = ya[a]
        H[a, 2] = za[a]
        H[a, 3] = o[a]
    H[3, 0] = H[3, 1] = H[3, 2] = 0.0
    H[3, 3] = 1.0


@njit(cache=True)
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def _frames_from_points(p, Hs):
    """The joint frames ``Hs[0..6]`` (7, 4, 4) of a UR5 from its 12 body points ``p`` (the
    layout of :data:`dvmc.robot.DEFAULT_BODY_POINTS`, base upright). The three lift axes are
    parallel (``y_2 = y_3 = y_4``, along ``p1 - p0``), ``z_2`` along ``p3 - p2``, ``z_3``
    along ``p6 - p5``, ``y_6 = y_5`` along ``p11 - p10`` (the tool axis), the flange
    ``o_6 = p10 - 0.04 y_6``, ``z_5 = z_4`` along ``o_6 - p9``. Not given by the points, so
    set to a fixed choice: the base's yaw (``H0`` turned as ``H1``) and wrist 3's turn about
    ``y_6`` (``x_6 = x_5``): :func:`dvmc.body.points.foreign_geometry` puts only spheres on
    those axes there."""
    zw = (0.0, 0.0, 1.0)
    y2 = _unit(p[1, 0] - p[0, 0], p[1, 1] - p[0, 1], p[1, 2] - p[0, 2])
    z2 = _unit(p[3, 0] - p[2, 0], p[3, 1] - p[2, 1], p[3, 2] - p[2, 2])
    z3 = _unit(p[6, 0] - p[5, 0], p[6, 1] - p[5, 1], p[6, 2] - p[5, 2])
    y6 = _unit(p[11, 0] - p[10, 0], p[11, 1] - p[10, 1], p[11, 2] - p[10, 2])
    o6 = (p[10, 0] - _FLANGE_P10 * y6[0], p[10, 1] - _FLANGE_P10 * y6[1],
          p[10, 2] - _FLANGE_P10 * y6[2])
    z5 = _unit(o6[0] - p[9, 0], o6[1] - p[9, 1], o6[2] - p[9, 2])
    x1 = _cross(y2, zw)
    o0 = (p[0, 0], p[0, 1], p[0, 2] - _SHOULDER_Z)
    _set_frame(Hs[0], x1, y2, zw, o0)
    _set_frame(Hs[1], x1, y2, zw, (p[0, 0], p[0, 1], p[0, 2]))
    _set_frame(Hs[2], _cross(y2, z2), y2, z2, (p[1, 0], p[1, 1], p[1, 2]))
    o3 = (p[5, 0] - _FOREARM_P5 * z3[0], p[5, 1] - _FOREARM_P5 * z3[1],
          p[5, 2] - _FOREARM_P5 * z3[2])
    _set_frame(Hs[3], _cross(y2, z3), y2, z3, o3)
    _set_frame(Hs[4], _cross(y2, z5), y2, z5, (p[8, 0], p[8, 1], p[8, 2]))
    x5 = _cross(y6, z5)
    _set_frame(Hs[5], x5, y6, z5, (p[9, 0], p[9, 1], p[9, 2]))
    _set_frame(Hs[6], x5, y6, z5, o6)


@njit(cache=True)
def _foreign_capsules(Q, fgeo, E):
    """Every other robot's capsule ends ``E`` (n·2C, 3) from its body points ``Q`` (12 n, 3)
    (:func:`_frames_from_points`, then the rows ``[j, o]`` of ``fgeo``)."""
    n_r = Q.shape[0] // N_POINTS
    m = fgeo.shape[0]
    Hs = np.empty((7, 4, 4))
    for r in range(n_r):
        _frames_from_points(Q[r * N_POINTS:(r + 1) * N_POINTS], Hs)
        _frame_points(Hs, fgeo, E[r * m:(r + 1) * m])


@njit(types.void(_R2, _R2, _W2), cache=True)
def foreign_capsules_kernel(Q, fgeo, E):
    """Other robots' capsule ends ``E`` (n·2C, 3) rebuilt from their published body points
    ``Q`` (12 n, 3) with the table ``fgeo`` (2C, 4) (:func:`dvmc.body.points.foreign_geometry`):
    the joint frames from the points (:func:`_frames_from_points`), then ``H_j · o``."""
    _foreign_capsules(Q, fgeo, E)


@njit(cache=True)
def _closest_params(a0x, a0y, a0z, d1x, d1y, d1z, b0x, b0y, b0z, d2x, d2y, d2z):
    """Parameters ``(s, t)`` of the closest points ``a0 + s d1``, ``b0 + t d2`` of two
    segments given by a start and a direction (the closed form of :func:`_segment_distance`)."""
    eps = 1e-12
    rx, ry, rz = a0x - b0x, a0y - b0y, a0z - b0z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    c = d1x * rx + d1y * ry + d1z * rz
    b = d1x * d2x + d1y * d2y + d1z * d2z
    if a <= eps and e <= eps:
        return 0.0, 0.0
    if a <= eps:
        return 0.0, min(max(f / e, 0.0), 1.0)
    if e <= eps:
        return min(max(-c / a, 0.0), 1.0), 0.0
    denom = a * e - b * b
    s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        return min(max(-c / a, 0.0), 1.0), 0.0
    if t > 1.0:
        return min(max((b - c) / a, 0.0), 1.0), 1.0
    return s, t


@njit(cache=True)
def gap_force(g, k, sig):
    """The Gaussian spring of eq. (3) on a surface gap ``g`` [m]: the force's component along
    the direction to the other body, ``k ρ exp(-ρ²/2σ²)`` with ``ρ = max(g, σ)`` (negative
    for a repulsive ``k < 0``): below ``σ`` — and in contact — it keeps its peak ``|f_max|``.
    It is ``-dU/dg`` of the energy ``U(g) = -kσ² exp(-g²/2σ²)`` (``g ≥ σ``), continued
    linearly below ``σ`` (:func:`gap_energy`)."""
    rho = g if g > sig else sig
    return k * rho * math.exp(-0.5 * rho * rho / (sig * sig))


@njit(cache=True)
def gap_energy(g, k, sig):
    """``U(g)`` of :func:`gap_force`: ``-kσ² exp(-g²/2σ²)`` for ``g ≥ σ``, else
    ``U(σ) + kσ e^{-1/2} (g - σ)`` (so ``dU/dg = kρ exp(-ρ²/2σ²)``)."""
    if g >= sig:
        return -k * sig * sig * math.exp(-0.5 * g * g / (sig * sig))
    e = math.exp(-0.5)
    return -k * sig * sig * e + k * sig * e * (g - sig)


@njit(cache=True)
def band_force(g, f_peak, band, gain):
    """The contact band's barrier on a contact gap ``g`` [m] (the gap the contacts are judged
    on): ``gain |f_peak| (band - g) / band`` for ``g < band``, else 0 — added, repulsive, to a
    bounded spring of peak ``|f_peak|``, so that inside the band the barrier grows linearly
    with the depth (``(1 + gain) |f_peak|`` at contact, ``g = 0``) and the sum of other bounded
    springs cannot hold the bodies in it (``gain ≤ 0`` or ``band ≤ 0``: off)."""
    if gain <= 0.0 or band <= 0.0 or g >= band:
        return 0.0
    return gain * abs(f_peak) * (band - g) / band


@njit(cache=True)
def closing_force(g, r_dot, c0, radius, f_max, v_free):
    """The closing damper between fitted capsules: the magnitude of the repulsive force on
    the own closest point that approaches another robot's at ``r_dot`` [m/s] (its own velocity
    along the direction to the other, ``> 0``: closing) across the surface gap ``g`` [m]:
    ``min(c(g) (r_dot - v_free), f_max)`` for ``r_dot > v_free``, with
    ``c(g) = c0 (1 - max(g, 0)/radius)`` for ``g < radius``, else 0 — the paper's unilateral
    saturating damper (eq. 4) with the gap for ``‖d‖``, the own speed for ``-ṙ`` (another
    robot's velocity is not known to it, so each robot brakes its own approach) and a free
    closing speed ``v_free`` below which it does not act."""
    if r_dot <= v_free or g >= radius:
        return 0.0
    c = c0 * (1.0 - max(g, 0.0) / radius)
    return min(c * (r_dot - v_free), f_max)


@njit(cache=True)
def _ends_velocity(J, E, v, cgeo, VE):
    """The velocities ``VE`` (n, 3) of the capsule ends ``E``: ``Σ_{k < j_i} (J_v,k + J_ω,k ×
    E_i) q̇_k`` (``J`` the world Jacobian at the origin, as :func:`_ends_torque`)."""
    for i in range(E.shape[0]):
        x = y = z = 0.0
        px, py, pz = E[i, 0], E[i, 1], E[i, 2]
        for k in range(int(cgeo[i, 0])):
            wx, wy, wz = J[3, k], J[4, k], J[5, k]
            x += (J[0, k] + wy * pz - wz * py) * v[k]
            y += (J[1, k] + wz * px - wx * pz) * v[k]
            z += (J[2, k] + wx * py - wy * px) * v[k]
        VE[i, 0], VE[i, 1], VE[i, 2] = x, y, z


@njit(cache=True)
def _push(FE, i0, s, f0, f1, f2):
    """A force ``f`` at ``(1 - s) E[i0] + s E[i0 + 1]``: ``(1 - s) f`` on end ``i0`` and ``s f``
    on end ``i0 + 1`` (the closest point's Jacobian is that interpolation of the ends')."""
    w0 = 1.0 - s
    FE[i0, 0] += w0 * f0
    FE[i0, 1] += w0 * f1
    FE[i0, 2] += w0 * f2
    FE[i0 + 1, 0] += s * f0
    FE[i0 + 1, 1] += s * f1
    FE[i0 + 1, 2] += s * f2


@njit(cache=True)
def _push_along(FE, g, i0, s, m, ux, uy, uz):
    """The force ``m u`` at ``(1 - s) E[i0] + s E[i0 + 1]`` (:func:`_push`), added to the group
    sum ``g``."""
    f0, f1, f2 = m * ux, m * uy, m * uz
    _push(FE, i0, s, f0, f1, f2)
    g[0] += f0
    g[1] += f1
    g[2] += f2


@njit(cache=True)
def _gap_spring(FE, i0, s, ux, uy, uz, d, gap, k, sig, g):
    """The spring of :func:`gap_force` on gap ``gap`` along ``u = (ux, uy, uz)`` (``‖u‖ = d``),
    at ``(1 - s) E[i0] + s E[i0 + 1]`` (:func:`_push`), added to the group sum ``g``; returns
    its magnitude ``‖f‖``."""
    m = gap_force(gap, k, sig) / d
    f0, f1, f2 = m * ux, m * uy, m * uz
    _push(FE, i0, s, f0, f1, f2)
    g[0] += f0
    g[1] += f1
    g[2] += f2
    return abs(m) * d


@njit(cache=True)
def _bounding_sphere(E, rr, i0, n_c):
    """Centre and radius ``(x, y, z, r)`` of a sphere holding the capsules ``E[i0 + 2c]``,
    ``E[i0 + 2c + 1]`` (c < n_c) of radii ``rr[c]``: the ends' mean, the largest end distance
    plus radius."""
    cx = cy = cz = 0.0
    for i in range(i0, i0 + 2 * n_c):
        cx += E[i, 0]
        cy += E[i, 1]
        cz += E[i, 2]
    cx, cy, cz = cx / (2 * n_c), cy / (2 * n_c), cz / (2 * n_c)
    r = 0.0
    for i in range(2 * n_c):
        dx, dy, dz = E[i0 + i, 0] - cx, E[i0 + i, 1] - cy, E[i0 + i, 2] - cz
        r = max(r, math.sqrt(dx * dx + dy * dy + dz * dz) + rr[i // 2])
    return cx, cy, cz, r


@njit(cache=True)
def _mid_spheres(E, rr, i0, n_c, mid, half):
    """Per capsule ``c < n_c`` of ends ``E[i0 + 2c]``, ``E[i0 + 2c + 1]``: the mid-point of its
    axis into ``mid`` (≥ n_c, 3) and the radius of the sphere about it that holds the capsule,
    half the axis' length plus ``rr[c]``, into ``half`` (≥ n_c,); returns both."""
    for c in range(n_c):
        i = i0 + 2 * c
        a0x, a0y, a0z = E[i, 0], E[i, 1], E[i, 2]
        dx, dy, dz = E[i + 1, 0] - a0x, E[i + 1, 1] - a0y, E[i + 1, 2] - a0z
        half[c] = 0.5 * math.sqrt(dx * dx + dy * dy + dz * dz) + rr[c]
        mid[c, 0] = a0x + 0.5 * dx
        mid[c, 1] = a0y + 0.5 * dy
        mid[c, 2] = a0z + 0.5 * dz
    return mid, half


@njit(cache=True)
def _capsule_field(E, radii, B, rb, k, sig, cut, band, gain, per_component, FE, g, VE, c0,
                   r_c, f_c, v_c):
    """Robot avoidance on the fitted capsules: for every own capsule ``a`` (ends ``E[2a]``,
    ``E[2a+1]``) and foreign capsule ``b`` (``B[2b]``, ``B[2b+1]``, radius ``rb[b % C]``) with
    surface gap ``g_ab = ‖y - x‖ - r_a - r_b ≤ cut`` (``x``, ``y`` the closest axis points),
    the force ``gap_force(g_ab) (y - x)/‖y - x‖`` at ``x`` (:func:`_push`). A foreign robot
    (2C consecutive rows of ``B``) or a pair whose bounding spheres are more than ``cut``
    apart is skipped (every gap between them is larger). Below ``band`` the contact band's
    barrier (:func:`band_force`, ``gain`` times the spring's peak ``|k| σ e^{-1/2}``) is added
    along the same direction. With ``c0 > 0`` the closing damper (:func:`closing_force`, on
    the own closest point's velocity ``(1 - s) VE[2a] + s VE[2a+1]`` from the ends' velocities
    ``VE``, read only then) acts along it too, on pairs whose gap is below ``r_c`` (its peak
    ``f_c``, its free closing speed ``v_c``). Returns ``Σ ‖f‖`` when
    ``per_component``."""
    n_c = radii.shape[0]
    n_r = B.shape[0] // (2 * n_c)
    f_peak = abs(k) * sig * math.exp(-0.5)
    damp = c0 > 0.0 and r_c > 0.0
    cut_s = max(cut, band)                # the spring's and the band's reach
    cut = max(cut_s, r_c) if damp else cut_s
    tot = 0.0
    ox, oy, oz, orad = _bounding_sphere(E, radii, 0, n_c)
    # every capsule's mid-point and half-extent (half its axis plus its radius), once; the
    # foreign robots' into one scratch (an allocation per robot would cost as much as its
    # spheres)
    ca, ha = _mid_spheres(E, radii, 0, n_c, np.empty((n_c, 3)), np.empty(n_c))
    cb_buf, hb_buf = np.empty((n_c, 3)), np.empty(n_c)
    for r in range(n_r):
        fx, fy, fz, frad = _bounding_sphere(B, rb, 2 * n_c * r, n_c)
        if math.sqrt((fx - ox) ** 2 + (fy - oy) ** 2 + (fz - oz) ** 2) - orad - frad > cut:
            continue
        cb, hb = _mid_spheres(B, rb, 2 * n_c * r, n_c, cb_buf, hb_buf)
        for a in range(n_c):
            i = 2 * a
            a0x, a0y, a0z = E[i, 0], E[i, 1], E[i, 2]
            d1x, d1y, d1z = E[i + 1, 0] - a0x, E[i + 1, 1] - a0y, E[i + 1, 2] - a0z
            for bc in range(n_c):
                dx = cb[bc, 0] - ca[a, 0]
                dy = cb[bc, 1] - ca[a, 1]
                dz = cb[bc, 2] - ca[a, 2]
                d2 = dx * dx + dy * dy + dz * dz
                reach = ha[a] + hb[bc] + cut
                # a pair far beyond the reach is out without a square root (the margin keeps
                # every pair the test below keeps), the rest is judged by that test
                if d2 > reach * reach * (1.0 + 1e-9) or math.sqrt(d2) - ha[a] - hb[bc] > cut:
                    continue
                j = 2 * (r * n_c + bc)
                b0x, b0y, b0z = B[j, 0], B[j, 1], B[j, 2]
                d2x, d2y, d2z = B[j + 1, 0] - b0x, B[j + 1, 1] - b0y, B[j + 1, 2] - b0z
                r_b = rb[bc]
                s, tt = _closest_params(a0x, a0y, a0z, d1x, d1y, d1z,
                                        b0x, b0y, b0z, d2x, d2y, d2z)
                ux = b0x + tt * d2x - a0x - s * d1x
                uy = b0y + tt * d2y - a0y - s * d1y
                uz = b0z + tt * d2z - a0z - s * d1z
                d = math.sqrt(ux * ux + uy * uy + uz * uz)
                gap = d - radii[a] - r_b
                if gap > cut or d < _EPS:
                    continue
                w = 0.0
                if gap <= cut_s:   # (always, without the damper's wider reach)
                    w = _gap_spring(FE, i, s, ux, uy, uz, d, gap, k, sig, g)
                if damp and gap < r_c:
                    w0 = 1.0 - s
                    rd = ((w0 * VE[i, 0] + s * VE[i + 1, 0]) * ux
                          + (w0 * VE[i, 1] + s * VE[i + 1, 1]) * uy
                          + (w0 * VE[i, 2] + s * VE[i + 1, 2]) * uz) / d
                    fc = closing_force(gap, rd, c0, r_c, f_c, v_c)
                    if fc > 0.0:
                        _push_along(FE, g, i, s, -fc / d, ux, uy, uz)
                        w += fc
                fb = band_force(gap, f_peak, band, gain)
                if fb > 0.0:
                    _push_along(FE, g, i, s, -fb / d, ux, uy, uz)
                    w += fb
                if per_component:
                    tot += w
    return tot


@njit(cache=True)
def _capsule_hands(E, radii, hands, kp_r, k, sig, cut, exempt, cap, per_component, FE, g):
    """Human avoidance on the fitted capsules: for every own capsule ``a`` not in the bit set
    ``exempt`` (bit ``a``: no hand springs on capsule ``a``) and every hand ``h``, one spring
    to the keypoint of the smallest surface gap ``g_ah = ‖p - x‖ - r_a - kp_r`` (``x`` the
    closest axis point), ``λ_h gap_force(g_ah) (p - x)/‖p - x‖`` at ``x`` when
    ``g_ah < cut``. ``λ_h = min(1, cap / Σ_a |gap_force(g_ah)|)`` keeps the summed magnitude
    of one hand's springs at most ``cap`` [N] (``cap ≤ 0``: no bound, ``λ_h = 1``): the
    springs of one hand are scaled together, their directions kept. Returns ``Σ ‖f‖`` when
    ``per_component``."""
    n_c = radii.shape[0]
    n_h = hands.shape[0]
    ex = int(exempt)
    # per (capsule, hand): the closest keypoint's offset ``u``, distance and axis parameter;
    # per hand (row n_c): the springs' stiffness
    w = np.empty((n_c + 1, n_h, 5))
    bu = w[:, :, 0:3]
    bd = w[:, :, 3]
    bs = w[:, :, 4]
    for a in range(n_c):
        a0x, a0y, a0z = E[2 * a, 0], E[2 * a, 1], E[2 * a, 2]
        dx, dy, dz = E[2 * a + 1, 0] - a0x, E[2 * a + 1, 1] - a0y, E[2 * a + 1, 2] - a0z
        dd = dx * dx + dy * dy + dz * dz
        for h in range(n_h):
            bd[a, h] = np.inf
            if (ex >> a) & 1:
                continue
            best_d2 = np.inf
            for kp in range(hands.shape[1]):
                wx = hands[h, kp, 0] - a0x
                wy = hands[h, kp, 1] - a0y
                wz = hands[h, kp, 2] - a0z
                s = 0.0
                if dd > 1e-18:
                    s = min(max((wx * dx + wy * dy + wz * dz) / dd, 0.0), 1.0)
                ux, uy, uz = wx - s * dx, wy - s * dy, wz - s * dz
                d2 = ux * ux + uy * uy + uz * uz
                if d2 < best_d2:
                    best_d2 = d2
                    bs[a, h] = s
                    bu[a, h, 0], bu[a, h, 1], bu[a, h, 2] = ux, uy, uz
            bd[a, h] = math.sqrt(best_d2)
    # per hand: the springs' stiffness, scaled so that their summed magnitude is at most cap
    kh = w[n_c, :, 0]
    kh[:] = k
    if cap > 0.0:
        for h in range(n_h):
            tot_h = 0.0
            for a in range(n_c):
                gap = bd[a, h] - radii[a] - kp_r
                if gap <= cut and bd[a, h] >= _EPS:
                    tot_h += abs(gap_force(gap, k, sig))
            if tot_h > cap:
                kh[h] = k * (cap / tot_h)
    tot = 0.0
    for a in range(n_c):
        for h in range(n_h):
            d = bd[a, h]
            gap = d - radii[a] - kp_r
            if gap > cut or d < _EPS:  # (as _capsule_field; exempt capsules have d = inf)
                continue
            m = _gap_spring(FE, 2 * a, bs[a, h], bu[a, h, 0], bu[a, h, 1], bu[a, h, 2], d, gap,
                            kh[h], sig, g)
            if per_component:
                tot += m
    return tot


@njit(cache=True)
def _capsule_table(E, radii, mask, sp, clear, band, gain, FE, g):
    """The table barrier (:class:`~dvmc.components.PlaneBarrier`, as :func:`_table_section`)
    on the bottom of both end spheres of every capsule of ``mask``, ``h = z_end - r - table_z
    - clear`` (a capsule's lowest surface point is one of them), plus the contact band's
    barrier on the contact gap ``h + clear`` (:func:`band_force`, ``gain`` times the barrier's
    peak). Returns whether it acted and ``Σ |F_z|``."""
    sig_t = sp[SP_TABLE_SIGMA]
    z0 = sp[SP_TABLE_Z] + clear
    acted = False
    tot = 0.0
    for a in range(radii.shape[0]):
        if mask[a] == 0.0:
            continue
        for e in range(2):
            h = E[2 * a + e, 2] - radii[a] - z0
            if h >= 6.0 * sig_t:
                continue
            r = max(h, 0.0) / sig_t + 1.0
            fz = sp[SP_TABLE_FMAX] * r * math.exp(0.5 - 0.5 * r * r)
            fz += band_force(h + clear, sp[SP_TABLE_FMAX], band, gain)
            FE[2 * a + e, 2] += fz
            g[2] += fz
            tot += abs(fz)
            acted = True
    return acted, tot


@njit(cache=True)
def _ends_torque(J, E, FE, cgeo, tau):
    """``τ_k += v_k·F_k + ω_k·M_k`` over the capsule ends joint ``k`` moves (``j_i > k``;
    the base's, ``j = 0``, none): ``Σ_i J_iᵀ f_i`` for the forces ``FE`` at the ends ``E``."""
    for k in range(6):
        Fx = Fy = Fz = Mx = My = Mz = 0.0
        for i in range(E.shape[0]):
            if k < int(cgeo[i, 0]):
                fx, fy, fz = FE[i, 0], FE[i, 1], FE[i, 2]
                Fx += fx
                Fy += fy
                Fz += fz
                Mx += E[i, 1] * fz - E[i, 2] * fy
                My += E[i, 2] * fx - E[i, 0] * fz
                Mz += E[i, 0] * fy - E[i, 1] * fx
        tau[k] += (J[0, k] * Fx + J[1, k] * Fy + J[2, k] * Fz
                   + J[3, k] * Mx + J[4, k] * My + J[5, k] * Mz)


@njit(cache=True)
def _fitted_mechanism(Hs, J, q, v, q_meas, Q, hands, hand_vel, goal_active, robot_mode,
                      tool_table_z, use_damper, use_twin, geo, sp, goal, t, cgeo, ctab, csp,
                      out, cout, tau_out):
    """:func:`fitted_mechanism_kernel` on the placements ``Hs`` (7, 4, 4) (``Hs[j]``:
    ``oMi[j]``, ``Hs[0]`` the base)."""
    n_pts = geo.shape[0]
    n_e = cgeo.shape[0]
    P = out[ROW_POINTS:ROW_POINTS + n_pts]
    F = out[ROW_FORCES:ROW_FORCES + n_pts]
    G = out[ROW_GROUPS:ROW_GROUPS + N_GROUPS]
    E = cout[0:n_e]
    FE = cout[n_e:2 * n_e]
    cout[:, :] = 0.0
    radii = ctab[:, 0]
    tool = n_pts - 1
    per_c = sp[SP_RHO_COMPONENTS] != 0.0
    tw, vt, tot, mask, nearest = _mechanism_start(Hs, J, v, Q, goal_active, geo, sp, goal, t,
                                                  out)
    _frame_points(Hs, cgeo[:, 0:4], E)
    mode = robot_mode
    if mode != ROBOT_OFF and Q.shape[0] >= N_POINTS:
        B = np.empty(((Q.shape[0] // N_POINTS) * n_e, 3))
        _foreign_capsules(Q, cgeo[:, 4:8], B)
        rb = ctab[:, 2]
        if mode == ROBOT_FULL:
            k, sig, cut, grp = sp[SP_ROB_K], sp[SP_ROB_SIGMA], csp[CSP_CUT_ROB], G_ROBOT
        else:
            k, sig, cut, grp = sp[SP_SAFE_K], sp[SP_SAFE_SIGMA], csp[CSP_CUT_SAFE], G_SAFETY
        c0 = csp[CSP_CLOSE_C0]
        VE = E   # the ends' velocities, read only with the closing damper on
        if c0 > 0.0:
            VE = np.empty((n_e, 3))
            _ends_velocity(J, E, v, cgeo, VE)
        tot += _capsule_field(E, radii, B, rb, k, sig, cut, csp[CSP_BAND], csp[CSP_BAND_GAIN],
                              per_c, FE, G[grp], VE, c0, csp[CSP_CLOSE_R],
                              csp[CSP_CLOSE_FMAX], csp[CSP_CLOSE_FREE])
        mask |= 1 << grp

    if hands.shape[0] > 0:
        # the bound on one hand's springs holds while the robot is prioritised (its robot
        # springs given way to the safety spring, the others yielding around it)
        cap = csp[CSP_HUM_CAP] if mode == ROBOT_SAFETY and Q.shape[0] >= N_POINTS else 0.0
        tot += _capsule_hands(E, radii, hands, csp[CSP_KP_RADIUS], csp[CSP_HUM_K],
                              csp[CSP_HUM_SIGMA], csp[CSP_CUT_HUM], csp[CSP_HUM_EXEMPT], cap,
                              per_c, FE, G[G_HUMAN])
        tot_h, mask_h = _points_hands(P, hands, hand_vel, sp, vt, tool, use_damper, per_c, F,
                                      G)
        tot += tot_h
        mask |= mask_h

    acted, tot_t, stop = _table_section(P, geo, sp, tool, tool_table_z, F, G[G_TABLE])
    acted_c, tot_c = _capsule_table(E, radii, ctab[:, 1], sp, csp[CSP_TABLE_CLEAR],
                                    csp[CSP_BAND], csp[CSP_BAND_GAIN], FE, G[G_TABLE])
    acted_s, tot_s = _self_springs(P, sp, tool, F, G[G_TABLE])
    if acted or acted_c or acted_s:
        tot += tot_t + tot_c + tot_s
        mask |= 1 << G_TABLE
    if stop:
        mask |= TABLE_STOP_BIT

    _joint_torque(J, Hs[6], P, F, geo, sp, q, v, q_meas, use_twin, tw, tau_out)
    _ends_torque(J, E, FE, cgeo, tau_out)
    return _rho(G, mask, per_c, tot), mask, nearest


@njit(types.Tuple((_F, _I, _F))(_R2, _R2, _R2, _R2, _R2, _R2, _R2, _R2, _R1, _R1, _R1, _R2,
                                _R3, _R3, _B, _I, _F, _B, _B, _R2, _R1, _R1, _F, _R2, _R2,
                                _R1, _W2, _W2, _W1), cache=True)
def fitted_mechanism_kernel(H0, H1, H2, H3, H4, H5, H6, J, q, v, q_meas, Q, hands, hand_vel,
                            goal_active, robot_mode, tool_table_z, use_damper, use_twin, geo,
                            sp, goal, t, cgeo, ctab, csp, out, cout, tau_out):
    """The mechanism of :func:`mechanism_kernel` with the avoidance on the fitted capsules.

    The goal spring and damper, the unilateral damper on the tool, the 12 points' table barrier
    and stops, the joint-space terms and ρ are those of :func:`mechanism_kernel` (``sp`` must
    have ``SP_HUM_K = 0``: the 12 points carry no hand spring here). Instead of the springs
    between body points: robot avoidance between the own and the foreign fitted capsules
    (:func:`_capsule_field`; the foreign ones rebuilt from ``Q``, :func:`_foreign_capsules`),
    human avoidance between the capsules and the keypoint spheres (:func:`_capsule_hands`,
    stiffness and σ ``csp[CSP_HUM_K]``, ``csp[CSP_HUM_SIGMA]``; none on the capsules of the bit
    set ``csp[CSP_HUM_EXEMPT]``; while ``robot_mode`` is ``ROBOT_SAFETY`` with another robot
    given, one hand's springs scaled to a summed magnitude of at most ``csp[CSP_HUM_CAP]`` [N]
    when that is > 0), both on the surface gap
    (:func:`gap_force`), each left out beyond its cut-off gap (``csp[CSP_CUT_*]``); and the
    table barrier on the
    capsules of ``ctab[:, 1]`` (:func:`_capsule_table`); the self-clearance spring on the
    tool (:func:`dvmc.kernels._self_clearance`) as in :func:`mechanism_kernel`. The robot
    springs and the table barrier carry the contact band's barrier below the gap
    ``csp[CSP_BAND]`` with gain ``csp[CSP_BAND_GAIN]`` (:func:`band_force`). Forces at a
    closest point act on the two ends through the interpolation of their Jacobians
    (:func:`_push`, :func:`_ends_torque`).

    ``H0`` the base placement; ``cgeo`` (2C, 8) rows ``[j, o]`` of the own ends, then of the
    foreign table (:func:`dvmc.body.points.foreign_geometry`); ``ctab`` (C, 3): radius, table
    mask (0/1), foreign radius; ``csp`` (CSP_SIZE,). ``cout`` (4C, 3) receives the ends
    (rows ``0..2C``) and their forces (``2C..4C``); the rest as :func:`mechanism_kernel`."""
    return _fitted_mechanism(_stack_frames(H0, H1, H2, H3, H4, H5, H6), J, q, v, q_meas, Q,
                             hands, hand_vel, goal_active, robot_mode, tool_table_z,
                             use_damper, use_twin, geo, sp, goal, t, cgeo, ctab, csp, out, cout,
                             tau_out)
