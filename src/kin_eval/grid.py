"""The fixed test grid: goals on a regular grid over the task space, kept if reachable.

Reachability is decided from the arm's kinematics, not from a sample of babbling:
a point p is reachable iff  min_{q in limits} |fk(q) - p| < REACH_TOL_M.

The minimum is found by a deterministic multi-start bounded inverse-kinematics solve:
1. a joint-space lattice (a regular lattice for up to 3 joints, an unscrambled Sobol sequence
   plus the limit corners for more) gives task-space points with known joint angles;
2. from the SEEDS lattice configurations nearest to p (in task space), a vectorised projected
   damped-least-squares (Levenberg-Marquardt) solve runs with q kept inside the limits;
3. points left just above the tolerance (within NEAR_M) are re-solved with
   scipy.optimize.least_squares (trust-region reflective, exact bounds) from the best q.

A kept point is therefore certified: a q inside the limits with |fk(q) - p| < 1e-6 m was found.
Exclusion is numerical: no start reached the point. With a dense lattice the nearest starts
lie in the point's basin, so misses are limited to points within about NEAR_M of the boundary
that the local solvers cannot certify.

Thinning: the grid spacing h is chosen by a coarse scan of spacings around sqrt(area / count)
(area from a reachable raster), then bisection of the bracket where the kept count crosses
the target; of all spacings tried, the one whose count is closest to the target wins (ties:
the one closest to the estimate). The grid is anchored at the centre of a box certain to hold
the reachable set (the lattice's box padded by its cover radius; the reach disc's box for more
than 3 joints), so the layout is deterministic. Only nodes within two raster cells of the
reachable raster get an IK solve.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from kin_sim.arm import Arm

REACH_TOL_M = 1e-6  # a goal counts as reachable if IK gets this close inside the limits
NEAR_M = 1e-3  # above the tolerance but this close after the fast solve: re-solve with scipy
SEEDS = 6  # lattice starts per point
DLS_ITERATIONS = 60
DEFAULT_COUNT = 100
REGION_RESOLUTION = 160  # raster cells along the longer side of the bounding box
_SCAN_STEPS = 15  # spacings tried around the estimate ...
_SCAN_SPREAD = 0.3  # ... within +-30% (log scale)
_BISECTIONS = 10  # then refine the bracket where the count crosses the target


@dataclass(frozen=True)
class TestGrid:
    """The kept grid points and how they were chosen."""

    __test__ = False  # not a pytest class despite the name

    arm: str
    points: np.ndarray  # (n, 2) goals, m
    spacing_m: float


@dataclass(frozen=True)
class ReachableRegion:
    """A boolean raster of the reachable set: mask[i, j] is the cell centred at
    (xs[j], ys[i]). Draw with imshow(mask, origin='lower', extent=extent)."""

    mask: np.ndarray  # (ny, nx) bool
    xs: np.ndarray  # (nx,) cell-centre x, m
    ys: np.ndarray  # (ny,) cell-centre y, m
    cell_m: float

    @property
    def extent(self) -> tuple[float, float, float, float]:
        h = self.cell_m / 2
        return (self.xs[0] - h, self.xs[-1] + h, self.ys[0] - h, self.ys[-1] + h)

    @property
    def area_m2(self) -> float:
        return float(self.mask.sum()) * self.cell_m**2


# -- kinematics helpers ---------------------------------------------------------------------


def _jacobian(arm: Arm, q: np.ndarray) -> np.ndarray:
    """(n, 2, d) d fk / d q: joint j moves every link from j outwards."""
    a = np.cumsum(q, axis=-1)
    sx = arm.links * np.sin(a)
    cx = arm.links * np.cos(a)
    # reverse cumulative sums: sum over links i >= j
    dx = -np.cumsum(sx[:, ::-1], axis=1)[:, ::-1]
    dy = np.cumsum(cx[:, ::-1], axis=1)[:, ::-1]
    return np.stack([dx, dy], axis=1)


def _joint_lattice(arm: Arm) -> tuple[np.ndarray, float]:
    """Deterministic starts covering the joint box, (m, d), and their task-space cover radius.

    For a regular lattice with steps h_j every q in the box is within h_j/2 of a lattice
    point per joint, and |d fk / d q_j| <= r_j (the length of the chain beyond joint j), so
    every reachable point lies within sum_j r_j h_j / 2 of the lattice's fk points.
    """
    d, lo, hi = arm.dof, arm.lower, arm.upper
    if d <= 3:
        per_dim = {1: 2001, 2: 201, 3: 41}[d]
        axes = [np.linspace(lo[i], hi[i], per_dim) for i in range(d)]
        q = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
        chain = np.cumsum(arm.links[::-1])[::-1]  # r_j
        return q, float(chain @ ((hi - lo) / (per_dim - 1)) / 2)
    # Unscrambled Sobol is deterministic and fills the box far better than a coarse lattice.
    from scipy.stats import (
        qmc,  # imported here: scipy.stats costs the evaluator node ~0.3 s of start-up
    )

    u = qmc.Sobol(d, scramble=False).random_base2(15)
    q = lo + u * (hi - lo)
    if d <= 12:  # the corners hold the extreme postures (fully stretched, fully curled)
        corners = np.stack(np.meshgrid(*arm.limits, indexing="ij"), axis=-1).reshape(-1, d)
        q = np.vstack([q, corners])
    return q, math.inf


@dataclass(frozen=True)
class _Lattice:
    q: np.ndarray
    x: np.ndarray
    tree: cKDTree
    cover_m: float  # every reachable point is within this of some lattice point (inf: unknown)


_LATTICES: dict[tuple, _Lattice] = {}
_GRIDS: dict[tuple, TestGrid] = {}
_REGIONS: dict[tuple, ReachableRegion] = {}


def clear_caches() -> None:
    """Forget every cached lattice, region and grid (for tests and long-lived processes)."""
    _LATTICES.clear()
    _GRIDS.clear()
    _REGIONS.clear()


def _arm_key(arm: Arm) -> tuple:
    # Arm holds arrays, so it is not hashable; key on what determines the kinematics.
    return (arm.name, arm.links.tobytes(), arm.limits.tobytes())


def _lattice(arm: Arm) -> _Lattice:
    key = _arm_key(arm)
    if key not in _LATTICES:
        q, cover = _joint_lattice(arm)
        x = arm.fk(q)
        _LATTICES[key] = _Lattice(q, x, cKDTree(x), cover)
    return _LATTICES[key]


def _dls_solve(arm: Arm, p: np.ndarray, q0: np.ndarray, tol: float, iterations: int = DLS_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Projected damped least squares for many problems at once.

    p (n, 2) goals, q0 (n, d) starts inside the limits. Returns (q, residual) with q inside
    the limits. A problem stops once its residual is below tol / 1000 or it stalls. Joints at
    a limit whose step points outwards are frozen for that step, so the other joints take up
    the motion instead of the step being clipped away.
    """
    lo, hi = arm.lower, arm.upper
    q = q0.copy()
    err = np.linalg.norm(arm.fk(q) - p, axis=1)
    lam = np.full(len(q), 1e-2)
    active = err > tol * 1e-3
    for _ in range(iterations):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        qa, pa, la = q[idx], p[idx], lam[idx]
        r = pa - arm.fk(qa)
        J = _jacobian(arm, qa)
        step = _dls_step(J, r, la)
        blocked = ((qa <= lo) & (step < 0)) | ((qa >= hi) & (step > 0))
        if blocked.any():
            J = np.where(blocked[:, None, :], 0.0, J)
            step = _dls_step(J, r, la)
        q_new = np.clip(qa + step, lo, hi)
        err_new = np.linalg.norm(arm.fk(q_new) - pa, axis=1)
        gain = err[idx] - err_new
        better = gain > 0
        q[idx[better]] = q_new[better]
        err[idx[better]] = err_new[better]
        # Levenberg-Marquardt damping: trust the Gauss-Newton step more after a success.
        lam[idx] = np.where(better, np.maximum(la / 3, 1e-9), la * 4)
        # Stalled: at a local minimum of the distance (the point is outside the reachable
        # set, or this start is in the wrong basin).
        stalled = (better & (gain < 1e-12)) | (lam[idx] > 1e3)
        active[idx] = ~stalled & (err[idx] > tol * 1e-3)
    return q, err


