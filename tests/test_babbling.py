"""Goal babbling: seeding, sub-target paths, noise walk, clipping, determinism, resuming."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from kin_common import origins
from kin_common.errors import ConfigError
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_sim import load_arm

ROOT = Path(__file__).resolve().parents[1]
ARM = load_arm(ROOT / "configs/arms/two_link.yaml")
BOX = [[-0.5, 1.2], [-1.2, 1.2]]


class Recorder:
    """Stand-in model: records inverse queries and updates, answers a fixed command."""

    def __init__(self, answer):
        self.answer, self.queries, self.updates = np.asarray(answer, float), [], []

    def inverse(self, x):
        self.queries.append(np.array(x))
        return self.answer.copy()

    def update(self, q, x):
        self.updates.append((np.array(q), np.array(x)))
        return len(self.updates) - 1


def babble(seed, n, interleave=False, **kw):
    model = make_model("wnn", ARM.dof, ARM.limits)
    b = GoalBabbler(model, ARM.home, ARM.limits, BOX, seed=seed, **kw)
    probe = np.random.default_rng(99)
    for _ in range(n):
        q = b.next_command()
        if interleave and len(model):  # an evaluator querying the model between steps
            model.inverse_batch(probe.uniform(-1, 1, (5, 2)))
            model.inverse(probe.uniform(-1, 1, 2))
            assert np.array_equal(b.next_command(), q)
        b.observe(q, ARM.fk(q))
    return model, b


def test_first_sample_is_home_and_seeds_the_model():
    model, b = babble(0, 1)
    assert b.sub_target is None
    assert np.array_equal(model.database.q[0], ARM.home)
    assert np.allclose(model.database.x[0], ARM.fk(ARM.home))


def test_deterministic_for_a_seed_and_unaffected_by_evaluator_queries():
    a, _ = babble(3, 150)
    b, _ = babble(3, 150, interleave=True)
    c, _ = babble(4, 150)
    assert np.array_equal(a.database.q, b.database.q)
    assert not np.allclose(a.database.q, c.database.q)


def test_subtargets_interpolate_from_the_movement_start_to_the_goal():
    rec = Recorder([0.1, 0.2])
    T = 4
    b = GoalBabbler(rec, ARM.home, ARM.limits, BOX, seed=1, n_subtargets=T)
    reached = np.random.default_rng(0).uniform(-1, 1, (2 * T + 1, 2))
    for x in reached:
        b.observe(b.next_command(), x)
    goals = [q for q in rec.queries]
    # movement 1 starts at the home sample's reached position, movement 2 at the last reached
    for m, start in enumerate([reached[0], reached[T]]):
        path = np.array(goals[m * T:(m + 1) * T])
        goal = path[-1]
        assert np.all((goal >= np.array(BOX)[:, 0]) & (goal <= np.array(BOX)[:, 1]))
        expected = start + np.arange(1, T + 1)[:, None] / T * (goal - start)
        assert np.allclose(path, expected)


def test_command_is_inverse_plus_linear_noise_and_is_clipped():
    rec = Recorder([0.1, 0.2])
    b = GoalBabbler(rec, ARM.home, ARM.limits, BOX, seed=2)
    b.observe(b.next_command(), ARM.fk(ARM.home))
    A, bias = b.A.copy(), b.b.copy()
    q = b.next_command()
    assert np.allclose(q, [0.1, 0.2] + A @ b.sub_target + bias)
    assert np.allclose(b.noise(b.sub_target), A @ b.sub_target + bias)
    rec.answer = np.array([9.0, -9.0])  # far outside the limits
    b.observe(q, ARM.fk(q))
    assert np.array_equal(b.next_command(), ARM.limits[:, [1, 0]].diagonal())


def test_noise_variance_stays_sigma_squared_over_a_long_walk():
    d, sigma = 60, 0.05
    b = GoalBabbler(Recorder(np.zeros(d)), np.zeros(d), [[-1, 1]] * d, BOX, seed=5, sigma=sigma)
    pooled = []
    for step in range(4000):
        b.observe(b.next_command(), [0.0, 0.0])
        if step % 400 == 399:
            pooled.append(np.concatenate([b.A.ravel(), b.b]).var())
    # 180 entries: the variance estimate is good to ~ +-11% (1 sd); an unnormalised walk would
    # have grown it to 1 + 4000 * 0.1^2 = 41 times sigma^2.
    ratio = np.array(pooled) / sigma**2
    assert np.all((ratio > 0.6) & (ratio < 1.5)) and 0.8 < ratio.mean() < 1.25


def test_next_command_is_idempotent_and_observe_needs_a_command():
    b = GoalBabbler(Recorder([0.0, 0.0]), ARM.home, ARM.limits, BOX, seed=0)
    with pytest.raises(RuntimeError, match="next_command"):
        b.observe(ARM.home, [1.0, 0.0])
    q1 = b.next_command()
    q1[0] = 42.0  # the caller's copy
    assert np.array_equal(b.next_command(), ARM.home)


def test_p_home_one_returns_home_without_noise():
    model = make_model("nn", ARM.dof, ARM.limits)
    b = GoalBabbler(model, ARM.home, ARM.limits, BOX, seed=0, p_home=1.0)
    b.run(ARM.fk, 25)
    assert np.allclose(model.database.q, ARM.home) and b.sub_target is None
    assert b.n_observed == 25 and len(model) == 25


def test_state_dict_round_trip_resumes_identically():
    model, b = babble(7, 37)  # mid-movement
    state = json.loads(json.dumps(b.state_dict()))
    twin_model = make_model("wnn", ARM.dof, ARM.limits)
    twin_model.update_batch(model.database.q, model.database.x)
    twin = GoalBabbler(twin_model, ARM.home, ARM.limits, BOX, seed=0)
    twin.load_state_dict(state)
    b.run(ARM.fk, 30)
    twin.run(ARM.fk, 30)
    assert np.array_equal(model.database.q, twin_model.database.q)


def test_for_arm_defaults_and_validation():
    b = GoalBabbler.for_arm(Recorder([0.0, 0.0]), ARM)
    assert np.allclose(b.bounds, ARM.task_bounds()) and np.array_equal(b.home, ARM.home)
    with pytest.raises(ConfigError, match="sigma: got -1"):
        GoalBabbler.for_arm(Recorder([0.0, 0.0]), ARM, sigma=-1)
    with pytest.raises(ConfigError, match="p_home"):
        GoalBabbler.for_arm(Recorder([0.0, 0.0]), ARM, p_home=1.5)
    with pytest.raises(ConfigError, match="n_subtargets"):
        GoalBabbler.for_arm(Recorder([0.0, 0.0]), ARM, n_subtargets=0)
    with pytest.raises(ConfigError, match="home"):
        GoalBabbler(Recorder([0.0, 0.0]), [3.0, 0.0], ARM.limits, BOX)


def test_llm_babbling_learns_the_two_link_arm():
    model = make_model("llm", ARM.dof, ARM.limits)
    GoalBabbler.for_arm(model, ARM, seed=0).run(ARM.fk, 600)
    goals = ARM.fk(ARM.sample_q(np.random.default_rng(0), 200))
    err = np.linalg.norm(ARM.fk(model.inverse_batch(goals)) - goals, axis=1)
    assert np.median(err) < 0.01


def test_resume_from_starts_a_new_movement_at_the_last_sample():
    from kin_learner.models import make_model
    from kin_sim.arm import load_arm

    arm = load_arm("configs/arms/two_link.yaml")
    model = make_model("wnn", arm.dof, arm.limits)
    first = GoalBabbler.for_arm(model, arm, seed=1)
    first.run(arm.fk, 50)
    resumed = GoalBabbler.for_arm(model, arm, seed=2)
    resumed.resume_from(model.database.q[-1], model.database.x[-1], n_observed=50)
    q = resumed.next_command()
    assert not np.allclose(q, arm.home)  # not the seeding home command again
    assert resumed.sub_target is not None
    # the first sub-target lies on the line from the last reached position towards the goal
    expected = model.database.x[-1] + (resumed.goal - model.database.x[-1]) / resumed.n_subtargets
    assert np.allclose(resumed.sub_target, expected)
    resumed.observe(q, arm.fk(q))
    assert len(model) == 51 and resumed.n_observed == 51


@pytest.mark.parametrize("model_name, params", [
    ("wnn", {}), ("nswnn", {}), ("nswnn", {"age": "horizon", "horizon": 300}),
    ("nswnn", {"apply_to": "transferred"}), ("wnn", {"inverse_mode": "explauto"}), ("llm", {}), ("nn", {}),
    ("llm", {"starts": 3}),
])
def test_prefetching_changes_no_command(model_name, params):
    """The learner node prefetches while the simulator executes; every command and sample must
    be bit-identical to babbling without it, with clamped commands (reached != commanded) and
    a transferred batch in between (rows the merge has to take in, and ages that change)."""
    runs = []
    for prefetch in (False, True):
        model = make_model(model_name, ARM.dof, ARM.limits, **params)
        b = GoalBabbler(model, ARM.home, ARM.limits, BOX, seed=5, sigma=0.3)  # big noise: clipping
        served = 0
        for step in range(700):
            q = b.next_command()
            if prefetch:
                served += b.prefetch()
            q_reached = np.round(q, 2) if step % 5 == 0 else q  # now and then not what was sent
            if step == 300:
                rng = np.random.default_rng(1)
                Q = rng.uniform(ARM.limits[:, 0], ARM.limits[:, 1], (40, ARM.dof))
                model.update_batch(Q, np.array([ARM.fk(r) for r in Q]), origin=origins.TRANSFERRED)
            b.observe(q_reached, ARM.fk(q_reached))
        runs.append((model.database, served))
    (plain, _), (fetched, served) = runs
    for name in ("q", "x", "origin", "added_at"):
        assert np.array_equal(getattr(plain, name), getattr(fetched, name)), name
    assert served > 500  # 9 of 10 sub-targets are known one step ahead
    if model_name in ("wnn", "nswnn", "llm") and params.get("inverse_mode") is None and params.get("apply_to") is None:
        # two searches per command, most served from the prefetch (llm: its first round's)
        assert fetched.prefetch_hits > 900
    else:
        assert fetched.prefetch_hits == 0  # nothing to prefetch for this model or mode


def test_uniform_goals_are_bit_identical_to_the_three_generator_babbler():
    """goals="uniform" (the default) draws from the same three streams as before the interest
    generator was spawned beside them: these commands were recorded with that babbler."""
    b = GoalBabbler(Recorder([0.1, 0.5]), ARM.home, ARM.limits, BOX, seed=7, sigma=0.2, sigma_delta_ratio=1.0,
                    p_home=0.1)
    assert b.goals == "uniform" and b.interest is None
    qs = []
    for _ in range(300):
        qs.append(b.next_command())
        b.observe(qs[-1], ARM.fk(qs[-1]))
    assert qs[1].tolist() == [-0.06199270606408708, 0.8926867022824512]
    assert qs[-1].tolist() == [0.49696684231354815, 0.42091089003072046]
    digest = hashlib.sha256(np.array(qs).tobytes()).hexdigest()
    assert digest == "dc18ad952a131f537c84f155846a3b215669af5b6e828219b3466ad0e5427e0a"


def _movements(n_sub, seed, n_movements, **kw):
    """Commands of a babbler with a fixed-answer model, grouped by movement (home excluded)."""
    b = GoalBabbler(Recorder([0.1, 0.5]), ARM.home, ARM.limits, BOX, seed=seed, n_subtargets=n_sub, **kw)
    q = b.next_command()
    b.observe(q, ARM.fk(q))
    moves = []
    for _ in range(n_movements):
        move = []
        for _ in range(n_sub):
            q = b.next_command()
            move.append((q, b.sub_target))
            b.observe(q, ARM.fk(q))
        moves.append(move)
    return moves


def test_motor_jump_movements_are_independent_uniform_postures_without_goals():
    moves = _movements(5, 3, 40, motor=1.0, sigma=0.2)
    qs = np.array([q for m in moves for q, _ in m])
    assert all(t is None for m in moves for _, t in m)  # no goal, no interest score, no inverse
    assert np.all(qs >= ARM.limits[:, 0]) and np.all(qs <= ARM.limits[:, 1])
    assert len(np.unique(qs, axis=0)) == len(qs)  # a new posture every sample
    # uniform over the limits: each joint's mean near the middle of its range (200 draws)
    mid, half = ARM.limits.mean(axis=1), np.diff(ARM.limits, axis=1)[:, 0] / 2
    assert np.all(np.abs(qs.mean(axis=0) - mid) < 0.25 * half)


def test_motor_line_movements_end_on_a_random_posture_on_a_straight_line():
    moves = _movements(4, 5, 10, motor=1.0, motor_path="line", sigma=0.2)
    start = ARM.home
    for m in moves:
        qs = np.array([q for q, _ in m])
        steps = np.diff(np.vstack([start, qs]), axis=0)
        assert np.allclose(steps, steps[0])  # equal steps along one joint-space line, no noise
        start = qs[-1]


def test_motor_share_is_the_share_of_movements_and_leaves_the_goal_streams_alone():
    moves = _movements(2, 11, 400, motor=0.3)
    share = np.mean([m[0][1] is None for m in moves])
    assert 0.22 < share < 0.38
    # the goal movements take the goals of a babbler without motor babbling, in order: the
    # motor draws come from their own generator (motor=0 itself: the pinned digest above)
    def goals(**kw):
        b = GoalBabbler(Recorder([0.1, 0.5]), ARM.home, ARM.limits, BOX, seed=11, n_subtargets=2, **kw)
        out = []
        for _ in range(200):
            q = b.next_command()
            if b.sub_target is not None and (not out or not np.array_equal(out[-1], b.goal)):
                out.append(b.goal.copy())
            b.observe(q, ARM.fk(q))
        return np.array(out)
    mixed, plain = goals(motor=0.3), goals()
    assert 40 < len(mixed) < len(plain) and np.array_equal(mixed, plain[:len(mixed)])


@pytest.mark.parametrize("path", ["jump", "line"])
def test_motor_babbling_resumes_identically_mid_movement(path):
    model = make_model("wnn", ARM.dof, ARM.limits)
    b = GoalBabbler(model, ARM.home, ARM.limits, BOX, seed=4, motor=0.5, motor_path=path, n_subtargets=5)
    while not (b._kind == "motor" and 0 < b._step < 5 and b.n_observed > 20):  # mid-way in a motor movement
        assert b.n_observed < 500
        b.run(ARM.fk, 1)
    state = json.loads(json.dumps(b.state_dict()))
    twin_model = make_model("wnn", ARM.dof, ARM.limits)
    twin_model.update_batch(model.database.q, model.database.x)
    twin = GoalBabbler(twin_model, ARM.home, ARM.limits, BOX, seed=0, motor=0.5, motor_path=path, n_subtargets=5)
    twin.load_state_dict(state)
    b.run(ARM.fk, 40)
    twin.run(ARM.fk, 40)
    assert np.array_equal(model.database.q, twin_model.database.q)


@pytest.mark.parametrize(("kw", "key"), [({"motor": 1.5}, "motor: got 1.5"), ({"motor": -0.1}, "motor: got -0.1"),
                                         ({"motor_path": "walk"}, "motor_path: got 'walk'")])
def test_motor_options_are_validated(kw, key):
    with pytest.raises(ConfigError, match=key):
        GoalBabbler.for_arm(Recorder([0.0, 0.0]), ARM, **kw)


# -- frontier goals -----------------------------------------------------------------------------


def test_frontier_goal_is_the_candidate_farthest_from_the_own_samples_up_to_its_reach():
    import copy

    model = make_model("wnn", ARM.dof, ARM.limits)
    rng = np.random.default_rng(5)
    q_own = rng.uniform(ARM.limits[:, 0], ARM.limits[:, 1] * 0.3, (40, 2))  # own samples in one corner of joint space
    model.update_batch(q_own, ARM.fk(q_own))
    q_far = rng.uniform(ARM.limits[:, 0], ARM.limits[:, 1], (200, 2))  # transferred ones everywhere: not reached
    model.update_batch(q_far, ARM.fk(q_far), origin=origins.TRANSFERRED)
    own_x = ARM.fk(q_own)
    for reach in (0.05, 0.3, 10.0):
        b = GoalBabbler(model, ARM.home, ARM.limits, BOX, seed=2, goals="frontier", frontier_candidates=6,
                        frontier_reach=reach)
        twin = copy.deepcopy(b._goal_rng)
        cand = twin.uniform(b.bounds[:, 0], b.bounds[:, 1], size=(6, 2))
        d = np.linalg.norm(cand[:, None] - own_x[None], axis=2).min(axis=1)
        goal = b._draw_goal()
        assert np.array_equal(goal, cand[np.argmax(np.where(d <= reach, d, 2 * reach - d))])
        if reach == 10.0:  # every candidate within reach: the farthest from the own samples
            assert np.array_equal(goal, cand[np.argmax(d)])
        if reach == 0.05 and d.min() > reach:  # none within reach: the one nearest the data
            assert np.array_equal(goal, cand[np.argmin(d)])


def test_frontier_babbling_is_seeded_and_does_not_see_the_evaluator():
    a, ba = babble(3, 200, goals="frontier")
    b, _ = babble(3, 200, interleave=True, goals="frontier")  # queries between steps change nothing
    u, _ = babble(3, 200)
    assert ba.interest is None and ba.goals == "frontier"
    assert np.array_equal(a.database.q, b.database.q)
    assert not np.allclose(a.database.q, u.database.q)


@pytest.mark.parametrize(("kw", "key"), [({"frontier_candidates": 0}, "frontier_candidates: got 0"),
                                         ({"frontier_candidates": 2.5}, "frontier_candidates: got 2.5"),
                                         ({"frontier_reach": 0.0}, "frontier_reach: got 0.0"),
                                         ({"goals": "frontier"}, "goals: got 'frontier'.*without a sample database")])
def test_frontier_options_are_validated(kw, key):
    with pytest.raises(ConfigError, match=key):
        GoalBabbler.for_arm(Recorder([0.0, 0.0]), ARM, **kw)
