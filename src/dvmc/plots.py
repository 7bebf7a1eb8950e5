"""Figures of a run folder (the paper's Figs. 2, 5, 6 and 7) as PNG files, and a GIF of a run.

Every function takes a run folder written by :func:`dvmc.sim.write_outputs` (``summary.json``,
``timeseries.npz``, ``events.csv``) or a :class:`RunData` already loaded by :func:`load_run`, writes
one file and returns its :class:`~pathlib.Path` (by default inside the run folder). Figures are
drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas: no display, no pyplot state,
and the PNG is exactly ``size_px`` pixels (no tight bounding box).

=============================  ==============================================================
function                       figure
=============================  ==============================================================
:func:`plot_top_view`          the table from above: cells, blocks, bases, tool and wrist paths
:func:`plot_timeline`          tool x/y/z vs time, desired (dashed) and actual (solid), priority
                               (blue) and yielding (red) spans, placements (Fig. 6 left)
:func:`plot_stall`             ρ vs time with the threshold, stall detected / decided / resolved,
                               goal, avoidance and net force magnitudes (Fig. 6 bottom right)
:func:`plot_forces_at`         f_goal, f_avoid, f = f_goal + f_avoid at the tools (Fig. 6 top right)
:func:`plot_spring_profiles`   Gaussian avoidance spring profiles |F(r)| (Fig. 2)
:func:`animate_top_view`       GIF of the run from above
:func:`bar_chart`              grouped bars, mean ± std over trials, paper markers (Fig. 7)
=============================  ==============================================================

This module reads files; it imports numpy, matplotlib, the standard library and the
:mod:`dvmc.task` / :mod:`dvmc.errors` layers only (never the simulator).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from dvmc.components import GaussianSpring
from dvmc.errors import ConfigError, DvmcError, check_finite, check_int, check_positive
from dvmc.events import Event, EventKind, Origin, read_events
from dvmc.ids import AgentId
from dvmc.negotiation import RHO_THRESHOLD_N
from dvmc.task import Layout

__all__ = [
    "PAPER_SPRING_PROFILES",
    "RHO_THRESHOLD_N",
    "ForceSnapshot",
    "RunData",
    "SpringProfiles",
    "StallEvent",
    "Stat",
    "aggregate",
    "animate_top_view",
    "bar_chart",
    "bool_spans",
    "force_vectors_at",
    "frame_indices",
    "load_run",
    "make_run_figures",
    "plot_forces_at",
    "plot_spring_profiles",
    "plot_stall",
    "plot_timeline",
    "plot_top_view",
    "stall_events",
]

log = logging.getLogger(__name__)

#: Fig. 2's four human-avoidance spring profiles: name -> (f_max [N], σ [m]).
PAPER_SPRING_PROFILES: dict[str, tuple[float, float]] = {
    "Profile 1": (-40.0, 0.09),
    "Profile 2": (-60.0, 0.09),
    "Profile 3": (-40.0, 0.18),
    "Profile 4": (-60.0, 0.18),
}
_PROFILE_COLORS = ("#9e9e9e", "#8ec9ef", "#3b82c4", "#0b2f6b")  # gray, light/medium/dark blue

_DPI = 100
_WRIST = 0  # MediaPipe hand keypoint 0 is the wrist
_PRIORITY_COLOR = "tab:blue"
_YIELD_COLOR = "tab:red"
_HAND_COLORS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive")
_ROBOT_COLORS = ("tab:orange", "tab:green", "tab:cyan", "tab:gray", "tab:olive", "tab:pink")


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunData:
    """A run folder in memory: ``summary.json``, the ``timeseries.npz`` arrays, the events.

    ``path`` is the folder it came from (``None`` when built by hand); figures go there by default.
    """

    summary: dict[str, Any]
    series: dict[str, np.ndarray]
    events: list[Event] = field(default_factory=list)  # events.csv (dvmc.events)
    path: Path | None = None

    @property
    def t(self) -> np.ndarray:
        return self.series["t"]

    @property
    def robot_ids(self) -> list[Any]:
        return [_py(v) for v in self.series["robot_ids"]]

    @property
    def n_robots(self) -> int:
        return int(self.series["tool"].shape[1])

    def robot_label(self, r: int) -> str:
        return f"robot {self.robot_ids[r]}"

    def robot_index(self, robot: Any) -> int:
        """Index of a robot given its id (``1``, ``"1"``, ``"robot/1"``) or, failing that, index."""
        aid = AgentId.parse(robot)
        key = str(aid.num) if aid is not None and aid.is_robot else str(robot)
        for i, rid in enumerate(self.robot_ids):
            if str(rid) == key:
                return i
        if isinstance(robot, int | np.integer) and 0 <= int(robot) < self.n_robots:
            return int(robot)
        raise ConfigError("robot", robot, f"is not one of the robots {self.robot_ids}")

    def source_index(self, source: str) -> int | None:
        """Robot index of an event source ``robot/<id>``, ``None`` if it is not a robot."""
        aid = AgentId.parse(source)
        if aid is None or not aid.is_robot:
            return None
        try:
            return self.robot_index(source)
        except ConfigError:
            return None

    def force_group(self, name: str) -> int | None:
        names = [str(g) for g in self.series.get("force_groups", [])]
        return names.index(name) if name in names else None


def _py(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


def load_run(run_dir: str | Path) -> RunData:
    """Read a run folder. ``timeseries.npz`` is required; the summary and events are optional."""
    d = Path(run_dir)
    ts = d / "timeseries.npz"
    if not ts.is_file():
        raise DvmcError(f"{d} is not a run folder: {ts.name} is missing")
    with np.load(ts, allow_pickle=False) as z:
        series = {k: z[k] for k in z.files}
    for key in ("t", "tool"):
        if key not in series:
            raise DvmcError(f"{ts} has no {key!r} array")
    summary: dict[str, Any] = {}
    if (d / "summary.json").is_file():
        summary = json.loads((d / "summary.json").read_text())
    events = read_events(d / "events.csv") if (d / "events.csv").is_file() else []
    return RunData(summary=summary, series=series, events=events, path=d)


def _as_run(run: str | Path | RunData) -> RunData:
    return run if isinstance(run, RunData) else load_run(run)


def _out_path(out: str | Path | None, run: RunData, default_name: str) -> Path:
    if out is not None:
        return Path(out)
    if run.path is None:
        raise ConfigError("out", out, "must be given when the run has no folder")
    return run.path / default_name


# --------------------------------------------------------------------------------------------
# Figure helpers
# --------------------------------------------------------------------------------------------


def _check_size(size_px: Sequence[int]) -> tuple[int, int]:
    if len(size_px) != 2:
        raise ConfigError("size_px", size_px, "must be (width, height) in pixels")
    return (check_int("size_px[0]", size_px[0], minimum=16),
            check_int("size_px[1]", size_px[1], minimum=16))


def _figure(size_px: Sequence[int], dpi: int = _DPI, constrained: bool = True) -> Figure:
    w, h = _check_size(size_px)
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi,
                 layout="constrained" if constrained else None)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, out: Path, dpi: int = _DPI) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, format="png")
    log.debug("wrote %s", out)
    return out


def _robot_color(r: int) -> str:
    return _ROBOT_COLORS[r % len(_ROBOT_COLORS)]


def _text(s: Any) -> str:
    """Text safe for matplotlib (no accidental mathtext)."""
    return str(s).replace("$", r"\$")


def _outcome(summary: Mapping[str, Any]) -> str:
    placed, total = summary.get("blocks_placed"), summary.get("blocks_total")
    blocks = f"{placed}/{total} blocks placed" if total is not None else f"{placed} blocks placed"
    ct = summary.get("completion_time_s")
    if isinstance(ct, int | float) and math.isfinite(ct):
        done = f"completed in {ct:.1f} s"
    else:
        reason = summary.get("deadlock_reason")
        done = f"not completed ({reason})" if reason else "not completed"
    return _text(f"{done}, {blocks}")


def bool_spans(t: Any, mask: Any) -> list[tuple[float, float]]:
    """Time intervals ``(t_start, t_end)`` over which a sampled boolean is true.

    Sample ``i`` holds over ``[t[i], t[i+1])``, so a run of true samples ``i..j`` spans
    ``[t[i], t[j+1]]`` (``t[j]`` for the last sample).
    """
    tt = np.asarray(t, dtype=float)
    m = np.asarray(mask, dtype=bool)
    if tt.shape != m.shape or tt.ndim != 1:
        raise ConfigError("mask", m.shape, f"must have the shape of t {tt.shape}")
    if not m.any():
        return []
    edges = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # ends exclusive
    n = tt.size
    return [(float(tt[a]), float(tt[min(b, n - 1)])) for a, b in zip(starts, ends, strict=True)]


def _draw_table(ax: Any, layout: Layout, cells: np.ndarray | None = None) -> None:
    """The grid cells: ``cells`` (the run's recorded ``cell_centers``, every station of a line
    or grid) or the layout's."""
    cs = layout.grid.cell_size
    for c in (layout.cell_centers() if cells is None else cells):
        ax.add_patch(Rectangle((c[0] - cs / 2, c[1] - cs / 2), cs, cs, facecolor="#f2f2f2",
                               edgecolor="#9a9a9a", lw=0.8, zorder=0))


