"""Evaluation metrics of Section V: pure functions over recorded time series.

Nothing here knows how a run was made: every function takes plain arrays (times, positions,
distances), event lists or :class:`Transfer` records and returns numbers or small frozen
dataclasses. The module imports only numpy, the standard library, :mod:`dvmc.errors` and the
capsule model (:mod:`dvmc.capsules`, with its compiled pass in :mod:`dvmc.kernels`).

Metrics and where the paper defines them
----------------------------------------
``d_min^RR``   :func:`min_pairwise_distance` -- smallest Euclidean distance between the
               end-effectors (tools) of two different robots (V-A).
``d_min^RH``   :func:`min_distance_to_points` -- smallest distance between a robot tool and the
               closest tracked hand keypoint (V-A).
body / contacts :func:`body_safety` -- the run's safety figures from its recorded body points and
               hand keypoints: the two above, the whole-body gaps ``d_min_rr_body_m`` (link
               capsule to link capsule of two robots) and ``d_min_rh_body_m`` (link capsule to
               hand keypoint sphere), ``T_<Sp`` and the contact onsets by kind (issue 11 §2;
               not in the paper, which reports tool distances only).
average sep.   :func:`mean_separation` -- time average of a per-sample minimum distance (V-D,
               "an average separation of about 20 cm").
``S_p``        :func:`protective_separation_distance` -- ISO/TS 15066 protective separation
               distance ``S_p = S_h + S_r + S_s + C + Z_d + Z_r`` (V-B, eq. 7).
``T_<Sp``      :func:`time_below` -- total time a distance stays below ``S_p`` (V-B, Table I).
completion     :func:`completion_time` -- elapsed time until the last block is placed (V-C).
``T_cross``,   :func:`crossing_times` -- total time during which simultaneous block transfers of
``T_nm``       different agents have crossing / nearly crossing ideal paths (V-D).
priority freq. :func:`priority_frequency` -- how often each robot wins a negotiation (V-D).
conflict prob. :func:`intersection_probability` -- combinatorial probability that random
               straight block-to-cell paths of ``n`` robots intersect (V-C: 28.4 % for two
               robots, 61.2 % for three on the paper's layout).

Time-integration convention
---------------------------
Sampled signals are treated as piecewise constant, *held forward* (zero-order hold): sample ``i``
stands for the interval ``[t[i], t[i+1])`` and so carries the weight ``t[i+1] - t[i]``. The last
sample carries no weight unless an end time ``t_end`` is given, in which case it is held until
``t_end``. :func:`time_below` and :func:`mean_separation` share this convention.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections import Counter
from collections.abc import Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np

import dvmc.capsules as cap
from dvmc.errors import ConfigError, as_points, as_vector, check_finite, check_int, check_positive
from dvmc.kernels import body_gaps_series

__all__ = [
    "CONTACT_KINDS",
    "BodySafety",
    "Contact",
    "body_safety",
    "ClosestApproach",
    "CrossingTimes",
    "IntersectionProbability",
    "PairApproach",
    "ProtectiveSeparation",
    "Transfer",
    "TransferInteraction",
    "completion_time",
    "crossing_times",
    "intersection_probability",
    "mean_separation",
    "min_distance_to_points",
    "min_distance_to_points_series",
    "min_pairwise_distance",
    "min_pairwise_distance_series",
    "point_segment_distance",
    "priority_frequency",
    "protective_separation_distance",
    "segment_distance",
    "segments_intersect",
    "time_below",
    "transfer_interactions",
]

logger = logging.getLogger(__name__)

#: Default tolerance (m) of the geometric predicates: a point closer than this to a line counts
#: as lying on it. Far below any physical scale of the workcell, far above float round-off.
GEOMETRY_TOL = 1e-9


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------


def _as_times(field: str, t: Any) -> np.ndarray:
    """Return ``t`` as a finite, non-decreasing float vector ``(T,)``."""
    try:
        a = np.asarray(t, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(field, t, "must be a 1-D array of times") from exc
    if a.ndim != 1:
        raise ConfigError(field, getattr(a, "shape", t), "must be a 1-D array of times (T,)")
    if not np.all(np.isfinite(a)):
        raise ConfigError(field, t if a.size <= 12 else f"array of {a.size}", "must be finite")
    if a.size > 1 and np.any(np.diff(a) < 0):
        i = int(np.argmax(np.diff(a) < 0))
        raise ConfigError(f"{field}[{i + 1}]", float(a[i + 1]), f"must be >= {field}[{i}]={a[i]}")
    return a


def _as_series(field: str, x: Any, n: int) -> np.ndarray:
    """Return ``x`` as a float vector ``(n,)``; NaN and +inf allowed (absent / no pair)."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(field, x, "must be a 1-D array of numbers") from exc
    if a.shape != (n,):
        raise ConfigError(field, getattr(a, "shape", x), f"must be shaped ({n},) like t")
    return a


def _as_tracks(field: str, x: Any, ndim: int) -> np.ndarray:
    """Return positions shaped ``(T, ..., 3)`` with ``ndim`` dims; NaN allowed, inf not."""
    a = as_points(field, x, allow_nonfinite=True)
    if a.ndim != ndim:
        raise ConfigError(field, a.shape, f"must have {ndim} dimensions")
    if np.any(np.isinf(a)):
        raise ConfigError(field, "array with inf", "must be finite or NaN (absent)")
    return a


def _sample_weights(t: np.ndarray, t_end: float | None) -> np.ndarray:
    """Zero-order-hold weights: ``w[i] = t[i+1] - t[i]``, last ``t_end - t[-1]`` (or 0)."""
    w = np.zeros_like(t)
    if t.size > 1:
        w[:-1] = np.diff(t)
    if t_end is not None and t.size:
        te = check_finite("t_end", t_end)
        if te < t[-1]:
            raise ConfigError("t_end", t_end, f"must be >= the last sample time {t[-1]}")
        w[-1] = te - t[-1]
    return w


