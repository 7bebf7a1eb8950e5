"""Workcells of many stations: the paper's table, a long line of tables, a grid of lines.

A **station** is the paper's two-robot cell (Section IV, Fig. 4 with robots 1-2): one 4 × 4 grid
of 6 cm cells and its 16 blocks on the square ring 0.19 m around it
(:meth:`~dvmc.task.layout.Layout.paper_default`), and up to two robots facing each other across
it, each base :data:`BASE_OFFSET_M` (0.5 m) from the grid centre. Layouts (``kind``):

* ``"table"`` — the paper's table, one station, robots 1-4 at the places of Fig. 4 (1-2 across x,
  3-4 on the remaining sides). Holds 1-4 robots.
* ``"line"`` — a long table along x: stations ``k = 0 … S-1`` with grid centres
  ``c_k = c + ((k − (S−1)/2)·p, 0, 0)`` (``p = pitch_m``, default :data:`LINE_PITCH_M` 0.5 m,
  centred on ``c = grid_center``). Station ``k`` has robot ``2k+1`` on the −y side
  (base ``c_k − 0.5·ŷ``, facing +y) and robot ``2k+2`` on the +y side (base ``c_k + 0.5·ŷ``,
  facing −y); ``S = ⌈N/2⌉``, so with an odd ``N`` the last station's +y place is free. With
  ``p = 0.5 m`` two robots on one side stand 0.5 m apart and a robot's base is 0.71 m from the
  neighbouring grid centre: arms reach into the neighbours' space (a UR5 reaches ~0.85 m).
* ``"grid"`` — such lines in two dimensions: ``R`` rows of ``C`` stations (``C = columns``,
  default ``⌈√(2S)⌉``; ``R = ⌈S/C⌉``), station ``(i, j)`` (column ``i``, row ``j``, numbered
  ``k = j·C + i``) at ``c + ((i − (C−1)/2)·p, (j − (R−1)/2)·q, 0)`` with ``q = row_pitch_m``
  (default :data:`ROW_PITCH_M` 1.4 m: the +y robot of row ``j`` and the −y robot of row ``j+1``
  stand back to back 0.4 m apart). Robots ``2k+1`` / ``2k+2`` as on the line.

Global numbering: station ``k``'s grid is grid ``k`` of the layout and its cells are
``16k … 16k+15`` (row-major inside the grid, :class:`~dvmc.task.layout.Grid`); the blocks of its
ring are ``16k … 16k+15`` in the paper's order (0-3 on its −y side, 4-7 on +x, 8-11 on +y, 12-15
on −x).

**Transfers between neighbours** (the rule): the four blocks lying between two neighbouring
stations of one row are exchanged — station ``k``'s +x blocks (ring ids 4-7) are placed into
station ``k+1``'s grid, and station ``k+1``'s −x blocks (ring ids 12-15) into station ``k``'s grid.
So every grid still receives 16 blocks; an inner station fills its grid from 8 of its own blocks
and 4 from each neighbour, and its robots reach into the neighbours' space to take them while the
neighbours work there. Stations in different rows of the ``grid`` layout exchange nothing.

The task of each station is split among the agents working there (the robots of the station and
the humans standing nearest its grid) by the scenario's rule (:func:`~dvmc.task.assignment.assign`
on the station's grid and its 16 task blocks: A, B or checkerboard); an agent fills only cells of
its own station, centre outward (:func:`~dvmc.task.order.placement_order` on its grid). For the
``table`` kind this is exactly the paper's task.

Impossible layouts raise :class:`~dvmc.errors.ConfigError` naming the field: more robots than
the kind holds (``table``: 4; ``line``/``grid``: :data:`MAX_ROBOTS` 64), a pitch at which the
blocks of two stations would overlap or two robots stand closer than 0.3 m, ``columns`` < 1.

This module is part of the task layer: numpy and :mod:`dvmc.task` only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from dvmc.errors import ConfigError, as_vector, check_finite, check_int
from dvmc.task.assignment import Assignment, assign
from dvmc.task.layout import Grid, Layout
from dvmc.task.order import placement_order

KINDS = ("table", "line", "grid")
MAX_ROBOTS = 64
TABLE_MAX_ROBOTS = 4
BASE_OFFSET_M = 0.5
"""Distance (xy) of a station robot's base from its grid centre [m] (the paper's Fig. 4)."""
LINE_PITCH_M = 0.5
"""Default distance between neighbouring station centres along a line [m]."""
ROW_PITCH_M = 1.4
"""Default distance between the rows of the ``grid`` layout [m]."""
MIN_PITCH_M = 0.45
"""Smallest ``pitch_m``: the block rings of two neighbours (0.205 m each side) stay 4 cm apart."""
MAX_PITCH_M = 2.0
MIN_ROW_PITCH_M = 1.3
"""Smallest ``row_pitch_m``: back-to-back robots of two rows stay 0.3 m apart."""
MAX_ROW_PITCH_M = 4.0
#: ring ids (paper order) of a station's blocks on its +x side and on its −x side
PLUS_X_BLOCKS = (4, 5, 6, 7)
MINUS_X_BLOCKS = (12, 13, 14, 15)
#: the paper's places of robots 1-4 around one table: (unit direction of the base from the grid
#: centre, yaw) — facing the grid centre (Fig. 4)
TABLE_PLACES = (((-1.0, 0.0), 0.0), ((1.0, 0.0), math.pi),
                ((0.0, -1.0), math.pi / 2), ((0.0, 1.0), -math.pi / 2))


@dataclass(frozen=True)
class Station:
    """One grid of a workcell and the blocks that fill it.

    ``index``: the grid's index in the layout; ``row``/``column``: its place in the ``grid``
    layout (row 0 on a line); ``cells``: its global cell ids; ``blocks``: the global ids of the 16
    blocks placed into it (its own ring minus the ones it gives to its neighbours, plus theirs).
    """

    index: int
    row: int
    column: int
    grid: Grid
    cells: tuple[int, ...]
    blocks: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class Workcell:
    """A layout of stations (module docstring) and the places of its robots.

    ``robot_places[i]`` is ``(base (3,), yaw)`` of robot ``i + 1`` (two per station, so with an
    odd number of robots the last place is free). Build with :meth:`table`,
    :meth:`line`, :meth:`grid` or :func:`build_workcell`.
    """

    kind: str
    layout: Layout
    stations: tuple[Station, ...]
    robot_places: tuple[tuple[tuple[float, float, float], float], ...]
    pitch_m: float = LINE_PITCH_M
    row_pitch_m: float = ROW_PITCH_M
    columns: int = 1

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def table(cls, layout: Layout | None = None) -> Workcell:
        """The paper's table (one station; the given ``layout`` or the paper's default): every
        cell and every block belongs to it, ids unchanged; robots 1-4 at Fig. 4's places."""
        lay = layout if layout is not None else Layout.paper_default()
        if not isinstance(lay, Layout):
            raise ConfigError("layout", lay, "must be a Layout")
        g = lay.grid
        places = tuple(((g.center[0] + BASE_OFFSET_M * u[0], g.center[1] + BASE_OFFSET_M * u[1],
                         g.center[2]), yaw) for u, yaw in TABLE_PLACES)
        st = Station(0, 0, 0, g, tuple(range(lay.n_cells)), tuple(range(lay.n_blocks)))
        return cls("table", lay, (st,), places, columns=1)

    @classmethod
    def line(cls, n_robots: int, pitch_m: float = LINE_PITCH_M,
             center: Any = (0.0, 0.0, 0.0)) -> Workcell:
        """``⌈n_robots/2⌉`` stations in one row (module docstring)."""
        n = _robots(n_robots, "line")
        return cls._rows("line", n, _stations_for(n), pitch_m, ROW_PITCH_M, center)

    @classmethod
    def grid(cls, n_robots: int, columns: int | None = None, pitch_m: float = LINE_PITCH_M,
             row_pitch_m: float = ROW_PITCH_M, center: Any = (0.0, 0.0, 0.0)) -> Workcell:
        """Rows of ``columns`` stations (default ``⌈√(2S)⌉`` for ``S = ⌈n_robots/2⌉``)."""
        n = _robots(n_robots, "grid")
        s = _stations_for(n)
        cols = (max(1, math.ceil(math.sqrt(2 * s))) if columns is None
                else check_int("layout.columns", columns, minimum=1))
        return cls._rows("grid", n, min(cols, s), pitch_m, row_pitch_m, center)

    @classmethod
    def _rows(cls, kind: str, n: int, columns: int, pitch_m: float, row_pitch_m: float,
              center: Any) -> Workcell:
        p = _in("layout.pitch_m", pitch_m, MIN_PITCH_M, MAX_PITCH_M)
        q = _in("layout.row_pitch_m", row_pitch_m, MIN_ROW_PITCH_M, MAX_ROW_PITCH_M)
        c = as_vector("layout.grid_center", center, 3)
        s = _stations_for(n)
        rows = math.ceil(s / columns)
        grids: list[Grid] = []
        rings: list[np.ndarray] = []
        where: list[tuple[int, int]] = []
        for k in range(s):
            j, i = divmod(k, columns)
            gc = (float(c[0] + (i - (columns - 1) / 2) * p),
                  float(c[1] + (j - (rows - 1) / 2) * q), float(c[2]))
            one = Layout.paper_default(center=gc)
            grids.append(one.grid)
            rings.append(np.array(one.blocks))
            where.append((j, i))
        try:
            layout = Layout(grids[0], np.concatenate(rings), 0.03, tuple(grids[1:]))
        except ConfigError as exc:   # cannot happen within the pitch range; named anyway
            raise ConfigError("layout.pitch_m", p, f"makes the stations overlap ({exc})") from exc
        n_c = grids[0].n_cells
        stations = []
        for k, (j, i) in enumerate(where):
            own = [16 * k + b for b in range(16)]
            right = k + 1 if i + 1 < columns and k + 1 < s else None
            left = k - 1 if i > 0 else None
            if right is not None:   # our +x blocks go to the right neighbour, its −x ones to us
                own = [b for b in own if b - 16 * k not in PLUS_X_BLOCKS]
                own += [16 * right + b for b in MINUS_X_BLOCKS]
            if left is not None:
                own = [b for b in own if b - 16 * k not in MINUS_X_BLOCKS]
                own += [16 * left + b for b in PLUS_X_BLOCKS]
            stations.append(Station(k, j, i, grids[k], tuple(range(k * n_c, (k + 1) * n_c)),
                                    tuple(sorted(own))))
        places = []
        for r in range(2 * s):   # every place, the last station's +y one too (odd n: free)
            g = grids[r // 2].center
            side = -1.0 if r % 2 == 0 else 1.0
            places.append(((g[0], g[1] + side * BASE_OFFSET_M, g[2]), -side * math.pi / 2))
        return cls(kind, layout, tuple(stations), tuple(places), p, q, columns)

    # -- queries -----------------------------------------------------------------------------

    @property
    def n_stations(self) -> int:
        return len(self.stations)

    @property
    def max_robots(self) -> int:
        """Robots the workcell has places for."""
        return len(self.robot_places)

    def station_of(self, point: Any) -> Station:
        """The station whose grid centre is nearest ``point`` (xy): where an agent works."""
        return self.stations[self.layout.nearest_grid(point)]

    def sub_layout(self, station: Station) -> Layout:
        """The station alone: its grid and its 16 task blocks (local ids ``0 … 15``, in the order
        of ``station.blocks``)."""
        return Layout(station.grid, self.layout.blocks[list(station.blocks)],
                      self.layout.block_size)

    def assign(self, anchors: Mapping[str, Any], scenario: str) -> dict[str, Assignment]:
        """Every agent's share (global ids): the scenario's rule applied per station among the
        agents whose anchor is nearest that station's grid (module docstring). For the ``table``
        kind this is :func:`~dvmc.task.assignment.assign` on the layout itself."""
        if self.kind == "table":
            return assign(self.layout, anchors, scenario)
        if not isinstance(anchors, Mapping) or not anchors:
            raise ConfigError("anchors", anchors, "must be a non-empty mapping agent_id -> (3,)")
        groups: dict[int, dict[str, Any]] = {}
        for aid in sorted(anchors, key=str):
            a = as_vector(f"anchors[{aid}]", anchors[aid], 3)
            groups.setdefault(self.station_of(a).index, {})[aid] = a
        out: dict[str, Assignment] = {}
        for k, members in sorted(groups.items()):
            st = self.stations[k]
            local = assign(self.sub_layout(st), members, scenario)
            for aid, a in local.items():
                out[aid] = Assignment(aid, tuple(st.cells[c] for c in a.cells),
                                      tuple(st.blocks[b] for b in a.blocks))
        return dict(sorted(out.items()))

    def placement_order(self, anchor: Any, cells: Any, rng: np.random.Generator
                        ) -> tuple[int, ...]:
        """The order an agent standing at ``anchor`` fills ``cells`` (global ids): the cells of
        its own station first, centre outward with random ties
        (:func:`~dvmc.task.order.placement_order` on that grid), then any other cells, station by
        station in the same way. For the ``table`` kind exactly ``placement_order(grid, …)``."""
        if self.kind == "table":
            return placement_order(self.layout.grid, cells, rng)
        ids = [check_int(f"cells[{k}]", c, minimum=0) for k, c in enumerate(cells)]
        n_c = self.layout.grid.n_cells
        home = self.station_of(anchor).index
        by_station: dict[int, list[int]] = {}
        for c in ids:
            if c >= self.layout.n_cells:
                raise ConfigError("cells", c, f"must be < {self.layout.n_cells}")
            by_station.setdefault(c // n_c, []).append(c % n_c)
        out: list[int] = []
        for k in sorted(by_station, key=lambda s: (s != home, s)):
            local = placement_order(self.stations[k].grid, by_station[k], rng)
            out.extend(k * n_c + c for c in local)
        return tuple(out)

    def free_places(self, n_robots: int) -> list[tuple[float, float, float]]:
        """Candidate standing places of people beside ``n_robots`` robots of this workcell, in
        order of preference: the robot places left free (an odd line's last +y side), then the
        two ends of each row (0.6 m beyond the end grids' centres along x). Whether a person may
        actually stand there is checked by the scenario (clearances, reach)."""
        out = [self.robot_places[r][0] for r in range(n_robots, 2 * self.n_stations)
               ] if self.kind != "table" else []
        if self.kind != "table":
            rows = sorted({st.row for st in self.stations})
            for j in rows:
                row = [st for st in self.stations if st.row == j]
                for st, sgn in ((row[0], -1.0), (row[-1], 1.0)):
                    g = st.grid.center
                    out.append((g[0] + sgn * 0.6, g[1], g[2]))
        return out


def _robots(n: Any, kind: str) -> int:
    v = check_int("robots", n, minimum=1)
    if v > MAX_ROBOTS:
        raise ConfigError("robots", v, f"must be 1-{MAX_ROBOTS} on the {kind} layout")
    return v


def _stations_for(n: int) -> int:
    return (n + 1) // 2


def _in(field: str, v: Any, lo: float, hi: float) -> float:
    x = check_finite(field, v)
    if not lo <= x <= hi:
        raise ConfigError(field, v, f"must be in [{lo:g}, {hi:g}] m")
    return x


def default_kind(n_robots: int) -> str:
    """The layout picked for ``n_robots`` when none is asked: the paper's table up to 4 robots,
    else the line."""
    return "table" if n_robots <= TABLE_MAX_ROBOTS else "line"


def build_workcell(kind: str | None, n_robots: int, *, pitch_m: float = LINE_PITCH_M,
                   row_pitch_m: float = ROW_PITCH_M, columns: int | None = None,
                   center: Any = (0.0, 0.0, 0.0), table_layout: Layout | None = None,
                   field: str = "layout.kind") -> Workcell:
    """The workcell of ``kind`` (``None``: :func:`default_kind`) for ``n_robots`` robots;
    ``table_layout`` is the table's layout (custom blocks, jitter) for the ``table`` kind."""
    k = default_kind(check_int("robots", n_robots, minimum=1)) if kind is None else kind
    if k not in KINDS:
        raise ConfigError(field, kind, f"must be one of {', '.join(KINDS)}")
    if k == "table":
        if n_robots > TABLE_MAX_ROBOTS:
            raise ConfigError("robots", n_robots, f"must be 1-{TABLE_MAX_ROBOTS} on the table "
                              "layout (the paper's table); use --layout line or grid for more")
        return Workcell.table(table_layout if table_layout is not None
                              else Layout.paper_default(center=tuple(center)))
    if k == "line":
        return Workcell.line(n_robots, pitch_m, center)
    return Workcell.grid(n_robots, columns, pitch_m, row_pitch_m, center)
