"""Placement order: centre outward, ties at random (paper Section IV)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from dvmc.errors import ConfigError, check_int
from dvmc.task.layout import Grid

TIE_TOLERANCE_M = 1e-9


def _cell_list(grid: Grid, cells: Iterable[int] | None) -> list[int]:
    if cells is None:
        return list(range(grid.n_cells))
    try:
        raw = list(cells)
    except TypeError as exc:
        raise ConfigError("cells", cells, "must be an iterable of cell ids") from exc
    out: list[int] = []
    seen: set[int] = set()
    for k, c in enumerate(raw):
        ci = check_int(f"cells[{k}]", c, minimum=0)
        if ci >= grid.n_cells:
            raise ConfigError(f"cells[{k}]", c, f"must be < {grid.n_cells}")
        if ci in seen:
            raise ConfigError(f"cells[{k}]", c, "is a duplicate")
        seen.add(ci)
        out.append(ci)
    return out


def placement_order(
    grid: Grid, cells: Iterable[int] | None, rng: np.random.Generator
) -> tuple[int, ...]:
    """Order ``cells`` (all cells if ``None``) from the grid centre outward.

    Cells are sorted by the xy distance ``‖c_xy - g_xy‖`` of their centre from the grid centre.
    Cells whose distances agree within ``TIE_TOLERANCE_M`` (1e-9 m) of the first cell of their
    group form a tie group; each group is shuffled with ``rng.permutation`` ("among cells at equal
    distance, selection is random"). In the 4 × 4 grid the groups are the 4 inner cells, the 8
    edge cells and the 4 corners, so there are 4!·8!·4! possible orders.
    """
    if not isinstance(grid, Grid):
        raise ConfigError("grid", grid, "must be a Grid")
    if not isinstance(rng, np.random.Generator):
        raise ConfigError("rng", rng, "must be a numpy.random.Generator")
    ids = _cell_list(grid, cells)
    if not ids:
        return ()
    centres = grid.cell_centers()[ids, :2]
    dist = np.linalg.norm(centres - grid.center_array[:2], axis=1)
    by_dist = sorted(range(len(ids)), key=lambda k: (dist[k], ids[k]))
    out: list[int] = []
    group: list[int] = []
    d0 = 0.0
    for k in by_dist:
        if group and dist[k] - d0 > TIE_TOLERANCE_M:
            out.extend(ids[group[j]] for j in rng.permutation(len(group)))
            group = []
        if not group:
            d0 = float(dist[k])
        group.append(k)
    out.extend(ids[group[j]] for j in rng.permutation(len(group)))
    return tuple(out)
