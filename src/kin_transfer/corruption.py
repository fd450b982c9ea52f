"""Corrupting transferred points on purpose (robustness studies) and the oracle filter.

`corrupt` damages a seeded random subset of mapped points (q, x) and says which ones it damaged;
`oracle_filter` keeps only points whose true error on the target arm is below a threshold
(Makondo & Rosman 2019 kept those under 0.005 m, 82.6% of the points; an oracle because it needs
the target's true kinematics, which a real robot does not have).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kin_common.errors import ConfigError
from kin_sim.arm import Arm

CORRUPTION_KINDS = ("gaussian_q", "gaussian_x", "swap", "region_offset", "region_rotation")


class Corrupted(NamedTuple):
    q: np.ndarray  # (n, d) copy, corrupted rows changed
    x: np.ndarray  # (n, m)
    mask: np.ndarray  # (n,) bool, True where the point was corrupted


class OracleFilter(NamedTuple):
    kept: np.ndarray  # (n,) bool
    share_kept: float
    errors: np.ndarray  # (n,) true error ||fk(clip(q)) - x|| in m


def _points(q, x) -> tuple[np.ndarray, np.ndarray]:
    q, x = np.array(q, dtype=float), np.array(x, dtype=float)
    if q.ndim != 2 or x.ndim != 2 or q.shape[0] != x.shape[0]:
        raise ValueError(f"q, x: got shapes {q.shape} and {x.shape}; allowed: (n, d) and (n, m), same n")
    return q, x


def corrupt(q, x, fraction: float, rng: np.random.Generator | int, kind: str = "gaussian_x",
            size: float = 0.01) -> Corrupted:
    """Corrupt round(fraction * n) points chosen uniformly without replacement.

    kind: "gaussian_q" adds N(0, size^2) (rad) to every joint of the chosen commands (not clipped:
    the learner sees what the corrupted transfer would hand it); "gaussian_x" adds N(0, size^2) (m)
    to the chosen positions; "swap" re-pairs the chosen commands with the chosen positions by a
    random cyclic shift, so every chosen q gets some other chosen point's x (size is ignored). A
    swap needs two points, so a subset of one is grown to two (mask reports the truth).
    Systematic kinds, which look like a wrong local map rather than noise: the chosen points
    are not uniform but one region, the round(fraction * n) points nearest in task space to a
    random mapped point; "region_offset" shifts all of them by one vector of length size (m),
    "region_rotation" turns them about the region's centre by size (rad).
    rng: a numpy Generator or an int seed. Inputs are not modified.
    """
    q, x = _points(q, x)
    if isinstance(fraction, bool) or not isinstance(fraction, int | float) or not 0 <= fraction <= 1:
        raise ConfigError("fraction", fraction, "a float in [0, 1]")
    if kind not in CORRUPTION_KINDS:
        raise ConfigError("kind", kind, " | ".join(CORRUPTION_KINDS))
    if isinstance(size, bool) or not isinstance(size, int | float) or not np.isfinite(size) or size < 0:
        raise ConfigError("size", size, "a finite float >= 0 (std: rad for gaussian_q, m for gaussian_x)")
    if isinstance(rng, int | np.integer) and not isinstance(rng, bool):
        rng = np.random.default_rng(int(rng))
    elif not isinstance(rng, np.random.Generator):
        raise ConfigError("rng", rng, "a numpy.random.Generator or an int seed")
    n = q.shape[0]
    k = int(round(fraction * n))
    if kind == "swap" and k == 1:
        k = 2 if n >= 2 else 0
    if kind.startswith("region") and k:
        centre = x[rng.integers(n)]
        idx = np.sort(np.argsort(np.linalg.norm(x - centre, axis=1), kind="stable")[:k])
    else:
        idx = np.sort(rng.choice(n, size=k, replace=False)) if k else np.empty(0, dtype=int)
    mask = np.zeros(n, dtype=bool)
    mask[idx] = True
    if kind == "region_offset" and k:
        direction = rng.normal(size=x.shape[1])
        x[idx] += size * direction / (np.linalg.norm(direction) or 1.0)
    elif kind == "region_rotation" and k:
        if x.shape[1] != 2:
            raise ConfigError("kind", kind, "a planar task space (2 columns of x) for region_rotation")
        c, s_ = np.cos(size), np.sin(size)
        centre = x[idx].mean(axis=0)
        x[idx] = (x[idx] - centre) @ np.array([[c, s_], [-s_, c]]) + centre
    elif kind == "gaussian_q":
        q[idx] += rng.normal(0.0, size, size=(k, q.shape[1]))
    elif kind == "gaussian_x":
        x[idx] += rng.normal(0.0, size, size=(k, x.shape[1]))
    elif k >= 2:
        # Why a cyclic shift of a random order: a plain permutation can leave points in place
        # (then they would be flagged corrupted but unchanged); a shift by 1..k-1 never does.
        order = rng.permutation(idx)
        shift = int(rng.integers(1, k))
        x[order] = x[np.roll(order, shift)]
    return Corrupted(q, x, mask)


def true_errors(q, x, target_arm: Arm, clip: bool = True) -> np.ndarray:
    """||target_arm.fk(q) - x|| per point; the command is clipped to the joint limits first (that
    is what the target would execute) unless clip=False."""
    q, x = _points(q, x)
    if q.shape[1] != target_arm.dof or x.shape[1] != 2:
        raise ValueError(f"q, x: got shapes {q.shape} and {x.shape}; allowed: (n, {target_arm.dof}) and (n, 2) for {target_arm.name}")
    qq = target_arm.clip(q) if clip else q
    return np.linalg.norm(target_arm.fk(qq) - x, axis=1)


def oracle_filter(q, x, target_arm: Arm, threshold: float = 0.005, clip: bool = True) -> OracleFilter:
    """Keep transferred points whose true error is below threshold (m); returns kept mask and share."""
    if isinstance(threshold, bool) or not isinstance(threshold, int | float) or not threshold > 0:
        raise ConfigError("threshold", threshold, "a float > 0 (metres), e.g. 0.005")
    err = true_errors(q, x, target_arm, clip)
    kept = err < threshold
    share = float(kept.mean()) if kept.size else 0.0
    return OracleFilter(kept, share, err)
