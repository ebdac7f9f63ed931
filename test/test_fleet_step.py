"""
Layer 1: a fleet's step in one kernel call, and the peers each vehicle selects.

* The grid's k nearest and their mutual closure (``kernel.nearest_peers``, ``mutual_peers``)
  against the brute-force reference of :mod:`avo_ismc.core.avo.neighbours`, on random clouds, on a
  lattice (exact ties) and on coincident points.
* ``decide_fleet`` against every vehicle deciding alone, as its guidance node does
  (``AvoGuidance.decide`` with the others as its peers): decision for decision, bit for bit,
  closed loop, on one thread and on numba's threads, with every peer kept and with the mutual
  k nearest (a node selects from its own view what the fleet call selects over the grid).
"""

import dataclasses

import numpy as np
import pytest

from avo_ismc.core.avo import kernel, neighbours
from avo_ismc.core.avo.decision import Obstacles
from avo_ismc.core.generators import antipodal, circle, fibonacci_sphere, sphere_rings
from avo_ismc.core.guidance import decide_fleet, PARALLEL_FROM
from avo_ismc.core.reciprocal import Peers
from avo_ismc.core.simulation import ClosedLoop

pytestmark = pytest.mark.skipif(kernel.load_fleet() is not None, reason='the compiled kernel')


def clouds():
    """Point sets: random, a lattice with exact ties, coincident points, a sphere's surface."""
    rng = np.random.default_rng(7)
    lattice = np.stack(np.meshgrid(*[np.arange(4.0)] * 3), -1).reshape(-1, 3)
    yield 'random', rng.uniform(-20.0, 20.0, (300, 3))
    yield 'lattice', lattice
    yield 'coincident', np.concatenate([np.zeros((6, 3)), rng.uniform(0.0, 1.0, (9, 3))])
    yield 'sphere', fibonacci_sphere(200, 50.0)
    yield 'line', np.outer(np.arange(40.0), [1.0, 0.0, 0.0])


@pytest.mark.parametrize('k', [1, 3, 10])
def test_grid_selects_as_the_brute_force_reference(k):
    for name, x in clouds():
        x = np.ascontiguousarray(x)
        near = kernel.nearest_peers(x, k)
        assert np.array_equal(near, neighbours.nearest(x, k)), name
        indptr, indices = kernel.mutual_peers(near)
        taken = np.zeros((len(x), len(x)), dtype=bool)
        for i in range(len(x)):
            row = indices[indptr[i]:indptr[i + 1]]
            assert np.all(np.diff(row) > 0), name          # ascending, no repeats
            taken[i, row] = True
        assert np.array_equal(taken, neighbours.selected(x, k)), name
        assert np.array_equal(taken, taken.T), name       # mutual
        # every vehicle keeps at least its k nearest
        assert (taken.sum(axis=1) >= min(k, len(x) - 1)).all(), name


def test_own_view_selects_as_the_fleet():
    rng = np.random.default_rng(3)
    x = rng.uniform(-10.0, 10.0, (25, 3))
    taken = neighbours.selected(x, 4)
    for i in range(len(x)):
        others = np.flatnonzero(np.arange(len(x)) != i)
        order = rng.permutation(others)                   # a node lists its peers its own way
        keep = neighbours.own_peers(x[i], x[order], 4)
        assert np.array_equal(np.sort(order[keep]), np.flatnonzero(taken[i]))


def alone(loop, r, reference):
    """Every vehicle's decision as its own guidance takes it, the others its peers."""
    n = len(loop)
    obstacles = loop.obstacles.state(0.0)
    out = []
    for i, c in enumerate(loop.commanders):
        others = np.arange(n) != i
        peers = Peers(r[others], reference[others], loop.radius[others])
        out.append(c.avo.decide(r[i], reference[i], loop.target[i],
                                Obstacles(*obstacles, loop.obstacles.radius), peers))
    return out


@pytest.mark.parametrize('n, max_peers', [(6, 10), (PARALLEL_FROM + 4, 0),
                                          (PARALLEL_FROM + 4, 4)])
def test_fleet_call_decides_as_each_vehicle_alone(n, max_peers):
    scenario = antipodal(n, 4.0)
    p = scenario.params
    scenario = dataclasses.replace(scenario, params=dataclasses.replace(
        p, guidance=dataclasses.replace(p.guidance, max_peers=max_peers)))
    fleet, single = ClosedLoop(scenario), ClosedLoop(scenario)
    geometric = 0
    for k in range(400):                  # through the crossing at the centre
        reference = single.references(fleet.state.v)
        expected = alone(single, fleet.state.r, reference)
        for c, dec in zip(single.commanders, expected):
            c.send(dec, single.dt)
        got = fleet.step(k)
        single.state = fleet.state        # the same plant states for both, step after step
        for i, (c, dec) in enumerate(zip(fleet.commanders, expected)):
            assert np.array_equal(got['v_check'][i], dec.v_check), (k, i)
            assert np.array_equal(got['v_pref'][i], dec.v_pref), (k, i)
            assert got['admissible'][i] == dec.admissible, (k, i)
            assert np.array_equal(c.avo.previous, dec.v_check), (k, i)
            assert np.array_equal(c.filter.v_bar, single.commanders[i].filter.v_bar), (k, i)
        geometric += sum(not np.array_equal(d.v_check, d.v_pref) for d in expected)
    # the vehicles gave way (the peers' half-spaces bound), so the peers were in the call
    assert geometric > 100 * n
    # and the fleet call decided the same open loop, field for field, at the last state
    reference = single.references(fleet.state.v)
    expected = alone(single, fleet.state.r, reference)
    o = fleet.obstacles.state(0.0)
    got = decide_fleet([c.avo for c in fleet.commanders], fleet.state.r, reference,
                       fleet.target, Obstacles(*o, fleet.obstacles.radius))
    for a, b in zip(got, expected):
        for field in dataclasses.fields(a):
            assert np.array_equal(getattr(a, field.name), getattr(b, field.name)), field.name


def test_sphere_rings_is_sphere_cc_layout_spread_evenly():
    scenario = sphere_rings()
    r = np.array([v.start_position_m for v in scenario.vehicles])
    target = np.array([v.target_position_m for v in scenario.vehicles])
    assert len(r) == 812                                  # Sphere.cc's count
    assert np.allclose(np.linalg.norm(r, axis=1), 100.0)
    assert np.array_equal(target, -r)                     # antipodes
    d2 = neighbours.squared_distances(r)
    np.fill_diagonal(d2, np.inf)
    assert np.sqrt(d2.min()) > 5.9                        # every start clear, by metres
    assert scenario.params.guidance.v_max_mps == 2.0
    assert scenario.params.simulation.target_tolerance_m == 2.0      # two radii


def test_circle_jitter_moves_each_start_within_its_bound():
    plain, moved = circle(10, 10.0), circle(10, 10.0, seed=4)
    a = np.array([v.start_position_m for v in plain.vehicles])
    b = np.array([v.start_position_m for v in moved.vehicles])
    shift = np.linalg.norm(b - a, axis=1)
    assert (shift <= 0.1).all() and (shift > 0.0).all()
    assert np.array_equal([v.target_position_m for v in plain.vehicles],
                          [v.target_position_m for v in moved.vehicles])
    assert not np.array_equal(b, np.array([v.start_position_m
                                           for v in circle(10, 10.0, seed=5).vehicles]))
