"""Layer 1: the scenario generator, the paper's scenario file and YAML validation."""

import dataclasses
import os

import numpy as np
import pytest
import yaml

from avo_ismc.core.generators import antipodal, crossing, generate_scenario
from avo_ismc.core.scenario import (DEFAULT_SEED, ObstacleField, ScenarioError,
                                    default_scenario_path, load_scenario, save_scenario,
                                    scenario_to_dict)
from avo_ismc.core.simulation import run_reference

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER_FILE = os.path.join(REPO, 'config', 'paper_scenario.yaml')


@pytest.fixture(scope='module')
def paper():
    return load_scenario(PAPER_FILE)


def test_generator_is_deterministic_by_seed():
    a, b = generate_scenario(seed=5), generate_scenario(seed=5)
    assert scenario_to_dict(a) == scenario_to_dict(b)
    assert scenario_to_dict(generate_scenario(seed=6))['obstacles'] != \
        scenario_to_dict(a)['obstacles']


def _leaves(tree, path=''):
    """``{path: leaf}`` of a nested dict/list."""
    if isinstance(tree, dict):
        return {k: v for key, x in tree.items() for k, v in _leaves(x, f'{path}.{key}').items()}
    if isinstance(tree, list):
        return {k: v for i, x in enumerate(tree) for k, v in _leaves(x, f'{path}[{i}]').items()}
    return {path: tree}


def test_paper_file_is_the_documented_generator_output(paper):
    """
    Equal to the last bits but for rounding: the file was written on a machine whose numpy
    has AVX-512 loops (SVML), which round sin, cos and power differently from numpy's others.
    """
    kept = _leaves(scenario_to_dict(paper))
    fresh = _leaves(scenario_to_dict(generate_scenario(seed=DEFAULT_SEED, name='paper')))
    assert kept.keys() == fresh.keys()
    floats = [k for k, v in kept.items() if isinstance(v, float)]
    assert {k: v for k, v in kept.items() if k not in floats} == \
        {k: v for k, v in fresh.items() if k not in floats}
    np.testing.assert_allclose([kept[k] for k in floats], [fresh[k] for k in floats],
                               rtol=1e-14, atol=1e-15)


def test_paper_scenario_holds_every_constant_of_section_4(paper):
    p = paper.params
    assert (p.vehicle.mass_kg, p.vehicle.gravity_mps2, p.vehicle.radius_m) == (1.0, 9.81, 0.5)
    (vehicle,) = paper.vehicles
    assert vehicle.start_position_m == (0.0, 0.0, 5.0)
    assert vehicle.target_position_m == (22.0, 0.0, 5.0)
    assert p.disturbance.kind == 'sinusoid'
    assert p.disturbance.amplitude_n == (0.6, -0.6, 0.6)
    assert p.disturbance.angular_frequency_radps == 0.2
    assert p.guidance.v_max_mps == 1.5 and p.guidance.delta_s == 0.2
    assert p.guidance.tau_s == 15.0
    assert p.controller.k_gain_n == (1.0, 1.0, 1.0)
    assert p.simulation.dt_s == 0.01
    assert len(paper.obstacles) == 45
    assert sum(o.is_static for o in paper.obstacles) == 5
    assert all(o.radius_m == 0.5 for o in paper.obstacles)


def test_no_overlap_at_start(paper):
    pos, _ = paper.obstacle_field().state(0.0)
    rho_ab = paper.params.vehicle.radius_m + 0.5
    assert np.linalg.norm(pos - np.array(paper.vehicles[0].start_position_m),
                          axis=1).min() > rho_ab
    pair = np.linalg.norm(pos[:, None] - pos[None], axis=2) + 1e9 * np.eye(len(pos))
    assert pair.min() > 1.0


