"""
Read an avo_ismc run back from its rosbag2 MCAP bag: a :class:`~.core.simulation.RunResult`.

No rclpy: messages are decoded with ``mcap_ros2`` from the schemas stored in the file. What
describes the run (the scenario, with the targets, v_max, the radii and the obstacles; the
method; the nodes' parameters) comes from the bag's run metadata record
(:data:`avo_ismc.bag.recording.RUN_METADATA`), never from visualisation topics.

Topics are routed by namespace: ``/<id>/...`` to vehicle ``<id>`` of a scenario that lists its
vehicles, the rest (the obstacles, ``/clock``, the plant's ``/plant/status`` in lockstep) to the
root; the root namespace is the single vehicle of a scenario that lists none. Rows are the
``odom`` stamps of the vehicle heard longest, from the first at which every vehicle has one (in
lockstep every step, the same for all). Each vehicle's odometry is interpolated to a row
between the two around it (a realtime fleet's plants run on timers of their own), and every
other topic is aligned by sample and hold: row k holds the latest message stamped at or before
t_k (in lockstep, the one stamped t_k), and NaN before the first one.
"""

from dataclasses import dataclass
import glob
import os
from typing import Optional

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import yaml

from avo_ismc.bag.recording import FAULTS_METADATA, recover_metadata, RUN_METADATA
from avo_ismc.core.scenario import scenario_from_dict, SINGLE_VEHICLE_ID
from avo_ismc.core.simulation import RunResult
from avo_ismc.ros.inputs import deadlines
from avo_ismc.ros.wire import obstacle_cloud
from avo_ismc.ros.wire.interface import TOPICS


class BagError(ValueError):
    """A bag that cannot be read as an avo_ismc run; the message says why."""


def stamp_ns(stamp) -> int:
    """Convert a decoded builtin_interfaces/Time to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _vec(v):
    return (v.x, v.y, v.z)


@dataclass
class Recording:
    """
    What a bag adds to a run's series.

    ``run``: the run metadata record; ``counts``: messages per topic; ``metadata``: rosbag2's
    metadata.yaml; ``deadlines`` (realtime runs): per node, the figures of
    :func:`avo_ismc.ros.inputs.deadlines.replay` of its outputs; ``faults``: what
    :func:`read_faults` gives (None: no fault rehearsed).
    """

    run: dict
    counts: dict
    metadata: dict
    deadlines: dict
    faults: Optional[dict] = None


def mcap_files(bag_dir):
    """Return the .mcap files of a bag directory (from metadata.yaml when present)."""
    meta = os.path.join(bag_dir, 'metadata.yaml')
    if os.path.isfile(meta):
        with open(meta, encoding='utf-8') as f:
            info = yaml.safe_load(f)['rosbag2_bagfile_information']
        return [os.path.join(bag_dir, p) for p in info['relative_file_paths']], info
    return sorted(glob.glob(os.path.join(bag_dir, '*.mcap'))), {}


def iter_messages(bag_dir):
    """Yield ``(topic, log_time_ns, decoded message)`` of every message, in log-time order."""
    files, _ = mcap_files(bag_dir)
    for path in files:
        with open(path, 'rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _schema, channel, message, decoded in reader.iter_decoded_messages(
                    log_time_order=True):
                yield channel.topic, message.log_time, decoded


def read_metadata(bag_dir, name):
    """Return a bag's MCAP metadata record ``name`` (None without one)."""
    files, _ = mcap_files(bag_dir)
    for path in files:
        try:
            with open(path, 'rb') as f:
                for record in make_reader(f).iter_metadata():
                    if record.name == name:
                        return dict(record.metadata)
        except Exception:       # noqa: S110 (no summary: a killed recorder; read it as a stream)
            pass
        found = recover_metadata(path).get(name)
        if found is not None:
            return found
    return None


def read_faults(bag_dir):
    """
    Return the faults a run rehearsed (``orchestrator --fault``), or None.

    ``{'events': [[seconds of the run, what happened]], 'lost': {vehicle: why}}``.
    """
    record = read_metadata(bag_dir, FAULTS_METADATA)
    if record is None:
        return None
    return {key: yaml.safe_load(record.get(key, '')) or empty
            for key, empty in (('events', []), ('lost', {}))}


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


