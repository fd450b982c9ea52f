"""Exploration: does a trimmed local fit in `llm` protect against wrong transferred points?

`llm` fits x ~ b + J (q - q_c) to the k = dof + 2 nearest motor neighbours by weighted least
squares; one wrong transferred point among five pulls the whole fit. Three trimmed variants fit
k + 1 neighbours, then drop one and refit on the other k (the first two are defined here, the
third is the library's `trim: transferred`):

  llmtrim   drops the neighbour with the largest residual, whatever its origin;
  llmtrimt  drops the transferred neighbour with the largest residual, or, when none of the
            k + 1 is transferred, fits the k nearest exactly as `llm` does (so scratch runs
            are `llm`'s, bit for bit);
  llmtrimtol  the library's version, `llm` with `trim: transferred`: like llmtrimt, but drops
            the transferred neighbour only if the fit misses it by more than 1 mm
            (`trim_tolerance`), else fits the k nearest.
  llmtrimloo  the library's `trim: transferred, trim_score: loo`: drops the transferred
            neighbour whose removal leaves the best fit of the others (the largest
            w r^2 / (1 - h)), if their fit misses it by more than 1 mm (r / (1 - h)).

They run through bench/transfer_study.py's pipeline (same seeds, LPA, support filter, checks):

    .venv/bin/python bench/robust_fit_study.py --seeds 100-107 --samples 3000 --corrupt 0.3 \\
        --conditions llm_scratch,llm_lpa_support+trust,llmtrimt_lpa_support+trust

Stacked evaluation (inverse_batch) is answered fit by fit here, which is slower but the same
arithmetic as babbling's.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import transfer_study as ts  # noqa: E402

from kin_common import origins  # noqa: E402
from kin_learner import models  # noqa: E402


class TrimmedLocalLinear(models.LocalLinearModel):
    only_transferred = False

    def _fit(self, q_c):
        db = self.database
        dist, idx = db.nearest_q(q_c, self._k + 1)
        if idx.size < self._k + 1:
            return super()._fit(q_c)
        transferred = db.origin[idx] == origins.TRANSFERRED
        if self.only_transferred and not transferred.any():
            return super()._fit(q_c)
        full = self._local_fit(q_c, dist, idx, residuals=True)
        if full is None:
            return super()._fit(q_c)
        resid = full[2]
        if self.only_transferred:
            resid = np.where(transferred, resid, -1.0)
        keep = np.ones(idx.size, dtype=bool)
        keep[int(np.argmax(resid))] = False
        return self._local_fit(q_c, dist[keep], idx[keep])

    def _fit_batch(self, Qc):
        n, m, d = Qc.shape[0], self.task_dim, self.dof
        b, J, ok = np.zeros((n, m)), np.zeros((n, m, d)), np.zeros(n, dtype=bool)
        for i, q_c in enumerate(Qc):
            fit = self._fit(q_c)
            if fit is not None:
                b[i], J[i], ok[i] = fit[0], fit[1], True
        return b, J, ok


class TrimmedTransferredLocalLinear(TrimmedLocalLinear):
    only_transferred = True


VARIANTS = {"llmtrim": TrimmedLocalLinear, "llmtrimt": TrimmedTransferredLocalLinear}
_make_model = ts.make_model


def make_model(name, dof, limits, **params):
    if name in VARIANTS:
        return VARIANTS[name](dof, limits, **params)
    if name == "llmtrimtol":  # the library's version: llm with trim: transferred (1 mm tolerance)
        return _make_model("llm", dof, limits, trim="transferred", **params)
    if name == "llmtrimloo":  # the same, the point to drop chosen by leave-one-out (trim_score: loo)
        return _make_model("llm", dof, limits, trim="transferred", trim_score="loo", **params)
    return _make_model(name, dof, limits, **params)


ts.make_model = make_model  # the pool's workers are forks: they see the variants too

if __name__ == "__main__":
    raise SystemExit(ts.main())
