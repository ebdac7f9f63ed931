"""Layer 1: plant, filter and controllers against analytic facts."""

import numpy as np
import pytest

from avo_ismc.core.dynamics import (E3, Disturbance, hover_force,
                                    IntegralSlidingModeController, PlantState,
                                    ProportionalController, realtime_filter_step_s,
                                    VelocityFilter, filtered_position, plant_step,
                                    steps_with_forces, steps_with_held_force)
from avo_ismc.core.params import ControllerParams, DisturbanceParams, VehicleParams

VEHICLE = VehicleParams()


def test_plant_euler_step_is_newton_second_law():
    state = PlantState(0.0, np.array([1.0, 2.0, 3.0]), np.array([0.5, -0.5, 0.0]))
    u, d = np.array([0.1, 0.2, 9.0]), np.array([0.3, 0.0, -0.2])
    nxt = plant_step(state, u, d, 0.01, VehicleParams(mass_kg=2.0))
    np.testing.assert_allclose(nxt.r, state.r + 0.01 * state.v)
    np.testing.assert_allclose(nxt.v, state.v + 0.01 * (-9.81 * E3 + (u + d) / 2.0))
    assert nxt.t == pytest.approx(0.01)


def test_a_held_force_is_judged_stale_at_each_steps_own_time():
    """A late realtime tick integrates 30 steps at once: the 11 within 0.1 s of the stamp get it"""
    dt, timeout = 0.01, 0.1
    hover = VEHICLE.mass_kg * VEHICLE.gravity_mps2 * E3
    steps = np.arange(30) * 10_000_000 / 1e9                # 0, 0.01, ..., 0.29 s
    start = PlantState(0.0, np.array([0.0, 0.0, 5.0]), np.zeros(3))
    none = Disturbance(DisturbanceParams(kind='none'))
    state, fresh = steps_with_held_force(start, hover, 0.0, steps, timeout, none, dt, VEHICLE)
    assert fresh.tolist() == [True] * 11 + [False] * 19     # a step at exactly 0.1 s still has it
    # hover while fresh, then free fall: v_z = -g dt n_stale exactly (explicit Euler)
    assert state.v[2] == pytest.approx(-VEHICLE.gravity_mps2 * dt * 19, abs=1e-12)
    # all at once is the same as one step at a time, with a sinusoidal disturbance
    sin = Disturbance(DisturbanceParams())
    force = hover + np.array([0.3, -0.2, 0.1])
    together, _ = steps_with_held_force(start, force, 0.05, steps, timeout, sin, dt, VEHICLE)
    one_by_one = start
    for t in steps:
        one_by_one, _ = steps_with_held_force(one_by_one, force, 0.05, [t], timeout, sin, dt,
                                              VEHICLE)
    np.testing.assert_array_equal(together.r, one_by_one.r)
    np.testing.assert_array_equal(together.v, one_by_one.v)
    # a command that is fresh throughout is the plain Euler loop
    plain = start
    for t in steps:
        plain = plant_step(plain, force, sin(t), dt, VEHICLE)
    held, fresh = steps_with_held_force(start, force, 0.29, steps, timeout, sin, dt, VEHICLE)
    assert fresh.all()
    np.testing.assert_array_equal(held.v, plain.v)


