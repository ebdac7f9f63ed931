"""Layer 1: the guidance's own state between decisions (no ROS): task, counts, notices."""

import math
import types

from avo_ismc.ros.inputs.guidance_state import (DecisionCounts, INFO, Notices, status_of, Task,
                                                WARNING)


def test_the_task_takes_goals_and_holds_and_says_how_far_and_whether_reached():
    task = Task((22.0, 0.0, 5.0), 0.1)
    assert task.values()['target_distance_m'] == 'nan' and task.values()['reached'] == 'false'
    assert not task.set_target([22.0, 0.0, 5.0])             # the same target: no change
    assert task.set_target([0.0, 0.05, 5.0])
    task.observe([0.0, 0.0, 5.0])
    assert task.values() == {'target_position_m': '0 0.05 5', 'target_distance_m': '0.0500',
                             'reached': 'true', 'hold': 'false'}
    assert task.set_hold(True) == (True, 'holding: safe stop until released')
    assert task.set_hold(1) == (False, 'holding: safe stop until released (unchanged)')
    assert task.values()['hold'] == 'true'
    assert task.set_hold(False) == (True, 'released')


def test_counts_tell_stale_stops_from_holds_and_fallbacks():
    counts = DecisionCounts()
    admissible = types.SimpleNamespace(admissible=True)
    fallback = types.SimpleNamespace(admissible=False)
    for decision, stale in ((admissible, ()), (fallback, ()), (None, ('odom',)), (None, ()),
                            (None, ())):
        counts.count(decision, stale)
    assert (counts.decisions, counts.fallbacks, counts.safe_stops, counts.held) == (5, 1, 1, 2)


def test_notices_say_each_change_once():
    notices = Notices()
    assert notices.of_inputs((), 0.5) == []
    said = notices.of_inputs(('obstacles',), 0.5)
    assert said == [(WARNING, 'safe stop: no fresh obstacles within 0.5 s; commanding zero '
                              'velocity through the filter')]
    assert notices.of_inputs(('obstacles',), 0.5) == []              # the same: not again
    assert notices.of_inputs(('odom', 'obstacles'), 0.5)[0][1].startswith(
        'safe stop: no fresh odom, obstacles')
    assert notices.of_inputs((), 0.5) == [(INFO, 'inputs fresh again: guidance resumed')]

    def view(stale=(), dropped=()):
        return types.SimpleNamespace(stale=stale, dropped=dropped)
    assert notices.of_peers(view()) == []
    assert notices.of_peers(view(['v01'])) == [
        (WARNING, 'peers stale (avoided as moving obstacles): v01; dropped: -')]
    assert notices.of_peers(view(('v01',))) == []
    assert notices.of_peers(view((), ['v01']))[0][1].endswith('-; dropped: v01')
    assert notices.of_peers(view()) == [(INFO, 'every peer cooperating again')]


def test_the_status_of_a_safe_stop_names_its_cause():
    adm, clearance, candidates, n, message = status_of(None, ('odom',), 45)
    assert (adm, candidates, n, message) == (False, 0, 45, 'safe stop: stale odom')
    assert math.isnan(clearance)
    assert status_of(None, (), 3)[4] == 'safe stop: hold (~/hold)'
    decision = types.SimpleNamespace(admissible=False, predicted_clearance_m=-0.2,
                                     n_candidates=300, n_obstacles=7)
    assert status_of(decision, (), 45) == (False, -0.2, 300, 7, None)
