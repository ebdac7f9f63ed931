"""Layer 1: the AVO test and the minimisers against brute-force rollouts."""

import numpy as np
import pytest

from avo_ismc.core.avo.conservative import ConservativeAvoTest
from avo_ismc.core.avo.decision import Obstacles
from avo_ismc.core.avo.hulls import ConeSet
from avo_ismc.core.avo.search import (least_penetration, nearest_in_halfspaces,
                                      nearest_outside_two_halfspaces, uniform_ball)
from avo_ismc.core.avo.exact import ExactAvo, reference_optimum
from avo_ismc.core.guidance import AvoGuidance, preferred_velocity
from avo_ismc.core.params import GuidanceParams
from rollout import rollout_min_distance

DELTA, TAU, RHO = 0.2, 5.0, 1.0
INT_TOL = 2e-4    # error of the brute-force rollout at dt = 1e-4


def _random_cases(rng, n):
    """Relative states where roughly half of the candidates collide within tau."""
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    r_ab = direction * rng.uniform(1.05, 5.0, size=(n, 1))
    v_b = uniform_ball(rng, n, 1.0)
    v_ref0 = uniform_ball(rng, n, 1.5)
    # aim some candidates at the obstacle
    toward = v_b - direction * rng.uniform(0.2, 1.5, size=(n, 1))
    v = np.where(rng.random((n, 1)) < 0.6, toward + 0.3 * rng.normal(size=(n, 3)),
                 uniform_ball(rng, n, 1.5))
    return v, r_ab, v_b, v_ref0


def test_avo_membership_matches_brute_force_rollout():
    rng = np.random.default_rng(42)
    test = ConservativeAvoTest(DELTA, TAU)
    v, r_ab, v_b, v_ref0 = _random_cases(rng, 400)
    inside = np.array([test.evaluate(v[i:i + 1], r_ab[i:i + 1], v_b[i:i + 1], v_ref0[i],
                                     np.array([RHO]))[0] for i in range(len(v))])
    dmin, _ = rollout_min_distance(v, r_ab, v_b, v_ref0, DELTA, TAU)
    collides = dmin < RHO - INT_TOL
    # conservative: no collision of the rollout is missed
    assert not np.any(collides & ~inside), np.flatnonzero(collides & ~inside)
    # and tight: what is excluded comes within rho plus the stated inflation bound
    slack = test.c_max * np.linalg.norm(v - v_ref0, axis=1) + INT_TOL
    assert not np.any(inside & (dmin >= RHO + slack))
    # both classes are well represented, so the test can fail
    assert 100 < np.count_nonzero(inside) < 300
    assert np.count_nonzero(collides) > 100


def test_inflation_bound_is_the_documented_figure():
    test = ConservativeAvoTest(0.2, 15.0, 0.02)
    assert test.c_max * 3.0 <= 0.75e-3 + 1e-12      # 0.75 mm at |v - vbar0| = 3 m/s
    assert test.c_tail * 3.0 < 3e-5                 # 27 micrometres
    assert test.breaks[0] == 0.0 and test.breaks[-1] == pytest.approx(2.0)


@pytest.mark.slow
def test_grazing_between_time_samples_is_not_missed():
    """A fast pass whose closest approach falls between chord breakpoints is still caught."""
    test = ConservativeAvoTest(DELTA, TAU)
    v_ref0 = np.array([1.5, 0.0, 0.0])
    v = np.array([1.5, 0.0, 0.0])
    t_close = np.linspace(0.04, 1.9, 37)
    # obstacles ahead, passing so that the closest approach is rho - 1 mm at t_close
    r_ab = np.stack([-1.5 * t_close, np.full(37, RHO - 1e-3), np.zeros(37)], axis=1)
    assert np.all(np.linalg.norm(r_ab, axis=1) > RHO)      # not overlapping now
    dmin, when = rollout_min_distance(v, r_ab, np.zeros(3), v_ref0, DELTA, TAU)
    assert np.all(dmin < RHO)
    np.testing.assert_allclose(when, t_close, atol=1e-3)
    for i in range(37):
        assert test.evaluate(v[None], r_ab[i:i + 1], np.zeros((1, 3)), v_ref0,
                             np.array([RHO]))[0]


