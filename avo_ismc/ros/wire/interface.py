"""
The topic interface of the system: one table, which the nodes, the recorder and the tests use.

Each :class:`Topic` gives its name, type, publisher and subscribers, its QoS role, its rate and
whether it is recorded. The nodes create their publishers and subscriptions through it
(:func:`topic`), the recorder subscribes to every recorded topic, and the messages the recorder
expects at each stamp of a lockstep run follow from the rates (:func:`expected_messages`). No
topic name is written anywhere else.

Names are relative, so a namespace (``__ns:=/uav1``) moves them all, except the absolute
``/clock`` and ``/diagnostics``.

**Rates.** ``step``: one message per update (per step in lockstep); ``periodic``: one message at
the first update of each period (by stamp, :func:`avo_ismc.core.timebase.due`), the period being
the publisher's parameter ``period_param``; ``per_obstacle``: like periodic, one message per
obstacle; ``event``: now and then (a latched state); ``steady``: on a steady-clock timer.

**QoS roles** (:data:`QOS_ROLES`). This is what the publishers offer, all reliable; a subscription
to an ``external`` input (one that may come from another program) is best effort and volatile in
realtime, so that any publisher matches it (:mod:`avo_ismc.ros.wire.qos` has the whole design):

* ``state``: what a consumer needs the latest of and, in lockstep, every sample of (odometry,
  the obstacle cloud and states, ``/clock``): keep-last ``STREAM_DEPTH``, transient-local, so a
  subscriber that matches late still gets the samples it missed;
* ``command``: cmd_vel, cmd_accel, wrench: the same history, so a lockstep controller that
  matches late still gets step 0. Whether a command is fresh is judged from its stamp against
  the node's clock, never from when it arrived, so a command replayed to a restarted node is
  stale;
* ``status``: per-decision records (target velocity, statuses, disturbance): keep-last
  ``STREAM_DEPTH``, transient-local;
* ``burst``: one message per obstacle (``obstacles/odom``): keep-last ``BURST_DEPTH``,
  transient-local;
* ``visual``: MarkerArrays: keep-last 10, transient-local;

Every topic the recorder counts is transient-local: discovery is matched from both sides
separately, so a subscription may see its publisher before the publisher has matched it, and a
volatile message published in that window would never reach it (a run of 8 vehicles in 27
processes lost one ``disturbance`` of step 0 so, and its recorder could never complete step
0). A transient-local publisher replays its history when the match completes.
* ``scene``: what describes the run and changes rarely (the plant's status, the obstacles'
  names): keep-last 1, transient-local (latched);
* ``diagnostics``: ``/diagnostics``, keep-last 10, volatile;
* ``goal``: ``goal_pose``, keep-last 10, volatile, as RViz's "2D Goal Pose" and nav2 publish it.

Topics whose publisher is :data:`ANYONE` (``/diagnostics``, ``goal_pose``) are recorded but not
part of a run's graph: the recorder does not wait for them.

A subscriber with the default QoS (``ros2 topic echo``: reliable, volatile, depth 10) is
compatible with every one of them. ``STREAM_DEPTH`` holds many steps beyond the recorder's
window of 5 (the plant never runs further ahead of the recorder), so no history overflows in
lockstep.
"""

from dataclasses import dataclass
from typing import Tuple

from avo_ismc.core.timebase import due_in_lockstep, due_phased_in_lockstep, dt_to_ns
from avo_ismc.ros.wire.node_config import (CONTROLLER, GUIDANCE, NODES, OBSTACLES,
                                           per_obstacle_period_s, PLANT, RECORDER, STEPPER,
                                           VEHICLE_NODES)

__all__ = ['CONTROLLER', 'GUIDANCE', 'NODES', 'OBSTACLES', 'PLANT', 'RECORDER', 'Topic',
           'TOPICS', 'topic', 'expected_messages', 'QOS_ROLES']

STREAM_DEPTH = 50
BURST_DEPTH = 10_000


@dataclass(frozen=True)
class QosRole:
    """History depth and durability of a role (every role is reliable and keep-last)."""

    depth: int
    transient_local: bool


