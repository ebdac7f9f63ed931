"""Layer 1: the method objects: one place for what differs between ismc and the baseline."""

import numpy as np
import pytest

from avo_ismc.core.avo.decision import Obstacles
from avo_ismc.core.dynamics import E3, plant_step, PlantState
from avo_ismc.core.method import AVO, get_method, ISMC, METHOD_NAMES
from avo_ismc.core.params import ControllerParams, GuidanceParams, VehicleParams

FAR = (np.array([[100.0, 100.0, 100.0]]), np.zeros((1, 3)), np.array([0.5]))
TARGET = np.array([22.0, 0.0, 5.0])


def _commander(method, v0=(0.3, 0.0, 0.0)):
    c = method.commander(GuidanceParams(), 0.5)
    c.start(np.array(v0))
    return c


def test_the_two_methods_by_name():
    assert METHOD_NAMES == ('ismc', 'avo')
    assert get_method('ismc') is ISMC and ISMC.filtered and not AVO.filtered
    with pytest.raises(ValueError, match='method must be one of'):
        get_method('pid')


def test_ismc_filters_the_decision_and_the_baseline_commands_it_directly():
    r, v = np.array([0.0, 0.0, 5.0]), np.array([0.3, 0.0, 0.0])
    ismc = _commander(ISMC)
    cmd = ismc.command(r, v, TARGET, Obstacles(*FAR), 0.01)
    # free space: vcheck = v^p = (1.5, 0, 0); the filter starts at vbar(0) = v(0)
    np.testing.assert_allclose(cmd.v_check, [1.5, 0, 0])
    np.testing.assert_allclose(cmd.v_bar, v)
    np.testing.assert_allclose(cmd.v_bar_dot, (cmd.v_check - v) / 0.2)
    np.testing.assert_allclose(ismc.filter.v_bar, v + 0.01 * cmd.v_bar_dot)   # advanced by dt
    baseline = _commander(AVO)
    cmd = baseline.command(r, v, TARGET, Obstacles(*FAR), 0.01)
    np.testing.assert_allclose(cmd.v_bar, cmd.v_check)
    np.testing.assert_array_equal(cmd.v_bar_dot, 0.0)


def test_the_reference_velocity_is_the_filter_state_or_the_measured_velocity():
    v = np.array([0.1, 0.2, 0.3])
    assert np.array_equal(_commander(ISMC, v0=(1.0, 0, 0)).reference_velocity(v), [1.0, 0, 0])
    assert np.array_equal(_commander(AVO, v0=(1.0, 0, 0)).reference_velocity(v), v)


def test_a_safe_stop_commands_zero_through_the_filter():
    c = _commander(ISMC, v0=(1.0, 0.0, 0.0))
    cmd = c.safe_stop(np.array([1.0, 0.0, 0.0]), 0.01)
    assert cmd.decision is None
    np.testing.assert_array_equal(cmd.v_check, 0.0)
    np.testing.assert_allclose(cmd.v_bar_dot, [-1.0 / 0.2, 0, 0])


def test_a_non_finite_command_becomes_zero_velocity_and_restarts_the_filter():
    c = _commander(ISMC)
    c.filter.v_bar = np.array([np.nan, 0.0, 0.0])     # a corrupted filter state
    cmd = c.command(np.zeros(3), np.zeros(3), TARGET, Obstacles(*FAR), 0.01)
    assert not cmd.finite
    for vec in (cmd.v_check, cmd.v_bar, cmd.v_bar_dot):
        np.testing.assert_array_equal(vec, 0.0)
    np.testing.assert_array_equal(c.filter.v_bar, 0.0)
    assert c.command(np.zeros(3), np.zeros(3), TARGET, Obstacles(*FAR), 0.01).finite


def _controller(method, limit=(0.0, 0.0, 0.0)):
    return method.controller(VehicleParams(), ControllerParams(), (0.6, 0.6, 0.6), 0.2, limit)


def test_the_laws_of_the_two_methods():
    v, v_bar, v_bar_dot = np.array([0.1, 0, 0]), np.array([0.0, 0.2, 0]), np.array([1.0, 0, 0])
    u = _controller(ISMC).force(v, v_bar, v_bar_dot)
    np.testing.assert_allclose(u.u, 9.81 * E3 + v_bar_dot - np.sign(v - v_bar))
    u = _controller(AVO).force(v, v_bar, v_bar_dot)
    np.testing.assert_allclose(u.u, 9.81 * E3 + (v_bar - v) / 0.2)      # no feed-forward
    with pytest.raises(ValueError, match='K\\*1 > d_max'):
        ISMC.controller(VehicleParams(), ControllerParams(), (1.0, 0.6, 0.6), 0.2)


