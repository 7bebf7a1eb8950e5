"""Replay of recorded hand keypoint trajectories (:class:`RecordedHand`) and their file formats.

File formats
------------
NPZ (``numpy.savez``/``savez_compressed``; read with ``allow_pickle=False``):

* ``t`` — ``(T,)`` frame times [s], strictly increasing;
* ``keypoints`` — ``(T, 21, 3)`` float (any float width), world frame [m], MediaPipe order
  (:data:`dvmc.human.hand.KEYPOINT_NAMES`); a frame containing any NaN is a *missing frame*;
* ``human_id`` — optional integer scalar (default 0).

No other keys are accepted.

CSV (UTF-8, comma-separated, one header line, then one row per frame)::

    t,human_id,kp0_x,kp0_y,kp0_z,kp1_x,...,kp20_z

i.e. 2 + 63 columns; ``kp<i>_<axis>`` is keypoint ``i``'s coordinate [m]. An empty field or
``nan`` is a missing value (its frame is a missing frame); any other non-numeric value is an
error. ``human_id`` is an integer; a file holding several ids needs ``human_id=`` at load to
select one hand's rows.

Validation (each raises :class:`~dvmc.errors.ConfigError` naming the field or row):
keypoint count not 21 (NPZ shape, or not 63 keypoint columns / wrong column names in CSV);
non-numeric values; a non-finite time; time going backward or a duplicated time (naming the
row index, 0-based over data rows: ``t[i]`` for NPZ, ``row i`` for CSV); ``inf`` coordinates;
no valid frame at all.

Gap handling
------------
Between two consecutive *valid* frames ``a < b`` the pose is interpolated linearly in time,

    k(t) = k_a + (t - t_a)/(t_b - t_a) · (k_b - k_a),

unless missing frames lie between them (a *gap*) and the gap is longer than ``max_gap_s``
(default 0.2 s): ``t_b - t_a > max_gap_s``. During such a long gap (``t_a < t < t_b``) the hand
is **not visible** (:meth:`RecordedHand.keypoints_at` returns None); shorter gaps are bridged by
the interpolation. Before the first valid frame, after the last one and outside
``[t_0, t_{T-1}]`` the hand is not visible either.
"""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from dvmc.errors import ConfigError, check_finite, check_int, check_keys, check_positive
from dvmc.events import Event, EventKind, Origin
from dvmc.human.hand import INDEX_TIP, THUMB_TIP
from dvmc.ids import AgentId
from dvmc.messages import N_HAND_KEYPOINTS

log = logging.getLogger(__name__)

NPZ_KEYS = ("t", "keypoints", "human_id")
N_COORDS = 3 * N_HAND_KEYPOINTS
CSV_COLUMNS: tuple[str, ...] = ("t", "human_id") + tuple(
    f"kp{i}_{a}" for i in range(N_HAND_KEYPOINTS) for a in "xyz")


def _numeric_array(field: str, value: Any) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(field, f"{type(value).__name__}", "must be numeric") from exc
    return a


def _validate(t: Any, keypoints: Any, row: str = "t[{i}]") -> tuple[np.ndarray, np.ndarray]:
    """Check times and keypoints (module doc); ``row`` formats the name of row ``i``."""
    ta = _numeric_array("t", t)
    if ta.ndim != 1 or ta.size < 1:
        raise ConfigError("t", ta.shape, "must be a non-empty 1-D array of times")
    kp = _numeric_array("keypoints", keypoints)
    if kp.ndim == 2 and kp.shape[1] == N_COORDS:
        kp = kp.reshape(-1, N_HAND_KEYPOINTS, 3)
    if kp.ndim != 3 or kp.shape[2] != 3:
        raise ConfigError("keypoints", kp.shape, "must be shaped (T, 21, 3)")
    if kp.shape[1] != N_HAND_KEYPOINTS:
        raise ConfigError("keypoints", kp.shape,
                          f"must have {N_HAND_KEYPOINTS} keypoints per frame, not {kp.shape[1]}")
    if kp.shape[0] != ta.shape[0]:
        raise ConfigError("keypoints", kp.shape, f"must have one frame per time ({ta.size})")
    bad_t = np.flatnonzero(~np.isfinite(ta))
    if bad_t.size:
        i = int(bad_t[0])
        raise ConfigError(row.format(i=i), float(ta[i]), "time must be finite")
    dt = np.diff(ta)
    back = np.flatnonzero(dt <= 0.0)
    if back.size:
        i = int(back[0]) + 1
        what = "duplicates the previous time" if dt[i - 1] == 0.0 else "goes backward in time"
        raise ConfigError(row.format(i=i), float(ta[i]), f"{what} (previous {ta[i - 1]!r})")
    inf = np.flatnonzero(np.isinf(kp).any(axis=(1, 2)))
    if inf.size:
        i = int(inf[0])
        raise ConfigError(row.format(i=i), "inf", "keypoints must be finite or NaN (missing)")
    return ta, kp


