"""The messages agents exchange: plain, versioned, frozen dataclasses.

Every message carries ``SCHEMA_VERSION`` implicitly (the codec in :mod:`dvmc.transport.codec`
writes it into every frame and refuses other versions). Each class validates itself in
``__post_init__`` and raises :class:`~dvmc.errors.MessageError` naming the field on bad content
(NaN, wrong shape, unknown status), so a receiver can drop a bad message with one ``except``.

Topics (``TOPIC`` class attribute) are relative key expressions; a transport maps them onto its
own namespace (e.g. ``dvmc/<run>/state/robot/2`` on Zenoh).

Message kinds
-------------
RobotState      a robot's 12 body points, tool position, status word, held block (every cycle)
Claim           a block or cell claim / release / completion by any agent (robot or human)
NegotiationBid  a robot's entry into a priority round (flags of rules i-iv and its counter c_i)
PriorityRelease the prioritised robot reached its goal: everyone resumes
HandObservation one perceived hand: 21 keypoints at a capture time (from the perception model)
JointState      measured joint position/velocity of a physical arm (world -> agent)
JointTarget     the joint target q_d (agent -> world)
ClockTick       simulated time for lockstep runs (world -> agents)
GripperState    a gripper's reading: jaw opening, grip force, commanded closed (world -> agent;
                only a world with a physical gripper sends it)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import ClassVar

import numpy as np

from dvmc.capsules import N_BODY_POINTS, N_HAND_KEYPOINTS  # noqa: F401 (re-exported)
from dvmc.errors import MessageError

SCHEMA_VERSION = 1


class Status(StrEnum):
    """What an agent is doing (the paper's status words)."""

    IDLE = "idle"
    MOVING = "moving"
    GRASPING = "grasping"
    RELEASING = "releasing"
    HOLDING = "holding"
    RESTING = "resting"
    FROZEN = "frozen"        # protective stop / hardware fault: the arm holds, the agent stops


class ClaimKind(StrEnum):
    BLOCK = "block"
    CELL = "cell"


class ClaimAction(StrEnum):
    CLAIM = "claim"      # I want this item
    RELEASE = "release"  # I give it up (it is free again)
    DONE = "done"        # I used it: block placed / cell filled (never free again)


def _arr(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MessageError(f"{name}: not numeric ({value!r:.60})") from exc
    if a.shape != shape:
        raise MessageError(f"{name}: shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise MessageError(f"{name}: non-finite values")
    a.setflags(write=False)
    return a


def _num(name: str, value: object) -> float:
    if type(value) is float and math.isfinite(value):  # the common case, cheaply
        return value
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise MessageError(f"{name}: not a number ({value!r:.60})")
    v = float(value)
    if not math.isfinite(v):
        raise MessageError(f"{name}: non-finite ({v})")
    return v


def _int(name: str, value: object, minimum: int = 0) -> int:
    if type(value) is int and value >= minimum:  # the common case, cheaply
        return value
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise MessageError(f"{name}: not an integer ({value!r:.60})")
    if value < minimum:
        raise MessageError(f"{name}: {value} < {minimum}")
    return int(value)


def _enum(name: str, value: object, enum: type[StrEnum]) -> StrEnum:
    try:
        return enum(value)
    except ValueError as exc:
        raise MessageError(f"{name}: unknown value {value!r:.60}") from exc


@dataclass(frozen=True, slots=True)
class RobotState:
    TOPIC: ClassVar[str] = "state/robot"
    robot_id: int
    t: float
    seq: int
    points: np.ndarray           # (12, 3) body points, world frame [m]
    tool: np.ndarray             # (3,) tool centre point [m]
    status: Status = Status.IDLE
    holding: int = -1            # block id held, -1 if none
    prioritised: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_id", _int("robot_id", self.robot_id))
        object.__setattr__(self, "t", _num("t", self.t))
        object.__setattr__(self, "seq", _int("seq", self.seq))
        object.__setattr__(self, "points", _arr("points", self.points, (N_BODY_POINTS, 3)))
        object.__setattr__(self, "tool", _arr("tool", self.tool, (3,)))
        object.__setattr__(self, "status", _enum("status", self.status, Status))
        object.__setattr__(self, "holding", _int("holding", self.holding, minimum=-1))
        object.__setattr__(self, "prioritised", bool(self.prioritised))

    @classmethod
    def unchecked(cls, robot_id: int, t: float, seq: int, points: np.ndarray, tool: np.ndarray,
                  status: Status, holding: int, prioritised: bool) -> RobotState:
        """Build without validation: for the sending agent, whose fields come from its own
        controller every cycle (ints, a :class:`Status`, float64 arrays it checked finite).
        The arrays are made read-only, as the validating constructor does. A receiver over a
        network always gets the validating constructor (:mod:`dvmc.transport.codec`)."""
        m = object.__new__(cls)
        if points.flags.writeable:
            points.setflags(write=False)
        if tool.flags.writeable:
            tool.setflags(write=False)
        st = object.__setattr__
        st(m, "robot_id", robot_id)
        st(m, "t", t)
        st(m, "seq", seq)
        st(m, "points", points)
        st(m, "tool", tool)
        st(m, "status", status)
        st(m, "holding", holding)
        st(m, "prioritised", prioritised)
        return m


@dataclass(frozen=True, slots=True)
class Claim:
    TOPIC: ClassVar[str] = "claim"
    agent_id: str                # "robot/1", "human/2"
    t: float                     # sender's clock when the claim was made [s]
    kind: ClaimKind
    item: int                    # block id or cell id
    action: ClaimAction = ClaimAction.CLAIM

    def __post_init__(self) -> None:
        if not isinstance(self.agent_id, str) or not self.agent_id or len(self.agent_id) > 64:
            raise MessageError(f"agent_id: invalid {self.agent_id!r:.60}")
        object.__setattr__(self, "t", _num("t", self.t))
        object.__setattr__(self, "kind", _enum("kind", self.kind, ClaimKind))
        object.__setattr__(self, "item", _int("item", self.item))
        object.__setattr__(self, "action", _enum("action", self.action, ClaimAction))


@dataclass(frozen=True, slots=True)
class NegotiationBid:
    """A robot's entry in priority round ``round_id`` (see :mod:`dvmc.negotiation`)."""

    TOPIC: ClassVar[str] = "negotiation/bid"
    robot_id: int
    round_id: int                # every participant derives the same id (see negotiation)
    t: float
    stalled: bool
    resting: bool                # rule (i)
    handling: bool               # rule (ii): grasping or releasing ...
    nearest_robot_m: float       # ... and this close to the closest robot
    target_distance_m: float     # rule (iii): distance to its current target
    count: int                   # c_i, times prioritised before (rule iv)
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))  # tool, for locality

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_id", _int("robot_id", self.robot_id))
        object.__setattr__(self, "round_id", _int("round_id", self.round_id))
        object.__setattr__(self, "t", _num("t", self.t))
        for name in ("stalled", "resting", "handling"):
            v = getattr(self, name)
            if not isinstance(v, bool | np.bool_):
                raise MessageError(f"{name}: not a bool ({v!r:.60})")
            object.__setattr__(self, name, bool(v))
        nr = _num("nearest_robot_m", self.nearest_robot_m)
        td = _num("target_distance_m", self.target_distance_m)
        if nr < 0 or td < 0:
            raise MessageError("nearest_robot_m/target_distance_m: negative distance")
        object.__setattr__(self, "nearest_robot_m", nr)
        object.__setattr__(self, "target_distance_m", td)
        object.__setattr__(self, "count", _int("count", self.count))
        object.__setattr__(self, "position", _arr("position", self.position, (3,)))


@dataclass(frozen=True, slots=True)
class PriorityRelease:
    TOPIC: ClassVar[str] = "negotiation/release"
    robot_id: int
    round_id: int
    t: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_id", _int("robot_id", self.robot_id))
        object.__setattr__(self, "round_id", _int("round_id", self.round_id))
        object.__setattr__(self, "t", _num("t", self.t))


@dataclass(frozen=True, slots=True)
class HandObservation:
    TOPIC: ClassVar[str] = "perception/hand"
    human_id: int
    t_capture: float             # when the camera saw it (world clock) [s]
    keypoints: np.ndarray        # (21, 3) MediaPipe hand keypoints, world frame [m]

    def __post_init__(self) -> None:
        object.__setattr__(self, "human_id", _int("human_id", self.human_id))
        object.__setattr__(self, "t_capture", _num("t_capture", self.t_capture))
        object.__setattr__(
            self, "keypoints", _arr("keypoints", self.keypoints, (N_HAND_KEYPOINTS, 3))
        )


@dataclass(frozen=True, slots=True)
class JointState:
    TOPIC: ClassVar[str] = "arm/state"
    robot_id: int
    t: float
    q: np.ndarray                # (6,) [rad]
    dq: np.ndarray               # (6,) [rad/s]

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_id", _int("robot_id", self.robot_id))
        object.__setattr__(self, "t", _num("t", self.t))
        object.__setattr__(self, "q", _arr("q", self.q, (6,)))
        object.__setattr__(self, "dq", _arr("dq", self.dq, (6,)))


@dataclass(frozen=True, slots=True)
class JointTarget:
    TOPIC: ClassVar[str] = "arm/target"
    robot_id: int
    t: float
    q_d: np.ndarray              # (6,) [rad]

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_id", _int("robot_id", self.robot_id))
        object.__setattr__(self, "t", _num("t", self.t))
        object.__setattr__(self, "q_d", _arr("q_d", self.q_d, (6,)))


@dataclass(frozen=True, slots=True)
class ClockTick:
    TOPIC: ClassVar[str] = "clock"
    t: float
    step: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _num("t", self.t))
        object.__setattr__(self, "step", _int("step", self.step))


@dataclass(frozen=True, slots=True)
class GripperState:
    """What a parallel-jaw gripper reports, like a real one: the opening between the jaws
    ``width_m`` [m], the grip force ``force_n`` [N] and whether it is commanded ``closed``
    (a closed gripper much narrower than a block holds nothing)."""

    TOPIC: ClassVar[str] = "gripper/state"
    robot_id: int
    t: float
    width_m: float
    force_n: float
    closed: bool

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_id", _int("robot_id", self.robot_id))
        object.__setattr__(self, "t", _num("t", self.t))
        object.__setattr__(self, "width_m", _num("width_m", self.width_m))
        object.__setattr__(self, "force_n", _num("force_n", self.force_n))
        if not isinstance(self.closed, bool | np.bool_):
            raise MessageError(f"closed must be a bool, got {self.closed!r}")
        object.__setattr__(self, "closed", bool(self.closed))


Message = (
    RobotState | Claim | NegotiationBid | PriorityRelease | HandObservation | JointState
    | JointTarget | ClockTick | GripperState
)
MESSAGE_TYPES: tuple[type, ...] = (
    RobotState, Claim, NegotiationBid, PriorityRelease, HandObservation, JointState,
    JointTarget, ClockTick, GripperState,
)
