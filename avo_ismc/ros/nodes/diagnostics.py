"""
The nodes' ``/diagnostics``, as ``diagnostic_updater`` makes them.

Each node publishes, once per :data:`PERIOD_S` (steady clock), one DiagnosticArray with one
status per task, named ``<node>: <task>`` with ``hardware_id`` the node's namespace (the
vehicle's: ``/uav1``; ``/`` for a single vehicle). The tasks:

=============  =====================  =========================================================
task           nodes                  level
=============  =====================  =========================================================
``inputs``     all                    WARN when a message was rejected, or an endpoint with an
                                      incompatible QoS or of another message type appeared, in
                                      the last period; ERROR when
                                      the node acted on stale inputs in the last period
``deadlines``  realtime nodes         WARN when more than :data:`MISSED_WARN_FRACTION` of the
                                      last period's periods were missed
``decision``   guidance               ERROR when a safe stop was commanded in the last period,
                                      WARN when a decision found no admissible velocity
``force``      velocity controller    WARN when a force was saturated (``force_limit_n``) in
                                      the last period
``vehicle``    PX4 bridge             :func:`~avo_ismc.ros.nodes.px4_bridge_node.vehicle_task`
=============  =====================  =========================================================

The level comes from the last period alone, so it goes back to OK once the cause is gone; the
values carry the totals since the start. The building of the message is the only part that
imports a message package.
"""

from dataclasses import dataclass, field
from typing import Dict

PERIOD_S = 1.0
OK, WARN, ERROR = 0, 1, 2
#: missed periods over this fraction of the last period's raise the deadlines task to WARN
MISSED_WARN_FRACTION = 0.01


@dataclass
class Task:
    """One status: its task name, level, message and values."""

    name: str
    level: int
    message: str
    values: Dict[str, str] = field(default_factory=dict)


class Window:
    """Counts of the last period: :meth:`delta` returns how much a total grew since last time."""

    def __init__(self):
        self._last = {}

    def delta(self, name, total):
        """Return ``total`` less the value it had at the previous call with ``name``."""
        previous = self._last.get(name, 0)
        self._last[name] = total
        return total - previous


def inputs_task(counts, qos_events, window, stale_total=0, stale_what='', unmatched=()):
    """
    Return the ``inputs`` task of a node.

    ``counts``: ``{(topic, kind): rejected}``; ``qos_events``: the node's
    :class:`~avo_ismc.ros.wire.qos.QosEvents`; ``stale_total``: the outputs made from stale inputs
    so far, ``stale_what`` the inputs that were stale; ``unmatched``: the required inputs with no
    publisher matched yet (``unmatched_inputs``, space-separated; the orchestrator starts a
    realtime run once every node's is empty).
    """
    total = sum(counts.values())
    rejected = window.delta('rejected', total)
    incompatible = window.delta('incompatible_qos', qos_events.total)
    other_type = window.delta('incompatible_type', qos_events.type_total)
    stale = window.delta('stale', stale_total)
    values = {'rejected_total': str(total), 'rejected_last_period': str(rejected)}
    for (topic, kind), n in sorted(counts.items()):
        values[f'rejected {topic} {kind}'] = str(n)
    values.update(qos_events.values())
    values['stale_outputs_total'] = str(stale_total)
    values['unmatched_inputs'] = ' '.join(unmatched)
    if stale:
        return Task('inputs', ERROR, f'stale inputs: {stale_what or "yes"}', values)
    if rejected or incompatible or other_type:
        parts = ([f'{rejected} input messages rejected'] if rejected else []) + (
            [f'{incompatible} endpoints with incompatible QoS'] if incompatible else []) + (
            [f'{other_type} endpoints of another message type'] if other_type else [])
        return Task('inputs', WARN, '; '.join(parts), values)
    return Task('inputs', OK, f'ok ({total} rejected in all)', values)


def deadlines_task(monitor, window):
    """Return the ``deadlines`` task of a realtime node's :class:`DeadlineMonitor`."""
    missed = window.delta('missed', monitor.missed)
    periods = window.delta('periods', monitor.periods())
    values = monitor.values()
    values['missed_last_period'] = str(missed)
    if periods and missed / periods > MISSED_WARN_FRACTION:
        return Task('deadlines', WARN, f'{missed} of {periods} periods missed', values)
    return Task('deadlines', OK, f'ok ({monitor.missed} missed in all)', values)


def decision_task(decisions, safe_stops, fallbacks, window, values=None, held=0):
    """
    Return the guidance's ``decision`` task from its totals.

    ``safe_stops`` are the stops forced by stale inputs (a fault: ERROR); ``held`` the
    decisions an operator's ``~/hold`` made safe stops (commanded, not a fault: WARN).
    """
    stops = window.delta('safe_stops', safe_stops)
    holds = window.delta('held', held)
    empty = window.delta('fallbacks', fallbacks)
    out = {'decisions': str(decisions), 'safe_stops': str(safe_stops),
           'held_decisions': str(held), 'fallbacks': str(fallbacks), **(values or {})}
    if stops:
        return Task('decision', ERROR, f'safe stop ({stops} in the last period)', out)
    if holds:
        return Task('decision', WARN, f'held by ~/hold ({holds} safe stops in the last period)',
                    out)
    if empty:
        return Task('decision', WARN, f'no admissible velocity in {empty} decisions '
                    '(least-penetration fallback)', out)
    return Task('decision', OK, 'ok', out)


def force_task(saturations, window):
    """Return the controller's ``force`` task from its total of saturated outputs."""
    saturated = window.delta('saturations', saturations)
    values = {'saturations': str(saturations)}
    if saturated:
        return Task('force', WARN, f"saturated in {saturated} of the last period's outputs",
                    values)
    return Task('force', OK, 'ok', values)


def status_array(stamp_ns, node_name, namespace, tasks):
    """Return the DiagnosticArray of ``tasks``: ``<node>: <task>``, hardware_id ``namespace``."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from avo_ismc.ros.wire.conversions import ns_to_stamp
    msg = DiagnosticArray()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.status = [DiagnosticStatus(
        level=bytes([task.level]), name=f'{node_name}: {task.name}', message=task.message,
        hardware_id=namespace or '/',
        values=[KeyValue(key=k, value=str(v)) for k, v in task.values.items()])
        for task in tasks]
    return msg
