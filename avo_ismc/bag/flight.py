"""
Read a recorded flight, any rosbag2 bag, into a run's series in bounded memory. No rclpy.

:func:`read_flight` reads a bag that the orchestrator recorded (its run record says what the
run was) or any other (``ros2 bag record`` of your vehicle, estimator and tracker): the topics
are found as :mod:`avo_ismc.bag.layout` says, the method's parameters as
:mod:`avo_ismc.bag.run_parameters` says. Every message goes through the same checks as in the
nodes (:mod:`avo_ismc.ros.wire.validation`: the frame, NaN, absurd magnitudes, stamps out of
order, the cloud's layout); what they reject is counted per topic and kind and left out, as the
nodes leave it out. A vehicle whose odometry is all in another frame than the world frame is
refused, by topic.

It reads the bag twice:

1. every topic but the obstacles: the vehicles' odometry, commands, statuses, goals, the
   parameters. These are small (a few numbers per message), and kept whole, in arrays;
2. the obstacles only, one update at a time. Each update (a cloud: every obstacle at once; an
   ``obstacles/odom``: one) is taken for the rows from its stamp to the next one's, each
   obstacle moved at its recorded velocity from its stamp to the row's (as the reader of a
   realtime run must: the clouds and the odometry are not stamped together), and reduced there
   to every vehicle's clearance to its nearest obstacle, with the obstacle named
   (:class:`~avo_ismc.core.metrics.ClearanceAccumulator`). Only that is kept, unless the
   caller keeps the obstacles' whole series (``keep_obstacles``), which the tests and the
   figure of every obstacle's distance want.

So what a flight costs in memory grows with its rows times its vehicles, not with its
obstacles: a ten-minute flight at 100 Hz among 1,000 obstacles keeps about 25 MB.

The rows are the odometry stamps of the vehicle heard longest (:mod:`avo_ismc.bag.series`).
"""

from dataclasses import dataclass, field, replace
import os
from typing import Dict, List, Optional

import numpy as np
import yaml

from avo_ismc.bag import run_parameters as rp
from avo_ismc.bag.flight_streams import AGE_KEYS, FirstPass, ObstaclePass, stamp_ns
from avo_ismc.bag.layout import discover, FlightTopics, own_layout
from avo_ismc.bag.recording import FAULTS_METADATA, RUN_METADATA
from avo_ismc.bag.series import held_rows, odom_rows, row_stamps
from avo_ismc.bag.storage import BagError, open_bag
from avo_ismc.core.scenario import Scenario, scenario_from_dict, ScenarioError, VehicleSpec
from avo_ismc.core.simulation import RunResult
from avo_ismc.core.timebase import dt_to_ns
from avo_ismc.ros.inputs import deadlines
from avo_ismc.ros.wire import interface
from avo_ismc.ros.wire.node_config import CONTROLLER, GUIDANCE, PLANT

__all__ = ['Flight', 'FlightSetup', 'read_flight', 'Recording', 'setup', 'stamp_ns',
           'VehicleRecord']

#: libyaml's loader where PyYAML has it: a scenario of 1,000 obstacles in a fifth of the memory
_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
#: at most this many obstacle rows x columns are kept whole by ``keep_obstacles='auto'``
KEEP_BUDGET = 250_000


@dataclass
class Recording:
    """
    What a bag adds to a run's series.

    ``run``: the orchestrator's run metadata record (empty for another recorder's bag);
    ``counts``: messages per topic; ``metadata``: rosbag2's metadata.yaml; ``deadlines``
    (realtime runs of the orchestrator): per node, the figures of
    :func:`avo_ismc.ros.inputs.deadlines.replay` of its outputs; ``faults``: what
    :func:`read_faults` gives (None: no fault rehearsed).
    """

    run: dict
    counts: dict
    metadata: dict
    deadlines: dict
    faults: Optional[dict] = None


