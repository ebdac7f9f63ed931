"""Analysis of bags: metrics on synthetic bags with known answers, and figures."""

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from visualization_msgs.msg import MarkerArray
import yaml

from avo_ismc import analysis
from avo_ismc.bag.reader import read_run
from avo_ismc.bag.recording import BagWriter, RUN_METADATA
from avo_ismc.core.metrics import run_metrics
from avo_ismc.core.scenario import load_scenario, Obstacle, scenario_to_dict
from avo_ismc.ros.wire import conversions
from avo_ismc.ros.wire.interface import recorded_topics
from ros_helpers import repo_env
import messages

DT_NS = 10_000_000
EMPTY_AT = (10, 20, 30)


def write_synthetic_bag(path, method='ismc'):
    """
    A straight flight along x at 1 m/s past a static obstacle, with known answers.

    Vehicle x_k = 0.01 k m (k = 0..200), reported speed 1.6 m/s for k in [50, 100) (0.5 s above
    v_max = 1.5) and 1.0 m/s otherwise; command vbar = v - (0.01, 0, 0), so |s| = 0.01; force
    (0, 0, 9.81). Obstacle 'obs_a' of radius 0.5 at (1, 0.9, 0), rho_AB = 1: distance
    sqrt((x - 1)^2 + 0.81) < 1 for |x - 1| < 0.43589, k = 57..143 (87 instants), deepest
    0.1 m at k = 100. Target (1.5, 0, 0): within 0.1 m from k = 140. Decisions not admissible
    at k in EMPTY_AT.
    """
    w = BagWriter(path)
    for topic in recorded_topics():
        w.add_topic('/' + topic.name.lstrip('/'), topic.type_name)
    scenario = dataclasses.replace(
        load_scenario().with_target((1.5, 0.0, 0.0)), obstacles=(
            Obstacle('obs_a', 0.5, (1.0, 0.9, 0.0), ((0.0, (0.0, 0.0, 0.0)),)),))
    w.add_metadata(RUN_METADATA, {'method': method,
                                  'scenario': yaml.safe_dump(scenario_to_dict(scenario))})

    def put(topic, msg, t_ns):
        w.write(topic, serialize_message(msg), t_ns)

    for k in range(201):
        t = k * DT_NS
        r = np.array([0.01 * k, 0.0, 0.0])
        v = np.array([1.6 if 50 <= k < 100 else 1.0, 0.0, 0.0])
        put('/odom', messages.odometry(t, r, v), t)
        put('/obstacles/odom', messages.odometry(t, [1.0, 0.9, 0.0], [0, 0, 0],
                                                 child_frame_id='obs_a'), t)
        put('/obstacles/markers', MarkerArray(markers=[
            conversions.sphere_marker(t, 'obs_a', 0, [1.0, 0.9, 0.0], 0.5)]), t)
        put('/cmd_vel', messages.twist_stamped(t, v - [0.01, 0, 0]), t)
        put('/target_vel', messages.twist_stamped(t, v), t)
        put('/wrench', messages.wrench_stamped(t, [0.0, 0.0, 9.81]), t)
        w.write('/guidance/status', conversions.decision_status_cdr(
            t, k not in EMPTY_AT, math.inf, 10, 1, method, 1.5, 0.5), t)
        put('/vehicle/markers',
            conversions.vehicle_markers(t, r, v, v, [1.5, 0.0, 0.0], 0.5), t)
    w.close()
    return path


@pytest.fixture(scope='module')
def synthetic(tmp_path_factory):
    base = tmp_path_factory.mktemp('synthetic')
    return {m: write_synthetic_bag(str(base / f'run_{m}'), m) for m in ('ismc', 'avo')}


def test_metrics_of_a_synthetic_bag_match_the_known_answers(synthetic):
    m = run_metrics(read_run(synthetic['ismc']), 0.1)
    assert m['method'] == 'ismc' and m['steps'] == 200
    assert m['reached'] and m['time_to_target_s'] == pytest.approx(1.40)
    assert m['min_clearance_m'] == pytest.approx(-0.1, abs=1e-12)
    assert m['min_clearance_per_obstacle_m'] == {'obs_a': pytest.approx(-0.1, abs=1e-12)}
    assert m['collision_steps'] == 87
    assert m['collision_time_s'] == pytest.approx(0.87)
    assert m['max_penetration_m'] == pytest.approx(0.1, abs=1e-12)
    assert m['max_speed_mps'] == pytest.approx(1.6)
    assert m['time_above_v_max_s'] == pytest.approx(0.5)
    assert m['s_max_mps'] == pytest.approx(0.01) and m['s_rms_mps'] == pytest.approx(0.01)
    assert m['chattering_amplitude_mps'] == pytest.approx(0.01)
    assert m['control_effort_ns'] == pytest.approx(200 * 9.81 * 0.01)   # steps 0..199
    assert m['max_abs_u_n'] == pytest.approx([0.0, 0.0, 9.81])
    assert m['empty_set_decisions'] == len(EMPTY_AT)


