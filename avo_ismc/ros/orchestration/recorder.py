"""
The orchestrator's recorder: every recorded topic of the interface, raw, into the bag.

* :class:`StepProgress` (no rclpy) knows which lockstep steps are completely recorded: a step's
  stamp is complete once every message that the interface table gives it has been written
  (:func:`avo_ismc.ros.wire.interface.expected_messages`).
* :class:`Recorder` is the node. It subscribes to every recorded topic with the topic's own QoS
  and writes the CDR bytes as received, with log time = the message's stamp. In lockstep it
  publishes its progress on ``recorder/progress``, which keeps the plant within a few steps
  (the stepper's ``recorder_window_steps``). It learns that the run is over from the
  ``plant/status`` of the nodes that end it (its ``finishers``), stamped with the final state:
  the lockstep stepper, or every plant in realtime (each vehicle flies on to the end; a
  vehicle lost on the way no longer counts).
"""

import struct
import time

from avo_ismc.core.timebase import dt_to_ns
from avo_ismc.ros.wire import interface
from avo_ismc.ros.wire.node_config import RECORDER, VEHICLE_NODES

COUNTED_RATES = ('step', 'periodic', 'per_obstacle')
#: the run's status in lockstep: the lockstep stepper's
RUN_STATUS = '/' + interface.topic('plant_status').name


class StepProgress:
    """
    The newest lockstep step up to which every step is completely recorded.

    ``n_vehicles``: the vehicles of the run
    (:func:`~avo_ismc.ros.wire.interface.expected_messages`). ``lookahead_steps`` L: the obstacle
    publisher's; on the ``/clock`` of the step before the final state it publishes the obstacles
    of the final state (from which the guidance then decides) and of the L - 1 stamps past it,
    which are part of the run too: the run is complete only once they are recorded (the bag
    then always ends the same way).
    """

    def __init__(self, dt_s, periods_s, n_obstacles, n_vehicles=1, lookahead_steps=0):
        self.dt_s, self.periods_s, self.n_obstacles = dt_s, periods_s, n_obstacles
        self.n_vehicles = n_vehicles
        self.lookahead_steps = lookahead_steps
        self.dt_ns = dt_to_ns(dt_s)
        self.progress_ns = -self.dt_ns
        self.final_ns = None
        self._counts = {}
        # the count the next step waits for, computed once per step rather than per message
        # (it walks the interface table: a quarter of the recorder's CPU at 8 vehicles)
        self._next = (None, 0)

    def expected(self, t_ns, final=False):
        """Messages that carry stamp ``t_ns`` (the final state has no disturbance)."""
        return interface.expected_messages(t_ns, self.dt_s, self.periods_s, self.n_obstacles,
                                           final, self.n_vehicles,
                                           lookahead_steps=self.lookahead_steps)

    def record(self, t_ns):
        """Count one recorded message of stamp ``t_ns``; return the new progress if it moved."""
        self._counts[t_ns] = self._counts.get(t_ns, 0) + 1
        advanced = False
        while True:
            following = self.progress_ns + self.dt_ns
            if self._next[0] != following:
                self._next = (following, self.expected(following))
            if self._counts.get(following, 0) < self._next[1]:
                break
            self.progress_ns = following
            del self._counts[following]
            advanced = True
        return self.progress_ns if advanced else None

    def complete(self):
        """Whether every step up to the final state is completely recorded."""
        final = self.final_ns
        if final is None or self.progress_ns < final - self.dt_ns \
                or self._counts.get(final, 0) < self.expected(final, final=True):
            return False
        past = [final + k * self.dt_ns for k in range(1, self.lookahead_steps)]
        return all(self._counts.get(t, 0) >= interface.expected_messages(
            t, self.dt_s, self.periods_s, self.n_obstacles, publishers=(interface.OBSTACLES,))
            for t in past)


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


def offered_qos(role):
    """Return the ``offered_qos_profiles`` (rosbag2 version 9) of a role's publishers."""
    from avo_ismc.bag.recording import qos_dict
    spec = interface.QOS_ROLES[role]
    return [qos_dict(True, spec.transient_local, spec.depth)]