def test_velocity_space_hulls_match_the_segment_test_and_the_rollout():
    """The round-cone form excludes what the p-space segments exclude, and no more."""
    rng = np.random.default_rng(7)
    test = ConservativeAvoTest(DELTA, TAU)
    v, r_ab, v_b, v_ref0 = _random_cases(rng, 400)
    v = v / np.maximum(1.0, np.linalg.norm(v, axis=1) / 1.5)[:, None]     # inside V
    hull = np.array([test.cones(r_ab[i:i + 1], v_b[i:i + 1], v_ref0[i], np.array([RHO]),
                                1.5).inside(v[i:i + 1])[0] for i in range(len(v))])
    seg = np.array([test.evaluate(v[i:i + 1], r_ab[i:i + 1], v_b[i:i + 1], v_ref0[i],
                                  np.array([RHO]))[0] for i in range(len(v))])
    assert not np.any(seg & ~hull)
    dmin, _ = rollout_min_distance(v, r_ab, v_b, v_ref0, DELTA, TAU)
    assert not np.any((dmin < RHO - INT_TOL) & ~hull)
    # the hulls' inflation uses the bound v_max + |vbar0| for |v - vbar0|
    slack = test.c_max * (1.5 + np.linalg.norm(v_ref0, axis=1)) + INT_TOL
    assert not np.any(hull & (dmin >= RHO + slack))
    assert 80 < np.count_nonzero(hull) < 320


def _random_hulls(rng, n):
    c0 = rng.normal(size=(n, 3)) * 2.0
    c1 = c0 + rng.normal(size=(n, 3))
    r0 = rng.uniform(0.3, 1.5, n)
    r1 = r0 * rng.uniform(0.05, 1.0, n)
    return ConeSet(c0, r0, c1, r1)


def _points_near(rng, hulls, n):
    """Points scattered around the hulls' axes, about half of them inside their hull."""
    j = rng.integers(len(hulls), size=n)
    mu = rng.uniform(-0.3, 1.3, size=(n, 1))
    axis_point = hulls.c0[j] + mu * (hulls.c1[j] - hulls.c0[j])
    return axis_point + rng.normal(size=(n, 3)) * hulls.r0[j, None]


def test_hull_membership_is_the_union_of_balls_along_the_axis():
    rng = np.random.default_rng(1)
    hulls = _random_hulls(rng, 30)
    pts = _points_near(rng, hulls, 600)
    mu = np.linspace(0.0, 1.0, 1001)
    margin = np.full((len(pts), len(hulls)), np.inf)
    for m in mu:                               # min over the balls along each axis
        centres = hulls.c0 + m * (hulls.c1 - hulls.c0)
        radii = hulls.r0 + m * (hulls.r1 - hulls.r0)
        dist = np.linalg.norm(pts[:, None] - centres[None], axis=2) - radii[None]
        margin = np.minimum(margin, dist)
    got = hulls.inside_matrix(pts)
    clear = np.abs(margin) > 1e-3              # away from the sampled boundary
    np.testing.assert_array_equal(got[clear], (margin < 0)[clear])
    assert np.count_nonzero(got) > 300 and np.count_nonzero(~got) > 300
    # the union over hulls
    np.testing.assert_array_equal(hulls.inside(pts), got.any(axis=1))