def _block_patches(ax: Any, pos: np.ndarray, size: float, filled: bool) -> list[Rectangle]:
    out = []
    for p in pos:
        rect = Rectangle((p[0] - size / 2, p[1] - size / 2), size, size, lw=1.2, zorder=3,
                         facecolor="#8b5a2b" if filled else "none",
                         edgecolor="#5c3a1a", alpha=0.85 if filled else 1.0)
        ax.add_patch(rect)
        out.append(rect)
    return out


def _hands(run: RunData) -> tuple[np.ndarray | None, list[str]]:
    hands = run.series.get("hands")
    if hands is None or hands.ndim != 4 or hands.shape[1] == 0:
        return None, []
    ids = run.series.get("human_ids")
    names = ([f"hand {_py(h)}" for h in ids] if ids is not None and len(ids) == hands.shape[1]
             else [f"hand {h + 1}" for h in range(hands.shape[1])])
    return hands, names


def _limits(*arrays: np.ndarray, margin: float = 0.05) -> tuple[float, float, float, float]:
    xy = np.concatenate([a.reshape(-1, a.shape[-1])[:, :2] for a in arrays if a.size])
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    lo, hi = xy.min(axis=0) - margin, xy.max(axis=0) + margin
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


# --------------------------------------------------------------------------------------------
# Top view
# --------------------------------------------------------------------------------------------


