"""Transfer vetting: retired rows leave every search, and each of the three checks retires what
it should and keeps what it should (kin_learner.trust, kin_transfer.support)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.spatial import cKDTree

from kin_common import origins
from kin_common.errors import ConfigError
from kin_learner.database import BruteForceDatabase, SampleDatabase
from kin_learner.models import EmptyModelError, make_model
from kin_learner.trust import TrustedModel, own_evidence, validate_params
from kin_sim import load_arm
from kin_transfer.corruption import corrupt
from kin_transfer.lpa import LocalProcrustesAnalysis
from kin_transfer.procrustes import join_joint
from kin_transfer.support import support_mask

ARM = load_arm("configs/arms/two_link.yaml")


# -- the database's retired rows -------------------------------------------------------------
@pytest.mark.parametrize("cls", [SampleDatabase, BruteForceDatabase])
def test_retired_rows_leave_every_search_and_stay_in_the_arrays(cls):
    rng = np.random.default_rng(0)
    db = cls(2, 2) if cls is BruteForceDatabase else cls(2, 2, background=False, buffer_size=8)
    Q, X = rng.uniform(-1, 1, (300, 2)), rng.uniform(-1, 1, (300, 2))
    db.add_batch(Q, X)
    ref = BruteForceDatabase(2, 2)
    gone = np.arange(0, 300, 3)
    keep = np.setdiff1d(np.arange(300), gone)
    ref.add_batch(Q[keep], X[keep])
    assert db.retire(gone) == gone.size and db.retire(gone[:5]) == 0  # final, counted once
    for p in rng.uniform(-1, 1, (20, 2)):
        for space in ("x", "q"):
            d, i = getattr(db, f"nearest_{space}")(p, 7)
            d_ref, i_ref = getattr(ref, f"nearest_{space}")(p, 7)
            np.testing.assert_array_equal(i, keep[i_ref])
            np.testing.assert_array_equal(d, d_ref)
    D, ix = db.nearest_q_batch(rng.uniform(-1, 1, (5, 2)), 4)
    assert not np.isin(ix, gone).any()
    np.testing.assert_array_equal(db.q[gone], Q[gone])  # still there, same index
    assert db.retired.sum() == gone.size == db.retired_count
    # rows added after a retire are live, also past a growth of the arrays
    db.add_batch(np.full((2000, 2), 5.0), np.full((2000, 2), 5.0))
    assert db.retired.shape == (len(db),) and db.live_count == len(db) - gone.size  # before any search
    assert db.nearest_x([5.0, 5.0], 1)[1][0] == 300
    with pytest.raises(ValueError, match="indices: got values"):
        db.retire([10**6])


def test_prefetched_answers_never_hold_rows_retired_later():
    db = SampleDatabase(1, 1, background=False)
    db.add_batch(np.arange(10.0)[:, None], np.arange(10.0)[:, None])
    db.prefetch_x([3.1], 2)  # {3, 4}
    db.retire([3])
    d, i = db.nearest_x([3.1], 2)
    assert i.tolist() == [4, 2]


@pytest.mark.parametrize("name", ["nn", "wnn", "nswnn", "llm"])
def test_models_answer_as_if_retired_rows_were_never_added(name):
    rng = np.random.default_rng(1)
    Q = ARM.sample_q(rng, 400)
    X = ARM.fk(Q)
    bad = rng.random(400) < 0.3
    Xb = X + bad[:, None] * 0.2
    full = make_model(name, 2, ARM.limits)
    full.update_batch(Q, Xb)
    full.database.retire(np.flatnonzero(bad))
    clean = make_model(name, 2, ARM.limits)
    clean.update_batch(Q[~bad], X[~bad])
    goals = ARM.fk(ARM.sample_q(rng, 30))
    if name == "nswnn":  # its ages count every row; the default kernel then differs slightly
        assert np.all(np.isfinite(full.inverse_batch(goals)))
        return
    np.testing.assert_allclose(full.inverse_batch(goals), clean.inverse_batch(goals), atol=1e-12)
    np.testing.assert_allclose(full.forward_batch(Q[:30]), clean.forward_batch(Q[:30]), atol=1e-12)
    # the dense batch path and the one-goal path agree
    np.testing.assert_allclose(np.array([full.inverse(g) for g in goals[:5]]), full.inverse_batch(goals[:5]))


# -- own evidence ------------------------------------------------------------------------------
def test_own_evidence_fits_a_local_linear_map():
    rng = np.random.default_rng(2)
    q_own = rng.normal(0, 0.01, (50, 2))
    A = np.array([[1.0, 2.0], [-0.5, 0.3]])
    x_own = q_own @ A.T + [0.1, 0.2]
    q = rng.normal(0, 0.005, (10, 2))
    h, x_hat = own_evidence(q_own, x_own, q, 5)
    np.testing.assert_allclose(x_hat, q @ A.T + [0.1, 0.2], atol=1e-12)
    assert np.all(h > 0) and np.all(h < 0.05)
    h, x_hat = own_evidence(q_own[:3], x_own[:3], q, 5)  # too few: nothing decided
    assert np.all(np.isinf(h)) and np.all(np.isnan(x_hat))
    # leave-one-out: a point's own row is not used for it
    h1, _ = own_evidence(q_own, x_own, q_own, 1, leave_out=np.arange(50))
    assert np.all(h1 > 0)


def test_own_evidence_of_degree_2_is_exact_on_a_quadratic_map():
    rng = np.random.default_rng(4)
    q_own = rng.uniform(-1, 1, (400, 3))

    def f(q):
        return np.column_stack([q[:, 0] ** 2 + q[:, 1] * q[:, 2] + 0.3 * q[:, 2], q[:, 1] ** 2 - q[:, 0]])
    q = rng.uniform(-0.5, 0.5, (30, 3))
    _, lin = own_evidence(q_own, f(q_own), q, 12)
    h, quad = own_evidence(q_own, f(q_own), q, 12, degree=2)
    np.testing.assert_allclose(quad, f(q), atol=1e-10)
    assert np.median(np.linalg.norm(lin - f(q), axis=1)) > 1e-3  # the linear fit bends off
    assert np.all(np.isfinite(h))
    h, quad = own_evidence(q_own[:10], f(q_own[:10]), q, 12, degree=2)  # too few: nothing decided
    assert np.all(np.isinf(h)) and np.all(np.isnan(quad))
    with pytest.raises(ValueError, match="degree"):
        own_evidence(q_own, f(q_own), q, 12, degree=3)


def _trusted(**params):
    m = TrustedModel(make_model("llm", 2, ARM.limits), **params)
    rng = np.random.default_rng(3)
    Q = ARM.sample_q(rng, 3000)
    return m, Q, ARM.fk(Q), rng


def test_contradicted_transferred_points_are_retired_confirmed_ones_kept():
    m, Q, X, rng = _trusted(consistency="off", supersede="off", radius=0.2)
    m.update_batch(Q, X)  # dense own data everywhere
    Qt = ARM.sample_q(rng, 200)
    Xt = ARM.fk(Qt)
    wrong = np.arange(200) < 50
    Xt[wrong] += 0.03  # 3 cm off: contradicted by the own fit
    m.insert_transferred(Qt, Xt)
    r = m.retired_transferred_mask()
    assert r[wrong].all() and r[~wrong].mean() < 0.05
    assert m.retired_contradicted == r.sum()


def test_a_tolerance_calibrated_on_own_samples_spares_clean_points_far_from_own_data():
    # Sparse own data and a wide radius: a local linear fit of neighbours a few tenths of a rad
    # away misses clean points by more than 5 mm (the arm's curvature), so a fixed tolerance
    # retires half of them; grown by c h^2, c from the own samples' own misses, it keeps them
    # and still retires the points 4 cm off.
    retired = {}
    for growth in ("off", "own"):
        m, Q, X, rng = _trusted(consistency="off", probe="off", radius=0.4, tolerance_growth=growth,
                                growth_quantile=0.9)
        m.update_batch(Q[:300], X[:300])
        Qt = ARM.sample_q(rng, 400)
        Xt = ARM.fk(Qt)
        wrong = np.arange(400) < 100
        Xt[wrong] += [0.03, 0.03]
        m.insert_transferred(Qt, Xt)
        r = m.retired_transferred_mask()
        retired[growth] = (r[wrong].mean(), r[~wrong].mean())
    assert retired["off"][0] == 1.0 and retired["off"][1] > 0.4
    assert retired["own"][0] >= 0.9 and retired["own"][1] < 0.25
    # YAML's unquoted off is False: the same as "off"
    assert validate_params({"tolerance_growth": False})["tolerance_growth"] == "off"


def test_the_curvature_is_zero_on_a_linear_map_and_without_enough_own_samples():
    m = TrustedModel(make_model("llm", 2, ARM.limits), tolerance_growth="own")
    rng = np.random.default_rng(4)
    q = rng.uniform(-1, 1, (200, 2))
    from scipy.spatial import cKDTree

    assert m._curvature(q, q @ np.array([[1.0, 2.0], [0.5, -1.0]]), cKDTree(q)) == 0.0  # exact fits
    assert m._curvature(q[:4], q[:4], cKDTree(q[:4])) == 0.0  # fewer than k + 1 own samples
    assert m._curvature(q, ARM.fk(q), cKDTree(q)) > 0.0
    # c is the growth_quantile of the own samples' excess miss per h^2, as np.quantile takes it
    h, x_hat = own_evidence(q, ARM.fk(q), q, m._k, leave_out=np.arange(q.shape[0]))
    ratio = np.maximum(np.linalg.norm(x_hat - ARM.fk(q), axis=1) - 0.005, 0.0) / h**2
    cs = []
    for quantile in (0.5, 0.75, 0.9):
        mq = TrustedModel(make_model("llm", 2, ARM.limits), tolerance_growth="own", growth_quantile=quantile)
        cs.append(mq._curvature(q, ARM.fk(q), cKDTree(q)))
        assert cs[-1] == pytest.approx(np.quantile(ratio, quantile), rel=1e-12)
    assert cs[0] < cs[1] < cs[2]


def test_batch_consistency_retires_scattered_corruption():
    m, Q, X, rng = _trusted(supersede="off", radius=1e-9, consistency_radius=0.4, consistency_m=0.01)
    m.update_batch(Q[:5], X[:5])  # almost no own data: only the batch check can decide
    Qt = ARM.sample_q(rng, 3000)
    c = corrupt(Qt, ARM.fk(Qt), 0.3, 0, kind="gaussian_x", size=0.05)
    m.insert_transferred(c.q, c.x)
    r = m.retired_transferred_mask()
    big = np.linalg.norm(c.x - ARM.fk(c.q), axis=1) > 0.02
    assert r[big].mean() > 0.9 and r[~c.mask].mean() < 0.15
    assert m.retired_inconsistent == r.sum()


def _batch_checked(arm, q, Q, X, **trust) -> TrustedModel:
    """llm of the three-link arm with 5 own samples (q[:5]: nearly no own evidence, radius 1e-9)
    and the transferred (Q, X): only the batch check decides."""
    m = TrustedModel(make_model("llm", 3, arm.limits), radius=1e-9, **trust)
    m.update_batch(q[:5], arm.fk(q[:5]))
    m.insert_transferred(Q, X)
    return m


def test_a_quadratic_batch_check_takes_a_tight_tolerance_on_an_exact_map():
    """On exactly mapped points (the displacement field's case), the quadratic check at 5 mm
    finds the points 5 mm or more off as well as the 2 cm linear check, and retires a third as
    many clean ones; the linear check at 5 mm would retire most clean points (its curvature
    error)."""
    Qt = load_arm("configs/arms/three_link_target.yaml")
    rng = np.random.default_rng(6)
    q = Qt.sample_q(rng, 4000)
    c = corrupt(q, Qt.fk(q), 0.3, 1, kind="gaussian_x", size=0.05)
    off = np.linalg.norm(c.x - Qt.fk(c.q), axis=1)
    share = {}
    for deg, tol in ((1, 0.02), (1, 0.005), (2, 0.005)):
        r = _batch_checked(Qt, q, c.q, c.x, consistency_m=tol, consistency_degree=deg).retired_transferred_mask()
        share[deg, tol] = (r[off > 0.005].mean(), r[~c.mask].mean())
    # measured: (0.93, 0.16) linear at 2 cm, (0.99, 0.89) linear at 5 mm, (0.94, 0.05) quadratic
    assert share[2, 0.005][0] > 0.9 and share[2, 0.005][0] >= share[1, 0.02][0]  # points 5 mm or more off
    assert share[2, 0.005][1] < share[1, 0.02][1] / 2 and share[1, 0.005][1] > 0.5  # clean points


def test_refined_batch_check_finds_the_points_the_lines_pass_and_gives_back_clean_ones():
    """consistency_refine: quadratic rounds among the linear check's survivors at 1 cm. With
    30 % and 50 % of exactly mapped points corrupted it leaves a third as many points 5 mm or
    more off live, and retires at most a fifth as many clean points: clean points the lines condemned
    come back, which rounds that only add retirements could not do."""
    Qt = load_arm("configs/arms/three_link_target.yaml")
    q = Qt.sample_q(np.random.default_rng(6), 4000)
    for frac in (0.3, 0.5):
        c = corrupt(q, Qt.fk(q), frac, 1, kind="gaussian_x", size=0.05)
        off = np.linalg.norm(c.x - Qt.fk(c.q), axis=1) > 0.005
        r = {}
        for refine in ("off", "on"):
            m = _batch_checked(Qt, q, c.q, c.x, consistency_refine=refine)
            r[refine] = m.retired_transferred_mask()
            assert m.retired_inconsistent == r[refine].sum()
        # measured (30 % / 50 %): off-by-5-mm points live 82 -> 13 / 141 -> 44; clean retired
        # 16.5 % -> 1.9 % / 37.7 % -> 8.0 %
        assert (~r["on"] & off).sum() < (~r["off"] & off).sum() / 2
        assert r["on"][~c.mask].mean() < r["off"][~c.mask].mean() / 3
        assert (r["off"] & ~r["on"] & ~c.mask).any()
    # after the quadratic first rounds too (consistency_degree 2): the refinement still runs
    m = _batch_checked(Qt, q, c.q, c.x, consistency_degree=2, consistency_m=0.005, consistency_refine="on")
    assert (~m.retired_transferred_mask() & off).sum() < (~r["off"] & off).sum()
    with pytest.raises(ConfigError, match="trust.consistency_refine: got 'on'; allowed: off unless trust.consistency is on"):
        validate_params({"consistency": "off", "consistency_refine": "on"})
    # a clean exact map: nearly nothing retired (the linear check alone takes 5 %)
    m = _batch_checked(Qt, q, q, Qt.fk(q), consistency_refine="on")
    assert m.retired_transferred_mask().mean() < 0.01


def test_own_data_supersedes_transferred_points_it_covers():
    m, Q, X, rng = _trusted(consistency="off", radius=1e-9, probe="off", supersede="on", cover=3,
                            cover_radius=0.05, recheck_every=10)
    g = np.linspace(-1.4, 1.4, 10)
    Qt = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)  # 0.31 rad apart: covers are separate
    m.update(Q[0], X[0])
    m.insert_transferred(Qt, ARM.fk(Qt))
    assert m.retired_count() == 0
    near = Qt[:10]
    for q in np.repeat(near, 3, axis=0) + 1e-3:  # three own samples by each of the first ten
        m.update(q, ARM.fk(q))
    r = m.retired_transferred_mask()
    assert r[:10].all() and not r[10:].any() and m.retired_superseded == 10 and m.checks >= 3


def _region_grid(shift=0.03):
    g = np.linspace(-1.4, 1.4, 60)
    Qt = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)  # 0.047 rad apart
    Xt = ARM.fk(Qt)
    region = np.linalg.norm(Qt - [0.5, 0.5], axis=1) < 0.3
    Xt[region] += [shift, 0.0]  # one region shifted, locally consistent
    return Qt, Xt, region


def test_each_own_sample_probes_the_transferred_points_around_it():
    m, Q, X, rng = _trusted(consistency="off", contradiction="off", probe_m=0.01, probe_radius=0.1)
    Qt, Xt, region = _region_grid()  # a wrong local map: one region shifted 3 cm, locally consistent
    m.update(Q[0], X[0])
    m.insert_transferred(Qt, Xt)
    assert m.retired_count() == 0  # nothing own near it yet
    for q in [[0.5, 0.5], [0.45, 0.6], [-1.0, 0.2], [0.0, -0.5]]:  # two own samples in it, two outside
        m.update(q, ARM.fk(np.array(q)))
    r = m.retired_transferred_mask()
    k = 2 + 2  # dof + 2 points per probe; two probes inside the region (their sets may share a few)
    assert r[region].sum() >= 2 * k - 2 and not r[~region].any() and m.retired_probed == r.sum()


def test_own_samples_from_before_the_transfer_outvote_a_shifted_region_as_a_whole():
    Qt, Xt, region = _region_grid()
    rng = np.random.default_rng(5)
    # sparse own data (about 0.14 rad apart), all of it from before the transfer, where the
    # transferred grid is (an own sample off the grid would ask for an extrapolation)
    Q = rng.uniform(-1.35, 1.35, (400, 2))
    off = dict(consistency="off", contradiction="off", probe="off", supersede="off")
    m = TrustedModel(make_model("llm", 2, ARM.limits), probe_region="on", **off)
    m.update_batch(Q, ARM.fk(Q))
    m.insert_transferred(Qt, Xt)
    r = m.retired_transferred_mask()
    # within the region, away from its rim, nearly every point goes (the rim's nearest voters
    # are partly outside); outside it, a few next to the rim, and none away from it
    inner = np.linalg.norm(Qt - [0.5, 0.5], axis=1) < 0.2
    outer = np.linalg.norm(Qt - [0.5, 0.5], axis=1) > 0.6
    assert r[inner].mean() > 0.9 and r[region].mean() > 0.6
    assert r[~region].mean() < 0.01 and not r[outer].any()
    assert m.retired_outvoted == r.sum()
    # off by default: the same database, the same transfer, nothing retired
    plain = TrustedModel(make_model("llm", 2, ARM.limits), **off)
    plain.update_batch(Q, ARM.fk(Q))
    plain.insert_transferred(Qt, Xt)
    assert plain.retired_count() == 0


def test_scattered_misses_retire_only_the_neighbourhood_of_a_corrupted_point():
    """Scattered corrupted points that the batch check left make the own samples whose fits
    include one miss: the vote then retires the points around it, not the batch."""
    Qt, Xt, _ = _region_grid(shift=0.0)
    rng = np.random.default_rng(6)
    bad = rng.random(Qt.shape[0]) < 0.02
    Xt[bad] += rng.normal(0, 0.05, (bad.sum(), 2))
    Q = rng.uniform(-1.35, 1.35, (2000, 2))
    m = TrustedModel(make_model("llm", 2, ARM.limits), probe_region="on", consistency="off",
                     contradiction="off", probe="off")
    m.update_batch(Q, ARM.fk(Q))
    m.insert_transferred(Qt, Xt)
    r = m.retired_transferred_mask()
    assert r[~bad].sum() <= 3 * bad.sum() and r[bad].mean() > 0.2


_REGION_PROBE_ONLY = dict(consistency="off", contradiction="off", probe="off", probe_region="on")


def _probed_grid_transfer(Q, Qt, Xt, **trust) -> TrustedModel:
    """llm with own samples Q and the transferred (Qt, Xt), checked by the regional probe alone."""
    m = TrustedModel(make_model("llm", 2, ARM.limits), **_REGION_PROBE_ONLY, **trust)
    m.update_batch(Q, ARM.fk(Q))
    m.insert_transferred(Qt, Xt)
    return m


def test_agreement_where_missed_decides_only_the_goals_near_own_samples_the_transfer_missed():
    Qt, Xt, region = _region_grid()
    rng = np.random.default_rng(7)
    Q = rng.uniform(-1.35, 1.35, (400, 2))
    built = functools.partial(_probed_grid_transfer, Q, Qt, Xt)

    m = built(fallback="agree", agree_where="missed")
    everywhere, checks = built(fallback="agree"), built()
    goals = ARM.fk(ARM.sample_q(rng, 200))
    zone = m._near_missed(goals)
    assert 0 < zone.sum() < zone.size
    # the goals near a missed own sample lie by the shifted region's hand positions
    near_region = cKDTree(Xt[region]).query(goals[zone], 1)[0]
    assert np.median(near_region) < 0.05
    out = m.inverse_batch(goals)
    np.testing.assert_allclose(out[zone], everywhere.inverse_batch(goals[zone]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out[~zone], checks.inverse_batch(goals[~zone]))
    assert 0 < m.answered_own <= zone.sum()  # agreement chose the own answer for some zone goals
    # alone or in a batch: the same answer, with goals of the zone among them
    assert zone[:20].any() and not zone[:20].all()
    np.testing.assert_allclose(out[:20], np.stack([m.inverse(g) for g in goals[:20]]), rtol=0, atol=1e-12)
    with pytest.raises(ConfigError, match="trust.agree_where"):
        validate_params({"fallback": "agree", "agree_where": "missed"})
    with pytest.raises(ConfigError, match="trust.agree_where"):
        validate_params({"probe_region": "on", "agree_where": "missed"})


def test_agreement_where_contaminated_decides_only_the_goals_where_the_checks_retired_much():
    """agree_where: contaminated: agreement decides the goals whose nearest transferred points
    the checks have largely retired (here the shifted region, outvoted); elsewhere the checks'
    answers stand. With agree_neighbours 0 the share of the whole batch decides every goal."""
    Qt, Xt, region = _region_grid()
    rng = np.random.default_rng(7)
    Q = rng.uniform(-1.35, 1.35, (400, 2))
    built = functools.partial(_probed_grid_transfer, Q, Qt, Xt)

    m = built(fallback="agree", agree_where="contaminated")
    everywhere, checks = built(fallback="agree"), built()
    goals = ARM.fk(ARM.sample_q(rng, 200))
    zone = m._contaminated(goals)
    assert 0 < zone.sum() < zone.size
    retired = m.retired_transferred_mask()
    assert retired[region].mean() > 0.6 and retired[~region].mean() < 0.01
    # the zone's goals lie by the shifted region's hand positions, the others away from them
    d_region = cKDTree(Xt[region]).query(goals, 1)[0]
    assert np.median(d_region[zone]) < 0.05 and np.median(d_region[~zone]) > np.median(d_region[zone])
    out = m.inverse_batch(goals)
    np.testing.assert_allclose(out[zone], everywhere.inverse_batch(goals[zone]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out[~zone], checks.inverse_batch(goals[~zone]))
    assert zone[:20].any() and not zone[:20].all()  # alone or in a batch: the same answers
    np.testing.assert_allclose(out[:20], np.stack([m.inverse(g) for g in goals[:20]]), rtol=0, atol=1e-12)
    assert np.array_equal(m.agreement_zone(goals), zone) and everywhere.agreement_zone(goals).all()
    assert not checks.agreement_zone(goals).any()
    # a restarted learner (load: the rows and the stored retirements) has the same zone and answers
    db = m.database
    again = TrustedModel(make_model("llm", 2, ARM.limits), **_REGION_PROBE_ONLY, fallback="agree",
                         agree_where="contaminated")
    again.load(db.q[: len(db)], db.x[: len(db)], db.origin[: len(db)], np.flatnonzero(db.retired))
    assert np.array_equal(again.agreement_zone(goals), zone)
    np.testing.assert_array_equal(again.inverse_batch(goals), out)
    # a second batch: the zone counts it (the same as a model that got both batches at once)
    Qs = rng.uniform(-1.35, 1.35, (300, 2))
    Xs = ARM.fk(Qs) + [0.0, 0.03]  # all 3 cm off, where the robot's samples are
    m.insert_transferred(Qs, Xs)
    both = built(fallback="agree", agree_where="contaminated")
    both.insert_transferred(Qs, Xs)
    assert np.array_equal(m.database.retired, both.database.retired)
    assert np.array_equal(m.agreement_zone(goals), both.agreement_zone(goals))
    assert m.agreement_zone(goals).sum() != zone.sum()
    # the zone follows the checks as they stand: with every transferred point retired it is everywhere
    m.database.retire(np.flatnonzero(m.database.origin == origins.TRANSFERRED))
    assert m._contaminated(goals).all()
    # the whole batch: the region is 4 % of it, so below a share of 0.2 nothing is in the zone ...
    whole = built(fallback="agree", agree_where="contaminated", agree_neighbours=0)
    assert not whole._contaminated(goals).any()
    np.testing.assert_array_equal(whole.inverse_batch(goals), checks.inverse_batch(goals))
    # ... and above a share of 0.03 every goal is
    assert built(fallback="agree", agree_where="contaminated", agree_neighbours=0, agree_share=0.03
                 )._contaminated(goals).all()
    with pytest.raises(ConfigError, match="trust.agree_where") as e:
        validate_params({"agree_where": "contaminated"})
    assert "unless trust.fallback is agree" in str(e.value)


@pytest.mark.parametrize(("key", "value", "allowed"), [("probe_region", "yes", "one of 'on', 'off'"),
                                                        ("probe_region_share", 1.0, "[0.0, 1.0)"),
                                                        ("probe_region_voters", 0, "[1, inf)"), ("probe_region_degree", 3, "[1, 2]"),
                                                        ("probe_region_radius", 0.0, "(0.0, inf)"),
                                                        ("probe_region_fit_radius", -1.0, "(0.0, inf)"),
                                                        ("agree_where", "near", "one of 'everywhere', 'missed', 'contaminated'"),
                                                        ("agree_radius", 0.0, "(0.0, inf)"),
                                                        ("agree_share", 1.0, "[0.0, 1.0)"),
                                                        ("agree_neighbours", -1, "[0, inf)"),
                                                        ("consistency_refine", "yes", "one of 'on', 'off'"),
                                                        ("consistency_refine_m", 0.0, "(0.0, inf)")])
def test_probe_region_parameters_are_checked(key, value, allowed):
    with pytest.raises(ConfigError, match=f"trust.{key}") as e:
        validate_params({key: value})
    assert allowed in str(e.value)


def test_probed_points_are_tested_and_verification_goals_head_to_the_untested():
    m, Q, X, rng = _trusted(consistency="off", contradiction="off", probe_m=0.01, probe_radius=0.1)
    g = np.linspace(-1.4, 1.4, 30)
    Qt = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)  # 0.097 rad apart
    Xt = ARM.fk(Qt)
    m.update(Q[0], X[0])
    assert m.untested_count() == 0 and m.untested_sample(rng) is None  # no transfer yet
    rows = m.insert_transferred(Qt, Xt)
    corners = 4  # with two neighbours within 0.1 rad no probe can test them: never untested goals
    assert m.untested_count() == Qt.shape[0] - corners
    m.update([0.0, 0.0], ARM.fk(np.zeros(2)))  # confirms the k points around it: tested
    assert m.retired_count() == 0 and m.untested_count() == Qt.shape[0] - corners - 4
    db = m.database
    untested = rows[np.linalg.norm(Qt, axis=1) > 0.2]
    for _ in range(50):
        goal = m.untested_sample(rng)[1]
        hit = np.flatnonzero((db.x == goal).all(axis=1))
        assert hit.size == 1 and db.origin[hit[0]] == origins.TRANSFERRED and not db.retired[hit[0]]
    near = np.flatnonzero(np.linalg.norm(Qt, axis=1) < 0.07)
    goal_rows = {int(np.flatnonzero((db.x == m.untested_sample(rng)[1]).all(axis=1))[0]) for _ in range(200)}
    assert near.size == 4 and goal_rows.isdisjoint(rows[near].tolist())
    db.retire(untested)  # retired points are no goals either
    assert set(m._untested_rows().tolist()) <= set(rows[np.linalg.norm(Qt, axis=1) <= 0.2].tolist()) - set(rows[near])


def test_the_babbler_visits_untested_transferred_points_with_verify():
    from kin_learner.babbling import GoalBabbler

    def babbler(model, verify):
        return GoalBabbler.for_arm(model, ARM, seed=4, sigma=0.0, verify=verify)

    with pytest.raises(ConfigError, match="verify: got 0.5"):
        babbler(make_model("llm", 2, ARM.limits), 0.5)  # no checked transfer to verify
    with pytest.raises(ConfigError, match="verify: got 1.5"):
        babbler(_trusted()[0], 1.5)
    plain, checked = make_model("llm", 2, ARM.limits), _trusted()[0]
    ref, bab = babbler(plain, 0.0), babbler(checked, 1.0)
    ref.run(ARM.fk, 40)
    bab.run(ARM.fk, 40)  # no transfer yet: verify changes nothing
    np.testing.assert_array_equal(plain.database.q, checked.database.q)
    Qt = ARM.sample_q(np.random.default_rng(1), 200)
    far = Qt[np.linalg.norm(Qt - checked.database.q[-1], axis=1) > 0.5][:100]
    checked.insert_transferred(far, ARM.fk(far))
    bab.run(ARM.fk, 1)  # the movement under way ends (home + 3 movements + 9 of 10 steps before)
    for _ in range(10):  # the next one visits a transferred posture
        q = bab.next_command()
        bab.observe(q, ARM.fk(q))
    assert (far == q).all(axis=1).any()


def test_a_visit_goes_without_noise_to_an_untested_transferred_posture_and_tests_it():
    from kin_learner.babbling import GoalBabbler

    m = _trusted(consistency="off", contradiction="off", probe_radius=0.2)[0]
    bab = GoalBabbler.for_arm(m, ARM, seed=2, sigma=0.2, verify=1.0)
    bab.run(ARM.fk, 11)  # home and one goal movement
    g = np.linspace(-1.2, 1.2, 25)
    Qt = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    Xt = ARM.fk(Qt)
    shifted = Qt[:, 0] > 0.3
    Xt[shifted] += [0.03, 0.0]  # a wrong local map over a region
    rows = m.insert_transferred(Qt, Xt)
    start, before = bab.q_last.copy(), m.untested_count()
    line = []
    for _ in range(10):
        q = bab.next_command()
        line.append(q)
        bab.observe(q, ARM.fk(q))
    line = np.array(line)
    end = np.flatnonzero((Qt == line[-1]).all(axis=1))  # it ends exactly on a transferred posture
    assert end.size == 1
    np.testing.assert_allclose(line, start + np.outer(np.arange(1, 11) / 10, line[-1] - start), atol=1e-12)
    db = m.database
    assert db.retired[rows[end[0]]] == shifted[end[0]]  # a shifted point is retired, a true one confirmed
    assert m.untested_count() < before


def test_points_no_probe_can_test_are_never_visited_and_a_visit_resumes_identically():
    import json

    from kin_learner.babbling import GoalBabbler

    m = _trusted(consistency="off", contradiction="off")[0]
    bab = GoalBabbler.for_arm(m, ARM, seed=5, sigma=0.1, verify=1.0)
    bab.run(ARM.fk, 11)
    g = np.linspace(-1.0, 1.0, 21)
    dense = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)  # 0.1 rad apart: probeable at 0.2
    lonely = np.array([[2.5, -2.5], [-2.5, 2.5]])  # no transferred neighbour within 0.2 rad
    Qt = np.vstack([dense, lonely])
    rows = m.insert_transferred(Qt, ARM.fk(Qt))
    untested = set(m._untested_rows().tolist())
    assert untested == set(rows[: dense.shape[0]].tolist())  # the lonely two are no targets
    bab.run(ARM.fk, 5)  # in the middle of a visit
    assert bab.state_dict()["kind"] == "visit"
    db = m.database
    m2 = TrustedModel(make_model("llm", 2, ARM.limits), consistency="off", contradiction="off")
    m2.load(db.q, db.x, db.origin, np.flatnonzero(db.retired))
    twin = GoalBabbler.for_arm(m2, ARM, seed=5, sigma=0.1, verify=1.0)
    twin.load_state_dict(json.loads(json.dumps(bab.state_dict())))
    for _ in range(5):  # the rest of the visit, from the saved state alone
        q = bab.next_command()
        np.testing.assert_array_equal(twin.next_command(), q)
        bab.observe(q, ARM.fk(q))
        twin.observe(q, ARM.fk(q))
    assert (Qt == q).all(axis=1).any()  # it ended on the transferred posture


def test_trusted_model_wraps_the_model_api_and_restores_decisions():
    m, Q, X, rng = _trusted()
    assert m.name == "llm" and m.dof == 2 and m.params()["trust"]["tolerance_m"] == 0.005
    m.update_batch(Q[:500], X[:500])
    Qt = ARM.sample_q(rng, 500)
    m.insert_transferred(Qt, ARM.fk(Qt) + 0.05)
    assert m.retired_count() > 0
    again = TrustedModel(make_model("llm", 2, ARM.limits))
    db = m.database
    again.load(db.q, db.x, db.origin, np.flatnonzero(db.retired))
    np.testing.assert_array_equal(again.database.retired, db.retired)
    goals = ARM.fk(Q[600:620])
    np.testing.assert_array_equal(again.inverse_batch(goals), m.inverse_batch(goals))
    with pytest.raises(ConfigError, match="trust.cover: got 0"):
        validate_params({"cover": 0})
    with pytest.raises(ConfigError, match="trust.bogus"):
        validate_params({"bogus": 1})
    with pytest.raises(ConfigError, match="model: got 'list'"):
        TrustedModel([])


# -- support of the transfer model -----------------------------------------------------------
def test_support_mask_keeps_interpolation_and_drops_extrapolation():
    rng = np.random.default_rng(4)
    q = rng.uniform(-0.5, 0.5, (300, 2))  # correspondences cover a small motor region
    zs, zt = join_joint(q, ARM.fk(q) * 0.9), join_joint(q, ARM.fk(q))
    lpa = LocalProcrustesAnalysis(clustering="joint").fit(zs, zt)
    inside = rng.uniform(-0.4, 0.4, (100, 2))
    outside = rng.uniform(1.2, 1.5, (100, 2))
    pts = join_joint(np.vstack([inside, outside]), ARM.fk(np.vstack([inside, outside])) * 0.9)
    keep, thr = support_mask(lpa, zs, pts, 0.05)
    assert keep[:100].mean() > 0.85 and not keep[100:].any() and np.isfinite(thr)
    assert support_mask(lpa, zs, pts, 0.0)[0].all()
    with pytest.raises(ConfigError, match="support_quantile: got 1.0"):
        support_mask(lpa, zs, pts, 1.0)


# -- the systematic corruption kinds ---------------------------------------------------------
@pytest.mark.parametrize("kind", ["region_offset", "region_rotation"])
def test_region_corruption_moves_one_compact_region(kind):
    rng = np.random.default_rng(5)
    Q = ARM.sample_q(rng, 1000)
    X = ARM.fk(Q)
    c = corrupt(Q, X, 0.2, 7, kind=kind, size=0.03 if kind == "region_offset" else 0.2)
    assert c.mask.sum() == 200
    moved = np.linalg.norm(c.x - X, axis=1) > 1e-9
    assert np.array_equal(moved & c.mask, moved) and moved.sum() >= 190
    inside = X[c.mask]
    centre = inside.mean(axis=0)
    # compact: every chosen point is nearer the region's centre than half of the others are
    far = np.linalg.norm(X[~c.mask] - centre, axis=1)
    assert np.linalg.norm(inside - centre, axis=1).max() < np.quantile(far, 0.5)
    if kind == "region_offset":
        d = c.x[c.mask] - X[c.mask]
        np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape))
        assert np.linalg.norm(d[0]) == pytest.approx(0.03)


@pytest.mark.parametrize(("name", "params"), [("nn", {}), ("wnn", {}), ("llm", {}), ("nswnn", {}),
                                              ("nswnn", {"age": "rank"}),
                                              ("nswnn", {"age": "rank", "apply_to": "transferred"})])
def test_retired_rows_are_not_samples_to_answer_from(name, params):
    m = make_model(name, 2, ARM.limits, **params)
    Q = ARM.sample_q(np.random.default_rng(6), 40)
    m.update_batch(Q, ARM.fk(Q), origins.TRANSFERRED)
    m.database.retire(np.arange(40))
    with pytest.raises(EmptyModelError):
        m.inverse([0.5, 0.5])
    m.update(Q[0], ARM.fk(Q[0]))  # one own sample: the newest-share window holds only it
    m.update_batch(Q[1:5], ARM.fk(Q[1:5]), origins.TRANSFERRED)
    m.database.retire(np.arange(41, 45))  # every newer row retired again
    assert np.allclose(m.inverse([0.5, 0.5]), Q[0]) or name == "llm"  # the only live sample
    assert np.isfinite(m.forward(Q[0])).all()


def test_unquoted_yaml_on_off_and_config_errors():
    assert validate_params({"probe": False, "consistency": True})["probe"] == "off"
    with pytest.raises(ConfigError, match="trust.probe: got 'maybe'"):
        validate_params({"probe": "maybe"})


def test_a_sample_and_the_retired_note_commit_together(tmp_path):
    from kin_learner.store import SampleStore

    with SampleStore(tmp_path / "s.db", run="r", robot="t") as st:
        st.append_batch([0], np.zeros((1, 2)), np.zeros((1, 2)), note=("retired", "[0]"))
        assert st.note("retired") == "[0]" and st.count() == 1
        with pytest.raises(ValueError, match="note: got"):
            st.append_batch([1], np.zeros((1, 2)), np.zeros((1, 2)), note=("retired",))
        assert st.count() == 1  # refused before anything was written
    m = TrustedModel(make_model("wnn", 2, ARM.limits))
    assert m.load(np.zeros((3, 2)), np.zeros((3, 2)), [0, 1, 1], [1, 2, 7, 0]) == 2  # 0 is own, 7 absent
    assert m.database.retired.tolist() == [False, True, True]


# -- fallback: own -----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["nn", "wnn", "llm"])
def test_forward_leaving_out_is_the_forward_of_the_others(name):
    rng = np.random.default_rng(40)
    Q = ARM.sample_q(rng, 300)
    X = ARM.fk(Q)
    m = make_model(name, 2, ARM.limits)
    m.update_batch(Q, X)
    m.database.retire([5, 6])  # retired rows stay out too
    for i in (0, 17, 299):
        keep = np.setdiff1d(np.arange(300), [i, 5, 6])
        ref = make_model(name, 2, ARM.limits)
        ref.update_batch(Q[keep], X[keep])
        np.testing.assert_allclose(m.forward_leaving_out(Q[i], i), ref.forward(Q[i]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(m.forward(Q[3]), m.forward_batch(Q[3:4])[0])  # nothing left out after
    with pytest.raises(ValueError, match="index: got 300"):
        m.forward_leaving_out(Q[0], 300)
    one = make_model(name, 2, ARM.limits)
    one.update(Q[0], X[0])
    with pytest.raises(EmptyModelError):
        one.forward_leaving_out(Q[0], 0)


def _region_transfer(name="llm", fallback="own", own_in_region=40, seed=41, shift=0.03, degree=1, **trust):
    """Own samples everywhere but a patch, a transferred grid over the arm whose points in one
    region are shifted `shift` m (locally consistent: the batch check and the contradiction check
    off, so only the fallback and the probe act), then own samples arriving in that region.
    degree: of llm's local fits."""
    rng = np.random.default_rng(seed)
    model = make_model(name, 2, ARM.limits, **({"degree": degree} if degree != 1 else {}))
    m = TrustedModel(model, fallback=fallback, consistency="off", contradiction="off", probe="off", **trust)
    centre = np.array([0.5, 0.5])
    Q = ARM.sample_q(rng, 1500)
    Q = Q[np.linalg.norm(Q - centre, axis=1) > 0.35]
    m.update_batch(Q, ARM.fk(Q))
    g = np.linspace(-1.4, 1.4, 50)
    Qt = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    Xt = ARM.fk(Qt)
    region = np.linalg.norm(Qt - centre, axis=1) < 0.3
    Xt[region] += [shift, 0.0]
    m.insert_transferred(Qt, Xt)
    Qr = centre + rng.uniform(-0.25, 0.25, (own_in_region, 2))
    for q in Qr:  # one at a time, as babbling adds them: each is judged as it arrives
        m.update(q, ARM.fk(q))
    return m, centre, rng


def test_fallback_answers_a_wrongly_mapped_region_from_own_samples_and_elsewhere_from_all():
    m, centre, rng = _region_transfer()
    plain, _, _ = _region_transfer(fallback="off")
    inside = ARM.fk(centre + rng.uniform(-0.15, 0.15, (30, 2)))
    outside = ARM.fk(np.array([[-1.0, 0.3], [0.2, -0.9], [-0.6, -0.6], [1.0, -0.2]]))
    miss = lambda model, goals: np.linalg.norm(ARM.fk(model.inverse_batch(goals)) - goals, axis=1)  # noqa: E731
    assert np.mean(miss(plain, inside) < 0.01) < 0.7  # many answered from the shifted points
    assert np.mean(miss(m, inside) < 0.01) > 0.9 and m.answered_own >= 25
    before = m.answered_own
    # all samples there (two databases built alike: their searches agree to rounding)
    np.testing.assert_allclose(m.inverse_batch(outside), plain.inverse_batch(outside), rtol=0, atol=1e-12)
    assert m.answered_own == before
    # a goal's answer is the same alone or in a batch (llm's stacked path: to rounding), with
    # both models in the batch
    goals = np.r_[inside[:10], outside]
    np.testing.assert_allclose(m.inverse_batch(goals), np.stack([m.inverse(g) for g in goals]), rtol=0, atol=1e-12)
    assert m.params()["trust"]["fallback"] == "own" and m.retired_count() == 0  # it retires nothing


def test_answers_with_other_parameters_keep_the_checks_and_the_fallbacks_choice():
    # TrustedModel.answering (a learner's answer.<key> with trust): models of the same kind over
    # the same databases, so retirements hold at once, and the fallback picks the same model per goal
    m, centre, rng = _region_transfer()
    ans = m.answering(iterations=1)
    assert ans.database is m.database and ans.params()["iterations"] == 1 and m.params()["iterations"] == 3
    assert ans.params()["trust"]["fallback"] == "own"
    inside = ARM.fk(centre + rng.uniform(-0.15, 0.15, (12, 2)))
    outside = ARM.fk(np.array([[-1.0, 0.3], [0.2, -0.9], [-0.6, -0.6], [1.0, -0.2]]))
    goals = np.r_[inside, outside]
    before = m.answered_own
    own = m._own_answers(goals)
    assert own[:12].sum() >= 9 and not own[12:].any()
    got = ans.inverse_batch(goals)
    assert m.answered_own - before == own.sum()  # the choice is counted as the model's own answers are
    like = lambda db: make_model("llm", 2, ARM.limits, database=db, iterations=1)  # noqa: E731
    np.testing.assert_array_equal(got[own], like(m.own_model.database).inverse_batch(goals[own]))
    np.testing.assert_array_equal(got[~own], like(m.database).inverse_batch(goals[~own]))
    assert not np.allclose(got, m.inverse_batch(goals), atol=1e-6)  # the parameters matter
    np.testing.assert_allclose(ans.inverse(goals[0]), got[0], rtol=0, atol=1e-12)  # stacked: to rounding
    # retirements: a transferred point retired after answering() leaves the answers' searches too
    t = TrustedModel(make_model("llm", 2, ARM.limits), consistency="off", contradiction="off", probe="off")
    Q = ARM.sample_q(rng, 300)
    t.update_batch(Q, ARM.fk(Q))
    idx = t.insert_transferred(Q[:40] + 0.01, ARM.fk(Q[:40]) + 0.05)
    a = t.answering(iterations=1)
    t.database.retire(idx)
    fresh = make_model("llm", 2, ARM.limits, iterations=1)
    fresh.update_batch(Q, ARM.fk(Q))
    g = ARM.fk(Q[:40] + 0.01)
    np.testing.assert_allclose(a.inverse_batch(g), fresh.inverse_batch(g), rtol=0, atol=1e-12)


def _own_samples_only(fallback, rng):
    """(with the fallback, without it, the postures): two llm TrustedModels fed the same 500 own
    samples, 400 as a batch and 100 one at a time (rechecks and probes run, no transfer)."""
    Q = ARM.sample_q(rng, 500)
    a = TrustedModel(make_model("llm", 2, ARM.limits), fallback=fallback)
    b = TrustedModel(make_model("llm", 2, ARM.limits))
    for model in (a, b):
        model.update_batch(Q[:400], ARM.fk(Q[:400]))
        for q in Q[400:]:
            model.update(q, ARM.fk(q))
    return a, b, Q


def test_fallback_works_with_wnn_and_without_a_transfer_changes_nothing():
    # WNN: the same switch (whether it pays is measured in docs/results.md, not asserted: its
    # coarse averaging predicts a shifted region's own samples badly with or without the shift)
    m, centre, rng = _region_transfer("wnn", own_in_region=80, shift=0.1)
    inside = ARM.fk(centre + rng.uniform(-0.15, 0.15, (20, 2)))
    np.testing.assert_allclose(m.inverse_batch(inside), np.stack([m.inverse(g) for g in inside]), rtol=0, atol=1e-12)
    assert m.answered_own >= 2 * 5  # some of the 20 goals, twice
    # no transfer: no judgement, the model's own answers to the bit
    a, b, _ = _own_samples_only("own", rng)
    goals = ARM.fk(ARM.sample_q(rng, 20))
    np.testing.assert_array_equal(a.inverse_batch(goals), b.inverse_batch(goals))
    assert a.answered_own == 0


def test_fallback_judges_own_samples_from_before_the_transfer_and_again_after_a_restart():
    # no own sample arrives after the transfer: the ones from before are judged at the first goal
    m, centre, rng = _region_transfer(own_in_region=0)
    Qr = centre + rng.uniform(-0.25, 0.25, (40, 2))
    m2 = TrustedModel(make_model("llm", 2, ARM.limits), fallback="own", consistency="off", contradiction="off",
                      probe="off")
    db = m.database
    own = db.origin == origins.OWN
    # own samples in the region, then the transfer: judged leave-one-out at the first goal
    m2.update_batch(np.r_[db.q[own], Qr], ARM.fk(np.r_[db.q[own], Qr]))
    m2.insert_transferred(db.q[~own], db.x[~own])
    inside = ARM.fk(centre + rng.uniform(-0.15, 0.15, (20, 2)))
    m2.inverse_batch(inside)
    assert m2.answered_own >= 15
    # a restarted learner (load) judges every own sample again, as the database stands
    again = TrustedModel(make_model("llm", 2, ARM.limits), fallback="own", consistency="off", contradiction="off",
                         probe="off")
    d2 = m2.database
    again.load(d2.q, d2.x, d2.origin, np.flatnonzero(d2.retired))
    np.testing.assert_array_equal(again.inverse_batch(inside), m2.inverse_batch(inside))
    with pytest.raises(ConfigError, match="trust.fallback: got 'all'"):
        validate_params({"fallback": "all"})


@pytest.mark.parametrize("params", [{"age": "rank"}, {"age": "horizon", "horizon": 3}, {"age": "thesis"}])
def test_fallback_with_nswnn_windows_never_raises_on_small_databases(params):
    # the row left out can be the only one inside NSWNN's age window: the window must not
    # count it (it did, and the search came back empty)
    rng = np.random.default_rng(43)
    m = TrustedModel(make_model("nswnn", 2, ARM.limits, **params), fallback="own")
    Q = ARM.sample_q(rng, 40)
    m.update_batch(Q[:3], ARM.fk(Q[:3]))
    m.insert_transferred(Q[3:20], ARM.fk(Q[3:20]) + 0.01)
    goals = ARM.fk(Q[20:25])
    for q in Q[20:]:  # own samples one at a time, each judged, with goals between them
        m.update(q, ARM.fk(q))
        assert np.isfinite(m.inverse_batch(goals)).all() and np.isfinite(m.inverse(goals[0])).all()
    own = m.own_model
    for i in range(len(own)):
        assert np.isfinite(own.forward_leaving_out(own.database.q[i], i)).all()


def test_an_own_sample_is_judged_before_the_probe_retires_the_points_it_contradicts():
    """The judgement of a new own sample sees the transferred points as they were when it was
    measured: the probe, which then retires the ones it contradicts, acts after it."""
    centre = np.array([0.5, 0.5])

    def build(probe):
        rng = np.random.default_rng(5)
        m = TrustedModel(make_model("llm", 2, ARM.limits), fallback="own", consistency="off", contradiction="off",
                         probe=probe)
        Q = ARM.sample_q(rng, 1500)
        m.update_batch(Q, ARM.fk(Q))
        g = np.linspace(-1.4, 1.4, 50)
        Qt = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
        Xt = ARM.fk(Qt)
        Xt[np.linalg.norm(Qt - centre, axis=1) < 0.3] += [0.03, 0.0]  # a wrong map over a region
        m.insert_transferred(Qt, Xt)
        m.inverse(ARM.fk(Q[0]))  # a goal: the own samples from before the transfer are judged
        return m

    with_probe, without = build("on"), build("off")
    q = centre + np.array([0.05, -0.03])
    x = ARM.fk(q)
    for m in (with_probe, without):
        m.update(q, x)
    gain, gain_without = with_probe.judgements()[1][-1], without.judgements()[1][-1]
    assert len(with_probe.judgements()[1]) == 1501 and without.retired_count() == 0
    assert with_probe.retired_count() >= 4  # the probe retired the shifted points around q ...
    assert gain == gain_without > 0.02      # ... after q was judged with them live
    i, j = len(with_probe.database) - 1, len(with_probe.own_model) - 1
    judged_after = (np.linalg.norm(with_probe.model.forward_leaving_out(q, i) - x)
                    - np.linalg.norm(with_probe.own_model.forward_leaving_out(q, j) - x))
    assert judged_after < gain - 0.005  # judged after the probe, q would have counted for less
    assert TrustedModel(make_model("llm", 2, ARM.limits)).judgements()[1].shape == (0,)  # no fallback


# -- fallback: agree ---------------------------------------------------------------------------
def _agreement_score(model, Q, X):
    """The worse of the two models' predicted misses of postures Q for goals X."""
    return np.maximum(np.linalg.norm(model.model.forward_batch(Q) - X, axis=1),
                      np.linalg.norm(model.own_model.forward_batch(Q) - X, axis=1))


def test_agreement_answers_a_wrongly_mapped_region_from_own_samples_and_picks_the_lower_score():
    m, centre, rng = _region_transfer(fallback="agree")
    plain, _, _ = _region_transfer(fallback="off")
    inside = ARM.fk(centre + rng.uniform(-0.15, 0.15, (30, 2)))
    miss = lambda model, goals: np.linalg.norm(ARM.fk(model.inverse_batch(goals)) - goals, axis=1)  # noqa: E731
    assert np.mean(miss(plain, inside) < 0.01) < 0.7  # many answered from the shifted points
    # 0.57 without a fallback, 0.87 with agreement (0.97 with the votes of fallback: own, which
    # here have 40 own samples in the region to judge)
    assert np.mean(miss(m, inside) < 0.01) > 0.8
    assert m.judgements()[1].shape == (0,) and m.retired_count() == 0  # no votes, nothing retired
    # per goal: the own-only answer or all samples' answer, whichever scores lower (own on ties)
    goals = np.r_[inside, ARM.fk(ARM.sample_q(rng, 30))]
    q_all, q_own = m.model.inverse_batch(goals), m.own_model.inverse_batch(goals)
    own = _agreement_score(m, q_own, goals) <= _agreement_score(m, q_all, goals)
    assert 0 < own.sum() < goals.shape[0]  # both models answer some goals
    before = m.answered_own
    np.testing.assert_array_equal(m.inverse_batch(goals), np.where(own[:, None], q_own, q_all))
    assert m.answered_own - before == own.sum()
    # a goal's answer is the same alone or in a batch (llm's stacked path: to rounding)
    np.testing.assert_allclose(m.inverse_batch(goals[:12]), np.stack([m.inverse(g) for g in goals[:12]]),
                               rtol=0, atol=1e-12)


def test_agreement_without_a_live_transfer_is_the_models_own_answers_and_works_with_wnn():
    rng = np.random.default_rng(44)
    a, b, Q = _own_samples_only("agree", rng)
    goals = ARM.fk(ARM.sample_q(rng, 20))
    np.testing.assert_array_equal(a.inverse_batch(goals), b.inverse_batch(goals))
    np.testing.assert_array_equal(a.inverse(goals[0]), b.inverse(goals[0]))
    assert a.answered_own == 0
    idx = a.insert_transferred(Q[:30] + 0.02, ARM.fk(Q[:30]) + 0.04)
    a.database.retire(idx)  # every transferred point retired: nothing to disagree about again
    np.testing.assert_array_equal(a.inverse_batch(goals), b.inverse_batch(goals))
    assert a.answered_own == 0  # the own-only model was not even asked
    m, centre, rng = _region_transfer("wnn", fallback="agree", own_in_region=80, shift=0.1)
    inside = ARM.fk(centre + rng.uniform(-0.15, 0.15, (20, 2)))
    got = m.inverse_batch(inside)
    assert np.isfinite(got).all() and m.answered_own > 0
    np.testing.assert_allclose(got, np.stack([m.inverse(g) for g in inside]), rtol=0, atol=1e-12)


def test_agreement_answers_with_other_parameters_score_with_the_answering_models():
    m, centre, rng = _region_transfer(fallback="agree")
    ans = m.answering(iterations=1)
    goals = np.r_[ARM.fk(centre + rng.uniform(-0.15, 0.15, (12, 2))), ARM.fk(ARM.sample_q(rng, 8))]
    like = lambda db: make_model("llm", 2, ARM.limits, database=db, iterations=1)  # noqa: E731
    a_all, a_own = like(m.database), like(m.own_model.database)
    q_all, q_own = a_all.inverse_batch(goals), a_own.inverse_batch(goals)
    score = lambda Q: np.maximum(np.linalg.norm(a_all.forward_batch(Q) - goals, axis=1),  # noqa: E731
                                 np.linalg.norm(a_own.forward_batch(Q) - goals, axis=1))
    own = score(q_own) <= score(q_all)
    np.testing.assert_array_equal(ans.inverse_batch(goals), np.where(own[:, None], q_own, q_all))
    with pytest.raises(ConfigError, match="trust.fallback: got 'both'; allowed: one of 'off', 'own', 'agree'"):
        validate_params({"fallback": "both"})


def test_agreement_takes_the_own_answer_outright_where_the_own_model_predicts_it_within_agree_own_m():
    m, centre, rng = _region_transfer(fallback="agree")
    goals = np.r_[ARM.fk(centre + rng.uniform(-0.15, 0.15, (12, 2))), ARM.fk(ARM.sample_q(rng, 20))]
    q_all, q_own = m.model.inverse_batch(goals), m.own_model.inverse_batch(goals)
    agreed = _agreement_score(m, q_own, goals) <= _agreement_score(m, q_all, goals)
    own_miss = np.linalg.norm(m.own_model.forward_batch(q_own) - goals, axis=1)
    tol = float(np.median(own_miss))  # half the goals pass the test
    h, _, _ = _region_transfer(fallback="agree", agree_own_m=tol)  # built alike: the same answers to rounding
    own = agreed | (own_miss < tol)
    assert own.sum() > agreed.sum()  # the threshold adds goals agreement alone gives to all samples
    np.testing.assert_allclose(h.inverse_batch(goals), np.where(own[:, None], q_own, q_all), rtol=0, atol=1e-12)
    with pytest.raises(ConfigError, match="trust.agree_own_m: got -0.001"):
        validate_params({"agree_own_m": -0.001})
    with pytest.raises(ConfigError, match="trust.agree_own_m: got 0.005; allowed: 0 unless trust.fallback is agree"):
        validate_params({"agree_own_m": 0.005, "fallback": "own"})


def test_agreement_treats_a_nan_prediction_as_the_worst_miss():
    # a NaN predicted miss must not win: the answer it belongs to loses, both NaN is a tie (own)
    m, centre, rng = _region_transfer(fallback="agree")
    goals = ARM.fk(centre + rng.uniform(-0.15, 0.15, (6, 2)))
    q_all, q_own = m.model.inverse_batch(goals), m.own_model.inverse_batch(goals)
    real = m.model.forward_batch

    def nan_at_all_answers(Q):  # the all-samples model predicts NaN at its own answers
        out = real(Q)
        out[np.all(np.isclose(Q, q_all, rtol=0, atol=1e-12), axis=1)] = np.nan
        return out

    m.model.forward_batch = nan_at_all_answers
    np.testing.assert_array_equal(m.inverse_batch(goals), q_own)


@pytest.mark.parametrize("degree", [1, 2])
def test_agreement_when_competent_asks_the_own_model_only_where_it_predicts_its_own_samples(degree):
    """agree_when: competent: agreement decides a goal only where each of the agree_competent_k
    own samples nearest to it lies within agree_competent_radius and a leave-one-out local fit of
    the other own samples (llm's degree) predicts it within agree_competent_m; elsewhere all live
    samples answer."""
    always, centre, rng = _region_transfer(fallback="agree", degree=degree)
    goals = np.r_[ARM.fk(centre + rng.uniform(-0.15, 0.15, (12, 2))), ARM.fk(ARM.sample_q(rng, 40)),
                  [[0.0, 0.05]]]  # the last near the base: no own sample within 5 cm
    # the oracle: brute-force task-space neighbours, a cKDTree for the fits
    own = always.own_model.database
    q_own, x_own = own.q, own.x
    near = np.argsort(np.linalg.norm(x_own[None] - goals[:, None], axis=2), axis=1, kind="stable")[:, :3]
    d = np.linalg.norm(x_own[near] - goals[:, None], axis=2)
    k = {1: 4, 2: 8}[degree]  # dof + 2; the quadratic's 6 coefficients + 2
    _, x_hat = own_evidence(q_own, x_own, q_own[near.reshape(-1)], k, leave_out=near.reshape(-1), degree=degree)
    err = np.linalg.norm(x_hat - x_own[near.reshape(-1)], axis=1).reshape(-1, 3).max(axis=1)
    tol = float(np.median(err[:-1]))  # about half the goals pass
    m, _, _ = _region_transfer(fallback="agree", degree=degree, agree_when="competent", agree_competent_m=tol)
    expect = (d <= 0.05).all(axis=1) & (err < tol)
    np.testing.assert_array_equal(m.own_competent(goals), expect)
    assert 10 < expect.sum() < 40 and not expect[-1]  # both kinds of goal are asked
    # competent goals: agreement's answer; the others: all live samples' answer
    q_all, q_agreed = m.model.inverse_batch(goals), always.inverse_batch(goals)
    assert (np.abs(q_all - q_agreed).max(axis=1) > 1e-6)[expect].any()  # agreement changes some of them
    np.testing.assert_allclose(m.inverse_batch(goals), np.where(expect[:, None], q_agreed, q_all), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(m.agreement_zone(goals), expect)
    # the default (1 cm) finds this exact, dense own data competent wherever it is near
    np.testing.assert_array_equal(
        _region_transfer(fallback="agree", degree=degree, agree_when="competent")[0].own_competent(goals),
        (d <= 0.05).all(axis=1))
    # too few own samples to leave one out and fit: never competent, so the transfer answers
    few = TrustedModel(make_model("llm", 2, ARM.limits), fallback="agree", agree_when="competent",
                       consistency="off", contradiction="off", probe="off")
    Q = ARM.sample_q(rng, 4)
    few.update_batch(Q, ARM.fk(Q))
    assert not few.own_competent(goals).any()
    with pytest.raises(ConfigError, match="trust.agree_when: got 'competent'; allowed: always unless trust.fallback is agree"):
        validate_params({"agree_when": "competent"})
    with pytest.raises(ConfigError, match="trust.agree_when: got 'sometimes'; allowed: one of 'always', 'competent'"):
        validate_params({"agree_when": "sometimes", "fallback": "agree"})
    with pytest.raises(ConfigError, match="trust.agree_competent_k: got 0"):
        validate_params({"agree_competent_k": 0})
