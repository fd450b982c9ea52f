"""Memory-based sensorimotor models: NN, WNN, NSWNN and a local-linear inverse model (LLM).

Every model stores its samples in a `SampleDatabase` and answers forward (q -> x) and inverse
(x -> q) queries from the neighbours it finds there (algorithms.md section 3). All models share
one API (see `MemoryModel`); `make_model` builds one from a name and validated parameters, and
`MODEL_PARAMS` describes the allowed parameters so that configs can be checked up front.

Pure numpy; no global state. Predictions never contain NaN and inverse predictions are clipped
to the joint limits.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from kin_common import origins
from kin_common.errors import ConfigError
from kin_common.validate import finite_rows
from kin_learner.database import SampleDatabase
from kin_learner.index import distances

__all__ = [
    "MODEL_PARAMS",
    "EmptyModelError",
    "LocalLinearModel",
    "MemoryModel",
    "NNModel",
    "NSWNNModel",
    "Param",
    "WNNModel",
    "age_kernel",
    "make_model",
    "thesis_log_weight",
    "validate_params",
]

# Batched queries compute a dense (queries x candidates) distance matrix when it is at most this
# many entries; beyond that they fall back to one database query per row (the database's own
# index is then the faster path).
_DENSE_MAX = 2_000_000
_BATCH_MIN = 8  # llm answers fewer goals one by one (the very numbers of inverse(), as babbling)
_EDGE = 1e-9  # rad: a joint this close to its limit makes llm's stacked rounds defer to inverse()
# Relative singular-value cut of the local-linear fits (llm): far above rounding (1e-16), far
# below any real spread of a neighbourhood.
_RCOND = 1e-9
# 1 - leverage below which a neighbour is all the evidence for a direction of its fit: no other
# neighbour checks it, so trim_score 'loo' never drops it (its leave-one-out miss is 0 / 0)
_LOO_MIN_FREEDOM = 1e-6


class EmptyModelError(RuntimeError):
    """A prediction was asked of a model that holds no samples (seed it with the home sample)."""


# --------------------------------------------------------------------------------------------
# Parameter descriptions
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Param:
    """One model parameter: its type, default and allowed range or choices."""

    kind: type  # int, float or str
    default: object
    low: float | None = None  # inclusive unless low_open
    high: float | None = None  # inclusive unless high_open
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    nullable: bool = False  # None is allowed (and means "derive from dof", see doc)
    doc: str = ""

    def allowed(self) -> str:
        if self.choices is not None:
            out = "one of " + ", ".join(repr(c) for c in self.choices)
        else:
            lo = "-inf" if self.low is None else repr(self.low)
            hi = "inf" if self.high is None else repr(self.high)
            lb = "(" if self.low_open or self.low is None else "["
            rb = ")" if self.high_open or self.high is None else "]"
            out = f"{'an int' if self.kind is int else 'a number'} in {lb}{lo}, {hi}{rb}"
        return out + (" or None" if self.nullable else "")

    def validate(self, name: str, value: object) -> object:
        if value is None and self.nullable:
            return None
        bad = ConfigError(name, value, self.allowed())
        if self.kind is str:
            if not isinstance(value, str) or value not in (self.choices or ()):
                raise bad
            return value
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise bad
        if self.kind is int:
            if float(value) != int(value):
                raise bad
            value = int(value)
        else:
            value = float(value)
            if not math.isfinite(value):
                raise bad
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            raise bad
        if self.high is not None and (value > self.high or (self.high_open and value == self.high)):
            raise bad
        return value


_K = Param(int, 3, low=1, doc="number of neighbours averaged")
_INVERSE_MODES = ("motor_neighbourhood", "explauto", "direct")
_INVERSE_MODE = Param(
    str,
    "motor_neighbourhood",
    choices=_INVERSE_MODES,
    doc="motor_neighbourhood: K motor neighbours of the nearest task-space hit (thesis 3.2.3); "
    "explauto: like it, around the task-space neighbour whose motor neighbourhood has the "
    "smallest std of |x_j - x*|; direct: K nearest in task space (breaks on redundant arms)",
)

MODEL_PARAMS: dict[str, dict[str, Param]] = {
    "nn": {},
    "wnn": {"k": _K, "inverse_mode": _INVERSE_MODE},
    "nswnn": {
        "k": _K,
        "inverse_mode": _INVERSE_MODE,
        "c": Param(float, 0.5, low=0.0, low_open=True, doc="age-kernel steepness"),
        "l": Param(float, 0.5, low=0.0, low_open=True,
                   doc="kernel scale: 'thesis' needs l < 1; 'rank'/'horizon': age at which K reaches 0"),
        "age": Param(
            str,
            "thesis",
            choices=("thesis", "rank", "horizon"),
            doc="thesis: w = 1 / (d K(t)) with integer age t = 1 (newest), 2, ... as printed in the "
            "thesis (with l = 0.5 a bounded discount, w from 1/d to e^-c/d); rank: w = K(a) / d, a = age rank / N "
            "(a window: weight 0 from a = l); horizon: a = own samples since insertion / H",
        ),
        "horizon": Param(int, 1000, low=1, doc="H of age='horizon', in own samples"),
        "apply_to": Param(
            str,
            "all",
            choices=("all", "transferred"),
            doc="which samples age; with 'transferred' the others keep age weight 1",
        ),
    },
    "llm": {
        "k": Param(int, None, low=2, nullable=True,
                   doc="motor neighbours per local fit; None: dof + 2 (degree 1), or the quadratic's "
                   "coefficients + 2 = (dof + 1)(dof + 2) / 2 + 2 (degree 2; at least its coefficients + 1)"),
        "degree": Param(int, 1, low=1, high=2,
                        doc="of the local fit x(q): 1, linear; 2, with every second-order term of the "
                        "joints too (centred on the neighbours' mean, as the linear fit), so the fit bends "
                        "with the arm and b, J at q_c are right where a linear fit's curvature error is "
                        "largest (near a straight arm). Not with trim"),
        "damping": Param(float, 0.03, low=0.0, doc="damped-least-squares lambda (m)"),
        "iterations": Param(int, 3, low=1, high=20, doc="local fit + step rounds, re-centred each time"),
        "max_step": Param(float, 0.3, low=0.0, low_open=True, doc="largest joint step per round (rad, 2-norm)"),
        "starts": Param(int, 1, low=1, high=50,
                        doc="start postures tried: the q of the nearest task-space samples, in order, until "
                        "one's predicted miss is below start_tolerance; the smallest predicted miss wins"),
        "start_tolerance": Param(float, 0.002, low=0.0,
                                 doc="predicted miss (m, the last local fit's) that ends the search over starts"),
        "spread_damping": Param(float, 0.0, low=0.0,
                                doc="extra damping (m/rad) of every step along the joint directions the local "
                                "fit's neighbours barely span: gamma^2 ((s_1 / s_j)^2 - 1) on the j-th principal "
                                "direction of the weighted neighbourhood (singular values s_1 >= s_j), so none "
                                "on a neighbourhood spread evenly; the slopes there are fitted to little. "
                                "0: off. When on, goals are answered one by one (not stacked)"),
        "trim": Param(str, "off", choices=("off", "transferred"),
                      doc="transferred: where the k + 1 nearest live neighbours include transferred samples, "
                      "the local fit is first made on those k + 1; if it misses a transferred one by more than "
                      "trim_tolerance, it is made again without the transferred one it misses most, so that "
                      "a wrong transferred point pulls it less; otherwise, and with off, the plain fit of "
                      "the k nearest"),
        "trim_tolerance": Param(float, 0.001, low=0.0, low_open=True,
                                doc="miss (m) of a transferred neighbour above which trim drops it"),
        "trim_score": Param(str, "residual", choices=("residual", "loo"),
                            doc="which transferred neighbour trim drops: residual, the one the k + 1 fit "
                            "misses most (a miss shrunk by the point's leverage); loo, the one whose removal "
                            "leaves the best fit of the others (largest w r^2 / (1 - h)), if their fit misses "
                            "it by more than trim_tolerance (r / (1 - h)); loo keeps a point no other "
                            "neighbour can check (h ~ 1)"),
    },
}


def validate_params(name: str, params: dict) -> dict:
    """Defaults merged with `params`, every value checked; raises ConfigError (a ValueError)."""
    if name not in MODEL_PARAMS:
        raise ConfigError("model", name, "one of " + ", ".join(repr(n) for n in MODEL_PARAMS))
    spec = MODEL_PARAMS[name]
    for key in params:
        if key not in spec:
            allowed = ", ".join(spec) if spec else "no parameters"
            raise ConfigError(f"{name}.{key}", params[key], f"a parameter of {name!r}: {allowed}")
    return {key: p.validate(f"{name}.{key}", params.get(key, p.default)) for key, p in spec.items()}


def age_kernel(a, c: float = 0.5, l: float = 0.5) -> np.ndarray:  # noqa: E741 (thesis symbol)
    """K(a) = exp(c - c / (1 - a/l)^2) for 0 <= a < l, 0 for a >= l. K(0) = 1."""
    return np.exp(_log_age_kernel(np.asarray(a, dtype=float), c, l))


def thesis_log_weight(t, c: float = 0.5, l: float = 0.5) -> np.ndarray:  # noqa: E741
    """log of the thesis's age factor 1 / K(t), K(t) = exp(c - c / (1 - t/l)^2), for integer
    ages t >= 1 (1 = newest) and 0 < l < 1 (so t / l > 1 and K is finite): with l = 0.5 it is
    0 at t = 1 and falls towards -c, i.e. w = 1 / (d K) falls from 1/d towards e^-c / d; a
    larger l (towards 1) weighs the newest samples far above the rest."""
    t = np.asarray(t, dtype=float)
    return -(c - c / (1.0 - t / l) ** 2)


def _log_age_kernel(a: np.ndarray, c: float, l: float) -> np.ndarray:  # noqa: E741
    # Kept in the log domain: K underflows to exactly 0 well before a reaches l (a/l = 0.97
    # already gives exp(-555)), and a weighted mean of all-underflowed weights would be 0/0.
    out = np.full(a.shape, -np.inf)
    live = a < l
    out[live] = c - c / (1.0 - a[live] / l) ** 2
    return out


# --------------------------------------------------------------------------------------------
# Shared machinery
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Candidates:
    """Which samples a query may use: index >= min_index and (if given) mask[index]."""

    min_index: int = 0
    mask: np.ndarray | None = None  # bool over all samples

    def indices(self, n: int) -> np.ndarray:
        idx = np.arange(self.min_index, n, dtype=np.int64)
        return idx if self.mask is None else idx[self.mask[idx]]

    def accept(self):
        if self.mask is None:
            return None
        mask = self.mask
        return lambda idx: mask[idx]


_ALL = _Candidates()


def _distances(P: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distances (n, N) between the rows of P and pts by the index's own formula
    (kin_learner.index.distances), so a dense search orders and ties like the database's."""
    return distances(pts[None, :, :], P[:, None, :])