# --------------------------------------------------------------------------------------------
# 1. separations (V-A)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PairApproach:
    """Closest approach between two robots' tools (``d_min^RR``).

    ``distance`` is ``inf`` and the other fields ``None`` when no sample had two robots present.
    ``robots`` is the pair ``(i, j)``, ``i < j``, of robot indices (axis 1 of ``tools``).
    """

    distance: float
    time: float | None
    sample: int | None
    robots: tuple[int, int] | None


@dataclass(frozen=True)
class ClosestApproach:
    """Closest approach of a robot tool to a set of tracked points (``d_min^RH``).

    ``robot`` indexes axis 1 of a ``(T, R, 3)`` tool array (0 for a single ``(T, 3)`` tool);
    ``point`` indexes axis 1 of the ``(T, K, 3)`` point array. ``distance`` is ``inf`` and the
    other fields ``None`` when tool and points were never present at the same sample.
    """

    distance: float
    time: float | None
    sample: int | None
    robot: int | None
    point: int | None


def _pairwise_distances(tools: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distances ``(T, P)`` over the ``P = R(R-1)/2`` robot pairs, ``inf`` where one is absent."""
    ii, jj = np.triu_indices(tools.shape[1], k=1)
    d = np.linalg.norm(tools[:, ii, :] - tools[:, jj, :], axis=-1)
    return np.where(np.isnan(d), np.inf, d), ii, jj


def min_pairwise_distance_series(tools: Any) -> np.ndarray:
    """Per-sample minimum tool-to-tool distance over all pairs of different robots.

    ``d^RR(t_k) = min_{i<j} ||x_i(t_k) - x_j(t_k)||``; ``tools`` is ``(T, R, 3)`` with NaN rows
    for absent robots. Returns ``(T,)``, ``inf`` at samples with fewer than two robots present.
    """
    a = _as_tracks("tools", tools, 3)
    if a.shape[1] < 2:
        return np.full(a.shape[0], np.inf)
    d, _, _ = _pairwise_distances(a)
    return d.min(axis=1)


def min_pairwise_distance(t: Any, tools: Any) -> PairApproach:
    """``d_min^RR`` (Sec. V-A): the smallest distance between end-effectors of two robots.

    ``d_min^RR = min_k min_{i<j} ||x_i(t_k) - x_j(t_k)||`` over samples ``t_k``.

    Parameters
    ----------
    t:
        Sample times ``(T,)``, non-decreasing.
    tools:
        Tool (end-effector) positions ``(T, R, 3)``; a NaN row means robot absent at that sample
        and is ignored. With ``R < 2`` (or never two robots present) the distance is ``inf``.
    """
    ts = _as_times("t", t)
    a = _as_tracks("tools", tools, 3)
    if a.shape[0] != ts.size:
        raise ConfigError("tools", a.shape, f"must have {ts.size} samples like t")
    if a.shape[1] < 2 or ts.size == 0:
        return PairApproach(math.inf, None, None, None)
    d, ii, jj = _pairwise_distances(a)
    k, p = np.unravel_index(int(np.argmin(d)), d.shape)
    dmin = float(d[k, p])
    if not math.isfinite(dmin):
        return PairApproach(math.inf, None, None, None)
    return PairApproach(dmin, float(ts[k]), int(k), (int(ii[p]), int(jj[p])))


def _tool_point_distances(tool: Any, points: Any, n: int | None) -> np.ndarray:
    """Distances ``(T, R, K)`` from every tool to every point, ``inf`` where one is absent."""
    tl = as_points("tool", tool, allow_nonfinite=True)
    if tl.ndim == 2:
        tl = tl[:, None, :]
    if tl.ndim != 3:
        raise ConfigError("tool", tl.shape, "must be shaped (T, 3) or (T, R, 3)")
    pts = _as_tracks("points", points, 3)
    if np.any(np.isinf(tl)):
        raise ConfigError("tool", "array with inf", "must be finite or NaN (absent)")
    if pts.shape[0] != tl.shape[0]:
        raise ConfigError("points", pts.shape, f"must have {tl.shape[0]} samples like tool")
    if n is not None and tl.shape[0] != n:
        raise ConfigError("tool", tl.shape, f"must have {n} samples like t")
    d = np.linalg.norm(tl[:, :, None, :] - pts[:, None, :, :], axis=-1)
    return np.where(np.isnan(d), np.inf, d)


def min_distance_to_points_series(tool: Any, points: Any) -> np.ndarray:
    """Per-sample distance from the tool(s) to the closest present point.

    ``d^RH(t_k) = min_{r, m} ||x_r(t_k) - p_m(t_k)||`` with ``tool`` ``(T, 3)`` or ``(T, R, 3)``
    and ``points`` ``(T, K, 3)`` (NaN = absent). Returns ``(T,)``, ``inf`` where nothing present.
    """
    d = _tool_point_distances(tool, points, None)
    return d.min(axis=(1, 2), initial=np.inf)


def min_distance_to_points(t: Any, tool: Any, points: Any) -> ClosestApproach:
    """``d_min^RH`` (Sec. V-A): smallest distance from a robot tool to the closest hand point.

    ``d_min^RH = min_k min_m ||x(t_k) - p_m(t_k)||``.

    Parameters
    ----------
    t:
        Sample times ``(T,)``.
    tool:
        Tool positions ``(T, 3)``, or ``(T, R, 3)`` for several robots; NaN = absent.
    points:
        Tracked points ``(T, K, 3)`` (e.g. the 21 keypoints of each visible hand, concatenated);
        NaN rows are points not tracked at that sample and are ignored.
    """
    ts = _as_times("t", t)
    d = _tool_point_distances(tool, points, ts.size)
    if d.size == 0:
        return ClosestApproach(math.inf, None, None, None, None)
    k, r, m = np.unravel_index(int(np.argmin(d)), d.shape)
    dmin = float(d[k, r, m])
    if not math.isfinite(dmin):
        return ClosestApproach(math.inf, None, None, None, None)
    return ClosestApproach(dmin, float(ts[k]), int(k), int(r), int(m))


def mean_separation(t: Any, distance: Any, *, t_end: float | None = None) -> float:
    """Time average of a per-sample (minimum) distance series.

    ``d_bar = sum_i w_i d_i / sum_i w_i`` with the zero-order-hold weights ``w_i = t[i+1]-t[i]``
    (module docstring); samples whose distance is NaN or inf (nobody to be separated from) are
    left out of both sums. Feed it :func:`min_pairwise_distance_series` or
    :func:`min_distance_to_points_series`. Returns NaN when no sample with finite distance has
    positive weight (a single sample returns its own value).
    """
    ts = _as_times("t", t)
    d = _as_series("distance", distance, ts.size)
    ok = np.isfinite(d)
    if ts.size == 1:
        return float(d[0]) if ok[0] else math.nan
    w = np.where(ok, _sample_weights(ts, t_end), 0.0)
    total = float(w.sum())
    if total <= 0.0:
        return math.nan
    return float(np.sum(w * np.where(ok, d, 0.0)) / total)


# --------------------------------------------------------------------------------------------
# 1b. whole-body distances and contacts (issue 11 §2), on the capsule model of dvmc.capsules
# --------------------------------------------------------------------------------------------

#: the kinds of contact, the keys of ``summary.json``'s ``contacts`` table
CONTACT_KINDS = ("robot_robot", "robot_human", "robot_table")
_CHUNK = 512  # samples per compiled pass (bounds the memory of the per-pair gap tables)


@dataclass(frozen=True)
class Contact:
    """The onset of one contact: ``a`` (a robot link ``robot/<id>/<capsule>``) touches ``b``
    (another robot's link, ``human/<id>/hand`` or ``table``) at sample time ``t`` with surface
    gap ``gap_m`` < 0 (penetration depth; for the tool point against the table, its height)."""

    t: float
    kind: str
    a: str
    b: str
    gap_m: float


@dataclass(frozen=True)
class BodySafety:
    """The safety figures of a recorded run (:func:`body_safety`), every one from one series.

    ``d_min_rr_m`` tool to tool (paper V-A); ``d_min_rh_m`` tool to the closest visible hand
    keypoint (V-A); ``d_min_rr_body_m`` the smallest surface gap between two robots' link
    capsules; ``d_min_rh_body_m`` the smallest surface gap between a link capsule and a hand
    keypoint sphere (both negative in contact; inf when there was never a pair);
    ``t_below_sp_s`` the time some tool was closer than ``S_p`` to a visible keypoint
    (:func:`time_below`, 0 without ``s_p``); ``contacts`` the contact onsets in time order.
    """

    d_min_rr_m: float
    d_min_rh_m: float
    d_min_rr_body_m: float
    d_min_rh_body_m: float
    t_below_sp_s: float
    contacts: tuple[Contact, ...]

    @property
    def contact_counts(self) -> dict[str, int]:
        """Onsets by kind, every kind of :data:`CONTACT_KINDS` present; sums to the count of
        ``contacts``."""
        c = Counter(x.kind for x in self.contacts)
        return {k: int(c.get(k, 0)) for k in CONTACT_KINDS}


def body_safety(
    t: Any,
    points: Any,
    hands: Any = None,
    *,
    table_z: float = 0.0,
    s_p: float | None = None,
    t_end: float | None = None,
    robot_ids: Sequence[Any] | None = None,
    human_ids: Sequence[Any] | None = None,
) -> BodySafety:
    """Whole-body separations and contacts of a recorded run (capsules of :mod:`dvmc.capsules`).

    ``t`` (T,) sample times; ``points`` (T, R, 12, 3) the robots' body points; ``hands``
    (T, H, 21, 3) hand keypoints, NaN while a hand is not visible (None: no humans).

    * ``d_min_rr_body_m = min_k min_{i<j, a, b} (‖seg_ia − seg_jb‖ − r_a − r_b)``;
    * ``d_min_rh_body_m = min_k min_{i, c, h, m} (‖seg_ic − p_hm‖ − r_c − r_kp)``;
    * ``d_min_rr_m``, ``d_min_rh_m``: tool point 11 to tool / to keypoint (paper V-A);
    * ``t_below_sp_s = time_below(t, min_{i,h,m} ‖x_i − p_hm‖, s_p, t_end=t_end)``;
    * a contact is a pair (link–link of two robots, link–hand, link–table) whose gap is < 0 at
      a sample (a link other than the tool lower than ``TABLE_TOLERANCE_M`` below the table top,
      or the tool point below it); each *onset* (in contact now, not at the previous sample)
      is one :class:`Contact`, so a contact lasting many samples counts once.

    Names use ``robot_ids`` / ``human_ids`` (default 1..R, 1..H).
    """
    ts = _as_times("t", t)
    P = as_points("points", points)
    if P.ndim != 4 or P.shape[0] != ts.size or P.shape[2] != cap.N_BODY_POINTS:
        raise ConfigError("points", P.shape,
                          f"must be shaped ({ts.size}, R, {cap.N_BODY_POINTS}, 3)")
    n_r = P.shape[1]
    if hands is None:
        K = np.zeros((ts.size, 0, cap.N_HAND_KEYPOINTS, 3))
    else:
        K = _as_tracks("hands", hands, 4)
        if K.shape[0] != ts.size:
            raise ConfigError("hands", K.shape, f"must have {ts.size} samples like t")
    n_h = K.shape[1]
    rids = list(range(1, n_r + 1)) if robot_ids is None else [_id(v) for v in robot_ids]
    hids = list(range(1, n_h + 1)) if human_ids is None else [_id(v) for v in human_ids]
    if len(rids) != n_r or len(hids) != n_h:
        raise ConfigError("robot_ids/human_ids", (rids, hids), f"must have {n_r} / {n_h} ids")
    tz = check_finite("table_z", table_z)
    n_c = len(cap.CAPSULES)
    names = cap.CAPSULE_NAMES
    mins = dict(rr=math.inf, rh=math.inf, tt=math.inf, th=math.inf)
    th_series = np.full(ts.size, np.inf)
    prev_rr = np.zeros((n_r, n_r, n_c, n_c), dtype=bool)
    prev_rh = np.zeros((n_r, n_c, n_h), dtype=bool)
    prev_tb = np.zeros((n_r, n_c + 1), dtype=bool)
    contacts: list[Contact] = []
    for s0 in range(0, ts.size, _CHUNK):
        s1 = min(ts.size, s0 + _CHUNK)
        m = s1 - s0
        rr = np.empty((m, n_r, n_r, n_c, n_c))
        rh = np.empty((m, n_r, n_c, n_h))
        low = np.empty((m, n_r, n_c + 1))
        tt = np.empty((m, n_r))
        th = np.empty((m, n_r))
        body_gaps_series(np.ascontiguousarray(P[s0:s1], dtype=float),
                         np.ascontiguousarray(K[s0:s1], dtype=float), cap.CAP0, cap.CAP1,
                         cap.CAPSULE_RADII, cap.HAND_KEYPOINT_RADIUS_M, tz, cap.TOOL_POINT,
                         rr, rh, low, tt, th)
        if m:
            mins["rr"] = min(mins["rr"], float(rr.min(initial=np.inf)))
            mins["rh"] = min(mins["rh"], float(rh.min(initial=np.inf)))
            mins["tt"] = min(mins["tt"], float(tt.min(initial=np.inf)))
            th_series[s0:s1] = th.min(axis=1, initial=np.inf)
        # against the table: every link but the tool's (it grasps there), and the tool point
        tb = low < -cap.TABLE_TOLERANCE_M
        tb[:, :, n_c - 1] = False
        tb[:, :, n_c] = low[:, :, n_c] < 0.0
        c_rr, c_rh = rr < 0.0, rh < 0.0
        for k in range(m):
            tk = float(ts[s0 + k])
            for i, j, a, b in zip(*np.nonzero(c_rr[k] & ~prev_rr), strict=True):
                contacts.append(Contact(tk, "robot_robot", f"robot/{rids[i]}/{names[a]}",
                                        f"robot/{rids[j]}/{names[b]}", float(rr[k, i, j, a, b])))
            for i, c, h in zip(*np.nonzero(c_rh[k] & ~prev_rh), strict=True):
                contacts.append(Contact(tk, "robot_human", f"robot/{rids[i]}/{names[c]}",
                                        f"human/{hids[h]}/hand", float(rh[k, i, c, h])))
            for i, c in zip(*np.nonzero(tb[k] & ~prev_tb), strict=True):
                part = names[c] if c < n_c else "tool_tip"
                contacts.append(Contact(tk, "robot_table", f"robot/{rids[i]}/{part}", "table",
                                        float(low[k, i, c])))
            prev_rr, prev_rh, prev_tb = c_rr[k], c_rh[k], tb[k]
    mins["th"] = float(th_series.min(initial=np.inf))
    below = 0.0
    if s_p is not None and ts.size:
        below = time_below(ts, th_series, s_p, t_end=t_end)
    return BodySafety(mins["tt"], mins["th"], mins["rr"], mins["rh"], below, tuple(contacts))


def _id(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


# --------------------------------------------------------------------------------------------
# 2. ISO/TS 15066 protective separation distance and T_<Sp (V-B)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ProtectiveSeparation:
    """Every term of the ISO/TS 15066 protective separation distance (Sec. V-B, eq. 7).

    ``S_p = S_h + S_r + S_s + C + Z_d + Z_r`` with ``S_h = v_h (T_r + T_s)`` (human motion
    during reaction and stopping), ``S_r = v_r T_r`` (robot motion during reaction), ``S_s``
    robot stopping distance, ``C`` intrusion distance, ``Z_d``/``Z_r`` sensing and pose
    uncertainty. Speeds in m/s, times in s, distances in m. Build it with
    :func:`protective_separation_distance`; the constructor checks every term is finite and
    ``>= 0`` and that ``S_h``, ``S_r`` and ``S_p`` agree with the formula.
    """

    v_h: float
    v_r: float
    T_r: float
    T_s: float
    C: float
    Z_d: float
    Z_r: float
    S_h: float
    S_r: float
    S_s: float
    S_p: float

    def __post_init__(self) -> None:
        for name in ("v_h", "v_r", "T_r", "T_s", "C", "Z_d", "Z_r", "S_h", "S_r", "S_s", "S_p"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name),
                                                          allow_zero=True))
        expected = {
            "S_h": self.v_h * (self.T_r + self.T_s),
            "S_r": self.v_r * self.T_r,
            "S_p": self.S_h + self.S_r + self.S_s + self.C + self.Z_d + self.Z_r,
        }
        for name, value in expected.items():
            if not math.isclose(getattr(self, name), value, rel_tol=1e-12, abs_tol=1e-15):
                raise ConfigError(name, getattr(self, name), f"must equal its formula ({value})")

    @property
    def total(self) -> float:
        """The protective separation distance ``S_p`` (m)."""
        return self.S_p

    def as_dict(self) -> dict[str, float]:
        """All inputs and terms, for ``summary.json``."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def protective_separation_distance(
    v_h: float = 0.8,
    v_r: float = 0.3,
    T_r: float = 0.08,
    T_s: float = 0.15,
    C: float = 0.08,
    Z_d: float = 0.02,
    Z_r: float = 0.02,
    S_s: float | None = None,
) -> ProtectiveSeparation:
    """ISO/TS 15066 protective separation distance as the paper writes it (Sec. V-B, eq. 7).

    ``S_p = S_h + S_r + S_s + C + Z_d + Z_r``, ``S_h = v_h (T_r + T_s)``, ``S_r = v_r T_r``
    and, when ``S_s`` is not given, the paper's approximation ``S_s ~= 1/2 v_r T_s`` (uniform
    deceleration from ``v_r`` to rest in ``T_s``).

    The defaults are the paper's values: ``v_h = 0.8 m/s``, ``v_r = 0.3 m/s``,
    ``T_r = 0.08 s``, ``T_s = 0.15 s``, ``C = 0.08 m``, ``Z_d = Z_r = 0.02 m``, which give
    ``S_p = 0.184 + 0.024 + 0.0225 + 0.08 + 0.04 = 0.3505 m`` (the paper's "~0.35 m").

    Raises :class:`~dvmc.errors.ConfigError` for a negative or non-finite speed, time or length.
    """
    vals = {"v_h": v_h, "v_r": v_r, "T_r": T_r, "T_s": T_s, "C": C, "Z_d": Z_d, "Z_r": Z_r}
    f = {k: check_positive(k, v, allow_zero=True) for k, v in vals.items()}
    s_s = 0.5 * f["v_r"] * f["T_s"] if S_s is None else check_positive("S_s", S_s,
                                                                       allow_zero=True)
    s_h = f["v_h"] * (f["T_r"] + f["T_s"])
    s_r = f["v_r"] * f["T_r"]
    s_p = s_h + s_r + s_s + f["C"] + f["Z_d"] + f["Z_r"]
    return ProtectiveSeparation(**f, S_h=s_h, S_r=s_r, S_s=s_s, S_p=s_p)


def time_below(t: Any, distance: Any, threshold: float, *, t_end: float | None = None) -> float:
    """Total time a sampled distance is strictly below ``threshold`` (``T_<Sp``, Table I).

    ``T_< = sum_i [d_i < threshold] (t[i+1] - t[i])``: zero-order hold, each sample held until
    the next one (module docstring). The last sample counts only if ``t_end`` is given
    (``t_end - t[-1]``). NaN distances (nothing measured) never count; ``inf`` never is below.
    """
    ts = _as_times("t", t)
    d = _as_series("distance", distance, ts.size)
    thr = check_finite("threshold", threshold)
    below = np.less(d, thr, where=~np.isnan(d), out=np.zeros(d.shape, dtype=bool))
    return float(np.sum(_sample_weights(ts, t_end)[below]))


# --------------------------------------------------------------------------------------------
# 3. completion time and 5. prioritisation frequency (V-C, V-D)
# --------------------------------------------------------------------------------------------


def completion_time(
    events: Iterable[tuple[float, str]], *, kind: str = "placed", start: float = 0.0
) -> float | None:
    """Completion time (Sec. V-C): elapsed time until the last block is placed.

    ``T_done = max{t : (t, "placed") in events} - start``. ``events`` are ``(t, kind)`` pairs in
    any order; other kinds are ignored. Returns ``None`` when nothing was placed.
    """
    t0 = check_finite("start", start)
    last: float | None = None
    for n, ev in enumerate(events):
        try:
            t_ev, k = ev
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"events[{n}]", ev, "must be a (t, kind) pair") from exc
        if k != kind:
            continue
        tv = check_finite(f"events[{n}].t", t_ev)
        last = tv if last is None else max(last, tv)
    return None if last is None else last - t0


