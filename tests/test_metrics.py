"""Reaching errors, reaching rate and the Evaluation record."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kin_eval.metrics import (
    DEFAULT_THRESHOLD_M,
    Evaluation,
    evaluate,
    evaluation_from_errors,
    reaching_errors,
)


def test_errors_rate_and_stats_by_hand():
    goals = np.zeros((4, 2))
    reached = np.array([[0.003, 0.004], [0.01, 0.0], [0.0, 0.02], [0.0, -0.001]])
    err = reaching_errors(goals, reached)
    np.testing.assert_allclose(err, [0.005, 0.01, 0.02, 0.001])
    assert err[1] == 0.01  # exactly the threshold ...
    e = evaluate(goals, reached, samples=300, model="wnn")
    assert e.reaching_rate == 0.5  # ... is not reached (strict <)
    assert e.mean_error_m == pytest.approx(0.036 / 4)
    assert e.median_error_m == pytest.approx(0.0075)
    assert e.max_error_m == pytest.approx(0.02)
    assert (e.samples, e.model, e.threshold_m, e.goals, e.invalid) == (300, "wnn", DEFAULT_THRESHOLD_M, 4, 0)


def test_nan_reached_positions_are_failures_left_out_of_the_error_stats():
    goals = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    reached = np.array([[1.0, 0.002], [np.nan, 1.0], [0.5, np.inf]])
    err = reaching_errors(goals, reached)
    assert err[0] == pytest.approx(0.002) and np.isnan(err[1:]).all()
    e = evaluate(goals, reached, samples=10, model="m")
    assert e.reaching_rate == pytest.approx(1 / 3)  # the invalid goals count as not reached
    assert e.mean_error_m == pytest.approx(0.002) and e.max_error_m == pytest.approx(0.002)
    assert e.invalid == 2 and e.goals == 3


def test_all_invalid_gives_rate_zero_and_nan_errors():
    e = evaluation_from_errors(np.full(5, np.nan), samples=0, model="m")
    assert e.reaching_rate == 0.0 and e.invalid == 5
    assert math.isnan(e.mean_error_m) and math.isnan(e.median_error_m) and math.isnan(e.max_error_m)


def test_bad_inputs():
    with pytest.raises(ValueError, match="shape"):
        reaching_errors(np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="threshold_m"):
        evaluate(np.zeros((1, 2)), np.zeros((1, 2)), 0, "m", threshold_m=0.0)


def test_to_dict_is_strict_json_and_round_trips_with_nan():
    e = evaluation_from_errors(np.array([np.nan, np.nan]), samples=7, model="nswnn", threshold_m=0.02)
    d = e.to_dict()
    assert d["mean_error_m"] is None
    text = json.dumps(d, allow_nan=False)
    back = Evaluation.from_dict(json.loads(text))
    assert back.samples == 7 and back.model == "nswnn" and back.threshold_m == 0.02
    assert math.isnan(back.mean_error_m) and back.invalid == 2


def test_from_dict_reads_diagnostic_key_values_as_strings():
    e = evaluate(np.zeros((2, 2)), np.array([[0.0, 0.001], [0.0, 0.5]]), samples=100, model="wnn")
    as_strings = {k: str(v) for k, v in e.to_dict().items()} | {"extra": "ignored"}
    assert Evaluation.from_dict(as_strings) == e
    with pytest.raises(ValueError, match="reaching_rate"):
        Evaluation.from_dict({"samples": 1, "mean_error_m": 0.1, "threshold_m": 0.01, "model": "m"})


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)), min_size=1, max_size=40),
    st.floats(1e-4, 0.1),
)
def test_rate_is_the_share_below_threshold(rows, threshold):
    a = np.array(rows)
    goals, reached = a[:, :2], a[:, :2] + a[:, 2:]
    err = reaching_errors(goals, reached)
    e = evaluate(goals, reached, samples=1, model="m", threshold_m=threshold)
    assert e.reaching_rate == np.count_nonzero(err < threshold) / len(a)
    assert 0 <= e.reaching_rate <= 1
    assert err.min() - 1e-15 <= e.mean_error_m <= e.max_error_m + 1e-15
