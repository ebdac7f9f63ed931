"""
Layer 1: property tests of the core with hypothesis (derandomised, so every run is the same).

Random states, obstacles and disturbances never give a NaN command; the chosen vcheck always
satisfies |vcheck| <= v_max; when the decision is admissible, vcheck is outside every AVO, by an
independent check on a fine time grid of eq. (9). The guidance properties hold for both
decision kernels (numpy and compiled).
"""

import math

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

from avo_ismc.core.dynamics import (Disturbance, filtered_position,
                                    IntegralSlidingModeController, PlantState, plant_step,
                                    ProportionalController, VelocityFilter)
from avo_ismc.core.guidance import AvoGuidance, Obstacles
from avo_ismc.core.params import (ControllerParams, DisturbanceParams, GuidanceParams,
                                  KERNELS, VehicleParams)

SETTINGS = settings(max_examples=80, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])
TAU = 5.0
GRID = np.concatenate([np.arange(0.0, 2.0, 2e-4), np.arange(2.0, TAU, 1e-3), [TAU]])[1:]
# the sampled minimum of |p(s)| exceeds the true one by at most (spacing/2)^2/2 (|p''| +
# |p'|^2/|p|) <= 1e-6 m here; the test's own inflation makes picks clear by more than that
GRID_TOL_M = 1e-6

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite).map(np.array)


@st.composite
def scenes(draw):
    n = draw(st.integers(0, 10))
    pos = np.array([draw(vec) for _ in range(n)]).reshape(-1, 3) * 6.0
    vel = np.array([draw(vec) for _ in range(n)]).reshape(-1, 3) * 1.2
    radius = np.array([draw(st.floats(0.1, 1.0)) for _ in range(n)])
    r = draw(vec) * 2.0
    v_ref0 = draw(vec) * 1.5 / math.sqrt(3)
    target = draw(vec) * 20.0
    minimizer = draw(st.sampled_from(['refined', 'uniform']))
    return r, v_ref0, target, pos, vel, radius, minimizer


def _exact_clearance(v, r, v_ref0, pos, vel, radius, rho_a, delta):
    """min over obstacles and the grid of |r_A(s) - r_B(s)| - rho_AB, r_A by eq. (9)."""
    r_a = filtered_position(GRID, r, v, v_ref0, delta)                 # (S, 3)
    r_b = pos[:, None, :] + GRID[None, :, None] * vel[:, None, :]     # (M, S, 3)
    return (np.linalg.norm(r_a[None] - r_b, axis=2).min(axis=1)
            - (radius + rho_a)).min(initial=np.inf)


@pytest.mark.parametrize('kernel', KERNELS)
@SETTINGS
@given(scene=scenes())
def test_decisions_are_finite_bounded_and_outside_every_avo(kernel, scene):
    r, v_ref0, target, pos, vel, radius, minimizer = scene
    params = GuidanceParams(tau_s=TAU, minimizer=minimizer, n_samples=200, kernel=kernel)
    guide = AvoGuidance(params, 0.5)
    assert guide.kernel == kernel
    dec = guide.decide(r, v_ref0, target, Obstacles(pos, vel, radius))
    assert np.all(np.isfinite(dec.v_check)) and np.all(np.isfinite(dec.v_pref))
    assert np.linalg.norm(dec.v_check) <= params.v_max_mps * (1 + 1e-12)
    if dec.admissible:
        clearance = _exact_clearance(dec.v_check, r, v_ref0, pos, vel, radius, 0.5,
                                     params.delta_s)
        assert clearance >= -GRID_TOL_M, clearance
    else:
        assert math.isfinite(dec.predicted_clearance_m)
    # a second decision warm-starts from the first and keeps the same guarantees
    again = guide.decide(r, v_ref0, target, Obstacles(pos, vel, radius))
    assert np.linalg.norm(again.v_check) <= params.v_max_mps * (1 + 1e-12)