def plot_top_view(run_dir: str | Path | RunData, out: str | Path | None = None, *,
                  size_px: Sequence[int] | None = None, layout: Layout | None = None) -> Path:
    """The table from above (x right, y up, equal aspect).

    Grid cells (grey), blocks at the start (hollow) and end (filled) of the run, robot bases
    (``points[0, r, 0]``, squares), each robot's tool path in its colour (start ○, end ●), and the
    wrist path of every visible human hand (dashed). The title gives the completion time and the
    blocks placed from ``summary.json``. Default output: ``<run>/top_view.png``; default size
    1000 px wide and as tall as the drawn area's aspect needs (450 to 1000 px).
    """
    run = _as_run(run_dir)
    out_p = _out_path(out, run, "top_view.png")
    s = run.series
    lay = layout or Layout.paper_default()
    cells = (s["cell_centers"] if layout is None and "cell_centers" in s
             else lay.cell_centers())
    extent = [s["tool"], cells]
    extent += [s["block_pos"]] if "block_pos" in s else []
    extent += [s["points"][0, :, 0]] if "points" in s else []
    hands, names = _hands(run)
    if hands is not None:
        extent.append(hands[:, :, _WRIST])
    x0, x1, y0, y1 = _limits(*extent, margin=0.06)
    if size_px is None:
        size_px = (1000, int(np.clip(900 * (y1 - y0) / (x1 - x0) + 130, 450, 1000)))
    fig = _figure(size_px)
    ax = fig.add_subplot()
    _draw_table(ax, lay, cells)
    handles: list[Any] = [Patch(facecolor="#f2f2f2", edgecolor="#9a9a9a", label="grid cell")]
    if "block_pos" in s and s["block_pos"].shape[0]:
        _block_patches(ax, s["block_pos"][0], lay.block_size, filled=False)
        _block_patches(ax, s["block_pos"][-1], lay.block_size, filled=True)
        handles += [Patch(facecolor="none", edgecolor="#5c3a1a", label="block, initial"),
                    Patch(facecolor="#8b5a2b", edgecolor="#5c3a1a", label="block, final")]
    tool = s["tool"]
    for r in range(run.n_robots):
        c = _robot_color(r)
        (line,) = ax.plot(tool[:, r, 0], tool[:, r, 1], "-", color=c, lw=1.6,
                          label=f"{run.robot_label(r)} tool path")
        handles.append(line)
        ax.plot(tool[0, r, 0], tool[0, r, 1], "o", mfc="white", mec=c, ms=7, zorder=4)
        ax.plot(tool[-1, r, 0], tool[-1, r, 1], "o", color=c, ms=7, zorder=4)
        if "points" in s:
            base = s["points"][0, r, 0]
            ax.plot(base[0], base[1], "s", color=c, mec="black", ms=14, zorder=4)
            ax.annotate(run.robot_label(r), (base[0], base[1]), xytext=(0, 12),
                        textcoords="offset points", ha="center", fontsize=9)
    if "points" in s:
        handles.append(Line2D([], [], ls="", marker="s", color="gray", mec="black", ms=9,
                              label="robot base"))
    if hands is not None:
        for h, name in enumerate(names):
            wrist = hands[:, h, _WRIST]
            if not np.isfinite(wrist).any():
                continue
            (line,) = ax.plot(wrist[:, 0], wrist[:, 1], "--", lw=1.4,
                              color=_HAND_COLORS[h % len(_HAND_COLORS)], label=f"{name} wrist")
            handles.append(line)
    handles += [Line2D([], [], ls="", marker="o", mfc="white", mec="k", label="start"),
                Line2D([], [], ls="", marker="o", color="k", label="end")]
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.85)
    ax.set_title(f"Top view: {_outcome(run.summary)}")
    return _save(fig, out_p)


# --------------------------------------------------------------------------------------------
# Timeline (Fig. 6 left)
# --------------------------------------------------------------------------------------------


def _event_times(run: RunData, kind: EventKind,
                 origin: Origin = Origin.WORLD) -> list[tuple[float, int | None]]:
    return [(e.t, run.source_index(e.source)) for e in run.events if e.is_(kind, origin)]


def plot_timeline(run_dir: str | Path | RunData, out: str | Path | None = None, *,
                  size_px: Sequence[int] | None = None) -> Path:
    """Tool x, y, z against time, one row per robot (paper Fig. 6, trajectories).

    Dashed: the desired position (the moving goal ``tool_goal``); solid: the actual tool. Blue
    spans: the robot holds the priority; red spans: it yields to another's priority. Short black
    ticks at the bottom: the robot's ``placed`` events. Default output: ``<run>/timeline.png``;
    default size 1400 × (240 R + 110) px.
    """
    run = _as_run(run_dir)
    out_p = _out_path(out, run, "timeline.png")
    s = run.series
    R = run.n_robots
    fig = _figure(size_px or (1400, 240 * R + 110))
    axes = fig.subplots(R, 3, sharex=True, squeeze=False)
    t = s["t"]
    goal = s.get("tool_goal")
    pri = s.get("prioritised")
    yld = s.get("yielding")
    placed = _event_times(run, EventKind.PLACED)
    for r in range(R):
        c = _robot_color(r)
        pri_spans = bool_spans(t, pri[:, r]) if pri is not None else []
        yld_spans = bool_spans(t, yld[:, r]) if yld is not None else []
        ticks = [tp for tp, ri in placed if ri is None or ri == r]
        for k, axis in enumerate("xyz"):
            ax = axes[r, k]
            for a, b in pri_spans:
                ax.axvspan(a, b, color=_PRIORITY_COLOR, alpha=0.18, lw=0)
            for a, b in yld_spans:
                ax.axvspan(a, b, color=_YIELD_COLOR, alpha=0.18, lw=0)
            if goal is not None:
                ax.plot(t, goal[:, r, k], "--", color=c, lw=1.2)
            ax.plot(t, s["tool"][:, r, k], "-", color=c, lw=1.6)
            for tp in ticks:
                ax.axvline(tp, ymin=0.0, ymax=0.12, color="black", lw=1.5)
            ax.set_ylabel(f"{run.robot_label(r)}\n{axis} [m]" if k == 0 else f"{axis} [m]")
            ax.grid(True, lw=0.3, alpha=0.5)
    for k in range(3):
        axes[-1, k].set_xlabel("t [s]")
    handles = [Line2D([], [], ls="--", color="k", label="desired (moving goal)"),
               Line2D([], [], ls="-", color="k", label="actual tool"),
               Patch(color=_PRIORITY_COLOR, alpha=0.3, label="prioritised"),
               Patch(color=_YIELD_COLOR, alpha=0.3, label="yielding (non-prioritised)"),
               Line2D([], [], ls="", marker="|", ms=10, mew=1.5, color="k", label="placed")]
    fig.legend(handles=handles, loc="outside lower center", ncols=5, fontsize=9)
    fig.suptitle(f"Tool trajectories: {_outcome(run.summary)}", fontsize=11)
    return _save(fig, out_p)


