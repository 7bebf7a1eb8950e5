"""Simulated participants: a human who does the block task, and a hand that only reaches in.

Both move the grasp point (the midpoint of thumb tip and index tip, see :mod:`dvmc.human.hand`)
along minimum-jerk point-to-point motions (:mod:`dvmc.human.motion`,
``x(τ) = x0 + (x1 - x0)(10τ³ - 15τ⁴ + 6τ⁵)``, ``T = 1.875·D / v_peak``) at the style's peak speed,
and expose the same read-only interface the world uses for every hand:

``step(t, dt)``
    advance the behaviour from ``t`` to ``t + dt``; afterwards every property describes the hand
    at ``t + dt`` (so a world that steps agents at ``t`` and then sets its clock to ``t + dt``
    reads them at its new time). Calls must not go back in time.
``keypoints`` (21, 3), ``grasp_point`` (3,), ``velocity`` (3,) [m/s], ``visible``, ``holding``
(block id or -1), ``finished``, ``events`` (list of ``(t, kind, info)``).

Humans are never controlled and never negotiate (paper Section III-B): they claim blocks and
cells exactly like robots (so nothing is taken twice), look at where the robots are, and decide
for themselves when to move.

Where the person is
-------------------
``anchor`` is where the person stands (off the table). With ``g`` the grid centre and
``u = (anchor - g)_xy / ‖·‖`` the direction toward the person, the *table edge* on their side is
``r_edge = max(H, max_b (b - g)·u + s/2)`` from ``g`` (grid half size ``H``, blocks ``b``, block
side ``s``). The **rest pose** is ``g + (r_edge + rest_offset_m)·u`` at height
``table_z + rest_height_m`` (defaults 0.35 m and 0.15 m): the hand withdrawn beside the body, out
of the camera's view — ``visible`` is False exactly when the hand is parked there. The hand
points (yaw) from a shoulder point 0.25 m behind the farther of the anchor and the rest pose.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from dvmc.capsules import CAP0, CAP1, CAPSULE_RADII, HAND_KEYPOINT_RADIUS_M
from dvmc.errors import (
    ConfigError,
    as_vector,
    check_finite,
    check_int,
    check_positive,
)
from dvmc.events import Event, EventKind, Origin
from dvmc.human.hand import APERTURE_MAX, APERTURE_MIN, hand_shape, place_hand
from dvmc.human.motion import MinJerkMotion, min_jerk
from dvmc.kernels import capsule_gaps
from dvmc.messages import Claim, ClaimAction, ClaimKind, RobotState
from dvmc.task import Assignment, ClaimBook, Layout, PairState, TaskSelector

log = logging.getLogger(__name__)

SSM_HUMAN_SPEED_MPS = 0.8
"""The paper's Speed and Separation Monitoring assumption on the human hand speed (V-B)."""
MAX_HAND_SPEED_MPS = 2.0
"""Largest accepted peak speed (ISO 13855 hand approach speed is 2.0 m/s)."""
PAD_WIDTH_M = 0.015
"""Aperture added to the block side when holding: fingertip keypoints sit inside the pads."""
SHOULDER_BACK_M = 0.25
_PARK_TOL_M = 1e-6
_EPS_T = 1e-12
_MAX_TRANSITIONS = 32


# ------------------------------------------------------------------------------------------------
# Style


def _range(field: str, value: Any, *, positive: bool) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError) as exc:
        raise ConfigError(field, value, "must be a pair (low, high)") from exc
    lo = check_positive(f"{field}[0]", lo, allow_zero=not positive)
    hi = check_positive(f"{field}[1]", hi, allow_zero=not positive)
    if hi < lo:
        raise ConfigError(field, value, "must have low <= high")
    return (lo, hi)


