"""The robots as a simulated participant sees them: :class:`RobotBodies`, the link capsules its
body rule (:class:`~dvmc.human.style.HumanStyle`) keeps the hand off, and
:func:`capsules_at_base`, the parts that stay at a robot's base.

Each robot is known by its latest :class:`~dvmc.messages.RobotState` (12 body points and the
tool). Its link capsules are either those of :mod:`dvmc.capsules` between the body points, or —
after :meth:`RobotBodies.use_fitted` — the fitted capsules rebuilt from the points
(:func:`dvmc.kernels.foreign_capsules_kernel`). The gaps are surface gaps between those capsules
and the hand keypoints as spheres, in two groups: the capsules at a robot's base and the rest.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from dvmc.capsules import CAP0, CAP1, CAPSULE_RADII, HAND_KEYPOINT_RADIUS_M, N_BODY_POINTS
from dvmc.errors import ConfigError, check_positive
from dvmc.human.gaps import group_min_gaps, moved_group_min_gaps, nearest_point_distance
from dvmc.kernels import capsule_gaps, foreign_capsules_kernel
from dvmc.kernels.step import compiled_entry
from dvmc.messages import N_HAND_KEYPOINTS, RobotState

# the per-step kernels' compiled entries (their arguments are this module's own arrays)
_group_min_gaps = compiled_entry(group_min_gaps)
_moved_group_min_gaps = compiled_entry(moved_group_min_gaps)
_nearest_point_distance = compiled_entry(nearest_point_distance)

AT_BASE_JOINTS = (0, 1, 2)
"""The joints (0: the base frame, 1: shoulder pan, 2: shoulder lift) whose origins move only
with the base's turn ``q0`` (the shoulder lift's origin is on the pan axis' circle)."""
AT_BASE_TOL_M = 0.01
"""A capsule end within this of such a joint's origin is at the base [m]."""


def capsules_at_base(geometry: Any) -> np.ndarray:
    """(C,) bool: which capsules of a ``geometry`` table (2C, 4) ``[joint, offset]``
    (:func:`dvmc.body.points.foreign_geometry`) have both ends within :data:`AT_BASE_TOL_M` of
    the origin of a joint in :data:`AT_BASE_JOINTS` — the base, the shoulder and the shoulder
    joint's housing: parts that stay where they are whatever the arm does, except for turning
    with the whole arm about the base axis, so that a hand beside them is not in the way of
    any motion the robot can make away from it."""
    g = np.asarray(geometry, dtype=float)
    if g.ndim != 2 or g.shape[1] != 4 or len(g) % 2:
        raise ConfigError("geometry", g.shape, "must be shaped (2C, 4)")
    ok = np.isin(g[:, 0], AT_BASE_JOINTS) & (np.linalg.norm(g[:, 1:], axis=1) <= AT_BASE_TOL_M)
    return ok[0::2] & ok[1::2]


_PER_ROBOT = N_BODY_POINTS + 1   # its body points and its tool


