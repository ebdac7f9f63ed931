"""Layer 1: deadline counting, the summary's verdicts, and inputs brought to the decision time."""

import math

import numpy as np
import pytest

from avo_ismc.ros.inputs.deadlines import DeadlineMonitor, replay
from avo_ismc.ros.inputs.obstacle_input import ObstacleSet
from avo_ismc.ros.orchestration.report import deadline_lines

MS = 1_000_000


def test_gaps_count_as_late_periods_and_stale_outputs_as_missed():
    m = DeadlineMonitor(0.01)
    for t in (0, 10, 20, 50, 60):            # 30 ms between 20 and 50: two periods missed
        m.output(t * MS, (t - 2) * MS)
    m.output(70 * MS, 68 * MS, fresh=False)  # a safe stop: its period is missed too
    assert (m.outputs, m.late, m.stale, m.missed) == (6, 2, 1, 3)
    assert m.periods() == 8 and m.miss_fraction() == pytest.approx(3 / 8)
    assert m.rate_hz() == pytest.approx(5 / 0.07)
    assert m.latency_s() == pytest.approx(0.002) and m.last_latency_s() == pytest.approx(0.002)
    values = m.values()
    assert values['missed_periods'] == '3' and values['latency_ms_p99'] == '2.000'


def test_a_monitor_without_outputs_reports_nothing_yet():
    m = DeadlineMonitor(0.01)
    assert math.isnan(m.rate_hz()) and math.isnan(m.latency_s()) and m.miss_fraction() == 0.0
    assert m.silent(0)                       # the watchdogs act until the first output
    m.output(100 * MS)
    assert not m.silent(115 * MS) and m.silent(116 * MS)      # 1.5 periods
    assert not m.silent(125 * MS, periods=2.5) and m.silent(126 * MS, periods=2.5)
    with pytest.raises(ValueError):
        DeadlineMonitor(0.0)


def test_replay_counts_what_a_monitor_would_from_unordered_stamps():
    stamps = [30, 0, 10, 60, 40]                        # 20 and 50 missing
    figures = replay([t * MS for t in stamps], 0.01, fresh=[True, True, False, True, True],
                     latency_s=[0.001, 0.002, math.nan, 0.004, 0.003])
    assert figures['outputs'] == 5 and figures['late'] == 2 and figures['stale'] == 1
    assert figures['miss_pct'] == pytest.approx(100 * 3 / 7)
    assert figures['latency_ms_p99'] == pytest.approx(np.percentile([1, 2, 4, 3], 99))


def test_a_run_is_degraded_when_a_node_misses_more_than_one_percent():
    ok = replay([t * MS for t in range(0, 1000, 10)], 0.01)
    late = replay([t * MS for t in range(0, 1000, 10) if t not in (500, 510)], 0.01)
    lines = deadline_lines({'plant_simulator': ok, 'guidance': late})
    assert lines[0].startswith('  plant_simulator') and '0 of 100 periods missed' in lines[0]
    assert 'guidance' in lines[1] and '2 of 100 periods missed' in lines[1]
    assert lines[-1].startswith('  DEGRADED') and 'guidance (2.0 %, late outputs)' in lines[-1]
    assert not any('DEGRADED' in line for line in deadline_lines({'plant_simulator': ok}))


def test_obstacles_are_brought_to_the_decision_time_each_from_its_own_stamp():
    s = ObstacleSet(100 * MS, ('a', 'b'), np.array([[0.0, 0, 0], [1, 1, 1]]),
                    np.array([[1.0, 0, 0], [0, -2, 0]]), np.array([0.5, 0.5]),
                    np.array([90 * MS, 60 * MS]))
    assert s.age_s(100 * MS) == pytest.approx(0.04)     # the oldest obstacle
    moved = s.at(100 * MS)
    np.testing.assert_allclose(moved.position, [[0.01, 0, 0], [1, 1 - 0.08, 1]])
    np.testing.assert_array_equal(moved.stamps_ns, [100 * MS, 100 * MS])
    np.testing.assert_array_equal(moved.velocity, s.velocity)
    assert ObstacleSet.empty().age_s(5) == 0.0