@dataclass(frozen=True)
class HumanStyle:
    """How a participant moves, hesitates and rests.

    ``peak_speed_mps``: peak speed of every hand motion (min-jerk, ``T = 1.875·D/v``); the paper
    assumes ``v_h = 0.8 m/s`` for SSM (V-B), so ≤ 0.8 is the intended range (up to 2.0 accepted,
    with a warning above 0.8).

    Hesitation (adaptation rule of :class:`SimulatedHuman`): with ``d`` the distance from the
    spot the hand is heading for (the block during the reach, the cell during the carry) to the
    nearest robot body point, the hand's progress rate is

        r = 0                          if d < wait_margin_m            (wait: hand holds still)
        r = (d - wait_margin_m)/slow_band_m   if d < wait_margin_m + slow_band_m   (slow down)
        r = 1                          otherwise

    After waiting ``patience_s`` in total on one approach the person goes anyway at rate
    ``bold_rate`` (the robots avoid hands); ``math.inf`` waits forever.

    Body rule (above the hesitation rule, never overridden by patience): the hand does not move
    into a robot. With ``g(x)`` the smallest surface gap between the hand's keypoints (1 cm
    spheres) at grasp point ``x`` and the link capsules of every robot
    (:mod:`dvmc.capsules`, from the robots' latest published body points), a step along the
    leg direction ``ê`` is held back (rate 0) when the point ``lookahead_m`` ahead is too close
    and closer than now: ``g(x + lookahead_m·ê) < body_margin_m`` and ``g(x + lookahead_m·ê) <
    g(x)``. A hand can always move away from an arm, never toward one that is within the
    margin: it waits for the arm (which avoids hands) to move. After ``patience_s`` held back by
    an arm the person goes around it: the hand backs off ``backoff_m`` (up and back toward the
    person, event ``back_off``) and then takes the rest of its path again from there.

    ``grasp_time_s`` / ``release_time_s``: dwell at the block / cell (the fingers close / open).
    ``approach_height_m``: the hand comes down onto blocks and cells vertically from this height.
    ``open_aperture_m``: thumb-index distance of the open hand.

    Rest schedule: the person rests (withdraws to the rest pose, out of view, and later comes
    back) after placement ``n`` when ``rest_every`` is set, ``n ≥ first_rest_after`` and
    ``(n - first_rest_after) % rest_every == 0`` — with the defaults (2, 1): after placements
    1, 3, 5, 7…, i.e. 4 rests in a run of 8 placements — and also, if ``rest_interval_s`` is set,
    when the time since the last rest (or the start) exceeds an interval drawn uniformly from
    that range (checked between placements). Rests are never taken while holding a claim, and
    not after the last placement. Each rest lasts a duration drawn uniformly from
    ``rest_duration_s``. For :class:`ReachingHuman` the count is of reaches instead of
    placements, and ``dwell_s`` is the range of the time spent at the reach point and between
    reaches.
    """

    name: str = "default"
    peak_speed_mps: float = 0.8
    wait_margin_m: float = 0.10
    slow_band_m: float = 0.06
    patience_s: float = 5.0
    bold_rate: float = 0.5
    grasp_time_s: float = 0.4
    release_time_s: float = 0.3
    approach_height_m: float = 0.08
    open_aperture_m: float = 0.07
    rest_every: int | None = 2
    first_rest_after: int = 1
    rest_interval_s: tuple[float, float] | None = None
    rest_duration_s: tuple[float, float] = (2.0, 4.0)
    dwell_s: tuple[float, float] = (0.3, 1.0)
    body_margin_m: float = 0.05
    lookahead_m: float = 0.03
    backoff_m: float = 0.10

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("name", self.name, "must be a non-empty string")
        v = check_positive("peak_speed_mps", self.peak_speed_mps)
        if v > MAX_HAND_SPEED_MPS:
            raise ConfigError("peak_speed_mps", self.peak_speed_mps,
                              f"must be <= {MAX_HAND_SPEED_MPS} m/s")
        if v > SSM_HUMAN_SPEED_MPS:
            log.warning("style %s: peak hand speed %.2f m/s exceeds the SSM assumption %.1f m/s",
                        self.name, v, SSM_HUMAN_SPEED_MPS)
        check_positive("wait_margin_m", self.wait_margin_m, allow_zero=True)
        check_positive("slow_band_m", self.slow_band_m, allow_zero=True)
        p = self.patience_s
        if (isinstance(p, bool) or not isinstance(p, int | float | np.floating | np.integer)
                or math.isnan(p) or p <= 0):
            raise ConfigError("patience_s", p, "must be a number > 0 (math.inf: wait forever)")
        b = check_positive("bold_rate", self.bold_rate)
        if b > 1.0:
            raise ConfigError("bold_rate", self.bold_rate, "must be <= 1")
        check_positive("grasp_time_s", self.grasp_time_s, allow_zero=True)
        check_positive("release_time_s", self.release_time_s, allow_zero=True)
        check_positive("approach_height_m", self.approach_height_m)
        a = check_positive("open_aperture_m", self.open_aperture_m)
        if not APERTURE_MIN <= a <= APERTURE_MAX:
            raise ConfigError("open_aperture_m", self.open_aperture_m,
                              f"must be in [{APERTURE_MIN}, {APERTURE_MAX}] m")
        if self.rest_every is not None:
            check_int("rest_every", self.rest_every, minimum=1)
        check_int("first_rest_after", self.first_rest_after, minimum=1)
        if self.rest_interval_s is not None:
            object.__setattr__(self, "rest_interval_s",
                               _range("rest_interval_s", self.rest_interval_s, positive=True))
        object.__setattr__(self, "rest_duration_s",
                           _range("rest_duration_s", self.rest_duration_s, positive=False))
        object.__setattr__(self, "dwell_s", _range("dwell_s", self.dwell_s, positive=False))
        check_positive("body_margin_m", self.body_margin_m, allow_zero=True)
        check_positive("lookahead_m", self.lookahead_m)
        check_positive("backoff_m", self.backoff_m)

    def rest_due_after(self, n: int) -> bool:
        """True if the count schedule asks for a rest after the ``n``-th placement (or reach)."""
        k = self.rest_every
        return k is not None and n >= self.first_rest_after and (n - self.first_rest_after) % k == 0

    def progress_rate(self, distance: float) -> float:
        """The hesitation rate ``r(d)`` of the class docstring (before patience)."""
        m, b = self.wait_margin_m, self.slow_band_m
        if distance < m:
            return 0.0
        if b > 0.0 and distance < m + b:
            return (distance - m) / b
        return 1.0


CAUTIOUS = HumanStyle(
    name="cautious", peak_speed_mps=0.45, wait_margin_m=0.15, slow_band_m=0.10, patience_s=8.0,
    bold_rate=0.4, grasp_time_s=0.6, release_time_s=0.5, rest_duration_s=(3.0, 6.0),
    dwell_s=(0.5, 1.5), body_margin_m=0.08,
)
"""A participant who moves slowly (0.45 m/s) and keeps well clear of the robots."""

BRISK = HumanStyle(
    name="brisk", peak_speed_mps=0.8, wait_margin_m=0.06, slow_band_m=0.04, patience_s=2.5,
    bold_rate=0.7, grasp_time_s=0.3, release_time_s=0.25, rest_duration_s=(1.5, 3.0),
    dwell_s=(0.2, 0.6), body_margin_m=0.04,
)
"""A participant at the SSM speed (0.8 m/s) who lets robots come close before waiting."""


# ------------------------------------------------------------------------------------------------
# Helpers shared by both participants


class _Transport(Protocol):  # structural: any dvmc transport endpoint satisfies it
    def publish(self, topic: str, msg: Any) -> None: ...
    def subscribe(self, topic_prefix: str) -> Any: ...


def _unit_xy(v: np.ndarray, field: str, value: Any) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    if n < 1e-9:
        raise ConfigError(field, value, "must not be straight above the workspace centre")
    return np.array([v[0] / n, v[1] / n, 0.0])


def _check_rng(rng: Any) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise ConfigError("rng", rng, "must be a numpy.random.Generator")
    return rng


def _check_style(style: Any) -> HumanStyle:
    if not isinstance(style, HumanStyle):
        raise ConfigError("style", style, "must be a HumanStyle")
    return style


def _check_transport(transport: Any) -> _Transport:
    if not (callable(getattr(transport, "publish", None))
            and callable(getattr(transport, "subscribe", None))):
        raise ConfigError("transport", transport, "must have publish() and subscribe()")
    return transport


APERTURE_QUANTUM_M = 1e-4
"""Simulated hands open and close in steps of 0.1 mm, so their poses can be cached."""


