"""From image landmarks to world-frame hand keypoints (numpy only).

A camera is :class:`CameraModel`: intrinsics ``K`` (3×3), distortion (OpenCV's 5 terms), image
size, and its pose in the world frame ``T_world_cam`` (rotation ``R`` 3×3, translation ``t``
[m]): ``p_world = R · p_cam + t``, camera axes x right, y down, z forward (OpenCV).

Two ways to 3-D:

* **depth camera** (a RealSense through ``pyrealsense2``, depth aligned to colour):
  :func:`deproject` — for pixel ``(u, v)`` with depth ``d`` [m]:
  ``p_cam = d · ((u − cx)/fx, (v − cy)/fy, 1)``. Accuracy: the sensor's depth error (D435:
  about 2 % of the distance, ≈ 2 cm at 1 m) plus the landmark's pixel error.
* **monocular** (any webcam): :func:`monocular` — MediaPipe's *world* landmarks are the hand's
  shape in metres around its centre (camera-aligned axes); only the hand's translation ``T``
  is unknown. It is the least-squares solution of the pinhole equations of the 21 image
  landmarks ``(u_i, v_i)`` (linear in ``T``):

      fx·(X_i + Tx) − (u_i − cx)·(Z_i + Tz) = 0,   fy·(Y_i + Ty) − (v_i − cy)·(Z_i + Tz) = 0.

  Its scale comes from MediaPipe's average hand: a hand 10 % larger than average is placed
  10 % too far (≈ 10 cm at 1 m); the keypoints' relative geometry keeps MediaPipe's own error
  (≈ 1-2 cm). Exact on synthetic projections (``tests/test_perception.py``); on real hands
  the depth error is dominated by the hand-size prior. Use a depth camera near the robots.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dvmc.errors import ConfigError


@dataclass(frozen=True)
class CameraModel:
    K: np.ndarray                 # (3, 3)
    dist: np.ndarray              # (5,)
    size: tuple[int, int]         # (width, height) [px]
    R: np.ndarray                 # (3, 3) camera → world rotation
    t: np.ndarray                 # (3,) camera origin in the world [m]

    def __post_init__(self) -> None:
        for name, shape in (("K", (3, 3)), ("dist", (5,)), ("R", (3, 3)), ("t", (3,))):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ConfigError(f"camera.{name}", getattr(self, name),
                                  f"must be {shape} finite numbers")
            object.__setattr__(self, name, a)
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-6) or np.linalg.det(self.R) < 0:
            raise ConfigError("camera.R", self.R.tolist(), "must be a rotation matrix")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ConfigError("camera.K", self.K.tolist(), "must have positive focal lengths")

    @classmethod
    def default(cls, width: int = 640, height: int = 480, hfov_deg: float = 60.0) -> CameraModel:
        """A pinhole guess (no distortion, the camera at the world origin): for trying only."""
        f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
        K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
        return cls(K, np.zeros(5), (width, height), np.eye(3), np.zeros(3))

    def to_world(self, p_cam: np.ndarray) -> np.ndarray:
        return np.asarray(p_cam) @ self.R.T + self.t

    def to_dict(self) -> dict[str, Any]:
        return {"K": self.K.tolist(), "dist": self.dist.tolist(), "size": list(self.size),
                "R_world_cam": self.R.tolist(), "t_world_cam": self.t.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CameraModel:
        try:
            return cls(np.array(d["K"]), np.array(d.get("dist", [0.0] * 5)),
                       (int(d["size"][0]), int(d["size"][1])), np.array(d["R_world_cam"]),
                       np.array(d["t_world_cam"]))
        except (KeyError, TypeError, IndexError, ValueError) as exc:
            raise ConfigError("camera", sorted(d) if isinstance(d, dict) else d,
                              f"is not a camera file (K, dist, size, R_world_cam, t_world_cam):"
                              f" {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> CameraModel:
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (OSError, ValueError) as exc:
            raise ConfigError("--camera-file", str(path), f"cannot be read ({exc})") from None


def deproject(uv: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels ``uv`` (N, 2) with depths (N,) [m] → camera-frame points (N, 3)."""
    uv = np.asarray(uv, dtype=float)
    d = np.asarray(depth_m, dtype=float)
    x = (uv[:, 0] - K[0, 2]) / K[0, 0]
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([x * d, y * d, d], axis=1)


def depth_at(depth_image: np.ndarray, uv: np.ndarray, depth_scale: float = 0.001,
             window: int = 2) -> np.ndarray:
    """The median valid depth [m] in a (2·window+1)² patch around each pixel (0 = invalid)."""
    h, w = depth_image.shape
    out = np.zeros(len(uv))
    for i, (u, v) in enumerate(np.round(np.asarray(uv)).astype(int)):
        patch = depth_image[max(v - window, 0):min(v + window + 1, h),
                            max(u - window, 0):min(u + window + 1, w)].astype(float)
        valid = patch[patch > 0]
        out[i] = np.median(valid) * depth_scale if valid.size else np.nan
    return out


def monocular(uv: np.ndarray, hand_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame keypoints (21, 3) of a hand whose metric shape ``hand_m`` (21, 3, camera-
    aligned, around its centre: MediaPipe's world landmarks) projects to pixels ``uv`` (21, 2);
    see the module docstring for the equations."""
    uv = np.asarray(uv, dtype=float)
    P = np.asarray(hand_m, dtype=float)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    du, dv = uv[:, 0] - cx, uv[:, 1] - cy
    n = len(P)
    A = np.zeros((2 * n, 3))
    b = np.zeros(2 * n)
    A[:n, 0], A[:n, 2], b[:n] = fx, -du, du * P[:, 2] - fx * P[:, 0]
    A[n:, 1], A[n:, 2], b[n:] = fy, -dv, dv * P[:, 2] - fy * P[:, 1]
    T, *_ = np.linalg.lstsq(A, b, rcond=None)
    if not np.all(np.isfinite(T)) or T[2] + P[:, 2].min() <= 0:
        raise ValueError("the hand would be behind the camera")
    return P + T
