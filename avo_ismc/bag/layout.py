"""
Which recorded topics are which: the vehicles, their commands, statuses and obstacles. No rclpy.

A bag that the orchestrator recorded says what it holds: its run record names the vehicles, and
each vehicle's topics are the interface's (:mod:`avo_ismc.ros.wire.interface`) under its
namespace (``/odom``, or ``/<id>/odom`` in a fleet). Any other bag (``ros2 bag record``) is read
by type and name (:func:`discover`):

* **vehicles**: every ``nav_msgs/msg/Odometry`` topic is one vehicle, except the interface's
  per-obstacle ``obstacles/odom``; its namespace is the topic's, and its id that namespace
  (``vehicle`` at the root). Two odometries in one namespace are ambiguous: name them with
  ``--odom``. ``--odom TOPIC`` (repeatable) names them instead;
* each vehicle's **own topics** (``cmd_vel``, ``cmd_accel``, ``target_vel``, ``wrench``,
  ``guidance/status``, ``controller/status``, ``goal_pose``, ``peer_state``, ...) are the
  interface's names in its namespace; a single vehicle also takes them from the root namespace,
  where a guidance remapped onto an autopilot's odometry (``odom:=/mavros/local_position/odom``)
  publishes its own. ``--command TOPIC`` (repeatable, in the order of ``--odom``) names each
  vehicle's ``cmd_vel``;
* the **obstacles**: ``obstacles/cloud``, or the one ``sensor_msgs/msg/PointCloud2`` topic that
  is not a ``peer_state`` (``--obstacles TOPIC`` names it); without a cloud, the interface's
  ``obstacles/states`` or ``obstacles/odom`` with ``obstacles/markers`` for the radii.

A topic found by its name but of another type is left out, and :attr:`FlightTopics.notes` says
so; one named by an option must be of its type, or the bag is refused (:class:`BagError`).
"""

from dataclasses import dataclass, field
from typing import Dict, List, Optional

from avo_ismc.bag.storage import BagError
from avo_ismc.core.scenario import SINGLE_VEHICLE_ID
from avo_ismc.ros.wire import interface

ODOMETRY = 'nav_msgs/msg/Odometry'
CLOUD = 'sensor_msgs/msg/PointCloud2'
PARAMETER_EVENTS = '/parameter_events'
PARAMETER_EVENT = 'rcl_interfaces/msg/ParameterEvent'
#: each vehicle's topics, by interface key
VEHICLE_KEYS = ('odom', 'cmd_vel', 'cmd_accel', 'target_vel', 'wrench', 'disturbance',
                'guidance_status', 'controller_status', 'plant_status', 'goal_pose',
                'peer_state')
#: the topics every vehicle shares, at the root namespace
SHARED_KEYS = ('obstacle_cloud', 'obstacle_names', 'obstacle_states', 'obstacle_odom',
               'obstacle_markers', 'clock', 'plant_status', 'diagnostics')
#: the obstacle sources, in the order they are preferred
OBSTACLE_SOURCES = ('obstacle_cloud', 'obstacle_states', 'obstacle_odom')


@dataclass
class VehicleTopics:
    """One vehicle: its id, namespace (``/`` or ``/uav1``) and ``{interface key: topic}``."""

    id: str
    namespace: str
    topics: Dict[str, str] = field(default_factory=dict)

    @property
    def odom(self) -> str:
        """Its odometry topic."""
        return self.topics['odom']


@dataclass
class FlightTopics:
    """
    What a bag's topics are (module docstring).

    ``vehicles``: one :class:`VehicleTopics` each; ``shared``: ``{interface key: topic}`` of the
    topics at the root (the obstacles, ``/clock``, ...; ``parameter_events`` too);
    ``obstacles``: the key in ``shared`` of the obstacle source (None: no obstacles);
    ``notes``: topics left out, and why.
    """

    vehicles: List[VehicleTopics]
    shared: Dict[str, str]
    obstacles: Optional[str]
    notes: List[str] = field(default_factory=list)

    def routes(self):
        """Return ``{topic: (vehicle index or None, key)}`` of every topic in use."""
        out = {}
        for name, (index, key) in ((n, (None, k)) for k, n in self.shared.items()):
            out[name] = (index, key)
        for i, vehicle in enumerate(self.vehicles):
            for key, name in vehicle.topics.items():
                out[name] = (i, key)
        return out


def _type(key):
    return PARAMETER_EVENT if key == 'parameter_events' else interface.topic(key).type_name


def _join(namespace, name):
    return '/' + name.lstrip('/') if namespace == '/' else f'{namespace}/{name.lstrip("/")}'


def namespace_of(topic):
    """Return the namespace of a topic name: ``/uav1/odom`` -> ``/uav1``, ``/odom`` -> ``/``."""
    head = topic.rstrip('/').rsplit('/', 1)[0]
    return head or '/'


def _take(bag, notes, found, key, name):
    """Put ``name`` in ``found[key]`` when the bag has it with the interface's type."""
    have = bag.type_of(name)
    if have is None:
        return
    if have != _type(key):
        notes.append(f'{name} left out: it is {have}, not {_type(key)}')
        return
    found[key] = name


def _shared(bag, notes):
    shared = {}
    for key in SHARED_KEYS:
        _take(bag, notes, shared, key, _join('/', interface.topic(key).name))
    _take(bag, notes, shared, 'parameter_events', PARAMETER_EVENTS)
    return shared