def test_figures_have_the_papers_panels(synthetic, tmp_path):
    series = {m: read_run(b) for m, b in synthetic.items()}
    for method in ('ismc', 'avo'):
        path = tmp_path / f'{method}.png'
        fig = analysis.method_figure(series[method], str(path))
        assert len(fig.axes) == 5                      # (a)-(e) of Figure 3 / Figure 4
        assert all(ax.get_xlabel() and ax.get_ylabel() for ax in fig.axes)
        assert all(ax.get_legend() is not None for ax in fig.axes)
        assert path.stat().st_size > 10_000
    fig = analysis.comparison_figure(series, str(tmp_path / 'cmp.png'))
    assert len(fig.axes) == 2 and (tmp_path / 'cmp.png').stat().st_size > 10_000


def _line(ax, label):
    """(x, y) of the line of ``ax`` with ``label``."""
    line = next(ln for ln in ax.get_lines() if ln.get_label() == label)
    return np.asarray(line.get_xdata()), np.asarray(line.get_ydata())


def test_the_plotted_data_is_the_flight_of_the_bag(synthetic, tmp_path):
    """The panels' lines against the synthetic flight's known answers (write_synthetic_bag)."""
    series = read_run(synthetic['ismc'])
    fig = analysis.method_figure(series, str(tmp_path / 'ismc.png'))
    k = np.arange(201)
    t = k * 0.01
    speed = np.where((k >= 50) & (k < 100), 1.6, 1.0)
    # (a) the velocity components and the command vbar = v - (0.01, 0, 0), per step
    x, y = _line(fig.axes[0], '$v_x$')
    np.testing.assert_allclose(x, t, atol=1e-12)
    np.testing.assert_allclose(y, speed, atol=1e-12)
    x, y = _line(fig.axes[0], r'$\bar v_x$')
    np.testing.assert_allclose(y, speed[:len(y)] - 0.01, atol=1e-12)
    # (b) |s| = 0.01 throughout; (c) u = (0, 0, 9.81)
    _, y = _line(fig.axes[1], r'$\|s\|$')
    np.testing.assert_allclose(y, 0.01, atol=1e-12)
    _, y = _line(fig.axes[2], '$u_z$')
    np.testing.assert_allclose(y, 9.81, atol=1e-12)
    # (d) the speed; (e) the distance to obs_a, sqrt((x - 1)^2 + 0.81), under rho_AB = 1
    _, y = _line(fig.axes[3], r'$\|v\|$')
    np.testing.assert_allclose(y, speed, atol=1e-12)
    x, y = fig.axes[4].get_lines()[0].get_data()
    np.testing.assert_allclose(y, np.sqrt((0.01 * k - 1.0) ** 2 + 0.81), atol=1e-12)
    assert fig.axes[4].get_lines()[1].get_ydata()[0] == pytest.approx(1.0)      # rho_AB


def test_analyze_command_writes_metrics_figures_and_comparison(synthetic, tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'avo_ismc.cli.analyze', synthetic['ismc'],
                           synthetic['avo'], '--out', str(tmp_path)], env=repo_env(),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    for m in ('ismc', 'avo'):
        d = tmp_path / f'run_{m}'
        assert json.loads((d / 'metrics.json').read_text())['collision_steps'] == 87
        assert (d / 'figure.png').stat().st_size > 10_000
    table = (tmp_path / 'comparison.md').read_text()
    assert '| collision steps | 87 | 87 |' in table
    assert (tmp_path / 'comparison.png').is_file()
    assert 'chattering amplitude' in proc.stdout
    bad = subprocess.run([sys.executable, '-m', 'avo_ismc.cli.analyze', str(tmp_path / 'nope')],
                         env=repo_env(), capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and 'cannot analyse' in bad.stderr


def test_each_contact_of_a_bag_is_explained(synthetic, capsys):
    """The synthetic run's one contact: obs_a (static), steps 57..143, 100 mm deep."""
    from avo_ismc.bag.contacts import explain_contacts, main
    (contact,) = explain_contacts(synthetic['ismc'], window_s=0.5)
    assert contact['obstacle'] == 'obs_a' and contact['steps'] == 87
    assert contact['first_s'] == pytest.approx(0.57) and contact['last_s'] == pytest.approx(1.43)
    assert contact['depth_mm'] == pytest.approx(100.0, abs=1e-9)
    assert contact['switches'] == [] and not contact['switched_within_age']     # static
    assert contact['decisions_before'] == 51                      # 0.07 .. 0.57 s
    assert contact['largest_wrench_gap_s'] == pytest.approx(0.01)
    assert not contact['stall_beyond_timeout']
    assert contact['not_admissible_before'] == sum(7 <= k <= 57 for k in EMPTY_AT)
    assert main([synthetic['ismc']]) == 0
    out = capsys.readouterr().out
    assert 'obs_a: 87 steps in contact from 0.57 s, 100.00 mm deep' in out
    assert 'did not switch velocity' in out