def priority_frequency(
    negotiation_log: Iterable[Mapping[str, Any]], robots: Iterable[Hashable] | None = None
) -> dict[Hashable, int]:
    """Prioritisation frequency (Sec. V-D): how often each robot is selected in a negotiation.

    ``negotiation_log`` holds one mapping per resolved round with key ``"winner"`` (a robot id);
    a ``None`` winner (round aborted) is not counted. ``robots`` lists ids to report even with a
    zero count. Returns ``{robot: count}``, robots from ``robots`` first, then in order of first
    win.
    """
    counts: Counter[Hashable] = Counter({r: 0 for r in robots} if robots is not None else {})
    for n, entry in enumerate(negotiation_log):
        if not isinstance(entry, Mapping) or "winner" not in entry:
            raise ConfigError(f"negotiation_log[{n}]", entry, "must be a mapping with 'winner'")
        if entry["winner"] is not None:
            counts[entry["winner"]] += 1
    return dict(counts)


# --------------------------------------------------------------------------------------------
# 2-D segment geometry (exact closed forms, vectorised over (..., 2))
# --------------------------------------------------------------------------------------------


def _xy(field: str, x: Any) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(field, x, "must be an array of numbers shaped (..., 2)") from exc
    if a.ndim == 0 or a.shape[-1] not in (2, 3):
        raise ConfigError(field, getattr(a, "shape", x), "must be shaped (..., 2) or (..., 3)")
    return a[..., :2]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _side(a: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float) -> np.ndarray:
    """Sign (-1, 0, +1) of the orientation of ``c`` w.r.t. the directed line ``a -> b``.

    ``o = (b - a) x (c - a)``; it is treated as 0 (``c`` on the line) when the distance from
    ``c`` to the line, ``|o| / |b - a|``, is at most ``tol`` (always when ``a == b``).
    """
    ab = b - a
    o = _cross(ab, c - a)
    return np.where(np.abs(o) <= tol * np.hypot(ab[..., 0], ab[..., 1]), 0, np.sign(o))


