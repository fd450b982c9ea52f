"""Exploration: per goal, answer from every sample or from the robot's own samples only,
whichever has been predicting the robot's own samples near that goal better.

The checks of kin_learner.trust retire transferred points one by one where own evidence
contradicts them. A wrong map over a region keeps most of its points live until the robot's
own samples land beside each of them (docs/results.md sections 5 and 6). This variant does
not retire anything. Every own sample that arrives after a transfer is first predicted, from
its command, by the local fit of all live samples and by the local fit of the own samples
alone (prequential forward errors: the sample is not yet in either database). A goal is then
answered by the own-only model if, among the `m` judged own samples nearest to the goal in
task space (within `radius` m), the own-only fit predicted better on average; otherwise by
the model with every live sample, as without this. Only the robot's own measurements decide.

    .venv/bin/python bench/select_study.py --seeds 100-107 --samples 3000 --every 500 \\
        --corrupt 0.3,region_offset,0.03 --conditions llmsel_lpa_support+trust --json /tmp/sel.jsonl

Variants: llmsel (m 5, radius 0.03), llmsel10 (m 10, radius 0.05), llmsel10e (the same, and
the own samples from before the transfer judged too, each left out of both fits, at the first
goal after the transfer).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import transfer_study as ts  # noqa: E402

from kin_common import origins  # noqa: E402
from kin_learner import models  # noqa: E402


class SelectingLocalLinear(models.LocalLinearModel):
    m, radius, judge_earlier = 5, 0.03, False

    def __init__(self, dof, limits, task_dim=2, database=None, **params):
        super().__init__(dof, limits, task_dim, database, **params)
        self._own = models.LocalLinearModel(dof, limits, task_dim, **params)
        self._n_transferred = 0
        self._judged_x = np.empty((0, task_dim))
        self._gain = np.empty(0)  # error of all samples' fit minus the own-only fit's, per judged sample
        self.answered_own = 0
        self.answered = 0
        self._pending, self._first_transfer_at = False, 0
        self._own_index: dict[int, int] = {}  # row of the full database -> row of the own one

    def update(self, q, x, origin: int = origins.OWN) -> int:
        if origin == origins.OWN and self._n_transferred and len(self._own) > self.dof + 1:
            q1, x1 = np.asarray(q, float), np.asarray(x, float)
            e_all = np.linalg.norm(self.forward(q1) - x1)
            e_own = np.linalg.norm(self._own.forward(q1) - x1)
            self._judged_x = np.vstack([self._judged_x, x1[None]])
            self._gain = np.append(self._gain, e_all - e_own)
        i = super().update(q, x, origin)
        if origin != origins.TRANSFERRED:
            self._own_index[i] = self._own.update(q, x, origin)
        return i

    def update_batch(self, Q, X, origin=origins.OWN) -> np.ndarray:
        idx = super().update_batch(Q, X, origin)
        org = self.database.origin[idx]
        n_t = int(np.count_nonzero(org == origins.TRANSFERRED))
        if n_t and not self._n_transferred:
            self._pending, self._first_transfer_at = True, int(idx[0])
        self._n_transferred += n_t
        mine = org != origins.TRANSFERRED
        if mine.any():
            j = self._own.update_batch(self.database.q[idx[mine]], self.database.x[idx[mine]], org[mine])
            self._own_index.update(zip(idx[mine].tolist(), np.asarray(j).tolist(), strict=True))
        return idx

    def _judge_earlier_own(self) -> None:
        """The own samples from before the first transfer, judged the same way, each left out
        of both fits (they are in both databases already)."""
        self._pending = False
        db, own = self.database, self._own.database
        rows = np.flatnonzero(db.origin[: self._first_transfer_at] == origins.OWN)
        xs, gains = [], []
        for i in rows:
            q, x = db.q[i], db.x[i]
            fits = []
            for model, dbase, j in ((self, db, i), (self._own, own, self._own_index[i])):
                dist, idx = dbase.nearest_q(q, model._k, accept=lambda ix, j=j: ix != j)
                fit = model._local_fit(q, dist, idx) if idx.size >= model.dof + 1 else None
                fits.append(fit)
            if fits[0] is None or fits[1] is None:
                continue
            xs.append(x)
            gains.append(np.linalg.norm(fits[0][0] - x) - np.linalg.norm(fits[1][0] - x))
        if xs:
            self._judged_x = np.vstack([np.array(xs), self._judged_x])
            self._gain = np.r_[np.array(gains), self._gain]

    def _use_own(self, X: np.ndarray) -> np.ndarray:
        if self._pending and self.judge_earlier:
            self._judge_earlier_own()
        out = np.zeros(X.shape[0], dtype=bool)
        if self._gain.size < self.m or len(self._own) <= self.dof + 1:
            return out
        d = np.linalg.norm(X[:, None, :] - self._judged_x[None], axis=2)
        near = np.argsort(d, axis=1, kind="stable")[:, : self.m]
        close = np.take_along_axis(d, near, 1) <= self.radius
        votes = np.where(close, self._gain[near], 0.0)
        enough = close.sum(axis=1) >= min(self.m, 3)
        out = enough & (votes.sum(axis=1) > 0)
        return out

    def _inverse_one(self, x):
        self.answered += 1
        if self._use_own(x[None])[0]:
            self.answered_own += 1
            return self._own._inverse_one(x)
        return super()._inverse_one(x)

    def _inverse(self, X):
        own = self._use_own(X)
        out = np.empty((X.shape[0], self.dof))
        if own.any():
            out[own] = self._own._inverse(X[own])
        if (~own).any():
            out[~own] = super()._inverse(X[~own])
        return out


class SelectingWide(SelectingLocalLinear):
    m, radius = 10, 0.05


class SelectingWideEarlier(SelectingWide):
    judge_earlier = True


VARIANTS = {"llmsel": SelectingLocalLinear, "llmsel10": SelectingWide, "llmsel10e": SelectingWideEarlier}
_make_model = ts.make_model


def make_model(name, dof, limits, **params):
    if name in VARIANTS:
        return VARIANTS[name](dof, limits, **params)
    return _make_model(name, dof, limits, **params)


ts.make_model = make_model  # the pool's workers are forks: they see the variants too

if __name__ == "__main__":
    raise SystemExit(ts.main())
