"""The simulated participant who does the block task: :class:`SimulatedHuman`.

It is a hand source (:class:`~dvmc.human.source.HandSource`, the interface the world uses for
every hand) and shares its hand model, clock, event log and stepping loop with the reaching hand
(:class:`~dvmc.human.source.SimulatedHand`); its style is a :class:`~dvmc.human.style.HumanStyle`.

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

import logging
import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from dvmc.errors import (
    ConfigError,
    as_vector,
    check_positive,
)
from dvmc.events import EventKind
from dvmc.human.bodies import RobotBodies
from dvmc.human.bodyrule import BodyRule
from dvmc.human.hand import APERTURE_MAX, APERTURE_MIN
from dvmc.human.motion import MinJerkMotion, min_jerk
from dvmc.human.source import (
    EPS_T,
    SHOULDER_BACK_M,
    SimulatedHand,
    unit_xy,
)
from dvmc.human.style import HumanStyle
from dvmc.messages import Claim, ClaimAction, ClaimKind, RobotState
from dvmc.task import Assignment, ClaimBook, Layout, PairState, TaskSelector

log = logging.getLogger(__name__)

PAD_WIDTH_M = 0.015
"""Aperture added to the block side when holding: fingertip keypoints sit inside the pads."""


class _Transport(Protocol):  # structural: any dvmc transport endpoint satisfies it
    def publish(self, topic: str, msg: Any) -> None: ...
    def subscribe(self, topic_prefix: str) -> Any: ...


def _check_transport(transport: Any) -> _Transport:
    if not (callable(getattr(transport, "publish", None))
            and callable(getattr(transport, "subscribe", None))):
        raise ConfigError("transport", transport, "must have publish() and subscribe()")
    return transport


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
    u = unit_xy(a - g, "anchor", anchor)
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
    GIVING_WAY = "giving_way"  # parked at the rest pose for a while, the pair kept
    FINISHED = "finished"    # nothing left to do: parked at the rest pose


@dataclass
class _Leg:
    target: np.ndarray
    spot: tuple[ClaimKind, int, np.ndarray] | None  # what the person watches on this leg
    retreat: bool = False   # a back-off leg (see HumanStyle's body rule)


class SimulatedHuman(SimulatedHand):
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
    (``back_off``); held back ``give_way_after`` times on one reach, it gives way (``standby``:
    :attr:`Phase.GIVING_WAY` at the rest pose for ``give_way_s``, the pair kept, then the reach
    again). The world moves the held block with ``grasp_point`` and decides
    placements; this class only reports ``holding``.

    While it holds a pair the person re-publishes its two claims (same time stamps, harmless
    for every book) every ``claim_refresh_s`` (0.5 s), because humans publish nothing else and
    robots release the claims of an agent silent for longer than their lease (2 s).
    Deterministic for a given generator (draws: one interval at start if ``rest_interval_s``,
    one duration per rest, one interval after each rest).
    """

    _FINISHED = Phase.FINISHED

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
        super().__init__(human_id, style, rng)
        if not isinstance(layout, Layout):
            raise ConfigError("layout", layout, "must be a Layout")
        self.layout = layout
        self.anchor = as_vector("anchor", anchor, 3)
        self.transport = _check_transport(transport)
        self.claim_refresh_s = check_positive("claim_refresh_s", claim_refresh_s)
        rest_offset_m = check_positive("rest_offset_m", rest_offset_m)
        rest_height_m = check_positive("rest_height_m", rest_height_m)
        self.book = ClaimBook(settle_s=claim_settle_s)
        self.selector = TaskSelector(self.agent_id, assignment, order)

        grid = layout.grid_near(self.anchor)   # the person's station (the table's only grid)
        g = grid.center_array
        u = unit_xy(self.anchor - g, "anchor", anchor)
        s = layout.block_size
        r_edge = max(grid.half_size,
                     float(np.max((_station_blocks(layout, g) - g) @ u)) + 0.5 * s)
        self.table_z = float(g[2])
        self.rest_pose = task_rest_pose(layout, self.anchor, rest_offset_m, rest_height_m)
        r_anchor = float(np.hypot(*(self.anchor - g)[:2]))
        shoulder = g + (max(r_anchor, r_edge + rest_offset_m) + SHOULDER_BACK_M) * u
        shoulder[2] = self.table_z
        self._held_aperture = min(max(s + PAD_WIDTH_M, APERTURE_MIN), APERTURE_MAX)
        self._cells = layout.cell_centers()
        #: where the person sees the blocks, (B, 3) [m] (a world that moves blocks physically
        #: sets it; None: at their layout positions). A person reaches for a block where it is:
        #: one a robot's jaws pushed 3 cm off its pick position is still picked up.
        self.seen_blocks: np.ndarray | None = None

        self._subs = {
            "claim": transport.subscribe(Claim.TOPIC),
            "state": transport.subscribe(RobotState.TOPIC),
        }
        self._claim_sub = self._subs["claim"]
        self._drain_claims = self._claim_sub.drain
        self._drain_states = self._subs["state"].drain
        #: the claim subscription shows its queue (the in-process bus): drained when not empty
        self._peek_claims = isinstance(getattr(self._claim_sub, "queue", None), list)
        self._robots: dict[int, RobotState] = {}
        self._bodies = RobotBodies()   # their points and link capsules (the body rule's)
        self._rule = BodyRule(self.style, self._bodies)
        self._blocked_s = 0.0
        self._body_blocked = False
        self._back_offs = 0     # on the current legs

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
        self._waiting = False
        self._waited_s = 0.0
        self._bold = False
        self._last_refresh = -math.inf
        self.dropped_messages = 0
        self._start(shoulder, right_hand, t0)

    # ---------------------------------------------------------------- read-only interface
    @property
    def aperture(self) -> float:
        """Thumb-index distance [m] (open, closing during the grasp, block + pads while
        holding, opening during the release), in steps of ``APERTURE_QUANTUM_M`` (0.1 mm)."""
        return self._hand.aperture

    @property
    def placed(self) -> int:
        """Number of blocks released into cells so far."""
        return self._placed

    @property
    def waiting(self) -> bool:
        """True while the hand holds still because a robot is near its spot."""
        return self._waiting

    # ---------------------------------------------------------------- messages
    def _drain(self) -> None:
        if not self._peek_claims or self._claim_sub.queue:
            claims = self._drain_claims()
            for msg in claims:
                if isinstance(msg, Claim):
                    self.book.ingest(msg)
                else:
                    self.dropped_messages += 1
        states = self._drain_states()
        if not states:
            return
        robots = self._robots
        changed = False
        for msg in states:
            if type(msg) is not RobotState and not isinstance(msg, RobotState):
                self.dropped_messages += 1
                continue
            old = robots.get(msg.robot_id)
            if old is None or msg.seq > old.seq:
                robots[msg.robot_id] = msg
                changed = True
        if changed:
            self._bodies.update(robots.values())

    def use_fitted_body(self, geometry: np.ndarray, radii: np.ndarray,
                        keypoint_radius: float) -> None:
        """Judge the body rule on the fitted capsules instead, each robot's rebuilt from its
        published points with ``geometry`` (2C, 4) and ``radii`` (C,)
        (:func:`dvmc.body.points.foreign_geometry`, :func:`dvmc.kernels.foreign_capsules_kernel`)
        and the keypoints as spheres of ``keypoint_radius`` [m]: the model the world's contacts
        are judged on with ``BodyParams(figures="fitted")`` (the world calls this before the
        run). The capsules at the base (:func:`~dvmc.human.bodies.capsules_at_base`) are
        judged with ``HumanStyle.base_margin_m``."""
        self._bodies.use_fitted(geometry, radii, keypoint_radius)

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
        return self._rule.gap(self._hand.keypoints_view(), offset)

    def _held_back(self, target: np.ndarray) -> bool:
        """The body rule (:meth:`BodyRule.held_back`) for the next bit of the leg toward
        ``target``."""
        return self._rule.held_back(self._hand.pos, self._hand.keypoints_view(), target)

    def robot_distance(self, point: Any) -> float:
        """Distance [m] from ``point`` to the nearest robot body point known (inf if none)."""
        return self._bodies.nearest_point(as_vector("point", point, 3))

    # ---------------------------------------------------------------- schedule
    def _rest_due(self, now: float) -> bool:
        return (self.style.rest_due_after(self._placed)
                or now - self._active_since >= self._next_interval)

    # ---------------------------------------------------------------- stepping
    # (step: SimulatedHand.step — drain messages and refresh claims, then decide and move)
    def _before_step(self, t: float) -> None:
        self._drain()
        if not t - self._last_refresh < self.claim_refresh_s:   # (else no refresh is due)
            self._refresh_claims(t)

    def _hand_velocity(self) -> np.ndarray:
        return (self._motion.velocity(self._rate)
                if self._motion is not None and self._phase in _MOVING else np.zeros(3))

    def _advance(self, t_step: float, now: float, rem: float) -> float:
        ph = self._phase
        if ph is Phase.IDLE:
            return self._idle(t_step, rem)
        if ph in _MOVING:
            return self._move(now, rem)
        if ph in (Phase.GRASP, Phase.PLACE, Phase.RESTING, Phase.GIVING_WAY):
            return self._dwell(t_step, now, rem)
        return rem  # FINISHED: parked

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
            if not self._entry_clear():
                return rem   # the pair stays claimed; the hand comes in once the arm has gone
            self._start_reach(t, res.pair.block, res.pair.cell)
            return 0.0
        return rem

    def _entry_clear(self) -> bool:
        """A parked hand comes into view at the rest pose only where the body rule allows it
        (:meth:`BodyRule.entry_clear`)."""
        return self.visible or self._rule.entry_clear(self._hand.pos, self._hand.keypoints_view())

    def _start_legs(self, phase: Phase, legs: list[_Leg]) -> None:
        self._phase = phase
        self._legs = legs
        self._leg = None
        self._motion = None
        self._waiting = False
        self._waited_s = 0.0
        self._bold = False
        self._blocked_s = 0.0
        self._back_offs = 0

    def _start_reach(self, t: float, block: int, cell: int) -> None:
        self._pair = (block, cell)
        b = self._block_seen(block)
        up = np.array([0.0, 0.0, self.style.approach_height_m])
        spot = (ClaimKind.BLOCK, block, b)
        self._event(t, EventKind.PAIR, {"block": block, "cell": cell})
        self._start_legs(Phase.REACH, [_Leg(b + up, spot), _Leg(b.copy(), spot)])

    def _block_seen(self, block: int) -> np.ndarray:
        """The block's position as the person sees it (:attr:`seen_blocks`; a copy)."""
        seen = self.seen_blocks
        if seen is not None and 0 <= block < len(seen) and np.isfinite(seen[block]).all():
            return np.array(seen[block], dtype=float)
        return self.layout.blocks[block].copy()

    def _start_carry(self) -> None:
        block, cell = self._pair  # type: ignore[misc]
        b, c = self._block_seen(block), self._cells[cell]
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
        d = self._bodies.nearest_point(pos)   # pos: a finite (3,) of the layout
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
                k = self.style.give_way_after
                if k is not None and self._back_offs >= k and self._phase is Phase.REACH:
                    self._give_way(now)   # the hand is empty on a reach
                else:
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
        self._back_offs += 1

    def _give_way(self, now: float) -> None:
        """Giving way (:class:`HumanStyle`): the hand to the rest pose, the pair kept; there it
        waits ``give_way_s`` (:attr:`Phase.GIVING_WAY`) and then reaches again."""
        self._event(now, EventKind.STANDBY, {"gap_m": self.body_gap(),
                                             "back_offs": self._back_offs,
                                             "give_way_s": self.style.give_way_s})
        self._body_blocked = False
        self._start_withdraw(now, "give_way")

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
            elif mode == "give_way":
                self._start_dwell(Phase.GIVING_WAY, self.style.give_way_s)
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
        if self._dwell_left > EPS_T:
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
        elif ph is Phase.GIVING_WAY:
            self._phase = Phase.IDLE   # the pair is still confirmed: the reach starts again
        else:
            self._event(end, EventKind.REST_END, {"placed": self._placed})
            self._active_since = end
            self._next_interval = self._draw_interval()
            self._phase = Phase.IDLE
        return used


_MOVING = frozenset({Phase.REACH, Phase.CARRY, Phase.RETURN, Phase.WITHDRAW})