# --------------------------------------------------------------------------------------------
# Stall detection and resolution (Fig. 6 bottom right)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StallEvent:
    """One stall: detected (ρ rose above the threshold and stayed there until the decision),
    decided (the ``agent_negotiation`` event) and resolved (decided + ``resolved_after_s``).

    Without negotiation events (negotiation off) a stall is an above-threshold run of ρ lasting at
    least ``min_stall_s``; ``decided_s`` and ``resolved_s`` are then ``None``.
    """

    detected_s: float
    decided_s: float | None
    resolved_s: float | None
    round: int | None = None
    participants: tuple[Any, ...] = ()
    winner: Any = None
    rule: str | None = None
    robots: tuple[int, ...] = ()  # robot indices whose ρ was above the threshold at the decision
    robot_detected_s: tuple[float, ...] = ()  # when each of ``robots`` crossed the threshold


def _run_start(rho_r: np.ndarray, k: int, threshold: float) -> int | None:
    """Start index of the above-threshold run containing sample ``k`` (``None`` if below)."""
    if k < 0 or not rho_r[k] >= threshold:
        return None
    below = np.flatnonzero(~(rho_r[: k + 1] >= threshold))
    return int(below[-1]) + 1 if below.size else 0


def stall_events(run_dir: str | Path | RunData, *, threshold: float = RHO_THRESHOLD_N,
                 min_stall_s: float = 0.5) -> list[StallEvent]:
    """The stalls of a run, from its ``agent_negotiation`` events and ρ (see :class:`StallEvent`).

    Every agent logs each negotiation; the copies are merged by ``(round, winner)`` with the
    earliest time and the earliest resolution.
    """
    run = _as_run(run_dir)
    thr = check_positive("threshold", threshold)
    t = run.t
    rho = run.series.get("rho")
    merged: dict[tuple[Any, Any], dict[str, Any]] = {}
    for e in run.events:
        if not e.is_(EventKind.NEGOTIATION, Origin.AGENT):
            continue
        d = e.info
        key = (d.get("round"), str(d.get("winner")))
        after = d.get("resolved_after_s")
        resolved = e.t + float(after) if isinstance(after, int | float) else None
        m = merged.get(key)
        if m is None:
            merged[key] = {"t": e.t, "resolved": resolved, "d": d}
        else:
            m["t"] = min(m["t"], e.t)
            if resolved is not None:
                m["resolved"] = resolved if m["resolved"] is None else min(m["resolved"], resolved)
    out: list[StallEvent] = []
    for m in sorted(merged.values(), key=lambda m: m["t"]):
        d, decided = m["d"], float(m["t"])
        parts = tuple(_py(p) for p in d.get("participants", []) or [])
        detected, robots, robot_t = decided, [], []
        if rho is not None and t.size:
            k = int(np.searchsorted(t, decided + 1e-9, side="right")) - 1
            idx = []
            for p in parts:
                try:
                    idx.append(run.robot_index(p))
                except ConfigError:
                    continue
            for r in idx or range(run.n_robots):
                j = _run_start(rho[:, r], k, thr)
                if j is not None:
                    robots.append(r)
                    robot_t.append(float(t[j]))
                    detected = min(detected, float(t[j]))
        rnd = d.get("round")
        out.append(StallEvent(detected_s=detected, decided_s=decided, resolved_s=m["resolved"],
                              round=int(rnd) if isinstance(rnd, int) else None,
                              participants=parts, winner=_py(d.get("winner")),
                              rule=d.get("rule"), robots=tuple(robots),
                              robot_detected_s=tuple(robot_t)))
    if merged or rho is None:
        return out
    for r in range(run.n_robots):
        for a, b in bool_spans(t, rho[:, r] >= thr):
            if b - a >= min_stall_s:
                out.append(StallEvent(detected_s=a, decided_s=None, resolved_s=None, robots=(r,),
                                      robot_detected_s=(a,)))
    out.sort(key=lambda e: e.detected_s)
    return out


