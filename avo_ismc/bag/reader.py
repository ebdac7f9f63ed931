"""
Read a run back from its bag: a :class:`~avo_ismc.core.simulation.RunResult`. No rclpy.

:func:`read_run` is :func:`avo_ismc.bag.flight.read_flight` with the obstacles' whole series
kept, for the orchestrator's summary, the tests and the contact explanations. What describes a
run of the orchestrator (the scenario, with the targets, v_max, the radii and the obstacles; the
method; the nodes' parameters) comes from the bag's run metadata record
(:data:`avo_ismc.bag.recording.RUN_METADATA`), never from visualisation topics; any other bag is
read as :mod:`avo_ismc.bag.flight` says.

Topics are routed by namespace: ``/<id>/...`` to vehicle ``<id>`` of a scenario that lists its
vehicles, the rest (the obstacles, ``/clock``, the plant's ``/plant/status`` in lockstep) to the
root; the root namespace is the single vehicle of a scenario that lists none. Rows are the
``odom`` stamps of the vehicle heard longest, from the first at which every vehicle has one (in
lockstep every step, the same for all). Each vehicle's odometry is interpolated to a row
between the two around it (a realtime fleet's plants run on timers of their own), and every
other topic is aligned by sample and hold: row k holds the latest message stamped at or before
t_k (in lockstep, the one stamped t_k), and NaN before the first one.
"""

from avo_ismc.bag.flight import read_faults_record, read_flight, Recording, stamp_ns
from avo_ismc.bag.recording import FAULTS_METADATA, RUN_METADATA
from avo_ismc.bag.storage import BagError, open_bag
from avo_ismc.core.simulation import RunResult
from avo_ismc.ros.wire.interface import TOPICS

__all__ = ['BagError', 'Recording', 'iter_messages', 'read_faults', 'read_metadata', 'read_run',
           'read_run_metadata', 'stamp_ns', 'topic_keys']


def iter_messages(bag_dir, topics=None):
    """
    Yield ``(topic, log_time_ns, decoded message)`` of every message, in log-time order.

    Decoded by rosbags from the bag's own definitions; ``topics``: only those (None: all).
    """
    with open_bag(bag_dir) as bag:
        for topic, log_ns, data in bag.messages(topics):
            yield topic, log_ns, bag.decoder(bag.type_of(topic))(data)


def read_metadata(bag_dir, name):
    """Return a bag's MCAP metadata record ``name`` (None without one)."""
    with open_bag(bag_dir) as bag:
        return bag.record(name)


def read_faults(bag_dir):
    """
    Return the faults a run rehearsed (``orchestrator --fault``), or None.

    ``{'events': [[seconds of the run, what happened]], 'lost': {vehicle: why}}``.
    """
    return read_faults_record(read_metadata(bag_dir, FAULTS_METADATA))


def read_run_metadata(bag_dir) -> dict:
    """Return the run metadata record of a bag (raises :class:`BagError` without one)."""
    found = read_metadata(bag_dir, RUN_METADATA)
    if found is not None:
        return found
    raise BagError(f'{bag_dir}: no {RUN_METADATA!r} metadata record: not a bag recorded by '
                   'the avo_ismc orchestrator')


def topic_keys(names):
    """Map recorded topic names (namespaced or not) to the keys of the interface table."""
    by_length = sorted(TOPICS, key=lambda t: -len(t.name))
    out = {}
    for name in names:
        for t in by_length:
            if name == t.name or name.endswith('/' + t.name.lstrip('/')):
                out[name] = t.key
                break
    return out


def read_run(bag_dir, keep_obstacles=True) -> RunResult:
    """
    Load a run's bag (one vehicle or several) into a :class:`RunResult` (module docstring).

    ``t`` counts from the start of the run (``t_ns`` are the stamps): from 0 in lockstep, from
    the start the plant announces on ``plant/status`` in realtime. ``v_pref`` is not recorded
    (NaN); ``recording`` holds the bag's own records (:class:`Recording`). ``keep_obstacles``:
    the obstacles' whole series (K+1, M, 3), else only each vehicle's nearest (``clearance``).
    """
    return read_flight(bag_dir, keep_obstacles=keep_obstacles).run
