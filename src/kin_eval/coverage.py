"""Workspace coverage: the share of the reachable workspace that the robot's own samples have
visited, counted on square cells of COVERAGE_CELL_M (5 mm): a reachable cell counts as visited
when a sample lies within COVERAGE_RADIUS_M (2 cm, twice the reaching threshold) of it, i.e. in
a cell whose centre is within that distance. (With bare 5 mm cells, 1000 samples could never
cover more than 2 % of the two-link arm's 56 000 cells; the radius asks whether there is data
near each point, which is what a memory-based model needs to reach it.)

The reachable cells come from the arm's kinematics like the test grid's (kin_eval.grid), never
from the test grid itself: a cell is reachable if its centre is within half a cell diagonal of
the reachable set, so every reachable point lies in a reachable cell (a cell the set only
grazes may count although few samples can land in it: coverage errs on the low side). Cells
deep inside the grid module's coarse reachable raster (two raster cells from its border) are
taken as reachable; the others near it get the bounded IK solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from kin_eval.grid import _arm_key, _dilate, is_reachable, reachable_region
from kin_sim.arm import Arm

COVERAGE_CELL_M = 0.005
COVERAGE_RADIUS_M = 0.02


@dataclass(frozen=True)
class CoverageCells:
    """Reachable cells of a square raster: mask[i, j] is the cell with lower corner
    (x0 + j cell_m, y0 + i cell_m)."""

    mask: np.ndarray  # (ny, nx) bool
    x0: float
    y0: float
    cell_m: float

    @property
    def reachable(self) -> int:
        return int(self.mask.sum())

    def cell_ids(self, x: np.ndarray) -> np.ndarray:
        """(n,) flat index of the raster cell holding each point; -1 outside the raster."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        ny, nx = self.mask.shape
        with np.errstate(invalid="ignore"):
            j = np.floor((x[:, 0] - self.x0) / self.cell_m)
            i = np.floor((x[:, 1] - self.y0) / self.cell_m)
        inside = np.isfinite(i) & np.isfinite(j) & (j >= 0) & (j < nx) & (i >= 0) & (i < ny)
        ids = np.full(len(x), -1, dtype=np.int64)
        ii, jj = i[inside].astype(np.int64), j[inside].astype(np.int64)
        ids[inside] = ii * nx + jj
        return ids


_CELLS: dict[tuple, CoverageCells] = {}


def coverage_cells(arm: Arm, cell_m: float = COVERAGE_CELL_M) -> CoverageCells:
    """The reachable cells of `arm` at `cell_m` spacing. Cached per arm and cell size."""
    if not cell_m > 0:
        raise ValueError(f"cell_m: got {cell_m!r}; allowed: a size > 0 (m)")
    key = (_arm_key(arm), float(cell_m))
    if key in _CELLS:
        return _CELLS[key]
    region = reachable_region(arm)
    x_lo, x_hi, y_lo, y_hi = region.extent
    nx, ny = int(np.ceil((x_hi - x_lo) / cell_m - 1e-9)), int(np.ceil((y_hi - y_lo) / cell_m - 1e-9))
    gx, gy = np.meshgrid(x_lo + (np.arange(nx) + 0.5) * cell_m, y_lo + (np.arange(ny) + 0.5) * cell_m)
    centres = np.column_stack([gx.ravel(), gy.ravel()])
    # Where each centre falls on the coarse raster.
    ix = np.clip(np.floor((centres[:, 0] - x_lo) / region.cell_m).astype(int), 0, len(region.xs) - 1)
    iy = np.clip(np.floor((centres[:, 1] - y_lo) / region.cell_m).astype(int), 0, len(region.ys) - 1)
    near = _dilate(region.mask, 2)[iy, ix]
    inner = ~_dilate(~region.mask, 2)[iy, ix]
    mask = inner.copy()
    edge = near & ~inner
    mask[edge] = is_reachable(arm, centres[edge], tol=cell_m * np.sqrt(0.5))
    cells = CoverageCells(mask.reshape(ny, nx), float(x_lo), float(y_lo), float(cell_m))
    cells.mask.setflags(write=False)
    _CELLS[key] = cells
    return cells


def _disk(r: int) -> np.ndarray:
    """(2r+1, 2r+1) mask of the cells whose centres lie within r cells of the middle one's."""
    di, dj = np.mgrid[-r : r + 1, -r : r + 1]
    return di**2 + dj**2 <= r * r


def coverage_of_cells(cells: CoverageCells, ids: np.ndarray, radius_m: float = COVERAGE_RADIUS_M) -> float:
    """Share of the reachable cells within radius_m of a visited cell (flat ids, -1 ignored)."""
    if cells.reachable == 0:
        return float("nan")
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    ids = np.unique(ids[ids >= 0])
    if ids.size and ids[-1] >= cells.mask.size:
        raise IndexError(f"cell id {ids[-1]} outside the raster's {cells.mask.size} cells")
    r = max(int(round(radius_m / cells.cell_m)), 0)
    disk = _disk(r)
    ny, nx = cells.mask.shape
    visited = np.zeros(cells.mask.size, dtype=bool)
    if ids.size * np.count_nonzero(disk) < cells.mask.size:
        # Few visited cells (an evaluator's usual case): mark each one's disk directly, dropping
        # the offsets off the raster, which is the dilation below with its zero border. 0.3
        # instead of 6 ms at 1000 two-link samples; an evaluator computes one per evaluation.
        di, dj = np.nonzero(disk)
        i, j = np.divmod(ids, nx)
        ii, jj = i[:, None] + (di - r), j[:, None] + (dj - r)
        on = (ii >= 0) & (ii < ny) & (jj >= 0) & (jj < nx)
        visited[(ii * nx + jj)[on]] = True
        visited = visited.reshape(ny, nx)
    else:
        visited[ids] = True
        visited = binary_dilation(visited.reshape(ny, nx), structure=disk)
    return float(np.count_nonzero(visited & cells.mask)) / cells.reachable


def coverage(cells: CoverageCells, x: np.ndarray, radius_m: float = COVERAGE_RADIUS_M) -> float:
    """Share of the reachable cells with one of the positions x (n, 2) within radius_m, in [0, 1]."""
    return coverage_of_cells(cells, cells.cell_ids(x), radius_m)