@dataclass
class VehicleRecord:
    """
    What a flight's analysis reports of one vehicle beyond the run's series.

    ``topics``: its topics by interface key; ``parameters``: its
    :class:`~avo_ismc.bag.run_parameters.FlightParameters`; ``ages``: ``{odom_age_ms,
    obstacles_age_ms, latency_ms}`` arrays of its decisions (realtime ``guidance/status``);
    ``goals``: ``[(stamp, position)]`` of its ``goal_pose``; ``commands``: whether its
    ``cmd_vel`` is recorded.
    """

    id: str
    topics: Dict[str, str]
    parameters: rp.FlightParameters
    ages: Dict[str, np.ndarray] = field(default_factory=dict)
    goals: list = field(default_factory=list)


@dataclass
class Flight:
    """
    A flight read back: its run (:class:`~avo_ismc.core.simulation.RunResult`) and the rest.

    ``own``: the orchestrator recorded it (its run record describes the run); ``vehicles``:
    one :class:`VehicleRecord` each, in the run's vehicle order; ``topics``: what the topics
    are (:class:`~avo_ismc.bag.layout.FlightTopics`); ``rejected``: ``{topic: {kind: count}}``
    of the messages the checks refused; ``refused``: the vehicles left out, and why;
    ``missing``: what the bag lacks for some of the metrics (``obstacles``, ``commands``);
    ``notes``: what else a reader should know.
    """

    run: RunResult
    own: bool
    vehicles: List[VehicleRecord]
    topics: FlightTopics
    rejected: Dict[str, Dict[str, int]]
    refused: List[str]
    missing: List[str]
    notes: List[str]
    parameter_events: Dict[str, list] = field(default_factory=dict)


def _dt_s(t_ns, scenario_dt):
    if scenario_dt:
        return scenario_dt
    if len(t_ns) > 1:
        return float(np.median(np.diff(t_ns))) * 1e-9
    return 0.01


def read_flight(path, odom=(), obstacles=None, commands=(), world_frame=None, params_file=None,
                keep_obstacles='auto') -> Flight:
    """
    Read the flight recorded at ``path`` (module docstring); :class:`BagError` if it cannot.

    Parameters
    ----------
    path : str
        A bag directory, or one ``.mcap`` or ``.db3`` file.
    odom, obstacles, commands
        The topics ``--odom`` (each vehicle's), ``--obstacles`` and ``--command`` name
        (:func:`avo_ismc.bag.layout.discover`); by default they are found.
    world_frame : str, optional
        The frame every input must be in; by default the guidance's ``world_frame``
        parameter, ``world``.
    params_file : str, optional
        A node parameters file, whose values come first (:mod:`.run_parameters`).
    keep_obstacles : bool or 'auto'
        Keep the obstacles' whole series in the run (``auto``: where they are few enough,
        :data:`KEEP_BUDGET`, and the bag is the orchestrator's).

    Returns
    -------
    Flight
        The run and what the bag adds.

    """
    with open_bag(path) as bag:
        return _read(bag, odom, obstacles, commands, world_frame, params_file, keep_obstacles)


def _own_scenario(path, record):
    try:
        return scenario_from_dict(yaml.load(record['scenario'], Loader=_LOADER),
                                  source=f'{path} run metadata')
    except (KeyError, yaml.YAMLError, ScenarioError) as exc:
        raise BagError(f'{path}: the run metadata has no readable scenario: {exc}') from None


@dataclass
class FlightSetup:
    """
    What a bag is, before its messages are read: what :func:`setup` finds.

    ``own``: the orchestrator recorded it, and its ``record`` (the run metadata) and
    ``scenario`` describe the run; ``records``: every MCAP metadata record; ``topics``: what
    the topics are; ``content``: the parsed ``--params`` file (None: none); ``sections``: the
    run record's parameters of every node (None: none); ``world``: the world frame.
    """

    own: bool
    record: Optional[dict]
    records: dict
    scenario: Optional[Scenario]
    topics: FlightTopics
    content: Optional[dict]
    sections: Optional[dict]
    world: str

    def parameters(self, vehicle_index, first_status, events):
        """Resolve the parameters of vehicle ``vehicle_index`` (:mod:`.run_parameters`)."""
        vehicles = self.topics.vehicles
        ns = guidance_namespace(vehicles[vehicle_index], len(vehicles) == 1)
        return _parameters(ns, first_status, self.content, self.sections, events)


