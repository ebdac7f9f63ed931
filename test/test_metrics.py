"""The run metrics against hand-computed answers, for one vehicle and for several."""

import math

import numpy as np

from avo_ismc.core.metrics import run_metrics, summarize
from avo_ismc.core.params import MethodParams
from avo_ismc.core.scenario import Obstacle, Scenario, VehicleSpec
from avo_ismc.core.simulation import RunResult, STEP_SERIES


def synthetic_run(t, r, radius, target, obstacle_position, obstacle_radius, decision_s=None,
                  v_bar=None, admissible=None):
    """A RunResult of given states (v from r), with the paper's constants (v_max 1.5 m/s)."""
    t, r = np.asarray(t, float), np.asarray(r, float)
    k, n = r.shape[:2]
    ids = tuple('ab'[:n]) if n <= 2 else tuple(f'v{i}' for i in range(n))
    vehicles = tuple(VehicleSpec(vid, tuple(r[0, i]), (0.0, 0.0, 0.0), tuple(target[i]),
                                 float(radius[i])) for i, vid in enumerate(ids))
    obstacles = tuple(Obstacle(f'obs_{j}', float(rad), tuple(obstacle_position[0, j]),
                               ((0.0, (0.0, 0.0, 0.0)),))
                      for j, rad in enumerate(obstacle_radius))
    scenario = Scenario('synthetic', MethodParams(), vehicles, obstacles)
    nan = np.full((k, n, 3), np.nan)
    series = {name: nan for name in STEP_SERIES}
    if v_bar is not None:
        series['v_bar'] = np.asarray(v_bar, float)
    return RunResult(
        scenario=scenario, methods=('ismc',) * n, ids=ids,
        t_ns=np.round(t * 1e9).astype(np.int64), t=t, r=r,
        v=np.gradient(r, t, axis=0) if k > 1 else np.zeros_like(r), **series,
        admissible=np.full((k, n), np.nan) if admissible is None else np.asarray(admissible),
        obstacle_ids=tuple(o.id for o in obstacles),
        obstacle_position=np.asarray(obstacle_position, float),
        obstacle_velocity=np.zeros_like(np.asarray(obstacle_position, float)),
        obstacle_radius=np.asarray(obstacle_radius, float), radius=np.asarray(radius, float),
        target=np.asarray(target, float), reached=False, decision_s=decision_s)


def test_metrics_of_a_synthetic_two_vehicle_run_match_the_known_answers():
    t = np.arange(0.0, 10.01, 1.0)                       # 11 instants
    # a flies +x at 1 m/s from x = -5; b sits at (0, 0.9, 0): closest 0.9 m at t = 5
    a = np.stack([t - 5.0, 0 * t, 0 * t], axis=1)
    b = np.tile([0.0, 0.9, 0.0], (len(t), 1))
    obstacle = np.tile([[[2.0, 1.0, 0.0]]], (len(t), 1, 1))   # one static obstacle
    decision = np.concatenate([np.full((10, 2), 1e-3), np.full((1, 2), np.nan)])
    m = run_metrics(synthetic_run(t, np.stack([a, b], axis=1), [0.5, 0.5],
                                  [[5.0, 0.0, 0.0], [0.0, 0.9, 0.0]], obstacle, [0.2],
                                  decision_s=decision))
    f = m['fleet']
    assert m['time_to_target_s'] == 10.0 and m['reached'] and f['vehicles'] == 2
    assert math.isclose(f['min_pair_clearance_m'], -0.1) and f['closest_pair'] == ['a', 'b']
    assert f['min_pair_clearance_t_s'] == 5.0
    assert all(math.isclose(f['per_vehicle'][v]['min_pair_clearance_m'], -0.1) for v in 'ab')
    # |x| < 0.4359 overlaps (sqrt(1 - 0.81)): only x = 0, the instant t = 5
    assert f['pair_contact_steps'] == 1 and m['collision_steps'] == 1
    assert math.isclose(m['min_clearance_m'], -0.1)   # the pair's overlap counts
    # a passes (2, 0, 0): 1 m from the obstacle's centre, clearance 1 - 0.7; b: |(2, .1)| - .7
    assert math.isclose(f['per_vehicle']['a']['min_obstacle_clearance_m'], 0.3)
    assert math.isclose(f['per_vehicle']['b']['min_obstacle_clearance_m'],
                        math.hypot(2.0, 0.1) - 0.7)
    assert math.isclose(m['min_clearance_per_obstacle_m']['obs_0'], 0.3)
    assert f['obstacle_contact_steps'] == 0
    assert f['per_vehicle']['a']['arrival_s'] == 10.0 and f['per_vehicle']['b']['arrival_s'] == 0
    assert math.isclose(f['per_vehicle']['a']['path_length_m'], 10.0)
    assert f['late'] == []                               # 10 s <= 3 x 10 / 1.5
    assert math.isclose(f['median_decision_ms'], 1.0)


def test_a_vehicle_that_never_arrives_is_named_and_late_once_the_run_is_long_enough():
    def run(t):
        r = np.zeros((len(t), 2, 3))
        r[:, 1, 1] = 5.0                                 # b holds its target, 5 m from a
        return run_metrics(synthetic_run(t, r, [0.5, 0.5], [[30.0, 0.0, 0.0], [0.0, 5.0, 0.0]],
                                         np.zeros((len(t), 0, 3)), []))
    m = run(np.arange(0.0, 5.0, 1.0))
    assert m['fleet']['late'] == [] and m['fleet']['not_arrived'] == ['a']   # 4 s < 3 x 20 s
    assert math.isnan(m['time_to_target_s']) and not m['reached']
    m = run(np.arange(0.0, 61.0, 1.0))
    assert m['fleet']['late'] == ['a'] and m['fleet']['duration_s'] == 60.0
    assert m['fleet']['pair_contact_steps'] == 0 and m['fleet']['min_pair_clearance_m'] == 4.0


def test_one_vehicle_has_no_pair_terms_and_its_summary_no_fleet_section():
    t = np.arange(0.0, 3.0, 1.0)
    r = np.stack([np.stack([t, 0 * t, 0 * t], axis=1)], axis=1)       # (3, 1, 3): 1 m/s on x
    obstacle = np.tile([[[1.0, 0.6, 0.0]]], (len(t), 1, 1))           # 0.6 m from x = 1
    v_bar = np.tile([[[1.0, 0.0, 0.0]]], (len(t), 1, 1))
    admissible = np.array([[1.0], [0.0], [np.nan]])
    run = synthetic_run(t, r, [0.5], [[2.0, 0.0, 0.0]], obstacle, [0.2], v_bar=v_bar,
                        admissible=admissible)
    m = run_metrics(run)
    assert 'fleet' not in m and m['time_to_target_s'] == 2.0
    assert math.isclose(m['min_clearance_m'], 0.6 - 0.7) and m['collision_steps'] == 1
    assert m['closest_obstacle'] == 'obs_0' and math.isclose(m['max_penetration_m'], 0.1)
    assert m['s_max_mps'] == 0.0 and m['empty_set_decisions'] == 1
    assert math.isclose(m['time_above_v_max_s'], 0.0) and math.isclose(m['max_speed_mps'], 1.0)
    summary = summarize(run)
    assert summary.fleet is None and 'fleet' not in summary.as_dict()