@functools.lru_cache(maxsize=2048)
def _cached_shape(aperture_steps: int, right_hand: bool) -> np.ndarray:
    shape = hand_shape(aperture_steps * APERTURE_QUANTUM_M, right_hand=right_hand)
    shape.setflags(write=False)
    return shape


class _HandState:
    """Grasp point, yaw reference and aperture of one hand, and its keypoints (cached)."""

    def __init__(self, position: np.ndarray, shoulder: np.ndarray, aperture: float,
                 right_hand: bool) -> None:
        self.pos = position.copy()
        self.vel = np.zeros(3)
        self.shoulder = shoulder
        self.right_hand = bool(right_hand)
        self._steps = 0
        self.aperture = aperture
        self._kp: np.ndarray | None = None

    @property
    def aperture(self) -> float:
        return self._steps * APERTURE_QUANTUM_M

    @aperture.setter
    def aperture(self, value: float) -> None:
        self._steps = int(round(value / APERTURE_QUANTUM_M))
        self._kp = None

    def touch(self) -> None:
        self._kp = None

    @property
    def yaw(self) -> float:
        d = self.pos - self.shoulder
        return math.atan2(d[1], d[0])

    def keypoints(self) -> np.ndarray:
        if self._kp is None:
            self._kp = place_hand(_cached_shape(self._steps, self.right_hand), self.pos, self.yaw)
        return self._kp.copy()


def _check_step(t: Any, dt: Any, t_now: float) -> tuple[float, float]:
    t = check_finite("t", t)
    dt = check_positive("dt", dt)
    if t < t_now - 1e-9:
        raise ConfigError("t", t, f"must not be before the hand's clock ({t_now})")
    return t, dt


STATION_BLOCKS_M = 0.25
"""On a layout of several grids, the blocks of a person's station are those within this xy
distance of its grid centre (its ring; a neighbour's ring starts 0.26 m away at the smallest
pitch)."""


def _station_blocks(layout: Layout, g: np.ndarray) -> np.ndarray:
    """The blocks around the grid centred at ``g``: all of them on a one-grid table."""
    if not layout.extra_grids:
        return layout.blocks
    b = layout.blocks
    return b[np.hypot(*(b - g)[:, :2].T) < STATION_BLOCKS_M]


def task_rest_pose(layout: Layout, anchor: Any, rest_offset_m: float = 0.35,
                   rest_height_m: float = 0.15) -> np.ndarray:
    """The rest pose of a :class:`SimulatedHuman` standing at ``anchor`` (module doc):
    ``g + (r_edge + rest_offset_m)·u`` at ``table_z + rest_height_m``."""
    a = as_vector("anchor", anchor, 3)
    grid = layout.grid_near(a)   # the station the person works at (the only grid on a table)
    g = grid.center_array
    u = _unit_xy(a - g, "anchor", anchor)
    r_edge = max(grid.half_size,
                 float(np.max((_station_blocks(layout, g) - g) @ u)) + 0.5 * layout.block_size)
    p = g + (r_edge + rest_offset_m) * u
    p[2] = g[2] + rest_height_m
    return p


# ------------------------------------------------------------------------------------------------
# The task-doing participant


class Phase(StrEnum):
    """What a :class:`SimulatedHuman` is doing."""

    IDLE = "idle"            # no confirmed pair: claiming (hand holds still)
    REACH = "reach"          # to above the block, then down to it
    GRASP = "grasp"          # dwell at the block, fingers closing
    CARRY = "carry"          # up, over to above the cell, down
    PLACE = "place"          # dwell at the cell, fingers opening
    RETURN = "return"        # up, clear of the placed block
    WITHDRAW = "withdraw"    # moving to the rest pose
    RESTING = "resting"      # parked at the rest pose, out of view
    FINISHED = "finished"    # nothing left to do: parked at the rest pose


@dataclass
class _Leg:
    target: np.ndarray
    spot: tuple[ClaimKind, int, np.ndarray] | None  # what the person watches on this leg
    retreat: bool = False   # a back-off leg (see HumanStyle's body rule)