class _Series:
    """What read_run collects, per topic key: the dispatch table :attr:`HANDLERS`."""

    VECTORS = {'cmd_vel': lambda m: _vec(m.twist.linear),
               'target_vel': lambda m: _vec(m.twist.linear),
               'cmd_accel': lambda m: _vec(m.accel.linear),
               'wrench': lambda m: _vec(m.wrench.force),
               'disturbance': lambda m: _vec(m.wrench.force)}

    def __init__(self):
        self.odom, self.obstacles, self.status = {}, {}, {}
        self.clouds, self.names = {}, {}
        self.unreadable = 0
        self.start_ns = None
        self.outputs = {}           # node -> [(stamp, fresh, latency_s)] of its status topic
        self.vectors = {k: {} for k in self.VECTORS}
        self.handlers = {'odom': self._odom, 'obstacle_states': self._states,
                         'obstacle_odom': self._obstacle_odom, 'obstacle_cloud': self._cloud,
                         'obstacle_names': self._names, 'guidance_status': self._guidance,
                         'controller_status': self._controller, 'plant_status': self._plant}

    def take(self, key, msg):
        if key in self.VECTORS:
            self.vectors[key][stamp_ns(msg.header.stamp)] = self.VECTORS[key](msg)
        elif key in self.handlers:
            self.handlers[key](msg)

    def _odom(self, msg):
        p = msg.pose.pose.position
        self.odom[stamp_ns(msg.header.stamp)] = ((p.x, p.y, p.z), _vec(msg.twist.twist.linear))

    def _states(self, msg):
        self.obstacles[stamp_ns(msg.header.stamp)] = {
            name: (_vec(tf.translation), _vec(tw.linear))
            for name, tf, tw in zip(msg.joint_names, msg.transforms, msg.twist)}

    def _obstacle_odom(self, msg):
        p = msg.pose.pose.position
        self.obstacles.setdefault(stamp_ns(msg.header.stamp), {})[msg.child_frame_id] = (
            (p.x, p.y, p.z), _vec(msg.twist.twist.linear))

    def _cloud(self, msg):
        try:
            self.clouds[stamp_ns(msg.header.stamp)] = obstacle_cloud.unpack(
                [(f.name, f.offset, f.datatype, f.count) for f in msg.fields], msg.height,
                msg.width, msg.point_step, msg.row_step, bytes(msg.data), msg.is_bigendian)[:3]
        except obstacle_cloud.LayoutError:
            self.unreadable += 1    # a malformed cloud on the wire, as the nodes saw it

    def _names(self, msg):
        if msg.status:
            self.names.update({int(kv.key): kv.value for kv in msg.status[0].values})

    def _values(self, msg):
        return {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}

    def _output(self, node, msg, values, fresh):
        latency = float(values.get('latency_ms', 'nan')) * 1e-3
        self.outputs.setdefault(node, []).append((stamp_ns(msg.header.stamp), fresh, latency))

    def _guidance(self, msg):
        values = self._values(msg)
        self.status[stamp_ns(msg.header.stamp)] = (values.get('admissible') == 'true',)
        self._output('guidance', msg, values, not values.get('stale_inputs'))

    def _controller(self, msg):
        values = self._values(msg)
        self._output('velocity_controller', msg, values,
                     values.get('command_stale') != 'true' and values.get('odom_stale') != 'true')

    def _plant(self, msg):
        if self._values(msg).get('finished') == 'false' and self.start_ns is None:
            self.start_ns = stamp_ns(msg.header.stamp)


def _rows(t_ns, table, width=3):
    """Sample and hold: row k gets the latest value stamped at or before t_k."""
    out = np.full((len(t_ns), width), np.nan)
    if table:
        stamps = np.array(sorted(table), dtype=np.int64)
        values = np.array([table[s] for s in stamps], dtype=float).reshape(len(stamps), width)
        idx = np.searchsorted(stamps, t_ns, side='right') - 1
        out[idx >= 0] = values[idx[idx >= 0]]
    return out


def _row_stamps(odoms):
    """
    Return the rows' stamps: the odometry stamps of the vehicle heard longest.

    Of the vehicle whose last odometry is the latest (the first listed on ties), from the first
    stamp at which every vehicle has odometry. In lockstep, and for one vehicle, these are every
    vehicle's stamps; in a realtime fleet the plants run on timers of their own.
    """
    if not all(odoms):
        return np.zeros(0, dtype=np.int64)
    longest = max(range(len(odoms)), key=lambda i: (max(odoms[i]), -i))
    first = max(min(table) for table in odoms)
    return np.array(sorted(t for t in odoms[longest] if t >= first), dtype=np.int64)


#: the longest gap between two odometries across which a vehicle's rows are interpolated [s]
INTERPOLATION_GAP_S = 1.0