def setup(bag, odom=(), obstacles=None, commands=(), world_frame=None, params_file=None):
    """Return the :class:`FlightSetup` of an opened bag with the options of :func:`read_flight`."""
    records = bag.records()
    record = records.get(RUN_METADATA)
    own = record is not None and not (odom or obstacles or commands)
    scenario = _own_scenario(bag.path, record) if own else None
    if own:
        topics = own_layout(bag, [v.id for v in scenario.vehicles])
    else:
        topics = discover(bag, odom, obstacles, commands)
    content = rp.load_parameters_file(params_file) if params_file else None
    sections = rp.record_sections(record)
    world = world_frame
    # the world frame: the option, else the guidance's parameter, else 'world'
    if world is None:
        ns = guidance_namespace(topics.vehicles[0], len(topics.vehicles) == 1)
        given = (rp.file_parameters(content, interface.full_name(ns, GUIDANCE))
                 if content is not None else {})
        if 'world_frame' not in given:
            given = rp.record_node(sections, ns, GUIDANCE) or {}
        world = str(given.get('world_frame', 'world'))
    return FlightSetup(own, record, records, scenario, topics, content, sections, world)


def _read(bag, odom, obstacles, commands, world_frame, params_file, keep_obstacles):
    found = setup(bag, odom, obstacles, commands, world_frame, params_file)
    own, record, records, scenario = found.own, found.record, found.records, found.scenario
    topics, content, sections, world = found.topics, found.content, found.sections, found.world
    pass1 = FirstPass(bag, topics, world).run()
    notes = list(bag.notes) + list(topics.notes)
    parameters = [found.parameters(i, s.first_status, pass1.events)
                  for i, s in enumerate(pass1.vehicles)]
    # refuse the vehicles none of whose odometry is in the world frame
    refused, kept = [], []
    for i, (vehicle, series) in enumerate(zip(topics.vehicles, pass1.vehicles)):
        if len(series.odom):
            kept.append(i)
        elif series.wrong_frame:
            refused.append(f'{vehicle.odom}: every odometry ({series.wrong_frame}) is in another '
                           f'frame than the world frame {world!r} (--world-frame)')
        else:
            refused.append(f'{vehicle.odom}: no odometry that the checks accept '
                           f'({_kinds(pass1.rejections.counts.get(vehicle.odom, {}))})')
    if not kept:
        raise BagError(f'{bag.path}: no vehicle to analyse: ' + '; '.join(refused))
    if own and len(kept) < len(topics.vehicles):
        raise BagError(f'{bag.path}: ' + '; '.join(refused))
    vehicles = [topics.vehicles[i] for i in kept]
    series = [pass1.vehicles[i] for i in kept]
    parameters = [parameters[i] for i in kept]
    odoms = [s.odom.table() for s in series]
    t_ns = row_stamps(odoms)
    if own and content is not None:
        scenario = _with_guidance(scenario, parameters[0].params)
    if not own:
        scenario = _flight_scenario(bag.path, vehicles, parameters, odoms, series, t_ns)
    dt_s = _dt_s(t_ns, scenario.params.simulation.dt_s if own else None)
    dt_ns = dt_to_ns(dt_s)
    states = [odom_rows(t_ns, o, dt_ns) for o in odoms]
    n = len(vehicles)
    r = np.stack([p for p, _ in states], axis=1).reshape(len(t_ns), n, 3)
    v = np.stack([w for _, w in states], axis=1).reshape(len(t_ns), n, 3)
    specs = scenario.vehicles
    radius = np.array([s.radius_m for s in specs], dtype=float)
    missing = []
    obstacle_ids = tuple(o.id for o in scenario.obstacles) if own else ()
    if topics.obstacles is None:
        missing.append('obstacles')
        obstacle_ids = ()
    keep = keep_obstacles
    if keep == 'auto':
        keep = own and len(t_ns) * len(obstacle_ids) <= KEEP_BUDGET
    radii = ({o.id: o.radius_m for o in scenario.obstacles} if own else dict(pass1.radii))
    pass2 = ObstaclePass(bag, topics, world, t_ns, r, radius, obstacle_ids, pass1.names, radii,
                         parameters[0].node.default_obstacle_radius_m, bool(keep))
    if topics.obstacles is not None:
        pass2.run(pass1.rejections)
        if not pass2.stamps:
            missing.append('obstacles')
    clearance = pass2.acc.result()
    if not any(len(s.vectors['cmd_vel']) for s in series):
        missing.append('commands')

    def stack(fn, width=3):
        return np.stack([fn(s) for s in series], axis=1).reshape(len(t_ns), n, width)

    def vectors(key):
        return stack(lambda s: held_rows(t_ns, s.vectors[key].table()))

    starts = [s.start_ns for s in series if s.start_ns is not None]
    starts += [pass1.shared_start_ns] if pass1.shared_start_ns is not None else []
    start_ns = min(starts) if starts else (int(t_ns[0]) if len(t_ns) else 0)
    target = np.array([s.target_position_m for s in specs], dtype=float)
    tol = scenario.params.simulation.target_tolerance_m
    m = len(obstacle_ids) if keep else 0
    counts = {name: info.count for name, info in bag.topics.items() if info.count}
    realtime = own and record.get('mode') == 'realtime'
    recording = Recording(
        record or {}, counts, _metadata_yaml(bag.path),
        _deadlines(series, vehicles, pass2.stamps, sections, start_ns) if realtime else {},
        read_faults_record(records.get(FAULTS_METADATA)))
    methods = tuple((s.method or (record or {}).get('method')) if own else p.method
                    for s, p in zip(specs, parameters))
    run = RunResult(
        scenario=scenario, methods=methods, ids=tuple(s.id for s in specs), t_ns=t_ns,
        t=(t_ns - start_ns) / 1e9, r=r, v=v, v_bar=vectors('cmd_vel'),
        v_bar_dot=vectors('cmd_accel'), v_check=vectors('target_vel'),
        v_pref=np.full((len(t_ns), n, 3), np.nan), u=vectors('wrench'), d=vectors('disturbance'),
        admissible=stack(lambda s: held_rows(t_ns, s.admissible.table(), 1), 1)[..., 0],
        obstacle_ids=obstacle_ids if keep else (),
        obstacle_position=(pass2.position if keep else np.zeros((len(t_ns), 0, 3))),
        obstacle_velocity=(pass2.velocity if keep else np.zeros((len(t_ns), 0, 3))),
        obstacle_radius=(np.array([radii[i] for i in obstacle_ids], dtype=float)[:m] if keep
                         else np.zeros(0)),
        radius=radius, target=target,
        reached=bool((np.linalg.norm(r - target[None], axis=-1) <= tol).all(axis=1).any()),
        recording=recording, clearance=clearance)
    records_out = []
    for vehicle, s, p in zip(vehicles, series, parameters):
        ages = s.ages.table()
        records_out.append(VehicleRecord(
            vehicle.id, dict(vehicle.topics), p,
            {k: ages.values[:, j] for j, k in enumerate(AGE_KEYS)} if len(ages) else {},
            list(s.goals)))
    return Flight(run, own, records_out, topics, pass1.rejections.counts, refused, missing,
                  notes, pass1.events)