QOS_ROLES = {
    'state': QosRole(STREAM_DEPTH, True),
    'command': QosRole(STREAM_DEPTH, True),
    'status': QosRole(STREAM_DEPTH, True),
    'burst': QosRole(BURST_DEPTH, True),
    'visual': QosRole(10, True),
    'scene': QosRole(1, True),
    'diagnostics': QosRole(10, False),
    'goal': QosRole(10, False),
}
#: the publisher of a topic that any node or program may publish (not a node of the graph)
ANYONE = '*'


@dataclass(frozen=True)
class Topic:
    """One topic of the interface; see the module docstring for rates and roles."""

    key: str
    name: str
    type_name: str
    publisher: str
    subscribers: Tuple[str, ...]
    qos: str
    rate: str = 'step'
    period_param: str = ''
    recorded: bool = True
    lockstep_only: bool = False
    final: bool = True          # in lockstep, also sent for the final state (no step follows)
    #                             when its obstacles are there (expected_messages)
    stamp: str = 'header'       # where its stamp is: header, clock (a Clock), first_marker
    external: bool = False      # an input that may come from another program (see QoS roles)

    def __post_init__(self):
        assert self.qos in QOS_ROLES, self.qos
        assert self.rate in ('step', 'periodic', 'per_obstacle', 'event', 'steady'), self.rate


TOPICS = (
    Topic('odom', 'odom', 'nav_msgs/msg/Odometry', PLANT, (GUIDANCE, CONTROLLER), 'state',
          external=True),
    Topic('obstacle_cloud', 'obstacles/cloud', 'sensor_msgs/msg/PointCloud2', OBSTACLES,
          (GUIDANCE,), 'state', external=True),
    Topic('obstacle_names', 'obstacles/names', 'diagnostic_msgs/msg/DiagnosticArray', OBSTACLES,
          (), 'scene', rate='event'),
    Topic('obstacle_states', 'obstacles/states', 'sensor_msgs/msg/MultiDOFJointState', OBSTACLES,
          (), 'state', rate='periodic', period_param='states_period_s', external=True),
    Topic('obstacle_odom', 'obstacles/odom', 'nav_msgs/msg/Odometry', OBSTACLES, (), 'burst',
          rate='per_obstacle', period_param='odometry_period_s', external=True),
    Topic('obstacle_markers', 'obstacles/markers', 'visualization_msgs/msg/MarkerArray',
          OBSTACLES, (), 'visual', rate='periodic', period_param='markers_period_s',
          stamp='first_marker', external=True),
    Topic('goal_pose', 'goal_pose', 'geometry_msgs/msg/PoseStamped', ANYONE, (GUIDANCE,), 'goal',
          rate='event', external=True),
    Topic('cmd_vel', 'cmd_vel', 'geometry_msgs/msg/TwistStamped', GUIDANCE, (CONTROLLER,),
          'command', external=True),
    Topic('cmd_accel', 'cmd_accel', 'geometry_msgs/msg/AccelStamped', GUIDANCE, (CONTROLLER,),
          'command', external=True),
    Topic('peer_state', 'peer_state', 'sensor_msgs/msg/PointCloud2', GUIDANCE, (), 'state',
          external=True),
    Topic('target_vel', 'target_vel', 'geometry_msgs/msg/TwistStamped', GUIDANCE, (), 'status'),
    Topic('guidance_status', 'guidance/status', 'diagnostic_msgs/msg/DiagnosticArray', GUIDANCE,
          (), 'status'),
    Topic('vehicle_markers', 'vehicle/markers', 'visualization_msgs/msg/MarkerArray', GUIDANCE,
          (), 'visual', rate='periodic', period_param='markers_period_s', stamp='first_marker'),
    Topic('wrench', 'wrench', 'geometry_msgs/msg/WrenchStamped', CONTROLLER, (PLANT,), 'command',
          external=True),
    Topic('controller_status', 'controller/status', 'diagnostic_msgs/msg/DiagnosticArray',
          CONTROLLER, (), 'status'),
    Topic('disturbance', 'disturbance', 'geometry_msgs/msg/WrenchStamped', PLANT, (), 'status',
          final=False),
    Topic('clock', '/clock', 'rosgraph_msgs/msg/Clock', STEPPER, (OBSTACLES, PLANT), 'state',
          lockstep_only=True, final=False, stamp='clock', external=True),
    Topic('plant_status', 'plant/status', 'diagnostic_msgs/msg/DiagnosticArray', PLANT,
          (RECORDER,), 'scene', rate='event'),
    Topic('recorder_progress', 'recorder/progress', 'rosgraph_msgs/msg/Clock', RECORDER,
          (STEPPER,), 'command', rate='event', recorded=False, lockstep_only=True, stamp='clock'),
    Topic('diagnostics', '/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', ANYONE, (),
          'diagnostics', rate='steady'),
)
_BY_KEY = {t.key: t for t in TOPICS}


