"""The reaching hand of Exp. 1 and the spring-profile experiments: :class:`ReachingHuman`, a
hand that repeatedly reaches in toward a point and withdraws (a :class:`~dvmc.human.source.
HandSource`; what it shares with the task participant is :class:`~dvmc.human.source.
SimulatedHand`)."""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Any

import numpy as np

from dvmc.errors import as_vector, check_finite, check_int, check_positive
from dvmc.events import EventKind
from dvmc.human.motion import MinJerkMotion
from dvmc.human.source import (
    EPS_T,
    SHOULDER_BACK_M,
    SimulatedHand,
    unit_xy,
)
from dvmc.human.style import HumanStyle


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


class ReachingHuman(SimulatedHand):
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

    _FINISHED = ReachPhase.FINISHED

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
        super().__init__(human_id, style, rng)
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
        u = unit_xy(self.anchor - self._target, "anchor", anchor)
        self.ready_point = self._target + ready_distance_m * u
        self.ready_point[2] = max(float(self._target[2]), self.table_z + 0.10)
        self.rest_pose = self._target + (ready_distance_m + rest_offset_m) * u
        self.rest_pose[2] = self.table_z + rest_height_m
        r_anchor = float(np.hypot(*(self.anchor - self._target)[:2]))
        shoulder = self._target + (max(r_anchor, ready_distance_m + rest_offset_m)
                                   + SHOULDER_BACK_M) * u
        shoulder[2] = self.table_z
        self._phase = ReachPhase.IDLE
        self._motion: MinJerkMotion | None = None
        self._dwell_left = 0.0
        self._after_withdraw = ReachPhase.RESTING
        self._reaches = 0
        self._start(shoulder, right_hand, t0)

    # ---------------------------------------------------------------- interface
    @property
    def target(self) -> np.ndarray:
        return self._target.copy()

    def set_target(self, target: Any) -> None:
        """Reach for ``target`` from the next reach on (the motion under way is kept)."""
        self._target = as_vector("target", target, 3)

    @property
    def reaches(self) -> int:
        return self._reaches

    # ---------------------------------------------------------------- behaviour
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

    def _hand_velocity(self) -> np.ndarray:
        moving = self._motion is not None and not self._motion.done
        return self._motion.velocity() if moving else np.zeros(3)

    def _advance(self, t_step: float, now: float, rem: float) -> float:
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
        if self._dwell_left <= EPS_T:
            self._end_wait(now + used)
        return used

    def _start_reach(self, now: float) -> None:
        self._event(now, EventKind.REACH_START, {"n": self._reaches + 1})
        self._go(ReachPhase.REACH, self._jittered_reach_point())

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
