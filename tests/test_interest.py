"""Active goal selection: the competence-progress interest model and the babbler's goals="interest"."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from kin_common.errors import ConfigError
from kin_eval.grid import test_grid as grid_for
from kin_learner.babbling import GoalBabbler
from kin_learner.interest import InterestModel
from kin_learner.models import make_model
from kin_sim import load_arm

ROOT = Path(__file__).resolve().parents[1]
ARM = load_arm(ROOT / "configs/arms/two_link.yaml")
BOX = [[0.0, 1.0], [-1.0, 1.0]]


def model_of(**kw) -> InterestModel:
    return InterestModel(BOX, np.random.default_rng(0), **kw)


def test_regions_tile_the_box_and_points_outside_go_to_the_nearest():
    m = model_of(regions=4)
    assert m.n_regions == 16
    for i in range(m.n_regions):
        cell = m.region_box(i)
        assert m.region_of(cell.mean(axis=1)) == i
    assert np.allclose(m.region_box(0), [[0.0, 0.25], [-1.0, -0.5]])
    assert m.region_of([-5.0, -5.0]) == 0 and m.region_of([5.0, 5.0]) == 15
    assert m.region_of([1.0, 1.0]) == 15  # the upper edge belongs to the last cell


def test_interest_is_absolute_competence_progress_and_untried_regions_get_the_largest():
    m = model_of(regions=2, window=4)
    a, b, c = m.region_box(0).mean(axis=1), m.region_box(1).mean(axis=1), m.region_box(2).mean(axis=1)
    for miss in (0.4, 0.4, 0.1, 0.1):  # improving: progress 0.3 / diagonal
        m.record(a, a + [miss, 0.0])
    for _ in range(4):  # the same miss every time: no progress
        m.record(b, b + [0.2, 0.0])
    m.record(c, c + [0.5, 0.0])  # tried once: not enough to measure progress
    w = m.interests()
    assert w[0] == pytest.approx(0.3 / np.sqrt(5)) and w[1] == 0.0
    assert w[2] == w[3] == pytest.approx(w[0])
    for miss in (0.4, 0.4, 0.4):  # getting worse counts too; the window keeps the last 4
        m.record(a, a + [miss, 0.0])
    assert m.interests()[0] == pytest.approx(0.15 / np.sqrt(5))


def test_goals_go_to_the_regions_with_progress():
    m = model_of(regions=2, window=4, uniform_share=0.0)
    for i in range(4):
        centre = m.region_box(i).mean(axis=1)
        for miss in (0.4, 0.4, 0.1, 0.1) if i == 3 else (0.2,) * 4:
            m.record(centre, centre + [miss, 0.0])
    goals = np.array([m.sample() for _ in range(200)])
    assert all(m.region_of(g) == 3 for g in goals)
    cell = m.region_box(3)
    assert np.all(goals >= cell[:, 0]) and np.all(goals <= cell[:, 1])
    # with a uniform share, some goals land elsewhere, all inside the box
    m.uniform_share = 0.5
    goals = np.array([m.sample() for _ in range(200)])
    others = sum(m.region_of(g) != 3 for g in goals)
    assert 40 < others < 110  # 0.5 * 3/4 of 200 = 75 expected
    assert np.all(goals >= np.array(BOX)[:, 0]) and np.all(goals <= np.array(BOX)[:, 1])


def test_no_progress_anywhere_draws_uniformly():
    m = model_of(regions=2, window=4, uniform_share=0.0)
    for i in range(4):
        centre = m.region_box(i).mean(axis=1)
        for _ in range(4):
            m.record(centre, centre)
    assert not m.interests().any()
    goals = np.array([m.sample() for _ in range(400)])
    assert len({m.region_of(g) for g in goals}) == 4


@pytest.mark.parametrize(("kw", "match"), [
    ({"regions": 0}, "regions: got 0"),
    ({"regions": 2.5}, "regions"),
    ({"window": 1}, "window: got 1"),
    ({"uniform_share": 1.5}, "uniform_share: got 1.5"),
    ({"uniform_share": True}, "uniform_share"),
])
def test_bad_parameters_are_named(kw, match):
    with pytest.raises(ConfigError, match=match):
        model_of(**kw)
    with pytest.raises(ConfigError, match="bounds"):
        InterestModel([[1.0, 0.0]], np.random.default_rng(0))


def test_state_dict_round_trip_continues_identically():
    m = model_of(regions=3, window=6, uniform_share=0.3)
    rng = np.random.default_rng(5)
    for _ in range(40):
        g = m.sample()
        m.record(g, g + rng.normal(0, 0.05, 2))
    twin = InterestModel(BOX, np.random.default_rng(123), regions=3, window=6, uniform_share=0.3)
    twin.load_state_dict(json.loads(json.dumps(m.state_dict())))
    assert np.array_equal(twin.interests(), m.interests())
    assert np.array_equal([twin.sample() for _ in range(20)], [m.sample() for _ in range(20)])
    with pytest.raises(ValueError, match="regions"):
        model_of(regions=2).load_state_dict(m.state_dict())


# -- in the babbler ---------------------------------------------------------------------------


def babble(n, goals="interest", seed=3, grid=None, every=50):
    """llm babbling on the analytic arm; with a grid, the evaluator's queries between steps."""
    model = make_model("llm", ARM.dof, ARM.limits)
    b = GoalBabbler.for_arm(model, ARM, seed=seed, sigma=0.2, sigma_delta_ratio=1.0, goals=goals)
    for step in range(n):
        q = b.next_command()
        if grid is not None and step % every == 0 and len(model):
            model.inverse_batch(grid)
            assert np.array_equal(b.next_command(), q)
        b.observe(q, ARM.fk(q))
    return model, b


