"""A kinematic model of the 21 MediaPipe hand keypoints of a hand grasping a block from above.

Keypoint order (MediaPipe Hands): ``0`` wrist; ``1-4`` thumb CMC, MCP, IP, TIP; ``5-8`` index
MCP, PIP, DIP, TIP; ``9-12`` middle; ``13-16`` ring; ``17-20`` pinky (:data:`KEYPOINT_NAMES`).

The pose (:func:`hand_keypoints`)
---------------------------------
With yaw ``ψ`` (the direction the hand points, wrist → fingers, in the table plane) the frame is

    f = (cos ψ, sin ψ, 0)   forward,    l = ±ẑ × f  thumb side,    u = ẑ  up

(``l = ẑ × f``, i.e. the left of ``f``, for a right hand, whose thumb is on the left when the palm
faces down; mirrored for a left hand). The palm is pitched down by ``α = 13°``: its long axis is
``x_h = cos α·f - sin α·u`` and its normal on the palm side ``n = -(sin α·f + cos α·u)``, so the
**palm faces down** (``n_z = -cos α ≈ -0.97``).

* Wrist ``W = g + WRIST_OFFSET·(f, l, u)``: 5 cm behind, 8 cm above and 1.5 cm toward the little
  finger from the grasp point ``g`` (9.6 cm away), for every aperture. The knuckles (MCP
  joints) are then 6-6.5 cm above ``g`` and the fingers point down at the block.
* Palm (rigid): thumb CMC and the four MCP joints at fixed palm coordinates
  ``W + a·x_h + b·l + c·n`` (:data:`PALM_LOCAL`); wrist → middle MCP is 9.0 cm.
* Fingertip targets around ``g`` (:data:`TIP_TARGETS`, coefficients on ``f, l, u`` plus a part
  proportional to the aperture ``A``): thumb tip ``g - A/2·f`` and index tip ``g + A/2·f``
  (a pinch across the block, thumb behind it), middle, ring and little finger beside the index,
  progressively further back and higher (a relaxed tripod/lateral grip).
* Each digit is a planar 3-segment chain (phalanx lengths :data:`SEGMENT_LENGTHS`: index 7.5 cm,
  middle 8.1 cm, ring 7.6 cm, little 6.1 cm, thumb metacarpal + phalanges 9.9 cm) from its base
  joint to its tip target. The joint angles are coupled: base joint ``θ₁`` free, middle joint
  ``θ₂ = x``, distal joint ``θ₃ = c·x`` with ``c = 2/3`` for the fingers (the classic DIP ≈ ⅔ PIP
  coupling) and ``c = 1`` for the thumb. The distance base → tip depends on ``x`` only,

      r(x) = ‖ L₁ e₀ + L₂ e(x) + L₃ e((1 + c)·x) ‖,   e(φ) = (cos φ, sin φ),

  which decreases monotonically on ``[0, x_max]``; ``x`` is found by bisection (vectorised, 32
  halvings) so that ``r(x) = ‖target - base‖``, then the chain is rotated in the plane spanned by
  ``target - base`` and the digit's flexion direction (the palm normal ``n`` for fingers, a
  direction toward the fingers for the thumb) so that its tip is on the target. A target out of
  reach leaves the digit straight (``x = 0``) or fully flexed (``x = x_max``), pointing at it.

So the thumb tip and the index tip are exactly ``A`` apart with their midpoint exactly at ``g``
whenever ``A`` is in the supported range ``[APERTURE_MIN, APERTURE_MAX]`` (1.5 to 11 cm); other
apertures raise :class:`~dvmc.errors.ConfigError`. Everything is vectorised over leading axes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit, types

from dvmc.errors import ConfigError
from dvmc.kernels.step import compiled_entry
from dvmc.messages import N_HAND_KEYPOINTS

KEYPOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)
N_KEYPOINTS = N_HAND_KEYPOINTS
WRIST = 0
THUMB_TIP = 4
INDEX_TIP = 8
FINGER_CHAINS: tuple[tuple[int, int, int, int], ...] = (
    (1, 2, 3, 4), (5, 6, 7, 8), (9, 10, 11, 12), (13, 14, 15, 16), (17, 18, 19, 20),
)
"""Keypoint indices of each digit from its base joint to its tip (thumb first)."""

APERTURE_MIN = 0.015
APERTURE_MAX = 0.11

PALM_PITCH_RAD = float(np.deg2rad(13.0))
WRIST_OFFSET = np.array([-0.050, -0.015, 0.080])  # on (f, l, u) from the grasp point [m]
PALM_LOCAL = np.array([   # on (x_h, l, n) from the wrist [m]: thumb CMC, index..pinky MCP
    [0.022, 0.025, 0.005],
    [0.085, 0.024, 0.000],
    [0.090, 0.004, 0.000],
    [0.084, -0.015, 0.000],
    [0.075, -0.032, 0.000],
])
SEGMENT_LENGTHS = np.array([  # [m] base→middle, middle→distal, distal→tip
    [0.040, 0.032, 0.027],   # thumb: metacarpal, proximal, distal phalanx
    [0.037, 0.022, 0.016],   # index
    [0.040, 0.024, 0.017],   # middle
    [0.037, 0.023, 0.016],   # ring
    [0.029, 0.017, 0.015],   # pinky
])
COUPLING = np.array([1.0, 2 / 3, 2 / 3, 2 / 3, 2 / 3])
X_MAX = np.array([1.2, 1.6, 1.6, 1.6, 1.6])   # [rad] largest middle-joint flexion
TIP_TARGETS = np.array([  # on (f, l, u) from g: constant part [m]
    [0.000, 0.000, 0.000],
    [0.000, 0.000, 0.000],
    [0.004, -0.019, 0.001],
    [-0.008, -0.036, 0.003],
    [-0.018, -0.050, 0.005],
])
TIP_TARGETS_PER_APERTURE = np.array([  # on (f, l, u): part proportional to the aperture
    [-0.5, 0.0, 0.0],
    [0.5, 0.0, 0.0],
    [0.5, 0.0, 0.0],
    [0.5, 0.0, 0.0],
    [0.5, 0.0, 0.0],
])
THUMB_FLEXION = np.array([-0.35, -1.0, 0.6])  # thumb flexion direction on (x_h, l, n)
_BISECTIONS = 32


def _as_float_array(field: str, value: Any) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(field, value, "must be numeric") from exc
    if not np.all(np.isfinite(a)):
        raise ConfigError(field, value, "must be finite")
    return a


def _canonical_tip(lengths: np.ndarray, coupling: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Tip of the canonical planar chain (first segment along +x), ``(..., 2)``."""
    c2, s2 = np.cos(x), np.sin(x)
    x3 = (1.0 + coupling) * x
    c3, s3 = np.cos(x3), np.sin(x3)
    px = lengths[..., 0] + lengths[..., 1] * c2 + lengths[..., 2] * c3
    py = lengths[..., 1] * s2 + lengths[..., 2] * s3
    return np.stack([px, py], axis=-1)