@SETTINGS
@given(vec, vec, vec, st.floats(0.61, 5.0), st.floats(0.0, 100.0))
def test_sliding_mode_force_is_finite_and_equals_eq_6(v, v_bar, v_bar_dot, k, t):
    vehicle = VehicleParams()
    d_max = np.array([0.6, 0.6, 0.6])
    ctrl = IntegralSlidingModeController(vehicle, ControllerParams(k_gain_n=(k, k, k)), d_max)
    u = ctrl.force(v * 10, v_bar * 10, v_bar_dot * 10)
    assert np.all(np.isfinite(u))
    s = v * 10 - v_bar * 10
    expected = vehicle.mass_kg * (np.array([0, 0, vehicle.gravity_mps2]) + v_bar_dot * 10) \
        - k * np.sign(s)
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-12)
    # the plant stays finite under that force and the disturbance
    d = Disturbance(DisturbanceParams())(t)
    state = plant_step(PlantState(0.0, v, v), u, d, 0.01, vehicle)
    assert np.all(np.isfinite(state.r)) and np.all(np.isfinite(state.v))


@SETTINGS
@given(vec, vec, st.floats(0.01, 2.0))
def test_filter_and_baseline_law_are_finite(v, v_check, delta):
    filt = VelocityFilter(delta, v)
    for _ in range(5):
        v_bar, v_bar_dot = filt.output(v_check * 1.5)
        filt.advance(0.01)
        assert np.all(np.isfinite(v_bar)) and np.all(np.isfinite(v_bar_dot))
    u = ProportionalController(VehicleParams(), delta).force(v, v_check)
    assert np.all(np.isfinite(u))


@st.composite
def scenes_around_the_prune_radius(draw):
    """Obstacles from well inside to a little beyond the distance where they are pruned."""
    v_ref0 = draw(vec) * 1.5 / math.sqrt(3)
    n = draw(st.integers(2, 8))
    direction = np.array([draw(vec) + 1e-3 for _ in range(n)]).reshape(-1, 3)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    speed = np.array([draw(st.floats(0.0, 1.0)) for _ in range(n)])
    heading = np.array([draw(st.sampled_from([1.0, -1.0])) for _ in range(n)])
    vel = -direction * (speed * heading)[:, None]        # towards the vehicle, or away
    # the prune radius: (2 v_max + |v_B| + |vbar0|) tau + rho_AB, before the inflation
    prune_radius = (2 * 1.5 + speed + np.linalg.norm(v_ref0)) * TAU + 1.0
    fraction = np.array([draw(st.floats(0.3, 1.1)) for _ in range(n)])
    return v_ref0, direction * (prune_radius * fraction)[:, None], vel


def _reach(r_ab, v_b, v_ref0, delta):
    """
    Exactly, the least distance any |v| <= v_max brings each obstacle within tau, on a grid.

    At time s, p(s) = a(s) + h(s) v with h = s + gamma(s) >= 0, and the least |p(s)| over the
    ball is max(0, |a(s)| - h(s) v_max).
    """
    g = delta * (np.exp(-GRID / delta) - 1.0)
    a = (r_ab[:, None, :] - GRID[None, :, None] * v_b[:, None, :]
         - g[None, :, None] * v_ref0[None, None, :])
    return np.maximum(np.linalg.norm(a, axis=2) - (GRID + g)[None] * 1.5, 0.0).min(axis=1)


@pytest.mark.parametrize('kernel', KERNELS)
@SETTINGS
@given(scene=scenes_around_the_prune_radius())
def test_pruning_drops_only_obstacles_that_no_velocity_can_reach(kernel, scene):
    """
    Pruning is exact: no dropped obstacle comes within rho_AB for any |v| <= v_max in tau.

    Checked in closed form on the fine grid of eq. (9) (an independent computation), with
    obstacles on both sides of the prune radius. An admissible decision clears every obstacle,
    the dropped ones included.
    """
    v_ref0, pos, vel = scene
    params = GuidanceParams(tau_s=TAU, seed=1, kernel=kernel)
    guide = AvoGuidance(params, 0.5)
    assert guide.kernel == kernel
    rho = np.full(len(pos), 1.0)
    keep = guide.avo_test.prune(-pos, vel, v_ref0, rho, 1.5)
    dropped = np.setdiff1d(np.arange(len(pos)), keep)
    reach = _reach(-pos, vel, v_ref0, params.delta_s)
    assert np.all(reach[dropped] >= rho[dropped] - GRID_TOL_M), (reach[dropped], dropped)
    dec = guide.decide(np.zeros(3), v_ref0, pos[0] * 2.0,
                       Obstacles(pos, vel, np.full(len(pos), 0.5)))
    if dec.admissible:
        assert _exact_clearance(dec.v_check, np.zeros(3), v_ref0, pos, vel,
                                np.full(len(pos), 0.5), 0.5, params.delta_s) >= -GRID_TOL_M
