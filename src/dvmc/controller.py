"""One robot's virtual model controller (paper Sections III-A and IV).

Each control cycle the controller builds its virtual mechanism from its latest observation —
its own measured joints, the other robots' published body points, the perceived hand keypoints —
simulates the virtual UR5 under those forces for ``Δt`` and returns the joint target ``q_d``:

* goal spring (:class:`~dvmc.components.TanhSpring`) and damper between the tool and the filtered
  moving goal (eqs. 1-2);
* Gaussian avoidance springs (eq. 3) between every one of its 12 body points and every body point
  of every other robot;
* Gaussian springs between its 12 body points and the **nearest keypoint of each hand**, plus the
  unilateral saturating damper (eq. 4) between the tool and the nearest keypoint of each hand. Using
  one keypoint per hand and body point keeps the force from a hand bounded by
  ``12 · |f_max|`` whatever the number of keypoints (21 for MediaPipe);
* a one-sided table barrier on every body point (:class:`~dvmc.components.PlaneBarrier`), with a
  higher effective surface under the tool while a block is held (the agent sets it);
* the virtual robot's own joint damping, joint-limit dead zones and attitude spring.

Priority modes (Section III-B) switch components off: a prioritised robot drops its robot
avoidance; a robot yielding to another suspends its goal spring. Human avoidance is never switched
off: there is no flag for it. While the goal spring is suspended the tool's damper stays, acting
against the tool's absolute velocity (a brake, not a goal).

With ``body=BodyParams(avoidance="fitted")`` (:mod:`dvmc.body.points`; the default) the robot,
hand and table springs act on the fitted capsules that enclose the robot instead of the 12 points
(``BodyParams.points()``): one Gaussian spring per pair of capsules on their surface gap, at
their closest points, the other robots' capsules rebuilt from their published body points
(:func:`dvmc.kernels.fitted_mechanism_kernel`).

The controller holds no reference to any other agent or to the world; it only sees an
:class:`Observation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from dvmc import kernels as K
from dvmc.body.points import HAND_RADIUS_M, BodyParams, fitted_tables
from dvmc.body.selfpairs import forearm_clearance_geometry, shoulder_clearance_geometry
from dvmc.capsules import CAPSULE_RADII, CAPSULES
from dvmc.components import (
    GaussianSpring,
    MovingGoal,
    PlaneBarrier,
    SegmentKeepOut,
    TanhSpring,
    UnilateralSaturatingDamper,
)
from dvmc.config import bounds, check_fields, flag
from dvmc.errors import (
    ConfigError,
    DvmcError,
    as_points,
    as_vector,
    check_finite,
)
from dvmc.kernels import (
    GOAL_DELTA,
    GOAL_LAW,
    GOAL_SIZE,
    GOAL_START,
    GOAL_T,
    GOAL_T0,
    GROUPS,
    LAW_LINEAR,
    LAW_MINIMUM_JERK,
    OUT_ROWS,
    ROBOT_FULL,
    ROBOT_OFF,
    ROBOT_SAFETY,
    ROW_FORCES,
    ROW_GOAL,
    ROW_GROUPS,
    ROW_POINTS,
    SP_SIZE,
    TABLE_STOP_BIT,
    CycleInputs,
    fitted_mechanism_kernel,
    mechanism_kernel,
    pack_constants,
    robot_step_kernel,
)
from dvmc.kernels.fitted import CSP_BAND, CSP_BAND_GAIN, CSP_HUM_CAP, CSP_HUM_EXEMPT
from dvmc.kernels.step import STEP_NONFINITE_RHO, compiled_entry
from dvmc.messages import N_HAND_KEYPOINTS
from dvmc.neighbourhood import spring_cutoff
from dvmc.robot import (
    DEFAULT_BODY_POINTS,
    N_POINTS,
    NQ,
    TOOL_INDEX,
    UR5Model,
    VirtualRobotParams,
    VirtualUR5,
)

#: what ρ (eq. 5) sums over: the component groups (dvmc) or every individual component (paper)
RHO_OVER = ("groups", "components")

_EMPTY_POINTS = np.zeros((0, 3))
_EMPTY_POINTS.setflags(write=False)
_NO_HANDS = np.zeros((0, N_HAND_KEYPOINTS, 3))
_NO_HANDS.setflags(write=False)
_NO_CAPSULES = np.zeros((0, 3))  # the compiled step's capsule output with the 12 points


SELF_CLEARANCE_POINTS = (1, 4)
"""The body points (of :data:`dvmc.robot.DEFAULT_BODY_POINTS`) at the ends of the upper arm:
the shoulder-lift joint's origin and the elbow, the segment the self-clearance spring keeps the
tool away from (:attr:`ControllerParams.self_clearance`; off for a body point table whose points
1 and 4 are not both on the upper arm)."""

GOAL_DAMPING_MASS_KG = 8.0
"""Reference tool mass [kg] of the default goal damper (damping ratio 0.7 for it): the virtual
UR5's effective translational mass at the tool, ``1 / (e_zᵀ J M⁻¹ Jᵀ e_z)``, is 5.2 / 5.8 /
8.3 kg (5th / 50th / 95th percentile over a two-robot task, armature included), so the goal
spring is damped at ζ ≥ 0.7 along z in most poses. (Before: 2 kg, ζ ≈ 0.4 on the real mass.
The overshoot at the end of a descent, where the saturated goal force brakes, is about the same;
what changed is how close the tool rests: when the gripper is commanded, the tool is 1.0 mm
(median) off the grasp position instead of 3.1 mm, README "The MuJoCo world".)"""
BRAKE_MASS_KG = 2.0
"""Reference mass [kg] of the default yield brake (:attr:`ControllerParams.brake_damping`): the
goal damper's reference before :data:`GOAL_DAMPING_MASS_KG`, so a yielding robot is braked as
before."""


def _damping_for(k: float, mass_kg: float) -> float:
    """``c = 2 ζ sqrt(k m)`` with ζ = 0.7: the damper of a spring ``k`` [N/m] on a mass ``m``."""
    return 2.0 * 0.7 * math.sqrt(k * mass_kg)


@dataclass(frozen=True)
class ControllerParams:
    """The parameters of one robot's virtual mechanism. Defaults: the paper's "Medium" set.

    ``goal_spring`` TanhSpring (2000 N/m, 20 N), ``goal_damping`` [N s/m] on the tool relative to
    the moving goal (default ``2·0.7·sqrt(k·8 kg)``: damping ratio 0.7 for the virtual UR5's
    effective tool mass, :data:`GOAL_DAMPING_MASS_KG`, 177 N s/m at 2000 N/m; the paper gives
    no value), ``brake_damping`` [N s/m] the tool brake ``-c_b ẋ_EE`` that alone acts on the
    tool while the robot yields (default ``2·0.7·sqrt(k·2 kg)``, 89 N s/m: the others'
    avoidance springs must push a yielding robot out of their way; braked with the goal
    damper's 177 N s/m, three robots A 0 completed at 84 s instead of 63 s),
    ``goal_speed`` [m/s] of the goal filter (0.4),
    ``time_law`` (minimum jerk by default);
    ``robot_avoidance`` Gaussian (-900 N/m, -40 N → σ ≈ 0.073 m) or None (an aggressive robot that
    does not avoid); ``human_avoidance`` Gaussian (σ 0.18 m, -60 N); ``human_damper`` optional
    unilateral damper (paper: c0 150 N s/m, R 0.5 m, f_max 50 N); ``priority_safety`` a short-range
    Gaussian spring (σ 0.05 m, -40 N) that replaces robot avoidance while the robot is prioritised,
    so a prioritised robot passes close to a yielding one but does not touch it (None: the paper's
    strict rule, no robot avoidance at all while prioritised); ``table`` barrier and the body's
    clearance above the table ``table_clearance`` [m] (0.07: more than the thickest link
    capsule, 0.06 m); ``table_z`` table top height.

    ``self_clearance`` (:class:`~dvmc.components.SegmentKeepOut`, default 4000 N/m, 0.15 m;
    None: off): a unilateral spring that keeps the tool at least ``radius`` from the robot's
    own upper arm (the segment between the body points at the shoulder and at the elbow,
    :data:`SELF_CLEARANCE_POINTS`), ``f = k (R - d) u`` on the tool for ``d < R`` and zero
    beyond, the opposite force on the arm, acting always (:func:`dvmc.kernels._self_clearance`);
    with its ``shoulder_margin`` and ``forearm_margin`` also the tool end's segment kept off
    the own shoulder's and the own forearm's (:class:`~dvmc.components.SegmentPairKeepOut`,
    keep-out radius the two capsule radii of
    :func:`dvmc.body.selfpairs.shoulder_clearance_geometry` and
    :func:`~dvmc.body.selfpairs.forearm_clearance_geometry` plus the margin; the rows of
    :func:`dvmc.kernels.selfclear._pair_clearances`).
    A robot pushed toward its own base (a yielding robot, goal spring off, before a person's
    hand) would otherwise fold its upper arm onto the tool and onto the block in its gripper.

    ``table_stop_margin`` [m] (default 0.005; None: off): besides the barrier (a force, which
    several hands pushing a fast arm can overpower), every body point has a table stop at the
    radius of its thickest link capsule (:data:`dvmc.capsules.CAPSULE_RADII`; the tool centre
    point: 0) plus this margin above ``table_z``; a point within
    ``dvmc.kernels.TABLE_STOP_BAND`` of it has its downward speed capped so that it lands on
    the stop at the end of the cycle, and a point below it moves down no further
    (:func:`dvmc.kernels.table_stop_kernel`, after ABA: an inelastic stop like the joints' hard
    stops), so no link capsule of the virtual robot reaches the table, nor the tool centre
    point the table top. It never acts while the barrier holds (the links' stops lie below the
    barrier's surface; the tool's lies below the 15 mm block centres it grasps at: it acts
    only on a tool driven at the table). Not a scenario key: the Python API's switch.

    Two switches choose between the paper's rule and dvmc's default (``docs/paper-map.md``):
    ``goal_damper_saturates`` (default True: the goal damper's force is capped at the goal
    spring's ``f_max``; the paper's eq. 1 has no cap) and ``rho_over`` (``"groups"``, the
    default: ρ of eq. 5 sums the norms of the six component groups' net forces; ``"components"``:
    the paper's sum over every individual spring and damper).
    """

    goal_spring: TanhSpring = field(default_factory=lambda: TanhSpring(2000.0, 20.0))
    goal_damping: float | None = field(
        default=None, metadata=bounds(0.0, 1e4, "N s/m", optional=True))
    brake_damping: float | None = field(
        default=None, metadata=bounds(0.0, 1e4, "N s/m", optional=True))
    goal_speed: float = field(default=0.4, metadata=bounds(1e-3, 5.0, "m/s"))
    time_law: str = "minimum_jerk"
    robot_avoidance: GaussianSpring | None = field(
        default_factory=lambda: GaussianSpring(stiffness=-900.0, f_max=-40.0)
    )
    human_avoidance: GaussianSpring = field(
        default_factory=lambda: GaussianSpring(sigma=0.18, f_max=-60.0)
    )
    human_damper: UnilateralSaturatingDamper | None = None
    priority_safety: GaussianSpring | None = field(
        default_factory=lambda: GaussianSpring(sigma=0.05, f_max=-40.0)
    )
    table: PlaneBarrier = field(default_factory=lambda: PlaneBarrier(f_max=150.0, sigma=0.005))
    table_clearance: float = field(default=0.07, metadata=bounds(0.0, unit="m"))
    table_z: float = field(default=0.0, metadata=bounds())
    virtual: VirtualRobotParams = field(default_factory=VirtualRobotParams)
    goal_damper_saturates: bool = field(default=True, metadata=flag())
    rho_over: str = "groups"
    table_stop_margin: float | None = field(
        default=0.005, metadata=bounds(0.0, unit="m", optional=True))
    self_clearance: SegmentKeepOut | None = field(default_factory=SegmentKeepOut)

    def __post_init__(self) -> None:
        if not isinstance(self.goal_spring, TanhSpring):
            raise ConfigError("goal_spring", self.goal_spring, "must be a TanhSpring")
        if self.goal_damping is None:
            object.__setattr__(self, "goal_damping",
                               _damping_for(self.goal_spring.stiffness, GOAL_DAMPING_MASS_KG))
        if self.brake_damping is None:
            object.__setattr__(self, "brake_damping",
                               _damping_for(self.goal_spring.stiffness, BRAKE_MASS_KG))
        check_fields(self)
        if self.time_law not in ("linear", "minimum_jerk"):
            raise ConfigError("time_law", self.time_law, "must be 'linear' or 'minimum_jerk'")
        for name in ("robot_avoidance", "human_avoidance", "priority_safety"):
            s = getattr(self, name)
            if s is None and name != "human_avoidance":
                continue
            if not isinstance(s, GaussianSpring):
                raise ConfigError(name, s, "must be a GaussianSpring")
            if not s.repulsive:
                raise ConfigError(f"{name}.stiffness", s.stiffness, "must be < 0 (repulsive)")
        if self.self_clearance is not None and not isinstance(self.self_clearance,
                                                              SegmentKeepOut):
            raise ConfigError("self_clearance", self.self_clearance, "must be a SegmentKeepOut")
        if self.rho_over not in RHO_OVER:
            raise ConfigError("rho_over", self.rho_over, f"must be one of {', '.join(RHO_OVER)}")


class Observation(NamedTuple):
    """What a controller knows at the start of a cycle (immutable; a NamedTuple, cheap to build
    every cycle).

    ``q_measured`` (6,) the physical arm's joints; ``robot_points`` (M, 3) the latest published
    body points of all other robots (M = 12 per robot, possibly 0); ``hands`` (H, 21, 3) perceived
    hand keypoints and ``hand_velocities`` (H, 21, 3) their estimated velocities (zeros if unknown);
    ``goal_active`` False while yielding to a prioritised robot; ``robot_avoidance_active`` False
    while prioritised; ``tool_table_z`` the effective table height under the tool.
    """

    q_measured: np.ndarray
    robot_points: np.ndarray = _EMPTY_POINTS
    hands: np.ndarray = _NO_HANDS
    hand_velocities: np.ndarray | None = None
    goal_active: bool = True
    robot_avoidance_active: bool = True
    tool_table_z: float | None = None


class ControlOutput(NamedTuple):
    """Result of one cycle: ``q_d`` and the virtual mechanism's state at the cycle start.

    :attr:`forces` maps component group → net force vector (3,) summed over the points it acts
    on (``goal``, ``robot_avoidance``, ``priority_safety``, ``human_avoidance``, ``human_damper``,
    ``table``: the active ones); ``rho`` the stall metric (eq. 5) over these groups; ``points``
    (12, 3) virtual body points; ``nearest_robot_m`` the distance from the tool to the closest
    foreign robot point; ``group_forces`` (6, 3) all groups in the order of
    :data:`dvmc.kernels.GROUPS` and ``group_mask`` which of them are active (bit g: group g).
    All arrays are read-only.
    """

    q_d: np.ndarray
    points: np.ndarray
    tool: np.ndarray
    goal: np.ndarray
    rho: float
    point_forces: np.ndarray
    group_forces: np.ndarray
    group_mask: int
    nearest_robot_m: float = math.inf

    @property
    def forces(self) -> dict[str, np.ndarray]:
        """Net force (3,) of every active component group, by name."""
        return _active_groups(self.group_forces, self.group_mask)


def _active_groups(group_forces: np.ndarray, mask: int) -> dict[str, np.ndarray]:
    return {name: group_forces[g] for g, name in enumerate(GROUPS) if mask >> g & 1}


_F64 = np.dtype(np.float64)
_ND = np.ndarray
_empty = np.empty
#: the compiled step's entry point (the kernel without its dispatcher: dvmc.kernels.step)
_robot_step = compiled_entry(robot_step_kernel)
_VEC3 = (3,)
_Q_SHAPE = (NQ,)
_OUT_SHAPE, _QVA_SHAPE = (OUT_ROWS, 3), (3, NQ)
_POINTS = slice(ROW_POINTS, ROW_POINTS + N_POINTS)
_FORCES = slice(ROW_FORCES, ROW_FORCES + N_POINTS)
_GROUPS = slice(ROW_GROUPS, ROW_GROUPS + len(GROUPS))
_TOOL_ROW = ROW_POINTS + TOOL_INDEX
_NOT_STOP_BIT = ~TABLE_STOP_BIT
_new_tuple = tuple.__new__  # CycleInputs without the NamedTuple constructor's Python frame


def _f64(name: str, a, ndim: int) -> np.ndarray:
    """``a`` as a float64 array of ``ndim`` dimensions whose last axis is 3 (no copy if it is)."""
    if type(a) is np.ndarray and a.dtype is _F64 and a.ndim == ndim and (
            ndim == 1 or a.shape[-1] == 3):
        return a  # the per-cycle case
    if ndim == 1:  # q_measured: its length is checked by the caller
        try:
            a = np.asarray(a, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(name, repr(a)[:60], "must be numbers") from exc
    else:
        a = as_points(name, a, allow_nonfinite=True)  # NaN is traced after the kernel
    if a.ndim != ndim:
        want = {1: "(6,)", 2: "(M, 3)", 3: "(H, K, 3)"}[ndim]
        raise ConfigError(name, a.shape, f"must be shaped {want}")
    return a


def _kernel_params(p: ControllerParams, model: UR5Model) -> np.ndarray:
    """The constant parameter vector of :func:`dvmc.kernels.mechanism_kernel` (``SP_*``)."""
    sp = np.zeros(SP_SIZE)
    sp[K.SP_GOAL_K] = p.goal_spring.stiffness
    sp[K.SP_GOAL_FMAX] = p.goal_spring.f_max
    sp[K.SP_GOAL_C] = p.goal_damping
    sp[K.SP_BRAKE_C] = p.brake_damping
    if p.robot_avoidance is not None:
        sp[K.SP_ROB_K], sp[K.SP_ROB_SIGMA] = p.robot_avoidance.stiffness, p.robot_avoidance.sigma
    if p.priority_safety is not None:
        sp[K.SP_SAFE_K], sp[K.SP_SAFE_SIGMA] = p.priority_safety.stiffness, p.priority_safety.sigma
    sp[K.SP_HUM_K], sp[K.SP_HUM_SIGMA] = p.human_avoidance.stiffness, p.human_avoidance.sigma
    if p.human_damper is not None:
        d = p.human_damper
        sp[K.SP_DAMP_C0], sp[K.SP_DAMP_R], sp[K.SP_DAMP_FMAX] = d.c0, d.radius, d.f_max
    sp[K.SP_TABLE_FMAX], sp[K.SP_TABLE_SIGMA] = p.table.f_max, p.table.sigma
    sp[K.SP_TABLE_Z] = p.table_z
    v = p.virtual
    sp[K.SP_LIMIT_K], sp[K.SP_TWIN_K] = v.limit_stiffness, v.twin_stiffness
    sp[K.SP_ATT_K], sp[K.SP_ATT_C] = v.attitude_stiffness, v.attitude_damping
    sp[K.SP_D:K.SP_D + NQ] = v.joint_damping
    q_min, q_max = v.joint_range(model)
    sp[K.SP_LO:K.SP_LO + NQ] = q_min + v.limit_margin
    sp[K.SP_HI:K.SP_HI + NQ] = q_max - v.limit_margin
    sp[K.SP_GOAL_DAMPER_SATURATES] = 1.0 if p.goal_damper_saturates else 0.0
    sp[K.SP_RHO_COMPONENTS] = 1.0 if p.rho_over == "components" else 0.0
    ia, ib = SELF_CLEARANCE_POINTS
    upper_arm = model.point_geometry[ia, 0] == model.point_geometry[ib, 0] == 2.0
    if p.self_clearance is not None and upper_arm:
        sp[K.SP_SELF_K] = p.self_clearance.stiffness
        sp[K.SP_SELF_R] = p.self_clearance.radius
    sp[K.SP_SELF_A], sp[K.SP_SELF_B] = SELF_CLEARANCE_POINTS
    keep = p.self_clearance
    if keep is not None:
        rows = ((keep.shoulder_margin, shoulder_clearance_geometry),
                (keep.forearm_margin, forearm_clearance_geometry))
        for j, (margin, geometry) in enumerate(rows):
            geo = geometry(model) if margin is not None else None
            if geo is None:
                continue
            sp[K.SP_PK_K] = keep.stiffness
            sp[K.SP_PK_P0], sp[K.SP_PK_P1] = geo.p0, geo.p1
            row = K.SP_PK_ROWS + j * K.PK_ROW
            sp[row + K.PK_R] = geo.radii + margin
            sp[row + K.PK_A], sp[row + K.PK_B] = geo.a, geo.b
            sp[row + K.PK_MU0], sp[row + K.PK_MU1] = geo.mu0, geo.mu1
            sp[row + K.PK_L0], sp[row + K.PK_L1] = geo.lam0, geo.lam1
    return sp


def table_stops(p: ControllerParams, point_geometry: np.ndarray) -> np.ndarray:
    """Per body point (12,) (``point_geometry``: :attr:`dvmc.robot.UR5Model.point_geometry`) the
    height above ``table_z`` of its table stop: the largest radius
    of the link capsules it belongs to plus ``p.table_stop_margin``; the tool centre point's
    (no radius: its own table contact is ``z_tcp < table_z``) ``p.table_stop_margin``, below
    the block centres it grasps at; ``-inf`` for every point when the stop is off."""
    out = np.full(N_POINTS, -np.inf)
    if p.table_stop_margin is None:
        return out
    for (a, b), r in zip(CAPSULES, CAPSULE_RADII, strict=True):
        out[a:b + 1] = np.maximum(out[a:b + 1], r + p.table_stop_margin)
    out[TOOL_INDEX] = p.table_stop_margin
    # points whose height no joint changes (on the base link, or at the shoulder-lift joint's
    # origin: the shoulder) need no stop
    joint, offset = point_geometry[:, 0], point_geometry[:, 1:4]
    out[(joint <= 1) | ((joint == 2) & ~offset.any(axis=1))] = -np.inf
    return out


CAPSULE_TABLE_CLEARANCE_M = 0.01
"""With the fitted avoidance: the table barrier holds every judged capsule's surface this far
above the table top (the body margin, :data:`dvmc.body.fit.MARGIN_M`)."""


def _gap_cutoff(k: float, sigma: float) -> float:
    """The gap beyond which a surface-gap spring of stiffness ``k`` and ``σ`` pulls with less
    than :data:`dvmc.neighbourhood.FORCE_THRESHOLD_N` (:func:`~dvmc.neighbourhood.
    spring_cutoff`; 0 for a spring that is off)."""
    if k == 0.0 or sigma <= 0.0:
        return 0.0
    return spring_cutoff(sigma, k * sigma * math.exp(-0.5))


def fitted_inputs(p: ControllerParams, model: UR5Model, sp: np.ndarray,
                  sigma_scale: float = 1.0, hand_sigma_scale: float | None = None,
                  safety_sigma_scale: float | None = None, hand_exempt_mask: int = 0,
                  hand_force_cap: float | None = None, contact_band: float = 0.0,
                  band_gain: float = 0.0,
                  closing: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The constant inputs of :func:`dvmc.kernels.fitted_mechanism_kernel`: ``(sp`` with the
    12 points' hand spring off, ``cgeo`` (2C, 8), ``ctab`` (C, 3), ``csp``); every avoidance
    spring's σ times ``sigma_scale`` (the hand springs': ``hand_sigma_scale``, the priority
    safety spring's: ``safety_sigma_scale``, default the same) and its stiffness divided by
    it (the same peak force, :attr:`dvmc.body.points.BodyParams.sigma_scale`); no hand springs
    on the capsules of the bit set ``hand_exempt_mask``, and while prioritised one hand's
    springs summed to at most ``hand_force_cap`` times their peak ``|f_max|`` (None: no bound;
    :attr:`~dvmc.body.points.BodyParams.hand_force_cap`); the contact band's barrier below
    the gap ``contact_band`` with ``band_gain`` (0: off;
    :attr:`~dvmc.body.points.BodyParams.contact_band`); ``closing`` the closing damper's
    ``(c0, radius, f_max, v_free)`` (``c0`` 0: off;
    :attr:`~dvmc.body.points.BodyParams.closing_damping`)."""
    hs = sigma_scale if hand_sigma_scale is None else hand_sigma_scale
    ss = sigma_scale if safety_sigma_scale is None else safety_sigma_scale
    base = np.array([[j, *off] for j, off in DEFAULT_BODY_POINTS], dtype=float)
    base[TOOL_INDEX, 2] = model.point_geometry[TOOL_INDEX, 2]
    if not np.array_equal(model.point_geometry, base):
        raise ConfigError("body_points", "custom", "the fitted avoidance rebuilds other robots' "
                          "frames from the default body points (dvmc.robot.DEFAULT_BODY_POINTS)")
    geo, radii, fgeo, frad, mask = fitted_tables()
    sp_fit = sp.copy()
    sp_fit[K.SP_HUM_K] = 0.0
    for ik, isg, sc in ((K.SP_ROB_K, K.SP_ROB_SIGMA, sigma_scale),
                        (K.SP_SAFE_K, K.SP_SAFE_SIGMA, ss)):
        sp_fit[ik] /= sc
        sp_fit[isg] *= sc
    cgeo = np.ascontiguousarray(np.column_stack([geo, fgeo]))
    ctab = np.ascontiguousarray(np.column_stack([radii, mask, frad]))
    csp = np.zeros(K.CSP_SIZE)
    csp[K.CSP_KP_RADIUS] = HAND_RADIUS_M
    csp[K.CSP_HUM_K] = p.human_avoidance.stiffness / hs
    csp[K.CSP_HUM_SIGMA] = p.human_avoidance.sigma * hs
    csp[K.CSP_TABLE_CLEAR] = CAPSULE_TABLE_CLEARANCE_M
    # each spring left out where its force is below the broad phase's threshold (0.01 N)
    for i_cut, ik, isg in ((K.CSP_CUT_ROB, K.SP_ROB_K, K.SP_ROB_SIGMA),
                           (K.CSP_CUT_SAFE, K.SP_SAFE_K, K.SP_SAFE_SIGMA)):
        csp[i_cut] = _gap_cutoff(sp_fit[ik], sp_fit[isg])
    csp[K.CSP_CUT_HUM] = _gap_cutoff(csp[K.CSP_HUM_K], csp[K.CSP_HUM_SIGMA])
    csp[CSP_HUM_EXEMPT] = float(hand_exempt_mask)
    if hand_force_cap is not None:
        csp[CSP_HUM_CAP] = hand_force_cap * abs(p.human_avoidance.f_max)
    csp[CSP_BAND] = contact_band
    csp[CSP_BAND_GAIN] = band_gain
    (csp[K.CSP_CLOSE_C0], csp[K.CSP_CLOSE_R], csp[K.CSP_CLOSE_FMAX],
     csp[K.CSP_CLOSE_FREE]) = closing
    for a in (sp_fit, cgeo, ctab, csp):
        a.setflags(write=False)
    return sp_fit, cgeo, ctab, csp


class VMController:
    """One robot's VMC controller: ``step(obs, t, dt) → ControlOutput`` (``q_d`` for the arm).

    ``body`` (:class:`dvmc.body.points.BodyParams`, default: the fitted capsules): with
    ``avoidance="fitted"`` the robot, hand and table springs act on the fitted capsules
    (:func:`dvmc.kernels.fitted_mechanism_kernel`) instead of between the 12 body points;
    :attr:`capsule_ends` then holds the virtual capsule ends and their forces of the last
    cycle."""

    def __init__(self, model: UR5Model, q0: np.ndarray, params: ControllerParams | None = None,
                 *, body: BodyParams | None = None):
        self.model = model
        self.params = params or ControllerParams()
        self.body = BodyParams() if body is None else body
        if not isinstance(self.body, BodyParams):
            raise ConfigError("body", self.body, "must be a dvmc.body.BodyParams")
        self.capsule_ends: np.ndarray | None = None
        self.virtual = VirtualUR5(model, as_vector("q0", q0, NQ), self.params.virtual)
        kin = self.virtual.kinematics()
        p = self.params
        # per body point: joint, offset, table clearance (the tool's is 0: it grasps there)
        lift = np.full((N_POINTS, 1), p.table_clearance)
        lift[TOOL_INDEX] = 0.0
        self._geo = np.column_stack([model.point_geometry, lift,
                                     table_stops(p, model.point_geometry)])
        self._axes = model.joint_axes
        self._sp = _kernel_params(p, model)
        self._fitted = self.body.fitted_avoidance
        if self._fitted:
            self._sp_fit, self._cgeo, self._ctab, self._csp = fitted_inputs(
                p, model, self._sp, self.body.sigma_scale, self.body.hand_sigma_scale,
                self.body.safety_sigma_scale, self.body.hand_exempt_mask,
                self.body.hand_force_cap, self.body.contact_band, self.body.band_gain,
                (self.body.closing_damping, self.body.closing_radius,
                 self.body.closing_force_max, self.body.closing_free_speed))
            self._H0 = model.base_placement
            self._const = pack_constants(self._sp_fit, self._geo, model.chain,
                                         model.base_placement, self.virtual.stop_lo,
                                         self.virtual.stop_hi, self._csp, self._cgeo, self._ctab,
                                         self.virtual.speed_max)
            self._cout_shape = (2 * len(self._cgeo), 3)
        else:
            self._const = pack_constants(self._sp, self._geo, model.chain, model.base_placement,
                                         self.virtual.stop_lo, self.virtual.stop_hi,
                                         speed_max=self.virtual.speed_max)
        self._twin = p.virtual.twin_stiffness > 0
        self._avoids_robots = p.robot_avoidance is not None
        self._has_safety = p.priority_safety is not None
        self._has_damper = p.human_damper is not None
        self._pin_model = model.model
        #: the tool point's operational frame (UR5Model adds one per body point)
        self._tool_frame = model.model.getFrameId(f"dvmc_point_{TOOL_INDEX}")
        self._substeps = p.virtual.substeps
        # the last observation arrays found well-formed (_kernel_args)
        self._seen_points: np.ndarray | None = None
        self._seen_n_points = 0
        self._seen_hands: tuple = (None, None, None)
        self._goal_vec = np.zeros(GOAL_SIZE)
        self._set_goal(MovingGoal(kin.tool, kin.tool, p.goal_speed, 0.0, p.time_law))
        self._target = kin.tool.copy()
        self.last: ControlOutput | None = None

    @property
    def table_lift(self) -> np.ndarray:
        """Per body point clearance above ``table_z`` of its effective table surface (12,)."""
        return self._geo[:, 4].copy()

    def _set_goal(self, goal: MovingGoal) -> None:
        self._goal = goal
        g = np.empty(GOAL_SIZE)
        g[GOAL_START:GOAL_START + 3] = goal.start
        g[GOAL_DELTA:GOAL_DELTA + 3] = goal.goal - goal.start
        g[GOAL_T0], g[GOAL_T] = goal.t0, goal.duration
        g[GOAL_LAW] = LAW_LINEAR if goal.time_law == "linear" else LAW_MINIMUM_JERK
        self._goal_vec = g

    # ------------------------------------------------------------------ goal management
    @property
    def target(self) -> np.ndarray:
        """The current waypoint ``x_goal`` (where the moving goal is heading)."""
        return self._target

    def goal_settled(self, t: float) -> bool:
        """True once the moving goal has reached the waypoint (``t ≥ t0 + T``, eq. 2)."""
        return self._goal.settled(t)

    @property
    def moving_goal(self) -> MovingGoal:
        """The filtered goal of eq. (2) the goal spring pulls toward."""
        return self._goal

    def set_target(self, target: np.ndarray, t: float, speed: float | None = None) -> None:
        """Start a new moving goal from the current virtual tool position toward ``target``."""
        target = as_points("target", target).reshape(3)
        start = self._virtual_tool()
        self._set_goal(MovingGoal(start, target,
                                  self.params.goal_speed if speed is None else speed, t,
                                  self.params.time_law))
        self._target = target.copy()

    def _virtual_tool(self) -> np.ndarray:
        """The virtual robot's tool point now (3,): Pinocchio's forward kinematics and the tool
        point's frame alone, the very floats of ``self.virtual.kinematics().tool`` (the same
        joint and frame placements, without the Jacobians and the other frames)."""
        vr = self.virtual
        pin.forwardKinematics(self._pin_model, vr.data, vr.q)
        return pin.updateFramePlacement(self._pin_model, vr.data,
                                        self._tool_frame).translation.copy()

    def restart_goal(self, t: float) -> None:
        """Restart the filter from the current tool toward the same target (after yielding)."""
        self.set_target(self._target, t)

    def lead_goal(self, offset: np.ndarray) -> None:
        """Let the current moving goal head for ``target + offset`` [m] (a goal that leads),
        its start, start time and duration kept: eq. (2) with ``x_goal + offset`` for
        ``x_goal``, so ``x_g(t)`` moves by ``s(t)·Δoffset``. :attr:`target` stays the
        waypoint; the next :meth:`set_target` drops the offset."""
        g = self._goal
        if type(offset) is _ND and offset.dtype is _F64 and offset.shape == _VEC3:
            end = self._target + offset
            d = end - g.start
            dist = math.sqrt(d.dot(d))   # numpy.linalg.norm's very sum and root
            if not math.isfinite(dist):  # a non-finite offset: refused below
                end = self._target + as_vector("offset", offset, 3)
        else:
            end = self._target + as_vector("offset", offset, 3)
            dist = float(np.linalg.norm(end - g.start))
        speed = dist / g.duration if g.duration > 0.0 and dist > 0.0 else g.speed
        if math.isfinite(dist) and 0.0 < speed < math.inf:
            # a finite goal of a positive finite speed from the checked start (read-only) and
            # time: the constructor's goal, without its checks and copies
            end.setflags(write=False)
            self._set_goal(MovingGoal.of_checked(g.start, end, speed, g.t0, g.time_law))
        else:
            self._set_goal(MovingGoal(g.start, end, speed, g.t0, g.time_law))

    # ------------------------------------------------------------------ the mechanism
    def _kernel_args(self, obs: Observation) -> CycleInputs:
        """The observation-dependent input of :func:`dvmc.kernels.mechanism_kernel`.

        Shapes and dtypes are checked here (the compiled kernel does no bounds checking); NaN is
        caught after the kernel, by :meth:`_refuse_non_finite`."""
        qm, Q, hands, hv, goal_active, avoid_active, tz = obs
        # the per-cycle case (float64 arrays of the right rank) is checked inline, the rest by
        # _f64; an array checked on the previous cycle (the agent hands the same foreign points
        # and hands on until they change) is not checked again
        if Q is self._seen_points:
            n_points = self._seen_n_points
        else:
            if type(Q) is _ND and Q.dtype is _F64 and Q.ndim == 2 and Q.shape[1] == 3:
                self._seen_points = Q
                self._seen_n_points = n_points = len(Q)
            else:
                Q = _f64("robot_points", Q, 2)
                n_points = len(Q)
        mode = ROBOT_OFF
        if n_points and self._avoids_robots:
            if avoid_active:
                mode = ROBOT_FULL
            elif self._has_safety:
                mode = ROBOT_SAFETY
        seen = self._seen_hands
        if hands is seen[0] and hv is seen[1]:
            hands, hv, use_damper = seen[2]
        else:
            hands_in, hv_in = hands, hv
            hands, hv, use_damper = checked = self._hand_args(hands, hv)
            if hands is hands_in and (hv_in is None or type(hv_in) is _ND and (
                    hv is hv_in or not use_damper)):   # (nothing converted that is read)
                self._seen_hands = (hands_in, hv_in, checked)
        use_twin = self._twin and qm is not None
        if qm is None:
            qm = self.virtual.q
        else:
            if not (type(qm) is _ND and qm.dtype is _F64):
                qm = _f64("q_measured", qm, 1)
            if qm.shape != _Q_SHAPE:
                raise ConfigError("q_measured", qm.shape, f"must be ({NQ},)")
        if tz is None:
            tz = math.nan  # the kernel's "no override"
        elif type(tz) is not float or not math.isfinite(tz):
            tz = check_finite("tool_table_z", tz)
        return _new_tuple(CycleInputs, (qm, Q, hands, hv, bool(goal_active), mode, tz,
                                        use_damper, use_twin))

    def _hand_args(self, hands, hv) -> tuple[np.ndarray, np.ndarray, bool]:
        """Checked hands (H, K, 3), the velocities the kernel reads (the hands themselves
        without the damper) and whether the damper acts."""
        if not (type(hands) is _ND and hands.dtype is _F64 and hands.ndim == 3
                and hands.shape[2] == 3):
            hands = _f64("hands", hands, 3)
        n_hands = len(hands)
        if n_hands and hands.shape[1] == 0:
            raise ConfigError("hands", hands.shape, "must have at least one keypoint per hand")
        if hv is not None:
            if not (type(hv) is _ND and hv.dtype is _F64 and hv.ndim == 3):
                hv = _f64("hand_velocities", hv, 3)
            if hv.shape != hands.shape:
                raise ConfigError("hand_velocities", hv.shape, f"must match hands {hands.shape}")
        use_damper = self._has_damper and hv is not None and n_hands > 0
        return hands, (hv if use_damper else hands), use_damper

    def _refuse_non_finite(self, obs: Observation) -> None:
        """A non-finite ρ: name the observation field that caused it (or the virtual state)."""
        for name in ("q_measured", "robot_points", "hands", "hand_velocities", "tool_table_z"):
            value = getattr(obs, name)
            if value is not None and not np.all(np.isfinite(np.asarray(value, dtype=float))):
                raise ConfigError(name, "array" if np.ndim(value) else value,
                                  "must be finite (NaN or inf in the observation)")
        raise DvmcError(f"the virtual robot's state is not finite (q={self.virtual.q.tolist()}, "
                        f"q̇={self.virtual.v.tolist()}): the virtual mechanism diverged")

    def _run_kernel(self, poses, J, inputs: CycleInputs, t: float, tau: np.ndarray
                    ) -> tuple[np.ndarray, float, int, float]:
        out = np.empty((OUT_ROWS, 3))
        vr = self.virtual
        if self._fitted:
            cout = np.empty((2 * len(self._cgeo), 3))
            rho, mask, nearest = fitted_mechanism_kernel(
                self._H0, *poses, J, vr.q, vr.v, *inputs, self._geo, self._sp_fit,
                self._goal_vec, t, self._cgeo, self._ctab, self._csp, out, cout, tau)
            cout.setflags(write=False)
            self.capsule_ends = cout
        else:
            rho, mask, nearest = mechanism_kernel(*poses, J, vr.q, vr.v, *inputs, self._geo,
                                                  self._sp, self._goal_vec, t, out, tau)
        out.setflags(write=False)  # every view handed out below is read-only
        return out, rho, mask, nearest  # (mask may carry TABLE_STOP_BIT: see step)

    def mechanism(
        self, kin, obs: Observation, t: float
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Point forces (12, 3) of every virtual component and the per-group net forces, for the
        virtual robot's current velocity at the configuration of ``kin``."""
        out, _, mask, _ = self._run_kernel(kin.poses, kin.J, self._kernel_args(obs), t,
                                           np.empty(NQ))
        return (out[ROW_FORCES:ROW_FORCES + N_POINTS],
                _active_groups(out[ROW_GROUPS:ROW_GROUPS + len(GROUPS)], mask))

    def torque(self, obs: Observation, t: float) -> np.ndarray:
        """The mechanism's joint torque ``τ`` (6,) at the virtual robot's current state (what
        one cycle hands to ABA), from Pinocchio's ``computeJointJacobians``."""
        vr = self.virtual
        J = pin.computeJointJacobians(self._pin_model, vr.data, vr.q)
        o = vr.data.oMi.tolist()
        poses = tuple(o[k].homogeneous for k in range(1, NQ + 1))
        tau = np.empty(NQ)
        self._run_kernel(poses, J, self._kernel_args(obs), t, tau)
        return tau

    def step(self, obs: Observation, t: float, dt: float) -> ControlOutput:
        """Simulate the virtual robot under its mechanism for one cycle ``dt``; return ``q_d``.

        Per substep ``h``, one compiled call (:func:`dvmc.kernels.robot_step_kernel`): the
        joint placements and WORLD Jacobian (Pinocchio's ``computeJointJacobians``, compiled
        from its model), the mechanism (forces, ``τ``), ``q̈`` of the articulated-body
        algorithm (Pinocchio's ``aba``), the table stop, then semi-implicit Euler
        ``q̇ += h q̈; q += h q̇`` with the virtual robot's hard stops.
        """
        if self._substeps != 1:
            return self._step_substeps(obs, t, dt)
        # one substep (the default): one compiled call, the output handed on without a loop
        qm, Q, hands, hv, ga, mode, tz, ud, ut = self._kernel_args(obs)
        vr = self.virtual
        out = _empty(_OUT_SHAPE)
        qva = _empty(_QVA_SHAPE)
        fitted = self._fitted
        cout = _empty(self._cout_shape) if fitted else _NO_CAPSULES
        q = vr.q
        v = vr.v
        rho, mask, nearest, status = _robot_step(
            self._const, self._goal_vec, q, v, qm, Q, hands, hv, ga, mode, tz, ud, ut, t, dt,
            out, cout, qva)
        if status:
            self._refuse_step(obs, status, t, q, v, qva)
        q_d = qva[0]   # a fresh array every step (never changed in place): shared, read-only
        q_d.setflags(False)
        vr.q = q_d
        vr.v = qva[1]
        if fitted:
            cout.setflags(False)
            self.capsule_ends = cout
        out.setflags(False)  # every view handed out below is read-only
        self.last = last = _new_tuple(ControlOutput, (
            q_d, out[_POINTS], out[_TOOL_ROW], out[ROW_GOAL], rho, out[_FORCES], out[_GROUPS],
            mask & _NOT_STOP_BIT, nearest))
        return last

    def _refuse_step(self, obs: Observation, status: int, t: float, q: np.ndarray,
                     v: np.ndarray, qva: np.ndarray) -> None:
        """A failed compiled step: a non-finite observation is named (before the state is
        touched), otherwise the divergence is raised; the virtual state is kept."""
        if status == STEP_NONFINITE_RHO:
            self._refuse_non_finite(obs)
        raise DvmcError(f"the virtual robot diverged at t={t:.3f} s (q={q.tolist()}, "
                        f"q̇={v.tolist()}, q̈={qva[2].tolist()}); its state is kept")

    def _step_substeps(self, obs: Observation, t: float, dt: float) -> ControlOutput:
        """:meth:`step` with ``substeps > 1``: the output is that of the first substep."""
        vr = self.virtual
        n = self._substeps
        h = dt / n
        qm, Q, hands, hv, ga, mode, tz, ud, ut = self._kernel_args(obs)
        const, goal, fitted = self._const, self._goal_vec, self._fitted
        first = None
        for i in range(n):
            out = np.empty(_OUT_SHAPE)
            cout = np.empty(self._cout_shape) if fitted else _NO_CAPSULES
            qva = np.empty(_QVA_SHAPE)
            q, v = vr.q, vr.v
            rho, mask, nearest, status = _robot_step(
                const, goal, q, v, qm, Q, hands, hv, ga, mode, tz, ud, ut, t + i * h, h, out,
                cout, qva)
            if status:
                self._refuse_step(obs, status, t, q, v, qva)
            vr.q, vr.v = qva[0], qva[1]
            if first is None:
                first = out, rho, mask & _NOT_STOP_BIT, nearest
        if fitted:
            cout.setflags(False)
            self.capsule_ends = cout
        out, rho, mask, nearest = first
        out.setflags(False)  # every view handed out below is read-only
        q_d = vr.q  # a fresh array every step (never changed in place): shared, read-only
        q_d.setflags(False)
        self.last = _new_tuple(ControlOutput, (
            q_d, out[_POINTS], out[_TOOL_ROW], out[ROW_GOAL], rho, out[_FORCES], out[_GROUPS],
            mask, nearest))
        return self.last