def _canonical_chain(lengths: np.ndarray, coupling: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Joints 1-3 (middle, distal, tip) of the canonical chain, ``(..., 3, 2)``."""
    zero = np.zeros_like(x)
    ang = np.stack([zero, x, (1.0 + coupling) * x], axis=-1)            # (..., 3)
    seg = lengths[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1)  # (..., 3, 2)
    return np.cumsum(seg, axis=-2)


def _solve_flexion(lengths: np.ndarray, coupling: np.ndarray, x_max: np.ndarray,
                   dist: np.ndarray) -> np.ndarray:
    """``x`` in ``[0, x_max]`` with ``r(x) = dist`` (bisection; r decreasing), clipped."""
    lo = np.zeros_like(dist)
    hi = np.broadcast_to(x_max, dist.shape).astype(float)
    # r(mid) = ‖_canonical_tip(mid)‖ written out: the same products, sums and roots
    # (numpy.linalg.norm over the last axis is sqrt(px·px + py·py)), fewer calls
    l0, l1, l2 = lengths[..., 0], lengths[..., 1], lengths[..., 2]
    k = 1.0 + coupling
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        x3 = k * mid
        px = l0 + l1 * np.cos(mid) + l2 * np.cos(x3)
        py = l1 * np.sin(mid) + l2 * np.sin(x3)
        r = np.sqrt(px * px + py * py)
        far = r > dist          # still too long: flex more
        lo = np.where(far, mid, lo)
        hi = np.where(far, hi, mid)
    return 0.5 * (lo + hi)


def hand_frame(yaw: Any, *, right_hand: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(f, l, u)``, each ``(..., 3)``: forward along ``yaw``, thumb side, up (module doc)."""
    psi = _as_float_array("yaw", yaw)
    c, s = np.cos(psi), np.sin(psi)
    zero = np.zeros_like(psi)
    f = np.stack([c, s, zero], axis=-1)
    sign = 1.0 if right_hand else -1.0
    l = sign * np.stack([-s, c, zero], axis=-1)
    u = np.stack([zero, zero, np.ones_like(psi)], axis=-1)
    return f, l, u


def hand_shape(aperture: Any, *, right_hand: bool = True) -> np.ndarray:
    """The keypoints ``(..., 21, 3)`` for grasp point at the origin and yaw 0 (module doc).

    :func:`hand_keypoints` is this shape rotated by the yaw about ``ẑ`` and moved to the grasp
    point (the construction is invariant under that rigid motion), so a caller whose aperture
    does not change can keep the shape and only move it (:func:`place_hand`).
    """
    ap = _as_float_array("aperture", aperture)
    if np.any(ap < APERTURE_MIN - 1e-12) or np.any(ap > APERTURE_MAX + 1e-12):
        raise ConfigError("aperture", aperture,
                          f"must be in [{APERTURE_MIN}, {APERTURE_MAX}] m")
    batch = ap.shape
    f, l, u = hand_frame(np.zeros(batch), right_hand=right_hand)

    ca, sa = np.cos(PALM_PITCH_RAD), np.sin(PALM_PITCH_RAD)
    xh = ca * f - sa * u
    n = -(sa * f + ca * u)
    flu = np.stack([f, l, u], axis=-2)            # (..., 3, 3) rows f, l, u
    palm = np.stack([xh, l, n], axis=-2)          # (..., 3, 3) rows x_h, l, n

    wrist = WRIST_OFFSET @ flu                    # (..., 3)
    bases = wrist[..., None, :] + PALM_LOCAL @ palm                        # (..., 5, 3)
    targets = (TIP_TARGETS + ap[..., None, None] * TIP_TARGETS_PER_APERTURE) @ flu

    chord = targets - bases
    dist = np.linalg.norm(chord, axis=-1)                                   # (..., 5)
    p_hat = chord / dist[..., None]
    bend = np.concatenate([
        (THUMB_FLEXION @ palm)[..., None, :],
        np.broadcast_to(n[..., None, :], batch + (4, 3)),
    ], axis=-2)
    q = bend - np.sum(bend * p_hat, axis=-1, keepdims=True) * p_hat
    q_hat = q / np.linalg.norm(q, axis=-1, keepdims=True)

    x = _solve_flexion(SEGMENT_LENGTHS, COUPLING, X_MAX, dist)
    chain = _canonical_chain(SEGMENT_LENGTHS, COUPLING, x)                 # (..., 5, 3, 2)
    tip = chain[..., -1, :]
    beta = np.arctan2(tip[..., 1], tip[..., 0])                            # (..., 5)
    cb, sb = np.cos(beta)[..., None], np.sin(beta)[..., None]
    along = cb * chain[..., 0] + sb * chain[..., 1]                        # rotate by -β
    side = -sb * chain[..., 0] + cb * chain[..., 1]
    joints = (bases[..., None, :] + along[..., None] * p_hat[..., None, :]
              + side[..., None] * q_hat[..., None, :])                     # (..., 5, 3, 3)

    out = np.empty(batch + (N_KEYPOINTS, 3))
    out[..., WRIST, :] = wrist
    for k, chain_idx in enumerate(FINGER_CHAINS):
        out[..., chain_idx[0], :] = bases[..., k, :]
        out[..., list(chain_idx[1:]), :] = joints[..., k, :, :]
    return out


def place_hand(shape: Any, grasp_point: Any, yaw: Any) -> np.ndarray:
    """Rotate ``shape`` ``(..., 21, 3)`` by ``yaw`` about ``ẑ`` and translate it to
    ``grasp_point`` ``(..., 3)``: ``k = R_z(ψ)·s + g``; all three broadcast."""
    s = np.asarray(shape, dtype=float)
    g = _as_float_array("grasp_point", grasp_point)
    if g.ndim == 0 or g.shape[-1] != 3:
        raise ConfigError("grasp_point", g.shape, "must be shaped (..., 3)")
    psi = _as_float_array("yaw", yaw)
    c, sn = np.cos(psi)[..., None], np.sin(psi)[..., None]
    x = c * s[..., 0] - sn * s[..., 1]
    y = sn * s[..., 0] + c * s[..., 1]
    out = np.stack([x, y, np.broadcast_to(s[..., 2], x.shape)], axis=-1)
    return out + g[..., None, :]


@njit(types.void(types.Array(types.float64, 2, "A", readonly=True), types.float64,
                 types.float64, types.Array(types.float64, 1, "A", readonly=True),
                 types.Array(types.float64, 2, "C")), cache=True)
def _place_kernel(shape, c, s, g, out):
    for k in range(shape.shape[0]):
        x, y = shape[k, 0], shape[k, 1]
        out[k, 0] = (c * x - s * y) + g[0]
        out[k, 1] = (s * x + c * y) + g[1]
        out[k, 2] = shape[k, 2] + g[2]


_place = compiled_entry(_place_kernel)   # (its compiled entry: place_shape's arrays are its own)


def place_shape(shape: np.ndarray, grasp_point: np.ndarray, yaw: float) -> np.ndarray:
    """:func:`place_hand` of one hand, compiled and unchecked: ``shape`` (N, 3) and
    ``grasp_point`` (3,) float arrays, ``yaw`` a float; the very floats of :func:`place_hand`
    (the same products and sums in the same order, ``cos ψ`` and ``sin ψ`` from numpy)."""
    out = np.empty(shape.shape)
    _place(shape, float(np.cos(yaw)), float(np.sin(yaw)), grasp_point, out)
    return out


def hand_keypoints(grasp_point: Any, yaw: Any, aperture: Any, *,
                   right_hand: bool = True) -> np.ndarray:
    """The 21 keypoints ``(..., 21, 3)`` of a hand grasping down at ``grasp_point`` (module doc).

    ``grasp_point`` ``(..., 3)`` [m] is the midpoint of the thumb and index fingertips (the centre
    of the block held); ``yaw`` [rad] the direction from the wrist to the fingers in the table
    plane; ``aperture`` [m] the thumb-tip to index-tip distance (block width + finger pads when
    holding, wider when open), in ``[APERTURE_MIN, APERTURE_MAX]``. The three broadcast together.
    Equals ``place_hand(hand_shape(aperture), grasp_point, yaw)``.
    """
    g = _as_float_array("grasp_point", grasp_point)
    if g.ndim == 0 or g.shape[-1] != 3:
        raise ConfigError("grasp_point", g.shape, "must be shaped (..., 3)")
    return place_hand(hand_shape(aperture, right_hand=right_hand), g, yaw)


def grasp_point_of(keypoints: Any) -> np.ndarray:
    """The grasp point of keypoints ``(..., 21, 3)``: midpoint of thumb tip and index tip."""
    k = np.asarray(keypoints, dtype=float)
    return 0.5 * (k[..., THUMB_TIP, :] + k[..., INDEX_TIP, :])
