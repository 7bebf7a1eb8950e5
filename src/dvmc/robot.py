"""The virtual UR5 (paper Section IV) on Pinocchio, and the position-servo model of a physical arm.

* :class:`UR5Model` — immutable: the UR5 of the example-robot-data package loaded with Pinocchio,
  placed at a base pose in the world, with twelve body points (the last is the tool centre point)
  and their Jacobians computed in one pass.
* :class:`VirtualUR5` — the simulated virtual robot: joint-space dynamics under ``Σ J_iᵀ f_i`` with
  gravity compensation, joint damping, joint-limit dead-zone springs, an attitude spring keeping the
  tool pointing down and an optional spring to the physical arm's measured configuration.
  ``step`` integrates one control cycle and returns the joint target ``q_d``.
* :class:`PositionServoArm` — the stand-in for a real position-controlled UR5 that follows ``q_d``
  within the UR5's joint speed limits.

Body points (in the frames of the UR5 joints, which coincide with the URDF link frames):

====  =================  =======================  ============================
 idx  link               offset in link frame [m]  where
====  =================  =======================  ============================
  0   shoulder_link      (0, 0, 0)                 shoulder, 0.089 m above base
  1   upper_arm_link     (0, 0, 0)                 shoulder-lift axis
  2   upper_arm_link     (0, 0, 0.14)              upper arm, 1/3
  3   upper_arm_link     (0, 0, 0.28)              upper arm, 2/3
  4   upper_arm_link     (0, -0.06, 0.425)         elbow
  5   forearm_link       (0, 0, 0.10)              forearm, 1/4
  6   forearm_link       (0, 0, 0.20)              forearm, 1/2
  7   forearm_link       (0, 0, 0.30)              forearm, 3/4
  8   wrist_1_link       (0, 0, 0)                 wrist 1
  9   wrist_2_link       (0, 0, 0)                 wrist 2
 10   wrist_3_link       (0, 0.04, 0)              wrist 3 / flange
 11   wrist_3_link       (0, 0.0823 + L, 0)        tool centre point, L = tool length
====  =================  =======================  ============================

The tool axis is the ``tool0`` frame's z axis (wrist_3's y axis); "pointing down" means it is -z.
"""

from __future__ import annotations

import importlib.metadata
import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from dvmc.capsules import TOOL_POINT
from dvmc.errors import ConfigError, DvmcError, as_points, as_vector, check_finite, check_positive
from dvmc.kernels import (
    N_POINTS,
    chain_aba_kernel,
    chain_fk_kernel,
    chain_points_kernel,
    integrate_kernel,
    servo_kernel,
)
from dvmc.kernels.chain import (
    CH_ARMATURE,
    CH_AXIS,
    CH_COM,
    CH_INERTIA,
    CH_MASS,
    CH_R,
    CH_SIZE,
    CH_T,
)
from dvmc.kernels.step import compiled_entry

#: the tool centre point's body-point index (:data:`dvmc.capsules.TOOL_POINT`)
TOOL_INDEX = TOOL_POINT

NQ = 6
#: the servo kernel's compiled entry (PositionServoArm.step: its arguments are its own arrays)
_servo = compiled_entry(servo_kernel)
_empty, _ND, _F64 = np.empty, np.ndarray, np.dtype(np.float64)
_URDF_REL = "cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"

#: (joint index 1..6, offset in that joint's frame); index 11's offset gets the tool length added.
DEFAULT_BODY_POINTS: tuple[tuple[int, tuple[float, float, float]], ...] = (
    (1, (0.0, 0.0, 0.0)),
    (2, (0.0, 0.0, 0.0)),
    (2, (0.0, 0.0, 0.14)),
    (2, (0.0, 0.0, 0.28)),
    (2, (0.0, -0.06, 0.425)),
    (3, (0.0, 0.0, 0.10)),
    (3, (0.0, 0.0, 0.20)),
    (3, (0.0, 0.0, 0.30)),
    (4, (0.0, 0.0, 0.0)),
    (5, (0.0, 0.0, 0.0)),
    (6, (0.0, 0.04, 0.0)),
    (6, (0.0, 0.0823, 0.0)),
)