def topic(key) -> Topic:
    """Return the topic of the table called ``key``."""
    return _BY_KEY[key]


def vehicle_topic_name(key, vehicle_id) -> str:
    """Return the full name of vehicle ``vehicle_id``'s topic ``key``: ``/<id>/<name>``."""
    name = topic(key).name
    if name.startswith('/'):
        raise ValueError(f'{name} is shared by every vehicle, not under /{vehicle_id}')
    return f'/{vehicle_id}/{name}'


def vehicle_namespaces(vehicle_ids):
    """
    Return the namespace of each vehicle of a run: ``/<id>``, or the root for a fleet of one.

    One vehicle flies as a fleet of one, with the topics a user's own nodes would have
    (``/odom``, ``/cmd_vel``, ...); several each have their own namespace.
    """
    return [ROOT] if len(vehicle_ids) == 1 else [ROOT + v for v in vehicle_ids]


def full_name(namespace, name) -> str:
    """Return the full name of a node or relative topic ``name`` in ``namespace`` (``/uav1``)."""
    return f'{namespace.rstrip("/")}/{name}'


def namespaced(key, namespace) -> str:
    """Return the full name of topic ``key`` in ``namespace`` (an absolute one stays as it is)."""
    name = topic(key).name
    return name if name.startswith('/') else full_name(namespace, name)


def open_topics(namespaces):
    """
    Return ``[(full name, topic)]`` of the recorded topics that :data:`ANYONE` may publish.

    Each of the vehicles' ``namespaces`` has its own relative ones.
    """
    out = []
    for t in TOPICS:
        if t.publisher != ANYONE or not t.recorded:
            continue
        if t.name.startswith('/'):
            out.append((t.name, t))
        else:
            out += [(namespaced(t.key, ns), t) for ns in namespaces]
    return out


def recorded_topics(realtime=False):
    """Return the topics the recorder records (``/clock`` only in lockstep)."""
    return [t for t in TOPICS if is_recorded(t, realtime)]


def is_recorded(t: Topic, realtime=False) -> bool:
    """Whether the recorder records topic ``t`` (``/clock`` only in lockstep)."""
    return t.recorded and not (realtime and t.lockstep_only)


def topic_periods(node_parameters, n_obstacles=0):
    """
    Return ``{topic key: period [s]}`` of the periodic topics.

    ``node_parameters`` maps a node name to its ``{parameter: value}``; the period of a topic
    is its publisher's ``period_param`` (for one message per obstacle, at least
    ``n / odometry_max_rate_hz``: :func:`~avo_ismc.ros.wire.node_config.per_obstacle_period_s`).
    """
    out = {}
    for t in TOPICS:
        if t.period_param:
            values = node_parameters[t.publisher]
            out[t.key] = float(values[t.period_param])
            if t.rate == 'per_obstacle':
                out[t.key] = per_obstacle_period_s(out[t.key], values['odometry_max_rate_hz'],
                                                   n_obstacles)
    return out


#: what each vehicle sends of a final state without obstacles: its plant publishes the
#: odometry, and its guidance announces that state to its peers
FINAL_MESSAGES = ('odom', 'peer_state')