def _force_parts(run: RunData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(f_goal, f_robot_avoidance, f_net)``, each ``(T, R, 3)``."""
    f = run.series["forces"]
    g = run.force_group("goal")
    ra = run.force_group("robot_avoidance")
    goal = f[:, :, g] if g is not None else f[:, :, 0]
    avoid = f[:, :, ra] if ra is not None else f.sum(axis=2) - goal
    return goal, avoid, f.sum(axis=2)


def plot_stall(run_dir: str | Path | RunData, out: str | Path | None = None,
               robot: Any = None, *, threshold: float = RHO_THRESHOLD_N,
               size_px: Sequence[int] | None = None) -> Path:
    """The stall metric ρ (paper eq. 5) against time, and the forces behind it.

    Top: ρ per robot, the threshold (dashed, 4 N by default), for every stall of
    :func:`stall_events` a ▼ where each stalled robot's ρ crossed the threshold, a grey dashed
    line at the negotiation decision and a green dotted line at resolution (the span between
    shaded green). Below, per robot: the
    magnitudes of the goal force, the robot-avoidance force and the net force ``Σ f_i``.
    ``robot`` (an id or index) restricts the figure to one robot. Default output:
    ``<run>/stall.png`` (``stall_<id>.png`` for one robot).
    """
    run = _as_run(run_dir)
    sel = [run.robot_index(robot)] if robot is not None else list(range(run.n_robots))
    name = "stall.png" if robot is None else f"stall_{run.robot_ids[sel[0]]}.png"
    out_p = _out_path(out, run, name)
    t = run.t
    rho = run.series["rho"]
    events = stall_events(run, threshold=threshold)
    fig = _figure(size_px or (1200, 300 + 220 * len(sel)))
    axes = fig.subplots(1 + len(sel), 1, sharex=True, squeeze=False,
                        height_ratios=[1.4] + [1.0] * len(sel))[:, 0]
    ax = axes[0]
    for r in sel:
        ax.plot(t, rho[:, r], color=_robot_color(r), lw=1.5, label=f"ρ {run.robot_label(r)}")
    ax.axhline(threshold, color="black", ls="--", lw=1.0, label=f"threshold {threshold:g} N")
    labelled: set[str] = set()

    def once(name: str) -> str | None:
        if name in labelled:
            return None
        labelled.add(name)
        return name

    for ev in events:
        for r, t_det in zip(ev.robots, ev.robot_detected_s, strict=True):
            if r not in sel:
                continue
            k = int(np.clip(np.searchsorted(t, t_det), 0, t.size - 1))
            ax.plot(t_det, rho[k, r], "v", color=_robot_color(r), mec="black", ms=8, zorder=5,
                    label=once("stall detected"))
        for a in axes:
            if ev.decided_s is not None:
                a.axvline(ev.decided_s, color="0.4", ls="--", lw=1.0,
                          label=once("priority decided") if a is ax else None)
            if ev.resolved_s is not None:
                a.axvline(ev.resolved_s, color="tab:green", ls=":", lw=1.6,
                          label=once("resolved") if a is ax else None)
                if ev.decided_s is not None:
                    a.axvspan(ev.decided_s, ev.resolved_s, color="tab:green", alpha=0.08, lw=0)
    ax.set_ylabel("ρ [N]")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="upper left", fontsize=8, ncols=2)
    ax.set_title(f"Stall metric and forces: {len(events)} stalls, {_outcome(run.summary)}",
                 fontsize=11)
    if "forces" in run.series:
        goal, avoid, net = _force_parts(run)
        for a, r in zip(axes[1:], sel, strict=True):
            a.plot(t, np.linalg.norm(goal[:, r], axis=-1), color="tab:green", lw=1.3,
                   label="|f_goal|")
            a.plot(t, np.linalg.norm(avoid[:, r], axis=-1), color="tab:orange", lw=1.3,
                   label="|f_avoid| (robots)")
            a.plot(t, np.linalg.norm(net[:, r], axis=-1), color="black", lw=1.3, label="|f| net")
            a.set_ylabel(f"{run.robot_label(r)}\nforce [N]")
            a.grid(True, lw=0.3, alpha=0.5)
            a.legend(loc="upper left", fontsize=8, ncols=3)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, out_p)


# --------------------------------------------------------------------------------------------
# Forces at one instant (Fig. 6 top right)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ForceSnapshot:
    """The forces on each robot at sample ``index`` (time ``t``), each ``(R, 3)`` [N]:
    ``goal`` (goal spring), ``avoid`` (every other group summed), ``net = goal + avoid``;
    ``tool`` (R, 3) and ``points`` (R, 12, 3) or ``None`` are the positions [m]."""

    t: float
    index: int
    tool: np.ndarray
    goal: np.ndarray
    avoid: np.ndarray
    net: np.ndarray
    points: np.ndarray | None


def force_vectors_at(run_dir: str | Path | RunData, t: float) -> ForceSnapshot:
    """The forces at the logged sample nearest to time ``t``."""
    run = _as_run(run_dir)
    tq = check_finite("t", t)
    ts = run.t
    if "forces" not in run.series or ts.size == 0:
        raise DvmcError("the run has no forces logged")
    i = int(np.argmin(np.abs(ts - tq)))
    f = run.series["forces"][i]
    g = run.force_group("goal")
    g = 0 if g is None else g
    goal = f[:, g]
    avoid = f.sum(axis=1) - goal
    pts = run.series["points"][i] if "points" in run.series else None
    return ForceSnapshot(t=float(ts[i]), index=i, tool=run.series["tool"][i], goal=goal,
                         avoid=avoid, net=goal + avoid, points=pts)


def plot_forces_at(run_dir: str | Path | RunData, t: float, out: str | Path | None = None, *,
                   size_px: Sequence[int] = (1300, 650), arrow_m: float = 0.15) -> Path:
    """Arrows of ``f_goal`` (green), ``f_avoid`` (orange, the sum of every non-goal group) and
    ``f = f_goal + f_avoid`` (black) drawn at each tool, at the sample nearest ``t``, seen from
    above (x–y) and from the side (x–z); robot bodies in light colour. The largest force is drawn
    ``arrow_m`` long. Default output: ``<run>/forces_<t>s.png``.
    """
    run = _as_run(run_dir)
    snap = force_vectors_at(run, t)
    out_p = _out_path(out, run, f"forces_{snap.t:.2f}s.png")
    arrow = check_positive("arrow_m", arrow_m)
    fmax = max(float(np.max(np.linalg.norm(np.stack([snap.goal, snap.avoid, snap.net]),
                                            axis=-1))), 1e-9)
    scale = arrow / fmax  # metres per newton
    fig = _figure(size_px)
    axes = fig.subplots(1, 2)
    styles = (("f_goal", snap.goal, "tab:green"), ("f_avoid", snap.avoid, "tab:orange"),
              ("f = f_goal + f_avoid", snap.net, "black"))
    for ax, (i, j), labels in zip(axes, ((0, 1), (0, 2)), (("x", "y"), ("x", "z")), strict=True):
        for r in range(run.n_robots):
            c = _robot_color(r)
            if snap.points is not None:
                p = snap.points[r]
                ax.plot(p[:, i], p[:, j], "-o", color=c, alpha=0.45, ms=3, lw=2)
            ax.plot(snap.tool[r, i], snap.tool[r, j], "o", color=c, mec="black", ms=8, zorder=5)
            ax.annotate(run.robot_label(r), (snap.tool[r, i], snap.tool[r, j]),
                        xytext=(6, -12), textcoords="offset points", fontsize=8)
            for _, vec, col in styles:
                ax.quiver(snap.tool[r, i], snap.tool[r, j], vec[r, i] * scale, vec[r, j] * scale,
                          angles="xy", scale_units="xy", scale=1.0, color=col, width=0.006,
                          zorder=6)
        # Zoom on the tools and arrow tips; the bodies are context and may run off the axes.
        tips = [snap.tool + v * scale for _, v, _ in styles]
        stack = np.concatenate([a.reshape(-1, 3) for a in [snap.tool, *tips]])
        stack = stack[np.all(np.isfinite(stack), axis=1)]
        lo, hi = stack.min(axis=0), stack.max(axis=0)
        mid, half = 0.5 * (lo + hi), 0.5 * max(hi[i] - lo[i], hi[j] - lo[j]) + 0.06
        ax.set_xlim(mid[i] - half, mid[i] + half)
        ax.set_ylim(mid[j] - half, mid[j] + half)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"{labels[0]} [m]")
        ax.set_ylabel(f"{labels[1]} [m]")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.set_title("top view (x–y)" if j == 1 else "side view (x–z)", fontsize=10)
    handles = [Line2D([], [], color=col, lw=2.5, label=name) for name, _, col in styles]
    mags = "\n".join(
        f"{run.robot_label(r)}: |f_goal| {np.linalg.norm(snap.goal[r]):.1f} N, "
        f"|f_avoid| {np.linalg.norm(snap.avoid[r]):.1f} N, |f| {np.linalg.norm(snap.net[r]):.1f} N"
        for r in range(run.n_robots))
    axes[0].text(0.02, 0.02, mags, transform=axes[0].transAxes, fontsize=8, va="bottom",
                 bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=9)
    fig.suptitle(f"Forces at t = {snap.t:.2f} s (arrow {arrow * 100:.0f} cm = {fmax:.1f} N)",
                 fontsize=11)
    return _save(fig, out_p)


# --------------------------------------------------------------------------------------------
# Spring profiles (Fig. 2)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SpringProfiles:
    """What :func:`plot_spring_profiles` drew: ``r`` [m], ``magnitude[name] = |F(r)|`` [N] and
    each curve's sampled peak ``peak[name] = (r_peak, |F|_peak)``. ``os.fspath`` gives the PNG."""

    path: Path
    r: np.ndarray
    magnitude: dict[str, np.ndarray]
    peak: dict[str, tuple[float, float]]

    def __fspath__(self) -> str:
        return str(self.path)


def plot_spring_profiles(springs: Mapping[str, tuple[float, float]] | None, out: str | Path, *,
                         r_max: float | None = None, n: int = 600,
                         size_px: Sequence[int] = (900, 560)) -> SpringProfiles:
    """Force magnitude ``|F(r)|`` against distance for each ``name -> (f_max, σ)`` (paper Fig. 2;
    ``None`` draws :data:`PAPER_SPRING_PROFILES`), with the peak ``(σ, |f_max|)`` marked. Each
    curve is :meth:`dvmc.components.GaussianSpring.magnitude` of ``GaussianSpring(f_max=,
    sigma=)`` (eq. 3), the same class the controller's springs are.

    ``r`` runs over ``[0, r_max]`` (default ``4 max σ``) in ``n`` samples plus every σ exactly, so
    the sampled maximum lies at σ. Returns the path and the curve data (:class:`SpringProfiles`).
    """
    specs = dict(PAPER_SPRING_PROFILES if springs is None else springs)
    if not specs:
        raise ConfigError("springs", springs, "must name at least one profile")
    sigmas = [check_positive(f"springs[{k!r}].sigma", v[1]) for k, v in specs.items()]
    rm = check_positive("r_max", r_max) if r_max is not None else 4.0 * max(sigmas)
    n = check_int("n", n, minimum=2)
    r = np.union1d(np.linspace(0.0, rm, n), [s for s in sigmas if s <= rm])
    fig = _figure(size_px)
    ax = fig.add_subplot()
    mags: dict[str, np.ndarray] = {}
    peaks: dict[str, tuple[float, float]] = {}
    for i, (name, (fm, sg)) in enumerate(specs.items()):
        c = _PROFILE_COLORS[i] if springs is None and i < len(_PROFILE_COLORS) else f"C{i}"
        mag = np.abs(GaussianSpring(f_max=check_finite(f"springs[{name!r}].f_max", fm),
                                    sigma=sg).magnitude(r))
        mags[name] = mag
        j = int(np.argmax(mag))
        peaks[name] = (float(r[j]), float(mag[j]))
        ax.plot(r, mag, color=c, lw=2.2,
                label=_text(f"{name}: f_max = {fm:g} N, σ = {sg:g} m"))
        ax.plot([sg], [abs(fm)], "o", color=c, mec="black", ms=7, zorder=5)
        ax.vlines(sg, 0, abs(fm), colors=c, linestyles=":", lw=1)
    ax.set_xlim(0, rm)
    ax.set_ylim(0, 1.12 * max(p[1] for p in peaks.values()))
    ax.set_xlabel("distance r [m]")
    ax.set_ylabel("|F(r)| [N]")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=9)
    ax.set_title("Gaussian avoidance springs  |F(r)| = |k| r exp(−r²/2σ²), peak |f_max| at r = σ",
                 fontsize=10)
    path = _save(fig, Path(out))
    return SpringProfiles(path=path, r=r, magnitude=mags, peak=peaks)


