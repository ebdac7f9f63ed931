"""
The orchestrator's recorder: every recorded topic of the interface, raw, into the bag.

* :class:`StepProgress` (no rclpy) knows which lockstep steps are completely recorded: a step's
  stamp is complete once every message that the interface table gives it has been written
  (:func:`avo_ismc.ros.interface.expected_messages`).
* :class:`Recorder` is the node. It subscribes to every recorded topic with the topic's own QoS
  and writes the CDR bytes as received, with log time = the message's stamp. In lockstep it
  publishes its progress on ``recorder/progress``, which keeps the plant within a few steps
  (the plant's ``recorder_window_steps``). It learns that the run is over from the plant's
  ``plant/status``, stamped with the final state.
"""

import struct
import time

from avo_ismc.core.timebase import dt_to_ns
from avo_ismc.ros import interface
from avo_ismc.ros.node_config import NODES, RECORDER

COUNTED_RATES = ('step', 'periodic', 'per_obstacle')


class StepProgress:
    """The newest lockstep step up to which every step is completely recorded."""

    def __init__(self, dt_s, periods_s, n_obstacles):
        self.dt_s, self.periods_s, self.n_obstacles = dt_s, periods_s, n_obstacles
        self.dt_ns = dt_to_ns(dt_s)
        self.progress_ns = -self.dt_ns
        self.final_ns = None
        self._counts = {}

    def expected(self, t_ns, final=False):
        """Messages that carry stamp ``t_ns`` (the final state has no disturbance)."""
        return interface.expected_messages(t_ns, self.dt_s, self.periods_s, self.n_obstacles,
                                           final)

    def record(self, t_ns):
        """Count one recorded message of stamp ``t_ns``; return the new progress if it moved."""
        self._counts[t_ns] = self._counts.get(t_ns, 0) + 1
        advanced = False
        while True:
            following = self.progress_ns + self.dt_ns
            if self._counts.get(following, 0) < self.expected(following):
                break
            self.progress_ns = following
            del self._counts[following]
            advanced = True
        return self.progress_ns if advanced else None

    def complete(self):
        """Whether every step up to the final state is completely recorded."""
        final = self.final_ns
        return (final is not None and self.progress_ns >= final - self.dt_ns
                and self._counts.get(final, 0) >= self.expected(final, final=True))


def stamp_from_cdr(data, where='header'):
    """Return the stamp (ns) of a CDR message, or None (see ``Topic.stamp``)."""
    if len(data) < 12:
        return None
    endian = '<' if data[1] == 1 else '>'
    if where == 'first_marker':
        (count,) = struct.unpack_from(endian + 'I', data, 4)
        if count == 0 or len(data) < 16:
            return None
        sec, nsec = struct.unpack_from(endian + 'iI', data, 8)
    else:       # a header, or a Clock: both start with the stamp
        sec, nsec = struct.unpack_from(endian + 'iI', data, 4)
    return sec * 1_000_000_000 + nsec


def qos_yaml(role):
    """Return the ``offered_qos_profiles`` text that rosbag2 stores for a QoS role."""
    import yaml
    from avo_ismc.ros.common import qos_profile
    qos = qos_profile(role)
    return yaml.safe_dump([{
        'history': int(qos.history), 'depth': int(qos.depth),
        'reliability': int(qos.reliability), 'durability': int(qos.durability),
        'deadline': {'sec': 0, 'nsec': 0}, 'lifespan': {'sec': 0, 'nsec': 0},
        'liveliness': 1, 'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
        'avoid_ros_namespace_conventions': False}])


class Recorder:
    """
    The recorder node over a :class:`~avo_ismc.recording.BagWriter` (see the module docstring).

    ``progress`` is a :class:`StepProgress` in lockstep, None in realtime.
    """

    def __init__(self, writer, realtime, progress=None):
        from rclpy.node import Node
        from rclpy.serialization import deserialize_message
        from std_srvs.srv import Trigger
        from avo_ismc.ros.common import message_class, qos_profile
        from avo_ismc.ros import conversions
        self.node = Node(RECORDER, parameter_overrides=[])
        self.writer, self.realtime, self.progress = writer, realtime, progress
        self.final_ns = None
        self.first_odom_ns = None
        self.last_stamp_ns = None
        self.last_message_s = time.monotonic()
        self.subscriptions = {}
        for topic in interface.recorded_topics(realtime):
            full = self.node.resolve_topic_name(topic.name)
            writer.add_topic(full, topic.type_name, qos_yaml(topic.qos))
            self.subscriptions[topic.key] = self.node.create_subscription(
                message_class(topic.type_name), topic.name,
                lambda data, full=full, topic=topic: self._record(full, topic, data),
                qos_profile(topic.qos), raw=True)
        status_type = message_class(interface.topic('plant_status').type_name)
        self._status = lambda data: deserialize_message(data, status_type)
        self._clock = conversions.clock
        progress_topic = interface.topic('recorder_progress')
        self.progress_pub = (None if realtime else self.node.create_publisher(
            message_class(progress_topic.type_name), progress_topic.name,
            qos_profile(progress_topic.qos)))
        self.start_client = self.node.create_client(Trigger, f'/{interface.PLANT}/start')

    def _record(self, full, topic, data):
        t_ns = stamp_from_cdr(data, topic.stamp)
        if t_ns is None:
            t_ns = self.last_stamp_ns or 0
        self.writer.write(full, data, t_ns)
        self.last_message_s = time.monotonic()
        if topic.key == 'odom':
            self.last_stamp_ns = t_ns
            if self.first_odom_ns is None:
                self.first_odom_ns = t_ns
        elif topic.key == 'plant_status':
            self._on_plant_status(t_ns, self._status(data))
        if self.progress is not None and topic.rate in COUNTED_RATES:
            advanced = self.progress.record(t_ns)
            if advanced is not None:
                self.progress_pub.publish(self._clock(advanced))

    def _on_plant_status(self, t_ns, msg):
        values = {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}
        if values.get('finished') == 'true' and self.final_ns is None:
            self.final_ns = t_ns
            if self.progress is not None:
                self.progress.final_ns = t_ns

    def done(self):
        """Whether the plant has finished and (lockstep) the final step is all recorded."""
        if self.final_ns is None:
            return False
        return self.progress is None or self.progress.complete()

    def missing_endpoints(self):
        """Every publisher/subscriber pair of the interface not yet in the graph."""
        node, missing = self.node, []
        for topic in interface.TOPICS:
            if topic.publisher not in NODES or (self.realtime and topic.lockstep_only):
                continue
            full = node.resolve_topic_name(topic.name)
            pubs = {i.node_name for i in node.get_publishers_info_by_topic(full)}
            subs = {i.node_name for i in node.get_subscriptions_info_by_topic(full)}
            if topic.publisher not in pubs:
                missing.append(f'{topic.publisher} -> {full}')
            missing += [f'{full} -> {s}' for s in topic.subscribers
                        if s in NODES and s not in subs]
            sub = self.subscriptions.get(topic.key)
            if sub is not None and sub.get_publisher_count() < 1:
                missing.append(f'{full} -> recorder')
        if not self.realtime:
            progress = interface.topic('recorder_progress')
            full = node.resolve_topic_name(progress.name)
            subs = {i.node_name for i in node.get_subscriptions_info_by_topic(full)}
            missing += [f'{full} -> {s}' for s in progress.subscribers if s not in subs]
        return missing

    def seconds_since_message(self):
        """Seconds (steady clock) since the last recorded message."""
        return time.monotonic() - self.last_message_s

    def destroy(self):
        """Destroy the node."""
        self.node.destroy_node()
