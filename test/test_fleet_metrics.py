"""Multi-vehicle metrics against hand-computed answers."""

import math

import numpy as np

from avo_ismc.core.fleet_metrics import fleet_metrics


def test_metrics_of_a_synthetic_two_vehicle_run_match_the_known_answers():
    t = np.arange(0.0, 10.01, 1.0)                       # 11 instants
    # a flies +x at 1 m/s from x = -5; b sits at (0, 0.9, 0): closest 0.9 m at t = 5
    a = np.stack([t - 5.0, 0 * t, 0 * t], axis=1)
    b = np.tile([0.0, 0.9, 0.0], (len(t), 1))
    r = np.stack([a, b], axis=1)
    v = np.gradient(r, t, axis=0)
    radius = np.array([0.5, 0.5])
    target = np.array([[5.0, 0.0, 0.0], [0.0, 0.9, 0.0]])
    obstacle = np.tile([[[2.0, 1.0, 0.0]]], (len(t), 1, 1))   # one static obstacle
    m = fleet_metrics(['a', 'b'], t, r, v, radius, target, 0.1, 1.5, obstacle, [0.2],
                      decision_s=np.full((10, 2), 1e-3))
    assert m['time_all_arrived_s'] == 10.0 and m['reached']
    assert math.isclose(m['min_pair_clearance_m'], -0.1) and m['closest_pair'] == ['a', 'b']
    assert m['min_pair_clearance_t_s'] == 5.0
    assert all(math.isclose(m['per_vehicle'][v]['min_pair_clearance_m'], -0.1) for v in 'ab')
    # |x| < 0.4359 overlaps (sqrt(1 - 0.81)): only x = 0, the instant t = 5
    assert m['pair_contact_steps'] == 1
    # a passes (2, 0, 0): 1 m from the obstacle's centre, clearance 1 - 0.7; b: |(2, .1)| - .7
    assert math.isclose(m['per_vehicle']['a']['min_obstacle_clearance_m'], 0.3)
    assert math.isclose(m['per_vehicle']['b']['min_obstacle_clearance_m'],
                        math.hypot(2.0, 0.1) - 0.7)
    assert m['obstacle_contact_steps'] == 0
    assert m['per_vehicle']['a']['arrival_s'] == 10.0 and m['per_vehicle']['b']['arrival_s'] == 0
    assert math.isclose(m['per_vehicle']['a']['path_length_m'], 10.0)
    assert m['late'] == []                               # 10 s <= 3 x 10 / 1.5
    assert math.isclose(m['median_decision_ms'], 1.0)


def test_a_vehicle_that_never_arrives_is_late_and_nan():
    t = np.arange(0.0, 5.0, 1.0)
    r = np.zeros((len(t), 1, 3))
    m = fleet_metrics(['solo'], t, r, np.zeros_like(r), [0.5], [[30.0, 0.0, 0.0]], 0.1, 1.5,
                      np.zeros((len(t), 0, 3)), [])
    assert m['late'] == [] and m['not_arrived'] == ['solo']       # 4 s < 3 x 30 / 1.5
    assert math.isnan(m['time_all_arrived_s']) and not m['reached']
    long = np.arange(0.0, 61.0, 1.0)
    r = np.zeros((len(long), 1, 3))
    m = fleet_metrics(['solo'], long, r, np.zeros_like(r), [0.5], [[30.0, 0.0, 0.0]], 0.1, 1.5,
                      np.zeros((len(long), 0, 3)), [])
    assert m['late'] == ['solo'] and m['duration_s'] == 60.0
    assert m['pair_contact_steps'] == 0 and m['min_pair_clearance_m'] == math.inf