def _odom_rows(t_ns, odom, dt_ns):
    """
    Rows (K+1, 3) of position and velocity of one vehicle at the stamps ``t_ns``.

    At its own stamps, a row is the odometry itself. Between two of its odometries at most
    :data:`INTERPOLATION_GAP_S` apart, a row is interpolated linearly between them (a plant on
    a timer of its own, as in a realtime fleet, stamps other times than the rows', and one that
    catches up after a stall publishes only the last of the steps it took). After its last
    odometry, a row is moved on at that velocity for at most two periods, and held after that
    (a vehicle no longer heard).
    """
    stamps = np.array(sorted(odom), dtype=np.int64)
    table = np.array([odom[t] for t in stamps], dtype=float).reshape(len(stamps), 2, 3)
    idx = np.searchsorted(stamps, t_ns, side='right') - 1
    pos, vel = table[idx, 0].copy(), table[idx, 1].copy()
    ahead = t_ns - stamps[idx]
    nxt = np.minimum(idx + 1, len(stamps) - 1)
    gap = stamps[nxt] - stamps[idx]
    between = (ahead > 0) & (nxt > idx) & (gap <= INTERPOLATION_GAP_S * 1e9)
    w = (ahead[between] / np.maximum(gap[between], 1))[:, None]
    pos[between] += w * (table[nxt[between], 0] - pos[between])
    vel[between] += w * (table[nxt[between], 1] - vel[between])
    moving = (ahead > 0) & (nxt == idx) & (ahead <= 2 * dt_ns)
    pos[moving] += vel[moving] * (ahead[moving] * 1e-9)[:, None]
    return pos, vel


def _named_rows(t_ns, obstacles, ids):
    """Rows (K+1, M, 3) of positions and velocities from {stamp: {name: (p, v)}}."""
    pos = np.full((len(t_ns), len(ids), 3), np.nan)
    vel = np.full_like(pos, np.nan)
    for j, ident in enumerate(ids):
        pos[:, j] = _rows(t_ns, {s: st[ident][0] for s, st in obstacles.items() if ident in st})
        vel[:, j] = _rows(t_ns, {s: st[ident][1] for s, st in obstacles.items() if ident in st})
    return pos, vel


def _cloud_rows(t_ns, clouds, names, ids):
    """
    Rows (K+1, M, 3) from {stamp: (cloud ids, positions, velocities)}, in the order of ``ids``.

    A cloud id is matched to a name through ``obstacles/names`` (without it, id i is the i-th
    obstacle); ids of no known obstacle are left out. Each row takes the latest cloud stamped at
    or before its time and moves its obstacles on at their velocity to that time: in realtime
    the clouds and the odometry are not stamped together, and an obstacle at 1 m/s moves 10 mm
    in one period (in lockstep the stamps are the same and nothing moves).
    """
    column = {name: j for j, name in enumerate(ids)}
    id_max = max([max((int(c[0].max()) for c in clouds.values() if len(c[0])), default=-1)]
                 + list(names))
    lookup = np.full(id_max + 1, -1, dtype=np.int64)
    for cloud_id in range(id_max + 1):
        lookup[cloud_id] = column.get(names.get(cloud_id), -1) if names else (
            cloud_id if cloud_id < len(ids) else -1)
    stamps = np.array(sorted(clouds), dtype=np.int64)
    table_pos = np.full((len(stamps), len(ids), 3), np.nan)
    table_vel = np.full_like(table_pos, np.nan)
    for k, stamp in enumerate(stamps):
        cloud_ids, p, v = clouds[stamp]
        cols = lookup[cloud_ids]
        known = cols >= 0
        table_pos[k, cols[known]] = p[known]
        table_vel[k, cols[known]] = v[known]
    idx = np.searchsorted(stamps, t_ns, side='right') - 1
    pos = np.full((len(t_ns), len(ids), 3), np.nan)
    vel = np.full_like(pos, np.nan)
    have = idx >= 0
    ahead_s = ((t_ns[have] - stamps[idx[have]]) * 1e-9)[:, None, None]
    vel[have] = table_vel[idx[have]]
    pos[have] = table_pos[idx[have]] + np.where(ahead_s > 0, vel[have] * ahead_s, 0.0)
    return pos, vel


def read_run_scenario(bag_dir):
    """Return ``(run metadata record, its scenario)`` of a bag; :class:`BagError` if unreadable."""
    run = read_run_metadata(bag_dir)
    try:
        scenario = scenario_from_dict(yaml.safe_load(run['scenario']), source=f'{bag_dir} '
                                      'run metadata')
    except (KeyError, yaml.YAMLError) as exc:
        raise BagError(f'{bag_dir}: the run metadata has no readable scenario: {exc}') from None
    return run, scenario


