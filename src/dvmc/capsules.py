"""The body model used for contacts and whole-body distances: link capsules and hand spheres.

One model, shared by every world backend's contact check, by :mod:`dvmc.metrics` (the reported
``d_min_rr_body_m``, ``d_min_rh_body_m`` and ``contacts``) and by the simulated participants
(who keep their hand off the robots' links). Nothing here knows a world, a run or a file.

A UR5's link capsules are segments between consecutive body points of :mod:`dvmc.robot`
(indices of :data:`dvmc.robot.DEFAULT_BODY_POINTS`) with a radius each:

============  ========  ==========  =================================================
capsule       points    radius [m]  covers
============  ========  ==========  =================================================
shoulder      0 – 1     0.060       shoulder link, from the shoulder to the lift axis
upper_arm     1 – 4     0.055       upper arm to the elbow
forearm       4 – 8     0.045       forearm to wrist 1
wrist_1       8 – 9     0.045       wrist 1 to wrist 2
wrist_2       9 – 10    0.045       wrist 2 to the flange
tool          10 – 11   0.030       flange to the tool centre point
============  ========  ==========  =================================================

A hand is its 21 keypoints (:mod:`dvmc.human.hand`), each a sphere of radius
:data:`HAND_KEYPOINT_RADIUS_M` (1 cm).

Surface gap of two capsules ``(a0, a1, r_a)``, ``(b0, b1, r_b)``: ``dist([a0, a1], [b0, b1]) -
r_a - r_b``, and of a capsule and a keypoint sphere ``(p, r_k)``: ``dist([a0, a1], p) - r_a - r_k``.
A gap below 0 is a contact. Against the table (top at ``z = table_z``) every capsule but the tool's
must keep its lowest surface point above ``table_z - TABLE_TOLERANCE_M``; the tool capsule may
touch the table (grasping happens there) but the tool centre point may not go below it.
"""

from __future__ import annotations

import numpy as np

#: (C, 2) body-point indices of each link capsule's ends
CAPSULES = np.array([[0, 1], [1, 4], [4, 8], [8, 9], [9, 10], [10, 11]])
CAPSULE_RADII = np.array([0.06, 0.055, 0.045, 0.045, 0.045, 0.03])
CAPSULE_NAMES = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "tool")
CAP0 = CAPSULES[:, 0].copy()
CAP1 = CAPSULES[:, 1].copy()
TOOL_POINT = 11
"""Index of the tool centre point among the 12 body points (the one home of this number;
:data:`dvmc.robot.TOOL_INDEX` is this)."""
HAND_KEYPOINT_RADIUS_M = 0.01
"""A hand keypoint is a 1 cm sphere for contacts and body distances."""
TABLE_TOLERANCE_M = 1e-3
"""A non-tool capsule may dip this far below the table top before it counts as a contact."""

N_BODY_POINTS = 12
"""Body points per arm (paper Sec. III-A: "twelve virtual points are distributed over each robot
body"); :data:`dvmc.kernels.N_POINTS` and :data:`dvmc.robot.N_POINTS` are this. This module
imports numpy only, so processes without numba (the perception process) can use it."""
N_HAND_KEYPOINTS = 21
"""Keypoints of one tracked hand (MediaPipe's hand landmarks; paper Sec. IV)."""

for _arr in (CAPSULES, CAPSULE_RADII, CAP0, CAP1):
    _arr.setflags(write=False)


def link_segments(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The capsule axes of body points ``points`` (..., 12, 3): ends ``(..., C, 3)`` each."""
    p = np.asarray(points, dtype=float)
    return p[..., CAP0, :], p[..., CAP1, :]


def segment_distances(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Closest distance between 3-D segments [a0, a1] and [b0, b1], broadcast over leading axes.

    Closed form (clamped line parameters, Ericson, Real-Time Collision Detection §5.1.9); the
    reference of the compiled ``dvmc.kernels._segment_distance``. A point is a segment with
    equal ends.
    """
    d1 = a1 - a0
    d2 = b1 - b0
    r = a0 - b0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    eps = 1e-12
    a_pt, e_pt = a <= eps, e <= eps          # degenerate segments (points)
    a_s, e_s = np.where(a_pt, 1.0, a), np.where(e_pt, 1.0, e)
    denom = a * e - b * b
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0),
                                      0.0, 1.0), 0.0)
    t = (b * s + f) / e_s
    s = np.where(t < 0.0, np.clip(-c / a_s, 0.0, 1.0),
                 np.where(t > 1.0, np.clip((b - c) / a_s, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # a point against a segment: the clamped projection; a point against a point: 0, 0
    s = np.where(e_pt, np.clip(-c / a_s, 0.0, 1.0), s)
    t = np.where(e_pt, 0.0, t)
    t = np.where(a_pt, np.clip(f / e_s, 0.0, 1.0), t)
    s = np.where(a_pt, 0.0, s)
    t = np.where(a_pt & e_pt, 0.0, t)
    p = a0 + s[..., None] * d1
    q = b0 + t[..., None] * d2
    return np.linalg.norm(p - q, axis=-1)


def points_to_links_gap(points: np.ndarray, keypoints: np.ndarray,
                        keypoint_radius: float = HAND_KEYPOINT_RADIUS_M) -> float:
    """Smallest surface gap between the link capsules of one arm's body points ``points``
    (12, 3) and spheres of radius ``keypoint_radius`` at ``keypoints`` (K, 3) [m] (inf if K = 0)."""
    kp = np.asarray(keypoints, dtype=float).reshape(-1, 3)
    if not len(kp):
        return float("inf")
    a0, a1 = link_segments(points)
    d = segment_distances(a0[:, None], a1[:, None], kp[None], kp[None])
    return float((d - CAPSULE_RADII[:, None] - keypoint_radius).min())
