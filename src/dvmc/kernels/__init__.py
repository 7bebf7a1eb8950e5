"""Compiled per-cycle kernel of one robot's virtual mechanism (numba).

The formulas are those of :mod:`dvmc.components` and :mod:`dvmc.robot`, which are the documented
reference: this module only fuses them into one compiled pass so that a control cycle costs a few
microseconds instead of a hundred numpy calls. Nothing here is new physics: every section is
checked against the component classes in ``tests/test_kernels.py`` and ``tests/test_controller.py``
(paper equations as numbered in ``docs/paper-map.md``).

One call of :func:`mechanism_kernel` computes, from the Pinocchio joint placements ``oMi[1..6]``
and the WORLD joint Jacobian ``J`` (both from ``pin.computeJointJacobians``), in the order of its
compiled helpers:

* :func:`_body_points` — the 12 body points ``p_i = oMi[j_i]·offset_i``;
* :func:`_tool_twist` — the last joint's twist ``J q̇`` and the tool velocity;
* :func:`_goal_section` — the goal spring + damper on the tool (eqs. 1-2;
  :class:`~dvmc.components.TanhSpring`, :class:`~dvmc.components.LinearDamper`, the moving goal
  :class:`~dvmc.components.MovingGoal`), or while yielding the tool brake alone;
* :func:`_robot_field` — Gaussian springs (eq. 3, :class:`~dvmc.components.GaussianSpring`)
  between every body point and every foreign robot point, the full one or the prioritised safety
  one;
* :func:`_hands_section` — Gaussian springs to the nearest keypoint of each hand, and the
  unilateral saturating damper (eqs. 4a-c, repulsive reading;
  :class:`~dvmc.components.UnilateralSaturatingDamper`) on the tool;
* :func:`_table_section` — the table barrier (:class:`~dvmc.components.PlaneBarrier`), and
  whether a body point has reached its table stop (:func:`table_stop_kernel`, run after ABA);
* :func:`_self_clearance` — the unilateral keep-out spring between the tool and the robot's
  own upper arm (:class:`~dvmc.components.SegmentKeepOut`), and between the tool end's segment
  and the own shoulder's and forearm's (:class:`~dvmc.components.SegmentPairKeepOut`), counted
  in the ``table`` group (the barriers; internal springs, their net force is zero);
* :func:`_joint_torque` — the virtual robot's joint torque ``τ = Σ_k v_k·F_k + ω_k·M_k``
  (= ``Σ_i J_iᵀ f_i + J_ωᵀ m``), joint damping, limit dead zones, twin spring and the attitude
  moment (:meth:`dvmc.robot.VirtualUR5.total_torque`);
* :func:`_rho` — the stall metric ρ (eq. 5, :func:`~dvmc.components.stall_metric`) over the
  active component groups, or over every individual component (``SP_RHO_COMPONENTS``).

Inputs (all float64):

``H1..H6``  the six joint placements ``oMi[1..6]`` as 4×4 homogeneous matrices;
``geo`` (12, 6) per body point: joint index 1..6, offset in that joint's frame (3), table
           clearance above ``table_z`` (its effective table height is ``table_z + lift``), and
           the height above ``table_z`` of its table stop (``-inf``: none; the tool's);
``sp`` (SP_SIZE,) the constant parameters, indices ``SP_*`` below;
``goal`` (GOAL_SIZE,) the moving goal, indices ``GOAL_*``: start (3), delta = goal - start (3),
           t0, duration T, time law (``LAW_LINEAR`` or ``LAW_MINIMUM_JERK``);
``q_meas`` (6,), ``Q`` (M, 3), ``hands`` (H, K, 3), ``hand_vel`` (H, K, 3), then the flags
           ``goal_active`` .. ``use_twin``: the fields of :class:`CycleInputs`, this cycle's
           observation and priority mode.

Outputs: ``out`` (OUT_ROWS, 3) receives body points (rows ``ROW_POINTS``..), point forces
(``ROW_FORCES``..), group forces (``ROW_GROUPS``.., in the order of :data:`GROUPS`) and the moving
goal's position ``x_g(t)`` (row ``ROW_GOAL``); ``tau_out`` (6,) receives the joint torque, for ABA.

:func:`fitted_mechanism_kernel` is the same mechanism with the avoidance on the fitted capsules
of :mod:`dvmc.body` (capsule ends as points of the chain, :func:`frame_points_kernel`; other
robots' capsules rebuilt from their body points, :func:`foreign_capsules_kernel`).

:func:`dvmc.kernels.robot_step_kernel` (:mod:`dvmc.kernels.step`) is what a control cycle calls:
the joint placements and Jacobian from the compiled kinematics of :mod:`dvmc.kernels.chain`
(Pinocchio's ``oMi`` and ``computeJointJacobians``), one of the two mechanisms, Pinocchio's
``aba`` compiled, the table stop and the integration, in one call.

Returns ``(rho, mask, nearest)``: ``mask`` bit ``g`` set when group ``g`` was active this cycle
(and bit :data:`TABLE_STOP_BIT` when some body point is within ``TABLE_STOP_BAND`` of its
table stop: :func:`table_stop_kernel` must run after ABA),
``nearest`` the distance from the tool to the closest foreign robot point (inf if none).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, types

from dvmc.capsules import N_BODY_POINTS
from dvmc.jitcache import ensure_fresh

ensure_fresh()   # before the first kernel is compiled or loaded (dvmc.jitcache)

# Every kernel is compiled once, eagerly, for one signature: inputs as read-only arrays of any
# layout (a writable or a read-only message array converts to it without a copy), outputs as
# writable C arrays. One signature means no second compilation in the middle of a run (the
# multi-process runtime's agents would miss cycles); ``cache=True`` keeps the machine code in
# ``__pycache__`` (``make`` compiles it once after installing).
_R1 = types.Array(types.float64, 1, "A", readonly=True)
_R2 = types.Array(types.float64, 2, "A", readonly=True)
_R3 = types.Array(types.float64, 3, "A", readonly=True)
_W1 = types.Array(types.float64, 1, "C")
_W2 = types.Array(types.float64, 2, "C")
_F = types.float64
_B = types.boolean
_I = types.int64

#: number of body points per robot, defined once in :mod:`dvmc.capsules` (numpy only, like the
#: tool centre point's index TOOL_POINT); :mod:`dvmc.robot` re-exports both
N_POINTS = N_BODY_POINTS

GROUPS = ("goal", "robot_avoidance", "priority_safety", "human_avoidance", "human_damper",
          "table")
G_GOAL, G_ROBOT, G_SAFETY, G_HUMAN, G_DAMPER, G_TABLE = range(6)
N_GROUPS = len(GROUPS)
TABLE_STOP_BIT = 1 << 20   # in the kernel's mask: a body point is near its table stop
TABLE_STOP_BAND = 0.02     # [m] a point this close above its stop is watched (≤ 10 m/s at 2 ms)
ROW_POINTS = 0
ROW_FORCES = ROW_POINTS + N_POINTS
ROW_GROUPS = ROW_FORCES + N_POINTS
ROW_GOAL = ROW_GROUPS + N_GROUPS
OUT_ROWS = ROW_GOAL + 1

# the constant parameter vector ``sp``
(SP_GOAL_K, SP_GOAL_FMAX, SP_GOAL_C, SP_ROB_K, SP_ROB_SIGMA, SP_SAFE_K, SP_SAFE_SIGMA,
 SP_HUM_K, SP_HUM_SIGMA, SP_DAMP_C0, SP_DAMP_R, SP_DAMP_FMAX, SP_TABLE_FMAX, SP_TABLE_SIGMA,
 SP_TABLE_Z, SP_LIMIT_K, SP_TWIN_K, SP_ATT_K, SP_ATT_C) = range(19)
SP_D, SP_LO, SP_HI = 19, 25, 31          # joint damping, lower and upper limits (6 each)
SP_GOAL_DAMPER_SATURATES = 37            # 1.0: the goal damper is capped at the spring's f_max
SP_RHO_COMPONENTS = 38                   # 1.0: ρ over every individual component, 0.0: groups
SP_BRAKE_C = 39                          # the yielding tool's brake damping [N s/m]
SP_SELF_K = 40                           # the self-clearance spring's stiffness [N/m] (0: off)
SP_SELF_R = 41                           # its keep-out radius about the own upper arm [m]
SP_SELF_A, SP_SELF_B = 42, 43            # the body points at the upper arm's ends (indices)
SP_PK_K = 44                             # the tool end's keep-outs' stiffness [N/m] (0: off)
SP_PK_P0, SP_PK_P1 = 45, 46              # two body points on the tool axis (wrist 3's link)
SP_PK_ROWS = 47                          # the keep-outs, PK_ROW values each (selfclear.py):
PK_R, PK_A, PK_B, PK_MU0, PK_MU1, PK_L0, PK_L1 = range(7)   # radius [m] (0: off), the arm's
PK_ROW = 7                               # segment a + μ (b - a), μ0, μ1, the tool's λ0, λ1
N_PK_ROWS = 2                            # the own shoulder (row 0) and the own forearm (row 1)
SP_SIZE = SP_PK_ROWS + N_PK_ROWS * PK_ROW

# the moving-goal vector ``goal``
GOAL_START, GOAL_DELTA, GOAL_T0, GOAL_T, GOAL_LAW = 0, 3, 6, 7, 8
GOAL_SIZE = 9
LAW_LINEAR, LAW_MINIMUM_JERK = 0.0, 1.0

#: robot-avoidance modes of the kernel
ROBOT_OFF, ROBOT_FULL, ROBOT_SAFETY = 0, 1, 2

_EPS = 1e-12


class CycleInputs(NamedTuple):
    """What changes from one cycle to the next, besides the virtual robot's own state: the named
    inputs of :func:`mechanism_kernel` (which takes them spread, ``*inputs``, in this order).

    ``q_measured`` (6,) the physical arm's joints (the twin spring's anchor); ``robot_points``
    (M, 3) every foreign robot body point; ``hands`` (H, K, 3) perceived keypoints and
    ``hand_velocities`` (H, K, 3) their velocities (any array of that shape when the damper is
    off); ``goal_active`` False while yielding; ``robot_mode`` one of ``ROBOT_OFF``,
    ``ROBOT_FULL``, ``ROBOT_SAFETY``; ``tool_table_z`` the effective table height under the tool
    (NaN: no override); ``use_damper`` and ``use_twin`` switch those components on.

    Spread rather than passed as one tuple: numba converts a read-only or strided array to the
    kernel's one signature only outside a tuple, and unboxing a tuple costs about 0.7 µs per call
    more than flat arguments (measured with ``benchmarks/bench_cycle_breakdown.py``).
    """

    q_measured: np.ndarray
    robot_points: np.ndarray
    hands: np.ndarray
    hand_velocities: np.ndarray
    goal_active: bool
    robot_mode: int
    tool_table_z: float
    use_damper: bool
    use_twin: bool


@njit(cache=True)
def _time_law(goal: np.ndarray, t: float) -> tuple[float, float]:
    """``s(t)``, ``ṡ(t)`` of :class:`~dvmc.components.MovingGoal` (eq. 2; linear or minimum
    jerk ``s = 10τ³ - 15τ⁴ + 6τ⁵``, ``τ = (t - t0)/T``)."""
    T = goal[GOAL_T]
    if T <= 0.0:
        return 1.0, 0.0
    tau = (t - goal[GOAL_T0]) / T
    if tau <= 0.0:
        return 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0
    if goal[GOAL_LAW] == LAW_LINEAR:
        return tau, 1.0 / T
    return (tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2),
            30.0 * tau**2 * (1.0 - tau) ** 2 / T)


@njit(cache=True)
def _body_points(H1, H2, H3, H4, H5, H6, geo, P):
    """Body points ``p_i = R_j o_i + t_j`` from the joint placements ``oMi[j] = (R_j, t_j)``."""
    for i in range(geo.shape[0]):
        j = int(geo[i, 0])
        if j == 1:
            Hj = H1
        elif j == 2:
            Hj = H2
        elif j == 3:
            Hj = H3
        elif j == 4:
            Hj = H4
        elif j == 5:
            Hj = H5
        else:
            Hj = H6
        ox, oy, oz = geo[i, 1], geo[i, 2], geo[i, 3]
        for a in range(3):
            P[i, a] = Hj[a, 0] * ox + Hj[a, 1] * oy + Hj[a, 2] * oz + Hj[a, 3]


@njit(cache=True)
def _stack_frames(H0, H1, H2, H3, H4, H5, H6):
    """The seven placements as one (7, 4, 4) array (indexed by joint, 0: the base)."""
    Hs = np.empty((7, 4, 4))
    Hs[0] = H0
    Hs[1] = H1
    Hs[2] = H2
    Hs[3] = H3
    Hs[4] = H4
    Hs[5] = H5
    Hs[6] = H6
    return Hs


@njit(cache=True)
def _frame_points(Hs, geo, P):
    """``P[i] = R_j o_i + t_j`` for rows ``[j, o_i]`` of ``geo`` (j = 0..6), ``Hs[j]`` the
    placement of joint ``j`` (0: the base); the body points with ``geo`` of the 12 points."""
    for i in range(P.shape[0]):
        j = int(geo[i, 0])
        ox, oy, oz = geo[i, 1], geo[i, 2], geo[i, 3]
        for a in range(3):
            P[i, a] = Hs[j, a, 0] * ox + Hs[j, a, 1] * oy + Hs[j, a, 2] * oz + Hs[j, a, 3]


@njit(types.void(_R2, _R2, _R2, _R2, _R2, _R2, _R2, _W2), cache=True)
def points_kernel(H1, H2, H3, H4, H5, H6, geo, P):
    """The body points alone (the world's view of a physical arm), into ``P`` (12, 3), from the
    six joint placements ``oMi[1..6]`` (4×4 homogeneous)."""
    _body_points(H1, H2, H3, H4, H5, H6, geo, P)


@njit(cache=True)
def _tool_twist(J, v, P, tool, tw):
    """The last joint's twist ``tw = J q̇`` (6,) and the tool velocity ``ẋ = v_o + ω × p``."""
    for r in range(6):
        acc = 0.0
        for k in range(6):
            acc += J[r, k] * v[k]
        tw[r] = acc
    px, py, pz = P[tool, 0], P[tool, 1], P[tool, 2]
    return (tw[0] + tw[4] * pz - tw[5] * py,
            tw[1] + tw[5] * px - tw[3] * pz,
            tw[2] + tw[3] * py - tw[4] * px)


@njit(cache=True)
def _goal_section(goal, t, sp, p, vt, active, f_tool, g_goal, x_goal):
    """Goal spring and damper on the tool, eq. (1) with the moving goal of eq. (2)::

        f_goal = f_max tanh(k‖x‖/f_max) x/‖x‖ + c ẋ,   x = x_g(t) - x_EE,  ẋ = ẋ_g(t) - ẋ_EE

    the damper term capped at ``f_max`` when ``SP_GOAL_DAMPER_SATURATES`` is set. While yielding
    (``active`` False) only the tool brake ``-c_b ẋ_EE`` acts (``SP_BRAKE_C``; not a component
    of ρ). Writes the goal's position into ``x_goal``, adds the force to ``f_tool`` and
    ``g_goal``; returns ``‖f‖``.
    """
    s, sd = _time_law(goal, t)
    d = GOAL_DELTA
    gx = goal[GOAL_START] + s * goal[d]
    gy = goal[GOAL_START + 1] + s * goal[d + 1]
    gz = goal[GOAL_START + 2] + s * goal[d + 2]
    x_goal[0], x_goal[1], x_goal[2] = gx, gy, gz
    if not active:
        cb = sp[SP_BRAKE_C]
        for a in range(3):
            f_tool[a] -= cb * vt[a]
        return 0.0
    c = sp[SP_GOAL_C]
    dx = c * (sd * goal[d] - vt[0])
    dy = c * (sd * goal[d + 1] - vt[1])
    dz = c * (sd * goal[d + 2] - vt[2])
    f_lim = sp[SP_GOAL_FMAX]
    n2 = dx * dx + dy * dy + dz * dz
    if sp[SP_GOAL_DAMPER_SATURATES] != 0.0 and n2 > f_lim * f_lim:
        sc = f_lim / math.sqrt(n2)
        dx, dy, dz = dx * sc, dy * sc, dz * sc
    ex, ey, ez = gx - p[0], gy - p[1], gz - p[2]
    n = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = sp[SP_GOAL_K]
    gain = f_lim * math.tanh(k * n / f_lim) / n if n > 1e-9 else k
    g_goal[0] = gain * ex + dx
    g_goal[1] = gain * ey + dy
    g_goal[2] = gain * ez + dz
    for a in range(3):
        f_tool[a] += g_goal[a]
    return math.sqrt(g_goal[0] ** 2 + g_goal[1] ** 2 + g_goal[2] ** 2)


@njit(cache=True)
def _nearest(Q, p):
    """``min_j ‖q_j - p‖`` over the foreign robot points (inf if none)."""
    nearest2 = np.inf
    for jq in range(Q.shape[0]):
        dx = Q[jq, 0] - p[0]
        dy = Q[jq, 1] - p[1]
        dz = Q[jq, 2] - p[2]
        nearest2 = min(nearest2, dx * dx + dy * dy + dz * dz)
    return math.sqrt(nearest2)


@njit(cache=True)
def _robot_field(P, Q, ks, sig, per_component, F, g):
    """Robot avoidance, eq. (3) for every pair of a body point and a foreign point::

        f_i = k Σ_j exp(-‖q_j - p_i‖²/2σ²)(q_j - p_i)

    Adds ``f_i`` to ``F[i]`` and their sum to ``g``; returns ``Σ_ij ‖f_ij‖`` when
    ``per_component`` (for ρ over individual components), else 0."""
    inv = -0.5 / (sig * sig)
    tot = 0.0
    for i in range(P.shape[0]):
        fx = fy = fz = 0.0
        for jq in range(Q.shape[0]):
            dx = Q[jq, 0] - P[i, 0]
            dy = Q[jq, 1] - P[i, 1]
            dz = Q[jq, 2] - P[i, 2]
            r2 = dx * dx + dy * dy + dz * dz
            w = math.exp(r2 * inv)
            fx += w * dx
            fy += w * dy
            fz += w * dz
            if per_component:
                tot += w * math.sqrt(r2)
        F[i, 0] += ks * fx
        F[i, 1] += ks * fy
        F[i, 2] += ks * fz
        g[0] += ks * fx
        g[1] += ks * fy
        g[2] += ks * fz
    return abs(ks) * tot


@njit(cache=True)
def _hands_section(P, hands, hand_vel, sp, vt, tool, use_damper, per_component, F, g_hum,
                   g_damp):
    """Human avoidance: one Gaussian spring (eq. 3) from every body point to the nearest
    keypoint of each hand, and on the tool the unilateral saturating damper (eqs. 4a-c)::

        ṙ = d̂ᵀḋ,  c(‖d‖) = c0 (1 - ‖d‖/R)⁺,  f_brake = -min(-c ṙ, f_max)⁺ d̂  if ṙ < 0

    with ``d = x_hand - x_EE`` to that keypoint (the repulsive reading, see
    :class:`~dvmc.components.UnilateralSaturatingDamper`). Adds the springs to ``F`` and
    ``g_hum``, the damper to ``g_damp`` (the caller adds it to the tool); returns
    ``Σ ‖f_c‖`` over these components when ``per_component``, else 0."""
    kh = sp[SP_HUM_K]
    inv = -0.5 / (sp[SP_HUM_SIGMA] * sp[SP_HUM_SIGMA])
    tot = 0.0
    px, py, pz = P[tool, 0], P[tool, 1], P[tool, 2]
    for i in range(P.shape[0]):
        for h in range(hands.shape[0]):
            best = 0
            best_r2 = np.inf
            for kp in range(hands.shape[1]):
                dx = hands[h, kp, 0] - P[i, 0]
                dy = hands[h, kp, 1] - P[i, 1]
                dz = hands[h, kp, 2] - P[i, 2]
                r2 = dx * dx + dy * dy + dz * dz
                if r2 < best_r2:
                    best_r2 = r2
                    best = kp
            w = kh * math.exp(best_r2 * inv)
            for a in range(3):
                f = w * (hands[h, best, a] - P[i, a])
                F[i, a] += f
                g_hum[a] += f
            if per_component:
                tot += abs(w) * math.sqrt(best_r2)
            if use_damper and i == tool:
                ddx = hands[h, best, 0] - px
                ddy = hands[h, best, 1] - py
                ddz = hands[h, best, 2] - pz
                dist = math.sqrt(ddx * ddx + ddy * ddy + ddz * ddz)
                safe = max(dist, _EPS)
                ux, uy, uz = ddx / safe, ddy / safe, ddz / safe
                r_dot = (ux * (hand_vel[h, best, 0] - vt[0]) + uy * (hand_vel[h, best, 1] - vt[1])
                         + uz * (hand_vel[h, best, 2] - vt[2]))
                R = sp[SP_DAMP_R]
                coef = sp[SP_DAMP_C0] * (1.0 - dist / R) if dist < R else 0.0
                mag = 0.0
                if r_dot < 0.0:
                    mag = max(min(-coef * r_dot, sp[SP_DAMP_FMAX]), 0.0)
                g_damp[0] -= mag * ux
                g_damp[1] -= mag * uy
                g_damp[2] -= mag * uz
                if per_component:
                    tot += mag
    return tot


@njit(cache=True)
def _table_section(P, geo, sp, tool, tool_table_z, F, g):
    """Table barrier on every body point (:class:`~dvmc.components.PlaneBarrier`)::

        F_z = |f_max| ψ(h),  ψ = r exp(½ - r²/2),  r = max(h, 0)/σ + 1,  h = z - z_eff

    ``z_eff = table_z + lift_i`` (``tool_table_z`` for the tool unless NaN). Returns whether it
    acted (beyond 6σ everywhere it is below 1e-6 |f_max| and is skipped), ``Σ_i |F_z,i|`` and
    whether some point is within ``TABLE_STOP_BAND`` of its table stop (``z_i - table_z <=
    geo[i, 5] + TABLE_STOP_BAND``: :func:`table_stop_kernel` must run)."""
    sig_t = sp[SP_TABLE_SIGMA]
    override = not math.isnan(tool_table_z)
    h_min = np.inf
    stop = False
    for i in range(P.shape[0]):
        z_eff = tool_table_z if (i == tool and override) else sp[SP_TABLE_Z] + geo[i, 4]
        h_min = min(h_min, P[i, 2] - z_eff)
        stop = stop or P[i, 2] - sp[SP_TABLE_Z] <= geo[i, 5] + TABLE_STOP_BAND
    if h_min >= 6.0 * sig_t:
        return False, 0.0, stop
    tot = 0.0
    for i in range(P.shape[0]):
        z_eff = tool_table_z if (i == tool and override) else sp[SP_TABLE_Z] + geo[i, 4]
        r = max(P[i, 2] - z_eff, 0.0) / sig_t + 1.0
        fz = sp[SP_TABLE_FMAX] * r * math.exp(0.5 - 0.5 * r * r)
        F[i, 2] += fz
        g[2] += fz
        tot += abs(fz)
    return True, tot, stop


@njit(cache=True)
def _self_clearance(P, sp, tool, F, g):
    """The self-clearance spring between the tool and the robot's own upper arm
    (:class:`~dvmc.components.SegmentKeepOut`), the segment from body point ``a``
    (``SP_SELF_A``, the shoulder) to ``b`` (``SP_SELF_B``, the elbow)::

        s = clip((p - a).(b - a) / |b - a|^2, 0, 1),  c = a + s (b - a),  d = |p - c|
        f = k (R - d) u  (u = (p - c) / d)  for d < R,  f = 0 for d >= R

    on the tool ``p``, and ``-f`` at ``c`` split onto the segment's ends as ``-(1 - s) f`` and
    ``-s f`` (both points of one link: the same force and moment as ``-f`` at ``c``); ``k``
    ``SP_SELF_K``, ``R`` ``SP_SELF_R``; energy ``U = k (R - d)^2 / 2``. An internal spring:
    the forces added to the group ``g`` sum to zero. Off when ``k`` is 0; with ``d`` < 1e-12 m
    no direction is defined and it pushes nothing. Returns whether it acted and ``|f|``."""
    k = sp[SP_SELF_K]
    if k == 0.0:
        return False, 0.0
    ia, ib = int(sp[SP_SELF_A]), int(sp[SP_SELF_B])
    ex = P[ib, 0] - P[ia, 0]
    ey = P[ib, 1] - P[ia, 1]
    ez = P[ib, 2] - P[ia, 2]
    wx = P[tool, 0] - P[ia, 0]
    wy = P[tool, 1] - P[ia, 1]
    wz = P[tool, 2] - P[ia, 2]
    ee = ex * ex + ey * ey + ez * ez
    s = 0.0 if ee < _EPS else min(max((wx * ex + wy * ey + wz * ez) / ee, 0.0), 1.0)
    dx, dy, dz = wx - s * ex, wy - s * ey, wz - s * ez
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    pen = sp[SP_SELF_R] - d
    if pen <= 0.0 or d < _EPS:
        return False, 0.0
    m = k * pen / d
    f = (m * dx, m * dy, m * dz)
    for a in range(3):
        F[tool, a] += f[a]
        F[ia, a] -= (1.0 - s) * f[a]
        F[ib, a] -= s * f[a]
        g[a] += f[a] - (1.0 - s) * f[a] - s * f[a]
    return True, k * pen


# the tool end's keep-outs and all self springs (dvmc.kernels.selfclear), before the mechanism
from dvmc.kernels.selfclear import (  # noqa: E402, F401
    _closest_params,
    _pair_clearances,
    _self_springs,
)


@njit(cache=True)
def _joint_torque(J, H6, P, F, geo, sp, q, v, q_meas, use_twin, tw, tau_out):
    """``τ_k = v_k·F_k + ω_k·M_k`` over the points joint ``k`` moves (= ``Σ_i J_iᵀ f_i``), plus
    the attitude moment ``m = k_att a × (-ẑ) - c_att ω`` (``a`` the tool axis, wrist_3's y axis),
    joint damping ``-d_k q̇_k``, limit dead zones and the twin spring ``-k_twin (q - q_meas)``
    (:meth:`dvmc.robot.VirtualUR5.total_torque`). Writes ``tau_out`` (6,)."""
    ka, ca = sp[SP_ATT_K], sp[SP_ATT_C]
    mx = -ka * H6[1, 1] - ca * tw[3]
    my = ka * H6[0, 1] - ca * tw[4]
    mz = -ca * tw[5]
    n_pts = P.shape[0]
    for k in range(6):
        Fx = Fy = Fz = 0.0
        Mx, My, Mz = mx, my, mz
        for i in range(n_pts):
            if k < int(geo[i, 0]):
                fx, fy, fz = F[i, 0], F[i, 1], F[i, 2]
                Fx += fx
                Fy += fy
                Fz += fz
                Mx += P[i, 1] * fz - P[i, 2] * fy
                My += P[i, 2] * fx - P[i, 0] * fz
                Mz += P[i, 0] * fy - P[i, 1] * fx
        tau = (J[0, k] * Fx + J[1, k] * Fy + J[2, k] * Fz
               + J[3, k] * Mx + J[4, k] * My + J[5, k] * Mz)
        tau -= sp[SP_D + k] * v[k]
        lo, hi = sp[SP_LO + k], sp[SP_HI + k]
        if q[k] > hi:
            tau -= sp[SP_LIMIT_K] * (q[k] - hi)
        elif q[k] < lo:
            tau -= sp[SP_LIMIT_K] * (q[k] - lo)
        if use_twin:
            tau -= sp[SP_TWIN_K] * (q[k] - q_meas[k])
        tau_out[k] = tau


@njit(cache=True)
def _rho(G, mask, per_component, tot_components):
    """Stall metric, eq. (5): ``ρ = | ‖Σ_i f_i‖ - Σ_i ‖f_i‖ |``. The net force is the same
    either way (the sum of the active groups); the total is ``Σ_g ‖f_g‖`` over the active
    groups, or ``tot_components`` = ``Σ ‖f_c‖`` over every individual component."""
    nx = ny = nz = tot = 0.0
    for g in range(G.shape[0]):
        if mask & (1 << g):
            nx += G[g, 0]
            ny += G[g, 1]
            nz += G[g, 2]
            tot += math.sqrt(G[g, 0] ** 2 + G[g, 1] ** 2 + G[g, 2] ** 2)
    if per_component:
        tot = tot_components
    return abs(math.sqrt(nx * nx + ny * ny + nz * nz) - tot)


@njit(cache=True)
def _mechanism_start(Hs, J, v, Q, goal_active, geo, sp, goal, t, out):
    """What both mechanisms (:func:`mechanism_kernel`, :func:`fitted_mechanism_kernel`) begin
    with: ``out`` zeroed, the body points, the last joint's twist and the tool velocity, the
    goal spring and damper (or the brake) on the tool, the nearest foreign point. Returns
    ``(tw, vt, tot, mask, nearest)``: ρ's running total and the group mask so far."""
    n_pts = geo.shape[0]
    P = out[ROW_POINTS:ROW_POINTS + n_pts]
    F = out[ROW_FORCES:ROW_FORCES + n_pts]
    G = out[ROW_GROUPS:ROW_GROUPS + N_GROUPS]
    out[:, :] = 0.0
    mask = 0
    tool = n_pts - 1
    tot = 0.0

    _frame_points(Hs, geo, P)
    tw = np.zeros(6)
    vt = _tool_twist(J, v, P, tool, tw)

    tot += _goal_section(goal, t, sp, P[tool], vt, goal_active, F[tool], G[G_GOAL],
                         out[ROW_GOAL])
    if goal_active:
        mask |= 1 << G_GOAL
    return tw, vt, tot, mask, _nearest(Q, P[tool])


@njit(cache=True)
def _points_hands(P, hands, hand_vel, sp, vt, tool, use_damper, per_c, F, G):
    """The body points' hand springs (none when ``SP_HUM_K`` is 0) and the unilateral damper
    on the tool (:func:`_hands_section`), the damper's force added to the tool. Returns ρ's
    share and the group bits."""
    tot = _hands_section(P, hands, hand_vel, sp, vt, tool, use_damper, per_c, F, G[G_HUMAN],
                         G[G_DAMPER])
    mask = 1 << G_HUMAN
    if use_damper:
        for a in range(3):
            F[tool, a] += G[G_DAMPER, a]
        mask |= 1 << G_DAMPER
    return tot, mask


@njit(cache=True)
def _mechanism(Hs, J, q, v, q_meas, Q, hands, hand_vel, goal_active, robot_mode, tool_table_z,
               use_damper, use_twin, geo, sp, goal, t, out, tau_out):
    """:func:`mechanism_kernel` on the placements ``Hs`` (7, 4, 4) (``Hs[j]``: ``oMi[j]``)."""
    n_pts = geo.shape[0]
    P = out[ROW_POINTS:ROW_POINTS + n_pts]
    F = out[ROW_FORCES:ROW_FORCES + n_pts]
    G = out[ROW_GROUPS:ROW_GROUPS + N_GROUPS]
    tool = n_pts - 1
    per_c = sp[SP_RHO_COMPONENTS] != 0.0
    tw, vt, tot, mask, nearest = _mechanism_start(Hs, J, v, Q, goal_active, geo, sp, goal, t,
                                                  out)
    mode = robot_mode
    if mode != ROBOT_OFF and Q.shape[0] > 0:
        if mode == ROBOT_FULL:
            tot += _robot_field(P, Q, sp[SP_ROB_K], sp[SP_ROB_SIGMA], per_c, F, G[G_ROBOT])
            mask |= 1 << G_ROBOT
        else:
            tot += _robot_field(P, Q, sp[SP_SAFE_K], sp[SP_SAFE_SIGMA], per_c, F, G[G_SAFETY])
            mask |= 1 << G_SAFETY

    if hands.shape[0] > 0:
        tot_h, mask_h = _points_hands(P, hands, hand_vel, sp, vt, tool, use_damper, per_c, F,
                                      G)
        tot += tot_h
        mask |= mask_h

    acted, tot_t, stop = _table_section(P, geo, sp, tool, tool_table_z, F, G[G_TABLE])
    acted_s, tot_s = _self_springs(P, sp, tool, F, G[G_TABLE])
    if acted or acted_s:
        tot += tot_t + tot_s
        mask |= 1 << G_TABLE
    if stop:
        mask |= TABLE_STOP_BIT

    _joint_torque(J, Hs[6], P, F, geo, sp, q, v, q_meas, use_twin, tw, tau_out)
    return _rho(G, mask, per_c, tot), mask, nearest


@njit(types.Tuple((_F, _I, _F))(_R2, _R2, _R2, _R2, _R2, _R2, _R2, _R1, _R1, _R1, _R2, _R3, _R3,
                                _B, _I, _F, _B, _B, _R2, _R1, _R1, _F, _W2, _W1), cache=True)
def mechanism_kernel(H1, H2, H3, H4, H5, H6, J, q, v, q_meas, Q, hands, hand_vel, goal_active,
                     robot_mode, tool_table_z, use_damper, use_twin, geo, sp, goal, t, out,
                     tau_out):
    """One robot's whole virtual mechanism at time ``t`` (module docstring): body points,
    component forces, joint torque and ρ. ``H1..H6`` the joint placements, ``J`` the WORLD
    Jacobian of joint 6, ``q``, ``v`` the virtual robot's state, then the fields of
    :class:`CycleInputs`."""
    Hs = _stack_frames(H1, H1, H2, H3, H4, H5, H6)
    return _mechanism(Hs, J, q, v, q_meas, Q, hands, hand_vel, goal_active, robot_mode,
                      tool_table_z, use_damper, use_twin, geo, sp, goal, t, out, tau_out)


@njit(types.void(_R1, _R1, _F, _R1, _R1, _R1, _F, _W1, _W1), cache=True)
def servo_kernel(q, q_d, gain, v_max, q_lo, q_hi, dt, q_new, dq):
    """One step of :class:`~dvmc.robot.PositionServoArm`:
    ``v = clip(gain (q_d - q), ±v_max)``, ``q' = clip(q + v dt, q_lo, q_hi)``,
    ``dq = (q' - q)/dt`` (the speed actually achieved). Writes ``q_new`` and ``dq``."""
    for k in range(q.shape[0]):
        v = min(max(gain * (q_d[k] - q[k]), -v_max[k]), v_max[k])
        qn = min(max(q[k] + v * dt, q_lo[k]), q_hi[k])
        dq[k] = (qn - q[k]) / dt
        q_new[k] = qn


@njit(cache=True)
def _table_stop(Hs, P, geo, table_z, axes, v, h, a):
    """:func:`table_stop_kernel` on the placements ``Hs`` (7, 4, 4) (``Hs[j]``: ``oMi[j]``)."""
    n_pts = P.shape[0]
    vn = np.empty(6)
    for k in range(6):
        vn[k] = v[k] + h * a[k]
    row = np.zeros(6)
    changed = False
    for _sweep in range(2):
        for i in range(n_pts):
            gap = P[i, 2] - table_z - geo[i, 5]
            if gap > TABLE_STOP_BAND:
                continue
            b = min(-gap / h, 0.0)
            nj = int(geo[i, 0])
            vz = 0.0
            n2 = 0.0
            for k in range(nj):
                H = Hs[k + 1]
                c = int(axes[k])
                r = H[0, c] * (P[i, 1] - H[1, 3]) - H[1, c] * (P[i, 0] - H[0, 3])
                row[k] = r
                vz += r * vn[k]
                n2 += r * r
            if vz < b and n2 > _EPS:
                s = (b - vz) / n2
                for k in range(nj):
                    vn[k] += s * row[k]
                changed = True
    if changed:
        for k in range(6):
            a[k] = (vn[k] - v[k]) / h
    return changed


@njit(types.boolean(_R2, _R2, _R2, _R2, _R2, _R2, _R2, _R2, _F, _R1, _R1, _F, _W1),
      cache=True)
def table_stop_kernel(H1, H2, H3, H4, H5, H6, P, geo, table_z, axes, v, h, a):
    """The table stop: no body point goes below its stop height ``s_i = table_z + geo[i, 5]``.
    Joint accelerations ``a`` (6,) are corrected in place so that the next velocity
    ``q̇' = q̇ + h q̈`` keeps every point within ``TABLE_STOP_BAND`` of its stop from crossing it
    in this step: with the row ``j_i = ∂z_i/∂q`` (``j_ik = (â_k × (p_i - o_k))_z`` for the
    joints ``k`` that move point ``i``, ``â_k`` joint ``k``'s axis, column ``axes[k]`` of its
    placement's rotation, ``o_k`` its origin), the point's vertical speed must be at least
    ``b_i = min((s_i - z_i)/h, 0)`` (it may descend onto the stop, never below it, and a point
    already below moves down no further; the barrier lifts it). Where ``j_i·q̇' < b_i``:
    ``q̇' ← q̇' + ((b_i - j_i·q̇') / |j_i|²) j_i``, the least-norm joint-velocity change — an
    inelastic stop in Cartesian space, like the joints' hard stops; two Gauss-Seidel sweeps
    over the points. Returns whether any velocity was changed."""
    return _table_stop(_stack_frames(H1, H1, H2, H3, H4, H5, H6), P, geo, table_z, axes, v,
                       h, a)


@njit(cache=True)
def _integrate(q, v, a, h, q_lo, q_hi, v_max, q_new, v_new):
    """The body of :func:`integrate_kernel`."""
    finite = True
    for k in range(q.shape[0]):
        vk = v[k] + h * a[k]
        if vk > v_max[k]:
            vk = v_max[k]
        elif vk < -v_max[k]:
            vk = -v_max[k]
        qk = q[k] + h * vk
        if qk > q_hi[k] and vk > 0.0:
            qk = max(q_hi[k], q[k])
            vk = 0.0
        elif qk < q_lo[k] and vk < 0.0:
            qk = min(q_lo[k], q[k])
            vk = 0.0
        v_new[k] = vk
        q_new[k] = qk
        finite = finite and math.isfinite(qk) and math.isfinite(vk)
    return finite


@njit(types.boolean(_R1, _R1, _R1, _F, _R1, _R1, _R1, _W1, _W1), cache=True)
def integrate_kernel(q, v, a, h, q_lo, q_hi, v_max, q_new, v_new):
    """Semi-implicit Euler: ``q̇' = clip(q̇ + h q̈, -v_max, v_max)``, ``q' = q + h q̇'`` (into
    ``q_new``, ``v_new``), with hard stops at ``[q_lo, q_hi]``: a joint that would pass a stop
    ends on it (or where it was, if it already lay beyond) with its velocity into the stop set
    to 0 (an inelastic stop; it never jumps inward). ``v_max`` [rad/s] per joint (``inf``: no
    bound; the same floats as without the clip). Returns whether the new state is finite."""
    return _integrate(q, v, a, h, q_lo, q_hi, v_max, q_new, v_new)


# the kernels of dvmc.kernels.chain (the virtual UR5's rigid-body algorithms), .fitted (the
# fitted body model), .geometry (the safety checks' gaps) and .step (the whole compiled step),
# re-exported
from dvmc.kernels.chain import (  # noqa: E402, F401
    chain_aba_kernel,
    chain_fk_kernel,
    chain_points_kernel,
    chains_points_kernel,
)
from dvmc.kernels.fitted import (  # noqa: E402, F401
    CSP_CLOSE_C0,
    CSP_CLOSE_FMAX,
    CSP_CLOSE_FREE,
    CSP_CLOSE_R,
    CSP_CUT_HUM,
    CSP_CUT_ROB,
    CSP_CUT_SAFE,
    CSP_HUM_K,
    CSP_HUM_SIGMA,
    CSP_KP_RADIUS,
    CSP_SIZE,
    CSP_TABLE_CLEAR,
    closing_force,
    fitted_mechanism_kernel,
    foreign_capsules_kernel,
    frame_points_kernel,
    gap_energy,
    gap_force,
)
from dvmc.kernels.geometry import (  # noqa: E402, F401
    _segment_distance,
    arm_clearances,
    body_gaps_series,
    capsule_gaps,
    near_sets_kernel,
    point_set_gaps_kernel,
    self_gaps_series,
    stale_shift_kernel,
)
from dvmc.kernels.step import pack_constants, robot_step_kernel  # noqa: E402, F401