def expected_messages(t_ns, dt_s, periods_s, n_obstacles, final=False, n_vehicles=1,
                      publishers=None, lookahead_steps=0):
    """
    Return how many recorded messages carry stamp ``t_ns`` in a lockstep run.

    ``periods_s`` is :func:`topic_periods` of the nodes' parameters; each vehicle's own topics
    count once per vehicle (``n_vehicles``). Event topics are not counted. ``publishers``:
    count only the topics of those nodes.

    ``final`` is True for the final state: the lockstep stepper sends no ``/clock`` for it, so
    nothing steps from it. Without the obstacle publisher's lookahead (``lookahead_steps`` 0)
    its obstacles never come, and each vehicle sends only :data:`FINAL_MESSAGES`; with it they
    came on the previous ``/clock``, each guidance decides at the final state too, and every
    topic flagged ``final`` is sent (not the disturbance, as no step follows).
    """
    if final and not lookahead_steps:
        return n_vehicles * len(FINAL_MESSAGES)
    dt_ns = dt_to_ns(dt_s)
    count = 0
    for t in recorded_topics():
        if publishers is not None and t.publisher not in publishers:
            continue
        times = n_vehicles if is_vehicle_topic(t) else 1
        if t.rate == 'step':
            count += 0 if final and not t.final else times
        elif t.rate == 'periodic':
            count += times * bool(due_in_lockstep(t_ns, dt_ns, dt_to_ns(periods_s[t.key])))
        elif t.rate == 'per_obstacle':
            count += int(due_phased_in_lockstep(t_ns, dt_ns, dt_to_ns(periods_s[t.key]),
                                                n_obstacles).sum())
    return count


# ----------------------------------------------------------------------------- the graph

#: The nodes of the graph as (namespace, name); the root namespace is '/'.
ROOT = '/'


@dataclass(frozen=True)
class Edge:
    """One topic in a run's graph: its full name, its row, its publisher and subscribers."""

    full_name: str
    topic: Topic
    publisher: Tuple[str, str]
    subscribers: Tuple[Tuple[str, str], ...]


def is_vehicle_topic(t: Topic) -> bool:
    """Whether each vehicle of a fleet has its own ``t`` (in its namespace)."""
    return t.publisher in VEHICLE_NODES and not t.name.startswith('/')


def run_graph(ids, realtime=False):
    """
    Return the graph of a run of the vehicles ``ids`` (:func:`vehicle_namespaces`).

    Each vehicle's plant, guidance and controller in its namespace, with the peers' guidance
    as subscribers of its ``peer_state``, and the obstacle publisher at the root. In lockstep
    the lockstep stepper (root) publishes ``/clock`` (to the obstacle publisher and every
    plant) and the run's ``/plant/status``, and subscribes to every odom; the plants publish no
    status. In realtime there is neither ``/clock`` nor a stepper: each plant says when it
    started and arrived on its ``plant/status``, and the obstacle publisher starts with the
    first vehicle's.
    """
    out = []
    namespaces = vehicle_namespaces(ids)
    for t in TOPICS:
        if t.publisher not in NODES + (STEPPER,) or (realtime and t.lockstep_only):
            continue
        if is_vehicle_topic(t):
            if t.key == 'plant_status' and not realtime:
                continue
            for vid, ns in zip(ids, namespaces):
                subs = [(ns, s) for s in t.subscribers if s in NODES]
                if t.key == 'odom' and not realtime:
                    subs.append((ROOT, STEPPER))
                elif t.key == 'peer_state':
                    subs += [(o_ns, GUIDANCE) for o, o_ns in zip(ids, namespaces) if o != vid]
                elif t.key == 'plant_status' and ns == namespaces[0]:
                    subs.append((ROOT, OBSTACLES))
                out.append(Edge(namespaced(t.key, ns), t, (ns, t.publisher), tuple(subs)))
        elif t.key == 'clock':
            out.append(Edge(t.name, t, (ROOT, STEPPER),
                            ((ROOT, OBSTACLES),) + tuple((ns, PLANT) for ns in namespaces)))
        else:
            subs = tuple((ns, s) for ns in namespaces for s in t.subscribers if s in NODES)
            out.append(Edge(namespaced(t.key, ROOT), t, (ROOT, t.publisher), subs))
    if not realtime:
        status = topic('plant_status')
        out.append(Edge(namespaced(status.key, ROOT), status, (ROOT, STEPPER), ()))
    return out