def read_run(bag_dir) -> RunResult:
    """
    Load a run's bag (one vehicle or several) into a :class:`RunResult` (module docstring).

    ``t`` counts from the start of the run (``t_ns`` are the stamps): from 0 in lockstep, from
    the start the plant announces on ``plant/status`` in realtime. ``v_pref`` is not recorded
    (NaN); ``recording`` holds the bag's own records (:class:`Recording`).
    """
    run, scenario = read_run_scenario(bag_dir)
    vehicles = scenario.fleet()
    ids = [v.id for v in vehicles]
    per = {vid: _Series() for vid in ids}
    # the root namespace's series: the single vehicle's own (SINGLE_VEHICLE_ID), or for listed
    # vehicles one more, of the shared topics
    root = per.setdefault(SINGLE_VEHICLE_ID, _Series())
    counts, route = {}, {}
    for topic, _log_ns, msg in iter_messages(bag_dir):
        counts[topic] = counts.get(topic, 0) + 1
        if topic not in route:
            head = topic.split('/')[1] if topic.count('/') >= 2 else ''
            route[topic] = (per.get(head, root), topic_keys([topic]).get(topic))
        series, key = route[topic]
        if key is not None:
            series.take(key, msg)
    dt_ns = int(round(scenario.params.simulation.dt_s * 1e9))
    t_ns = _row_stamps([per[vid].odom for vid in ids])

    def stack(fn, width=3):
        return np.stack([fn(per[vid]) for vid in ids], axis=1).reshape(len(t_ns), len(ids),
                                                                       width)

    def vectors(key):
        return stack(lambda s: _rows(t_ns, s.vectors[key]))

    obstacle_ids = [o.id for o in scenario.obstacles]
    if root.clouds:
        pos, vel = _cloud_rows(t_ns, root.clouds, root.names, obstacle_ids)
    else:
        pos, vel = _named_rows(t_ns, root.obstacles, obstacle_ids)
    _, meta = mcap_files(bag_dir)
    # the start: the plant's, or in a realtime fleet the first plant's
    starts = [s.start_ns for s in per.values() if s.start_ns is not None]
    start_ns = min(starts) if starts else (int(t_ns[0]) if len(t_ns) else 0)
    realtime = run.get('mode') == 'realtime'
    target = np.array([v.target_position_m for v in vehicles], dtype=float)
    states = [_odom_rows(t_ns, per[vid].odom, dt_ns) for vid in ids]
    r = np.stack([p for p, _ in states], axis=1).reshape(len(t_ns), len(ids), 3)
    tol = scenario.params.simulation.target_tolerance_m
    method = run.get('method')
    return RunResult(
        scenario=scenario, methods=tuple(v.method or method for v in vehicles), ids=tuple(ids),
        t_ns=t_ns, t=(t_ns - start_ns) / 1e9, r=r,
        v=np.stack([v for _, v in states], axis=1).reshape(len(t_ns), len(ids), 3),
        v_bar=vectors('cmd_vel'), v_bar_dot=vectors('cmd_accel'), v_check=vectors('target_vel'),
        v_pref=np.full((len(t_ns), len(ids), 3), np.nan), u=vectors('wrench'),
        d=vectors('disturbance'),
        admissible=stack(lambda s: _rows(t_ns, {k: (1.0 if a else 0.0,)
                                                for k, (a,) in s.status.items()}, 1), 1)[..., 0],
        obstacle_ids=tuple(obstacle_ids),
        obstacle_position=pos.reshape(len(t_ns), len(obstacle_ids), 3),
        obstacle_velocity=vel.reshape(len(t_ns), len(obstacle_ids), 3),
        obstacle_radius=np.array([o.radius_m for o in scenario.obstacles], dtype=float),
        radius=np.array([v.radius_m for v in vehicles], dtype=float), target=target,
        reached=bool((np.linalg.norm(r - target[None], axis=-1) <= tol).all(axis=1).any()),
        recording=Recording(run, counts, meta,
                            _deadlines(per, ids, root, run, start_ns) if realtime else {},
                            read_faults(bag_dir)))


def _deadlines(per, ids, root, run, start_ns):
    """
    Per node, the deadline figures of its outputs from the start of a realtime run.

    Keyed by node name; in a fleet each vehicle's nodes are keyed ``<id>/<node>``.
    """
    params = yaml.safe_load(run.get('node_parameters', '{}')) or {}

    def period(node, key='rate_hz'):
        values = params.get(node, {})
        if key == 'dt_s':       # the plant: its rate_hz (0 or absent: one update per step)
            return 1.0 / values['rate_hz'] if values.get('rate_hz') else values['dt_s']
        return 1.0 / values.get(key, 100.0)

    publisher = '/obstacle_publisher' if '/obstacle_publisher' in params else 'obstacle_publisher'
    out = {'obstacle_publisher': deadlines.replay([t for t in root.clouds if t >= start_ns],
                                                  period(publisher))}
    for vid in ids:
        series = per[vid]
        key, full = ('', '') if series is root else (f'{vid}/', f'/{vid}/')
        out[key + 'plant_simulator'] = deadlines.replay(
            [t for t in series.odom if t >= start_ns], period(full + 'plant_simulator', 'dt_s'))
        for node, rows in series.outputs.items():
            rows = [row for row in rows if row[0] >= start_ns]
            stamps, fresh, latency = zip(*rows) if rows else ((), (), ())
            out[key + node] = deadlines.replay(stamps, period(full + node), fresh, latency)
    return out