class RobotBodies:
    """The body points and link capsules of every robot known (module doc); empty at first.

    :meth:`update` only keeps the states: the points are stacked and the capsules rebuilt when
    next asked for (:attr:`points`, :meth:`group_gaps`, :meth:`nearest_point`), from the
    states of the latest update, so a person whose rule asks for no gap in a cycle costs no
    rebuild."""

    def __init__(self) -> None:
        self._states: list[RobotState] = []
        self._points = np.zeros((0, 3))    # every robot's 12 points and tool
        self._seg0 = np.zeros((0, 3))      # link capsules of every robot: ends and radii
        self._seg1 = np.zeros((0, 3))
        self._seg_r = np.zeros(0)
        self._at_base = np.zeros(0, dtype=bool)
        self._kp_r = np.full(N_HAND_KEYPOINTS, HAND_KEYPOINT_RADIUS_M)
        self._fitted: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._points_due = False           # the states changed since the last stacking
        self._capsules_due = False         # ... since the last rebuild of the capsules
        self._gaps = np.empty(2)
        self._tiled: tuple[int, Any] = (-1, None)   # (robots, fitted model) of the radii
        self._bufs: tuple[int, Any, np.ndarray, np.ndarray] | None = None   # _rebuild's scratch

    @property
    def points(self) -> np.ndarray:
        """Every known robot's 12 body points and tool, (13 n, 3) [m]."""
        if self._points_due:
            self._points_due = False
            pts = np.empty((len(self._states) * _PER_ROBOT, 3))
            for k, st in enumerate(self._states):
                pts[k * _PER_ROBOT:(k + 1) * _PER_ROBOT - 1] = st.points
                pts[(k + 1) * _PER_ROBOT - 1] = st.tool
            self._points = pts
        return self._points

    @property
    def fitted(self) -> bool:
        """Whether the links are the fitted capsules (:meth:`use_fitted`), not the 12 points'."""
        return self._fitted is not None

    @property
    def n_capsules(self) -> int:
        per = len(CAPSULE_RADII) if self._fitted is None else len(self._fitted[1])
        return len(self._states) * per if self._capsules_due else len(self._seg_r)

    def use_fitted(self, geometry: Any, radii: Any, keypoint_radius: float) -> None:
        """The fitted capsules from ``geometry`` (2C, 4) and ``radii`` (C,), the keypoints as
        spheres of ``keypoint_radius`` [m] (for the robots published from now on)."""
        geo = np.ascontiguousarray(geometry, dtype=float)
        fitted = (geo, np.asarray(radii, dtype=float), capsules_at_base(geo))
        kp_r = np.full(N_HAND_KEYPOINTS, check_positive("keypoint_radius", keypoint_radius))
        self._rebuild()   # the robots published so far keep the capsules they had
        self._fitted = fitted
        self._kp_r = kp_r

    def update(self, states: Sequence[RobotState]) -> None:
        """Take the latest state of each robot (the points and capsules follow when asked
        for)."""
        self._states = list(states)
        self._points_due = self._capsules_due = True

    def _rebuild(self) -> None:
        if not self._capsules_due:
            return
        self._capsules_due = False
        bodies = [s.points for s in self._states]
        if not bodies:
            self._seg0, self._seg1, self._seg_r = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
            self._at_base = np.zeros(0, dtype=bool)
            self._tiled = (-1, None)
            return
        n = len(bodies)
        if self._fitted is not None:
            fgeo, frad, at_base = self._fitted
            # the stacked points and the capsule ends are this object's own scratch (nothing
            # else holds them: the ends only through _seg0 and _seg1, replaced here): kept
            # while the number of robots and the fitted model stay
            bufs = self._bufs
            if bufs is None or bufs[0] != n or bufs[1] is not self._fitted:
                bufs = self._bufs = (n, self._fitted, np.empty((n * N_BODY_POINTS, 3)),
                                     np.empty((n * len(fgeo), 3)))
            Q, E = bufs[2], bufs[3]
            for k, b in enumerate(bodies):
                Q[k * N_BODY_POINTS:(k + 1) * N_BODY_POINTS] = b
            foreign_capsules_kernel(Q, fgeo, E)
            self._seg0, self._seg1 = E[0::2], E[1::2]   # views: the kernel takes any layout
            if self._tiled[0] != n or self._tiled[1] is not self._fitted:
                self._seg_r = np.tile(frad, n)
                self._at_base = np.tile(at_base, n)
                self._tiled = (n, self._fitted)
            return
        self._seg0 = np.ascontiguousarray(np.concatenate([b[CAP0] for b in bodies]))
        self._seg1 = np.ascontiguousarray(np.concatenate([b[CAP1] for b in bodies]))
        self._seg_r = np.tile(CAPSULE_RADII, len(bodies))
        self._at_base = np.zeros(len(self._seg_r), dtype=bool)
        self._tiled = (-1, None)

    def group_gaps(self, keypoints: Any, cut: tuple[float, float] = (math.inf, math.inf)
                   ) -> tuple[float, float]:
        """The smallest surface gaps [m] of the hand ``keypoints`` (21, 3) to the capsules away
        from the robots' bases and to those at them (inf for an empty group): each the very
        float of ``capsule_gaps(...).min()`` over its group
        (:func:`~dvmc.human.gaps.group_min_gaps`), exact whenever at most its ``cut`` [m],
        else only known to be above it."""
        self._rebuild()
        if not len(self._seg_r):
            return (math.inf, math.inf)
        kp = np.ascontiguousarray(keypoints, dtype=float)
        out = self._gaps
        _group_min_gaps(self._seg0, self._seg1, self._seg_r, self._at_base, kp, self._kp_r,
                        float(cut[0]), float(cut[1]), out)
        return (float(out[0]), float(out[1]))

    def moved_group_gaps(self, keypoints: np.ndarray, offset: tuple[float, float, float],
                         cut: tuple[float, float]) -> tuple[float, float]:
        """:meth:`group_gaps` of the ``keypoints`` (21, 3) moved by ``offset`` (three floats)
        (:func:`~dvmc.human.gaps.moved_group_min_gaps`: the floats of ``group_gaps(keypoints
        + offset, cut)``)."""
        self._rebuild()
        if not len(self._seg_r):
            return (math.inf, math.inf)
        kp = np.ascontiguousarray(keypoints, dtype=float)
        out = self._gaps
        _moved_group_min_gaps(self._seg0, self._seg1, self._seg_r, self._at_base, kp,
                              float(offset[0]), float(offset[1]), float(offset[2]), self._kp_r,
                              float(cut[0]), float(cut[1]), out)
        return (float(out[0]), float(out[1]))

    def group_gaps_full(self, keypoints: Any) -> tuple[float, float]:
        """:meth:`group_gaps` from the whole gap matrix of :func:`dvmc.kernels.capsule_gaps`
        (the reference the compiled minimum is checked against)."""
        self._rebuild()
        if not len(self._seg_r):
            return (math.inf, math.inf)
        kp = np.ascontiguousarray(keypoints, dtype=float)
        gaps = np.empty((len(self._seg_r), len(kp)))
        capsule_gaps(self._seg0, self._seg1, self._seg_r, kp, kp, self._kp_r, gaps)
        per = gaps.min(axis=1)
        base = self._at_base
        return (float(per[~base].min()) if not base.all() else math.inf,
                float(per[base].min()) if base.any() else math.inf)

    def nearest_point(self, p: np.ndarray) -> float:
        """Distance [m] from ``p`` (3,) to the nearest body point or tool (inf if none)."""
        pts = self.points
        if not len(pts):
            return math.inf
        return _nearest_point_distance(pts, p)


__all__ = ["AT_BASE_JOINTS", "AT_BASE_TOL_M", "RobotBodies", "capsules_at_base"]