class RecordedHand:
    """A recorded hand played back on the world clock (module doc for formats and gaps).

    ``t`` ``(T,)`` and ``keypoints`` ``(T, 21, 3)`` (NaN frames are missing frames) as in the
    files; ``human_id``; ``max_gap_s`` > 0; ``t_offset`` [s] added to the recorded times (the
    world time at which recorded time 0 plays).

    Interface shared with the simulated participants: :meth:`step` ``(t, dt)`` sets the clock to
    ``t + dt``; ``keypoints`` is the pose then (while not visible: the last pose seen, or the
    first valid frame before any was seen), ``visible``, ``grasp_point`` (midpoint of thumb tip
    and index tip), ``velocity`` of the grasp point (slope of the interpolation; zero when not
    visible), ``holding`` (-1: the world never attaches blocks to a recording), ``finished``
    (past the last frame), ``events`` (``hidden`` / ``shown`` when visibility changes).
    """

    def __init__(self, t: Any, keypoints: Any, *, human_id: int = 0, max_gap_s: float = 0.2,
                 t_offset: float = 0.0) -> None:
        ta, kp = _validate(t, keypoints)
        self.human_id = check_int("human_id", human_id, minimum=0)
        self.max_gap_s = check_positive("max_gap_s", max_gap_s)
        self.t_offset = check_finite("t_offset", t_offset)
        valid = ~np.isnan(kp).any(axis=(1, 2))
        if not valid.any():
            raise ConfigError("keypoints", f"{kp.shape[0]} frames", "has no valid frame")
        ta.setflags(write=False)
        kp.setflags(write=False)
        self._t_rec = ta
        self._kp_rec = kp
        self._valid_mask = valid
        self._vi = np.flatnonzero(valid)
        self._vt = ta[self._vi]
        self._vk = kp[self._vi]
        self._vg = 0.5 * (self._vk[:, THUMB_TIP] + self._vk[:, INDEX_TIP])
        gaps = np.diff(self._vi) > 1
        self._long = gaps & (np.diff(self._vt) > self.max_gap_s)  # interval j: vt[j]..vt[j+1]
        self._t = -math.inf
        self._kp_now: np.ndarray | None = None
        self._last_seen = self._vk[0].copy()
        self._vel = np.zeros(3)
        self.agent_id = AgentId.human(self.human_id)
        self.events: list[Event] = []  # (origin HUMAN)

    # ---------------------------------------------------------------- recording
    @property
    def times(self) -> np.ndarray:
        """Recorded frame times ``(T,)`` (read-only, recording clock)."""
        return self._t_rec

    @property
    def frames(self) -> np.ndarray:
        """Recorded keypoints ``(T, 21, 3)`` with NaN frames (read-only)."""
        return self._kp_rec

    @property
    def valid(self) -> np.ndarray:
        """``(T,)`` True for frames without NaN."""
        return self._valid_mask.copy()

    @property
    def n_frames(self) -> int:
        return int(self._t_rec.size)

    @property
    def t_start(self) -> float:
        """World time of the first frame."""
        return float(self._t_rec[0]) + self.t_offset

    @property
    def t_end(self) -> float:
        """World time of the last frame."""
        return float(self._t_rec[-1]) + self.t_offset

    def _locate(self, t: float) -> tuple[int, float] | None:
        """``(j, w)``: pose = (1-w)·valid[j] + w·valid[j+1]; None when not visible."""
        tr = t - self.t_offset
        if not self._t_rec[0] <= tr <= self._t_rec[-1]:
            return None
        vt = self._vt
        j = int(np.searchsorted(vt, tr, side="right")) - 1
        if j < 0:
            return None
        if vt[j] == tr:
            return (j, 0.0)
        if j >= vt.size - 1 or self._long[j]:
            return None
        return (j, float((tr - vt[j]) / (vt[j + 1] - vt[j])))

    def keypoints_at(self, t: float) -> np.ndarray | None:
        """Pose ``(21, 3)`` at world time ``t``, or None (outside the recording, in a long gap)."""
        loc = self._locate(check_finite("t", t))
        if loc is None:
            return None
        j, w = loc
        if w == 0.0:
            return self._vk[j].copy()
        return (1.0 - w) * self._vk[j] + w * self._vk[j + 1]

    def velocity_at(self, t: float) -> np.ndarray:
        """Grasp-point velocity at ``t`` [m/s]: the slope of the interpolation (0 if hidden)."""
        loc = self._locate(check_finite("t", t))
        if loc is None or loc[0] >= self._vt.size - 1 or self._long[loc[0]]:
            return np.zeros(3)
        j = loc[0]
        return (self._vg[j + 1] - self._vg[j]) / (self._vt[j + 1] - self._vt[j])

    # ---------------------------------------------------------------- world interface
    def step(self, t: float, dt: float) -> None:
        """Set the clock to ``t + dt`` and sample the recording there."""
        t = check_finite("t", t)
        dt = check_positive("dt", dt)
        if t < self._t - 1e-9:
            raise ConfigError("t", t, f"must not be before the hand's clock ({self._t})")
        was = self._kp_now is not None
        self._t = t + dt
        self._kp_now = self.keypoints_at(self._t)
        if self._kp_now is not None:
            self._last_seen = self._kp_now
            self._vel = self.velocity_at(self._t)
        else:
            self._vel = np.zeros(3)
        now = self._kp_now is not None
        if now != was:
            self.events.append(Event(self._t, self.agent_id,
                                     EventKind.SHOWN if now else EventKind.HIDDEN, {},
                                     Origin.HUMAN))

    @property
    def t(self) -> float:
        return self._t

    @property
    def keypoints(self) -> np.ndarray:
        return (self._kp_now if self._kp_now is not None else self._last_seen).copy()

    @property
    def visible(self) -> bool:
        return self._kp_now is not None

    @property
    def grasp_point(self) -> np.ndarray:
        k = self.keypoints
        return 0.5 * (k[THUMB_TIP] + k[INDEX_TIP])

    @property
    def velocity(self) -> np.ndarray:
        return self._vel.copy()

    @property
    def holding(self) -> int:
        return -1

    @property
    def finished(self) -> bool:
        return self._t > self.t_end

    # ---------------------------------------------------------------- files
    @classmethod
    def load(cls, path: str | Path, *, human_id: int | None = None, max_gap_s: float = 0.2,
             t_offset: float = 0.0) -> RecordedHand:
        """Read an ``.npz`` or ``.csv`` recording (module doc); ``human_id`` selects the rows of
        one hand in a CSV holding several (and overrides the id stored in the file)."""
        p = Path(path)
        if not p.is_file():
            raise ConfigError("path", str(path), "is not a file")
        suffix = p.suffix.lower()
        if suffix == ".npz":
            t, kp, hid = _read_npz(p)
        elif suffix == ".csv":
            t, kp, hid = _read_csv(p, human_id)
        else:
            raise ConfigError("path", str(path), "must end in .npz or .csv")
        hid = hid if human_id is None else check_int("human_id", human_id, minimum=0)
        return cls(t, kp, human_id=hid, max_gap_s=max_gap_s, t_offset=t_offset)