def _in_box(a: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float) -> np.ndarray:
    """Whether ``c`` lies in the axis-aligned box of ``a, b`` (grown by ``tol``)."""
    lo, hi = np.minimum(a, b) - tol, np.maximum(a, b) + tol
    return np.all((c >= lo) & (c <= hi), axis=-1)


def segments_intersect(p1: Any, p2: Any, q1: Any, q2: Any, *, tol: float = GEOMETRY_TOL
                       ) -> np.ndarray:
    """Whether segments ``[p1, p2]`` and ``[q1, q2]`` intersect in the xy plane (vectorised).

    Orientation test (CLRS 33.1): with ``s(a, b, c) = sign((b - a) x (c - a))`` the segments
    intersect iff

    * they cross properly: ``s(p1,p2,q1) s(p1,p2,q2) < 0`` and ``s(q1,q2,p1) s(q1,q2,p2) < 0``, or
    * they touch: an endpoint of one lies on the other (orientation 0 and inside its bounding
      box) -- this covers touching at an endpoint, a T-junction and collinear overlap.

    Touching counts as intersecting; collinear segments that do not overlap do not intersect.
    A point within ``tol`` metres of a line counts as on it. Inputs broadcast over ``(..., 2)``
    (a trailing 3 is accepted and ``z`` ignored). Zero-length segments are points.
    """
    a, b, c, d = (_xy(n, x) for n, x in (("p1", p1), ("p2", p2), ("q1", q1), ("q2", q2)))
    tl = check_positive("tol", tol, allow_zero=True)
    o1, o2 = _side(a, b, c, tl), _side(a, b, d, tl)
    o3, o4 = _side(c, d, a, tl), _side(c, d, b, tl)
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)
    touch = (
        ((o1 == 0) & _in_box(a, b, c, tl))
        | ((o2 == 0) & _in_box(a, b, d, tl))
        | ((o3 == 0) & _in_box(c, d, a, tl))
        | ((o4 == 0) & _in_box(c, d, b, tl))
    )
    return np.asarray(proper | touch)