class SimulatedHuman:
    """A participant who places blocks into cells with one hand (paper Sections IV, V-B, V-C).

    Parameters: ``human_id`` (agent id ``"human/<id>"``), ``anchor`` (3,) where the person
    stands, the ``layout``, their ``assignment`` (for ``"human/<id>"``) and cell ``order``, a
    ``transport`` endpoint, a :class:`HumanStyle`, a ``numpy.random.Generator`` (rest durations
    and intervals) and ``claim_settle_s`` (the claim confirmation window, as for robots).
    Keywords: ``rest_offset_m`` / ``rest_height_m`` (rest pose, module doc), ``claim_refresh_s``,
    ``right_hand``, ``t0`` (the clock at construction).

    Behaviour (:class:`Phase`): starting parked at the rest pose, the person claims a (block,
    cell) pair with a :class:`~dvmc.task.TaskSelector` and their own
    :class:`~dvmc.task.ClaimBook` — publishing every claim on topic ``"claim"`` and feeding the
    book with every claim drained from ``"claim"`` — and waits for it to be confirmed
    (``IDLE``); then ``REACH`` (to ``approach_height_m`` above the block, then down onto it),
    ``GRASP`` (dwell ``grasp_time_s``; at its end ``holding`` is the block, event ``grasped``),
    ``CARRY`` (up, over to above the cell, down), ``PLACE`` (dwell ``release_time_s``; at its end
    ``holding`` is -1, event ``released``, the block and cell are marked DONE), ``RETURN`` (up).
    Then the rest schedule of the style decides between resting (``WITHDRAW`` to the rest pose,
    event ``rest_start`` on arrival, ``RESTING`` for a drawn duration, ``rest_end``, back to
    ``IDLE``) and going on at once. When no allowed cell or block is left the hand withdraws and
    the person is ``FINISHED``; when everything left is claimed by others it withdraws and keeps
    trying from the rest pose (event ``standby``).

    Adaptation (the hesitation rule of :class:`HumanStyle`): robot body points come from the
    latest :class:`~dvmc.messages.RobotState` of each robot drained from ``"state/robot"`` (its
    12 points and its tool). On every ``REACH`` leg the person watches the block, on every
    ``CARRY`` leg the cell (place position): the hand's progress rate is ``r(d)`` of the nearest
    robot point's distance ``d`` to that spot, evaluated at every step — so a robot near the spot
    before the move keeps the hand where it is (it does not start), a robot arriving during the
    move slows and then stops the hand mid-way, and the hand resumes along the same path when the
    robot leaves (events ``wait`` and ``resume``; ``proceed`` when patience ran out). Withdrawing
    and returning are not held up by the spot; dwelling never is. On every leg the body rule of
    :class:`HumanStyle` keeps the hand from moving into a robot's links (the arm it reaches
    past, a shoulder): it waits, and after ``patience_s`` it backs off and comes again
    (``back_off``). The world moves the held block with ``grasp_point`` and decides
    placements; this class only reports ``holding``.

    While it holds a pair the person re-publishes its two claims (same time stamps, harmless
    for every book) every ``claim_refresh_s`` (0.5 s), because humans publish nothing else and
    robots release the claims of an agent silent for longer than their lease (2 s).
    Deterministic for a given generator (draws: one interval at start if ``rest_interval_s``,
    one duration per rest, one interval after each rest).
    """

    def __init__(
        self,
        human_id: int,
        anchor: Any,
        layout: Layout,
        assignment: Assignment,
        order: Any,
        transport: _Transport,
        style: HumanStyle,
        rng: np.random.Generator,
        claim_settle_s: float = 0.05,
        *,
        rest_offset_m: float = 0.35,
        rest_height_m: float = 0.15,
        claim_refresh_s: float = 0.5,
        right_hand: bool = True,
        t0: float = 0.0,
    ) -> None:
        self.id = check_int("human_id", human_id, minimum=0)
        self.agent_id = f"human/{self.id}"
        if not isinstance(layout, Layout):
            raise ConfigError("layout", layout, "must be a Layout")
        self.layout = layout
        self.anchor = as_vector("anchor", anchor, 3)
        self.style = _check_style(style)
        self.rng = _check_rng(rng)
        self.transport = _check_transport(transport)
        self.claim_refresh_s = check_positive("claim_refresh_s", claim_refresh_s)
        rest_offset_m = check_positive("rest_offset_m", rest_offset_m)
        rest_height_m = check_positive("rest_height_m", rest_height_m)
        self.book = ClaimBook(settle_s=claim_settle_s)
        self.selector = TaskSelector(self.agent_id, assignment, order)

        grid = layout.grid_near(self.anchor)   # the person's station (the table's only grid)
        g = grid.center_array
        u = _unit_xy(self.anchor - g, "anchor", anchor)
        s = layout.block_size
        r_edge = max(grid.half_size,
                     float(np.max((_station_blocks(layout, g) - g) @ u)) + 0.5 * s)
        self.table_z = float(g[2])
        self.rest_pose = task_rest_pose(layout, self.anchor, rest_offset_m, rest_height_m)
        r_anchor = float(np.hypot(*(self.anchor - g)[:2]))
        shoulder = g + (max(r_anchor, r_edge + rest_offset_m) + SHOULDER_BACK_M) * u
        shoulder[2] = self.table_z
        self._hand = _HandState(self.rest_pose, shoulder, style.open_aperture_m, right_hand)
        self._held_aperture = min(max(s + PAD_WIDTH_M, APERTURE_MIN), APERTURE_MAX)
        self._cells = layout.cell_centers()

        self._subs = {
            "claim": transport.subscribe(Claim.TOPIC),
            "state": transport.subscribe(RobotState.TOPIC),
        }
        self._robots: dict[int, RobotState] = {}
        self._robot_pts = np.zeros((0, 3))
        self._seg0 = np.zeros((0, 3))      # link capsules of every robot: ends and radii
        self._seg1 = np.zeros((0, 3))
        self._seg_r = np.zeros(0)
        self._kp_r = np.full(21, HAND_KEYPOINT_RADIUS_M)
        self._blocked_s = 0.0
        self._body_blocked = False

        self._t = check_finite("t0", t0)
        self._phase = Phase.IDLE
        self._legs: list[_Leg] = []
        self._leg: _Leg | None = None
        self._motion: MinJerkMotion | None = None
        self._rate = 1.0
        self._dwell_total = 0.0
        self._dwell_left = 0.0
        self._withdraw_mode = "rest"
        self._pair: tuple[int, int] | None = None
        self._holding = -1
        self._placed = 0
        self._rests = 0
        self._waiting = False
        self._waited_s = 0.0
        self._bold = False
        self._last_refresh = -math.inf
        self._active_since = self._t
        self._next_interval = self._draw_interval()
        self.events: list[Event] = []  # (origin HUMAN)
        self.dropped_messages = 0

    # ---------------------------------------------------------------- read-only interface
    @property
    def t(self) -> float:
        """The time the properties describe (``t + dt`` of the last :meth:`step`)."""
        return self._t

    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def keypoints(self) -> np.ndarray:
        """The true hand pose now, ``(21, 3)`` (:func:`~dvmc.human.hand.hand_keypoints`)."""
        return self._hand.keypoints()

    @property
    def grasp_point(self) -> np.ndarray:
        return self._hand.pos.copy()

    @property
    def velocity(self) -> np.ndarray:
        """Velocity of the grasp point [m/s] (the whole hand translates with it)."""
        return self._hand.vel.copy()

    @property
    def aperture(self) -> float:
        """Thumb-index distance [m] (open, closing during the grasp, block + pads while
        holding, opening during the release), in steps of ``APERTURE_QUANTUM_M`` (0.1 mm)."""
        return self._hand.aperture

    @property
    def visible(self) -> bool:
        """False exactly while the hand is parked at the rest pose (out of the camera's view)."""
        return float(np.linalg.norm(self._hand.pos - self.rest_pose)) > _PARK_TOL_M

    @property
    def holding(self) -> int:
        return self._holding

    @property
    def finished(self) -> bool:
        return self._phase is Phase.FINISHED

    @property
    def placed(self) -> int:
        """Number of blocks released into cells so far."""
        return self._placed

    @property
    def rests(self) -> int:
        """Number of rests started so far."""
        return self._rests

    @property
    def waiting(self) -> bool:
        """True while the hand holds still because a robot is near its spot."""
        return self._waiting

    # ---------------------------------------------------------------- messages
    def _drain(self) -> None:
        for msg in self._subs["claim"].drain():
            if isinstance(msg, Claim):
                self.book.ingest(msg)
            else:
                self.dropped_messages += 1
        changed = False
        for msg in self._subs["state"].drain():
            if not isinstance(msg, RobotState):
                self.dropped_messages += 1
                continue
            old = self._robots.get(msg.robot_id)
            if old is None or msg.seq > old.seq:
                self._robots[msg.robot_id] = msg
                changed = True
        if changed:
            self._robot_pts = np.concatenate(
                [np.vstack([s.points, s.tool[None, :]]) for s in self._robots.values()])
            bodies = [s.points for s in self._robots.values()]
            self._seg0 = np.ascontiguousarray(np.concatenate([b[CAP0] for b in bodies]))
            self._seg1 = np.ascontiguousarray(np.concatenate([b[CAP1] for b in bodies]))
            self._seg_r = np.tile(CAPSULE_RADII, len(bodies))

    def _publish(self, claims: tuple[Claim, ...], t: float) -> None:
        for c in claims:
            self.transport.publish(Claim.TOPIC, c)
        if claims:
            self._last_refresh = t

    def _refresh_claims(self, t: float) -> None:
        cur = self.selector.current
        if cur is None or t - self._last_refresh < self.claim_refresh_s:
            return
        self._publish((Claim(self.agent_id, cur.t, ClaimKind.BLOCK, cur.block, ClaimAction.CLAIM),
                       Claim(self.agent_id, cur.t, ClaimKind.CELL, cur.cell, ClaimAction.CLAIM)),
                      t)

    def body_gap(self, offset: Any = (0.0, 0.0, 0.0)) -> float:
        """Smallest surface gap [m] between the hand's keypoints moved by ``offset`` (3,) and
        every known robot link capsule (inf if no robot is known); negative: touching."""
        if not len(self._seg_r):
            return math.inf
        kp = np.ascontiguousarray(self._hand.keypoints() + np.asarray(offset, dtype=float))
        gaps = np.empty((len(self._seg_r), len(kp)))
        capsule_gaps(self._seg0, self._seg1, self._seg_r, kp, kp, self._kp_r, gaps)
        return float(gaps.min())

    def _held_back(self, target: np.ndarray) -> bool:
        """The body rule of :class:`HumanStyle`: would the next bit of the leg toward
        ``target`` bring the hand within ``body_margin_m`` of a robot link, closer than now?"""
        st = self.style
        d = target - self._hand.pos
        n = float(np.linalg.norm(d))
        if n < 1e-9 or not len(self._seg_r):
            return False
        # cheap bound first: keypoints lie within 0.15 m of the grasp point, a capsule within
        # its radius (<= 0.06 m) of its axis, an axis point within 0.22 m (half the longest
        # link) of a body point
        near = float(np.sqrt(((self._robot_pts - self._hand.pos) ** 2).sum(axis=1)).min())
        if near > 0.15 + 0.06 + 0.22 + st.body_margin_m + st.lookahead_m:
            return False
        ahead = self.body_gap(d / n * min(st.lookahead_m, n))
        return ahead < st.body_margin_m and ahead < self.body_gap() - 1e-9

    def robot_distance(self, point: Any) -> float:
        """Distance [m] from ``point`` to the nearest robot body point known (inf if none)."""
        if not len(self._robot_pts):
            return math.inf
        p = as_vector("point", point, 3)
        return float(np.sqrt(((self._robot_pts - p) ** 2).sum(axis=1)).min())

    # ---------------------------------------------------------------- schedule
    def _draw_interval(self) -> float:
        r = self.style.rest_interval_s
        return math.inf if r is None else float(self.rng.uniform(r[0], r[1]))

    def _rest_due(self, now: float) -> bool:
        return (self.style.rest_due_after(self._placed)
                or now - self._active_since >= self._next_interval)

    # ---------------------------------------------------------------- stepping
    def step(self, t: float, dt: float) -> None:
        """Advance from ``t`` to ``t + dt`` (module doc): drain messages, decide, move."""
        t, dt = _check_step(t, dt, self._t)
        self._drain()
        self._refresh_claims(t)
        now, rem = t, dt
        for _ in range(_MAX_TRANSITIONS):
            if rem <= _EPS_T:
                break
            used = self._advance(t, now, rem)
            now += used
            rem -= used
        else:
            log.debug("%s: transition limit reached at t=%.4f", self.agent_id, now)
        self._hand.vel = (self._motion.velocity(self._rate)
                          if self._motion is not None and self._phase in _MOVING else np.zeros(3))
        self._hand.touch()
        self._t = t + dt

    def _advance(self, t_step: float, now: float, rem: float) -> float:
        ph = self._phase
        if ph is Phase.IDLE:
            return self._idle(t_step, rem)
        if ph in _MOVING:
            return self._move(now, rem)
        if ph in (Phase.GRASP, Phase.PLACE, Phase.RESTING):
            return self._dwell(t_step, now, rem)
        return rem  # FINISHED: parked

    def _event(self, t: float, kind: EventKind, info: dict | None = None) -> None:
        self.events.append(Event(t, self.agent_id, kind, info or {}, Origin.HUMAN))
        log.debug("%s t=%.3f %s %s", self.agent_id, t, kind, info or "")

    # -- IDLE: claim a pair
    def _idle(self, t: float, rem: float) -> float:
        res = self.selector.resolve(self.book, t)
        if res.state is PairState.IDLE:
            pair = self.selector.next_pair(self.book, t)
            if pair is None:
                if self.selector.finished(self.book):
                    self._start_withdraw(t, "final")
                    return 0.0
                if self.visible:
                    self._event(t, EventKind.STANDBY)
                    self._start_withdraw(t, "standby")
                    return 0.0
                return rem
            self._publish(pair.claims, t)
            return rem
        self._publish(res.claims, t)
        if res.state is PairState.CONFIRMED and res.pair is not None:
            self._start_reach(t, res.pair.block, res.pair.cell)
            return 0.0
        return rem

    def _start_legs(self, phase: Phase, legs: list[_Leg]) -> None:
        self._phase = phase
        self._legs = legs
        self._leg = None
        self._motion = None
        self._waiting = False
        self._waited_s = 0.0
        self._bold = False
        self._blocked_s = 0.0

    def _start_reach(self, t: float, block: int, cell: int) -> None:
        self._pair = (block, cell)
        b = self.layout.blocks[block]
        up = np.array([0.0, 0.0, self.style.approach_height_m])
        spot = (ClaimKind.BLOCK, block, b)
        self._event(t, EventKind.PAIR, {"block": block, "cell": cell})
        self._start_legs(Phase.REACH, [_Leg(b + up, spot), _Leg(b.copy(), spot)])

    def _start_carry(self) -> None:
        block, cell = self._pair  # type: ignore[misc]
        b, c = self.layout.blocks[block], self._cells[cell]
        up = np.array([0.0, 0.0, self.style.approach_height_m])
        spot = (ClaimKind.CELL, cell, c)
        self._start_legs(Phase.CARRY,
                         [_Leg(b + up, spot), _Leg(c + up, spot), _Leg(c.copy(), spot)])

    def _start_withdraw(self, t: float, mode: str) -> None:
        self._withdraw_mode = mode
        if mode == "rest":
            self._event(t, EventKind.WITHDRAW, {"placed": self._placed})
        self._start_legs(Phase.WITHDRAW, [_Leg(self.rest_pose.copy(), None)])

    # -- moving phases
    def _leg_rate(self, now: float) -> float:
        leg = self._leg
        if leg is None or leg.spot is None:
            return 1.0
        kind, item, pos = leg.spot
        d = self.robot_distance(pos)
        r = self.style.progress_rate(d)
        if self._bold:
            return max(r, self.style.bold_rate)
        if r == 0.0 and self._waited_s >= self.style.patience_s:
            self._bold = True
            self._waiting = False
            self._event(now, EventKind.PROCEED, {"spot": kind.value, "item": item, "distance_m": d})
            return self.style.bold_rate
        if r == 0.0 and not self._waiting:
            self._waiting = True
            self._event(now, EventKind.WAIT, {"spot": kind.value, "item": item, "distance_m": d})
        elif r > 0.0 and self._waiting:
            self._waiting = False
            self._event(now, EventKind.RESUME, {"spot": kind.value, "item": item, "distance_m": d})
        return r

    def _move(self, now: float, rem: float) -> float:
        if self._motion is None or self._motion.done:
            if not self._legs:
                self._motion = None
                self._end_motion(now)
                return 0.0
            self._leg = self._legs.pop(0)
            self._motion = MinJerkMotion(self._hand.pos, self._leg.target,
                                         self.style.peak_speed_mps)
            if self._motion.done:
                return 0.0
        self._rate = self._leg_rate(now)
        blocked = self._held_back(self._leg.target)
        if blocked != self._body_blocked:
            self._body_blocked = blocked
            self._event(now, EventKind.BLOCKED if blocked else EventKind.UNBLOCKED,
                        {"gap_m": self.body_gap()})
        if blocked:
            self._rate = 0.0
            if self._blocked_s >= self.style.patience_s and self._phase is not Phase.WITHDRAW:
                self._back_off(now)
                return 0.0
        used = self._motion.advance(rem, self._rate)
        if self._rate == 0.0:
            self._waited_s += used
        if blocked:
            self._blocked_s += used
        self._hand.pos = self._motion.position
        return used

    def _back_off(self, now: float) -> None:
        """Go around the arm in the way: back off ``backoff_m`` (up and back toward the person),
        then take the rest of the path again (the current leg first)."""
        leg = self._leg
        assert leg is not None
        back = self.rest_pose - self._hand.pos
        back[2] = 0.0
        n = float(np.linalg.norm(back))
        away = np.array([0.0, 0.0, 1.0]) + (back / n if n > 1e-9 else 0.0)
        away /= np.linalg.norm(away)
        retreat = self._hand.pos + self.style.backoff_m * away
        self._event(now, EventKind.BACK_OFF, {"gap_m": self.body_gap(),
                                      "waited_s": self._blocked_s})
        if not leg.retreat:
            self._legs.insert(0, leg)
        self._legs.insert(0, _Leg(retreat, None, retreat=True))
        self._leg = None
        self._motion = None
        self._blocked_s = 0.0
        self._body_blocked = False

    def _end_motion(self, now: float) -> None:
        ph = self._phase
        self._leg = None
        if ph is Phase.REACH:
            self._start_dwell(Phase.GRASP, self.style.grasp_time_s)
        elif ph is Phase.CARRY:
            self._start_dwell(Phase.PLACE, self.style.release_time_s)
        elif ph is Phase.RETURN:
            self._after_placement(now)
        elif ph is Phase.WITHDRAW:
            self._hand.pos = self.rest_pose.copy()
            mode = self._withdraw_mode
            if mode == "final":
                self._phase = Phase.FINISHED
                self._event(now, EventKind.FINISHED, {"placed": self._placed})
            elif mode == "rest":
                lo, hi = self.style.rest_duration_s
                dur = float(self.rng.uniform(lo, hi))
                self._rests += 1
                self._event(now, EventKind.REST_START, {"duration_s": dur, "placed": self._placed})
                self._start_dwell(Phase.RESTING, dur)
            else:
                self._phase = Phase.IDLE

    def _after_placement(self, now: float) -> None:
        if self.selector.finished(self.book):
            self._start_withdraw(now, "final")
        elif self._rest_due(now):
            self._start_withdraw(now, "rest")
        else:
            self._phase = Phase.IDLE

    # -- dwelling phases
    def _start_dwell(self, phase: Phase, duration: float) -> None:
        self._phase = phase
        self._dwell_total = duration
        self._dwell_left = duration
        self._motion = None

    def _dwell(self, t_step: float, now: float, rem: float) -> float:
        used = min(rem, self._dwell_left)
        self._dwell_left -= used
        ph = self._phase
        if ph in (Phase.GRASP, Phase.PLACE):
            frac = 1.0 if self._dwell_total <= 0 else 1.0 - self._dwell_left / self._dwell_total
            a_open, a_held = self.style.open_aperture_m, self._held_aperture
            a0, a1 = (a_open, a_held) if ph is Phase.GRASP else (a_held, a_open)
            self._hand.aperture = float(a0 + (a1 - a0) * min_jerk(frac))
        if self._dwell_left > _EPS_T:
            return used
        end = now + used
        block, cell = self._pair if self._pair is not None else (-1, -1)
        if ph is Phase.GRASP:
            self._holding = block
            self._event(end, EventKind.GRASPED, {"block": block, "cell": cell})
            self._start_carry()
        elif ph is Phase.PLACE:
            self._holding = -1
            self._placed += 1
            self._event(end, EventKind.RELEASED, {"block": block, "cell": cell})
            self._publish(self.selector.complete(self.book, t_step), t_step)
            self._pair = None
            up = np.array([0.0, 0.0, self.style.approach_height_m])
            self._start_legs(Phase.RETURN, [_Leg(self._cells[cell] + up, None)])
        else:
            self._event(end, EventKind.REST_END, {"placed": self._placed})
            self._active_since = end
            self._next_interval = self._draw_interval()
            self._phase = Phase.IDLE
        return used


