"""
The margin for late obstacle states: against brute force, and against closed-loop rollouts.

An obstacle whose velocity changes by Δv after its stamp is off its predicted path by
Δv (t - t_switch) afterwards. The guidance inflates each obstacle by Δv (a + T + L): its age a,
one period T and the command delay L (``core.method.obstacle_change_margin_m``). The rollouts
(``delayed_loop``) feed the decisions obstacle states 20 to 100 ms old, as a realtime guidance
gets them, against an obstacle that starts towards the vehicle's path inside that window.
"""

import dataclasses

import numpy as np
import pytest

from avo_ismc.core.method import obstacle_change_margin_m
from avo_ismc.core.scenario import load_scenario, Obstacle
from delayed_loop import run_delayed


def test_the_margin_bounds_the_prediction_error_of_any_velocity_change_in_the_window():
    rng = np.random.default_rng(11)
    for _ in range(2000):
        dv_bound = rng.uniform(0.0, 3.0)
        age, period, delay = rng.uniform(0.0, 0.2), rng.uniform(0.001, 0.05), rng.uniform(0, 0.1)
        margin = obstacle_change_margin_m(dv_bound, age, delay, period)
        # a change of at most the bound, at any time after the stamp (time 0); the decision
        # is made at `age` and governs until age + period + delay
        switch = rng.uniform(0.0, age + period + delay)
        change = rng.normal(size=3)
        change *= rng.uniform(0.0, dv_bound) / np.linalg.norm(change)
        s = np.linspace(age, age + period + delay, 101)
        error = np.linalg.norm(np.outer(np.maximum(s - switch, 0.0), change), axis=1)
        assert error.max() <= margin + 1e-12
    # the bound is reached: a change of the whole bound at the stamp
    assert obstacle_change_margin_m(2.0, 0.008, 0.005, 0.01) == pytest.approx(0.046)
    np.testing.assert_allclose(obstacle_change_margin_m(1.0, np.array([0.0, 0.1]), 0.0, 0.0),
                               [0.0, 0.1])
    assert obstacle_change_margin_m(0.0, 0.3, 0.1, 0.01) == 0.0        # no model, no margin


def _switching_obstacle(switch_s):
    """The vehicle flies along x past a static obstacle that starts across its path at 1 m/s."""
    base = load_scenario()
    obstacle = Obstacle('switch', 0.5, (6.0, 0.75, 5.0), (
        (0.0, (0.0, 0.0, 0.0)), (switch_s, (0.0, -1.0, 0.0)), (switch_s + 1.5, (0.0, 0.0, 0.0))))
    return dataclasses.replace(base.with_target((12.0, 0.0, 5.0)), obstacles=(obstacle,))


# switch times at which the lockstep loop (no delay) stays clear of the obstacle; at others
# (2.5, 3.25, 4.0 s) the switch itself leaves no escape, with or without a delay
CLEAR_IN_LOCKSTEP = (2.75, 3.75, 4.5)


@pytest.mark.slow
@pytest.mark.parametrize('delay_steps', [2, 10], ids=['20ms', '100ms'])
def test_late_obstacle_states_within_the_bound_give_no_contact(delay_steps):
    for switch_s in CLEAR_IN_LOCKSTEP:
        lockstep = run_delayed(_switching_obstacle(switch_s), 0, 0, 0.0, t_final_s=7.0)
        assert min(lockstep.clearance) > 0, switch_s
        loop = run_delayed(_switching_obstacle(switch_s), delay_steps, 1, 2.0, t_final_s=7.0)
        assert min(loop.clearance) > 0, (delay_steps, switch_s, min(loop.clearance))


@pytest.mark.slow
def test_without_the_margin_the_same_late_states_give_contact():
    """The negative control: the rollout can fail, and does without the obstacle margin."""
    loop = run_delayed(_switching_obstacle(3.75), 5, 1, 0.0, t_final_s=7.0)
    assert min(loop.clearance) < -0.02                   # more than 20 mm deep, at 50 ms
    covered = run_delayed(_switching_obstacle(3.75), 5, 1, 2.0, t_final_s=7.0)
    assert min(covered.clearance) > 0.05