def point_segment_distance(x: Any, a: Any, b: Any) -> np.ndarray:
    """Distance in xy from point ``x`` to segment ``[a, b]`` (vectorised, exact).

    ``u = clip(((x - a) . (b - a)) / |b - a|^2, 0, 1)``, ``d = |x - (a + u (b - a))|``;
    ``u = 0`` when ``a == b``.
    """
    xx, aa, bb = _xy("x", x), _xy("a", a), _xy("b", b)
    ab = bb - aa
    ll = np.sum(ab * ab, axis=-1)
    num = np.sum((xx - aa) * ab, axis=-1)
    u = np.clip(np.divide(num, ll, out=np.zeros(np.broadcast(num, ll).shape), where=ll > 0),
                0.0, 1.0)
    return np.linalg.norm(xx - (aa + u[..., None] * ab), axis=-1)


def segment_distance(p1: Any, p2: Any, q1: Any, q2: Any, *, tol: float = GEOMETRY_TOL
                     ) -> np.ndarray:
    """Minimum distance in xy between segments ``[p1, p2]`` and ``[q1, q2]`` (vectorised, exact).

    ``0`` if they intersect (:func:`segments_intersect`); otherwise the closest pair of points
    includes an endpoint of one of them, so
    ``d = min(d(p1, q), d(p2, q), d(q1, p), d(q2, p))`` with :func:`point_segment_distance`.
    This closed form is exact for parallel, collinear and degenerate (point) segments too.
    """
    d = np.minimum(
        np.minimum(point_segment_distance(p1, q1, q2), point_segment_distance(p2, q1, q2)),
        np.minimum(point_segment_distance(q1, p1, p2), point_segment_distance(q2, p1, p2)),
    )
    return np.where(segments_intersect(p1, p2, q1, q2, tol=tol), 0.0, d)


