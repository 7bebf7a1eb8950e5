"""The table: the placement grid and the blocks around it (paper Section IV).

World frame: origin at the grid centre on the table top, z up, table top at ``z = grid.center[2]``
(0 by default). All lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dvmc.errors import ConfigError, as_points, as_vector, check_int, check_positive

_TOL = 1e-12


@dataclass(frozen=True, slots=True)
class Grid:
    """An ``n × n`` grid of square cells of side ``cell_size`` centred on ``center``.

    Cells are indexed **row-major**: ``cell = row * n + col``, where ``col`` runs along +x and
    ``row`` along +y, so cell 0 is the (-x, -y) corner and cell ``n² - 1`` the (+x, +y) corner::

        x_cell = cx + (col - (n - 1) / 2) · cell_size
        y_cell = cy + (row - (n - 1) / 2) · cell_size

    The grid occupies ``|x - cx| < n·cell_size/2`` and ``|y - cy| < n·cell_size/2`` (24 cm × 24 cm
    by default, the paper's 4 × 4 grid of 6 cm cells). ``center`` lies on the table top.
    """

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    n: int = 4
    cell_size: float = 0.06

    def __post_init__(self) -> None:
        c = as_vector("center", self.center, 3)
        object.__setattr__(self, "center", (float(c[0]), float(c[1]), float(c[2])))
        object.__setattr__(self, "n", check_int("n", self.n, minimum=1))
        object.__setattr__(self, "cell_size", check_positive("cell_size", self.cell_size))

    @property
    def n_cells(self) -> int:
        return self.n * self.n

    @property
    def half_size(self) -> float:
        """Half the side of the whole grid, ``n · cell_size / 2`` [m]."""
        return 0.5 * self.n * self.cell_size

    @property
    def center_array(self) -> np.ndarray:
        return np.array(self.center, dtype=float)

    def row_col(self, cell: int) -> tuple[int, int]:
        """``(row, col)`` of a cell index (``row = cell // n``, ``col = cell % n``)."""
        c = check_int("cell", cell, minimum=0)
        if c >= self.n_cells:
            raise ConfigError("cell", cell, f"must be < {self.n_cells}")
        return divmod(c, self.n)

    def cell_centers(self, block_size: float = 0.03) -> np.ndarray:
        """Centres of the cells, shape ``(n², 3)``, row-major.

        ``z = cz + block_size / 2``: the centre of a block resting in the cell on the table top,
        which is where a block is placed.
        """
        s = check_positive("block_size", block_size)
        cx, cy, cz = self.center
        k = np.arange(self.n) - 0.5 * (self.n - 1)
        rows, cols = np.divmod(np.arange(self.n_cells), self.n)
        out = np.empty((self.n_cells, 3))
        out[:, 0] = cx + k[cols] * self.cell_size
        out[:, 1] = cy + k[rows] * self.cell_size
        out[:, 2] = cz + 0.5 * s
        return out

    def cell_of(self, point: Any) -> int | np.ndarray:
        """Index of the cell containing ``point`` (xy only), or -1 outside the grid.

        ``point`` is ``(3,)`` (returns an ``int``) or ``(..., 3)`` (returns an int array of shape
        ``(...)``). Each cell is the half-open square ``[lo, lo + cell_size)`` in x and in y, so a
        point on the grid's +x or +y outer edge is outside.
        """
        p = as_points("point", point)
        cx, cy, _ = self.center
        u = (p[..., 0] - cx + self.half_size) / self.cell_size
        v = (p[..., 1] - cy + self.half_size) / self.cell_size
        col = np.floor(u).astype(int)
        row = np.floor(v).astype(int)
        inside = (col >= 0) & (col < self.n) & (row >= 0) & (row < self.n)
        idx = np.where(inside, row * self.n + col, -1)
        if p.ndim == 1:
            return int(idx)
        return idx


def _paper_blocks(grid: Grid) -> np.ndarray:
    cx, cy, cz = grid.center
    ring, along, z = 0.19, (-0.105, -0.035, 0.035, 0.105), 0.015
    pts: list[tuple[float, float, float]] = []
    pts += [(cx + a, cy - ring, cz + z) for a in along]  # 0-3: -y side, x ascending
    pts += [(cx + ring, cy + a, cz + z) for a in along]  # 4-7: +x side, y ascending
    pts += [(cx + a, cy + ring, cz + z) for a in along]  # 8-11: +y side, x ascending
    pts += [(cx - ring, cy + a, cz + z) for a in along]  # 12-15: -x side, y ascending
    return np.array(pts)


@dataclass(frozen=True, slots=True, eq=False)
class Layout:
    """The grid and the centres of the cubic blocks (side ``block_size``) waiting around it.

    ``blocks`` is ``(N, 3)``; block ``i`` is row ``i``. Validation (each raises
    :class:`~dvmc.errors.ConfigError` naming the field):

    * ``blocks`` finite, shaped ``(N, 3)`` with ``N ≥ 1``; ``block_size > 0`` and
      ``≤ grid.cell_size`` (a block must fit in a cell);
    * no block's bottom below the table top (``z - s/2 ≥ cz``);
    * no two blocks overlap (axis-aligned cubes overlap when ``|Δx|, |Δy|, |Δz| < s``; touching
      is allowed);
    * no block's footprint overlaps the grid (``|x - cx| < H + s/2`` and ``|y - cy| < H + s/2``
      with ``H = grid.half_size``).

    A workcell of several stations (:mod:`dvmc.task.workcell`) has more grids: ``extra_grids``
    (default none), all with the same ``n``, ``cell_size`` and table height as ``grid``, none
    overlapping another. :attr:`grids` is ``(grid, *extra_grids)``; cells are numbered grid by
    grid: cell ``c`` is cell ``c mod n²`` of grid ``c // n²`` (:meth:`grid_of_cell`), so a
    one-grid layout numbers its cells exactly as before. No block may overlap any grid.

    The block array is stored read-only. Equality is identity (arrays inside).
    """

    grid: Grid
    blocks: np.ndarray
    block_size: float = 0.03
    extra_grids: tuple[Grid, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.grid, Grid):
            raise ConfigError("grid", self.grid, "must be a Grid")
        s = check_positive("block_size", self.block_size)
        if s > self.grid.cell_size:
            raise ConfigError("block_size", self.block_size,
                              f"must be <= grid.cell_size ({self.grid.cell_size})")
        b = np.array(as_points("blocks", self.blocks), dtype=float)
        if b.ndim != 2 or b.shape[0] < 1:
            raise ConfigError("blocks", b.shape, "must be shaped (N, 3) with N >= 1")
        extra = tuple(self.extra_grids)
        g0 = self.grid
        for k, g in enumerate(extra):
            if not isinstance(g, Grid):
                raise ConfigError(f"extra_grids[{k}]", g, "must be a Grid")
            if g.n != g0.n or g.cell_size != g0.cell_size or abs(g.center[2] - g0.center[2]) > _TOL:
                raise ConfigError(f"extra_grids[{k}]", g.center, "must have the first grid's n, "
                                  "cell_size and table height")
        grids = (g0, *extra)
        gc = np.array([g.center for g in grids])
        if len(grids) > 1:
            sep = np.max(np.abs(gc[:, None, :2] - gc[None, :, :2]), axis=-1)
            np.fill_diagonal(sep, np.inf)
            if np.any(sep < 2 * g0.half_size - _TOL):
                i, j = (int(v) for v in np.argwhere(sep < 2 * g0.half_size - _TOL)[0])
                raise ConfigError("extra_grids", list(grids[max(i, j)].center),
                                  f"overlaps grid {min(i, j)}")
        object.__setattr__(self, "extra_grids", extra)
        cx, cy, cz = self.grid.center
        low = np.flatnonzero(b[:, 2] - 0.5 * s < cz - 1e-9)
        if low.size:
            i = int(low[0])
            raise ConfigError(f"blocks[{i}]", b[i].tolist(), "is below the table top")
        d = np.abs(b[:, None, :] - b[None, :, :])
        clash = np.all(d < s - _TOL, axis=-1)
        np.fill_diagonal(clash, False)
        if clash.any():
            i, j = (int(v) for v in np.argwhere(clash)[0])
            raise ConfigError(f"blocks[{j}]", b[j].tolist(), f"overlaps blocks[{i}]")
        reach = self.grid.half_size + 0.5 * s - _TOL
        for k, (gx, gy, _) in enumerate(gc):
            on_grid = np.flatnonzero((np.abs(b[:, 0] - gx) < reach)
                                     & (np.abs(b[:, 1] - gy) < reach))
            if on_grid.size:
                i = int(on_grid[0])
                raise ConfigError(f"blocks[{i}]", b[i].tolist(),
                                  "overlaps the grid" + (f" {k}" if len(grids) > 1 else ""))
        b.setflags(write=False)
        object.__setattr__(self, "blocks", b)
        object.__setattr__(self, "block_size", s)

    @classmethod
    def paper_default(cls, center: Any = (0.0, 0.0, 0.0)) -> Layout:
        """The paper's table (Section IV): a 4 × 4 grid of 6 cm cells (24 cm × 24 cm) and 16
        cubic 3 cm blocks around it.

        The blocks sit on a square ring 0.19 m from the grid centre, 4 per side, spaced 0.07 m
        along each side (offsets -0.105, -0.035, 0.035, 0.105 m), resting on the table
        (``z = 0.015``). Block ids: 0-3 on the -y side (x ascending), 4-7 on the +x side
        (y ascending), 8-11 on the +y side (x ascending), 12-15 on the -x side (y ascending).
        """
        grid = Grid(center=center, n=4, cell_size=0.06)
        return cls(grid=grid, blocks=_paper_blocks(grid), block_size=0.03)

    @property
    def n_blocks(self) -> int:
        return int(self.blocks.shape[0])

    @property
    def grids(self) -> tuple[Grid, ...]:
        """Every grid: ``(grid, *extra_grids)``."""
        return (self.grid, *self.extra_grids)

    @property
    def n_cells(self) -> int:
        return self.grid.n_cells * (1 + len(self.extra_grids))

    def cell_centers(self) -> np.ndarray:
        """Where blocks go: each grid's ``cell_centers(block_size)`` in grid order, shape
        ``(n_grids · n², 3)``."""
        if not self.extra_grids:
            return self.grid.cell_centers(self.block_size)
        return np.concatenate([g.cell_centers(self.block_size) for g in self.grids])

    def grid_of_cell(self, cell: int) -> tuple[int, int]:
        """``(grid index, cell index in that grid)`` of a layout cell: ``divmod(cell, n²)``."""
        c = check_int("cell", cell, minimum=0)
        if c >= self.n_cells:
            raise ConfigError("cell", cell, f"must be < {self.n_cells}")
        return divmod(c, self.grid.n_cells)

    def cell_of(self, point: Any) -> int:
        """The layout cell containing ``point`` (3,) (xy only, as :meth:`Grid.cell_of`), or -1."""
        for k, g in enumerate(self.grids):
            c = int(g.cell_of(point))
            if c >= 0:
                return k * g.n_cells + c
        return -1

    def nearest_grid(self, point: Any) -> int:
        """Index of the grid whose centre is nearest ``point`` in xy (ties: the lower index)."""
        p = as_vector("point", point, 3) if np.size(point) == 3 else as_vector("point", point, 2)
        gc = np.array([g.center[:2] for g in self.grids])
        return int(np.argmin(np.hypot(*(gc - p[:2]).T)))

    def grid_near(self, point: Any) -> Grid:
        """The grid nearest ``point`` (xy): the grid an agent standing there works at."""
        return self.grids[self.nearest_grid(point)]
