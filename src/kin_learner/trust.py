"""Transferred samples that the target robot checks against its own experience.

`TrustedModel` wraps any model of kin_learner.models. Transferred samples go into the same
database as the robot's own (origin OWN or CORRESPONDENCE: both measured on this robot); a
transferred sample is retired when one of these checks rejects it:

* inconsistent (`consistency`, on arrival): a local linear fit of its transferred neighbours
  in motor space (itself left out; trimmed rounds, so corrupted neighbours do not condemn
  clean points) misses it by more than `consistency_m`: scattered corruption; with
  `consistency_refine: on` (needs `consistency: on`), further rounds with local quadratic fits
  of the points those rounds kept, at the tighter `consistency_refine_m`, judge every point of
  the batch again (points less than `consistency_m` off go, and clean points the lines condemned
  come back; a point with too few kept points near it keeps its verdict);
* probed (`probe`, on every own sample added one at a time, i.e. while babbling): the k live
  transferred points nearest to the command just executed (within `probe_radius`), fitted
  locally, must predict the position just measured within `probe_m`;
  where they do not, those k go: a wrong local map over a region (it is locally consistent,
  so only the robot's own measurements can expose it), found where the robot goes;
* contradicted (`contradiction`, on arrival and every `recheck_every` own samples): enough own
  samples lie close to it (the k-th within `radius`) and their local fit predicts a position
  more than `tolerance_m` away from the transferred one (with `tolerance_growth: own`, plus
  c h^2 for a k-th neighbour at h, c calibrated on how far own fits miss own samples);
* outvoted (`probe_region`, off by default; on arrival and at every recheck): every own sample
  asks the live transferred points around its command (a local quadratic fit of the nearest,
  within `probe_region_fit_radius`; `probe_region_degree: 1`, a line through k, as the probe)
  to predict its measured position, and is missed where they are more than `probe_m` off. A
  transferred point goes where more than `probe_region_share` of its `probe_region_voters`
  nearest asking own samples (all within `probe_region_radius`) were missed. The probe retires
  only the k points at one command; this spreads the verdicts of all own samples, those from
  before the transfer included, over the motor space around them: a shifted region goes as a
  whole where own samples have been, while a corrupted point the batch check left takes only
  its neighbourhood with it (its neighbours' fits include it);
* superseded (`supersede`, off by default: it measured no gain): own data covers its
  neighbourhood densely (`cover` own samples within `cover_radius`).
Otherwise it stays: confirmed, or not yet checkable (the robot has not been there).

With `fallback: own` the robot also keeps a model of its own samples alone (same kind and
parameters) and answers each goal from whichever of the two has been predicting its own
samples near that goal better. Every own sample is judged once a transfer is in: the
prediction of all other live samples and that of the other own samples, at its command
(leave-one-out: the sample itself is hidden from both), against its measured position. A goal
is answered by the own-only model where, among the `fallback_neighbours` judged samples
nearest to it in task space, at least 3 lie within `fallback_radius` and the own-only
predictions missed them by less in sum; elsewhere by the model of every live sample. Nothing is
retired by it: where the transfer is wrong over a whole region (locally consistent, so the
checks above only catch it point by point where own samples land), the robot answers from
its own data there. Judgements are made once and not revised as the checks retire points; the
newer ones, made as own data grows, take over a goal's vote as they come nearer. The own
samples from before the transfer are judged at the first goal after it; a restarted learner
(load) judges every own sample again, as its database then stands.

With `fallback: agree` the robot keeps the same own-only model, but every goal is answered by
both models and each answer is scored by the worse of the two models' predicted misses (how far
from the goal each model says the posture puts the hand); the answer with the lower score is
taken (the own-only one on ties). An answer is believed only as far as both the robot's own data
and the transferred data agree that it reaches: the own model is right where own samples are, the
transferred data where they are not, and where one of them is wrong the two disagree about that
posture. No judgements, no votes: it costs a second inverse and four forward predictions per goal.
With `agree_own_m` > 0 the own-only answer is also taken outright wherever the own-only model
predicts it within that distance: corrupted points the checks leave live then no longer win
goals the robot's own data answers, at the price of part of an early transfer's lead
(docs/results.md section 8). Meant for models whose own predictions are accurate (llm with
degree 2); with linear fits the votes of `fallback: own` measured better.
With `agree_where: missed` (needs `probe_region: on`) agreement decides only the goals within
`agree_radius` of an own sample that the regional probe has ever found missed by the
transferred points; every other goal is answered by all live samples, as with the checks alone.
Where the transfer has never been caught wrong, the own model at a few hundred samples is the
worse judge and is not asked; where it has been, both are. These records are not stored: a
restarted learner (load) records only the misses its later rechecks find against the points
still live, so its zone can be smaller than that of a learner that never stopped, and its
answers can differ. Inside the zone, agree_own_m applies as it does everywhere without it.
With `agree_where: contaminated` agreement decides the goals where the checks have retired more
than `agree_share` of the `agree_neighbours` transferred points nearest to the goal in task
space (0 neighbours: of the whole transferred data); elsewhere all live samples answer. At
arrival, where the checks found a transfer mostly right, the transferred answers stand; where
they found much of it wrong, what they left is not believed without the robot's own data. The
share is read as the checks stand at each answer (every retirement counts, superseded points
too), so the zone grows as own data arrives and the rechecks retire more, good points included:
in the clean graph runs it covers most of the workspace by 5000 samples (docs/results.md
section 8). A restarted learner, whose retirements are stored, has the same zone.
With `agree_when: competent` agreement decides a goal of its zone only where the own-only model
predicts the own samples nearest to the goal (leave-one-out) within `agree_competent_m`;
elsewhere all live samples answer. Measured worse than agreement throughout its zone: early the
own model is competent almost nowhere, yet its veto still helps (docs/results.md section 8).

The tolerances assume noise-free measurements (the simulator's default): with measurement
noise of a few mm, one noisy own sample condemns the k points it probes, so raise probe_m and
tolerance_m accordingly (tolerance_growth does not replace that: noise above tolerance_m,
divided by the small h^2 of dense own data, inflates c until the check passes everything).
The transfer node's support filter (kin_transfer.support) comes before all of these.

Retired samples stay in the database (indices and stores are unchanged) but no search returns
them (SampleDatabase.retire), so every model stops using them at once. Deterministic; pure
numpy/scipy, no rclpy.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from kin_common import origins
from kin_common.errors import ConfigError
from kin_common.validate import finite_rows
from kin_learner.models import (
    _RCOND,
    EmptyModelError,
    MemoryModel,
    Param,
    _quadratic_at,
    _quadratic_design,
    quadratic_coefficients,
)

__all__ = ["TRUST_MODELS", "TRUST_PARAMS", "TrustedAnswers", "TrustedModel", "own_evidence", "validate_params"]

TRUST_MODELS = ("nn", "wnn", "nswnn", "llm")
_CONSISTENCY_ROUNDS = 3
# consistency_refine's rounds: the verdicts need not settle (a point retired changes its
# neighbours' fits, which can give it back). On tuning seeds 100-101 after 6 rounds 4-45 of
# 5,000 points still flip each round, and 20 rounds leave the counts within 4 of 6 rounds'.
_REFINE_ROUNDS = 6
_FALLBACK_MIN_VOTES = 3  # judged own samples within fallback_radius that a switch needs

TRUST_PARAMS: dict[str, Param] = {
    "tolerance_m": Param(float, 0.005, low=0.0, low_open=True,
                         doc="retire a transferred point whose own-evidence prediction differs by more (m)"),
    "tolerance_growth": Param(str, "off", choices=("off", "own"),
                              doc="own: the contradiction tolerance grows as tolerance_m + c h^2 with "
                              "h the k-th own neighbour's distance (a local linear fit's curvature "
                              "error), c calibrated at each recheck on the robot's own samples: the "
                              "growth_quantile of (leave-one-out error - tolerance_m) / h^2"),
    "growth_quantile": Param(float, 0.9, low=0.0, high=1.0, doc="see tolerance_growth"),
    "k": Param(int, None, low=2, nullable=True, doc="own neighbours per local check; None: dof + 2"),
    "contradiction": Param(str, "on", choices=("on", "off"),
                           doc="on: retire transferred points that the robot's own samples around them contradict"),
    "radius": Param(float, 0.1, low=0.0, low_open=True,
                    doc="own evidence counts only if the k-th own neighbour is this close (rad)"),
    "probe": Param(str, "on", choices=("on", "off"),
                   doc="on: every own sample tests the live transferred points around it: if a local "
                   "fit of the k nearest (within probe_radius) misses the measured position by more "
                   "than probe_m, they are retired"),
    "probe_m": Param(float, 0.01, low=0.0, low_open=True, doc="(m)"),
    # 0.2: at 0.1, 42 % of the transferred points have fewer than k transferred points that
    # close and cannot be probed (docs/results.md section 6, tuning seeds).
    "probe_radius": Param(float, 0.2, low=0.0, low_open=True, doc="(rad)"),
    "probe_region": Param(str, "off", choices=("on", "off"),
                          doc="on: on arrival and at every recheck, retire the live transferred points where "
                          "most own samples around them (within probe_region_radius) are missed by the "
                          "transferred points around their commands by more than probe_m (module doc)"),
    "probe_region_degree": Param(int, 2, low=1, high=2,
                                 doc="of the local fit of the transferred points around an own sample's command "
                                 "(2: (dof + 1)(dof + 2) / 2 + 2 of them; its curvature error is smaller, so "
                                 "fewer clean own samples are missed)"),
    "probe_region_fit_radius": Param(float, 0.3, low=0.0, low_open=True,
                                     doc="an own sample asks only if the transferred points of its fit lie this close (rad)"),
    "probe_region_voters": Param(int, 3, low=1, doc="the own samples nearest to a transferred point (that "
                                 "could ask) vote on it"),
    "probe_region_radius": Param(float, 0.8, low=0.0, low_open=True,
                                 doc="a point is judged only if its voters all lie this close (rad)"),
    "probe_region_share": Param(float, 0.5, low=0.0, high=1.0, high_open=True,
                                doc="retire where more than this share of the voters are missed"),
    "supersede": Param(str, "off", choices=("on", "off"),
                       doc="on: retire transferred points once own data covers their neighbourhood"),
    "cover": Param(int, 3, low=1, doc="own samples within cover_radius that supersede a transferred point"),
    "cover_radius": Param(float, 0.05, low=0.0, low_open=True, doc="(rad)"),
    "recheck_every": Param(int, 100, low=1, doc="own samples between rechecks of the live transferred points"),
    "consistency": Param(str, "on", choices=("on", "off"),
                         doc="on: on arrival, retire transferred points that a local fit of their "
                         "transferred neighbours (leaving them out) misses by more than consistency_m"),
    "consistency_m": Param(float, 0.02, low=0.0, low_open=True, doc="(m)"),
    "consistency_degree": Param(int, 1, low=1, high=2,
                                doc="of the batch check's local fit: 1, linear; 2, quadratic (with "
                                "(dof + 1)(dof + 2) / 2 + 2 neighbours; its tolerance starts at 8 x "
                                "consistency_m and halves each round), whose curvature error allows a "
                                "tighter consistency_m. Measured worse with the displacement field and 30 % "
                                "corrupted points at 5 mm: more corrupted points stay (docs/results.md section 8)"),
    "consistency_radius": Param(float, 0.4, low=0.0, low_open=True,
                                doc="the batch check counts only if the k-th neighbour is this close (rad)"),
    "consistency_refine": Param(str, "off", choices=("on", "off"),
                                doc="on (needs consistency: on): after the batch check's rounds, more rounds "
                                "with local quadratic fits of the (dof + 1)(dof + 2) / 2 + 2 nearest points "
                                "the last round kept (within consistency_radius), at consistency_refine_m, "
                                "each judging every point of the batch again (so one the first rounds "
                                "retired can come back; one too far from kept points keeps its verdict), "
                                "until no verdict changes or 6 rounds have run"),
    # 0.01: half of consistency_m; chosen from the counts of corrupted points left and clean points
    # retired at arrival on tuning seeds 100-103, before any reaching rate was measured with it
    # (docs/results.md section 8)
    "consistency_refine_m": Param(float, 0.01, low=0.0, low_open=True, doc="see consistency_refine (m)"),
    "fallback": Param(str, "off", choices=("off", "own", "agree"),
                      doc="own: answer each goal from the robot's own samples alone where they have been "
                      "predicting its own samples near the goal better than all live samples; agree: "
                      "answer from both and take the answer whose worse predicted miss of the two "
                      "models is smaller (module doc)"),
    "agree_own_m": Param(float, 0.0, low=0.0,
                         doc="with fallback: agree, take the own-only answer outright where the own-only "
                         "model predicts it within this (m); 0: off, agreement decides every goal"),
    "agree_where": Param(str, "everywhere", choices=("everywhere", "missed", "contaminated"),
                         doc="with fallback: agree, which goals agreement decides: everywhere; only those "
                         "within agree_radius of an own sample that the regional probe has ever found "
                         "missed by the transferred points (missed; needs probe_region: on); or only those "
                         "where the checks retired more than agree_share of the agree_neighbours "
                         "transferred points nearest to the goal (contaminated). Elsewhere all live "
                         "samples answer (agree_own_m too acts only inside the zone)"),
    "agree_radius": Param(float, 0.05, low=0.0, low_open=True, doc="see agree_where (m)"),
    "agree_when": Param(str, "always", choices=("always", "competent"),
                        doc="with fallback: agree, when agreement decides a goal of its zone: always; or "
                        "only where the own-only model is competent there (competent): each of the "
                        "agree_competent_k own samples nearest to the goal lies within "
                        "agree_competent_radius of it and is predicted within agree_competent_m by a "
                        "local fit of the other own samples (leave-one-out). Elsewhere all live samples "
                        "answer. Measured worse than always: a rough own model still vetoes well "
                        "(docs/results.md section 8)"),
    # 1 cm and 5 cm: consistency_refine_m (how close a local quadratic fit must come to a point for
    # the batch check to believe it) and fallback_radius (the reach of a goal's own evidence), fixed
    # before any reaching rate was measured with the rule; 3: the fewest own votes any rule here counts
    "agree_competent_m": Param(float, 0.01, low=0.0, low_open=True, doc="see agree_when (m)"),
    "agree_competent_k": Param(int, 3, low=1, doc="see agree_when"),
    "agree_competent_radius": Param(float, 0.05, low=0.0, low_open=True, doc="see agree_when (m)"),
    # 0.2 and 30: at a clean transfer's arrival, 9 in 10 of the robot's own positions have at most
    # 20 % retired among their 30 nearest transferred points; with 30 % Gaussian corruption, 1 in 12
    # (tuning seeds 100-103, docs/results.md section 8)
    "agree_share": Param(float, 0.2, low=0.0, high=1.0, high_open=True, doc="see agree_where"),
    "agree_neighbours": Param(int, 30, low=0, doc="see agree_where (0: the share of all transferred points)"),
    "fallback_neighbours": Param(int, 10, low=_FALLBACK_MIN_VOTES,
                                 doc="judged own samples nearest to a goal that vote (at least 3 must be within fallback_radius)"),
    "fallback_radius": Param(float, 0.05, low=0.0, low_open=True,
                             doc="only judged own samples this close to the goal vote (m)"),
}


class TrustedAnswers:
    """inverse / inverse_batch of a TrustedModel answered by models with other parameters
    (TrustedModel.answering); updates go to the TrustedModel, never here."""

    def __init__(self, trusted: TrustedModel, model: MemoryModel, own: MemoryModel | None):
        self._trusted, self.model, self._own = trusted, model, own

    @property
    def database(self):
        return self.model.database

    def params(self) -> dict:
        return {**self.model.params(), "trust": self._trusted.params()["trust"]}

    def inverse(self, x):
        return self.inverse_batch(np.asarray(x, dtype=float).reshape(1, -1))[0]

    def inverse_batch(self, X):
        return self._trusted._inverse_batch(X, self.model, self._own)


def validate_params(params: dict) -> dict:
    """Defaults merged with params, every value checked; raises ConfigError naming trust.<key>.
    YAML reads an unquoted on/off as a bool: taken as 'on'/'off' where that is a choice."""
    switch = {True: "on", False: "off"}
    params = {k: (switch[v] if isinstance(v, bool) and TRUST_PARAMS.get(k) is not None
                  and switch[v] in (TRUST_PARAMS[k].choices or ()) else v) for k, v in params.items()}
    for key in params:
        if key not in TRUST_PARAMS:
            raise ConfigError(f"trust.{key}", params[key], "a parameter of trust: " + ", ".join(TRUST_PARAMS))
    out = {k: p.validate(f"trust.{k}", params.get(k, p.default)) for k, p in TRUST_PARAMS.items()}
    if out["agree_own_m"] > 0 and out["fallback"] != "agree":
        raise ConfigError("trust.agree_own_m", out["agree_own_m"], "0 unless trust.fallback is agree")
    if out["agree_where"] == "missed" and (out["fallback"] != "agree" or out["probe_region"] != "on"):
        raise ConfigError("trust.agree_where", out["agree_where"],
                          "everywhere unless trust.fallback is agree and trust.probe_region is on")
    if out["agree_when"] == "competent" and out["fallback"] != "agree":
        raise ConfigError("trust.agree_when", out["agree_when"], "always unless trust.fallback is agree")
    if out["agree_where"] == "contaminated" and out["fallback"] != "agree":
        raise ConfigError("trust.agree_where", out["agree_where"], "everywhere unless trust.fallback is agree")
    if out["consistency_refine"] == "on" and out["consistency"] != "on":
        raise ConfigError("trust.consistency_refine", out["consistency_refine"], "off unless trust.consistency is on")
    return out


def own_evidence(q_own: np.ndarray, x_own: np.ndarray, q: np.ndarray, k: int,
                 tree: cKDTree | None = None, leave_out: np.ndarray | None = None, degree: int = 1
                 ) -> tuple[np.ndarray, np.ndarray]:
    """For each row of q: (h, x_hat), the distance to its k-th nearest reference sample
    (q_own, x_own) and the position a Gaussian-weighted local linear fit of those k samples
    predicts at q (as the llm model fits them; degree 2: a local quadratic, in the offsets from
    the neighbours' weighted mean scaled by h, as llm's degree 2). leave_out[i]: a reference row
    that row i must not use (itself, for a leave-one-out check of a batch against itself). Rows
    with fewer than k usable samples get h = inf, x_hat = NaN."""
    if degree not in (1, 2):
        raise ValueError(f"degree: got {degree!r}; allowed: 1 or 2")
    n, d = q.shape
    m = x_own.shape[1]
    h = np.full(n, np.inf)
    x_hat = np.full((n, m), np.nan)
    extra = 0 if leave_out is None else 1
    if n == 0 or q_own.shape[0] < k + extra:
        return h, x_hat
    tree = cKDTree(q_own) if tree is None else tree
    dist, idx = tree.query(q, k + extra)
    dist, idx = dist.reshape(n, k + extra), idx.reshape(n, k + extra)
    if leave_out is not None:
        # drop the left-out row where it was found, else the farthest neighbour
        col = np.where((idx == leave_out[:, None]).any(axis=1), np.argmax(idx == leave_out[:, None], axis=1), k)
        keep = np.ones(idx.shape, dtype=bool)
        keep[np.arange(n), col] = False
        dist, idx = dist[keep].reshape(n, k), idx[keep].reshape(n, k)
    h = dist[:, -1].copy()
    scale = np.where(h > 0, h, 1.0)[:, None]
    sw = np.exp(-0.25 * (dist / scale) ** 2)
    w2 = sw**2
    q_nb, x_nb = q_own[idx], x_own[idx]
    q_mean = np.einsum("nk,nkd->nd", w2, q_nb) / w2.sum(axis=1)[:, None]
    if degree == 2:
        design = _quadratic_design((q_nb - q_mean[:, None, :]) / scale[:, :, None], sw)
    else:
        design = np.concatenate([np.ones((n, k, 1)), q_nb - q_mean[:, None, :]], axis=2) * sw[:, :, None]
    rhs = x_nb * sw[:, :, None]
    # lstsq per row through the SVD of the (k, columns) design: small directions cut as in llm
    u, s, vt = np.linalg.svd(design, full_matrices=False)
    keep = s > _RCOND * s[:, :1]
    inv = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    coef = np.einsum("nji,nj,nkj,nkm->nim", vt, inv, u, rhs)  # (n, columns, m)
    if degree == 2:
        pred = _quadratic_at(coef, (q - q_mean) / scale, d, scale[:, 0])[0]
    else:
        pred = coef[:, 0, :] + np.einsum("nd,ndm->nm", q - q_mean, coef[:, 1:, :])
    ok = np.isfinite(pred).all(axis=1)
    x_hat[ok] = pred[ok]
    h[~ok] = np.inf
    return h, x_hat


class _IndexQuery:
    """cKDTree.query's (distances, indices) from a database's own motor-space index, so an own
    model that grows by a sample at a time needs no tree rebuilt for its fits."""

    def __init__(self, database):
        self._db = database

    def query(self, q, k):
        return self._db.nearest_q_batch(q, k)


class TrustedModel:
    """A model whose transferred samples are checked against the robot's own (module doc).

    Same API as the wrapped model (update, update_batch, inverse, inverse_batch, forward,
    forward_batch, prefetch_inverse, database, params, len); update_batch with origin
    TRANSFERRED rows checks them on arrival. Deterministic: no randomness.
    """

    def __init__(self, model: MemoryModel, **params):
        if not isinstance(model, MemoryModel):
            raise ConfigError("model", type(model).__name__, "a kin_learner.models model")
        self.model = model
        self._p = validate_params(params)
        self._k = self._p["k"] or model.dof + 2
        # a quadratic local fit (the batch check's, the regional probe's) needs more neighbours
        # than its coefficients (as llm's k)
        self._consistency_k = self._fit_k(self._p["consistency_degree"])
        self._region_k = self._fit_k(self._p["probe_region_degree"])
        self._since_check = 0
        self._tree_key: tuple | None = None
        self._tree: tuple[cKDTree, np.ndarray] | None = None
        self._n_transferred = int(np.count_nonzero(model.database.origin == origins.TRANSFERRED))
        self.checks = 0  # rechecks run (diagnostics)
        self.retired_inconsistent = 0
        self.retired_probed = 0
        self.retired_contradicted = 0
        self.retired_superseded = 0
        self.retired_outvoted = 0
        self._ever_missed = np.zeros(0, dtype=bool)  # per row: an own sample the regional probe found missed
        self._missed_tree: tuple[int, cKDTree] | None = None
        # agree_where: contaminated: (transferred count, their rows, a task-space tree of them)
        self._transferred_x_tree: tuple[int, np.ndarray, cKDTree | None] | None = None
        self._tested = np.zeros(0, dtype=bool)  # per row: a probe has tested it (grows with the database)
        # fallback: own (module doc): the own-only model, which row of it each row of the
        # database is (-1: transferred), whether a row is judged, and the judged rows' positions
        # and gains (all live samples' miss minus the own-only miss)
        self._own: MemoryModel | None = None
        self.answered_own = 0  # goals answered by the own-only model (diagnostics)
        if self._p["fallback"] != "off":
            self._own = type(model)(model.dof, model.limits, model.task_dim, **model._params)
            self._own_row = np.zeros(0, dtype=np.int64)
            self._judged = np.zeros(0, dtype=bool)
            self._judged_x = np.empty((0, model.task_dim))
            self._gain = np.empty(0)
            self._n_judged = 0
            self._judge_pending = False
            self._add_own(np.arange(len(model.database)))
            self._judge_pending = self._votes and self._n_transferred > 0  # a database filled before it was wrapped

    def _fit_k(self, degree: int) -> int:
        return self._k if degree == 1 else max(self._k, quadratic_coefficients(self.model.dof) + 2)

    # -- the wrapped model's API ---------------------------------------------------------------
    name = property(lambda self: self.model.name)
    dof = property(lambda self: self.model.dof)
    limits = property(lambda self: self.model.limits)
    task_dim = property(lambda self: self.model.task_dim)
    database = property(lambda self: self.model.database)

    def __len__(self) -> int:
        return len(self.model)

    def __repr__(self) -> str:
        return f"TrustedModel({self.model!r}, {self._p})"

    def params(self) -> dict:
        return {**self.model.params(), "trust": dict(self._p)}

    @property
    def _votes(self) -> bool:
        return self._p["fallback"] == "own"

    def inverse(self, x):
        if self._p["fallback"] == "agree":
            return self._inverse_batch(finite_rows(x, self.task_dim, "x", single=True), self.model, self._own)[0]
        if self._own is not None and self._own_answers(finite_rows(x, self.task_dim, "x", single=True))[0]:
            self.answered_own += 1
            return self._own.inverse(x)
        return self.model.inverse(x)

    def inverse_batch(self, X):
        return self._inverse_batch(X, self.model, self._own)

    def _inverse_batch(self, X, model: MemoryModel, own_model: MemoryModel | None):
        if self._own is None:
            return model.inverse_batch(X)
        X = finite_rows(X, self.task_dim, "X")
        if self._p["fallback"] == "agree":
            return self._agreed(X, model, own_model)
        own = self._own_answers(X)
        if not own.any():
            return model.inverse_batch(X)
        self.answered_own += int(own.sum())
        out = np.empty((X.shape[0], self.dof))
        out[own] = own_model.inverse_batch(X[own])
        if not own.all():
            out[~own] = model.inverse_batch(X[~own])
        return out

    def _agreed(self, X: np.ndarray, model: MemoryModel, own_model: MemoryModel) -> np.ndarray:
        """fallback: agree (module doc): per goal, the answer of `model` or of `own_model` whose
        worse predicted miss under the two models is smaller (own_model's on ties)."""
        q_all = model.inverse_batch(X)
        if not self._transferred_live or len(own_model) == 0:  # nothing to disagree about
            return q_all
        if self._p["agree_where"] != "everywhere" or self._p["agree_when"] != "always":
            zone = self.agreement_zone(X)  # agreement decides the goals in the zone only (row by row)
            if zone.any():
                q_all[zone] = self._agreed_rows(X[zone], q_all[zone], model, own_model)
            return q_all
        return self._agreed_rows(X, q_all, model, own_model)

    def _agreed_rows(self, X: np.ndarray, q_all: np.ndarray, model: MemoryModel, own_model: MemoryModel
                     ) -> np.ndarray:
        q_own = own_model.inverse_batch(X)

        def miss(m: MemoryModel, Q: np.ndarray) -> np.ndarray:  # predicted; NaN counts as the worst
            d = np.linalg.norm(m.forward_batch(Q) - X, axis=1)
            return np.where(np.isnan(d), np.inf, d)

        own_of_own = miss(own_model, q_own)
        # the worse of the two models' predicted misses of each answer; own on ties
        own = np.maximum(miss(model, q_own), own_of_own) <= np.maximum(miss(model, q_all), miss(own_model, q_all))
        if self._p["agree_own_m"] > 0:
            own |= own_of_own < self._p["agree_own_m"]
        self.answered_own += int(own.sum())
        return np.where(own[:, None], q_own, q_all)

    def answering(self, **params) -> TrustedAnswers:
        """The same answers with other model parameters (a learner's answer.<key>): models of the
        same kind over the same databases, so they see every sample and every retirement as they
        happen, and, with the fallback, the same choice of model per goal."""
        def like(m: MemoryModel) -> MemoryModel:
            return type(m)(m.dof, m.limits, m.task_dim, database=m.database, **{**m._params, **params})
        return TrustedAnswers(self, like(self.model), None if self._own is None else like(self._own))

    def forward(self, q):
        return self.model.forward(q)

    def forward_batch(self, Q):
        return self.model.forward_batch(Q)

    def prefetch_inverse(self, x, q_expected=None) -> None:
        self.model.prefetch_inverse(x, q_expected)

    def update(self, q, x, origin: int = origins.OWN) -> int:
        if origin == origins.TRANSFERRED:
            return int(self.update_batch(np.asarray(q, float)[None], np.asarray(x, float)[None], origin)[0])
        i = self.model.update(q, x, origin)
        if self._own is not None:
            self._add_own(np.array([i]))
            if self._votes and self._transferred_live:  # judged as it arrives, before the probe acts on it
                self._judge(np.array([i]))
        if self._p["probe"] == "on" and self._transferred_live:
            self._probe(np.asarray(q, float).reshape(-1), np.asarray(x, float).reshape(-1))
        self._own_added(1)
        return i

    def update_batch(self, Q, X, origin=origins.OWN) -> np.ndarray:
        idx = self.model.update_batch(Q, X, origin)
        org = self.database.origin[idx]
        self._n_transferred += int(np.count_nonzero(org == origins.TRANSFERRED))
        if self._own is not None:
            self._add_own(idx)
            self._judge_pending = self._votes and self._n_transferred > 0  # at the next goal: after the checks below
        if np.any(org == origins.TRANSFERRED):
            if self._p["consistency"] == "on":
                self._check_batch(idx[org == origins.TRANSFERRED])
            self.recheck()
        self._own_added(int(np.count_nonzero(org != origins.TRANSFERRED)))
        return idx

    def load(self, Q, X, origin, retired) -> int:
        """Restore a database and the decisions made on it (a restarted learner): the rows
        go in unchecked, the listed transferred rows are retired again. Returns how many
        listed indices were ignored (not a transferred row of this database)."""
        idx = self.model.update_batch(Q, X, origin)
        db = self.database
        self._n_transferred += int(np.count_nonzero(db.origin[idx] == origins.TRANSFERRED))
        r = np.asarray(retired, dtype=np.int64).reshape(-1)
        ok = (r >= 0) & (r < len(db))
        ok[ok] = db.origin[r[ok]] == origins.TRANSFERRED
        db.retire(r[ok])
        if self._own is not None:  # the judgements are not stored: judged again, as they stand now
            self._add_own(idx)
            self._judge_pending = self._votes and self._n_transferred > 0
        return int(np.count_nonzero(~ok))

    @property
    def _transferred_live(self) -> bool:
        return self._n_transferred > self.database.retired_count

    def insert_transferred(self, Q, X) -> np.ndarray:
        """Add a transferred batch and check it at once; returns the database indices."""
        return self.update_batch(Q, X, origins.TRANSFERRED)

    # -- fallback: own ---------------------------------------------------------------------------
    @property
    def own_model(self) -> MemoryModel | None:
        """The model of the robot's own samples alone (fallback: own), else None."""
        return self._own

    def judgements(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions (n, m), gains (n,)) of the own samples judged so far, in the order judged:
        a gain is the all-samples model's leave-one-out miss minus the own-only model's (empty
        without the fallback)."""
        if self._own is None:
            return np.empty((0, self.task_dim)), np.empty(0)
        return self._judged_x[: self._n_judged].copy(), self._gain[: self._n_judged].copy()

    def _add_own(self, idx: np.ndarray) -> None:
        """Rows idx of the database (just added) into the own-only model, if not transferred."""
        n = len(self.database)
        if self._own_row.shape[0] < n:
            grow = max(n, 2 * self._own_row.shape[0])
            self._own_row = np.r_[self._own_row, np.full(grow - self._own_row.shape[0], -1, dtype=np.int64)]
            self._judged = np.r_[self._judged, np.zeros(grow - self._judged.shape[0], dtype=bool)]
        db = self.database
        mine = idx[db.origin[idx] != origins.TRANSFERRED]
        if mine.size == 1:  # babbling's one sample: the model's per-sample path
            i = int(mine[0])
            self._own_row[i] = self._own.update(db.q[i], db.x[i], int(db.origin[i]))
        elif mine.size:
            self._own_row[mine] = self._own.update_batch(db.q[mine], db.x[mine], db.origin[mine])

    def _judge(self, rows: np.ndarray) -> None:
        """Judge own rows: each one's position predicted by every other live sample and by the
        other own samples (leave-one-out), gain = the first miss minus the second."""
        db, own = self.database, self._own
        if len(own) <= self.dof + 1:  # the own-only model cannot leave one out and still fit:
            self._judge_pending = True  # judged at a later goal
            return
        xs, gains = [], []
        for i in rows:
            q, x = db.q[i], db.x[i]
            try:
                miss_all = np.linalg.norm(self.model.forward_leaving_out(q, int(i)) - x)
                miss_own = np.linalg.norm(own.forward_leaving_out(q, int(self._own_row[i])) - x)
            except EmptyModelError:
                continue
            self._judged[i] = True
            xs.append(x)
            gains.append(miss_all - miss_own)
        if xs:
            n, add = self._n_judged, len(xs)
            if self._gain.shape[0] < n + add:  # grown by doubling: one judgement per own sample
                cap = max(n + add, 2 * self._gain.shape[0], 64)
                self._judged_x = np.vstack([self._judged_x[:n], np.empty((cap - n, self.task_dim))])
                self._gain = np.r_[self._gain[:n], np.empty(cap - n)]
            self._judged_x[n: n + add] = xs
            self._gain[n: n + add] = gains
            self._n_judged = n + add

    def _own_answers(self, X: np.ndarray) -> np.ndarray:
        """Per goal: answer it from the own-only model (module doc)."""
        if self._judge_pending:
            self._judge_pending = False
            n = len(self.database)
            todo = np.flatnonzero((self._own_row[:n] >= 0) & ~self._judged[:n])
            self._judge(todo)
        out = np.zeros(X.shape[0], dtype=bool)
        n = self._n_judged
        if n < _FALLBACK_MIN_VOTES:
            return out
        m, radius = self._p["fallback_neighbours"], self._p["fallback_radius"]
        xs, gain = self._judged_x[:n], self._gain[:n]
        for r, x in enumerate(X):  # row by row: a goal's answer is the same alone or in a batch
            d = np.sqrt(((xs - x) ** 2).sum(axis=1))
            close = np.flatnonzero(d <= radius)
            if close.size < _FALLBACK_MIN_VOTES:
                continue
            if close.size > m:  # the m nearest, ties to the earlier judged
                close = close[np.argsort(d[close], kind="stable")[:m]]
            out[r] = gain[close].sum() > 0
        return out

    # -- trust ---------------------------------------------------------------------------------
    def _own_added(self, n: int) -> None:
        self._since_check += n
        if self._since_check >= self._p["recheck_every"]:
            self.recheck()

    def _probe(self, q: np.ndarray, x: np.ndarray) -> None:
        """One own sample (q, x) against the transferred points around q: the transfer is
        asked to predict what the robot just measured; where it fails, its points there go."""
        db = self.database
        tree, rows = self._live_transferred_tree()
        if rows.size < self._k:
            return
        d, j = tree.query(q, self._k, distance_upper_bound=self._p["probe_radius"])
        if not np.isfinite(d[-1]):  # fewer than k within the radius: nothing to test
            return
        # the database's order (distance, then the older row), so the fit is the same as a search's
        order = np.lexsort((rows[j], d))
        idx = rows[j][order]
        _, x_hat = own_evidence(db.q[idx], db.x[idx], q[None], self._k)
        if not np.isfinite(x_hat).all():
            return
        if np.linalg.norm(x_hat[0] - x) > self._p["probe_m"]:
            self.retired_probed += db.retire(idx)
        else:
            self._mark_tested(idx)

    def _mark_tested(self, idx: np.ndarray) -> None:
        if self._tested.shape[0] < len(self.database):
            grown = np.zeros(max(len(self.database), 2 * self._tested.shape[0]), dtype=bool)
            grown[: self._tested.shape[0]] = self._tested
            self._tested = grown
        self._tested[idx] = True

    def untested_count(self) -> int:
        """Live transferred samples that no probe has tested yet."""
        return int(self._untested_rows().size)

    def _untested_rows(self) -> np.ndarray:
        """Live transferred rows that no probe has tested yet and that a probe standing on
        them could test (k live transferred points within probe_radius, themselves included);
        none with the probe off. Not kept across load(): a restarted learner tests again."""
        tree, rows = self._live_transferred_tree()
        if self._p["probe"] == "off" or rows.size < self._k:
            return rows[:0]
        tested = np.zeros(rows.size, dtype=bool)
        flagged = rows < self._tested.shape[0]  # rows past the flags' end are untested
        tested[flagged] = self._tested[rows[flagged]]
        cand = np.flatnonzero(~tested)
        if cand.size == 0:
            return rows[:0]
        d, _ = tree.query(self.database.q[rows[cand]], self._k, distance_upper_bound=self._p["probe_radius"])
        probeable = np.isfinite(d.reshape(cand.size, self._k)[:, -1])
        return rows[cand[probeable]]

    def untested_sample(self, rng: np.random.Generator, share: float | None = None
                        ) -> tuple[np.ndarray, np.ndarray] | None:
        """(q, x) of a live transferred sample that no probe has tested yet (drawn uniformly
        with rng), or None when there is none or, given share, when a draw of rng falls at or
        above it (made only if there is one). The babbler's verification movements go there
        (kin_learner.babbling, verify): a wrong local map over a region is locally consistent,
        and only the robot's own measurements where it lies can expose it."""
        rows = self._untested_rows()
        if rows.size == 0 or (share is not None and rng.random() >= share):
            return None
        i = rows[rng.integers(rows.size)]
        return self.database.q[i].copy(), self.database.x[i].copy()

    def _live_transferred_tree(self) -> tuple[cKDTree, np.ndarray]:
        """A k-d tree of the live transferred rows' q, rebuilt only when they change (a
        transfer, a retirement): the probe's search, bounded by its radius, costs a tree
        query instead of a filtered search over the whole database."""
        db = self.database
        key = (self._n_transferred, db.retired_count)
        if self._tree_key != key:
            rows = np.flatnonzero((db.origin == origins.TRANSFERRED) & ~db.retired)
            self._tree = (cKDTree(db.q[rows] if rows.size else np.empty((0, self.dof))), rows)
            self._tree_key = key
        return self._tree

    def _check_batch(self, idx: np.ndarray) -> int:
        """Retire the points of a transferred batch that sit off the smooth local map of their
        transferred neighbours (a corrupted point); returns how many."""
        db = self.database
        q, x = db.q[idx], db.x[idx]
        bad = np.zeros(idx.size, dtype=bool)
        # Trimmed rounds: a fit among corrupted neighbours misses clean points too, so each
        # round judges every point against the points the last round kept (itself left out).
        # The quadratic check is meant for a tolerance a few times tighter, where a first round
        # among all neighbours would condemn nearly every clean point next to a corrupted one:
        # its tolerance starts 8x wider and halves each round down to consistency_m.
        tol, degree = self._p["consistency_m"], self._p["consistency_degree"]
        tolerances = [tol] * _CONSISTENCY_ROUNDS if degree == 1 else [8 * tol, 4 * tol, 2 * tol] + [tol] * _CONSISTENCY_ROUNDS
        for t in tolerances:
            _, err = self._batch_misses(q, x, bad, self._consistency_k, degree)
            now = err > t  # a point that cannot be fitted is kept
            if np.array_equal(now, bad) and t == tol:
                break
            bad = now
        if self._p["consistency_refine"] == "on":
            bad = self._refine_batch(q, x, bad)
        self.retired_inconsistent += int(bad.sum())
        return db.retire(idx[bad])

    def _refine_batch(self, q: np.ndarray, x: np.ndarray, bad: np.ndarray) -> np.ndarray:
        """The batch check's verdicts refined: every point judged again by a local quadratic fit
        of the points the last round kept, until no verdict changes (or _REFINE_ROUNDS). The
        first rounds (linear, or quadratic with consistency_degree 2) leave the corrupted points
        less than their tolerance off (a line through a bent neighbourhood misses clean points by
        nearly as much); among their survivors a quadratic fit is mostly of clean points and
        bends with the arm, so a tighter tolerance finds those points and gives back clean ones
        the linear fit condemned. Starting from all points instead, the quadratic's wider
        neighbourhoods are contaminated (docs/results.md section 8)."""
        tol, k = self._p["consistency_refine_m"], self._fit_k(2)
        for _ in range(_REFINE_ROUNDS):
            checkable, err = self._batch_misses(q, x, bad, k, 2)
            now = np.where(checkable, err > tol, bad)  # a point that cannot be fitted keeps its verdict
            if np.array_equal(now, bad):
                break
            bad = now
        return bad

    def _batch_misses(self, q: np.ndarray, x: np.ndarray, bad: np.ndarray, k: int, degree: int
                      ) -> tuple[np.ndarray, np.ndarray]:
        """One round of the batch check: (checkable, miss) per point, the distance from its
        position to a local fit of the k nearest points not in `bad` (itself left out), where
        the k-th of them lies within consistency_radius; miss 0 elsewhere."""
        ref = np.flatnonzero(~bad)
        pos = np.full(len(q), -1)
        pos[ref] = np.arange(ref.size)
        h, x_hat = own_evidence(q[ref], x[ref], q, k, leave_out=pos, degree=degree)
        checkable = h <= self._p["consistency_radius"]
        err = np.zeros(len(q))
        err[checkable] = np.linalg.norm(x_hat[checkable] - x[checkable], axis=1)
        return checkable, err

    def recheck(self) -> int:
        """Check every live transferred sample against the own samples now; returns how many
        were retired."""
        self._since_check = 0
        db = self.database
        n = len(db)
        if n == 0:
            return 0
        org, dead = db.origin, db.retired
        live_t = np.flatnonzero((org == origins.TRANSFERRED) & ~dead)
        own = np.flatnonzero(org != origins.TRANSFERRED)
        if live_t.size == 0 or own.size == 0:
            return 0
        self.checks += 1
        q_own, x_own = db.q[own], db.x[own]
        tree = cKDTree(q_own)
        q_t = db.q[live_t]
        retire = np.zeros(live_t.size, dtype=bool)
        if self._p["contradiction"] == "on" and own.size >= self._k:
            h, x_hat = own_evidence(q_own, x_own, q_t, self._k, tree)
            checkable = h <= self._p["radius"]
            err = np.linalg.norm(x_hat[checkable] - db.x[live_t[checkable]], axis=1)
            tol = self._p["tolerance_m"]
            if self._p["tolerance_growth"] == "own" and checkable.any():
                tol = tol + self._curvature(q_own, x_own, tree) * h[checkable] ** 2
            contradicted = np.zeros(live_t.size, dtype=bool)
            contradicted[np.flatnonzero(checkable)[err > tol]] = True
            retire |= contradicted
            self.retired_contradicted += int(contradicted.sum())
        if self._p["probe_region"] == "on":
            outvoted = self._outvoted(own, live_t) & ~retire
            retire |= outvoted
            self.retired_outvoted += int(outvoted.sum())
        if self._p["supersede"] == "on" and own.size >= self._p["cover"]:
            dist, _ = tree.query(q_t, self._p["cover"])
            kth = dist.reshape(live_t.size, -1)[:, -1]
            covered = (kth <= self._p["cover_radius"]) & ~retire
            retire |= covered
            self.retired_superseded += int(covered.sum())
        return db.retire(live_t[retire])

    def _near_missed(self, X: np.ndarray) -> np.ndarray:
        """agree_where: missed: per goal, whether an own sample the regional probe has ever found
        missed lies within agree_radius of it (task space)."""
        rows = np.flatnonzero(self._ever_missed)
        if rows.size == 0:
            return np.zeros(X.shape[0], dtype=bool)
        if self._missed_tree is None or self._missed_tree[0] != rows.size:  # only ever grows
            self._missed_tree = (rows.size, cKDTree(self.database.x[rows]))
        d, _ = self._missed_tree[1].query(X, 1, distance_upper_bound=self._p["agree_radius"])
        return np.isfinite(np.asarray(d).reshape(-1))

    def agreement_zone(self, X) -> np.ndarray:
        """Per goal (rows of X), whether agreement decides it (fallback: agree): everywhere, near
        an own sample the regional probe found missed (agree_where: missed), or where the
        checks retired much of the transferred data nearby (contaminated); with agree_when:
        competent only where the own model is competent too (own_competent); all False
        without agreement. As the checks stand now."""
        X = finite_rows(X, self.task_dim, "x")
        where = self._p["agree_where"] if self._p["fallback"] == "agree" else None
        if where == "everywhere":
            zone = np.ones(X.shape[0], dtype=bool)
        elif where == "missed":
            zone = self._near_missed(X)
        elif where == "contaminated":
            zone = self._contaminated(X)
        else:
            return np.zeros(X.shape[0], dtype=bool)
        if self._p["agree_when"] == "competent" and zone.any():
            zone[zone] = self.own_competent(X[zone])
        return zone

    def own_competent(self, X) -> np.ndarray:
        """agree_when: competent: per goal (rows of X), whether each of the agree_competent_k own
        samples nearest to it (task space) lies within agree_competent_radius and is predicted
        within agree_competent_m by a leave-one-out local fit of the other own samples (llm's
        degree, linear for the other models). False without the own-only model."""
        X = finite_rows(X, self.task_dim, "x")
        out = np.zeros(X.shape[0], dtype=bool)
        if self._own is None:
            return out
        db, m = self._own.database, self._p["agree_competent_k"]
        degree = int(self._own._params.get("degree", 1))
        k = self._fit_k(degree)
        # too few own samples to leave one out and still fit (the own database retires nothing,
        # so its index never pads a search with -1)
        if db.live_count < max(m, k + 1):
            return out
        d, rows = db.nearest_x_batch(X, m)
        near = (d <= self._p["agree_competent_radius"]).all(axis=1)
        if not near.any():
            return out
        r = rows[near].reshape(-1)
        # one leave-one-out fit per distinct own sample asked (neighbouring goals share them)
        u, inv = np.unique(r, return_inverse=True)
        _, x_hat = own_evidence(db.q, db.x, db.q[u], k, _IndexQuery(db), leave_out=u, degree=degree)
        err = np.linalg.norm(x_hat - db.x[u], axis=1)  # NaN (nothing to fit) is not competent
        ok = (err < self._p["agree_competent_m"])[inv].reshape(-1, m)
        out[near] = ok.all(axis=1)
        return out

    def _contaminated(self, X: np.ndarray) -> np.ndarray:
        """agree_where: contaminated: per goal, whether the checks have retired more than
        agree_share of the agree_neighbours transferred points nearest to it (task space; all
        of them with 0 neighbours or fewer points)."""
        db = self.database
        if self._transferred_x_tree is None or self._transferred_x_tree[0] != self._n_transferred:
            # transferred rows only ever grow (retiring keeps them): rebuilt when a batch arrives
            rows = np.flatnonzero(db.origin == origins.TRANSFERRED)
            self._transferred_x_tree = (self._n_transferred, rows, cKDTree(db.x[rows]) if rows.size else None)
        _, rows, tree = self._transferred_x_tree
        m = self._p["agree_neighbours"]
        if m == 0 or rows.size <= m:
            return np.full(X.shape[0], bool(rows.size) and db.retired[rows].mean() > self._p["agree_share"])
        _, j = tree.query(X, m)
        return db.retired[rows[np.reshape(j, (X.shape[0], m))]].mean(axis=1) > self._p["agree_share"]

    def _outvoted(self, own: np.ndarray, live_t: np.ndarray) -> np.ndarray:
        """probe_region (module doc): per live transferred row (database rows live_t, ascending),
        whether the own samples (database rows `own`) around it outvote it. Records the own
        samples found missed (agree_where: missed)."""
        tree, rows = self._live_transferred_tree()
        # the tree's rows are the live transferred rows in the same order: what is fitted is
        # exactly what is judged
        assert np.array_equal(rows, live_t), "live transferred rows out of step with the tree"
        db = self.database
        q_t = db.q[live_t]
        out = np.zeros(q_t.shape[0], dtype=bool)
        if rows.size < self._region_k:
            return out
        q_own, x_own = db.q[own], db.x[own]
        h, x_hat = own_evidence(db.q[rows], db.x[rows], q_own, self._region_k, tree,
                                degree=self._p["probe_region_degree"])
        asked = h <= self._p["probe_region_fit_radius"]  # k live transferred points close enough to fit
        if not asked.any():
            return out
        missed = asked.copy()
        missed[asked] = np.linalg.norm(x_hat[asked] - x_own[asked], axis=1) > self._p["probe_m"]
        if not missed.any():
            return out
        if self._ever_missed.shape[0] < len(db):
            self._ever_missed = np.r_[self._ever_missed, np.zeros(len(db) - self._ever_missed.shape[0], dtype=bool)]
        self._ever_missed[own[missed]] = True
        m = self._p["probe_region_voters"]
        d, j = cKDTree(q_own[asked]).query(q_t, m, distance_upper_bound=self._p["probe_region_radius"])
        d, j = d.reshape(q_t.shape[0], m), j.reshape(q_t.shape[0], m)
        full = np.isfinite(d[:, -1])  # m voters close enough
        against = missed[asked][np.where(full[:, None], j, 0)].sum(axis=1)
        return full & (against > self._p["probe_region_share"] * m)

    def _curvature(self, q_own: np.ndarray, x_own: np.ndarray, tree: cKDTree) -> float:
        """c of the contradiction tolerance tolerance_m + c h^2: how far the robot's own local
        fits miss its own samples (each left out of its own fit) beyond tolerance_m, per h^2,
        at growth_quantile. Own data only; 0 with too few own samples."""
        if q_own.shape[0] < self._k + 1:
            return 0.0
        h, x_hat = own_evidence(q_own, x_own, q_own, self._k, tree, leave_out=np.arange(q_own.shape[0]))
        ok = np.isfinite(h) & (h > 0)
        if not ok.any():
            return 0.0
        excess = np.maximum(np.linalg.norm(x_hat[ok] - x_own[ok], axis=1) - self._p["tolerance_m"], 0.0)
        return float(np.quantile(excess / h[ok] ** 2, self._p["growth_quantile"]))

    def retired_count(self) -> int:
        return self.database.retired_count

    def transferred_count(self) -> int:
        return int(np.count_nonzero(self.database.origin == origins.TRANSFERRED))

    def retired_transferred_mask(self) -> np.ndarray:
        """Per transferred sample, in insertion order: retired?"""
        db = self.database
        return db.retired[db.origin == origins.TRANSFERRED]