# --------------------------------------------------------------------------------------------
# 4. crossings and near misses (V-D)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Transfer:
    """One block transfer: ``agent`` picks at ``src`` and places at ``dst`` during
    ``[t_start, t_end]`` (s). ``src``/``dst`` are world points (m), stored as tuples."""

    agent: Hashable
    t_start: float
    t_end: float
    src: tuple[float, float, float]
    dst: tuple[float, float, float]

    def __post_init__(self) -> None:
        if self.agent is None:
            raise ConfigError("agent", self.agent, "must identify an agent")
        t0 = check_finite("t_start", self.t_start)
        t1 = check_finite("t_end", self.t_end)
        if t1 < t0:
            raise ConfigError("t_end", self.t_end, f"must be >= t_start={t0}")
        object.__setattr__(self, "t_start", t0)
        object.__setattr__(self, "t_end", t1)
        for name in ("src", "dst"):
            v = as_vector(name, getattr(self, name), 3)
            object.__setattr__(self, name, (float(v[0]), float(v[1]), float(v[2])))


@dataclass(frozen=True)
class TransferInteraction:
    """Two simultaneous transfers ``i < j`` (indices into the input) by different agents whose
    ideal paths cross (``kind="crossing"``, ``distance=0``) or come within the near-miss
    distance (``kind="near-miss"``), active together during ``[t_start, t_end]``."""

    i: int
    j: int
    kind: Literal["crossing", "near-miss"]
    distance: float
    t_start: float
    t_end: float

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start


