"""The benchmarks run: each quick run reports its figures, and what must hold does (no timing)."""

import json
import math
import os
import subprocess
import sys

import pytest


REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KEYS = ('decision_ms_median_45', 'decision_ms_p99_45', 'decision_ms_median_200',
        'decision_ms_median_1000', 'suboptimality_median_mps', 'suboptimality_max_mps',
        'unsafe_picks', 'peak_mib_1000')
#: the figures of guidance.py's lockstep DDS run, None with --no-dds
DDS_KEYS = ('rtf_lockstep', 'step_over_pingpong')


def quick_run(script, timeout, *args):
    """Run ``benchmarks/<script> --quick [args]``; return the JSON object of its last line."""
    proc = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', script), '--quick',
                           *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_guidance_benchmark_quick_run():
    # without its lockstep DDS run: test_realtime_benchmark_quick_run runs that end to end
    figures = quick_run('guidance.py', 900, '--no-dds')
    assert set(KEYS) <= set(figures)
    assert [figures[key] for key in DDS_KEYS] == [None, None]
    assert figures['kernel'] == 'compiled'
    for n in (45, 200, 1000):
        # the two kernels decide alike, bit for bit, at every state (docs/kernel.md)
        assert figures[f'kernels_agree_{n}'] == 1.0, n
    assert figures['unsafe_picks'] == 0
    assert figures['unsafe_picks_200'] == 0 and figures['unsafe_picks_1000'] == 0
    assert figures['fallbacks_missed'] == 0
    for key in KEYS:
        assert figures[key] is not None and figures[key] == figures[key], key   # not NaN
        assert figures[key] >= 0 or key.startswith('suboptimality'), (key, figures[key])


REALTIME_KEYS = ('decision_hz_45', 'miss_pct_45', 'latency_ms_p99_45', 'collision_steps_45',
                 'max_speed_mps_45', 'rtf_lockstep_45', 'rtf_lockstep_1000',
                 'step_over_pingpong_45', 'cpu_per_step_ms_45', 'cpu_per_step_ms_1000',
                 'obstacles_late_pct_45', 'min_clearance_mm_45')


@pytest.mark.slow
def test_realtime_benchmark_quick_run():
    """It runs, reports every figure, and nothing collided in lockstep (no timing asserted)."""
    figures = quick_run('realtime.py', timeout=900)
    assert set(REALTIME_KEYS) <= set(figures)
    # lockstep is exact: the method's guarantee holds there whatever the machine's load
    assert figures['collision_steps_lockstep_45'] == 0
    assert figures['collision_steps_lockstep_1000'] == 0
    for n in (45, 1000):
        cpu = figures[f'cpu_per_step_ms_{n}']
        # every node of the run by its full name, the stepper too, and the recorder
        assert set(cpu) == {'/plant_simulator', '/obstacle_publisher', '/guidance',
                            '/velocity_controller', '/lockstep_stepper', 'recorder'} and \
            min(cpu.values()) > 0
    assert figures['decision_hz_45'] > 0 and figures['step_over_pingpong_45'] > 0
    # one realtime run per scene by default, each reported
    for key in ('collision_steps_45', 'min_clearance_mm_45', 'obstacles_late_pct_45'):
        assert len(figures[key]) == 1, key


@pytest.mark.slow
def test_campaign_benchmark_quick_run():
    """It runs the three engines, reports every figure, and they agree (no timing asserted)."""
    figures = quick_run('campaign.py', timeout=600)
    assert figures['same_rows'] is True and figures['cases'] == 4
    assert figures['kernels_same_rows'] is True
    engines = ('1', '2', 'pool_2', 'numpy', 'compiled')
    rate = {k: figures[f'cases_per_minute_{k}'] for k in engines}
    assert all(math.isfinite(v) and v > 0 for v in rate.values()), rate


@pytest.mark.slow
def test_fleet_benchmark_quick_run():
    """The swaps of 2 and 4 vehicles: every figure, no contact, all arrive (no timing)."""
    figures = quick_run('fleet.py', timeout=600)
    assert set(figures['cases']) == {'antipodal_2', 'antipodal_4', 'kernels_4'}
    kernels = figures['cases'].pop('kernels_4')
    # the same swap with both decision kernels
    assert kernels['same_steps'] and kernels['max_position_difference_m'] <= 1e-9
    for name, case in figures['cases'].items():
        assert case['contact_steps'] == 0 and case['late'] == [], name
        assert case['min_pair_clearance_mm'] > 0.0, name
        assert case['max_speed_mps'] <= case['speed_bound_mps'], name
    assert figures['targets']['zero_contact'] and figures['targets']['all_arrive']


@pytest.mark.slow
def test_host_costs_benchmark_quick_run():
    """Every figure of the host's costs comes out, finite and positive (no timing asserted)."""
    figures = quick_run('host_costs.py', 300)
    keys = ('sleep_wake_us', 'thread_wake_us', 'timers_pct_0', 'timers_pct_1', 'timers_pct_3',
            'take_us_3', 'publish_us_0', 'publish_us_3')
    assert set(keys) <= set(figures) and figures['profile'] == 'vehicle'
    for key in keys:
        assert math.isfinite(figures[key]), key
        assert figures[key] > 0 or key in ('timers_pct_0', 'publish_us_0'), (key, figures[key])


@pytest.mark.slow
def test_analyze_memory_benchmark_quick_run():
    """Both bags are analysed, and the longer one within the issue's 300 MB (no timing)."""
    figures = quick_run('analyze_memory.py', 300)
    assert figures['obstacles'] == 200
    for name in ('0_166667min', '1min'):
        assert figures[f'bag_mb_{name}'] > 0 and figures[f's_per_mb_{name}'] > 0, name
    # a minute of 200 obstacles at 100 Hz is six times the rows of the short bag, and the
    # obstacles are reduced while they stream by: the memory of the rows only
    assert figures['bag_mb_1min'] > 5 * figures['bag_mb_0_166667min']
    assert figures['peak_mb_1min'] < 300


@pytest.mark.slow
def test_anchors_benchmark_quick_run():
    """The anchors' scenes, small: every figure, no contact in process (no timing asserted)."""
    figures = quick_run('anchors.py', 600)
    cases = figures['cases']
    for name in ('sphere_disturbance', 'swap_12'):
        case = cases[name]
        # in process every vehicle decides from exact states: the guarantee holds
        assert case['contact_steps'] == 0 and case['min_pair_clearance_mm'] > 0.0, name
        assert case['max_speed_mps'] <= case['speed_bound_mps'], name
        assert case['simulated_s'] > 0.0 and case['rtf'] > 0.0, name
    # the quick sphere: 27 vehicles through the centre of a 12 m sphere, every one arrives
    assert cases['sphere_disturbance']['vehicles'] == 27
    assert cases['sphere_disturbance']['all_arrived']
    assert cases['sphere_disturbance']['arrival_s'] <= 30.0
    assert cases['swap_12']['vehicles'] == 12
    assert 'sphere812_arrival_s' not in figures          # only the 812 report those
    sweep = figures['delay_sweep_collision_free_pct']
    assert set(sweep) == {'0', '100'}
    for delay in (0, 100):
        case = cases[f'delay_{delay}ms']
        assert case['runs'] == 1 and case['all_arrived_runs'] == 1, delay
        assert sweep[str(delay)] == 100.0 and case['min_pair_clearance_mm'] > 0.0, delay
    assert cases['delay_0ms']['arrival_over_zero_delay'] == 1.0
    assert figures['targets']['delay_sweep_100_pct'] is True