PAN_RANGE_RAD = 1.4
"""Default shoulder pan range of the virtual robot, ±1.4 rad about facing the grid (the URDF
allows ±2π); see :class:`VirtualRobotParams`."""
ELBOW_RANGE_RAD = (0.5, 2.7)
"""Default elbow range of the virtual robot, elbow up (the URDF allows ±π); see
:class:`VirtualRobotParams`. With the tool pointing down, a tool point on the table 0.27 m from
the shoulder axis needs 2.69 rad, 0.30 m needs 2.62 rad, and every block, cell and approach point
of the workcell is farther out. Folded beyond about 2.72 rad (a robot pushed toward its own base
by a yield or a hand) the fitted capsules of wrist 1 and of the forearm's wrist end reach the
shoulder's; the hard stop at 2.7 rad keeps them apart (the limit's dead zone, ``limit_margin``,
starts at 2.6 rad)."""

#: A comfortable elbow-up configuration with the tool pointing down in front of the robot.
Q_HOME = np.array([0.0, -1.9, 1.9, -1.571, -1.571, 0.0])


def ur5_urdf_path() -> tuple[Path, Path]:
    """Locate the UR5 URDF shipped by the ``example-robot-data`` wheel, and its package root."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:  # pragma: no cover - install error
        raise DvmcError("the example-robot-data package is not installed") from exc
    urdf = Path(str(dist.locate_file(_URDF_REL)))
    if not urdf.is_file():  # pragma: no cover - install error
        raise DvmcError(f"UR5 URDF not found where example-robot-data should put it: {urdf}")
    return urdf, urdf.parents[4]


@lru_cache(maxsize=1)
def _load_ur5() -> tuple[pin.Model, pin.GeometryModel]:
    urdf, share = ur5_urdf_path()
    model = pin.buildModelFromUrdf(str(urdf))
    geom = pin.buildGeomFromUrdf(
        model, str(urdf), pin.GeometryType.COLLISION, package_dirs=[str(share)]
    )
    return model, geom


def chain_table(model: pin.Model) -> np.ndarray:
    """The constants of :mod:`dvmc.kernels.chain` (6, ``CH_SIZE``) read from Pinocchio's model
    of a chain of six revolute joints about frame axes (RX, RY, RZ), joint ``k``'s parent
    ``k - 1``, zero gravity: per joint its placement in the parent, axis, body mass, centre of
    mass, rotational inertia about it and armature."""
    if model.nq != NQ or model.nv != NQ or list(model.parents)[1:] != list(range(NQ)):
        raise ConfigError("model", model.name, "must be a serial chain of six joints")
    if np.any(model.gravity.vector != 0.0):
        raise ConfigError("model.gravity", model.gravity.vector.tolist(),
                          "must be zero (the virtual robot's gravity is compensated)")
    t = np.zeros((NQ, CH_SIZE))
    for k in range(NQ):
        name = model.joints[k + 1].shortname()
        if name not in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            raise ConfigError(f"joint[{k + 1}]", name, "must be a revolute joint about a "
                              "frame axis (RX, RY or RZ)")
        jp, inertia = model.jointPlacements[k + 1], model.inertias[k + 1]
        t[k, CH_R:CH_R + 9] = jp.rotation.reshape(9)
        t[k, CH_T:CH_T + 3] = jp.translation
        t[k, CH_AXIS] = "XYZ".index(name[-1])
        t[k, CH_MASS] = inertia.mass
        t[k, CH_COM:CH_COM + 3] = inertia.lever
        t[k, CH_INERTIA:CH_INERTIA + 9] = inertia.inertia.reshape(9)
        t[k, CH_ARMATURE] = model.armature[k]
    t.setflags(write=False)
    return t


def _as_q(q) -> np.ndarray:
    """``q`` as a float64 array of 6 joint angles (no copy if it is one)."""
    if type(q) is not np.ndarray or q.dtype != np.float64:
        q = np.asarray(q, dtype=float)
    if q.shape != (NQ,):
        raise ConfigError("q", q.shape, f"must be ({NQ},)")
    return q


def _rotz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Kinematics:
    """Result of one kinematics pass: body points and what is needed for their Jacobians.

    ``points`` (12, 3) world positions; ``tool_axis`` (3,) unit approach axis of the tool;
    ``Jv``/``Jw`` (3, 6) the linear/angular parts of the joint Jacobians in Pinocchio's WORLD
    convention (column k: twist of joint k at the world origin); ``J`` (6, 6) both stacked;
    ``poses`` the six joint placements ``oMi[1..6]`` as (4, 4) homogeneous matrices.
    """

    q: np.ndarray
    points: np.ndarray
    tool_axis: np.ndarray
    J: np.ndarray
    Jv: np.ndarray
    Jw: np.ndarray
    poses: tuple[np.ndarray, ...] = ()

    @property
    def tool(self) -> np.ndarray:
        return self.points[TOOL_INDEX]


class UR5Model:
    """Immutable UR5 model placed in the world (Pinocchio ``Model``, body points, limits).

    ``base_position`` (3,) and ``base_yaw`` [rad] place the robot's base frame in the world.
    ``tool_length`` [m] is the distance from the ``tool0`` flange to the tool centre point.
    ``body_points`` overrides :data:`DEFAULT_BODY_POINTS` (12 entries of (joint 1..6, offset)).
    ``armature`` [kg m²] adds reflected rotor inertia to the virtual model (the virtual robot's
    inertia is a design choice: it keeps one 2 ms explicit step stable under the paper's stiffest
    springs). Gravity is compensated exactly, so the virtual dynamics use zero gravity.
    """

    def __init__(
        self,
        base_position: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
        base_yaw: float = 0.0,
        *,
        tool_length: float = 0.10,
        body_points: tuple[tuple[int, tuple[float, float, float]], ...] = DEFAULT_BODY_POINTS,
        armature: tuple[float, ...] = (0.6, 0.6, 0.4, 0.1, 0.1, 0.05),
    ) -> None:
        base_position = as_points("base_position", base_position).reshape(3)
        base_yaw = check_finite("base_yaw", base_yaw)
        tool_length = check_positive("tool_length", tool_length, allow_zero=True)
        if len(body_points) != N_POINTS:
            raise ConfigError("body_points", len(body_points), f"must have {N_POINTS} entries")
        joints = np.empty(N_POINTS, dtype=int)
        offsets = np.empty((N_POINTS, 3))
        for i, entry in enumerate(body_points):
            try:
                j, off = entry
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"body_points[{i}]", entry, "must be (joint, (x, y, z))") from exc
            if not isinstance(j, int) or not 1 <= j <= NQ:
                raise ConfigError(f"body_points[{i}].joint", j, "must be an integer in 1..6")
            joints[i] = j
            offsets[i] = as_points(f"body_points[{i}].offset", off).reshape(3)
        offsets[TOOL_INDEX, 1] += tool_length
        arm = as_vector("armature", armature, NQ)
        if np.any(arm < 0):
            raise ConfigError("armature", armature, "must be >= 0")

        base_model, geom = _load_ur5()
        model = base_model.copy()
        base = pin.SE3(_rotz(base_yaw), base_position)
        model.jointPlacements[1] = base * model.jointPlacements[1]
        model.armature = arm
        model.gravity = pin.Motion.Zero()
        # the body points as operational frames, so one updateFramePlacements places them all
        self._point_frames = [
            model.addFrame(pin.Frame(f"dvmc_point_{i}", int(joints[i]), 0,
                                     pin.SE3(np.eye(3), offsets[i]), pin.FrameType.OP_FRAME))
            for i in range(N_POINTS)
        ]
        self.model: pin.Model = model
        self.geometry: pin.GeometryModel = geom
        self.base_position = base_position.copy()
        self.base_yaw = base_yaw
        self.base_rotation = _rotz(base_yaw)
        #: the base frame's placement in the world (4, 4): the frame of joint 0 for
        #: :meth:`capsule_points` (the URDF's ``base_link`` sits at the model's origin)
        self.base_placement = base.homogeneous.copy()
        self.base_placement.setflags(write=False)
        self.tool_length = tool_length
        self.point_offsets = offsets
        # (12, 4) per point: joint index 1..6 (as float) and offset, the compiled kernels' layout
        self.point_geometry = np.column_stack([joints.astype(float), offsets])
        # the column of each joint's placement rotation that is its axis (RX 0, RY 1, RZ 2)
        axes = []
        for k, jm in enumerate(model.joints[1:NQ + 1]):
            name = jm.shortname()
            if name not in ("JointModelRX", "JointModelRY", "JointModelRZ"):
                raise ConfigError(f"joint[{k + 1}]", name, "must be a revolute joint about a "
                                  "frame axis (RX, RY or RZ)")
            axes.append("XYZ".index(name[-1]))
        self.joint_axes = np.array(axes, dtype=float)
        self.joint_axes.setflags(write=False)
        #: the chain's constants for the compiled kinematics and dynamics (:func:`chain_table`)
        self.chain = chain_table(model)
        # support[i, k] = 1 if joint k moves point i (serial chain: k < joint of point i)
        self.support = (np.arange(NQ)[None, :] < joints[:, None]).astype(float)
        self._support_t = np.ascontiguousarray(self.support.T)
        # [f, vec(p fᵀ)] (12 values) -> [f, p × f] (6 values): (p×f)_a = ε_abc p_b f_c
        wm = np.zeros((12, 6))
        wm[:3, :3] = np.eye(3)
        for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            wm[3 + 3 * b + c, 3 + a] = 1.0
            wm[3 + 3 * c + b, 3 + a] = -1.0
        self._wrench_map = wm
        self.q_lower = model.lowerPositionLimit.copy()
        self.q_upper = model.upperPositionLimit.copy()
        self.v_max = model.velocityLimit.copy()

    def create_data(self) -> pin.Data:
        return self.model.createData()

    def kinematics(self, data: pin.Data, q: np.ndarray) -> Kinematics:
        """One pass of forward kinematics and joint Jacobians (``pin.computeJointJacobians``).

        Point ``i`` on joint ``j`` sits at ``p_i = oMi[j]·offset_i`` (an operational frame of the
        model, placed by ``pin.updateFramePlacements``); its linear Jacobian column k
        (k moving it) is ``v_k + ω_k × p_i`` (WORLD-frame twist of joint k).
        """
        J = pin.computeJointJacobians(self.model, data, q).copy()
        pin.updateFramePlacements(self.model, data)
        frames = data.oMf.tolist()
        points = np.array([frames[i].translation for i in self._point_frames])  # (12, 3)
        tool_axis = data.oMi[NQ].rotation[:, 1].copy()  # tool0 z axis == wrist_3 y axis
        poses = tuple(o.homogeneous for o in data.oMi.tolist()[1:])
        return Kinematics(q=q, points=points, tool_axis=tool_axis, J=J, Jv=J[:3], Jw=J[3:],
                          poses=poses)

    def body_points(self, data: pin.Data | None, q: np.ndarray) -> np.ndarray:
        """The 12 body points (12, 3) alone: ``p_i = oMi[j]·o_i`` with the compiled forward
        kinematics (:func:`dvmc.kernels.chain_points_kernel`, Pinocchio's ``oMi``; the same
        points as :meth:`kinematics`, without Jacobians). ``data`` is not used (kept for the
        callers that pass one)."""
        P = np.empty((N_POINTS, 3))
        chain_points_kernel(self.chain, self.base_placement, _as_q(q), self.point_geometry, P)
        return P

    def capsule_points(self, data: pin.Data | None, q: np.ndarray, geometry: np.ndarray,
                       forward: bool = True) -> np.ndarray:
        """Points fixed in joint frames (N, 3), ``a_i = H_j · o_i`` for the rows ``[j, o_i]``
        of ``geometry`` (N, 4) with ``j`` 0..6 (0: the base frame, :attr:`base_placement`;
        1..6: Pinocchio's ``oMi[j]``, from the compiled forward kinematics): the fitted
        capsules' ends with :func:`dvmc.body.points.capsule_geometry`. ``data`` and
        ``forward`` are not used (kept for the callers that pass them)."""
        P = np.empty((len(geometry), 3))
        chain_points_kernel(self.chain, self.base_placement, _as_q(q),
                            np.asarray(geometry, dtype=float), P)
        return P

    def capsule_points_into(self, q: np.ndarray, geometry: np.ndarray, out: np.ndarray) -> None:
        """:meth:`capsule_points` into ``out`` (N, 3), a C-contiguous float64 array."""
        chain_points_kernel(self.chain, self.base_placement, _as_q(q), geometry, out)

    def point_jacobians(self, kin: Kinematics) -> np.ndarray:
        """Linear Jacobians of all body points, (12, 3, 6)."""
        cross = np.cross(kin.Jw.T[None, :, :], kin.points[:, None, :])  # (12, 6, 3)
        Jp = (kin.Jv.T[None, :, :] + cross) * self.support[:, :, None]
        return Jp.transpose(0, 2, 1)

    def generalized_force(
        self, kin: Kinematics, forces: np.ndarray, moment: np.ndarray | None = None
    ) -> np.ndarray:
        """``τ = Σ_i J_iᵀ f_i + J_ωᵀ m`` for point forces ``forces`` (12, 3) and a moment ``m``
        (3,) on the last link, without forming the point Jacobians:
        ``τ_k = v_k·F_k + ω_k·M_k`` with ``F_k = Σ_{i moved by k} f_i``,
        ``M_k = Σ_{i moved by k} p_i × f_i`` (+ m).
        """
        n = forces.shape[0]
        buf = np.empty((n, 4, 3))                     # row i: [f_i, p_i f_iᵀ] (12 values)
        buf[:, 0, :] = forces
        np.multiply(kin.points[:, :, None], forces[:, None, :], out=buf[:, 1:, :])
        W = self._support_t @ buf.reshape(n, 12)                             # (6, 12)
        FM = W @ self._wrench_map                                            # (6, 6): F_k, M_k
        if moment is not None:
            FM[:, 3:] += moment
        return np.einsum("ik,ki->k", kin.J, FM)

    def tool_jacobian(self, kin: Kinematics) -> np.ndarray:
        """Linear Jacobian of the tool point (3, 6)."""
        p = kin.points[TOOL_INDEX]
        return (kin.Jv + np.cross(kin.Jw.T, p).T) * self.support[TOOL_INDEX][None, :]

    def placements(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Compiled forward kinematics (:func:`dvmc.kernels.chain_fk_kernel`): the joint
        placements (7, 4, 4) (index 0: :attr:`base_placement`, 1..6: Pinocchio's ``oMi``) and
        the WORLD joint Jacobian (6, 6) of ``pin.computeJointJacobians``."""
        Hs = np.empty((NQ + 1, 4, 4))
        Hs[0] = self.base_placement
        J = np.empty((6, NQ))
        chain_fk_kernel(self.chain, np.asarray(q, dtype=float), Hs, J)
        return Hs, J

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Compiled ``q̈`` of Pinocchio's ``aba`` (:func:`dvmc.kernels.chain_aba_kernel`)."""
        a = np.empty(NQ)
        chain_aba_kernel(self.chain, np.asarray(q, dtype=float), np.asarray(v, dtype=float),
                         np.asarray(tau, dtype=float), a)
        return a

    def mass_matrix(self, data: pin.Data, q: np.ndarray) -> np.ndarray:
        M = pin.crba(self.model, data, q)
        return np.triu(M) + np.triu(M, 1).T

    def inverse_kinematics(
        self,
        target: np.ndarray,
        q0: np.ndarray | None = None,
        *,
        tol: float = 1e-4,
        max_iter: int = 200,
    ) -> np.ndarray:
        """Damped least-squares IK for the tool point at ``target`` with the tool pointing down.

        Used to build initial configurations and reachability checks, never in the control loop.
        Raises :class:`ConfigError` when the target is out of reach.
        """
        target = as_points("target", target).reshape(3)
        q = (Q_HOME if q0 is None else as_vector("q0", q0, NQ)).copy()
        data = self.create_data()
        down = np.array([0.0, 0.0, -1.0])
        for _ in range(max_iter):
            kin = self.kinematics(data, q)
            e_p = target - kin.tool
            e_r = np.cross(kin.tool_axis, down)
            if np.linalg.norm(e_p) < tol and np.linalg.norm(e_r) < 1e-3:
                return q
            J = np.vstack([self.tool_jacobian(kin), kin.Jw])
            e = np.concatenate([e_p, e_r])
            lam = 1e-3
            dq = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), e)
            q = np.clip(q + np.clip(dq, -0.3, 0.3), self.q_lower, self.q_upper)
        raise ConfigError("target", target.round(4).tolist(), "is out of the UR5's reach")