def _kinds(counts):
    return ', '.join(f'{n} {kind}' for kind, n in sorted(counts.items())) or 'none at all'


def guidance_namespace(vehicle, alone):
    """
    Return the namespace of a vehicle's guidance node.

    Where its ``guidance/status`` is (a single guidance in the root namespace, remapped onto an
    autopilot's odometry, publishes ``/guidance/status`` beside ``/mavros/.../odom``); else
    the vehicle's namespace.
    """
    status = vehicle.topics.get('guidance_status')
    if status is not None:
        head = status[:-len('/guidance/status')] if status.endswith('/guidance/status') else ''
        return head or '/'
    return '/' if alone else vehicle.namespace


def _parameters(ns, first_status, content, sections, events):
    """Resolve the parameters of the vehicle whose guidance is in ``ns`` (.run_parameters)."""
    g_fqn, c_fqn = interface.full_name(ns, GUIDANCE), interface.full_name(ns, CONTROLLER)

    def from_events(name):
        merged = {}
        for _t, changes in events.get(name, []):
            merged.update(changes)
        return merged or None

    status = rp.status_parameters(first_status or {})
    return rp.resolve(
        file_guidance=rp.file_parameters(content, g_fqn) if content is not None else None,
        file_controller=rp.file_parameters(content, c_fqn) if content is not None else None,
        record_guidance=rp.record_node(sections, ns, GUIDANCE),
        record_controller=rp.record_node(sections, ns, CONTROLLER),
        events_guidance=from_events(g_fqn), events_controller=from_events(c_fqn),
        status=status or None)