def test_a_stale_force_is_the_hover_thrust_when_asked():
    """With the hover failsafe a vehicle whose command is stale coasts: v holds, under d only."""
    dt, timeout = 0.01, 0.1
    hover = hover_force(VEHICLE)
    np.testing.assert_array_equal(hover, VEHICLE.mass_kg * VEHICLE.gravity_mps2 * E3)
    climb = hover + np.array([0.5, 0.0, 1.0])              # 0.5 and 1 m/s^2 while fresh
    steps = np.arange(40) * 10_000_000 / 1e9                 # 0 .. 0.39 s
    start = PlantState(0.0, np.array([0.0, 0.0, 5.0]), np.array([0.3, 0.0, 0.0]))
    none = Disturbance(DisturbanceParams(kind='none'))
    state, fresh = steps_with_held_force(start, climb, 0.0, steps, timeout, none, dt, VEHICLE,
                                         stale_force=hover)
    assert fresh.tolist() == [True] * 11 + [False] * 29
    # 11 steps of the command, then 29 of nothing but the hover thrust: no acceleration
    np.testing.assert_allclose(state.v, [0.3 + 0.5 * 0.11, 0.0, 1.0 * 0.11], atol=1e-12)
    # the default stays zero force: the same steps fall at g
    fell, _ = steps_with_held_force(start, climb, 0.0, steps, timeout, none, dt, VEHICLE)
    assert fell.v[2] == pytest.approx(0.11 - VEHICLE.gravity_mps2 * 0.29, abs=1e-12)
    # under a disturbance the coasting vehicle takes d/m and nothing else
    sin = Disturbance(DisturbanceParams())
    held, _ = steps_with_held_force(start, climb, -1.0, steps, timeout, sin, dt, VEHICLE,
                                    stale_force=hover)
    expected = start
    for t in steps:
        expected = plant_step(expected, hover, sin(t), dt, VEHICLE)
    np.testing.assert_array_equal(held.v, expected.v)


def test_a_realtime_filter_step_after_a_stall_never_throws_vbar_past_the_target():
    """Explicit Euler of (8) over dt > delta overshoots; the realtime step is capped at delta/2."""
    delta = 0.2
    assert realtime_filter_step_s(0.01, delta) == 0.01       # a period: unchanged
    assert realtime_filter_step_s(1.5, delta) == pytest.approx(0.1)
    assert realtime_filter_step_s(-0.003, delta) == 0.0      # clock jitter
    assert realtime_filter_step_s(float('nan'), delta) == 0.0
    v_check = np.array([1.5, 0.0, 0.0])
    for stall in (0.01, 0.15, 0.3, 1.5, 10.0):
        for cap in (False, True):
            filt = VelocityFilter(delta, np.array([-1.5, 0.0, 0.0]))
            filt.output(v_check)
            filt.advance(realtime_filter_step_s(stall, delta) if cap else stall)
            overshoot = filt.v_bar[0] > v_check[0] + 1e-12
            # uncapped, a step longer than delta goes past vcheck (by 6 m/s after 1.5 s)
            assert overshoot == (not cap and stall > delta)
            if cap:
                assert -1.5 <= filt.v_bar[0] <= v_check[0]
                moved = (filt.v_bar[0] + 1.5) / 3.0
                assert moved == pytest.approx(min(stall, delta / 2) / delta)


