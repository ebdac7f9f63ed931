"""
Layer 1: the stall watch and its tie-break (:mod:`avo_ismc.core.avo.stall`) against their rule.

A vehicle that, with admissible decisions, closes less than 10 % of full speed on its target
for ``stall_time_s`` is stalled at that decision, not one before; stalled, it decides towards
its target turned ``stall_offset_rad`` to its right at the same distance; a fallback, a safe
stop, the slow-down radius or progress start the clock again. In a closed loop a vehicle held
at a cage of static obstacles round its target is found stalled and slides round it, the same
in the fleet loop as through its own guidance's ``Commander.command`` (a node's path).
"""

import dataclasses
import math

import numpy as np
import pytest

from avo_ismc.core.avo.decision import Obstacles
from avo_ismc.core.dynamics import PlantState, plant_step
from avo_ismc.core.generators import fibonacci_sphere, fleet_params
from avo_ismc.core.params import GuidanceParams
from avo_ismc.core.scenario import Obstacle, one_vehicle, Scenario
from avo_ismc.core.simulation import ClosedLoop
from avo_ismc.core.timebase import ns_to_s
from avo_ismc.core.avo.stall import PROGRESS, Stall

P = GuidanceParams()
DT = 0.01


def hold_still(stall, r, target, steps, admissible=True):
    """Observe ``steps`` decisions at the same place; return the step that stalled (or None)."""
    for k in range(steps):
        stall.observe(r, target, [admissible] * len(r), DT)
        if stall.stalled.any():
            return k
    return None


def test_stalled_after_the_stated_time_and_not_before():
    stall = Stall(P, 2)
    r = np.array([[0.0, 0.0, 5.0], [0.0, 3.0, 5.0]])
    target = r + [10.0, 0.0, 0.0]
    k = hold_still(stall, r, target, 1000)
    # the first decision sets the mark; then stall_time_s of decisions
    assert k == round(P.stall_time_s / DT)
    assert stall.stalled.all() and list(stall.stalls) == [1, 1]
    assert stall.values(1) == {'stalled': 'true', 'stalls': '1'}


def test_progress_of_a_tenth_of_full_speed_is_no_stall():
    stall = Stall(P, 1)
    target = np.array([[100.0, 0.0, 5.0]])
    pace = 1.01 * PROGRESS * P.v_max_mps             # just above the threshold's rate
    for k in range(3 * round(P.stall_time_s / DT)):
        stall.observe([[pace * k * DT, 0.0, 5.0]], target, [True], DT)
    assert not stall.stalled.any() and stall.stalls[0] == 0
    slow = Stall(P, 1)
    for k in range(3 * round(P.stall_time_s / DT)):
        slow.observe([[0.5 * pace * k * DT, 0.0, 5.0]], target, [True], DT)
    assert slow.stalls[0] >= 1


@pytest.mark.parametrize('why', ['fallback', 'near the target', 'safe stop'])
def test_the_clock_starts_again(why):
    stall = Stall(P, 1)
    r = np.array([[0.0, 0.0, 5.0]])
    far = r + [10.0, 0.0, 0.0]
    half = round(0.6 * P.stall_time_s / DT)
    assert hold_still(stall, r, far, half) is None
    if why == 'fallback':
        stall.observe(r, far, [False], DT)
    elif why == 'near the target':
        stall.observe(r, r + [0.5 * P.slowdown_radius_m, 0.0, 0.0], [True], DT)
    else:
        stall.restart()
    # another 60 % of the time: not stalled, since the clock started again
    assert hold_still(stall, r, far, half) is None
    assert hold_still(stall, r, far, half) is not None


def test_the_tie_break_turns_right_at_the_same_distance():
    stall = Stall(P, 3)
    r = np.array([[0.0, 0.0, 5.0], [1.0, 1.0, 5.0], [0.0, 0.0, 0.0]])
    target = np.array([[10.0, 0.0, 5.0], [1.0, 5.0, 5.0], [0.0, 0.0, 7.0]])
    assert np.array_equal(stall.aim(r, target), target)          # not stalled: as given
    hold_still(stall, r, target, 1000)
    aim = stall.aim(r, target)
    a = P.stall_offset_rad
    assert np.allclose(np.linalg.norm(aim - r, axis=1), np.linalg.norm(target - r, axis=1))
    # heading +x: right is -y (REP-103, z up); heading +y: right is +x
    assert np.allclose(aim[0], [10.0 * math.cos(a), -10.0 * math.sin(a), 5.0])
    assert np.allclose(aim[1], [1.0 + 4.0 * math.sin(a), 1.0 + 4.0 * math.cos(a), 5.0])
    # vertical heading (+z): towards e x e_x = +y
    assert np.allclose(aim[2], [0.0, 7.0 * math.sin(a), 7.0 * math.cos(a)])
    assert list(stall.steps_breaking) == [1, 1, 1]
    # progress along the turned heading clears it
    stall.observe(r + 0.5 * (aim - r), target, [True] * 3, DT)
    assert not stall.stalled.any()


def test_zero_stall_time_never_stalls():
    stall = Stall(dataclasses.replace(P, stall_time_s=0.0), 1)
    assert hold_still(stall, np.zeros((1, 3)), np.array([[9.0, 0.0, 0.0]]), 5000) is None


def test_a_caged_target_stalls_the_vehicle_alike_in_the_loop_and_alone():
    p = fleet_params()
    target = (12.0, 0.0, 5.0)
    cage = tuple(Obstacle(f'o{i}', 0.5, tuple(c), ((0.0, (0.0, 0.0, 0.0)),))
                 for i, c in enumerate(fibonacci_sphere(100, 3.0, target)))
    scenario = Scenario('cage', p, (one_vehicle(p, (0.0, 0.0, 5.0), target),), cage, {})
    fleet, alone = ClosedLoop(scenario), ClosedLoop(scenario)
    commander, controller = alone.commanders[0], alone.controllers[0]
    o = fleet.obstacles
    obstacles = Obstacles(*o.state(0.0), o.radius)
    gaps = []
    for k in range(1500):
        fleet.step(k)
        r, v = alone.state.r[0], alone.state.v[0]
        cmd = commander.command(r, v, alone.target[0], obstacles, alone.dt)
        u = controller.force(v, cmd.v_bar, cmd.v_bar_dot).u
        state = plant_step(alone.state, u[None], alone.disturbance(ns_to_s(k * alone.dt_ns)),
                           alone.dt, p.vehicle)
        alone.state = PlantState(ns_to_s((k + 1) * alone.dt_ns), state.r, state.v)
        assert np.array_equal(fleet.state.r, alone.state.r), k
        assert fleet.stall.stalled[0] == commander.stall.stalled[0], k
        gaps.append(np.min(np.linalg.norm(o.p0 - fleet.state.r[0], axis=1) - o.radius - 0.5))
    # held at the cage with admissible decisions, it is found stalled and takes the tie-break
    assert fleet.stall.stalls[0] >= 1 and fleet.stall.steps_breaking[0] > 100
    assert commander.stall.values() == fleet.stall.values()
    assert min(gaps) > 0.0