_MOVING = frozenset({Phase.REACH, Phase.CARRY, Phase.RETURN, Phase.WITHDRAW})


# ------------------------------------------------------------------------------------------------
# The reaching hand of Exp. 1 / the spring-profile experiments


class ReachPhase(StrEnum):
    """What a :class:`ReachingHuman` is doing."""

    IDLE = "idle"            # parked at the rest pose, about to reach
    REACH = "reach"          # moving in to the reach point
    DWELL = "dwell"          # holding at the reach point
    RETURN = "return"        # back out to the ready point at the table edge
    PAUSE = "pause"          # at the ready point, before the next reach
    WITHDRAW = "withdraw"    # to the rest pose
    RESTING = "resting"      # parked out of view
    FINISHED = "finished"


class ReachingHuman:
    """A hand that repeatedly reaches in toward a point and withdraws (paper V-A, V-B).

    Geometry: ``target`` (3,) is the point reached for (e.g. a robot's tool near the grid
    centre, or anything the world sets with :meth:`set_target`), ``anchor`` (3,) where the person
    stands; ``u`` is the xy direction from the target toward the anchor. The *ready point* is
    ``target + ready_distance_m·u`` (the table edge, 0.30 m) at height
    ``max(target_z, table_z + 0.10)``; the *rest pose* ``rest_offset_m`` (0.35 m) further along
    ``u`` at ``table_z + rest_height_m`` (0.15 m), out of view.

    Cycle: from the rest pose (or the ready point), a min-jerk reach to the *reach point*
    ``p = target + reach_distance_m·ê + j`` where ``ê`` is the unit vector from the target toward
    the ready point (the hand stops ``reach_distance_m`` short along its approach; 0: the grasp
    point would touch the target if it stayed put) and ``j`` a random offset uniform in a disc of
    radius ``jitter_m`` perpendicular to ``ê`` (0 by default); a dwell drawn from
    ``style.dwell_s``; a return to the ready point; a pause drawn from ``style.dwell_s``; and
    again. The rest schedule of the style counts reaches: after reach ``n`` with
    ``style.rest_due_after(n)`` (or the rest interval elapsed) the hand withdraws to the rest
    pose (event ``rest_start`` on arrival), stays for a duration drawn from
    ``style.rest_duration_s`` (``rest_end``) and reaches again. After ``n_reaches`` reaches (None:
    forever) it withdraws for good (``finished``). Events: ``reach_start`` / ``reach_end``
    (``{"n", "distance_m"}``: grasp point to target at arrival), ``rest_start``, ``rest_end``,
    ``finished``. Same read-only interface as :class:`SimulatedHuman` (``holding`` is always -1).
    """

    def __init__(
        self,
        human_id: int,
        target: Any,
        anchor: Any,
        style: HumanStyle,
        rng: np.random.Generator,
        *,
        reach_distance_m: float = 0.0,
        jitter_m: float = 0.0,
        n_reaches: int | None = None,
        ready_distance_m: float = 0.30,
        rest_offset_m: float = 0.35,
        rest_height_m: float = 0.15,
        table_z: float = 0.0,
        right_hand: bool = True,
        t0: float = 0.0,
    ) -> None:
        self.id = check_int("human_id", human_id, minimum=0)
        self.agent_id = f"human/{self.id}"
        self.style = _check_style(style)
        self.rng = _check_rng(rng)
        self._target = as_vector("target", target, 3)
        self.anchor = as_vector("anchor", anchor, 3)
        self.reach_distance_m = check_positive("reach_distance_m", reach_distance_m,
                                               allow_zero=True)
        self.jitter_m = check_positive("jitter_m", jitter_m, allow_zero=True)
        self.n_reaches = None if n_reaches is None else check_int("n_reaches", n_reaches,
                                                                  minimum=1)
        ready_distance_m = check_positive("ready_distance_m", ready_distance_m)
        rest_offset_m = check_positive("rest_offset_m", rest_offset_m)
        rest_height_m = check_positive("rest_height_m", rest_height_m)
        self.table_z = check_finite("table_z", table_z)
        u = _unit_xy(self.anchor - self._target, "anchor", anchor)
        self.ready_point = self._target + ready_distance_m * u
        self.ready_point[2] = max(float(self._target[2]), self.table_z + 0.10)
        self.rest_pose = self._target + (ready_distance_m + rest_offset_m) * u
        self.rest_pose[2] = self.table_z + rest_height_m
        r_anchor = float(np.hypot(*(self.anchor - self._target)[:2]))
        shoulder = self._target + (max(r_anchor, ready_distance_m + rest_offset_m)
                                   + SHOULDER_BACK_M) * u
        shoulder[2] = self.table_z
        self._hand = _HandState(self.rest_pose, shoulder, style.open_aperture_m, right_hand)
        self._t = check_finite("t0", t0)
        self._phase = ReachPhase.IDLE
        self._motion: MinJerkMotion | None = None
        self._dwell_left = 0.0
        self._after_withdraw = ReachPhase.RESTING
        self._reaches = 0
        self._rests = 0
        self._active_since = self._t
        self._next_interval = self._draw_interval()
        self.events: list[Event] = []  # (origin HUMAN)

    # ---------------------------------------------------------------- interface
    @property
    def t(self) -> float:
        return self._t

    @property
    def phase(self) -> ReachPhase:
        return self._phase

    @property
    def target(self) -> np.ndarray:
        return self._target.copy()

    def set_target(self, target: Any) -> None:
        """Reach for ``target`` from the next reach on (the motion under way is kept)."""
        self._target = as_vector("target", target, 3)

    @property
    def keypoints(self) -> np.ndarray:
        return self._hand.keypoints()

    @property
    def grasp_point(self) -> np.ndarray:
        return self._hand.pos.copy()

    @property
    def velocity(self) -> np.ndarray:
        return self._hand.vel.copy()

    @property
    def visible(self) -> bool:
        return float(np.linalg.norm(self._hand.pos - self.rest_pose)) > _PARK_TOL_M

    @property
    def holding(self) -> int:
        return -1

    @property
    def finished(self) -> bool:
        return self._phase is ReachPhase.FINISHED

    @property
    def reaches(self) -> int:
        return self._reaches

    @property
    def rests(self) -> int:
        return self._rests

    # ---------------------------------------------------------------- behaviour
    def _draw_interval(self) -> float:
        r = self.style.rest_interval_s
        return math.inf if r is None else float(self.rng.uniform(r[0], r[1]))

    def _draw(self, lo_hi: tuple[float, float]) -> float:
        return float(self.rng.uniform(lo_hi[0], lo_hi[1]))

    def reach_point(self) -> np.ndarray:
        """Where the next reach would stop without jitter: ``target + reach_distance_m·ê``."""
        d = self.ready_point - self._target
        n = float(np.linalg.norm(d))
        e = d / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
        return self._target + self.reach_distance_m * e

    def _jittered_reach_point(self) -> np.ndarray:
        p = self.reach_point()
        if self.jitter_m <= 0.0:
            return p
        e = self.ready_point - self._target
        e = e / max(float(np.linalg.norm(e)), 1e-9)
        a = np.cross(e, [0.0, 0.0, 1.0])
        if float(np.linalg.norm(a)) < 1e-6:
            a = np.array([1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(e, a)
        r = self.jitter_m * math.sqrt(float(self.rng.uniform()))
        phi = float(self.rng.uniform(0.0, 2.0 * math.pi))
        return p + r * (math.cos(phi) * a + math.sin(phi) * b)

    def _go(self, phase: ReachPhase, target: np.ndarray) -> None:
        self._phase = phase
        self._motion = MinJerkMotion(self._hand.pos, target, self.style.peak_speed_mps)

    def _wait(self, phase: ReachPhase, duration: float) -> None:
        self._phase = phase
        self._motion = None
        self._dwell_left = duration

    def step(self, t: float, dt: float) -> None:
        """Advance from ``t`` to ``t + dt`` (see :mod:`dvmc.human.participant`)."""
        t, dt = _check_step(t, dt, self._t)
        now, rem = t, dt
        for _ in range(_MAX_TRANSITIONS):
            if rem <= _EPS_T:
                break
            used = self._advance(now, rem)
            now += used
            rem -= used
        moving = self._motion is not None and not self._motion.done
        self._hand.vel = self._motion.velocity() if moving else np.zeros(3)
        self._hand.touch()
        self._t = t + dt

    def _advance(self, now: float, rem: float) -> float:
        ph = self._phase
        if ph is ReachPhase.FINISHED:
            return rem
        if ph is ReachPhase.IDLE:
            self._start_reach(now)
            return 0.0
        if self._motion is not None:
            used = self._motion.advance(rem)
            self._hand.pos = self._motion.position
            if self._motion.done:
                self._motion = None
                self._end_motion(now + used)
            return used
        used = min(rem, self._dwell_left)
        self._dwell_left -= used
        if self._dwell_left <= _EPS_T:
            self._end_wait(now + used)
        return used

    def _start_reach(self, now: float) -> None:
        self._event(now, EventKind.REACH_START, {"n": self._reaches + 1})
        self._go(ReachPhase.REACH, self._jittered_reach_point())

    def _event(self, t: float, kind: EventKind, info: dict | None = None) -> None:
        self.events.append(Event(t, self.agent_id, kind, info or {}, Origin.HUMAN))

    def _end_motion(self, now: float) -> None:
        ph = self._phase
        if ph is ReachPhase.REACH:
            self._reaches += 1
            d = float(np.linalg.norm(self._hand.pos - self._target))
            self._event(now, EventKind.REACH_END, {"n": self._reaches, "distance_m": d})
            self._wait(ReachPhase.DWELL, self._draw(self.style.dwell_s))
        elif ph is ReachPhase.RETURN:
            self._wait(ReachPhase.PAUSE, self._draw(self.style.dwell_s))
        elif ph is ReachPhase.WITHDRAW:
            self._hand.pos = self.rest_pose.copy()
            if self._after_withdraw is ReachPhase.FINISHED:
                self._phase = ReachPhase.FINISHED
                self._motion = None
                self._event(now, EventKind.FINISHED, {"reaches": self._reaches})
            else:
                self._rests += 1
                dur = self._draw(self.style.rest_duration_s)
                self._event(now, EventKind.REST_START,
                            {"duration_s": dur, "reaches": self._reaches})
                self._wait(ReachPhase.RESTING, dur)

    def _end_wait(self, now: float) -> None:
        ph = self._phase
        if ph is ReachPhase.DWELL:
            n = self._reaches
            if self.n_reaches is not None and n >= self.n_reaches:
                self._after_withdraw = ReachPhase.FINISHED
                self._go(ReachPhase.WITHDRAW, self.rest_pose)
            elif self.style.rest_due_after(n) or now - self._active_since >= self._next_interval:
                self._after_withdraw = ReachPhase.RESTING
                self._go(ReachPhase.WITHDRAW, self.rest_pose)
            else:
                self._go(ReachPhase.RETURN, self.ready_point)
        elif ph is ReachPhase.PAUSE:
            self._start_reach(now)
        elif ph is ReachPhase.RESTING:
            self._event(now, EventKind.REST_END, {"reaches": self._reaches})
            self._active_since = now
            self._next_interval = self._draw_interval()
            self._start_reach(now)