class Recorder:
    """
    The recorder node over a :class:`~avo_ismc.bag.recording.BagWriter` (see the module docstring).

    ``progress`` is a :class:`StepProgress` in lockstep, None in realtime. ``graph`` is the
    run's graph (:func:`~avo_ismc.ros.wire.interface.run_graph`); ``starters`` the nodes whose
    ``~/start`` begins the run (in lockstep the stepper, which waits on ``recorder/progress``);
    ``finishers`` the full names of the ``plant/status`` topics that end it once every one has
    said finished.
    """

    def __init__(self, writer, realtime, progress, graph, starters, finishers=(RUN_STATUS,)):
        from rclpy.node import Node
        from rclpy.serialization import deserialize_message
        from std_srvs.srv import Trigger
        from avo_ismc.ros.nodes.common import message_class
        from avo_ismc.ros.wire.qos import open_profile, qos_profile
        from avo_ismc.ros.wire import conversions
        self.node = Node(RECORDER, parameter_overrides=[])
        self.writer, self.realtime, self.progress = writer, realtime, progress
        self.final_ns = None
        self.finishers = tuple(finishers)
        self.finished = {}              # finisher -> the stamp of its final state
        self.lost = set()               # finishers that no longer count (their vehicle is lost)
        self.first_odom_ns = None
        self.last_stamp_ns = None
        self.on_odom = None             # a hook on each recorded odometry: (t_ns, CDR bytes)
        self.last_message_s = time.monotonic()
        self.graph = graph
        self.starters = tuple(starters)
        self.subscriptions = {}
        recorded = [(edge.full_name, edge.topic) for edge in self.graph
                    if interface.is_recorded(edge.topic, realtime)]
        # what anyone may publish (goals, diagnostics): recorded, but not waited for
        recorded += interface.open_topics(sorted({e.publisher[0] for e in self.graph
                                                  if e.publisher[1] in VEHICLE_NODES}))
        self._waited = {e.full_name for e in self.graph}
        for full, topic in recorded:
            writer.add_topic(full, topic.type_name, offered_qos(topic.qos))
            # the run's own topics as their publishers offer them; the open ones from anyone
            qos = qos_profile(topic.qos) if full in self._waited else open_profile(topic.qos)
            self.subscriptions[full] = self.node.create_subscription(
                message_class(topic.type_name), full,
                lambda data, full=full, topic=topic: self._record(full, topic, data),
                qos, raw=True)
        status_type = message_class(interface.topic('plant_status').type_name)
        self._deserialize = lambda data: deserialize_message(data, status_type)
        self.rejected = {}              # topic -> messages it read that were no status array
        self.unmatched = {}             # (namespace, node) -> its unmatched_inputs, reported
        self._clock = conversions.clock
        progress_topic = interface.topic('recorder_progress')
        self.progress_pub = (None if realtime else self.node.create_publisher(
            message_class(progress_topic.type_name), progress_topic.name,
            qos_profile(progress_topic.qos)))
        self.start_clients = [self.node.create_client(Trigger,
                                                      f'{namespace.rstrip("/")}/{name}/start')
                              for namespace, name in self.starters]

    def _record(self, full, topic, data):
        t_ns = stamp_from_cdr(data, topic.stamp)
        if t_ns is None:
            t_ns = self.last_stamp_ns or 0
        self.writer.write(full, data, t_ns)
        if full not in self._waited:
            msg = self._status(full, data) if topic.key == 'diagnostics' else None
            if msg is not None:
                self._on_diagnostics(msg)
            return          # goals and diagnostics: not part of the run's progress
        self.last_message_s = time.monotonic()
        if topic.key == 'odom':
            self.last_stamp_ns = t_ns
            if self.first_odom_ns is None:
                self.first_odom_ns = t_ns
            if self.on_odom is not None:
                self.on_odom(t_ns, data)
        elif full in self.finishers:
            msg = self._status(full, data)
            if msg is not None:
                self._on_plant_status(full, t_ns, msg)
        if self.progress is not None and topic.rate in COUNTED_RATES:
            advanced = self.progress.record(t_ns)
            if advanced is not None:
                self.progress_pub.publish(self._clock(advanced))

    def _status(self, full, data):
        """
        Return the DiagnosticArray of ``data`` on ``full``, or None (counted, warned once).

        The bytes are recorded all the same: the bag keeps what came, as ``ros2 bag record``.
        """
        try:
            return self._deserialize(data)
        except RuntimeError as exc:     # rclpy's RMWError: not a DiagnosticArray's CDR
            self.rejected[full] = self.rejected.get(full, 0) + 1
            if self.rejected[full] == 1:
                self.node.get_logger().warning(
                    f'{full}: a message that is not a DiagnosticArray ({len(data)} bytes: '
                    f'{exc}); recorded as it came, and not read (warned once, counted)')
            return None

    def _on_plant_status(self, full, t_ns, msg):
        values = {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}
        if values.get('finished') == 'true':
            self.finished.setdefault(full, t_ns)
            self._check_final()

    def _on_diagnostics(self, msg):
        for status in msg.status:
            node, _, task = status.name.rpartition(': ')
            if task == 'inputs':
                values = {kv.key: kv.value for kv in status.values}
                if 'unmatched_inputs' in values:
                    self.unmatched[(status.hardware_id or interface.ROOT, node)] = (
                        values['unmatched_inputs'])

    def unready_inputs(self):
        """
        Every subscriber of the run's graph not yet known to have each input it needs.

        A node's ``inputs`` status on ``/diagnostics`` (once a second) names the inputs that no
        publisher is matched to (``unmatched_inputs``): a node that has not said so yet, or has
        named some, is listed with them. The graph being complete in the recorder's view does
        not mean that each pair of remote nodes has matched: a guidance whose cloud came 1.4 s
        after the start hovered, safely stopped, into an obstacle's way.
        """
        waiting = []
        for who in sorted({s for edge in self.graph for s in edge.subscribers}):
            said = self.unmatched.get(who)
            if said is None or said:
                name = f'{who[0].rstrip("/")}/{who[1]}'
                waiting.append(f'{name} ({said or "no inputs status yet"})')
        return waiting

    def lose(self, finisher):
        """Stop waiting for ``finisher`` (its vehicle is lost); the others still end the run."""
        self.lost.add(finisher)
        self._check_final()

    def _check_final(self):
        waited = [f for f in self.finishers if f not in self.lost]
        if self.final_ns is not None or not waited or any(f not in self.finished
                                                          for f in waited):
            return
        self.final_ns = max(self.finished[f] for f in waited)
        if self.progress is not None:
            self.progress.final_ns = self.final_ns

    def done(self):
        """Whether the plant has finished and (lockstep) the final step is all recorded."""
        if self.final_ns is None:
            return False
        return self.progress is None or self.progress.complete()

    def missing_endpoints(self):
        """Every publisher/subscriber pair of the run's graph not yet matched."""
        node, missing = self.node, []

        def nodes(infos):
            return {(i.node_namespace or interface.ROOT, i.node_name) for i in infos}

        def label(who):
            return f'{who[0].rstrip("/")}/{who[1]}'

        for edge in self.graph:
            full = edge.full_name
            pubs = nodes(node.get_publishers_info_by_topic(full))
            subs = nodes(node.get_subscriptions_info_by_topic(full))
            if edge.publisher not in pubs:
                missing.append(f'{label(edge.publisher)} -> {full}')
            missing += [f'{full} -> {label(s)}' for s in edge.subscribers if s not in subs]
            sub = self.subscriptions.get(full) if full in self._waited else None
            if sub is not None and sub.get_publisher_count() < 1:
                missing.append(f'{full} -> recorder')
        if not self.realtime:
            progress = interface.topic('recorder_progress')
            full = node.resolve_topic_name(progress.name)
            starter = self.starters[0]
            if starter not in nodes(node.get_subscriptions_info_by_topic(full)):
                missing.append(f'{full} -> {label(starter)}')
        return missing

    def seconds_since_message(self):
        """Seconds (steady clock) since the last recorded message."""
        return time.monotonic() - self.last_message_s

    def destroy(self):
        """Destroy the node."""
        self.node.destroy_node()