def test_projection_is_the_nearest_boundary_point():
    rng = np.random.default_rng(2)
    hulls = _random_hulls(rng, 60)
    pts = _points_near(rng, hulls, 2000)
    k, j = np.nonzero(hulls.inside_matrix(pts))
    feet, normals = hulls.project(pts[k], j)
    depth = np.linalg.norm(feet - pts[k], axis=1)
    assert len(k) > 500
    # on the boundary: just outside along the normal, just inside against it
    row = np.arange(len(j))
    assert not hulls.inside_matrix(feet + 1e-7 * normals)[row, j].any()
    assert hulls.inside_matrix(feet - 1e-7 * normals)[row, j].all()
    # nearest: the sphere of radius (1 - 1e-6) depth around the point stays inside the hull
    for n in rng.choice(len(k), 300, replace=False):
        direction = rng.normal(size=(500, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        sphere = pts[k[n]] + depth[n] * (1 - 1e-6) * direction
        assert hulls.subset(np.array([j[n]])).inside(sphere).all()
    # the outward normal points from the point to its foot
    deep = depth > 1e-9
    np.testing.assert_allclose(normals[deep], ((feet - pts[k]) / depth[:, None])[deep],
                               atol=1e-9)


def test_nearest_point_outside_two_halfspaces_matches_brute_force():
    rng = np.random.default_rng(3)
    n1 = rng.normal(size=(200, 3))
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 = rng.normal(size=(200, 3))
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    b1, b2 = rng.uniform(-0.5, 1.0, 200), rng.uniform(-0.5, 1.0, 200)
    o = np.zeros(3)
    x, valid = nearest_outside_two_halfspaces(o, n1, b1, n2, b2)
    assert valid.all()
    tol = 1e-9
    assert np.all(np.einsum('pk,pk->p', n1, x) >= b1 - tol)
    assert np.all(np.einsum('pk,pk->p', n2, x) >= b2 - tol)
    dense = rng.normal(size=(200_000, 3)) * 1.5
    for i in range(0, 200, 10):
        feasible = (dense @ n1[i] >= b1[i]) & (dense @ n2[i] >= b2[i])
        assert np.linalg.norm(x[i]) <= np.linalg.norm(dense[feasible], axis=1).min() + 1e-12


def _scene(rng, n_obs):
    r = np.zeros(3)
    direction = rng.normal(size=(n_obs, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    obs_pos = direction * rng.uniform(1.3, 6.0, size=(n_obs, 1))
    obs_vel = uniform_ball(rng, n_obs, 0.8)
    target = np.array([8.0, 0.0, 0.0])
    v_ref0 = uniform_ball(rng, 1, 1.5)[0]
    return r, v_ref0, target, obs_pos, obs_vel, np.full(n_obs, 0.5)


@pytest.mark.parametrize('minimizer', ['uniform', 'refined'])
def test_chosen_velocity_is_admissible_by_rollout_and_within_speed_bound(minimizer):
    rng = np.random.default_rng(7)
    params = GuidanceParams(tau_s=TAU, minimizer=minimizer, seed=3)
    guide = AvoGuidance(params, vehicle_radius_m=0.5)
    admissible, cases = 0, []
    for _ in range(25):
        r, v_ref0, target, obs_pos, obs_vel, radius = _scene(rng, 8)
        dec = guide.decide(r, v_ref0, target, Obstacles(obs_pos, obs_vel, radius))
        assert np.linalg.norm(dec.v_check) <= params.v_max_mps + 1e-12
        assert np.all(np.isfinite(dec.v_check))
        if not dec.admissible:
            continue
        admissible += 1
        n = len(obs_pos)
        cases.append((np.tile(dec.v_check, (n, 1)), r - obs_pos, obs_vel,
                      np.tile(v_ref0, (n, 1))))
    assert admissible >= 20
    # every admissible pick against each of its obstacles, in one rollout
    v, r_ab, v_b, v_ref0 = (np.concatenate(x) for x in zip(*cases))
    dmin, _ = rollout_min_distance(v, r_ab, v_b, v_ref0, DELTA, TAU)
    assert np.all(dmin >= 1.0 - INT_TOL), dmin.min()


def _blocked_scenes(rng, n):
    """Scenes where v^p itself is inside the AVO, so that the minimiser has work to do."""
    scenes = []
    while len(scenes) < n:
        scene = _scene(rng, 10)
        r, v_ref0, target, obs_pos, obs_vel, radius = scene
        v_pref = preferred_velocity(r, target, 1.5, 2.0)
        probe = AvoGuidance(GuidanceParams(tau_s=TAU), 0.5)
        if probe.inside_avo(v_pref[None], r, v_ref0, Obstacles(obs_pos, obs_vel, radius))[0]:
            scenes.append(scene)
    return scenes


def test_refined_minimizer_is_near_the_exact_optimum_and_closer_than_uniform_samples():
    """
    Both against the optimum of (12) over the *exact* AVO, where v^p is blocked.

    The reference (:func:`avo_ismc.core.avo.exact.reference_optimum`) ends its search in balls
    of 0.3 mm/s: more than ten times finer than the 0.01 m/s asserted. The conservative test's
    inflation is part of what is measured, as in the benchmark.
    """
    rng = np.random.default_rng(11)
    gaps = {'uniform': [], 'refined': []}
    for r, v_ref0, target, obs_pos, obs_vel, radius in _blocked_scenes(rng, 8):
        params = GuidanceParams(tau_s=TAU)
        exact = ExactAvo(r, v_ref0, Obstacles(obs_pos, obs_vel, radius), params, 0.5)
        v_pref = preferred_velocity(r, target, 1.5, 2.0)
        ref = reference_optimum(exact, v_pref, 1.5, np.random.default_rng(0), 2000, 200, 12)
        assert ref is not None                       # these scenes have an admissible set
        best = np.linalg.norm(ref - v_pref)
        assert best > 0.0                            # and v^p is not in it
        for name in gaps:
            guide = AvoGuidance(GuidanceParams(tau_s=TAU, minimizer=name), 0.5)
            dec = guide.decide(r, v_ref0, target, Obstacles(obs_pos, obs_vel, radius))
            assert dec.admissible
            assert exact.precise_clearance(dec.v_check) >= 0.0      # and it is safe
            gaps[name].append(np.linalg.norm(dec.v_check - v_pref) - best)
    assert np.median(gaps['refined']) < 0.01
    assert np.median(gaps['refined']) < np.median(gaps['uniform'])


def test_decisions_are_deterministic_for_a_seed():
    rng = np.random.default_rng(3)
    scene = _scene(rng, 12)

    def picks(seed):
        guide = AvoGuidance(GuidanceParams(tau_s=TAU, minimizer='uniform', seed=seed), 0.5)
        return np.array([guide.decide(*scene[:3], Obstacles(*scene[3:])).v_check
                         for _ in range(5)])

    np.testing.assert_array_equal(picks(1), picks(1))
    assert not np.array_equal(picks(1), picks(2))


def test_empty_admissible_set_falls_back_to_least_penetration():
    """Boxed in by obstacles closing from every side: report it, pick the least penetration."""
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(60, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    obs_pos = direction * 1.6
    obs_vel = -direction * 0.4
    guide = AvoGuidance(GuidanceParams(tau_s=TAU), 0.5)
    dec = guide.decide(np.zeros(3), np.zeros(3), np.array([5.0, 0, 0]),
                       Obstacles(obs_pos, obs_vel, np.full(60, 0.5)))
    assert not dec.admissible
    assert np.all(np.isfinite(dec.v_check)) and np.linalg.norm(dec.v_check) <= 1.5
    assert dec.predicted_clearance_m < 0.0
    # the reported clearance is the rollout's (from delta on), to the inflation bound
    dmin, when = rollout_min_distance(np.tile(dec.v_check, (60, 1)), -obs_pos, obs_vel,
                                      np.zeros(3), DELTA, TAU)
    assert dmin.min() - 1.0 == pytest.approx(dec.predicted_clearance_m, abs=2e-3)
    assert when[np.argmin(dmin)] > DELTA
    # no other velocity of a dense sample would have kept further from the obstacles
    cands = uniform_ball(np.random.default_rng(9), 3000, 1.5)
    _, clearance = guide.avo_test.evaluate(cands, -obs_pos, obs_vel, np.zeros(3),
                                           np.full(60, 1.0), need_clearance=True,
                                           clearance_from_s=DELTA)
    assert np.all(clearance < 0.0)
    assert dec.predicted_clearance_m >= clearance.max() - 0.02


@pytest.mark.parametrize('with_peers', [False, True])
def test_a_pruned_fallback_picks_what_the_full_one_picks(with_peers):
    """
    Realtime prunes the least-penetration fallback; it must choose as the full evaluation does.

    Random dense scenes (every candidate penetrates something), with peers as the last rows:
    the same candidate, the same clearance up to the products' rounding.
    """
    test = ConservativeAvoTest(DELTA, TAU, 0.02)
    rng = np.random.default_rng(4)
    for scene in range(25):
        m = int(rng.integers(12, 60))
        direction = rng.normal(size=(m, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        r_ab = -direction * rng.uniform(1.2, 6.0, size=(m, 1))
        v_b = -direction * rng.uniform(0.0, 1.0, size=(m, 1)) + rng.normal(0, 0.3, (m, 3))
        rho = rng.uniform(0.8, 1.6, size=m)
        v_ref0 = rng.normal(0, 0.5, 3)
        cands = uniform_ball(rng, int(rng.integers(200, 1200)), 1.5)
        v_pref = np.array([1.5, 0.0, 0.0])
        split = None
        if with_peers:      # the last 6 rows are peers; "free" of the obstacles' hulls: none
            split = (m - 6, lambda v: np.ones(len(v), dtype=bool))
        args = (test, cands, v_pref, v_ref0, (r_ab, v_b, rho), split, DELTA)
        v_full, c_full = least_penetration(*args)
        v_pruned, c_pruned = least_penetration(*args, prune=True)
        np.testing.assert_array_equal(v_pruned, v_full, err_msg=f'scene {scene}')
        assert c_pruned == pytest.approx(c_full, abs=1e-9)


def test_overlapping_obstacle_gives_the_fastest_way_out():
    """Already overlapping (rho_AB = 1, distance 0.9): every velocity is in the AVO."""
    guide = AvoGuidance(GuidanceParams(tau_s=TAU), 0.5)
    obs = np.array([[0.9, 0.0, 0.0]])
    dec = guide.decide(np.zeros(3), np.zeros(3), np.array([5.0, 0, 0]),
                       Obstacles(obs, np.zeros((1, 3)), [0.5]))
    assert not dec.admissible
    # straight out, away from the obstacle, although the target is behind it
    assert dec.v_check[0] < -1.3          # within 30 degrees of straight out
    assert dec.predicted_clearance_m > -0.1      # clearing up after delta


def test_preferred_velocity_law():
    np.testing.assert_allclose(preferred_velocity([0, 0, 0], [10, 0, 0], 1.5, 2.0), [1.5, 0, 0])
    np.testing.assert_allclose(preferred_velocity([9, 0, 0], [10, 0, 0], 1.5, 2.0),
                               [0.75, 0, 0])
    np.testing.assert_array_equal(preferred_velocity([1, 1, 1], [1, 1, 1], 1.5, 2.0), 0.0)


def test_free_space_decision_is_the_preferred_velocity():
    guide = AvoGuidance(GuidanceParams(), 0.5)
    far = np.array([[100.0, 100.0, 100.0]])
    dec = guide.decide(np.zeros(3), np.zeros(3), np.array([22.0, 0, 0]),
                       Obstacles(far, np.zeros((1, 3)), [0.5]))
    np.testing.assert_allclose(dec.v_check, [1.5, 0, 0])
    assert dec.n_obstacles == 0       # pruned: unreachable within tau


def test_nearest_in_halfspaces_is_the_nearest_feasible_point_in_the_ball():
    """Against dense samples: feasible, and no sample that satisfies everything is nearer."""
    rng = np.random.default_rng(7)
    samples = uniform_ball(rng, 200_000, 1.5)
    solved = 0
    for case in range(40):
        m = int(rng.integers(1, 5))
        normals = rng.normal(size=(m, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        offsets = rng.uniform(-1.2, 1.0, size=m)
        o = uniform_ball(rng, 1, 1.5)[0]
        found = nearest_in_halfspaces(o, normals, offsets, 1.5)
        ok = np.all(samples @ normals.T >= offsets, axis=1)
        if found is None:
            assert not ok.any(), f'case {case}: feasible samples, none found'
            continue
        x, active = found
        solved += 1
        assert np.all(normals @ x >= offsets - 1e-9) and np.linalg.norm(x) <= 1.5 + 1e-9
        if ok.any():
            assert np.linalg.norm(x - o) <= np.linalg.norm(samples[ok] - o, axis=1).min() + 1e-9
        # what binds is on its plane
        assert np.allclose(active @ x, [b for n, b in zip(normals, offsets)
                                        if any(np.array_equal(n, a) for a in active)])
    assert solved >= 20