def test_the_actuator_bound_clips_and_says_so():
    c = _controller(AVO, limit=(1.0, 0.0, 11.0))
    f = c.force(np.zeros(3), np.array([1.0, -1.0, 1.0]), np.zeros(3))
    np.testing.assert_allclose(f.u, [1.0, -5.0, 11.0])     # y has no bound
    assert f.saturated and f.finite
    assert not c.force(np.zeros(3), np.zeros(3), np.zeros(3)).saturated
    with pytest.raises(ValueError, match='hover'):
        _controller(AVO, limit=(1.0, 1.0, 9.0))


def test_a_non_finite_force_becomes_the_hover_thrust():
    c = _controller(ISMC)
    f = c.force(np.zeros(3), np.zeros(3), np.array([np.inf, 0.0, 0.0]))
    assert not f.finite
    np.testing.assert_allclose(f.u, [0.0, 0.0, 9.81])
    np.testing.assert_allclose(c.hover().u, [0.0, 0.0, 9.81])


def test_the_filter_restarts_at_the_measured_velocity_only_when_tracking_is_lost():
    c = _commander(ISMC, v0=(1.0, 0.0, 0.0))
    c.filter.v_bar_dot = np.array([5.0, 0.0, 0.0])
    # within the tolerance: vbar is kept
    error, restarted = c.resync([1.03, 0.0, 0.0], 0.0, 0.05)
    assert not restarted and error == pytest.approx(0.03)
    np.testing.assert_array_equal(c.filter.v_bar, [1.0, 0.0, 0.0])
    # vbar is compared at the measurement's time: 20 ms ago it was 1.0 - 0.02 * 5 = 0.9
    error, restarted = c.resync([0.9, 0.0, 0.0], 0.02, 0.05)
    assert not restarted and error == pytest.approx(0.0, abs=1e-12)
    # beyond it (a stall left the vehicle 0.8 m/s off): vbar(t0) = v(t0) again, at rest
    error, restarted = c.resync([0.2, 0.0, -0.1], 0.0, 0.05)
    assert restarted and error == pytest.approx(0.8)
    np.testing.assert_array_equal(c.filter.v_bar, [0.2, 0.0, -0.1])
    np.testing.assert_array_equal(c.filter.v_bar_dot, 0.0)
    # tolerance 0 never restarts; the baseline plans from the measured velocity anyway
    assert c.resync([5.0, 0.0, 0.0], 0.0, 0.0) == (pytest.approx(4.8), False)
    assert _commander(AVO).resync([5.0, 0.0, 0.0], 0.0, 0.05) == (0.0, False)


def test_a_lost_track_leaves_the_planned_path_until_the_filter_restarts():
    """
    Rollout: the sliding mode brings s = v - vbar back at K/m only; restarted, no deviation.

    After a stall the vehicle is 1 m/s off vbar. Kept, the vehicle leaves the path the filter
    plans by about s^2 / (2 K / m) = 0.5 m (K = 1 N, m = 1 kg, no disturbance); restarted at the
    measured velocity, it follows the new plan within the sliding band.
    """
    vehicle, dt = VehicleParams(), 0.01
    law = _controller(ISMC)
    v_check = np.array([1.5, 0.0, 0.0])

    def deviation(restart):
        c = _commander(ISMC, v0=(0.0, 0.0, 0.0))
        state = PlantState(0.0, np.zeros(3), np.array([-1.0, 0.0, 0.0]))
        if restart:
            assert c.resync(state.v, 0.0, 0.05)[1]
        planned, worst = np.zeros(3), 0.0
        for _ in range(400):
            v_bar, v_bar_dot = c.filter.output(v_check)
            c.filter.advance(dt)
            state = plant_step(state, law.force(state.v, v_bar, v_bar_dot).u, np.zeros(3), dt,
                               vehicle)
            planned = planned + dt * v_bar
            worst = max(worst, float(np.linalg.norm(state.r - planned)))
        return worst

    assert deviation(restart=False) > 0.4
    assert deviation(restart=True) < 0.02