def _with_guidance(scenario, guidance):
    return replace(scenario, params=replace(scenario.params, guidance=guidance))


def _flight_scenario(path, vehicles, parameters, odoms, series, t_ns):
    """Return a scenario for a flight that no run record describes: its vehicles, as flown."""
    dt = (float(np.median(np.diff(t_ns))) * 1e-9) if len(t_ns) > 1 else 0.01
    dt = min(max(dt, 1e-6), 1.0)            # the range of SimulationParams.dt_s
    specs = []
    for vehicle, p, odom, s in zip(vehicles, parameters, odoms, series):
        target = p.target
        if s.goals:                             # flying to its goals: the last one
            target = s.goals[-1][1]
        start = odom.values[0] if len(odom) else np.zeros(6)
        specs.append(VehicleSpec(vehicle.id, tuple(start[:3]), tuple(start[3:]),
                                 tuple(float(x) for x in target), p.radius_m, p.method))
    params = parameters[0].method_params(dt)
    return Scenario(name=os.path.basename(os.path.normpath(path)), params=params,
                    vehicles=tuple(specs), obstacles=())


def _metadata_yaml(path):
    meta = os.path.join(path, 'metadata.yaml')
    if os.path.isdir(path) and os.path.isfile(meta):
        try:
            with open(meta, encoding='utf-8') as f:
                return (yaml.safe_load(f) or {}).get('rosbag2_bagfile_information', {})
        except (OSError, yaml.YAMLError):
            return {}
    return {}


def read_faults_record(record):
    """
    Return the faults a run rehearsed (``orchestrator --fault``) from its record, or None.

    ``{'events': [[seconds of the run, what happened]], 'lost': {vehicle: why}}``.
    """
    if record is None:
        return None
    return {key: yaml.safe_load(record.get(key, '')) or empty
            for key, empty in (('events', []), ('lost', {}))}


def _deadlines(series, vehicles, cloud_stamps, sections, start_ns):
    """
    Per node, the deadline figures of its outputs from the start of a realtime run.

    Keyed by node name; in a fleet each vehicle's nodes are keyed ``<id>/<node>``.
    """
    def period(namespace, node, key='rate_hz'):
        values = rp.record_node(sections, namespace, node) or {}
        if key == 'dt_s':       # the plant: its rate_hz (0 or absent: one update per step)
            return 1.0 / values['rate_hz'] if values.get('rate_hz') else values['dt_s']
        return 1.0 / values.get(key, 100.0)

    out = {'obstacle_publisher': deadlines.replay([t for t in cloud_stamps if t >= start_ns],
                                                  period('/', 'obstacle_publisher'))}
    for vehicle, s in zip(vehicles, series):
        ns = vehicle.namespace
        key = '' if ns == '/' else f'{vehicle.id}/'
        odom = s.odom.table().stamps
        out[key + PLANT] = deadlines.replay(odom[odom >= start_ns], period(ns, PLANT, 'dt_s'))
        for node, stream in s.outputs.items():
            table = stream.table()
            if not len(table):
                continue
            after = table.stamps >= start_ns
            out[key + node] = deadlines.replay(table.stamps[after], period(ns, node),
                                               table.values[after, 0] > 0.5,
                                               table.values[after, 1])
    return out
