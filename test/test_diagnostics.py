"""
Layer 1: every diagnostics task at every level, from its counts, period after period.

The tasks are pure functions of a node's totals and a :class:`~avo_ismc.ros.nodes.diagnostics.
Window` (what grew since the last period): each level is reached by its cause, and left once
the cause is gone. The nodes' tests (test_faults, test_delayed_inputs, test_ros_seams) see the
same levels on /diagnostics where the causes occur.
"""

import logging

from avo_ismc.ros.inputs.deadlines import DeadlineMonitor
from avo_ismc.ros.nodes import diagnostics
from avo_ismc.ros.nodes.diagnostics import ERROR, OK, WARN
from avo_ismc.ros.wire.qos import QosEvents


class _Incompatible:
    """What rclpy passes an incompatible-QoS callback."""

    last_policy_kind = 2            # RELIABILITY
    total_count_change = 1


def test_inputs_task_warns_on_rejections_and_qos_and_errs_on_stale_inputs():
    window, events = diagnostics.Window(), QosEvents(logging.getLogger('test'))
    counts = {}
    assert diagnostics.inputs_task(counts, events, window).level == OK
    counts[('odom', 'non-finite')] = 2
    task = diagnostics.inputs_task(counts, events, window)
    assert (task.level, task.message) == (WARN, '2 input messages rejected')
    assert task.values['rejected odom non-finite'] == '2'
    assert task.values['rejected_last_period'] == '2'
    # nothing new in the next period: OK again, the totals kept
    task = diagnostics.inputs_task(counts, events, window)
    assert (task.level, task.values['rejected_total']) == (OK, '2')
    events.subscription('/odom').incompatible_qos(_Incompatible())
    task = diagnostics.inputs_task(counts, events, window)
    assert (task.level, task.message) == (WARN, '1 endpoints with incompatible QoS')
    task = diagnostics.inputs_task(counts, events, window, stale_total=3, stale_what='odom',
                                   unmatched=('/odom', '/obstacles/cloud'))
    assert (task.level, task.message) == (ERROR, 'stale inputs: odom')
    assert task.values['unmatched_inputs'] == '/odom /obstacles/cloud'
    assert diagnostics.inputs_task(counts, events, window, stale_total=3).level == OK


def test_deadlines_task_warns_above_one_percent_of_missed_periods():
    window, monitor = diagnostics.Window(), DeadlineMonitor(0.01)
    for k in range(200):                    # 2 s of outputs on time
        monitor.output(k * 10_000_000)
    assert diagnostics.deadlines_task(monitor, window).level == OK
    # 100 periods, of which 2 missed (2 %): WARN
    t = 199 * 10_000_000
    for k in range(1, 99):
        t += 10_000_000 * (3 if k == 50 else 1)
        monitor.output(t)
    task = diagnostics.deadlines_task(monitor, window)
    assert (task.level, task.message) == (WARN, '2 of 100 periods missed')
    # 1 of 101 is within the bound (1 %); the next period all on time
    for k in range(100):
        t += 10_000_000 * (2 if k == 0 else 1)
        monitor.output(t)
    assert diagnostics.deadlines_task(monitor, window).level == OK
    # a stale output misses its own period
    for k in range(50):
        t += 10_000_000
        monitor.output(t, fresh=k % 10 != 0)
    task = diagnostics.deadlines_task(monitor, window)
    assert (task.level, task.values['missed_last_period']) == (WARN, '5')


def test_decision_task_errs_on_a_safe_stop_and_warns_on_a_fallback_or_a_hold():
    window = diagnostics.Window()
    assert diagnostics.decision_task(10, 0, 0, window).level == OK
    task = diagnostics.decision_task(20, 0, 3, window, {'kernel': 'compiled'})
    assert (task.level, task.message) == (
        WARN, 'no admissible velocity in 3 decisions (least-penetration fallback)')
    assert task.values['kernel'] == 'compiled'
    task = diagnostics.decision_task(30, 1, 4, window)
    assert (task.level, task.message) == (ERROR, 'safe stop (1 in the last period)')
    task = diagnostics.decision_task(40, 1, 4, window)
    assert (task.level, task.values['safe_stops'], task.values['fallbacks']) == (OK, '1', '4')
    # decisions held by ~/hold: commanded, a WARN; a stale stop in the same period outranks it
    task = diagnostics.decision_task(50, 1, 4, window, held=7)
    assert (task.level, task.message, task.values['held_decisions']) == (
        WARN, 'held by ~/hold (7 safe stops in the last period)', '7')
    task = diagnostics.decision_task(60, 2, 4, window, held=9)
    assert (task.level, task.message) == (ERROR, 'safe stop (1 in the last period)')
    assert diagnostics.decision_task(70, 2, 4, window, held=9).level == OK


def test_force_task_warns_on_a_saturation():
    window = diagnostics.Window()
    assert diagnostics.force_task(0, window).level == OK
    task = diagnostics.force_task(7, window)
    assert (task.level, task.message) == (WARN, "saturated in 7 of the last period's outputs")
    task = diagnostics.force_task(7, window)
    assert (task.level, task.values['saturations']) == (OK, '7')


def test_an_endpoint_of_another_type_warns_once_and_is_counted(caplog):
    window, events = diagnostics.Window(), QosEvents(logging.getLogger('test'))
    assert diagnostics.inputs_task({}, events, window).level == OK
    with caplog.at_level(logging.WARNING):
        for who in ('teleop', 'relay'):
            events.other_type('/odom', 'subscription', 'std_msgs/msg/String', who)
    assert caplog.text.count('/odom: a publisher of another message type') == 1
    assert "(std_msgs/msg/String, node 'teleop')" in caplog.text
    task = diagnostics.inputs_task({}, events, window)
    assert (task.level, task.message) == (WARN, '2 endpoints of another message type')
    assert task.values['incompatible_type /odom subscription'] == '2'
    assert task.values['incompatible_qos_total'] == '0'
    assert diagnostics.inputs_task({}, events, window).level == OK