# --------------------------------------------------------------------------------------------
# Animation
# --------------------------------------------------------------------------------------------


def frame_indices(n_samples: int, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` sample indices spread evenly over ``n_samples``, first and last
    included, strictly increasing."""
    n = check_int("n_samples", n_samples, minimum=1)
    m = check_int("max_frames", max_frames, minimum=1)
    if n <= m:
        return np.arange(n)
    if m == 1:
        return np.array([n - 1])
    return np.unique(np.round(np.linspace(0, n - 1, m)).astype(int))


def animate_top_view(run_dir: str | Path | RunData, out: str | Path | None = None,
                     fps: int = 10, max_frames: int = 150, *,
                     size_px: Sequence[int] | None = None, layout: Layout | None = None) -> Path:
    """A GIF of the run from above: grid, blocks, each robot's 12 body points as a polyline with
    its tool and recent tool trail, hand keypoints, and the time. ``max_frames`` samples spread
    over the run (:func:`frame_indices`) at ``fps`` frames per second. Default output:
    ``<run>/top_view.gif``; default size 640 px wide, as tall as the aspect needs (320 to 640).
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    run = _as_run(run_dir)
    out_p = _out_path(out, run, "top_view.gif")
    fps = check_int("fps", fps, minimum=1)
    s = run.series
    lay = layout or Layout.paper_default()
    idx = frame_indices(s["t"].size, max_frames)
    pts = s.get("points")
    tool = s["tool"]
    blocks = s.get("block_pos")
    hands, names = _hands(run)
    extent = [tool[idx]] + ([pts[idx]] if pts is not None else [])
    extent += [blocks[idx]] if blocks is not None else []
    if hands is not None:
        extent.append(hands[idx])
    x0, x1, y0, y1 = _limits(*extent, margin=0.05)
    if size_px is None:
        size_px = (640, 2 * int(np.clip(0.8 * 320 * (y1 - y0) / (x1 - x0) + 40, 160, 320)))
    dpi = 80
    fig = _figure(size_px, dpi=dpi, constrained=False)
    ax = fig.add_axes((0.1, 0.1, 0.87, 0.82))
    _draw_table(ax, lay, s["cell_centers"] if layout is None and "cell_centers" in s else None)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.locator_params(nbins=5)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    bodies, tools, trails = [], [], []
    for r in range(run.n_robots):
        c = _robot_color(r)
        bodies.append(ax.plot([], [], "-o", color=c, lw=2.5, ms=3, alpha=0.8, zorder=4)[0])
        tools.append(ax.plot([], [], "o", color=c, mec="black", ms=7, zorder=6)[0])
        trails.append(ax.plot([], [], "-", color=c, lw=1, alpha=0.6, zorder=2)[0])
    rects = (_block_patches(ax, blocks[0], lay.block_size, filled=True)
             if blocks is not None else [])
    hand_art = []
    if hands is not None:
        for h in range(len(names)):
            hand_art.append(ax.plot([], [], ".", color=_HAND_COLORS[h % len(_HAND_COLORS)],
                                    ms=5, zorder=7)[0])
    stamp = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9,
                    bbox={"facecolor": "white", "alpha": 0.7, "lw": 0})
    title = _outcome(run.summary)
    ax.set_title(title, fontsize=8)
    trail_len = max(1, int(round(2.0 / max(float(np.median(np.diff(s["t"]))), 1e-6))))
    if s["t"].size < 2:
        trail_len = 1

    def update(f: int) -> list[Any]:
        k = int(idx[f])
        for r in range(run.n_robots):
            if pts is not None:
                bodies[r].set_data(pts[k, r, :, 0], pts[k, r, :, 1])
            tools[r].set_data([tool[k, r, 0]], [tool[k, r, 1]])
            a = max(0, k - trail_len)
            trails[r].set_data(tool[a : k + 1, r, 0], tool[a : k + 1, r, 1])
        if blocks is not None:
            for rect, p in zip(rects, blocks[k], strict=True):
                rect.set_xy((p[0] - lay.block_size / 2, p[1] - lay.block_size / 2))
        for h, art in enumerate(hand_art):
            kp = hands[k, h]
            kp = kp[np.all(np.isfinite(kp), axis=1)]
            art.set_data(kp[:, 0], kp[:, 1])
        stamp.set_text(f"t = {s['t'][k]:6.2f} s")
        return [*bodies, *tools, *trails, *rects, *hand_art, stamp]

    # The writer redraws the figure for every frame it grabs; the animation's own idle redraw
    # after each update would draw it a second time, so it is disabled on this private canvas.
    fig.canvas.draw_idle = lambda *args, **kwargs: None  # type: ignore[method-assign]
    anim = FuncAnimation(fig, update, frames=len(idx), blit=False, cache_frame_data=False)
    out_p.parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(out_p), writer=PillowWriter(fps=fps), dpi=dpi)
    log.debug("wrote %s (%d frames)", out_p, len(idx))
    return out_p


# --------------------------------------------------------------------------------------------
# Bar charts (Fig. 7)
# --------------------------------------------------------------------------------------------


class Stat(NamedTuple):
    """Mean, sample standard deviation (``ddof = 1``; 0 for one trial) and trial count."""

    mean: float
    std: float
    n: int


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def aggregate(rows: Iterable[Mapping[str, Any]], x: str, ys: Sequence[str]
              ) -> dict[Any, dict[str, Stat]]:
    """Group ``rows`` by ``row[x]`` and summarise each ``y`` over the group (:class:`Stat`).

    Missing, non-numeric and non-finite values are skipped (``n`` counts the rest; a group with
    none gets ``Stat(nan, nan, 0)``). Groups keep first-seen order, or numeric order when every
    ``x`` value is a number.
    """
    groups: dict[Any, list[Mapping[str, Any]]] = {}
    for row in rows:
        if x not in row:
            raise ConfigError(f"rows[].{x}", dict(row), f"has no {x!r} field")
        groups.setdefault(row[x], []).append(row)
    keys = list(groups)
    if keys and all(_number(k) is not None for k in keys):
        keys.sort(key=float)
    out: dict[Any, dict[str, Stat]] = {}
    for k in keys:
        out[k] = {}
        for y in ys:
            vals = np.array([v for row in groups[k] if (v := _number(row.get(y))) is not None])
            if vals.size == 0:
                out[k][y] = Stat(math.nan, math.nan, 0)
            else:
                std = float(np.std(vals, ddof=1)) if vals.size > 1 else 0.0
                out[k][y] = Stat(float(np.mean(vals)), std, int(vals.size))
    return out


def _paper_value(paper: Mapping[Any, Any], key: Any, y: str) -> tuple[float, float] | None:
    entry = paper.get(key, paper.get(str(key)))
    if not isinstance(entry, Mapping) or y not in entry:
        return None
    v = entry[y]
    if isinstance(v, Sequence) and not isinstance(v, str) and len(v) == 2:
        m, sd = _number(v[0]), _number(v[1])
        return (m, sd or 0.0) if m is not None else None
    m = _number(v)
    return (m, 0.0) if m is not None else None


def _bars(ax: Any, keys: list[Any], stats: Mapping[Any, Mapping[str, Stat]], ys: Sequence[str],
          colors: Sequence[str], paper: Mapping[Any, Any] | None,
          labels: Mapping[str, str]) -> None:
    width = 0.8 / len(ys)
    xs = np.arange(len(keys), dtype=float)
    paper_drawn = False
    for j, y in enumerate(ys):
        pos = xs - 0.4 + width * (j + 0.5)
        means = np.array([stats[k][y].mean for k in keys])
        stds = np.array([stats[k][y].std for k in keys])
        ax.bar(pos, np.nan_to_num(means), width=width * 0.92, yerr=np.nan_to_num(stds),
               capsize=3, color=colors[j], label=_text(labels.get(y, y)), error_kw={"lw": 1})
        for p, k in zip(pos, keys, strict=True):
            ref = _paper_value(paper, k, y) if paper else None
            if ref is None:
                continue
            ax.errorbar([p], [ref[0]], yerr=[ref[1]] if ref[1] else None, fmt="D",
                        color="black", ms=6, capsize=3, zorder=5,
                        label=None if paper_drawn else "paper")
            paper_drawn = True
    ax.set_xticks(xs, [_text(k) for k in keys])
    ax.grid(True, axis="y", lw=0.3, alpha=0.6)


def bar_chart(rows: Sequence[Mapping[str, Any]], x: str, ys: Sequence[str], out: str | Path,
              paper: Mapping[Any, Mapping[str, Any]] | None = None, *,
              labels: Mapping[str, str] | None = None, ylabel: str | None = None,
              title: str | None = None, panels: bool = False,
              size_px: Sequence[int] = (1000, 600)) -> Path:
    """Grouped bars (paper Fig. 7): one group per value of ``x``, one bar per metric in ``ys``,
    height the mean over the trials of the group with a ± std error bar (:func:`aggregate`).

    ``paper`` maps an ``x`` value (or its string) to ``{y: value}`` or ``{y: (mean, std)}``; each
    reference is drawn as a black diamond (with its std) on the matching bar. ``labels`` renames
    the metrics. ``panels=True`` gives every metric its own panel (and y axis), for metrics in
    different units.
    """
    if not ys:
        raise ConfigError("ys", ys, "must name at least one metric")
    stats = aggregate(rows, x, ys)
    if not stats:
        raise ConfigError("rows", rows, "must hold at least one row")
    keys = list(stats)
    names = dict(labels or {})
    fig = _figure(size_px)
    colors = [f"C{j}" for j in range(len(ys))]
    if panels:
        axes = fig.subplots(1, len(ys), squeeze=False)[0]
        for j, (ax, y) in enumerate(zip(axes, ys, strict=True)):
            _bars(ax, keys, stats, [y], [colors[j]], paper, names)
            ax.set_ylabel(_text(names.get(y, y)))
            ax.set_xlabel(_text(x))
            if ax.get_legend_handles_labels()[1].count("paper"):
                ax.legend(fontsize=8)
    else:
        axes = [fig.add_subplot()]
        _bars(axes[0], keys, stats, ys, colors, paper, names)
        axes[0].set_xlabel(_text(x))
        if ylabel:
            axes[0].set_ylabel(_text(ylabel))
        axes[0].legend(fontsize=9)
    n_trials = sorted({st.n for per in stats.values() for st in per.values()})
    fig.suptitle(_text(title) if title else
                 f"mean ± std over trials (n = {', '.join(map(str, n_trials))})", fontsize=11)
    return _save(fig, Path(out))


# --------------------------------------------------------------------------------------------
# The standard figure set of a run
# --------------------------------------------------------------------------------------------


def make_run_figures(run_dir: str | Path | RunData, *, animate: bool = False,
                     threshold: float = RHO_THRESHOLD_N) -> list[Path]:
    """Write a run's standard figures into its folder and return their paths: ``top_view.png``,
    ``timeline.png``, ``stall.png``, ``forces_<t>s.png`` (at the first stall's detection, else at
    the sample of largest total ρ) and, if ``animate``, ``top_view.gif``."""
    run = _as_run(run_dir)
    paths = [plot_top_view(run), plot_timeline(run)]
    if "rho" in run.series:
        paths.append(plot_stall(run, threshold=threshold))
    if "forces" in run.series and run.t.size:
        stalls = stall_events(run, threshold=threshold)
        if stalls:
            t_f = stalls[0].detected_s
        elif "rho" in run.series:
            t_f = float(run.t[int(np.argmax(run.series["rho"].sum(axis=1)))])
        else:
            t_f = float(run.t[-1])
        paths.append(plot_forces_at(run, t_f))
    if animate:
        paths.append(animate_top_view(run))
    return paths
