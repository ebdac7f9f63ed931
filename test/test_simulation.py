"""Layer 1: the in-process reference loop on the paper's scenario."""

import numpy as np
import pytest

from avo_ismc.core.generators import generate_scenario
from avo_ismc.core.metrics import summarize
from avo_ismc.core.scenario import load_scenario
from avo_ismc.core.simulation import ClosedLoop, run_reference


@pytest.fixture(scope='module')
def paper():
    return load_scenario()


@pytest.fixture(scope='module')
def runs(paper):
    return {m: run_reference(paper, m) for m in ('ismc', 'avo')}


def test_proposed_method_is_collision_free_and_within_the_speed_bound(paper, runs):
    s = summarize(runs['ismc'])
    res = runs['ismc'].vehicle(0)
    p = paper.params
    band = p.simulation.dt_s * (np.asarray(p.controller.k_gain_n)
                                + p.disturbance.d_max_n) / p.vehicle.mass_kg
    assert s.reached
    assert s.collision_steps == 0 and s.min_clearance_m >= 0.0
    # sliding variable: within the discrete band on every axis at every step
    assert np.all(np.abs(res.v[:-1] - res.v_bar) <= band + 1e-12)
    # speed: the command stays in the ball, the vehicle within the ball plus the chattering
    assert np.linalg.norm(res.v_bar, axis=1).max() <= p.guidance.v_max_mps + 1e-12
    assert s.max_speed_mps <= p.guidance.v_max_mps + np.linalg.norm(band) + 1e-12
    assert np.linalg.norm(res.v_check, axis=1).max() <= p.guidance.v_max_mps + 1e-12


def test_baseline_violates_the_speed_bound(paper, runs):
    s = summarize(runs['avo'])
    res = runs['avo'].vehicle(0)
    v_max = paper.params.guidance.v_max_mps
    assert s.reached
    # its target velocities are inside the bound, its real speed is not: about delta d / m
    assert np.linalg.norm(res.v_check, axis=1).max() <= v_max + 1e-12
    assert s.max_speed_mps > v_max + 0.05
    assert s.max_speed_mps > summarize(runs['ismc']).max_speed_mps + 0.05


def test_time_series_shapes_and_timing(paper, runs):
    run = runs['ismc']
    k = run.steps
    assert run.t.shape == (k + 1,) and run.r.shape == (k + 1, 1, 3)
    assert run.u.shape == (k + 1, 1, 3) and run.obstacle_position.shape == (k + 1, 45, 3)
    assert np.isnan(run.u[-1]).all() and np.isfinite(run.u[:-1]).all()   # no step after t_K
    np.testing.assert_array_equal(run.t_ns, np.arange(k + 1) * 10_000_000)
    res = run.vehicle(0)
    assert res.r.shape == (k + 1, 3) and res.u.shape == (k, 3)
    np.testing.assert_allclose(np.diff(res.t), 0.01, atol=1e-12)
    np.testing.assert_array_equal(res.v_bar[0], paper.vehicles[0].start_velocity_mps)
    # the recorded disturbance is the paper's at every step
    np.testing.assert_allclose(res.d, np.array([0.6, -0.6, 0.6]) * np.sin(0.2 * res.t[:-1, None]))


def test_reference_loop_is_deterministic():
    sc = generate_scenario(seed=4)
    a = run_reference(sc, 'ismc', t_final_s=1.0)
    b = run_reference(sc, 'ismc', t_final_s=1.0)
    np.testing.assert_array_equal(a.r, b.r)
    np.testing.assert_array_equal(a.v_check, b.v_check)


def test_closed_loop_rejects_unknown_method(paper):
    with pytest.raises(ValueError, match='method must be one of'):
        ClosedLoop(paper, 'pid')


@pytest.mark.parametrize('seed', range(5))
def test_the_proposed_method_is_safe_and_within_the_speed_bound_on_seeded_scenarios(seed):
    """Full-length runs of five seeded scenes: no contact, and |v| within v_max + the band."""
    scenario = generate_scenario(seed=seed)
    s = summarize(run_reference(scenario, 'ismc'))
    band = float(np.linalg.norm(scenario.params.sliding_band_mps()))
    assert s.reached and s.collision_steps == 0 and s.min_clearance_m >= 0.0
    assert s.max_speed_mps <= scenario.params.guidance.v_max_mps + band + 1e-12


def test_four_vehicles_swap_among_the_obstacles_without_contact():
    """The antipodal swap of 4 among the paper's obstacles, in process, to the end."""
    from avo_ismc.core.generators import antipodal
    from avo_ismc.core.metrics import run_metrics
    scenario = antipodal(4, with_obstacles=True)
    m = run_metrics(run_reference(scenario, 'ismc'))
    band = float(np.linalg.norm(scenario.params.sliding_band_mps()))
    assert len(scenario.obstacles) > 30
    assert m['reached'] and m['fleet']['not_arrived'] == [] and m['fleet']['late'] == []
    assert m['fleet']['pair_contact_steps'] == 0 and m['fleet']['obstacle_contact_steps'] == 0
    assert m['collision_steps'] == 0
    assert m['max_speed_mps'] <= scenario.params.guidance.v_max_mps + band + 1e-12