def _read_npz(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    try:
        with np.load(path, allow_pickle=False) as z:
            check_keys("npz", z.files, NPZ_KEYS)
            for key in ("t", "keypoints"):
                if key not in z.files:
                    raise ConfigError(key, str(path), "is missing from the npz file")
            data = {k: z[k] for k in z.files}
    except ConfigError:
        raise
    except (OSError, ValueError) as exc:
        raise ConfigError("path", str(path), f"is not a readable npz file ({exc})") from exc
    for key, arr in data.items():
        if arr.dtype.kind not in "fiub":
            raise ConfigError(key, str(arr.dtype), "must be numeric")
    hid = 0
    if "human_id" in data:
        h = data["human_id"]
        if h.shape != () or h.dtype.kind not in "iu":
            raise ConfigError("human_id", h.tolist(), "must be an integer scalar")
        hid = check_int("human_id", int(h), minimum=0)
    t, kp = _validate(data["t"], data["keypoints"])
    return t, kp, hid


def _read_csv(path: Path, human_id: int | None) -> tuple[np.ndarray, np.ndarray, int]:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ConfigError("path", str(path), "is an empty CSV file")
    header = [h.strip() for h in rows[0]]
    n_kp_cols = len(header) - 2
    if n_kp_cols != N_COORDS:
        raise ConfigError("columns", n_kp_cols,
                          f"must be {N_COORDS} keypoint columns (21 keypoints × x, y, z) after "
                          f"t,human_id")
    for k, (got, want) in enumerate(zip(header, CSV_COLUMNS, strict=True)):
        if got != want:
            raise ConfigError(f"column {k}", got, f"must be named {want!r}")
    body = rows[1:]
    if not body:
        raise ConfigError("path", str(path), "has no data rows")
    t = np.empty(len(body))
    ids = np.empty(len(body), dtype=int)
    kp = np.empty((len(body), N_COORDS))
    for i, r in enumerate(body):
        if len(r) != len(CSV_COLUMNS):
            raise ConfigError(f"row {i}", len(r),
                              f"must have {len(CSV_COLUMNS)} fields (line {i + 2})")
        vals = np.empty(len(r))
        for k, s in enumerate(r):
            s = s.strip()
            if s == "":
                vals[k] = math.nan
                continue
            try:
                vals[k] = float(s)
            except ValueError as exc:
                raise ConfigError(f"row {i}, column {CSV_COLUMNS[k]}", s,
                                  f"is not a number (line {i + 2})") from exc
        if not (math.isfinite(vals[1]) and vals[1] == int(vals[1]) and vals[1] >= 0):
            raise ConfigError(f"row {i}, column human_id", r[1],
                              f"must be an integer >= 0 (line {i + 2})")
        t[i] = vals[0]
        ids[i] = int(vals[1])
        kp[i] = vals[2:]
    present = sorted(set(ids.tolist()))
    if human_id is not None:
        sel = ids == check_int("human_id", human_id, minimum=0)
        if not sel.any():
            raise ConfigError("human_id", human_id, f"is not in the file (ids {present})")
        rows_idx = np.flatnonzero(sel)
    elif len(present) > 1:
        raise ConfigError("human_id", present, "several hands in one file: pass human_id=")
    else:
        rows_idx = np.arange(len(body))
    row_name = "row {i}" if rows_idx.size == len(body) else "row {i} (of the selected hand)"
    ta, kpa = _validate(t[rows_idx], kp[rows_idx], row=row_name)
    return ta, kpa, int(ids[rows_idx[0]])


def save_npz(path: str | Path, t: Any, keypoints: Any, *, human_id: int | None = None,
             dtype: Any = np.float32, compressed: bool = True) -> Path:
    """Write a recording in the NPZ format (module doc); keypoints stored as ``dtype``
    (float32 by default; NaN frames kept), ``t`` as float64. Returns the path."""
    ta, kp = _validate(t, keypoints)
    dt_ = np.dtype(dtype)
    if dt_.kind != "f":
        raise ConfigError("dtype", str(dt_), "must be a float type")
    data: dict[str, np.ndarray] = {"t": ta.astype(np.float64), "keypoints": kp.astype(dt_)}
    if human_id is not None:
        data["human_id"] = np.array(check_int("human_id", human_id, minimum=0), dtype=np.int64)
    p = Path(path)
    with p.open("wb") as fh:
        (np.savez_compressed if compressed else np.savez)(fh, **data)
    log.info("wrote %d hand frames to %s", ta.size, p)
    return p


def save_csv(path: str | Path, t: Any, keypoints: Any, *, human_id: int = 0) -> Path:
    """Write a recording in the CSV format (module doc); values are written with ``repr``
    (exact round trip), missing values as ``nan``. Returns the path."""
    ta, kp = _validate(t, keypoints)
    hid = check_int("human_id", human_id, minimum=0)
    flat = kp.reshape(ta.size, N_COORDS)
    p = Path(path)
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for ti, row in zip(ta.tolist(), flat.tolist(), strict=True):
            w.writerow([repr(ti), hid] + [repr(v) for v in row])
    log.info("wrote %d hand frames to %s", ta.size, p)
    return p
