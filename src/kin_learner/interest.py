"""Active goal selection: a discretised competence-progress interest model.

In the spirit of SAGG-RIAC (Baranes & Oudeyer 2013): the task box is split into a fixed grid of
regions; every attempted target is scored by the robot's own attempt, competence
c = -|x_reached - x_target| / diagonal of the box; each region keeps its last `window`
competences, and its interest is the absolute competence progress over that window,
|mean(newer half) - mean(older half)|. A goal is drawn uniformly in the box with probability
`uniform_share`, else uniformly inside a region chosen with probability proportional to
interest. Regions with fewer than two attempts get the largest interest seen so far (an
optimistic prior, so that every region is tried before progress decides).

Regions whose competence no longer changes, because they are already mastered or because
they cannot be reached, lose interest; regions where the model is still improving get the goals.

Only the robot's own attempts and the task-space bounds go in (never a test grid). All
randomness comes from the generator given to the constructor.
"""

from __future__ import annotations

import math

import numpy as np

from kin_common.errors import ConfigError

__all__ = ["InterestModel"]


class InterestModel:
    """Competence-progress interest over a fixed grid of regions of the task box.

    Args:
      bounds: (m, 2) task box [[xmin, xmax], ...] the goals are drawn from.
      rng: numpy Generator, the only source of randomness.
      regions: cells per task-space axis (regions**m regions in all).
      window: competences kept per region (the progress compares its two halves).
      uniform_share: probability that a goal is drawn uniformly in the box instead.
    """

    def __init__(self, bounds, rng: np.random.Generator, regions: int = 6, window: int = 12,
                 uniform_share: float = 0.2):
        box = np.array(bounds, dtype=float)
        if box.ndim != 2 or box.shape[1] != 2 or not np.all(np.isfinite(box)) or np.any(box[:, 0] > box[:, 1]):
            raise ConfigError("bounds", np.asarray(bounds).tolist(), "(m, 2) finite pairs [lo, hi] with lo <= hi")
        if isinstance(regions, bool) or not isinstance(regions, int | np.integer) or not 1 <= regions <= 1000:
            raise ConfigError("regions", regions, "an int in [1, 1000] (cells per task-space axis)")
        if isinstance(window, bool) or not isinstance(window, int | np.integer) or not 2 <= window <= 100_000:
            raise ConfigError("window", window, "an int in [2, 100000]")
        ok = isinstance(uniform_share, int | float | np.floating) and not isinstance(uniform_share, bool)
        if not ok or not 0.0 <= uniform_share <= 1.0:
            raise ConfigError("uniform_share", uniform_share, "a probability in [0, 1]")
        self.bounds, self.rng = box, rng
        self.regions, self.window, self.uniform_share = int(regions), int(window), float(uniform_share)
        self.task_dim = box.shape[0]
        self.n_regions = self.regions**self.task_dim
        self._cell = (box[:, 1] - box[:, 0]) / self.regions
        self._lo_cell = [(float(lo), float(c)) for lo, c in zip(box[:, 0], self._cell, strict=True)]
        diagonal = float(np.linalg.norm(box[:, 1] - box[:, 0]))
        self._scale = diagonal if diagonal > 0 else 1.0
        self._history: list[list[float]] = [[] for _ in range(self.n_regions)]

    # -- regions ------------------------------------------------------------------------------
    def region_of(self, x) -> int:
        """Index of the region holding x (points outside the box go to the nearest region)."""
        # Plain floats: this runs once per sample, and numpy's per-call cost dominates at m = 2.
        index = 0
        for v, (lo, c) in zip(np.asarray(x, dtype=float).reshape(-1).tolist(), self._lo_cell, strict=True):
            i = math.floor((v - lo) / c) if c > 0 and math.isfinite(v) else 0
            index = index * self.regions + min(max(i, 0), self.regions - 1)
        return index

    def region_box(self, index: int) -> np.ndarray:
        """(m, 2) bounds of region `index`."""
        ix = np.array(np.unravel_index(int(index), (self.regions,) * self.task_dim))
        lo = self.bounds[:, 0] + ix * self._cell
        return np.stack([lo, lo + self._cell], axis=1)

    # -- competence and interest --------------------------------------------------------------
    def record(self, target, reached) -> float:
        """Score one attempt at `target` that ended at `reached`; returns its competence."""
        target = np.asarray(target, dtype=float).reshape(-1)
        reached = np.asarray(reached, dtype=float).reshape(-1)
        c = -math.dist(reached.tolist(), target.tolist()) / self._scale
        h = self._history[self.region_of(target)]
        h.append(c)
        if len(h) > self.window:
            del h[0]
        return c

    def interests(self) -> np.ndarray:
        """(n_regions,) interest: |competence progress| over each region's window; regions tried
        fewer than twice get the largest progress seen (1.0 before any)."""
        out = np.full(self.n_regions, np.nan)
        for i, h in enumerate(self._history):
            if len(h) >= 2:
                half = len(h) // 2
                out[i] = abs(sum(h[-half:]) - sum(h[:half])) / half
        tried = ~np.isnan(out)
        prior = float(out[tried].max()) if tried.any() else 1.0
        out[~tried] = prior if prior > 0 else 1.0
        return out

    def sample(self) -> np.ndarray:
        """Draw the next goal (m,)."""
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        if self.rng.random() < self.uniform_share:
            return self.rng.uniform(lo, hi)
        w = self.interests()
        total = float(w.sum())
        if not total > 0:  # no progress anywhere yet: nothing to prefer
            return self.rng.uniform(lo, hi)
        cell = self.region_box(self.rng.choice(self.n_regions, p=w / total))
        return self.rng.uniform(cell[:, 0], cell[:, 1])

    # -- resuming -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "history": [list(h) for h in self._history]}

    def load_state_dict(self, state: dict) -> None:
        if len(state["history"]) != self.n_regions:
            raise ValueError(f"interest state: got {len(state['history'])} regions; allowed: {self.n_regions}")
        self.rng.bit_generator.state = state["rng"]
        self._history = [[float(c) for c in h] for h in state["history"]]
