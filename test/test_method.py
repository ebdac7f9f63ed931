"""Layer 1: the method objects: one place for what differs between ismc and the baseline."""

import numpy as np
import pytest

from avo_ismc.core.dynamics import E3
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
    cmd = ismc.command(r, v, TARGET, *FAR, 0.01)
    # free space: vcheck = v^p = (1.5, 0, 0); the filter starts at vbar(0) = v(0)
    np.testing.assert_allclose(cmd.v_check, [1.5, 0, 0])
    np.testing.assert_allclose(cmd.v_bar, v)
    np.testing.assert_allclose(cmd.v_bar_dot, (cmd.v_check - v) / 0.2)
    np.testing.assert_allclose(ismc.filter.v_bar, v + 0.01 * cmd.v_bar_dot)   # advanced by dt
    baseline = _commander(AVO)
    cmd = baseline.command(r, v, TARGET, *FAR, 0.01)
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
    cmd = c.command(np.zeros(3), np.zeros(3), TARGET, *FAR, 0.01)
    assert not cmd.finite
    for vec in (cmd.v_check, cmd.v_bar, cmd.v_bar_dot):
        np.testing.assert_array_equal(vec, 0.0)
    np.testing.assert_array_equal(c.filter.v_bar, 0.0)
    assert c.command(np.zeros(3), np.zeros(3), TARGET, *FAR, 0.01).finite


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