def test_obstacles_cross_the_corridor_and_some_change_velocity(paper):
    field = paper.obstacle_field()
    start = np.array(paper.vehicles[0].start_position_m)
    target = np.array(paper.vehicles[0].target_position_m)
    axis = (target - start) / np.linalg.norm(target - start)
    ts = np.arange(0.0, 40.0, 0.01)
    pos = np.array([field.state(t)[0] for t in ts])          # (T, M, 3)
    along = np.clip((pos - start) @ axis, 0.0, np.linalg.norm(target - start))
    closest = start + along[..., None] * axis
    dist_to_corridor = np.linalg.norm(pos - closest, axis=2).min(axis=0)
    moving = [i for i, o in enumerate(paper.obstacles) if not o.is_static]
    assert len(moving) == 40
    # every moving obstacle passes within its radius of the start-target segment
    assert np.all(dist_to_corridor[moving] <= 0.5 + 1e-9)
    switching = [o for o in paper.obstacles if len(o.velocity_schedule) > 1]
    assert len(switching) == 12
    # a switch really changes the velocity
    o = switching[0]
    i = paper.obstacles.index(o)
    t_switch = o.velocity_schedule[1][0]
    before = field.state(t_switch - 0.01)[1][i]
    after = field.state(t_switch)[1][i]
    assert np.linalg.norm(after - before) > 0.05


def test_obstacle_field_integrates_piecewise_constant_velocity():
    sc = generate_scenario(seed=1)
    field = ObstacleField(sc.obstacles)
    o = next(o for o in sc.obstacles if len(o.velocity_schedule) > 1)
    i = sc.obstacles.index(o)
    (t0, v0), (t1, v1) = o.velocity_schedule
    t = t1 + 2.5
    expected = np.array(o.position_m) + t1 * np.array(v0) + 2.5 * np.array(v1)
    np.testing.assert_allclose(field.state(t)[0][i], expected, atol=1e-12)
    np.testing.assert_allclose(field.state(t)[1][i], v1)


def test_yaml_round_trip_is_exact(tmp_path):
    sc = generate_scenario(seed=9)
    path = tmp_path / 'sc.yaml'
    save_scenario(sc, str(path))
    assert scenario_to_dict(load_scenario(str(path))) == scenario_to_dict(sc)


def test_default_scenario_path_finds_the_paper_file():
    assert os.path.basename(default_scenario_path()) == 'paper_scenario.yaml'


def _write(tmp_path, data):
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize('mutate, message', [
    (lambda d: d.update(colour='red'), r"bad.yaml: colour: expected one of .*unknown key"),
    (lambda d: d['guidance'].update(v_maxx=1.0), r'guidance.v_maxx: expected one of'),
    (lambda d: d.pop('target_position_m'), r'target_position_m: expected a value \(missing'),
    (lambda d: d.update(target_position_m=[1, 2]), r'target_position_m: expected a list of 3'),
    (lambda d: d['guidance'].update(delta_s=-0.2), r'guidance.delta_s must be a finite number'),
    (lambda d: d['obstacles'][3].update(radius_m='big'), r'obstacles\[3\].radius_m: expected a'),
    (lambda d: d['obstacles'][3].pop('position_m'), r'obstacles\[3\].position_m: expected a'),
    (lambda d: d['obstacles'][4].update(id='obs_00'), r'obstacles\[4\].id: expected a unique'),
    (lambda d: d['controller'].update(k_gain_n=[1, 1]), r'controller.k_gain_n must be 3'),
])
def test_bad_scenario_files_name_the_file_and_key(tmp_path, mutate, message):
    data = scenario_to_dict(generate_scenario(seed=2))
    mutate(data)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(_write(tmp_path, data))


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(ScenarioError, match='cannot read'):
        load_scenario(str(tmp_path / 'missing.yaml'))
    bad = tmp_path / 'broken.yaml'
    bad.write_text('obstacles: [\n')
    with pytest.raises(ScenarioError, match='not valid YAML'):
        load_scenario(str(bad))


def test_params_are_frozen(paper):
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.params.guidance.v_max_mps = 3.0


def test_a_fleet_scenario_round_trips_and_the_single_vehicle_format_is_unchanged(tmp_path):
    for sc in (antipodal(4, with_obstacles=True), crossing(3, 2)):
        path = tmp_path / f'{sc.name}.yaml'
        save_scenario(sc, str(path))
        raw = yaml.safe_load(path.read_text())
        assert 'vehicles' in raw and 'start_position_m' not in raw
        back = load_scenario(str(path))
        assert back.vehicles == sc.vehicles
        assert scenario_to_dict(back) == scenario_to_dict(sc)
    # one vehicle is a fleet of one; its file keeps the single-vehicle keys, and loads back
    single = generate_scenario(seed=2)
    raw = scenario_to_dict(single)
    assert 'vehicles' not in raw and 'start_position_m' in raw
    (only,) = single.vehicles
    assert only.id == 'vehicle' and only.radius_m == single.params.vehicle.radius_m
    assert list(only.start_position_m) == raw['start_position_m']
    path = tmp_path / 'single.yaml'
    save_scenario(single, str(path))
    assert load_scenario(str(path)) == single
    # one vehicle listed under its own id, or of another radius, is written as a list
    listed = dataclasses.replace(single, vehicles=(dataclasses.replace(only, id='uav1'),))
    assert [v['id'] for v in scenario_to_dict(listed)['vehicles']] == ['uav1']
    with pytest.raises(ScenarioError, match='one vehicle at least'):
        dataclasses.replace(single, vehicles=())