class CrossingTimes(NamedTuple):
    """``(T_cross, T_nm)`` in seconds (unpacks as a pair)."""

    t_cross: float
    t_nm: float


def transfer_interactions(
    transfers: Sequence[Transfer], near_miss_m: float = 0.1, *, tol: float = GEOMETRY_TOL
) -> list[TransferInteraction]:
    """Every pair of simultaneous transfers by different agents that cross or nearly cross.

    Two transfers are simultaneous when their intervals overlap for a positive time,
    ``min(t_end) - max(t_start) > 0`` (one ending exactly when the other starts is not).
    Their ideal paths are the straight xy segments ``src -> dst``. A pair is a *crossing* when
    the segments intersect (:func:`segments_intersect`: touching counts) and a *near miss* when
    they do not but their distance (:func:`segment_distance`) is ``<= near_miss_m``.
    """
    nm = check_positive("near_miss_m", near_miss_m, allow_zero=True)
    trs = list(transfers)
    for n, tr in enumerate(trs):
        if not isinstance(tr, Transfer):
            raise ConfigError(f"transfers[{n}]", tr, "must be a Transfer")
    if len(trs) < 2:
        return []
    ii, jj = np.triu_indices(len(trs), k=1)
    t0 = np.array([tr.t_start for tr in trs])
    t1 = np.array([tr.t_end for tr in trs])
    lo, hi = np.maximum(t0[ii], t0[jj]), np.minimum(t1[ii], t1[jj])
    agents = [tr.agent for tr in trs]
    keep = (hi > lo) & np.array([agents[a] != agents[b] for a, b in zip(ii, jj, strict=True)])
    ii, jj, lo, hi = ii[keep], jj[keep], lo[keep], hi[keep]
    src = np.array([tr.src for tr in trs])
    dst = np.array([tr.dst for tr in trs])
    cross = segments_intersect(src[ii], dst[ii], src[jj], dst[jj], tol=tol)
    dist = segment_distance(src[ii], dst[ii], src[jj], dst[jj], tol=tol)
    out: list[TransferInteraction] = []
    for k in np.flatnonzero(cross | (dist <= nm)):
        kind: Literal["crossing", "near-miss"] = "crossing" if cross[k] else "near-miss"
        out.append(TransferInteraction(int(ii[k]), int(jj[k]), kind, float(dist[k]),
                                       float(lo[k]), float(hi[k])))
    return out


def _union_length(intervals: np.ndarray) -> float:
    """Measure of the union of closed intervals ``(N, 2)`` (sort, then merge)."""
    if intervals.size == 0:
        return 0.0
    iv = intervals[np.argsort(intervals[:, 0], kind="stable")]
    s, e = iv[:, 0], iv[:, 1]
    reach = np.maximum.accumulate(e)
    new = np.ones(s.size, dtype=bool)
    new[1:] = s[1:] > reach[:-1]
    starts = np.flatnonzero(new)
    ends = np.maximum.reduceat(e, starts)
    return float(np.sum(ends - s[starts]))


def crossing_times(
    transfers: Sequence[Transfer],
    near_miss_m: float = 0.1,
    *,
    combine: Literal["union", "sum"] = "union",
    tol: float = GEOMETRY_TOL,
) -> CrossingTimes:
    """Total crossing time ``T_cross`` and near-miss time ``T_nm`` (Sec. V-D).

    For every pair of simultaneous transfers by different agents (:func:`transfer_interactions`)
    the pair's joint interval ``[max(t_start), min(t_end)]`` is a *crossing interval* if their
    ideal xy paths intersect, a *near-miss interval* if they do not intersect but come within
    ``near_miss_m`` (0.1 m in the paper). Then

    * ``combine="union"`` (default): ``T_cross = |U crossing intervals|`` -- the time during
      which at least one crossing pair is active; ``T_nm`` likewise over near-miss intervals.
    * ``combine="sum"``: the plain sum of the pairs' overlap durations.

    The union is the default because ``T_cross`` is a duration of the run ("how long was the
    workspace in a crossing configuration"): it is bounded by the completion time and does not
    grow just because ``k`` simultaneous pairs are counted ``k`` times, which with ``n(n-1)/2``
    pairs would inflate it combinatorially with team size and make teams of different sizes
    incomparable. The two totals are computed independently (a pair is either crossing or
    near-miss, never both, but a crossing pair and a different near-miss pair can be active at
    the same moment, and that moment then counts in both).
    """
    if combine not in ("union", "sum"):
        raise ConfigError("combine", combine, "must be 'union' or 'sum'")
    inter = transfer_interactions(transfers, near_miss_m, tol=tol)
    totals: list[float] = []
    for kind in ("crossing", "near-miss"):
        iv = np.array([(x.t_start, x.t_end) for x in inter if x.kind == kind], dtype=float)
        iv = iv.reshape(-1, 2)
        if combine == "union":
            totals.append(_union_length(iv))
        else:
            totals.append(float(np.sum(iv[:, 1] - iv[:, 0])))
    return CrossingTimes(float(totals[0]), float(totals[1]))


