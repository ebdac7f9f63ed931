"""The guidance benchmark runs, and its quick run makes no unsafe pick (no timing asserted)."""

import json
import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KEYS = ('decision_ms_median_45', 'decision_ms_p99_45', 'decision_ms_median_200',
        'decision_ms_median_1000', 'suboptimality_median_mps', 'suboptimality_max_mps',
        'unsafe_picks', 'peak_mib_1000', 'rtf_lockstep', 'step_over_pingpong')


@pytest.mark.slow
def test_guidance_benchmark_quick_run():
    proc = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'guidance.py'),
                           '--quick'], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(KEYS) <= set(figures)
    assert figures['unsafe_picks'] == 0
    assert figures['unsafe_picks_200'] == 0 and figures['unsafe_picks_1000'] == 0
    assert figures['fallbacks_missed'] == 0
    for key in KEYS:
        assert figures[key] is not None and figures[key] == figures[key], key   # not NaN
        assert figures[key] >= 0 or key.startswith('suboptimality'), (key, figures[key])


REALTIME_KEYS = ('decision_hz_45', 'miss_pct_45', 'latency_ms_p99_45', 'collision_steps_45',
                 'max_speed_mps_45', 'decision_hz_300', 'rtf_lockstep_45', 'rtf_lockstep_1000',
                 'step_over_pingpong_45', 'cpu_per_step_ms_45', 'cpu_per_step_ms_1000')


@pytest.mark.slow
def test_realtime_benchmark_quick_run():
    """It runs, reports every figure, and nothing collided in lockstep (no timing asserted)."""
    proc = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'realtime.py'),
                           '--quick'], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(REALTIME_KEYS) <= set(figures)
    # lockstep is exact: the method's guarantee holds there whatever the machine's load
    assert figures['collision_steps_lockstep_45'] == 0
    assert figures['collision_steps_lockstep_1000'] == 0
    for n in (45, 1000):
        cpu = figures[f'cpu_per_step_ms_{n}']
        assert set(cpu) == {'plant_simulator', 'obstacle_publisher', 'guidance',
                            'velocity_controller', 'recorder'} and min(cpu.values()) > 0
    assert figures['decision_hz_45'] > 0 and figures['step_over_pingpong_45'] > 0


@pytest.mark.slow
def test_campaign_benchmark_quick_run():
    """It runs the three engines, reports every figure, and they agree (no timing asserted)."""
    proc = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'campaign.py'),
                           '--quick'], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    assert figures['same_rows'] is True and figures['cases'] == 4
    for key in ('cases_per_minute_1', 'cases_per_minute_2', 'cases_per_minute_pool_2',
                'speedup_2_over_1', 'dask_over_pool_2', 'hours_1000_seeds_2_workers'):
        assert figures[key] > 0, key
