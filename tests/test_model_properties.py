"""Every model answers every finite database: no exception, no NaN, inverse inside the limits.

Generated databases are built to hit the degenerate cases that real data produces: duplicated
samples, points clipped to a joint limit (a column with no spread), collinear or all-identical
neighbourhoods, tiny and huge spreads, joints with lo == hi, and goals far outside the data.
At least 1000 databases per model (issue "Robust transfer", item 1): each model's defaults get
1000; every further variant of it 300, to keep the suite's time (each still meets every kind
of degenerate database many times over); the transfer-vetting wrapper 1000 per inner model
with the own-model fallback and 500 without, 300 with the agreed answers (fallback: agree).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kin_common import origins
from kin_learner import models
from kin_learner.models import EmptyModelError, make_model
from kin_learner.trust import TRUST_MODELS, TrustedModel

# model name, parameters: every model and every variant of one (the defaults first)
VARIANTS = [
    ("nn", {}),
    ("wnn", {}),
    ("wnn", {"inverse_mode": "explauto"}),
    ("wnn", {"inverse_mode": "direct"}),
    ("nswnn", {}),
    ("nswnn", {"age": "rank"}),
    ("nswnn", {"age": "horizon", "horizon": 3, "apply_to": "transferred"}),
    ("llm", {}),
    ("llm", {"k": "dof + 1", "damping": 0.0}),  # the smallest neighbourhood a fit allows
    ("llm", {"starts": 4, "start_tolerance": 0.0}),
    ("llm", {"spread_damping": 0.03}),
    ("llm", {"spread_damping": 10.0, "damping": 0.0}),  # a penalty that dominates, without lambda
    ("llm", {"trim": "transferred"}),
    ("llm", {"trim": "transferred", "trim_score": "loo"}),
    ("llm", {"degree": 2}),  # local quadratic fits (a linear one while fewer samples are near)
    ("llm", {"degree": 2, "damping": 0.0, "spread_damping": 0.03}),
]


@st.composite
def databases(draw):
    """(dof, task_dim, limits, Q, X, origin, goals, qs): a database and queries for it."""
    dof = draw(st.integers(1, 4))
    task_dim = draw(st.integers(1, 3))
    scale = 10.0 ** draw(st.integers(-9, 6))  # spread of the data
    centre = draw(st.floats(-100, 100))
    lo = draw(st.lists(st.floats(-4, 4), min_size=dof, max_size=dof))
    width = draw(st.lists(st.sampled_from([0.0, 1e-9, 0.5, 3.0]), min_size=dof, max_size=dof))
    limits = np.array([[a, a + w] for a, w in zip(lo, width, strict=True)])
    n = draw(st.integers(1, 30))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["random", "duplicates", "clipped", "collinear", "identical"]))
    Q = centre * 0.01 + scale * rng.standard_normal((n, dof))
    if kind == "duplicates":
        Q = Q[rng.integers(0, max(1, n // 3), n)]
    elif kind == "clipped":
        Q = np.clip(Q, limits[:, 0], limits[:, 1])
    elif kind == "collinear":
        Q = Q[:1] + np.outer(rng.standard_normal(n), rng.standard_normal(dof)) * scale
    elif kind == "identical":
        Q = np.repeat(Q[:1], n, axis=0)
    X = centre + scale * np.tanh(Q @ rng.standard_normal((dof, task_dim)))
    if kind in ("collinear", "identical"):
        X = X[:1] + np.outer(rng.standard_normal(n), np.ones(task_dim)) * scale * (kind == "collinear")
    origin = rng.choice([origins.OWN, origins.TRANSFERRED, origins.CORRESPONDENCE], n)
    goal_scale = 10.0 ** draw(st.integers(-9, 6))
    # 9 goals: enough that inverse_batch takes llm's stacked path (models._BATCH_MIN)
    goals = centre + goal_scale * rng.standard_normal((9, task_dim))
    goals[0] = X[rng.integers(n)]  # an exact hit
    qs = np.vstack([Q[rng.integers(n)], scale * rng.standard_normal((2, dof))])
    return dof, task_dim, limits, Q, X, origin, goals, qs


def _check(model, limits, goals, qs, task_dim):
    assert goals.shape[0] >= models._BATCH_MIN  # the stacked path is the one inverse_batch takes
    for inv in (model.inverse_batch(goals), np.array([model.inverse(g) for g in goals])):
        assert np.isfinite(inv).all()
        assert np.all(inv >= limits[:, 0]) and np.all(inv <= limits[:, 1])
    fwd = model.forward_batch(qs)
    assert fwd.shape == (qs.shape[0], task_dim) and np.isfinite(fwd).all()


DEFAULTS = [(n, p) for n, p in VARIANTS if not p]
FURTHER = [(n, p) for n, p in VARIANTS if p]


def _ids(variants):
    return [f"{n}-{'-'.join(map(str, p.values())) or 'default'}" for n, p in variants]


def test_every_model_has_its_defaults_among_the_variants():
    assert sorted(n for n, _ in DEFAULTS) == sorted(models.MODEL_PARAMS)


# Two tests, not one with the count chosen inside: hypothesis keys its database of failing
# examples by the test (and pytest's parameter id) only for a top-level @given, so a failure
# found for one variant is replayed for that variant on the next run.
@pytest.mark.parametrize(("name", "params"), DEFAULTS, ids=_ids(DEFAULTS))
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(db=databases())
def test_every_model_answers_every_finite_database(name, params, db):
    _answers_every_finite_database(name, params, db)


@pytest.mark.parametrize(("name", "params"), FURTHER, ids=_ids(FURTHER))
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(db=databases())
def test_every_variant_answers_every_finite_database(name, params, db):
    _answers_every_finite_database(name, params, db)


def _answers_every_finite_database(name, params, db):
    dof, task_dim, limits, Q, X, origin, goals, qs = db
    if params.get("k") == "dof + 1":
        params = {**params, "k": dof + 1}
    model = make_model(name, dof, limits, task_dim=task_dim, **params)
    with np.errstate(all="ignore"):  # overflow warnings on 1e6-scale data are fine; NaN is not
        model.update_batch(Q, X, origin)
        _check(model, limits, goals, qs, task_dim)


@pytest.mark.parametrize("name", TRUST_MODELS)
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(db=databases(), own_first=st.integers(0, 10))
def test_trusted_models_answer_every_finite_database(name, db, own_first):
    """The transfer-vetting wrapper (kin_learner.trust) on the same databases, with the
    own-model fallback: own samples, then a transferred batch (vetted), then more own samples
    (rechecks; judged as they arrive, the earlier ones at the first goal)."""
    _trusted_answers_every_finite_database(name, "own", db, own_first)


@pytest.mark.parametrize("name", TRUST_MODELS)
@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(db=databases(), own_first=st.integers(0, 10))
def test_trusted_models_without_the_fallback_answer_every_finite_database(name, db, own_first):
    _trusted_answers_every_finite_database(name, "off", db, own_first)


@pytest.mark.parametrize("name", TRUST_MODELS)
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(db=databases(), own_first=st.integers(0, 10), competent=st.sampled_from((False, True)))
def test_trusted_models_with_agreed_answers_answer_every_finite_database(name, db, own_first, competent):
    """fallback: agree scores both models' answers by both models' forward predictions: on
    these databases those can overflow or come out NaN, and the answers must still be finite
    and inside the limits; with agree_when: competent too (every own sample near enough)."""
    when = {"agree_when": "competent", "agree_competent_radius": 1e9} if competent else {}
    _trusted_answers_every_finite_database(name, "agree", db, own_first, **when)


@pytest.mark.parametrize("name", TRUST_MODELS)
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(db=databases(), own_first=st.integers(0, 10), degree=st.sampled_from((1, 2)),
       where=st.one_of(st.fixed_dictionaries({"agree_where": st.just("missed"),
                                              "agree_radius": st.sampled_from((0.01, 0.1, 1.0, 10.0))}),
                       st.fixed_dictionaries({"agree_where": st.just("contaminated"),
                                              "agree_neighbours": st.sampled_from((0, 1, 5, 10)),
                                              "agree_share": st.sampled_from((0.0, 0.2, 0.5))})),
       refine=st.sampled_from(("off", "on")),
       when=st.one_of(st.just({}), st.fixed_dictionaries({
           "agree_when": st.just("competent"), "agree_competent_k": st.sampled_from((1, 3, 20)),
           "agree_competent_radius": st.sampled_from((0.01, 1e9)), "agree_competent_m": st.sampled_from((0.01, 1e9))})))
def test_trusted_models_with_the_regional_probe_answer_every_finite_database(name, db, own_first, degree, where, refine,
                                                                             when):
    """probe_region fits the transferred points around every own command (degree 2 and 1) and
    lets the nearest own samples vote, and agreement decides the goals near the missed ones
    (agree_where: missed; zones of 0.01 to 10 m, so some goals are in one and some not) or where
    the checks retired more than a share of the nearest transferred points (contaminated; the
    whole batch, 1, 5 or 10 of them, shares 0 to 0.5), with or without the refined batch check
    (consistency_refine), and only where the own model predicts its own samples or everywhere
    (agree_when): on duplicates and degenerate spreads too."""
    _trusted_answers_every_finite_database(name, "agree", db, own_first, probe_region="on",
                                           probe_region_degree=degree, probe_region_fit_radius=1e9,
                                           consistency_refine=refine,
                                           **({"consistency_radius": 1e9} if refine == "on" else {}), **where, **when)


def _trusted_answers_every_finite_database(name, fallback, db, own_first, **trust):
    dof, task_dim, limits, Q, X, origin, goals, qs = db
    model = TrustedModel(make_model(name, dof, limits, task_dim=task_dim), recheck_every=2, fallback=fallback,
                         fallback_radius=1e9, **trust)  # every judged sample votes: the switch is exercised
    with np.errstate(all="ignore"):
        k = min(own_first, len(Q))
        model.update_batch(Q[:k], X[:k])
        model.insert_transferred(Q[k:], X[k:])
        for q, x in zip(Q[:k], X[:k], strict=True):  # own samples again: rechecks run
            model.update(q, x)
        if model.database.live_count == 0:  # e.g. a whole batch judged inconsistent
            with pytest.raises(EmptyModelError):
                model.inverse(goals[0])
            model.update(Q[0], X[0])
        _check(model, limits, goals, qs, task_dim)
        assert model.retired_count() <= model.transferred_count()