@pytest.mark.parametrize("goals", ["interest", "frontier"])
def test_babbling_is_identical_for_two_different_test_grids(goals):
    small, large = grid_for(ARM, 30), grid_for(ARM, 100)
    assert len(small) != len(large)
    a, ba = babble(400, goals, grid=small)
    b, bb = babble(400, goals, grid=large)
    c, _ = babble(400, goals)  # and without any evaluation
    for name in ("q", "x"):
        assert np.array_equal(getattr(a.database, name), getattr(b.database, name))
        assert np.array_equal(getattr(a.database, name), getattr(c.database, name))
    if goals == "interest":
        assert np.array_equal(ba.interest.interests(), bb.interest.interests())


def test_interest_goals_are_seeded_scored_per_subtarget_and_differ_from_uniform():
    a, ba = babble(300)
    b, _ = babble(300)
    u, bu = babble(300, goals="uniform")
    d, _ = babble(300, seed=4)
    assert np.array_equal(a.database.q, b.database.q)
    assert not np.allclose(a.database.q, u.database.q)
    assert not np.allclose(a.database.q, d.database.q)
    assert bu.interest is None and ba.interest.interests().shape == (36,)
    # every goal sub-target is scored, by how close the robot got to it; returns home are not
    model = make_model("llm", ARM.dof, ARM.limits)
    bab = GoalBabbler.for_arm(model, ARM, seed=3, goals="interest", window=10_000, p_home=0.3)
    attempts = []
    for _ in range(300):
        q = bab.next_command()
        target = bab.sub_target
        bab.observe(q, ARM.fk(q))
        if target is not None:
            attempts.append(-np.linalg.norm(ARM.fk(q) - target) / np.linalg.norm(np.ptp(bab.bounds, axis=1)))
    assert 100 < len(attempts) < 290  # some movements went home
    assert sorted(c for h in bab.interest._history for c in h) == pytest.approx(sorted(attempts))


def test_babbler_state_dict_carries_the_interest_model():
    model, b = babble(137)
    state = json.loads(json.dumps(b.state_dict()))
    twin_model = make_model("llm", ARM.dof, ARM.limits)
    twin_model.update_batch(model.database.q, model.database.x)
    twin = GoalBabbler.for_arm(twin_model, ARM, seed=0, sigma=0.2, sigma_delta_ratio=1.0, goals="interest")
    twin.load_state_dict(state)
    b.run(ARM.fk, 60)
    twin.run(ARM.fk, 60)
    assert np.array_equal(model.database.q, twin_model.database.q)


def test_goals_choice_is_checked():
    with pytest.raises(ConfigError, match="goals: got 'curious'.*uniform or interest"):
        GoalBabbler.for_arm(make_model("nn", ARM.dof, ARM.limits), ARM, goals="curious")