@dataclass(frozen=True)
class VirtualRobotParams:
    """Parameters of the virtual robot's intrinsic mechanism (joint space and attitude).

    ``joint_damping`` [N m s/rad] per joint; ``limit_margin`` [rad] dead zone inside the joint
    limits after which ``limit_stiffness`` [N m/rad] pushes back; ``attitude_stiffness`` [N m/rad]
    and ``attitude_damping`` [N m s/rad] of the rotational spring aligning the tool axis with -z;
    ``twin_stiffness`` [N m/rad] of the optional spring to the physical arm's measured
    configuration (0 disables it); ``substeps`` of explicit integration per control cycle.
    ``pan_range`` [rad]: the virtual robot's shoulder pan joint (which faces the grid at 0) is held
    within ``±pan_range`` by the same dead-zone spring (None: the URDF's ±2π). Every block and
    cell lies within ±35° of facing the grid; without the range, hands reaching in from a table
    corner could push an arm round past its side until it wrapped behind its own base, where the
    goal spring turns it further (a trap of four-robot, two-human runs).
    ``elbow_range`` [rad] ``(low, high)``: the elbow joint is held within it (None: the URDF's
    ±π). The default keeps the elbow up and bent (``q_3 ≥ 0.5 rad``): several hands pushing a
    yielding arm up and back could stretch it through the straight-arm singularity ``q_3 = 0``
    into the elbow-down branch, where the goal spring then pulls the arm flat onto the table
    barrier, a posture from which no force of the mechanism leads back (a trap of three-robot,
    four-human runs).

    ``hard_stops``: besides the dead-zone springs, the virtual joints stop inelastically at
    ``joint_range`` (:func:`dvmc.kernels.integrate_kernel`): a spring of ``limit_stiffness``
    can be overpowered by the avoidance springs of several hands (hundreds of newtons on a
    0.8 m lever), a stop cannot.

    ``speed_bound`` (default 1.0; None: off): the virtual joints' speeds are held within this
    fraction of the UR5's joint speed limits (the URDF's, the arm servo's own,
    :class:`PositionServoArm`),
    ``|q̇_i| ≤ speed_bound · v_max,i`` after each integration step, so that the target ``q_d``
    never runs away faster than the arm can follow: a sudden push (a person's hand seen whole
    beside an arm, hundreds of newtons in one cycle) otherwise drives the virtual elbow past
    the servo's limit and the physical arm falls behind it, off the path the avoidance
    checked.
    """

    joint_damping: tuple[float, ...] = (4.0, 4.0, 3.0, 1.0, 1.0, 0.5)
    limit_margin: float = 0.1
    limit_stiffness: float = 200.0
    attitude_stiffness: float = 20.0
    attitude_damping: float = 2.0
    twin_stiffness: float = 0.0
    substeps: int = 1
    pan_range: float | None = PAN_RANGE_RAD
    elbow_range: tuple[float, float] | None = ELBOW_RANGE_RAD
    hard_stops: bool = True
    speed_bound: float | None = 1.0

    def __post_init__(self) -> None:
        jd = as_vector("joint_damping", self.joint_damping, NQ)
        if np.any(jd < 0):
            raise ConfigError("joint_damping", self.joint_damping, "must be >= 0")
        object.__setattr__(self, "joint_damping", tuple(float(x) for x in jd))
        for name in ("limit_margin", "limit_stiffness", "attitude_stiffness",
                     "attitude_damping", "twin_stiffness"):
            check_positive(name, getattr(self, name), allow_zero=True)
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ConfigError("substeps", self.substeps, "must be an integer >= 1")
        if self.pan_range is not None:
            check_positive("pan_range", self.pan_range)
        if self.elbow_range is not None:
            er = self.elbow_range
            try:
                lo, hi = (float(x) for x in er)
            except (TypeError, ValueError) as exc:
                raise ConfigError("elbow_range", er, "must be a pair (low, high) [rad]") from exc
            if not (-math.pi <= lo < hi <= math.pi) or hi - lo <= 2 * self.limit_margin:
                raise ConfigError("elbow_range", er, "must satisfy -pi <= low < high <= pi, "
                                  "wider than twice limit_margin")
            object.__setattr__(self, "elbow_range", (lo, hi))
        if not isinstance(self.hard_stops, bool):
            raise ConfigError("hard_stops", self.hard_stops, "must be true or false")
        if self.speed_bound is not None:
            b = check_positive("speed_bound", self.speed_bound)
            if b > 1.0:
                raise ConfigError("speed_bound", b, "must be <= 1 (a fraction of the UR5's "
                                  "joint speed limits) or None")
            object.__setattr__(self, "speed_bound", b)

    def joint_range(self, model: UR5Model) -> tuple[np.ndarray, np.ndarray]:
        """``(q_min, q_max)`` of the virtual robot: the model's limits, the pan narrowed to
        ``±pan_range`` and the elbow to ``elbow_range``; the dead zone starts ``limit_margin``
        inside them (and, with ``hard_stops``, the joints stop at them)."""
        lo, hi = model.q_lower.copy(), model.q_upper.copy()
        if self.pan_range is not None:
            lo[0], hi[0] = max(lo[0], -self.pan_range), min(hi[0], self.pan_range)
        if self.elbow_range is not None:
            lo[2], hi[2] = max(lo[2], self.elbow_range[0]), min(hi[2], self.elbow_range[1])
        return lo, hi