# --------------------------------------------------------------------------------------------
# 6. combinatorial intersection probability (V-C)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IntersectionProbability:
    """Probability that the straight paths of ``n_robots`` random transfers intersect.

    ``method`` is ``"exhaustive"`` (``n_combinations`` ordered choices enumerated,
    ``stderr = 0``) or ``"monte-carlo"`` (``samples`` draws, ``stderr = sqrt(p (1 - p) / N)``).
    """

    probability: float
    method: Literal["exhaustive", "monte-carlo"]
    n_robots: int
    n_combinations: int | None
    samples: int | None
    stderr: float

    def __post_init__(self) -> None:
        p = check_finite("probability", self.probability)
        if not 0.0 <= p <= 1.0:
            raise ConfigError("probability", p, "must be in [0, 1]")
        if self.method not in ("exhaustive", "monte-carlo"):
            raise ConfigError("method", self.method, "must be 'exhaustive' or 'monte-carlo'")
        check_positive("stderr", self.stderr, allow_zero=True)


def _path_conflicts(blocks: np.ndarray, cells: np.ndarray, tol: float) -> np.ndarray:
    """Boolean ``(S, S)`` table, ``S = B*C``: do paths ``b1->c1`` and ``b2->c2`` intersect?

    Path ``s = b * C + c`` goes from block ``b`` to cell ``c``.
    """
    n_c = cells.shape[0]
    src = np.repeat(blocks[:, :2], n_c, axis=0)
    dst = np.tile(cells[:, :2], (blocks.shape[0], 1))
    return segments_intersect(src[:, None], dst[:, None], src[None, :], dst[None, :], tol=tol)


def _any_conflict(table: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """``seg`` ``(..., n)`` path indices -> whether any of the ``n(n-1)/2`` pairs intersects."""
    out = np.zeros(seg.shape[:-1], dtype=bool)
    for a, b in itertools.combinations(range(seg.shape[-1]), 2):
        out |= table[seg[..., a], seg[..., b]]
    return out


def intersection_probability(
    blocks: Any,
    cells: Any,
    n_robots: int,
    exhaustive_limit: int = 2_000_000,
    rng: np.random.Generator | None = None,
    samples: int = 200_000,
    *,
    tol: float = GEOMETRY_TOL,
) -> IntersectionProbability:
    """The conflict probability of Sec. V-C by combinatorial enumeration.

    ``n_robots`` robots each take a distinct block among ``blocks`` ``(B, 3)`` to a distinct
    cell among ``cells`` ``(C, 3)`` along the straight xy segment block -> cell; every ordered
    choice is equally likely. The result is

    ``P = #{(b_1..b_n, c_1..c_n) : exists i<j, [b_i, c_i] meets [b_j, c_j]} / N``,
    ``N = B!/(B-n)! * C!/(C-n)!``

    with the intersection test of :func:`segments_intersect` (touching counts). When the number
    of ordered choices ``B!/(B-n)! * C!/(C-n)!`` (57 600 for two robots, 16 blocks, 16 cells) is
    at most ``exhaustive_limit`` every choice is enumerated; otherwise ``samples`` choices are
    drawn with ``rng`` (required then) and the standard error ``sqrt(p (1-p) / N)`` reported.
    The paper reports 28.4 % (two robots) and 61.2 % (three) on its own layout.
    """
    bl = as_points("blocks", blocks)
    ce = as_points("cells", cells)
    if bl.ndim != 2 or ce.ndim != 2:
        raise ConfigError("blocks/cells", (bl.shape, ce.shape), "must be shaped (B, 3), (C, 3)")
    n = check_int("n_robots", n_robots, minimum=1)
    if n > bl.shape[0]:
        raise ConfigError("n_robots", n_robots, f"must be <= the number of blocks {bl.shape[0]}")
    if n > ce.shape[0]:
        raise ConfigError("n_robots", n_robots, f"must be <= the number of cells {ce.shape[0]}")
    limit = check_int("exhaustive_limit", exhaustive_limit, minimum=0)
    n_b, n_c = bl.shape[0], ce.shape[0]
    count = math.perm(n_b, n) * math.perm(n_c, n)
    if n == 1:
        return IntersectionProbability(0.0, "exhaustive", 1, count, None, 0.0)
    table = _path_conflicts(bl, ce, tol)

    if count <= limit:
        bperm = np.array(list(itertools.permutations(range(n_b), n)), dtype=np.intp)
        cperm = np.array(list(itertools.permutations(range(n_c), n)), dtype=np.intp)
        chunk = max(1, 4_000_000 // (cperm.shape[0] * n))
        hits = 0
        for k in range(0, bperm.shape[0], chunk):
            seg = bperm[k:k + chunk, None, :] * n_c + cperm[None, :, :]
            hits += int(np.count_nonzero(_any_conflict(table, seg)))
        p = hits / count
        logger.debug("intersection_probability n=%d exhaustive over %d: %.6f", n, count, p)
        return IntersectionProbability(p, "exhaustive", n, count, None, 0.0)

    if not isinstance(rng, np.random.Generator):
        raise ConfigError("rng", rng, f"must be a numpy.random.Generator: {count} combinations "
                                      f"exceed exhaustive_limit={limit}, Monte Carlo is needed")
    n_s = check_int("samples", samples, minimum=1)
    hits = 0
    chunk = max(1, 2_000_000 // max(n_b, n_c))
    for k in range(0, n_s, chunk):
        m = min(chunk, n_s - k)
        # n distinct blocks / cells per sample: the first n of a uniform random permutation.
        b = np.argsort(rng.random((m, n_b)), axis=1)[:, :n]
        c = np.argsort(rng.random((m, n_c)), axis=1)[:, :n]
        hits += int(np.count_nonzero(_any_conflict(table, b * n_c + c)))
    p = hits / n_s
    se = math.sqrt(p * (1.0 - p) / n_s)
    logger.debug("intersection_probability n=%d monte-carlo %d samples: %.6f +- %.6f",
                 n, n_s, p, se)
    return IntersectionProbability(p, "monte-carlo", n, None, n_s, se)