def test_disturbance_models():
    sin = Disturbance(DisturbanceParams())
    np.testing.assert_allclose(sin(2.0), np.array([0.6, -0.6, 0.6]) * np.sin(0.4))
    const = Disturbance(DisturbanceParams(kind='constant', amplitude_n=(0.1, 0.2, 0.3)))
    np.testing.assert_allclose(const(7.0), [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(Disturbance(DisturbanceParams(kind='none'))(1.0), 0.0)
    np.testing.assert_allclose(DisturbanceParams().d_max_n, [0.6, 0.6, 0.6])
    with pytest.raises(ValueError, match='disturbance.kind'):
        DisturbanceParams(kind='gust')


def test_eq9_closed_form_matches_integrated_trajectory():
    """Eq. (9) against a fine Euler integration of the filter (8) with r' = vbar."""
    rng = np.random.default_rng(1)
    delta, dt, horizon = 0.2, 1e-5, 2.0
    for _ in range(3):
        r0, v_check, v_bar0 = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        filt = VelocityFilter(delta, v_bar0)
        r = r0.copy()
        n = int(round(horizon / dt))
        samples = {}
        for k in range(1, n + 1):
            v_bar, _ = filt.output(v_check)
            filt.advance(dt)
            r = r + dt * v_bar
            if k % 20000 == 0:
                samples[k * dt] = r.copy()
        ts = np.array(sorted(samples))
        expected = filtered_position(ts, r0, v_check, v_bar0, delta)
        got = np.array([samples[t] for t in ts])
        # Euler's global error is O(dt): about dt * |vcheck - vbar0| here
        np.testing.assert_allclose(got, expected, atol=5 * dt * np.linalg.norm(v_check - v_bar0))


def test_ismc_keeps_s_in_the_discrete_sliding_band_under_disturbance():
    """Each |s_i| <= dt (K_ii + d_max,i) / m at every step, for a switching target velocity."""
    dt, m = 0.01, 1.3
    vehicle = VehicleParams(mass_kg=m)
    gains = ControllerParams(k_gain_n=(1.0, 1.2, 0.9))
    dist = DisturbanceParams(amplitude_n=(0.6, -0.6, 0.6), angular_frequency_radps=0.7)
    ctrl = IntegralSlidingModeController(vehicle, gains, dist.d_max_n)
    disturbance = Disturbance(dist)
    rng = np.random.default_rng(5)
    state = PlantState(0.0, np.zeros(3), np.array([0.2, 0.0, -0.1]))
    filt = VelocityFilter(0.2, state.v)
    band = dt * (np.asarray(gains.k_gain_n) + dist.d_max_n) / m
    v_check = np.zeros(3)
    worst = np.zeros(3)
    for k in range(3000):
        if k % 150 == 0:
            v_check = rng.uniform(-1.5, 1.5, size=3)
        v_bar, v_bar_dot = filt.output(v_check)
        s = state.v - v_bar
        assert np.all(np.abs(s) <= band + 1e-12), (k, s, band)
        worst = np.maximum(worst, np.abs(s))
        u = ctrl.force(state.v, v_bar, v_bar_dot)
        filt.advance(dt)
        state = plant_step(state, u, disturbance(k * dt), dt, vehicle)
    # the band is reached (the bound is tight), so the test can fail
    assert np.all(worst > 0.5 * band)


def test_ismc_requires_gain_above_disturbance_bound():
    with pytest.raises(ValueError, match=r'K\[1\]=0.5 <= d_max\[1\]=0.6'):
        IntegralSlidingModeController(VEHICLE, ControllerParams(k_gain_n=(1.0, 0.5, 1.0)),
                                      [0.6, 0.6, 0.6])
    with pytest.raises(ValueError, match='K'):
        IntegralSlidingModeController(VEHICLE, ControllerParams(), [1.0, 0.0, 0.0])


def test_ismc_force_at_zero_error_is_feedforward():
    ctrl = IntegralSlidingModeController(VEHICLE, ControllerParams(), [0.6] * 3)
    u = ctrl.force(np.ones(3), np.ones(3), np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(u, [0.1, 0.2, 9.81 + 0.3])


def test_baseline_steady_state_error_is_delta_d_over_m():
    """Proportional law with a constant disturbance: v - vcheck -> delta d / m."""
    dt, delta, m = 0.01, 0.2, 1.0
    d = np.array([0.6, -0.6, 0.6])
    ctrl = ProportionalController(VEHICLE, delta)
    state = PlantState(0.0, np.zeros(3), np.zeros(3))
    v_check = np.array([1.0, 0.5, -0.2])
    for _ in range(1000):
        u = ctrl.force(state.v, v_check)
        state = plant_step(state, u, d, dt, VEHICLE)
    np.testing.assert_allclose(state.v - v_check, delta * d / m, atol=1e-9)
    assert np.linalg.norm(state.v - v_check) == pytest.approx(0.2078, abs=1e-3)


def test_filter_starts_at_vehicle_velocity_and_stays_in_the_speed_ball():
    v0 = np.array([0.3, -0.2, 0.1])
    filt = VelocityFilter(0.2, v0)
    v_bar, v_bar_dot = filt.output(np.array([1.5, 0.0, 0.0]))
    np.testing.assert_array_equal(v_bar, v0)
    np.testing.assert_allclose(v_bar_dot, (np.array([1.5, 0, 0]) - v0) / 0.2)
    for _ in range(500):
        v_bar, _ = filt.output(np.array([1.5, 0.0, 0.0]))
        filt.advance(0.01)
        assert np.linalg.norm(v_bar) <= 1.5 + 1e-12


def test_a_catch_up_gives_each_step_the_force_of_its_own_time():
    """
    After a stall, three wrenches queued at 0.0, 0.025 and 0.05 s; ten steps of 0.01 s at once.
    Steps 0-1 take the first, 3-4 the second, 5-9 the third, and step 2 (0.02-0.03 s) the first
    for its first half and the second for its other half (a force applies from its stamp on, the
    step at 0.05 s included): exactly the loop that takes each wrench when its time comes, not
    the newest one for all. A force older than the timeout at a step's start gives that step zero
    force.
    """
    dt, timeout = 0.01, 0.1
    sin = Disturbance(DisturbanceParams())
    hover = VEHICLE.mass_kg * VEHICLE.gravity_mps2 * E3
    forces = [hover + [0.5, 0, 0], hover + [0, -0.4, 0], hover + [0.1, 0.2, -0.3]]
    stamps = [0.0, 0.025, 0.05]
    steps = np.arange(10) * 10_000_000 / 1e9
    start = PlantState(0.0, np.array([0.0, 0.0, 5.0]), np.array([0.2, 0.0, 0.0]))
    state, fresh, index = steps_with_forces(start, stamps, forces, steps, timeout, sin, dt,
                                            VEHICLE)
    assert index.tolist() == [0, 0, 0, 1, 1, 2, 2, 2, 2, 2] and fresh.all()
    expected = start
    shared = (np.asarray(forces[0]) + forces[1]) / 2
    for t, i in zip(steps, [0, 0, 0, 1, 1, 2, 2, 2, 2, 2]):
        force = shared if t == steps[2] else np.asarray(forces[i])
        expected = plant_step(expected, force, sin(t), dt, VEHICLE)
    np.testing.assert_allclose(state.r, expected.r, rtol=0, atol=1e-12)
    np.testing.assert_allclose(state.v, expected.v, rtol=0, atol=1e-12)
    newest_only, _ = steps_with_held_force(start, forces[-1], stamps[-1], steps, timeout, sin,
                                           dt, VEHICLE)
    assert not np.array_equal(newest_only.v, state.v)       # what the plant used to do
    # the steps before every stamp take the first force; a stale one gives zero force
    late = np.arange(10) * 0.03 - 0.02                       # -0.02 .. 0.25 s
    _, fresh, index = steps_with_forces(start, stamps, forces, late, timeout, sin, dt, VEHICLE)
    assert index.tolist() == [0, 0, 1, 2, 2, 2, 2, 2, 2, 2]
    assert fresh.tolist() == [True] * 6 + [False] * 4      # 0.16 s is 0.11 s after 0.05 s
    with pytest.raises(ValueError, match='increasing'):
        steps_with_forces(start, [0.05, 0.0], forces[:2], steps, timeout, sin, dt, VEHICLE)


def test_a_command_within_a_step_applies_from_its_stamp():
    """
    The velocity change of a step is that of the piecewise-constant force, exactly: a command
    stamped 3 ms into a step of 10 ms acts for 7 ms of it, not from the next step on (which
    lengthened every hold of a realtime controller by up to a step). A command that comes while
    the previous one is stale acts from its stamp too; before it, the stale force.
    """
    dt, timeout, m = 0.01, 0.1, 2.0
    vehicle = VehicleParams(mass_kg=m)
    none = Disturbance(DisturbanceParams(kind='none'))
    hover = hover_force(vehicle)
    push = hover + [1.0, -2.0, 0.5]
    start = PlantState(0.0, np.zeros(3), np.zeros(3))
    steps = np.arange(3) * dt                                   # 0, 0.01, 0.02 s
    state, fresh, index = steps_with_forces(start, [0.0, 0.013], [hover, push], steps, timeout,
                                            none, dt, vehicle)
    assert fresh.all() and index.tolist() == [0, 0, 1]
    np.testing.assert_allclose(state.v, (0.03 - 0.013) * (push - hover) / m, atol=1e-12)
    # the position is explicit Euler's: the velocity at each step's start, 0, 0 and 7 ms of push
    np.testing.assert_allclose(state.r, dt * 0.007 * (push - hover) / m, atol=1e-12)
    # stale from 0.1 s on: the step at 0.2 s falls freely for 5 ms, then takes the push
    state, fresh, _ = steps_with_forces(start, [0.0, 0.205], [hover, push], [0.2], timeout,
                                        none, dt, vehicle)
    assert not fresh[0]
    expected = (0.005 * (np.zeros(3) - hover) + 0.005 * (push - hover)) / m
    np.testing.assert_allclose(state.v, expected, atol=1e-12)
