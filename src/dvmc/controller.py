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

The controller holds no reference to any other agent or to the world; it only sees an
:class:`Observation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dvmc.components import (
    GaussianSpring,
    MovingGoal,
    PlaneBarrier,
    TanhSpring,
    UnilateralSaturatingDamper,
    cross3,
    stall_metric_unchecked,
)
from dvmc.errors import ConfigError, as_points, as_vector, check_finite, check_positive
from dvmc.robot import N_POINTS, NQ, TOOL_INDEX, UR5Model, VirtualRobotParams, VirtualUR5

_EMPTY_POINTS = np.zeros((0, 3))


@dataclass(frozen=True)
class ControllerParams:
    """The parameters of one robot's virtual mechanism. Defaults: the paper's "Medium" set.

    ``goal_spring`` TanhSpring (2000 N/m, 20 N), ``goal_damping`` [N s/m] on the tool relative to
    the moving goal (default ``2·0.7·sqrt(k·2 kg)``: damping ratio 0.7 for a 2 kg tool, 89 N s/m
    at 2000 N/m; the paper gives no value), ``goal_speed`` [m/s] of the goal filter (0.4),
    ``time_law`` (minimum jerk by default);
    ``robot_avoidance`` Gaussian (-900 N/m, -40 N → σ ≈ 0.073 m) or None (an aggressive robot that
    does not avoid); ``human_avoidance`` Gaussian (σ 0.18 m, -60 N); ``human_damper`` optional
    unilateral damper (paper: c0 150 N s/m, R 0.5 m, f_max 50 N); ``priority_safety`` a short-range
    Gaussian spring (σ 0.05 m, -40 N) that replaces robot avoidance while the robot is prioritised,
    so a prioritised robot passes close to a yielding one but does not touch it (None: the paper's
    strict rule, no robot avoidance at all while prioritised); ``table`` barrier and the body's
    clearance above the table ``table_clearance`` [m] (0.07: more than the thickest link
    capsule, 0.06 m); ``table_z`` table top height.
    """

    goal_spring: TanhSpring = field(default_factory=lambda: TanhSpring(2000.0, 20.0))
    goal_damping: float | None = None
    goal_speed: float = 0.4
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
    table_clearance: float = 0.07
    table_z: float = 0.0
    virtual: VirtualRobotParams = field(default_factory=VirtualRobotParams)

    def __post_init__(self) -> None:
        if not isinstance(self.goal_spring, TanhSpring):
            raise ConfigError("goal_spring", self.goal_spring, "must be a TanhSpring")
        if self.goal_damping is None:
            # c = 2 ζ sqrt(k m) with ζ = 0.7 and a reference tool mass of 2 kg
            k = self.goal_spring.stiffness
            object.__setattr__(self, "goal_damping", 2.0 * 0.7 * math.sqrt(k * 2.0))
        check_positive("goal_damping", self.goal_damping, allow_zero=True)
        check_positive("goal_speed", self.goal_speed)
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
        check_positive("table_clearance", self.table_clearance, allow_zero=True)
        check_finite("table_z", self.table_z)


@dataclass(frozen=True)
class Observation:
    """What a controller knows at the start of a cycle.

    ``q_measured`` (6,) the physical arm's joints; ``robot_points`` (M, 3) the latest published
    body points of all other robots (M = 12 per robot, possibly 0); ``hands`` (H, 21, 3) perceived
    hand keypoints and ``hand_velocities`` (H, 21, 3) their estimated velocities (zeros if unknown);
    ``goal_active`` False while yielding to a prioritised robot; ``robot_avoidance_active`` False
    while prioritised; ``tool_table_z`` the effective table height under the tool.
    """

    q_measured: np.ndarray
    robot_points: np.ndarray = field(default_factory=lambda: _EMPTY_POINTS)
    hands: np.ndarray = field(default_factory=lambda: np.zeros((0, 21, 3)))
    hand_velocities: np.ndarray | None = None
    goal_active: bool = True
    robot_avoidance_active: bool = True
    tool_table_z: float | None = None


@dataclass(frozen=True)
class ControlOutput:
    """Result of one cycle: ``q_d`` and the virtual mechanism's state at the cycle start.

    ``forces`` maps component group → net force vector (3,) summed over the points it acts on
    (``goal``, ``robot_avoidance``, ``human_avoidance``, ``human_damper``, ``table``); ``rho`` the
    stall metric (eq. 5) over these groups; ``points`` (12, 3) virtual body points.
    """

    q_d: np.ndarray
    points: np.ndarray
    tool: np.ndarray
    goal: np.ndarray
    forces: dict[str, np.ndarray]
    rho: float
    point_forces: np.ndarray


class VMController:
    """One robot's VMC controller: ``step(obs, t, dt) → ControlOutput`` (``q_d`` for the arm)."""

    def __init__(self, model: UR5Model, q0: np.ndarray, params: ControllerParams | None = None):
        self.model = model
        self.params = params or ControllerParams()
        self.virtual = VirtualUR5(model, as_vector("q0", q0, NQ), self.params.virtual)
        kin = self.virtual.kinematics()
        self._goal = MovingGoal(kin.tool, kin.tool, self.params.goal_speed, 0.0,
                                self.params.time_law)
        self._target = kin.tool.copy()
        self._body_lift = np.full(N_POINTS, self.params.table_clearance)
        self._body_lift[TOOL_INDEX] = 0.0
        self._z_eff = self.params.table_z + self._body_lift
        self.last: ControlOutput | None = None
        self._aug_src: np.ndarray | None = None
        self._twist_kin = None
        self._twist = np.zeros(6)
        self._goal_now = kin.tool.copy()
        self._aug: tuple[np.ndarray, np.ndarray] = (np.zeros((5, 0)), np.zeros((0, 4)))

    # ------------------------------------------------------------------ goal management
    @property
    def target(self) -> np.ndarray:
        """The current waypoint ``x_goal`` (where the moving goal is heading)."""
        return self._target

    @property
    def moving_goal(self) -> MovingGoal:
        return self._goal

    def set_target(self, target: np.ndarray, t: float, speed: float | None = None) -> None:
        """Start a new moving goal from the current virtual tool position toward ``target``."""
        target = as_points("target", target).reshape(3)
        start = self.virtual.kinematics().tool
        self._goal = MovingGoal(start, target,
                                self.params.goal_speed if speed is None else speed, t,
                                self.params.time_law)
        self._target = target.copy()

    def restart_goal(self, t: float) -> None:
        """Restart the filter from the current tool toward the same target (after yielding)."""
        self.set_target(self._target, t)

    def goal_settled(self, t: float) -> bool:
        return self._goal.settled(t)

    # ------------------------------------------------------------------ the mechanism
    def mechanism(
        self, kin, obs: Observation, t: float
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Point forces (12, 3) of every virtual component and the per-group net forces."""
        p = self.params
        P = kin.points
        F = np.zeros((N_POINTS, 3))
        groups: dict[str, np.ndarray] = {}

        # goal spring + damper on the tool (eq. 1 with the moving goal of eq. 2)
        if obs.goal_active:
            # in plain floats: one 3-vector spring and damper do not pay for numpy calls
            self._tool_velocity(kin)
            w0, w1, w2, w3, w4, w5 = self._twist.tolist()
            px, py, pz = P[TOOL_INDEX].tolist()
            vx = w0 + w4 * pz - w5 * py          # ẋ_tool = v_o + ω × p
            vy = w1 + w5 * px - w3 * pz
            vz = w2 + w3 * py - w4 * px
            (gx, gy, gz), (gvx, gvy, gvz) = self._goal.state_floats(t)
            c = p.goal_damping
            dx, dy, dz = c * (gvx - vx), c * (gvy - vy), c * (gvz - vz)
            f_lim = p.goal_spring.f_max
            n2 = dx * dx + dy * dy + dz * dz
            if n2 > f_lim * f_lim:  # the damper saturates at the spring's f_max too
                sc = f_lim / math.sqrt(n2)
                dx, dy, dz = dx * sc, dy * sc, dz * sc
            ex, ey, ez = gx - px, gy - py, gz - pz
            n = math.sqrt(ex * ex + ey * ey + ez * ez)
            k = p.goal_spring.stiffness
            gain = f_lim * math.tanh(k * n / f_lim) / n if n > 1e-9 else k  # TanhSpring
            f_goal = np.array([gain * ex + dx, gain * ey + dy, gain * ez + dz])
            self._goal_now = (gx, gy, gz)
            F[TOOL_INDEX] = f_goal
            groups["goal"] = f_goal
        elif p.goal_damping > 0:
            # yielding: goal-directed motion is suspended, but the tool keeps its damper (to the
            # world, F = -c ẋ_tool) so avoidance pushes it aside instead of flinging it
            F[TOOL_INDEX] -= p.goal_damping * self._tool_velocity(kin)

        # robot-robot Gaussian springs between all pairs of points (eq. 3)
        Q = obs.robot_points
        s = p.robot_avoidance if obs.robot_avoidance_active else p.priority_safety
        if p.robot_avoidance is not None and s is not None and len(Q):
            # f_i = k Σ_j w_ij (q_j - p_i),  w_ij = exp(-‖q_j - p_i‖²/2σ²)  (eq. 3, all pairs);
            # ‖q_j - p_i‖² and Σ_j w_ij [q_j, 1] as two matrix products with augmented points
            Qa, Q1 = self._augmented(Q)
            Pa = np.empty((N_POINTS, 5))
            Pa[:, :3] = P
            Pa[:, 3] = (P * P).sum(axis=1)
            Pa[:, 4] = 1.0
            w = np.exp((Pa @ Qa) * (-0.5 / s.sigma**2))
            WQ = w @ Q1
            f = s.stiffness * (WQ[:, :3] - WQ[:, 3:4] * P)
            F += f
            groups["robot_avoidance" if obs.robot_avoidance_active else "priority_safety"] = \
                f.sum(axis=0)

        # human hands: nearest keypoint per hand and body point
        H = obs.hands
        if len(H):
            d = H[None, :, :, :] - P[:, None, None, :]                  # (12, Hn, 21, 3)
            r2 = np.einsum("nhkc,nhkc->nhk", d, d)
            idx = np.argmin(r2, axis=2)                                 # (12, Hn)
            dn = np.take_along_axis(d, idx[:, :, None, None], axis=2)[:, :, 0, :]
            r2n = np.take_along_axis(r2, idx[:, :, None], axis=2)[:, :, 0]
            s = p.human_avoidance
            w = s.stiffness * np.exp(r2n * (-0.5 / s.sigma**2))
            f = np.einsum("nh,nhk->nk", w, dn)
            F += f
            groups["human_avoidance"] = f.sum(axis=0)
            if p.human_damper is not None and obs.hand_velocities is not None:
                k_t = idx[TOOL_INDEX]
                dh = dn[TOOL_INDEX]                                     # (Hn, 3)
                hv = obs.hand_velocities[np.arange(len(H)), k_t]        # (Hn, 3)
                v_tool = self._tool_velocity(kin)
                fb = p.human_damper.force_unchecked(dh, hv - v_tool).sum(axis=0)
                F[TOOL_INDEX] += fb
                groups["human_damper"] = fb

        # table barrier
        z_eff = self._z_eff
        if obs.tool_table_z is not None:
            z_eff = z_eff.copy()
            z_eff[TOOL_INDEX] = obs.tool_table_z
        h = P[:, 2] - z_eff
        if h.min() < 6.0 * p.table.sigma:  # beyond 6σ the barrier is below 1e-6 |f_max|
            fz = p.table.force_z(h)
            F[:, 2] += fz
            groups["table"] = np.array([0.0, 0.0, fz.sum()])
        return F, groups

    def _augmented(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``[-2q, 1, ‖q‖²]ᵀ`` (5, M) and ``[q, 1]`` (M, 4) of the foreign points, cached while
        the same array is passed (all substeps of a cycle, and cycles without new states)."""
        if self._aug_src is not Q:
            Qa = np.empty((5, len(Q)))
            Qa[:3] = -2.0 * Q.T
            Qa[3] = 1.0
            Qa[4] = (Q * Q).sum(axis=1)
            Q1 = np.empty((len(Q), 4))
            Q1[:, :3] = Q
            Q1[:, 3] = 1.0
            self._aug = (Qa, Q1)
            self._aug_src = Q
        return self._aug

    def _tool_velocity(self, kin) -> np.ndarray:
        """``ẋ_tool = v_o + ω × p_tool`` from the WORLD-frame twist ``J q̇`` (cached per pass)."""
        if self._twist_kin is not kin:
            self._twist = kin.J @ self.virtual.v
            self._twist_kin = kin
        tw = self._twist
        return tw[:3] + cross3(tw[3:], kin.points[TOOL_INDEX])

    def step(self, obs: Observation, t: float, dt: float) -> ControlOutput:
        """Simulate the virtual robot under its mechanism for one cycle ``dt``; return ``q_d``."""
        vr = self.virtual
        n = vr.params.substeps
        h = dt / n
        out_F = out_groups = out_kin = out_goal = None
        for i in range(n):
            kin = vr.kinematics()
            F, groups = self.mechanism(kin, obs, t + i * h)
            self._tool_velocity(kin)  # the twist J q̇ of this pass, shared below
            tau = vr.total_torque(kin, F, obs.q_measured, omega=self._twist[3:])
            if i == 0:
                out_F, out_groups, out_kin, out_goal = F, groups, kin, self._goal_now
            vr.integrate(tau, h)
        rho = stall_metric_unchecked(out_groups.values())
        self.last = ControlOutput(
            q_d=vr.q.copy(), points=out_kin.points, tool=out_kin.tool,
            goal=np.array(out_goal) if obs.goal_active else self._goal.position(t),
            forces=out_groups, rho=rho, point_forces=out_F,
        )
        return self.last