def _k_smallest(d: np.ndarray, k: int, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest of each row of d (n, N) in ascending order, ties to the lower column (the
    older sample): (distances, idx[columns]), exactly what a stable full argsort gives; the
    stacked form of kin_learner.index.topk. A partition finds them in O(N); rows with a tie
    across the k-th place take the full sort."""
    n, N = d.shape
    if k >= N or k > 64:
        order = np.argsort(d, axis=1, kind="stable")[:, :k]
    else:
        part = np.sort(np.argpartition(d, k - 1, axis=1)[:, :k], axis=1)  # columns, ascending
        within = np.take_along_axis(d, part, axis=1)
        order = np.take_along_axis(part, np.argsort(within, axis=1, kind="stable"), axis=1)
        tied = (d <= within.max(axis=1, keepdims=True)).sum(axis=1) > k
        if tied.any():
            order[tied] = np.argsort(d[tied], axis=1, kind="stable")[:, :k]
    return np.take_along_axis(d, order, axis=1), idx[order]


def _weighted_mean(values: np.ndarray, dist: np.ndarray, log_age: np.ndarray | None) -> np.ndarray:
    """Per row, the mean of values (n, k, D) weighted by age(j) / dist(j); (n, D).

    A row with exact hits (dist == 0) returns the age-weighted mean of those hits only, which is
    the limit of the weights as the distance goes to 0 (plain mean when there is no age).
    Weights are normalised by their row maximum in the log domain, so they never all underflow.
    """
    exact = dist == 0.0
    if not exact.any():  # the usual case, with fewer numpy calls (same values: -y == 0 - y)
        log_w = -np.log(dist) if log_age is None else log_age - np.log(dist)
    else:
        log_age = np.zeros(dist.shape) if log_age is None else log_age
        with np.errstate(divide="ignore"):
            log_w = log_age - np.log(dist)
        hit_rows = exact.any(axis=1)
        log_w[hit_rows] = np.where(exact[hit_rows], log_age[hit_rows], -np.inf)
    log_w -= log_w.max(axis=1, keepdims=True)
    w = np.exp(log_w)
    return np.einsum("nk,nkd->nd", w, values) / w.sum(axis=1)[:, None]


class MemoryModel:
    """Base of all models: a sample database plus forward/inverse prediction.

    API (same for every model):
      update(q, x, origin=OWN) -> int            add one sample, returns its database index
      update_batch(Q, X, origin=OWN) -> (n,) int add many (origin: scalar or (n,))
      inverse(x) -> (dof,)   inverse_batch(X) -> (n, dof)   clipped to the joint limits
      forward(q) -> (task_dim,)   forward_batch(Q) -> (n, task_dim)
      len(model), model.database, model.params() -> dict for logging
    """

    name = "base"

    def __init__(self, dof: int, limits, task_dim: int = 2, database: SampleDatabase | None = None, **params):
        if isinstance(dof, bool) or not isinstance(dof, int | np.integer) or dof < 1:
            raise ConfigError("dof", dof, "an int >= 1")
        self.dof = int(dof)
        lim = np.array(limits, dtype=float)
        if lim.shape != (self.dof, 2) or not np.all(np.isfinite(lim)) or np.any(lim[:, 0] > lim[:, 1]):
            raise ConfigError("limits", np.asarray(limits).tolist(), f"{self.dof} finite pairs [lo, hi] with lo <= hi")
        lim.setflags(write=False)
        self.limits = lim
        if database is None:
            database = SampleDatabase(self.dof, int(task_dim))
        elif database.dof != self.dof or database.task_dim != task_dim:
            raise ConfigError("database", f"dof={database.dof}, task_dim={database.task_dim}",
                              f"a SampleDatabase with dof={self.dof}, task_dim={task_dim}")
        self.task_dim = int(task_dim)
        self.database = database
        self._params = validate_params(self.name, params)

    @classmethod
    def for_arm(cls, arm, **params) -> MemoryModel:
        """A model sized for a `kin_sim.Arm` (dof, its joint limits, planar task space)."""
        return cls(arm.dof, arm.limits, task_dim=2, **params)

    def params(self) -> dict:
        return {"model": self.name, "dof": self.dof, "task_dim": self.task_dim, **self._params}

    def __len__(self) -> int:
        return len(self.database)

    def __repr__(self) -> str:
        kw = ", ".join(f"{k}={v!r}" for k, v in self._params.items())
        return f"{type(self).__name__}(dof={self.dof}, n={len(self)}{', ' if kw else ''}{kw})"

    # -- learning ---------------------------------------------------------------------------
    def update(self, q, x, origin: int = origins.OWN) -> int:
        if type(origin) is int and origin in origins.NAMES:  # the per-sample path: no array checks
            return self.database.add(q, x, origin)
        return int(self.update_batch(np.asarray(q, float)[None], np.asarray(x, float)[None], origin)[0])

    def update_batch(self, Q, X, origin=origins.OWN) -> np.ndarray:
        org = np.asarray(origin)
        if not np.all(np.isin(org, list(origins.NAMES))):
            raise ConfigError("origin", org.tolist(), "values in " + ", ".join(f"{k} ({v})" for k, v in origins.NAMES.items()))
        return self.database.add_batch(Q, X, org)

    # -- prediction -------------------------------------------------------------------------
    def inverse(self, x) -> np.ndarray:
        X = finite_rows(x, self.task_dim, "x", single=True)
        self._require_samples()
        return np.clip(self._inverse_one(X[0]), self.limits[:, 0], self.limits[:, 1])

    def inverse_batch(self, X) -> np.ndarray:
        X = finite_rows(X, self.task_dim, "X")
        self._require_samples()
        if X.shape[0] == 0:
            return np.empty((0, self.dof))
        return np.clip(self._inverse(X), self.limits[:, 0], self.limits[:, 1])

    def forward(self, q) -> np.ndarray:
        return self.forward_batch(finite_rows(q, self.dof, "q", single=True))[0]

    def forward_leaving_out(self, q, index: int) -> np.ndarray:
        """forward(q) as if row `index` were not in the database: how well the other samples
        predict one (a leave-one-out check; kin_learner.trust's fallback). Every search of
        the prediction skips the row; nothing else changes."""
        Q = finite_rows(q, self.dof, "q", single=True)
        db = self.database
        if isinstance(index, bool) or not isinstance(index, int | np.integer) or not 0 <= index < len(db):
            raise ValueError(f"index: got {index!r}; allowed: a row 0..{len(db) - 1}")
        if db.live_count - (0 if db.retired[index] else 1) == 0:
            raise EmptyModelError(f"{self.name}: no sample but the one left out")
        self._left_out = int(index)
        try:
            return self._forward(Q)[0]
        finally:
            self._left_out = None

    _left_out: int | None = None  # the row forward_leaving_out hides from the searches

    def _search(self, query, p, k: int, **kw):
        """query(p, k, **kw) (a database nearest_* search) without the left-out row
        (forward_leaving_out): the k + 1 nearest with that row dropped, else the first k. The
        same answer as a search filtered to skip it, at about half the cost."""
        if self._left_out is None:
            return query(p, k, **kw)
        dist, idx = query(p, k + 1, **kw)
        keep = idx != self._left_out
        if keep.all():
            return dist[:k], idx[:k]
        return dist[keep], idx[keep]

    def forward_batch(self, Q) -> np.ndarray:
        Q = finite_rows(Q, self.dof, "Q")
        self._require_samples()
        if Q.shape[0] == 0:
            return np.empty((0, self.task_dim))
        return self._forward(Q)

    def prefetch_inverse(self, x, q_expected=None) -> None:
        """Do ahead of time what inverse(x) will search, while the caller waits for the sample
        it will add first (commanded q_expected, if known); inverse(x) then only merges in the
        rows added since and returns exactly what it would have without this. Models whose
        inverse search cannot be prefetched ignore it."""

    def _inverse(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _inverse_one(self, x: np.ndarray) -> np.ndarray:
        """_inverse of one goal (d,); models override it where a leaner path gives the same
        values (babbling asks one goal per sample)."""
        return self._inverse(x[None])[0]

    def _forward(self, Q: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    # -- helpers ----------------------------------------------------------------------------
    def _prefetch_hit_and_neighbourhoods(self, x, q_expected, k: int, min_index: int = 0, k_x: int = 1) -> None:
        """Prefetch the k_x nearest task-space samples to x and the k-neighbourhood of the
        nearest one's q, and the k-neighbourhood of q_expected (if given): in case the coming
        sample becomes the hit."""
        db = self.database
        _, near = db.prefetch_x(x, k_x, min_index)  # the database checks the points
        if near.size:
            db.prefetch_q(db.q[near[0]], k, min_index)
        if q_expected is not None:
            db.prefetch_q(q_expected, k, min_index)

    def _require_samples(self) -> None:
        if self.database.live_count == 0:  # (retired rows are not samples to answer from)
            raise EmptyModelError(f"{self.name}: the model holds no samples; add one (e.g. the home posture) first")

    def _knn(self, space: str, P: np.ndarray, k: int, cand: _Candidates = _ALL, wide_dense: bool = True,
             dense_max: int = _DENSE_MAX):
        """k nearest candidates of every row of P in 'x' or 'q' space: (dist, idx), each (n, k').

        k' = min(k, number of candidates) is the same for every row. Order: ascending distance,
        ties broken towards the older sample, exactly like SampleDatabase.nearest_*.
        The dense distance matrix serves batches of at most `dense_max` entries; wide_dense=False:
        not for points of 8+ dimensions (for a few neighbours, the index row by row is cheaper).
        """
        db = self.database
        n_db = len(db)
        pts = db.x if space == "x" else db.q
        if P.shape[0] > 1 and P.shape[0] * (n_db - cand.min_index) <= dense_max and (wide_dense or pts.shape[1] < 8):
            idx = cand.indices(n_db)
            if db.retired_count:
                idx = idx[~db.retired[idx]]
            if self._left_out is not None:
                idx = idx[idx != self._left_out]
            k = min(k, idx.size)
            if k == 0:
                return np.empty((P.shape[0], 0)), np.empty((P.shape[0], 0), dtype=np.int64)
            return _k_smallest(_distances(P, pts[idx]), k, idx)
        query = db.nearest_x if space == "x" else db.nearest_q
        accept = cand.accept()
        if P.shape[0] == 1:  # the babbling path: one goal
            d, i = self._search(query, P[0], k, min_index=cand.min_index, accept=accept)
            return d[None], i[None]
        res = [self._search(query, p, k, min_index=cand.min_index, accept=accept) for p in P]
        return np.stack([r[0] for r in res]), np.stack([r[1] for r in res])


class NNModel(MemoryModel):
    """Single nearest neighbour: inverse = q of the nearest x, forward = x of the nearest q."""

    name = "nn"

    def _inverse(self, X):
        _, idx = self._knn("x", X, 1)
        return self.database.q[idx[:, 0]]

    def _forward(self, Q):
        _, idx = self._knn("q", Q, 1)
        return self.database.x[idx[:, 0]].copy()


class WNNModel(MemoryModel):
    """Weighted nearest neighbours, w_j = 1 / d_j, K neighbours (thesis 3.2.3).

    Inverse of x* depends on `inverse_mode` (see MODEL_PARAMS); in every mode the weights are
    1 / |x_j - x*| over the neighbours used. Forward of q*: K nearest q_j, weights 1 / |q_j - q*|.
    Exact hits (distance 0) among the neighbours used: their plain mean.
    """

    name = "wnn"

    # Hooks for NSWNN: which samples may be used and their log age weight (None: all weigh 1).
    def _candidates(self) -> _Candidates:
        return _ALL

    def _log_age(self, idx: np.ndarray) -> np.ndarray | None:
        return None

    def _inverse(self, X):
        db, k, cand = self.database, self._params["k"], self._candidates()
        Q, Xs = db.q, db.x
        mode = self._params["inverse_mode"]
        if mode == "direct":
            dist, idx = self._knn("x", X, k, cand)
            return _weighted_mean(Q[idx], dist, self._log_age(idx))
        if mode == "motor_neighbourhood":
            _, near = self._knn("x", X, 1, cand)
            _, idx = self._knn("q", Q[near[:, 0]], k, cand)
        else:  # explauto: pick among the K task-space neighbours the most consistent neighbourhood
            n = X.shape[0]
            _, centres = self._knn("x", X, k, cand)  # (n, kc)
            kc = centres.shape[1]
            _, hood = self._knn("q", Q[centres.reshape(-1)], k, cand)  # (n*kc, kh)
            hood = hood.reshape(n, kc, -1)
            err = np.linalg.norm(Xs[hood] - X[:, None, None, :], axis=3)  # (n, kc, kh)
            best = np.argmin(err.std(axis=2), axis=1)  # first (nearest) candidate on ties
            idx = hood[np.arange(n), best]
        dist = np.linalg.norm(Xs[idx] - X[:, None, :], axis=2)
        return _weighted_mean(Q[idx], dist, self._log_age(idx))

    def _inverse_one(self, x):
        if self._params["inverse_mode"] != "motor_neighbourhood":
            return self._inverse(x[None])[0]
        # _inverse for one row, without the batch bookkeeping; the same operations on the same
        # numbers, so the same result to the bit (tests compare the two paths).
        db, cand = self.database, self._candidates()
        accept = cand.accept()
        _, near = db.nearest_x(x, 1, cand.min_index, accept)
        q_all = db.q
        _, idx = db.nearest_q(q_all[near[0]], self._params["k"], cand.min_index, accept)
        dist = np.linalg.norm(db.x.take(idx, axis=0) - x, axis=1)
        log_age = self._log_age(idx)
        return _weighted_mean(q_all.take(idx, axis=0)[None], dist[None], None if log_age is None else log_age[None])[0]

    def prefetch_inverse(self, x, q_expected=None) -> None:
        # _inverse_one's two searches: the task-space hit, then its motor neighbourhood; and the
        # neighbourhood of the commanded q, in case the coming sample becomes the hit (with
        # q_reached == q_expected, as in kinematic mode). Candidate masks change with every
        # sample (apply_to='transferred'), so only a min_index cut is prefetched; a larger
        # min_index at query time is handled by the merge.
        if self._params["inverse_mode"] != "motor_neighbourhood" or not len(self) or \
                self._params.get("apply_to", "all") != "all":  # (building that mask costs O(n))
            return
        self._prefetch_hit_and_neighbourhoods(x, q_expected, self._params["k"], self._candidates().min_index)

    def _forward(self, Q):
        dist, idx = self._knn("q", Q, self._params["k"], self._candidates())
        return _weighted_mean(self.database.x[idx], dist, self._log_age(idx))


class NSWNNModel(WNNModel):
    """Non-stationary WNN (thesis 3.2.4, algorithms.md 3).

    'thesis' (default): w = 1 / (d K(t)) as printed, integer age t_i = N - i (newest 1); every
    sample stays a candidate; with l = 0.5 older ones weigh up to e^-c less (thesis_log_weight).
    The windowed variants weigh w = K(a) / d with K(a) = exp(c - c / (1 - a/l)^2), 0 from a = l.
    Age a_i: 'rank' -> (N - i) / N for sample i of N (newest 1/N, oldest 1); 'horizon' ->
    (own_count - added_at_i) / H, own samples since insertion. Only samples with a < l (K > 0)
    are neighbours; a_i falls with i in both modes, so they are exactly those with
    i >= min_index. apply_to='transferred': only TRANSFERRED samples age; OWN and
    CORRESPONDENCE samples (measured on this robot) keep K = 1 and are always candidates.

    Fallback: if no sample has K > 0 (with the defaults: fewer than 3 samples in 'rank' mode,
    or only stale transferred samples), the prediction is plain WNN over all samples.
    """

    name = "nswnn"

    def __init__(self, dof, limits, task_dim=2, database=None, **params):
        super().__init__(dof, limits, task_dim, database, **params)
        if self._params["age"] == "thesis" and not self._params["l"] < 1.0:
            # t / l must exceed 1 for every integer age t >= 1, or K(t) hits exp(-inf) at t = l
            raise ConfigError("nswnn.l", self._params["l"], "a number in (0, 1) with age='thesis'")

    def _ages(self, idx: np.ndarray) -> np.ndarray:
        db = self.database
        if self._params["age"] == "rank":
            n = len(db)
            return (n - idx) / n
        return (db.own_count - db.added_at[idx]) / self._params["horizon"]

    def _first_live_index(self) -> int:
        """Smallest i with a_i < l (ages fall with i, so bisect on the exact predicate)."""
        lo, hi, l = 0, len(self.database), self._params["l"]  # noqa: E741
        while lo < hi:
            mid = (lo + hi) // 2
            if self._ages(np.array([mid]))[0] < l:
                hi = mid
            else:
                lo = mid + 1
        return lo

    def _candidates(self) -> _Candidates:
        if self._params["age"] == "thesis":
            return _ALL  # a discount, not a window: every sample stays a neighbour
        db = self.database
        n = len(db)
        first = self._first_live_index()
        dead = db.retired if db.retired_count else None
        if self._left_out is not None:  # forward_leaving_out: the hidden row is no candidate either
            dead = np.zeros(n, dtype=bool) if dead is None else dead.copy()
            dead[self._left_out] = True
        if self._params["apply_to"] == "all":
            if first < n and (dead is None or not dead[first:].all()):
                return _Candidates(min_index=first)
            return _ALL
        mask = db.origin != origins.TRANSFERRED
        mask[first:] = True
        if dead is not None:
            mask &= ~dead
        return _Candidates(mask=mask) if mask.any() else _ALL

    def _log_age(self, idx: np.ndarray) -> np.ndarray | None:
        if self._params["age"] == "thesis":
            log_k = thesis_log_weight(len(self.database) - idx, self._params["c"], self._params["l"])
        else:
            log_k = _log_age_kernel(self._ages(idx), self._params["c"], self._params["l"])
        if self._params["apply_to"] == "transferred":
            log_k = np.where(self.database.origin[idx] == origins.TRANSFERRED, log_k, 0.0)
        if not np.all(np.isfinite(log_k)):
            return None  # fallback (no live sample): plain WNN weights over all samples
        return log_k


class LocalLinearModel(MemoryModel):
    """Local-linear inverse model.

    Inverse of x*: start at q_c = q of the nearest task-space sample; each round fit
    x ~ b + J (q - q_c) to the K nearest motor neighbours of q_c (weighted least squares, Gaussian
    weights with the neighbourhood radius as bandwidth), take the damped-least-squares step
    dq = J^T (J J^T + lambda^2 I)^-1 (x* - b), shorten it to max_step, clip to the limits and
    re-centre. Stops early when the step is negligible. With fewer than dof + 1 samples (no local
    fit possible) it answers like NN. K defaults to dof + 2. Forward of q*: b of the local fit at q* (LWLR), or WNN
    when too few samples. With degree 2 the local fit is quadratic in the joints (K defaults to
    its (dof + 1)(dof + 2) / 2 coefficients + 2; a linear fit while no more samples than
    coefficients are near, where a quadratic would interpolate them exactly).
    """

    name = "llm"

    def __init__(self, dof, limits, task_dim=2, database=None, **params):
        super().__init__(dof, limits, task_dim, database, **params)
        # dof + 2: one more than a fit needs. On exact (noise-free) kinematics a tighter
        # neighbourhood wins: the linearisation error grows with its radius squared (bench:
        # 2*dof+2 gave 0.0063 m vs 0.0047 m on the two-link arm).
        self._quadratic = self._params["degree"] == 2
        # coefficients per output of the local fit: intercept, slopes, and with degree 2 the
        # d (d + 1) / 2 second-order terms
        self._n_coef = quadratic_coefficients(self.dof) if self._quadratic else self.dof + 1
        self._k = self._params["k"] or self._n_coef + (2 if self._quadratic else 1)
        if self._quadratic and self._k <= self._n_coef:  # an exact interpolation: |J| in the 1000s
            raise ConfigError("llm.k", self._k, f"an integer >= (dof + 1)(dof + 2) / 2 + 1 = {self._n_coef + 1} (a "
                              f"local quadratic fit's coefficients, and one more) with degree 2, or null for {self._n_coef + 2}")
        if self._k < self._n_coef:  # every fit would fail and the model answer like NN
            raise ConfigError("llm.k", self._k, f"an integer >= dof + 1 = {self.dof + 1} (a local linear "
                              "fit needs dof + 1 neighbours), or null for dof + 2")
        self._trim = self._params["trim"] == "transferred"
        if self._trim and self._quadratic:
            raise ConfigError("llm.trim", self._params["trim"], "off with degree 2 (the trimmed fits are linear)")
        self._trim_loo = self._params["trim_score"] == "loo"

    def params(self) -> dict:
        return {**super().params(), "k_effective": self._k}

    def _fit(self, q_c: np.ndarray):
        """(b, J) of the local linear map around q_c, or None if too few samples."""
        db = self.database
        if self._trim:
            # one search: its first k are the k nearest
            dist, idx = self._nearest_q(q_c, self._k + 1)
            transferred = db.origin[idx] == origins.TRANSFERRED
            if idx.size == self._k + 1 and transferred.any():
                return self._fit_trimmed(q_c, dist, idx, transferred)
            dist, idx = dist[: self._k], idx[: self._k]
        else:
            dist, idx = self._nearest_q(q_c, self._k)
        if idx.size < self.dof + 1:
            return None
        return self._local_fit(q_c, dist, idx)

    def _nearest_q(self, q_c, k: int):
        return self._search(self.database.nearest_q, q_c, k)

    def _fit_trimmed(self, q_c, dist, idx, transferred):
        """The fit of the k + 1 neighbours, made again without the transferred one whose
        position it misses most, if that miss is above trim_tolerance; otherwise the plain fit
        of the k nearest. The tolerance keeps rounding out of the choice: residuals of a fit
        that fits are noise, and their order means nothing. With trim_score 'residual' the
        most-missed point is often, not always, the wrong one, because a point's own residual is
        shrunk by its leverage (docs/results.md section 6); 'loo' drops the one whose removal
        leaves the best fit of the others, which on an exact map with one moved point is it."""
        if idx.size - 1 < self.dof + 1:  # k neighbours cannot carry a fit: as the plain path
            return None
        full = self._local_fit(q_c, dist, idx, residuals=True, leverage=self._trim_loo)
        if full is not None:
            miss = full[2]
            if self._trim_loo:
                # Weighted least squares: leaving point i out lowers the weighted squared
                # residuals by w_i r_i^2 / (1 - h_ii), and the fit of the others misses it by
                # r_i / (1 - h_ii). The point whose removal leaves the best fit of the rest is
                # dropped (on an exact map with one point moved that is the moved one), if the
                # others miss it by more than the tolerance. A point with h ~ 1 is all the
                # evidence for a direction: no other neighbour checks it, so it is kept.
                free = 1.0 - full[3]
                checked = transferred & (free > _LOO_MIN_FREEDOM)
                free = np.where(checked, free, 1.0)
                gain = np.where(checked, full[4] * miss / np.sqrt(free), -1.0)
                worst = int(np.argmax(gain))
                if checked.any() and miss[worst] / free[worst] > self._params["trim_tolerance"]:
                    keep = np.arange(idx.size) != worst
                    return self._local_fit(q_c, dist[keep], idx[keep])
                return self._local_fit(q_c, dist[:-1], idx[:-1])
            resid = np.where(transferred, miss, -1.0)
            if resid.max() > self._params["trim_tolerance"]:
                keep = np.arange(idx.size) != int(np.argmax(resid))
                return self._local_fit(q_c, dist[keep], idx[keep])
        return self._local_fit(q_c, dist[:-1], idx[:-1])

    def _local_fit(self, q_c, dist, idx, residuals: bool = False, leverage: bool = False):
        """(b, J) of the weighted fit to neighbours idx, with each neighbour's |x - fit| if
        `residuals`, and each one's leverage (the hat matrix's diagonal, lstsq's rank cut) and
        square-root weight if `leverage` too; None if it overflows."""
        if self._quadratic and idx.size > self._n_coef:
            if residuals or leverage:  # only trim asks, and trim is refused with degree 2
                raise ValueError("llm: residuals and leverage are those of the linear fit (degree 1)")
            return self._quadratic_fit(q_c, dist, idx)
        db = self.database
        sw = _fit_weights(dist)
        q_nb = db.q[idx]
        # Centre on the weighted mean: the intercept column is then orthogonal to the slopes,
        # so directions the neighbours do not span get J = 0 (min-norm) instead of leaking into
        # the intercept, and b at q_c stays an extrapolation of the local mean.
        q_mean = (sw**2) @ q_nb / (sw**2).sum()
        design = np.hstack([np.ones((idx.size, 1)), q_nb - q_mean]) * sw[:, None]
        # rcond: slopes along directions the neighbours barely span (e.g. transferred points
        # clipped to a joint limit, whose column differs only by rounding) are cut to 0 instead
        # of fitted to noise, which gave entries of ~1e12 in J.
        coef, *_ = np.linalg.lstsq(design, db.x[idx] * sw[:, None], rcond=_RCOND)
        J = coef[1:].T  # (m, d)
        b = coef[0] + J @ (q_c - q_mean)  # prediction at q_c (m,)
        if not (np.isfinite(b).all() and np.isfinite(J).all()):  # overflow on extreme spreads
            return None
        if not residuals:
            return b, J
        miss = np.linalg.norm(db.x[idx] - (coef[0] + (q_nb - q_mean) @ coef[1:]), axis=1)
        if not leverage:
            return b, J, miss
        u, sv, _ = np.linalg.svd(design, full_matrices=False)
        kept = sv > _RCOND * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.shape, dtype=bool)
        return b, J, miss, (u[:, kept] ** 2).sum(axis=1), sw

    def _quadratic_fit(self, q_c, dist, idx):
        """(b, J) at q_c of the weighted local quadratic x ~ c0 + C1 u + C2 (u_i u_j, i <= j) with
        u = (q - q_mean) / h: centred on the neighbours' weighted mean as the linear fit is (so
        directions they do not span get the min-norm 0 instead of leaking into the intercept,
        e.g. neighbours all clipped to one joint limit) and scaled by h, the farthest neighbour's
        distance, so that lstsq's rank cut sees slopes and curvature at one size. b and J are the
        polynomial's value and gradient at v = (q_c - q_mean) / h (J divided by h). None if it
        overflows."""
        db = self.database
        sw = _fit_weights(dist)
        h = dist[-1] if dist[-1] > 0 else 1.0
        q_nb = db.q[idx]
        q_mean = (sw**2) @ q_nb / (sw**2).sum()
        design = _quadratic_design((q_nb - q_mean) / h, sw)
        coef, *_ = np.linalg.lstsq(design, db.x[idx] * sw[:, None], rcond=_RCOND)
        b, J = _quadratic_at(coef[None], ((q_c - q_mean) / h)[None], self.dof, h)
        b, J = b[0], J[0]
        if not (np.isfinite(b).all() and np.isfinite(J).all()):
            return None
        return b, J

    def _inverse(self, X):
        _, near = self._knn("x", X, self._params["starts"])
        if X.shape[0] < _BATCH_MIN or self._params["spread_damping"] > 0:
            rows = range(X.shape[0])
            out = np.empty((X.shape[0], self.dof))
        else:
            out, fragile = self._solve_from_batch(X, near)
            rows = np.flatnonzero(fragile)
        for row in rows:  # goal by goal: the very numbers of inverse(), as babbling
            out[row] = self._solve_from(X[row], near[row])
        return out

    def _inverse_one(self, x):
        # the single-row search (the one prefetch_inverse answers ahead); same index, same q
        _, near = self.database.nearest_x(x, self._params["starts"])
        return self._solve_from(x, near)

    def _solve_from(self, goal: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """The answer of the start (q of a nearest task-space sample, nearest first) whose
        predicted miss is smallest; later starts are tried only while none is below
        start_tolerance, so an answer the local fit already trusts costs one solve."""
        best_q, best_miss = None, np.inf
        for i0 in starts:
            q, miss = self._solve(goal, i0)
            if best_q is None or miss < best_miss:
                best_q, best_miss = q, miss
            if best_miss < self._params["start_tolerance"]:
                break
        return best_q

    def prefetch_inverse(self, x, q_expected=None) -> None:
        # the first round's searches: the task-space hit and its motor neighbourhood, and the
        # commanded q's neighbourhood in case the coming sample becomes the hit. Later rounds
        # start where the first one's step lands, which is not known ahead.
        if len(self):
            self._prefetch_hit_and_neighbourhoods(x, q_expected, self._k, k_x=self._params["starts"])

    def _solve(self, goal: np.ndarray, i0) -> tuple[np.ndarray, float]:
        """The damped-least-squares rounds from the q of sample i0 towards goal: (q, predicted
        miss), the miss by the last local fit's linear prediction at q (inf without a fit)."""
        db, lo, hi = self.database, self.limits[:, 0], self.limits[:, 1]
        lam2 = self._params["damping"] ** 2
        max_step = self._params["max_step"]
        gamma = self._params["spread_damping"]
        q_c = db.q[i0].copy()
        miss = np.inf
        for _ in range(self._params["iterations"]):
            fit = self._fit(q_c)
            if fit is None:
                break
            b, J = fit
            if gamma > 0:
                dq = self._spread_step(J, goal - b, q_c, lam2, self._spread_penalty(q_c, gamma))
            else:
                dq = self._dls_step(J, goal - b, q_c, lam2)
            norm = np.linalg.norm(dq)
            if norm > max_step:
                dq *= max_step / norm
            q_new = np.clip(q_c + dq, lo, hi)
            miss = float(np.linalg.norm(goal - b - J @ (q_new - q_c)))
            q_c = q_new
            if norm < 1e-6:  # converged: the remaining rounds would not move q
                break
        return q_c, miss

    # -- the same rounds for many goals at once (an evaluation's grid) ----------------------
    # Goal by goal, an answer costs ~30 small numpy calls per round; stacked, one call serves
    # every goal. The arithmetic is the same (SVD least squares with lstsq's rcond, the same
    # damped step, limits, early stops per goal), so answers agree with inverse() to rounding,
    # except where rounding decides a branch: a step ending within _EDGE of a limit is clipped
    # onto it or not (and a joint exactly on its limit is frozen there next round), a joint on
    # its limit is frozen or not by the sign of a step component of ~0, a step at the
    # convergence threshold stops the rounds or not, and two starts' predicted misses (or one
    # and start_tolerance) within rounding pick the winner. Such goals ("fragile") are answered
    # goal by goal instead, so an evaluation gives the numbers inverse() gives, to rounding
    # (amplified by rank-deficient fits; near-ties of neighbours after a rounded step, or of a
    # singular value and the cut, are not looked for).
    def _solve_from_batch(self, X: np.ndarray, near: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = X.shape[0]
        out, best = np.empty((n, self.dof)), np.full(n, np.inf)
        fragile = np.zeros(n, dtype=bool)
        todo = np.arange(n)
        tol = self._params["start_tolerance"]
        for s in range(near.shape[1]):
            q, miss, frail = self._solve_batch(X[todo], near[todo, s])
            prev = best[todo]
            take = (miss < prev) | (s == 0)
            out[todo[take]], best[todo[take]] = q[take], miss[take]
            # which start wins, and whether the search goes on, compare rounded misses
            frail |= _within_rounding(best[todo], tol) | ((s > 0) & _within_rounding(miss, prev))
            fragile[todo[frail]] = True
            todo = todo[~(best[todo] < tol) & ~fragile[todo]]
            if todo.size == 0:
                break
        return out, fragile

    def _solve_batch(self, G: np.ndarray, i0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        lam2 = self._params["damping"] ** 2
        max_step = self._params["max_step"]
        Q = self.database.q[i0].copy()
        miss = np.full(G.shape[0], np.inf)
        fragile = np.zeros(G.shape[0], dtype=bool)
        active = np.arange(G.shape[0])
        for _ in range(self._params["iterations"]):
            qa = Q[active]
            b, J, ok = self._fit_batch(qa)
            active, qa, b, J = active[ok], qa[ok], b[ok], J[ok]  # no fit: that goal's rounds end
            if active.size == 0:
                break
            dq, frail = self._dls_step_batch(J, G[active] - b, qa, lam2)
            norm = np.linalg.norm(dq, axis=1)
            long = norm > max_step
            dq[long] *= (max_step / norm[long])[:, None]
            q_pre = qa + dq
            # a step that ends within _EDGE of a limit is clipped onto it or not by rounding
            frail |= ((np.abs(q_pre - lo) <= _EDGE) | (np.abs(q_pre - hi) <= _EDGE)).any(axis=1)
            fragile[active[frail]] = True
            q_new = np.clip(q_pre, lo, hi)
            miss[active] = np.linalg.norm(G[active] - b - np.einsum("nmd,nd->nm", J, q_new - qa), axis=1)
            Q[active] = q_new
            fragile[active[np.abs(norm - 1e-6) <= 1e-9]] = True  # stops or not by rounding
            active = active[norm >= 1e-6]  # converged ones stop
            if active.size == 0:
                break
        return Q, miss, fragile

    def _fit_batch(self, Qc: np.ndarray):
        """_fit for every row of Qc: (b (n, m), J (n, m, d), ok (n,) bool)."""
        n, m, d = Qc.shape[0], self.task_dim, self.dof
        # dense up to 250 000 entries (2500 samples for a 100-goal grid), then the index (bench,
        # 100 goals: the dense 100 x 5000 distances took 18 ms per round, the index 6 ms)
        dist, idx = self._knn("q", Qc, self._k, wide_dense=False, dense_max=250_000)
        if idx.shape[1] < d + 1:
            return np.zeros((n, m)), np.zeros((n, m, d)), np.zeros(n, dtype=bool)
        h = np.where(dist[:, -1] > 0, dist[:, -1], 1.0)
        sw = np.exp(-0.25 * (dist / h[:, None]) ** 2)
        q_nb = self.database.q[idx]  # (n, k, d)
        w2 = sw**2
        q_mean = np.einsum("nk,nkd->nd", w2, q_nb) / w2.sum(axis=1)[:, None]
        if self._quadratic and idx.shape[1] > self._n_coef:  # _quadratic_fit, stacked
            design = _quadratic_design((q_nb - q_mean[:, None, :]) / h[:, None, None], sw)
            with np.errstate(all="ignore"):
                coef = _lstsq_batch(design, self.database.x[idx] * sw[:, :, None])  # (n, n_coef, m)
                b, J = _quadratic_at(coef, (Qc - q_mean) / h[:, None], d, h)
            ok = np.isfinite(b).all(axis=1) & np.isfinite(J).all(axis=(1, 2))
            return b, J, ok
        design = np.concatenate([np.ones(idx.shape + (1,)), q_nb - q_mean[:, None, :]], axis=2) * sw[:, :, None]
        rhs = self.database.x[idx] * sw[:, :, None]
        with np.errstate(all="ignore"):
            coef = _lstsq_batch(design, rhs)  # (n, d + 1, m)
            J = np.swapaxes(coef[:, 1:, :], 1, 2)
            b = coef[:, 0, :] + np.einsum("nmd,nd->nm", J, Qc - q_mean)
        ok = np.isfinite(b).all(axis=1) & np.isfinite(J).all(axis=(1, 2))
        if self._trim:
            # Rows with a transferred sample among their k + 1 neighbours: fitted one by one, as
            # _fit does (the others keep the stacked plain fit, which is _fit's too).
            _, near = self._knn("q", Qc, self._k + 1, wide_dense=False, dense_max=250_000)
            if near.shape[1] == self._k + 1:
                for r in np.flatnonzero((self.database.origin[near] == origins.TRANSFERRED).any(axis=1)):
                    fit = self._fit(Qc[r])
                    if fit is None:
                        ok[r] = False
                    else:
                        b[r], J[r], ok[r] = fit[0], fit[1], True
        return b, J, ok

    def _dls_step_batch(self, J, R, Qc, lam2):
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        n = J.shape[0]
        eye = np.eye(self.task_dim)
        free = np.ones((n, self.dof), dtype=bool)
        dq = np.zeros((n, self.dof))
        frail = np.zeros(n, dtype=bool)  # a freeze decided by the sign of a step of ~0
        rows = np.arange(n)
        at_limit = (Qc <= lo) | (Qc >= hi)
        for _ in range(self.dof):
            Jf = J[rows] * free[rows][:, None, :]
            A = Jf @ np.swapaxes(Jf, 1, 2) + lam2 * eye
            try:
                step = np.einsum("nmd,nm->nd", Jf, np.linalg.solve(A, R[rows][:, :, None])[:, :, 0])
                bad = ~np.isfinite(step).all(axis=1)
            except np.linalg.LinAlgError:  # a singular one among them: each on its own
                step, bad = np.empty((rows.size, self.dof)), np.ones(rows.size, dtype=bool)
            for j in np.flatnonzero(bad):
                try:
                    step[j] = Jf[j].T @ np.linalg.solve(A[j], R[rows[j]])
                except np.linalg.LinAlgError:
                    step[j] = np.nan
                if not np.isfinite(step[j]).all():
                    step[j] = _dls_svd(Jf[j], R[rows[j]], lam2)
            dq[rows] = step
            q = Qc[rows]
            frail[rows[(free[rows] & at_limit[rows] & (np.abs(step) <= _EDGE)).any(axis=1)]] = True
            blocked = free[rows] & (((q <= lo) & (step < 0)) | ((q >= hi) & (step > 0)))
            again = blocked.any(axis=1)
            free[rows[again]] &= ~blocked[again]
            rows = rows[again]
            if rows.size == 0:
                break
        return dq, frail

    def _dls_step(self, J, residual, q_c, lam2):
        """Damped-least-squares step; joints at a limit that it would push outward are frozen
        and the step recomputed, so the free joints take over (plain clipping would lose it)."""
        lo, hi, eye = self.limits[:, 0], self.limits[:, 1], np.eye(self.task_dim)
        free = np.ones(self.dof, dtype=bool)
        for _ in range(self.dof):
            Jf = J * free
            try:
                dq = Jf.T @ np.linalg.solve(Jf @ Jf.T + lam2 * eye, residual)
            except np.linalg.LinAlgError:  # lam2 lost against huge J J^T (or lam2 = 0)
                dq = _dls_svd(Jf, residual, lam2)
            if not np.isfinite(dq).all():
                dq = _dls_svd(Jf, residual, lam2)
            blocked = free & (((q_c <= lo) & (dq < 0)) | ((q_c >= hi) & (dq > 0)))
            if not blocked.any():
                break
            free &= ~blocked
        return dq

    def _spread_penalty(self, q_c, gamma: float) -> np.ndarray:
        """gamma^2 V diag((s_1 / s_j)^2 - 1) V^T (dof x dof) from the SVD of the k nearest
        neighbours' weighted, centred postures: the design of _local_fit without its intercept
        (with trim, the fit's own neighbours can differ by one). A search of its own: the
        option answers goal by goal, where one more search per round is cheap."""
        dist, idx = self._nearest_q(q_c, self._k)
        sw = _fit_weights(dist)
        q_nb = self.database.q[idx]
        q_mean = (sw**2) @ q_nb / (sw**2).sum()
        _, sv, vt = np.linalg.svd((q_nb - q_mean) * sw[:, None], full_matrices=False)
        if sv.size < self.dof or not sv[0] > 0:  # nothing spanned (all neighbours alike): no preference
            return np.zeros((self.dof, self.dof))
        ratio2 = (sv[0] / np.maximum(sv, _SPREAD_FLOOR * sv[0])) ** 2
        return (vt.T * (gamma**2 * (ratio2 - 1.0))) @ vt

    def _spread_step(self, J, residual, q_c, lam2, P):
        """The damped step with the penalty P: argmin |r - J dq|^2 + lam2 |dq|^2 + dq^T P dq,
        i.e. (J^T J + lam2 I + P)^-1 J^T r, with _dls_step's freezing of joints at a limit."""
        lo, hi, eye = self.limits[:, 0], self.limits[:, 1], np.eye(self.dof)
        free = np.ones(self.dof, dtype=bool)
        for _ in range(self.dof):
            Jf = J * free
            A = Jf.T @ Jf + lam2 * eye + P * np.outer(free, free)
            rhs = Jf.T @ residual
            try:
                dq = np.linalg.solve(A, rhs)
            except np.linalg.LinAlgError:  # lam2 = 0 with a frozen joint: min-norm
                dq = np.linalg.lstsq(A, rhs, rcond=None)[0]
            if not np.isfinite(dq).all():  # overflow against a huge penalty: the plain step's SVD rescue
                dq = self._dls_step(J * free, residual, q_c, lam2)
            blocked = free & (((q_c <= lo) & (dq < 0)) | ((q_c >= hi) & (dq > 0)))
            if not blocked.any():
                break
            free &= ~blocked
        return dq

    def _forward(self, Q):
        if Q.shape[0] >= _BATCH_MIN:  # stacked fits (the inverse's); rows they cannot fit, one by one
            out, _, ok = self._fit_batch(Q)
            rows = np.flatnonzero(~ok)
        else:
            out, rows = np.empty((Q.shape[0], self.task_dim)), range(Q.shape[0])
        for row in rows:
            q = Q[row]
            fit = self._fit(q)
            if fit is None:
                dist, idx = self._nearest_q(q, self._k)
                out[row] = _weighted_mean(self.database.x[idx][None], dist[None], None)[0]
            else:
                out[row] = fit[0]
        return out


_SPREAD_FLOOR = 1e-6  # spread_damping: singular values below this share of the largest count as this


def quadratic_coefficients(dof: int) -> int:
    """Coefficients per output of a full local quadratic in dof joints: 1 + dof + dof (dof + 1) / 2."""
    return (dof + 1) * (dof + 2) // 2


def _fit_weights(dist: np.ndarray) -> np.ndarray:
    """Square roots of llm's Gaussian neighbour weights exp(-(d/h)^2 / 2), h the k-th distance."""
    h = dist[-1] if dist[-1] > 0 else 1.0
    return np.exp(-0.25 * (dist / h) ** 2)


def _within_rounding(a, b) -> np.ndarray:
    """|a - b| within 1e-12 relative (an infinite miss, no fit, is exact in both paths)."""
    with np.errstate(invalid="ignore"):
        return np.abs(np.asarray(a) - b) <= 1e-12 * np.maximum(1.0, np.abs(b))


@functools.cache
def _triu(d: int) -> tuple[np.ndarray, np.ndarray]:
    """np.triu_indices(d), read-only and made once per d: numpy builds them from a d x d mask
    on every call, which cost more than the rest of a single fit's design matrix."""
    iu, ju = np.triu_indices(d)
    iu.flags.writeable = ju.flags.writeable = False
    return iu, ju


def _quadratic_design(u: np.ndarray, sw: np.ndarray) -> np.ndarray:
    """The weighted design [1, u, u_i u_j (i <= j, np.triu_indices)] of a local quadratic, for
    one neighbourhood (k, d) or a stack (n, k, d), with square-root weights sw (k,) or (n, k)."""
    iu, ju = _triu(u.shape[-1])
    ones = np.ones(u.shape[:-1] + (1,))
    return np.concatenate([ones, u, u[..., iu] * u[..., ju]], axis=-1) * sw[..., None]


def _quadratic_at(coef: np.ndarray, v: np.ndarray, d: int, h) -> tuple[np.ndarray, np.ndarray]:
    """Value (n, m) and Jacobian (n, m, d) at v (n, d) of the stacked local quadratics
    coef (n, 1 + d + d (d + 1) / 2, m) = [c0, C1, C2 by np.triu_indices(d)] in u = (q - q_mean) / h;
    the Jacobian is per unit q (divided by h, a scalar or (n,))."""
    iu, ju = _triu(d)
    c0, c1, c2 = coef[:, 0, :], coef[:, 1 : 1 + d, :], coef[:, 1 + d :, :]
    value = c0 + np.einsum("nd,ndm->nm", v, c1) + np.einsum("np,npm->nm", v[:, iu] * v[:, ju], c2)
    grad = c1.copy()  # d/dv_k of c_ij v_i v_j: c_ij v_j at k = i, c_ij v_i at k = j (2 c_kk v_k at i = j)
    np.add.at(grad, (slice(None), iu), c2 * v[:, ju, None])
    np.add.at(grad, (slice(None), ju), c2 * v[:, iu, None])
    J = np.swapaxes(grad, 1, 2) / np.reshape(h, (-1, 1, 1))
    return value, J


def _lstsq_batch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """np.linalg.lstsq(A[i], B[i], rcond=_RCOND)[0] for a stack: the SVD solution with singular
    values <= rcond * the largest cut (lstsq's rule)."""
    u, sv, vt = np.linalg.svd(A, full_matrices=False)
    keep = sv > _RCOND * sv[:, :1]
    inv = np.where(keep, 1.0 / np.where(keep, sv, 1.0), 0.0)
    return np.swapaxes(vt, 1, 2) @ (inv[:, :, None] * (np.swapaxes(u, 1, 2) @ B))


def _dls_svd(J: np.ndarray, residual: np.ndarray, lam2: float) -> np.ndarray:
    """J^T (J J^T + lam2 I)^-1 r through the SVD, sum_i s_i / (s_i^2 + lam2) v_i u_i^T r:
    the same step where the normal equations are solvable, finite wherever they are not (tiny
    singular values are cut as in lstsq)."""
    u, sv, vt = np.linalg.svd(J, full_matrices=False)
    keep = sv > _RCOND * (sv[0] if sv.size else 0.0)
    gain = np.where(keep, sv / (sv**2 + lam2 + (~keep)), 0.0)
    dq = vt.T @ (gain * (u.T @ residual))
    return dq if np.isfinite(dq).all() else np.zeros(J.shape[1])


_MODELS: dict[str, type[MemoryModel]] = {
    "nn": NNModel,
    "wnn": WNNModel,
    "nswnn": NSWNNModel,
    "llm": LocalLinearModel,
}


def make_model(name: str, dof: int, limits, task_dim: int = 2, database: SampleDatabase | None = None, **params) -> MemoryModel:
    """Build model `name` (one of MODEL_PARAMS) for an arm with `dof` joints and `limits`."""
    if name not in _MODELS:
        raise ConfigError("model", name, "one of " + ", ".join(repr(n) for n in _MODELS))
    return _MODELS[name](dof, limits, task_dim=task_dim, database=database, **params)