def test_antipodal_places_the_anchors_sphere_and_keeps_obstacles_off_the_starts():
    sc = antipodal(8, radius_m=8.0, with_obstacles=True)
    starts = np.array([v.start_position_m for v in sc.vehicles])
    targets = np.array([v.target_position_m for v in sc.vehicles])
    assert np.allclose(np.linalg.norm(starts - [0, 0, 5], axis=1), 8.0)
    assert np.allclose(starts + targets, [0.0, 0.0, 10.0])
    assert np.isclose(starts[0, 2], 5 + 8 * (1 - 1 / 8))          # z_0 = 1 - 2 (0.5) / n
    p0 = np.array([o.position_m for o in sc.obstacles])
    assert 0 < len(p0) <= 45
    gap = np.linalg.norm(starts[:, None] - p0[None], axis=-1) - 1.0
    assert gap.min() >= 0.5
    assert sc.params.guidance.reciprocity == 0.5


def _fleet_dict():
    return scenario_to_dict(antipodal(2))


@pytest.mark.parametrize('mutate, message', [
    (lambda d: d.update(start_position_m=[0, 0, 0]),
     r'start_position_m: expected no top-level start or target in a file with vehicles'),
    (lambda d: d.update(vehicles=[]), r'vehicles: expected a non-empty list'),
    (lambda d: d['vehicles'][1].update(id='v00'), r'vehicles\[1\].id: expected a unique name'),
    (lambda d: d['vehicles'][1].update(id='1st'), r'vehicles\[1\].id: expected a unique name'),
    (lambda d: d['vehicles'][1].update(id='vehicle'), r"vehicles\[1\].id: expected another "
     r"name than 'vehicle'"),
    (lambda d: d['vehicles'][0].pop('radius_m'), r'vehicles\[0\].radius_m: expected a value'),
    (lambda d: d['vehicles'][0].update(method='pid'), r"vehicles\[0\].method: expected one of"),
    (lambda d: d['vehicles'][0].update(colour=1), r'vehicles\[0\].colour: expected one of'),
    (lambda d: d['vehicles'][0].update(radius_m=0), r'vehicles\[0\].radius_m: expected a num'),
    (lambda d: d['guidance'].update(reciprocity=0.0), r'guidance.reciprocity'),
])
def test_bad_fleet_files_name_the_vehicle_and_key(tmp_path, mutate, message):
    data = _fleet_dict()
    mutate(data)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(_write(tmp_path, data))


def test_one_vehicle_listed_flies_as_the_single_vehicle_of_the_same_task():
    single = generate_scenario(seed=3)
    (spec,) = single.vehicles
    listed = dataclasses.replace(single, vehicles=(dataclasses.replace(spec, id='uav1'),))
    a = run_reference(single, 'ismc', t_final_s=2.0)
    b = run_reference(listed, 'ismc', t_final_s=2.0)
    assert a.ids == ('vehicle',) and b.ids == ('uav1',)
    np.testing.assert_array_equal(a.r, b.r)
    np.testing.assert_array_equal(a.u, b.u)


def test_with_step_changes_the_step_and_nothing_else():
    from avo_ismc.core.scenario import load_scenario
    paper = load_scenario()
    slow = paper.with_step(0.02)
    assert slow.params.simulation.dt_s == 0.02 and paper.params.simulation.dt_s == 0.01
    assert slow.params.simulation.t_final_s == paper.params.simulation.t_final_s
    assert (slow.params.guidance, slow.obstacles, slow.vehicles) == (
        paper.params.guidance, paper.obstacles, paper.vehicles)