def _dls_step(J: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """step = J^T (J J^T + lam I)^-1 r, with the 2x2 inverse written out (task space is 2-D)."""
    jx, jy = J[:, 0, :], J[:, 1, :]
    a = np.einsum("nd,nd->n", jx, jx) + lam
    b = np.einsum("nd,nd->n", jx, jy)
    d = np.einsum("nd,nd->n", jy, jy) + lam
    det = a * d - b * b
    u = (d * r[:, 0] - b * r[:, 1]) / det
    v = (a * r[:, 1] - b * r[:, 0]) / det
    return jx * u[:, None] + jy * v[:, None]


def _scipy_solve(arm: Arm, p: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, float]:
    from scipy.optimize import least_squares  # only grid building needs it, not loading a grid file

    eps = 1e-12  # least_squares wants x0 strictly inside the bounds
    x0 = np.clip(q0, arm.lower + eps, arm.upper - eps)
    res = least_squares(
        lambda q: arm.fk(q) - p,
        x0,
        jac=lambda q: _jacobian(arm, q[None])[0],
        bounds=(arm.lower, arm.upper),
        method="trf",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=200,
    )
    q = np.clip(res.x, arm.lower, arm.upper)
    return q, float(np.linalg.norm(arm.fk(q) - p))


def solve_ik(arm: Arm, points: np.ndarray, tol: float = REACH_TOL_M, seeds: int = SEEDS) -> tuple[np.ndarray, np.ndarray]:
    """Closest configuration found for each point: (q (n, d) inside the limits, distance (n,)).

    Deterministic multi-start bounded IK (see the module docstring). distance < tol means
    reachable. Points farther than the lattice's cover radius from every lattice point are
    provably unreachable and get no solve (their q is the nearest lattice configuration).
    With tol >= NEAR_M only the fast solver runs (enough for drawing the region).
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    n = len(points)
    lat = _lattice(arm)
    k = min(seeds, len(lat.q))
    dist, nn = lat.tree.query(points, k=k)
    dist, nn = dist.reshape(n, k), nn.reshape(n, k)
    q_best = lat.q[nn[:, 0]].copy()
    err_best = dist[:, 0].copy()
    todo = np.nonzero((err_best >= tol) & (err_best <= lat.cover_m))[0]
    # Stage by start: most reachable points are certified from their nearest lattice point,
    # so the further starts only run for the points still open.
    for s in range(k):
        if todo.size == 0:
            break
        q, err = _dls_solve(arm, points[todo], lat.q[nn[todo, s]], tol)
        improved = err < err_best[todo]
        q_best[todo[improved]] = q[improved]
        err_best[todo[improved]] = err[improved]
        todo = todo[err_best[todo] >= tol]
    if tol < NEAR_M:
        for i in todo[err_best[todo] < NEAR_M]:
            qi, ei = _scipy_solve(arm, points[i], q_best[i])
            if ei < err_best[i]:
                q_best[i], err_best[i] = qi, ei
    return q_best, err_best


def is_reachable(arm: Arm, points: np.ndarray, tol: float = REACH_TOL_M) -> np.ndarray:
    """(n,) bool: some q inside the joint limits puts the end effector within tol of the point."""
    return solve_ik(arm, points, tol)[1] < tol


# -- region and grid ------------------------------------------------------------------------


def _bounds(arm: Arm) -> np.ndarray:
    """(2, 2) [[xmin, xmax], [ymin, ymax]] that certainly contains the reachable set: the
    lattice's end-effector box padded by its cover radius, or the reach disc's box when the
    lattice has no cover guarantee (more than 3 joints)."""
    lat = _lattice(arm)
    disc = np.array([[-arm.reach, arm.reach], [-arm.reach, arm.reach]])
    if not math.isfinite(lat.cover_m):
        return disc
    box = np.stack([lat.x.min(axis=0) - lat.cover_m, lat.x.max(axis=0) + lat.cover_m], axis=1)
    return np.stack([np.maximum(box[:, 0], disc[:, 0]), np.minimum(box[:, 1], disc[:, 1])], axis=1)


def reachable_region(arm: Arm, resolution: int = REGION_RESOLUTION) -> ReachableRegion:
    """Raster of the reachable set, `resolution` cells along the longer side. Cached per arm."""
    key = (_arm_key(arm), resolution)
    if key not in _REGIONS:
        b = _bounds(arm)
        cell = float((b[:, 1] - b[:, 0]).max()) / resolution
        n = np.ceil((b[:, 1] - b[:, 0]) / cell - 1e-9).astype(int)  # cover the whole box
        xs = b[0, 0] + (np.arange(n[0]) + 0.5) * cell
        ys = b[1, 0] + (np.arange(n[1]) + 0.5) * cell
        gx, gy = np.meshgrid(xs, ys)
        # A cell counts if its centre is within half a cell of the reachable set: a drawing
        # and a superset for pre-filtering grid points, not a certificate.
        centres = np.column_stack([gx.ravel(), gy.ravel()])
        mask = is_reachable(arm, centres, tol=cell / 2).reshape(gx.shape)
        _REGIONS[key] = ReachableRegion(mask, xs, ys, cell)
    return _REGIONS[key]


def regular_grid(bounds: np.ndarray, spacing: float) -> np.ndarray:
    """Points of the square lattice with the given spacing, anchored at the centre of the
    bounds, that lie inside the bounds. (n, 2), rows ordered by y then x."""
    centre = bounds.mean(axis=1)
    half = (bounds[:, 1] - bounds[:, 0]) / 2
    ix = np.arange(-math.floor(half[0] / spacing), math.floor(half[0] / spacing) + 1)
    iy = np.arange(-math.floor(half[1] / spacing), math.floor(half[1] / spacing) + 1)
    gx, gy = np.meshgrid(centre[0] + ix * spacing, centre[1] + iy * spacing)
    return np.column_stack([gx.ravel(), gy.ravel()])


def _kept(arm: Arm, bounds: np.ndarray, spacing: float, region: ReachableRegion) -> np.ndarray:
    pts = regular_grid(bounds, spacing)
    # Only points near the raster's reachable cells need an IK solve; the raster is coarse,
    # so keep a margin of two cells around it.
    ix = np.clip(np.round((pts[:, 0] - region.xs[0]) / region.cell_m).astype(int), 0, len(region.xs) - 1)
    iy = np.clip(np.round((pts[:, 1] - region.ys[0]) / region.cell_m).astype(int), 0, len(region.ys) - 1)
    near = _dilate(region.mask, 2)[iy, ix]
    pts = pts[near]
    return pts[is_reachable(arm, pts)]


def _dilate(mask: np.ndarray, cells: int) -> np.ndarray:
    out = mask.copy()
    for _ in range(cells):
        grown = out.copy()
        grown[1:, :] |= out[:-1, :]
        grown[:-1, :] |= out[1:, :]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        out = grown
    return out


def build_test_grid(arm: Arm, count: int = DEFAULT_COUNT) -> TestGrid:
    """The reachable points of the regular grid whose spacing gives the count closest to
    `count`. Deterministic; cached per arm and count within the process."""
    if not isinstance(count, int) or count < 1:
        raise ValueError(f"count: got {count!r}; allowed: an int >= 1")
    key = (_arm_key(arm), count)
    if key in _GRIDS:
        return _GRIDS[key]
    region = reachable_region(arm)
    bounds = _bounds(arm)
    estimate = math.sqrt(max(region.area_m2, region.cell_m**2) / count)
    tried: dict[float, np.ndarray] = {}

    def kept(h: float) -> int:
        tried[h] = _kept(arm, bounds, h, region)
        return len(tried[h])

    # Coarse scan around the estimate, then bisect the first bracket where the count
    # crosses the target (the count falls roughly as 1/h^2 but in steps, not smoothly).
    scan = [float(estimate * f) for f in np.exp(np.linspace(-_SCAN_SPREAD, _SCAN_SPREAD, _SCAN_STEPS))]
    counts = [kept(h) for h in scan]
    for i in range(len(scan) - 1):
        if counts[i] >= count > counts[i + 1]:
            lo, hi = scan[i], scan[i + 1]
            for _ in range(_BISECTIONS):
                mid = math.sqrt(lo * hi)
                if kept(mid) >= count:
                    lo = mid
                else:
                    hi = mid
            break
    spacing = min(tried, key=lambda h: (abs(len(tried[h]) - count), abs(math.log(h / estimate))))
    grid = TestGrid(arm.name, tried[spacing], spacing)
    grid.points.setflags(write=False)
    _GRIDS[key] = grid
    return grid


def test_grid(arm: Arm, count: int = DEFAULT_COUNT) -> np.ndarray:
    """(n, 2) goals of the fixed test grid (n close to count). See build_test_grid."""
    return build_test_grid(arm, count).points


test_grid.__test__ = False  # a library function, not a pytest test


# -- files ----------------------------------------------------------------------------------

GRID_COLUMNS = ("arm", "index", "x", "y")


def save_grid(path: str | Path, points: np.ndarray, arm_name: str) -> Path:
    """CSV with header arm,index,x,y; one row per goal, coordinates in m (repr precision)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(GRID_COLUMNS)
        for i, (x, y) in enumerate(np.asarray(points, dtype=float)):
            w.writerow([arm_name, i, repr(float(x)), repr(float(y))])
    return path


def load_grid(path: str | Path) -> tuple[str, np.ndarray]:
    """(arm name, (n, 2) points) from a file written by save_grid."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return "", np.empty((0, 2))
    names = {r["arm"] for r in rows}
    if len(names) != 1:
        raise ValueError(f"{path}: arm: got {sorted(names)}; allowed: one arm per grid file")
    rows.sort(key=lambda r: int(r["index"]))
    return names.pop(), np.array([[float(r["x"]), float(r["y"])] for r in rows])