def own_layout(bag, vehicle_ids) -> FlightTopics:
    """
    Return the topics of a bag the orchestrator recorded, for the vehicles ``vehicle_ids``.

    Each vehicle's topics are in its namespace
    (:func:`~avo_ismc.ros.wire.interface.vehicle_namespaces`: the root for a fleet of one).
    A bag of earlier versions may have its one listed vehicle under ``/<id>``: it is read there.
    """
    notes = []
    vehicles = []
    for vid, ns in zip(vehicle_ids, interface.vehicle_namespaces(vehicle_ids)):
        if bag.type_of(_join(ns, 'odom')) is None and bag.type_of(_join('/' + vid, 'odom')):
            ns = '/' + vid
        topics = {}
        for key in VEHICLE_KEYS:
            _take(bag, notes, topics, key, _join(ns, interface.topic(key).name))
        if 'odom' not in topics:
            raise BagError(f'{bag.path}: no odometry {_join(ns, "odom")} of vehicle {vid}, '
                           f'which its run record names; topics: {_listing(bag)}')
        vehicles.append(VehicleTopics(vid, ns, topics))
    shared = _shared(bag, notes)
    return FlightTopics(vehicles, shared, _obstacle_source(bag, shared, None, notes), notes)


def _listing(bag, limit=30):
    names = [f'{t.name} ({t.type_name})' for t in sorted(bag.topics.values(),
                                                         key=lambda t: t.name)]
    return ', '.join(names[:limit]) + (', ...' if len(names) > limit else '') or 'none'


def _explicit(bag, option, name, type_name):
    have = bag.type_of(name)
    if have is None:
        raise BagError(f'{bag.path}: {option} {name}: no such topic in the bag; its topics: '
                       f'{_listing(bag)}')
    if have != type_name:
        raise BagError(f'{bag.path}: {option} {name}: the topic is {have}, not {type_name}')
    return name


def _vehicle_id(namespace, taken):
    base = SINGLE_VEHICLE_ID if namespace == '/' else namespace.strip('/')
    vid, n = base, 1
    while vid in taken:
        n += 1
        vid = f'{base}_{n}'
    return vid


def discover(bag, odom=(), obstacles=None, commands=()) -> FlightTopics:
    """
    Return the topics of any bag, found by type and name or named (module docstring).

    Parameters
    ----------
    bag : Bag
        The opened bag (:func:`avo_ismc.bag.storage.open_bag`).
    odom : sequence of str
        ``--odom``: each vehicle's odometry topic (empty: every Odometry topic).
    obstacles : str, optional
        ``--obstacles``: the obstacle cloud's topic.
    commands : sequence of str
        ``--command``: each vehicle's ``cmd_vel``, in the order of ``odom``.

    Returns
    -------
    FlightTopics
        The vehicles, the shared topics and the obstacle source.

    """
    notes = []
    if odom:
        names = [_explicit(bag, '--odom', name, ODOMETRY) for name in odom]
        if len(set(names)) != len(names):
            raise BagError(f'{bag.path}: --odom names a topic twice')
    else:
        obstacle_odom = interface.topic('obstacle_odom').name
        names = sorted(t.name for t in bag.topics.values() if t.type_name == ODOMETRY
                       and not t.name.endswith('/' + obstacle_odom))
        if not names:
            raise BagError(f'{bag.path}: no {ODOMETRY} topic, so no vehicle to analyse; its '
                           f'topics: {_listing(bag)}')
        by_ns = {}
        for name in names:
            by_ns.setdefault(namespace_of(name), []).append(name)
        twice = {ns: found for ns, found in by_ns.items() if len(found) > 1}
        if twice:
            ns, found = next(iter(twice.items()))
            raise BagError(f'{bag.path}: {len(found)} odometries in the namespace {ns} '
                           f'({", ".join(found)}): name each vehicle\'s with --odom')
    if commands and len(commands) != len(names):
        raise BagError(f'{bag.path}: {len(commands)} --command for {len(names)} vehicles: give '
                       'one per --odom, in the same order')
    vehicles, taken = [], set()
    single = len(names) == 1
    for i, name in enumerate(names):
        ns = namespace_of(name)
        vid = _vehicle_id(ns, taken)
        taken.add(vid)
        topics = {'odom': name}
        for key in VEHICLE_KEYS[1:]:
            relative = interface.topic(key).name
            _take(bag, notes, topics, key, _join(ns, relative))
            if key not in topics and single and ns != '/':
                _take(bag, notes, topics, key, _join('/', relative))
        if commands:
            topics['cmd_vel'] = _explicit(bag, '--command', commands[i],
                                          _type('cmd_vel'))
        vehicles.append(VehicleTopics(vid, ns, topics))
    shared = _shared(bag, notes)
    return FlightTopics(vehicles, shared, _obstacle_source(bag, shared, obstacles, notes),
                        notes)


def _obstacle_source(bag, shared, named, notes):
    """Return the key of the obstacle source in ``shared`` (adding a named or found cloud)."""
    if named:
        shared['obstacle_cloud'] = _explicit(bag, '--obstacles', named, CLOUD)
        return 'obstacle_cloud'
    if 'obstacle_cloud' not in shared:
        peer = interface.topic('peer_state').name
        clouds = sorted(t.name for t in bag.topics.values() if t.type_name == CLOUD
                        and not t.name.endswith('/' + peer))
        if len(clouds) == 1:
            shared['obstacle_cloud'] = clouds[0]
        elif len(clouds) > 1:
            notes.append(f'obstacles: {len(clouds)} point clouds ({", ".join(clouds)}) and none '
                         'of them obstacles/cloud: name the obstacles with --obstacles')
    present = [key for key in OBSTACLE_SOURCES if key in shared]
    with_messages = [key for key in present if bag.topics[shared[key]].count]
    return (with_messages or present or [None])[0]
