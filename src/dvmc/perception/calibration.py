"""The camera's pose in the world frame from a ChArUco board (OpenCV's aruco module).

The board (default 5 × 7 squares of 40 mm, 30 mm markers, dictionary ``DICT_5X5_100``; print it
with ``python -m dvmc.perception board --out board.png``) lies face up on the table. OpenCV's
board frame has its origin at the board's top-left chessboard corner, x along the first row,
y down the printed board, z into the board; on the table that is

    R_world_board = Rz(yaw) · diag(1, −1, −1),   t_world_board = origin

(``--board-origin x,y,z`` [m], where the top-left corner lies in the world frame, ``--board-yaw``
the direction of its first row). ChArUco corners are detected (``cv2.aruco.CharucoDetector``),
matched to the board's 3-D points and the board's pose in the camera solved by ``solvePnP``
(iterative, refined by Levenberg-Marquardt): ``p_cam = R_cb · p_board + t_cb``; then
``R_world_cam = R_world_board · R_cbᵀ`` and ``t_world_cam = t_world_board − R_world_cam · t_cb``.

Accuracy: on a rendered 1280 × 960 view from 0.7 m the pose is recovered within 2 mm and 0.2°
(``tests/test_perception.py``); a real print adds its own error (measure the square size of the
print and pass it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dvmc.errors import ConfigError, DvmcError


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int = 5
    squares_y: int = 7
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_5X5_100"

    @classmethod
    def parse(cls, text: str) -> BoardSpec:
        """``"5x7:0.04:0.03"`` (squares x × y : square [m] : marker [m])."""
        try:
            sq, s, m = text.split(":")
            sx, sy = (int(v) for v in sq.lower().split("x"))
            spec = cls(sx, sy, float(s), float(m))
        except ValueError:
            raise ConfigError("--board", text, "must be like 5x7:0.04:0.03") from None
        if sx < 3 or sy < 3 or not 0 < spec.marker_m < spec.square_m:
            raise ConfigError("--board", text, "needs >= 3x3 squares and 0 < marker < square")
        return spec

    def board(self):
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m,
                                      self.marker_m, d)


def board_to_world(origin, yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return Rz @ np.diag([1.0, -1.0, -1.0]), np.asarray(origin, dtype=float)


def board_pose_in_camera(image, spec: BoardSpec, K: np.ndarray, dist: np.ndarray,
                         min_corners: int = 6) -> tuple[np.ndarray, np.ndarray, int]:
    """``(R_cb, t_cb, n_corners)`` of the board seen in ``image`` (BGR or grey)."""
    import cv2

    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    board = spec.board()
    params = cv2.aruco.CharucoParameters()
    params.cameraMatrix = np.asarray(K, dtype=np.float64)
    params.distCoeffs = np.asarray(dist, dtype=np.float64)
    det = cv2.aruco.CharucoDetector(board, params)
    corners, ids, _, _ = det.detectBoard(gray)
    n = 0 if ids is None else len(ids)
    if n < min_corners:
        raise DvmcError(f"the ChArUco board was not found in the image ({n} corners, need "
                        f"{min_corners}); check --board and the lighting")
    obj, img = board.matchImagePoints(corners, ids)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise DvmcError("solvePnP failed on the detected corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    return R, tvec.reshape(3), n


def camera_in_world(R_cb: np.ndarray, t_cb: np.ndarray, origin, yaw_deg: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    R_wb, t_wb = board_to_world(origin, yaw_deg)
    R_wc = R_wb @ R_cb.T
    return R_wc, t_wb - R_wc @ t_cb


def render_view(spec: BoardSpec, K: np.ndarray, R_cb: np.ndarray, t_cb: np.ndarray,
                size: tuple[int, int], px_per_m: float = 4000.0, supersample: int = 2):
    """A synthetic camera image of the board at pose ``(R_cb, t_cb)`` (for tests): the board's
    image warped by the homography ``K·[r1 r2 t]`` of its plane on a white sheet and a grey
    background, rendered ``supersample`` times larger and area-averaged down (anti-aliased)."""
    import cv2

    if supersample > 1:
        Ks = np.diag([supersample, supersample, 1.0]) @ np.asarray(K)
        Ks[0, 2] += (supersample - 1) / 2.0   # pixel centres: x_s = s·x + (s−1)/2
        Ks[1, 2] += (supersample - 1) / 2.0
        big = render_view(spec, Ks, R_cb, t_cb, (size[0] * supersample, size[1] * supersample),
                          px_per_m, 1)
        return cv2.resize(big, size, interpolation=cv2.INTER_AREA)

    board = spec.board()
    w_m, h_m = spec.squares_x * spec.square_m, spec.squares_y * spec.square_m
    bw, bh = int(round(w_m * px_per_m)), int(round(h_m * px_per_m))
    img = board.generateImage((bw, bh), marginSize=0, borderBits=1)
    S = np.array([[1.0 / px_per_m, 0, 0], [0, 1.0 / px_per_m, 0], [0, 0, 1.0]])
    H = np.asarray(K) @ np.column_stack([R_cb[:, 0], R_cb[:, 1], t_cb]) @ S
    out = cv2.warpPerspective(img, H, size, flags=cv2.INTER_LINEAR, borderValue=160)
    # a white margin around the board (as on paper): warp a white sheet 1 square larger
    sheet = np.full((bh + 2 * 200, bw + 2 * 200), 255, np.uint8)
    T = np.array([[1.0, 0, -200], [0, 1.0, -200], [0, 0, 1.0]])
    paper = cv2.warpPerspective(sheet, H @ T, size, flags=cv2.INTER_LINEAR, borderValue=160)
    mask = cv2.warpPerspective(np.full((bh, bw), 255, np.uint8), H, size,
                               flags=cv2.INTER_LINEAR)
    m = mask.astype(float) / 255.0
    return (out * m + paper * (1 - m)).astype(np.uint8)