@dataclass
class VirtualUR5:
    """The virtual robot's state and dynamics (the "virtual twin").

    Equation of motion (gravity compensated exactly, so ``g(q)`` cancels):
    ``M(q) q̈ + C(q, q̇) q̇ = Σ_i J_iᵀ f_i + J_ωᵀ m_att - D q̇ + τ_lim(q) + τ_twin``,
    with ``m_att = k_att (a × (-ẑ)) - c_att ω_tool`` for tool axis ``a``,
    ``τ_lim = -k_lim · deadzone(q)`` outside ``[q_min + margin, q_max - margin]``, and
    ``τ_twin = -k_twin (q - q_measured)``. Integrated with semi-implicit Euler
    (``q̇ += h q̈; q += h q̇``), ``q̈`` from Pinocchio's ABA; with ``params.hard_stops`` a joint
    reaching ``joint_range`` stops there (position clamped, velocity into the stop zeroed).
    """

    model: UR5Model
    q: np.ndarray
    params: VirtualRobotParams = field(default_factory=VirtualRobotParams)
    v: np.ndarray = field(default_factory=lambda: np.zeros(NQ))

    def __post_init__(self) -> None:
        self.q = as_vector("q", self.q, NQ).copy()
        self.v = as_vector("v", self.v, NQ).copy()
        self.data = self.model.create_data()
        self._D = np.asarray(self.params.joint_damping)
        self._neg_D = -self._D
        lo, hi = self.params.joint_range(self.model)
        self._lo = lo + self.params.limit_margin
        self._hi = hi - self.params.limit_margin
        if self.params.hard_stops:
            self.stop_lo, self.stop_hi = lo, hi
        else:
            self.stop_lo, self.stop_hi = np.full(NQ, -np.inf), np.full(NQ, np.inf)
        self.stop_lo.setflags(write=False)
        self.stop_hi.setflags(write=False)
        b = self.params.speed_bound
        self.speed_max = (np.full(NQ, np.inf) if b is None
                          else np.asarray(self.model.v_max, dtype=float) * b)
        self.speed_max.setflags(write=False)

    def kinematics(self) -> Kinematics:
        return self.model.kinematics(self.data, self.q)

    def intrinsic_torque(
        self, kin: Kinematics, q_measured: np.ndarray | None = None,
        omega: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Joint-space torques (damping, limit dead zones, twin spring) and the attitude moment.

        Returns ``(τ_joint, m_att)``; the moment acts on the last link, so its joint torque is
        ``J_ωᵀ m_att`` (added by :meth:`UR5Model.generalized_force`). ``omega`` is the last
        link's angular velocity ``J_ω q̇`` if the caller already has it.
        """
        p = self.params
        q = self.q
        tau = self._neg_D * self.v
        if (q > self._hi).any() or (q < self._lo).any():
            over = np.maximum(q - self._hi, 0.0) + np.minimum(q - self._lo, 0.0)
            tau -= p.limit_stiffness * over
        if p.twin_stiffness > 0 and q_measured is not None:
            tau -= p.twin_stiffness * (q - q_measured)
        a0, a1, _ = kin.tool_axis.tolist()
        if omega is None:
            omega = kin.Jw @ self.v
        o0, o1, o2 = omega.tolist()
        k, c = p.attitude_stiffness, p.attitude_damping
        # m = k_att a × (-ẑ) - c_att ω,   a × (-ẑ) = (-a_y, a_x, 0)
        m = np.array([-k * a1 - c * o0, k * a0 - c * o1, -c * o2])
        return tau, m

    def total_torque(
        self, kin: Kinematics, forces: np.ndarray, q_measured: np.ndarray | None = None,
        omega: np.ndarray | None = None,
    ) -> np.ndarray:
        """``Σ J_iᵀ f_i + J_ωᵀ m_att + τ_joint`` for point forces ``forces`` (12, 3)."""
        tau_j, m = self.intrinsic_torque(kin, q_measured, omega)
        return self.model.generalized_force(kin, forces, m) + tau_j

    def integrate(self, tau: np.ndarray, h: float) -> None:
        """Advance ``(q, q̇)`` by ``h`` under total joint torque ``tau`` (semi-implicit Euler,
        with the hard stops of :func:`dvmc.kernels.integrate_kernel`)."""
        a = pin.aba(self.model.model, self.data, self.q, self.v, tau)
        q_new, v_new = np.empty(NQ), np.empty(NQ)
        integrate_kernel(self.q, self.v, a, h, self.stop_lo, self.stop_hi, self.speed_max,
                         q_new, v_new)
        self.q, self.v = q_new, v_new

    def kinetic_energy(self) -> float:
        M = self.model.mass_matrix(self.data, self.q)
        return 0.5 * float(self.v @ M @ self.v)

    def reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        self.q = as_vector("q", q, NQ).copy()
        self.v = np.zeros(NQ) if v is None else as_vector("v", v, NQ).copy()


@dataclass
class PositionServoArm:
    """A position-controlled UR5 following ``q_d``: ``q̇ = clip(K (q_d - q), ±v_max)``.

    The first-order servo with gain ``gain`` [1/s] stands for the UR5's internal joint position
    controller; joint speeds never exceed the UR5 limits (3.15 rad/s base joints, 3.2 rad/s
    wrists, from the URDF), scaled by ``speed_scale`` ≤ 1. Joint limits are enforced.
    """

    model: UR5Model
    q: np.ndarray
    gain: float = 100.0
    speed_scale: float = 1.0
    dq: np.ndarray = field(default_factory=lambda: np.zeros(NQ))

    def __post_init__(self) -> None:
        self.q = as_vector("q", self.q, NQ).copy()
        check_positive("gain", self.gain)
        s = check_positive("speed_scale", self.speed_scale)
        if s > 1.0:
            raise ConfigError("speed_scale", s, "must be <= 1")
        self._vmax = self.model.v_max * s
        self._q_lower, self._q_upper = self.model.q_lower, self.model.q_upper

    def step(self, q_d: np.ndarray, dt: float) -> np.ndarray:
        """Follow ``q_d`` for ``dt`` seconds; returns the new measured ``q``.

        Exact for the linear servo while unsaturated; the clip bounds every joint's speed.
        """
        # gain capped at 1/dt: the largest speed that does not overshoot within dt, so the servo
        # is stable at any dt; dq is the speed actually achieved (0 when pinned at a limit)
        q = _empty(NQ)
        dq = _empty(NQ)
        if type(q_d) is not _ND or q_d.dtype is not _F64:
            q_d = np.asarray(q_d, dtype=float)
        _servo(self.q, q_d, min(self.gain, 1.0 / dt), self._vmax, self._q_lower,
               self._q_upper, float(dt), q, dq)
        self.q = q
        self.dq = dq
        return self.q
