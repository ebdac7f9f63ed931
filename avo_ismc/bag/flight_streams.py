"""
The two passes over a flight's bag (:mod:`avo_ismc.bag.flight`). No rclpy.

:class:`FirstPass` reads every topic but the obstacles into each vehicle's
:class:`VehicleStreams`; :class:`ObstaclePass` streams the obstacles into the clearance (and,
kept, the whole series). Both put every message through the nodes' own checks, counting what
they reject (:class:`Rejections`).
"""

import math
from typing import Dict

import numpy as np

from avo_ismc.bag.layout import FlightTopics, OBSTACLE_SOURCES
from avo_ismc.bag.series import Stream
from avo_ismc.core.metrics import ClearanceAccumulator
from avo_ismc.ros.wire import cdr
from avo_ismc.ros.wire.validation import (check_accel_stamped, check_goal_pose,
                                          check_obstacle_cloud, check_obstacle_markers,
                                          check_obstacle_states, check_odometry,
                                          check_twist_stamped, check_wrench_stamped, Rejected,
                                          StampOrder)

#: the vector topics of a vehicle, with their checks
VECTOR_CHECKS = {'cmd_vel': check_twist_stamped, 'target_vel': check_twist_stamped,
                 'cmd_accel': check_accel_stamped, 'wrench': check_wrench_stamped,
                 'disturbance': check_wrench_stamped}
#: the realtime figures of guidance/status kept per decision
AGE_KEYS = ('odom_age_ms', 'obstacles_age_ms', 'latency_ms')
#: no count of obstacles is refused here: the bag holds what the tracker sent
ANY_COUNT = 10_000_000


def stamp_ns(stamp) -> int:
    """Convert a decoded builtin_interfaces/Time to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _status_values(statuses):
    """Return the key-values of the first of a DiagnosticArray's statuses (read by cdr)."""
    return dict(statuses[0][4]) if statuses else {}


class Rejections:
    """Messages refused by the checks, per topic and kind."""

    def __init__(self):
        self.counts: Dict[str, Dict[str, int]] = {}
        self.order = StampOrder()

    def add(self, topic, kind):
        by_kind = self.counts.setdefault(topic, {})
        by_kind[kind] = by_kind.get(kind, 0) + 1

    def checked(self, topic, check, data):
        """Return ``check(data)``, or None when it rejects it (counted) or its stamp is old."""
        try:
            out = check(data)
            t_ns = out[0]
            self.order.check(topic, t_ns)
        except Rejected as exc:
            self.add(topic, exc.kind)
            return None
        self.order.accept(topic, t_ns)
        return out


class VehicleStreams:
    """Pass 1: one vehicle's series."""

    def __init__(self):
        self.odom = Stream(6)
        self.vectors = {key: Stream(3) for key in VECTOR_CHECKS}
        self.admissible = Stream(1)
        self.ages = Stream(len(AGE_KEYS))
        self.outputs = {'guidance': Stream(2), 'velocity_controller': Stream(2)}
        self.first_status = None
        self.start_ns = None
        self.goals = []
        self.wrong_frame = 0


class FirstPass:
    """Read every topic but the obstacles (module docstring)."""

    def __init__(self, bag, topics: FlightTopics, world):
        self.bag, self.topics, self.world = bag, topics, world
        self.vehicles = [VehicleStreams() for _ in topics.vehicles]
        self.shared_start_ns = None
        self.names, self.radii = {}, {}
        self.events: Dict[str, list] = {}        # node -> [(stamp, {name: value})]
        self.rejections = Rejections()

    def run(self):
        routes = self.topics.routes()
        obstacle_topics = {self.topics.shared[k] for k in OBSTACLE_SOURCES
                           if k in self.topics.shared}
        wanted = [name for name in routes if name not in obstacle_topics]
        handlers = {}
        for topic, _log_ns, data in self.bag.messages(wanted):
            handler = handlers.get(topic)
            if handler is None:
                index, key = routes[topic]
                handler = handlers[topic] = self._handler(topic, index, key)
            handler(data)
        return self

    def _handler(self, topic, index, key):
        world, rejections = self.world, self.rejections
        series = self.vehicles[index] if index is not None else None
        if key == 'odom':
            def on_odom(data):
                try:
                    out = check_odometry(data, world)
                    rejections.order.check(topic, out[0])
                except Rejected as exc:
                    rejections.add(topic, exc.kind)
                    series.wrong_frame += exc.kind == 'wrong frame'
                    return
                rejections.order.accept(topic, out[0])
                series.odom.put(out[0], np.concatenate([out[1], out[2]]))
            return on_odom
        if key in VECTOR_CHECKS:
            check, stream = VECTOR_CHECKS[key], series.vectors[key]

            def on_vector(data):
                out = rejections.checked(topic, lambda d: check(d, world), data)
                if out is not None:
                    stream.put(out[0], out[1])
            return on_vector
        if key in ('guidance_status', 'controller_status', 'plant_status', 'obstacle_names'):
            return lambda data: self._status(topic, key, series, data)
        if key == 'goal_pose':
            decode = self.bag.decoder('geometry_msgs/msg/PoseStamped')

            def on_goal(data):
                out = rejections.checked(topic, lambda d: check_goal_pose(decode(d), world),
                                         data)
                if out is not None:
                    series.goals.append((out[0], tuple(float(x) for x in out[1])))
            return on_goal
        if key == 'obstacle_markers':
            decode = self.bag.decoder('visualization_msgs/msg/MarkerArray')

            def on_markers(data):
                try:
                    _t, radii, clear = check_obstacle_markers(decode(data), ANY_COUNT, world)
                except Rejected as exc:
                    rejections.add(topic, exc.kind)
                    return
                if clear:
                    self.radii = {}
                self.radii.update(radii)
            return on_markers
        if key == 'parameter_events':
            return lambda data: self._parameter_event(topic, data)
        return lambda data: None

    def _status(self, topic, key, series, data):
        try:
            sec, nanosec, _frame, statuses = cdr.read_diagnostic_array(data)
        except cdr.CdrError:
            self.rejections.add(topic, 'malformed')
            return
        t_ns = sec * 1_000_000_000 + nanosec
        values = _status_values(statuses)
        if key == 'obstacle_names':
            self.names.update({k: v for k, v in values.items()})
        elif key == 'plant_status':
            if values.get('finished') == 'false':
                if series is None:
                    self.shared_start_ns = self.shared_start_ns or t_ns
                elif series.start_ns is None:
                    series.start_ns = t_ns
        elif key == 'guidance_status':
            if series.first_status is None:
                series.first_status = values
            series.admissible.put(t_ns, (1.0 if values.get('admissible') == 'true' else 0.0,))
            series.ages.put(t_ns, [number(values.get(k)) for k in AGE_KEYS])
            series.outputs['guidance'].put(t_ns, (0.0 if values.get('stale_inputs') else 1.0,
                                                  number(values.get('latency_ms')) * 1e-3))
        else:
            fresh = (values.get('command_stale') != 'true' and values.get('odom_stale') != 'true')
            series.outputs['velocity_controller'].put(
                t_ns, (1.0 if fresh else 0.0, number(values.get('latency_ms')) * 1e-3))

    def _parameter_event(self, topic, data):
        try:
            event = parameter_event(data)
        except cdr.CdrError:
            self.rejections.add(topic, 'malformed')
            return
        if event is not None:
            node, t_ns, changes = event
            self.events.setdefault(node, []).append((t_ns, changes))


def parameter_event(data):
    """
    Return ``(node, stamp ns, {name: value})`` of a ParameterEvent's new and changed values.

    None when it sets none (only deletions, or values not set); raises ``cdr.CdrError``.
    """
    sec, nanosec, node, new, changed, _deleted = cdr.read_parameter_event(data)
    changes = {name: value for name, _kind, value in new + changed if value is not None}
    return (node, sec * 1_000_000_000 + nanosec, changes) if changes else None


def number(text):
    """Return a status value as a float (NaN when it is none)."""
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


class ObstacleTable:
    """Pass 2: the obstacles as of the latest update, each with its own stamp."""

    def __init__(self):
        self.columns = np.zeros(0, dtype=np.int64)
        self.position = np.zeros((0, 3))
        self.velocity = np.zeros((0, 3))
        self.radius = np.zeros(0)
        self.stamps = np.zeros(0, dtype=np.int64)

    def replace(self, t_ns, columns, position, velocity, radius):
        keep = columns >= 0
        self.columns, self.position = columns[keep], position[keep]
        self.velocity, self.radius = velocity[keep], radius[keep]
        self.stamps = np.full(int(keep.sum()), t_ns, dtype=np.int64)

    def put(self, t_ns, column, position, velocity, radius):
        if column < 0:
            return
        where = np.flatnonzero(self.columns == column)
        if len(where):
            i = where[0]
            self.position[i], self.velocity[i] = position, velocity
            self.radius[i], self.stamps[i] = radius, t_ns
        else:
            self.columns = np.append(self.columns, column)
            self.position = np.vstack([self.position, position])
            self.velocity = np.vstack([self.velocity, velocity])
            self.radius = np.append(self.radius, radius)
            self.stamps = np.append(self.stamps, t_ns)

    def at(self, t_rows):
        """Positions (n, M', 3) at the rows' stamps, each obstacle at its velocity."""
        ahead = ((t_rows[:, None] - self.stamps[None, :]) * 1e-9)[..., None]
        return self.position[None] + np.where(ahead > 0, self.velocity[None] * ahead, 0.0)


class ObstaclePass:
    """Stream the obstacles into the clearance (and, kept, the whole series)."""

    def __init__(self, bag, topics, world, t_ns, r, radius, ids, names, radii, default_radius,
                 keep):
        self.bag, self.topics, self.world = bag, topics, world
        self.t_ns, self.r, self.radius = t_ns, r, radius
        self.acc = ClearanceAccumulator(len(t_ns), r.shape[1], ids)
        self.fixed = bool(ids)                  # the columns are the scenario's obstacles
        self.names = names                      # cloud id -> name (obstacles/names)
        self.radii = radii                      # name -> radius (scenario or markers)
        self.default_radius = default_radius
        self.table = ObstacleTable()
        self.keep = keep
        m = len(ids)
        self.position = np.full((len(t_ns), m, 3), np.nan) if keep else None
        self.velocity = np.full((len(t_ns), m, 3), np.nan) if keep else None
        self.stamps = []                        # accepted updates' stamps
        self._pending = None                    # stamp of the update in the table
        self._id_lookup = np.full(0, -1, dtype=np.int64)

    def _cloud_columns(self, ids):
        """
        Return the columns of a cloud's integer ids (-1: an id of no known obstacle).

        With the scenario's obstacles (``fixed``) an id is the obstacle that ``obstacles/names``
        names, or without names the id-th one; otherwise every id is an obstacle of its own,
        named by ``obstacles/names`` or by the id.
        """
        if len(ids) and ids.max() >= len(self._id_lookup):
            grown = np.full(int(ids.max()) + 1, -2, dtype=np.int64)
            grown[:len(self._id_lookup)] = self._id_lookup
            self._id_lookup = grown
        if not len(ids):
            return np.zeros(0, dtype=np.int64)
        for ident in np.unique(ids[self._id_lookup[ids] == -2]).tolist():
            name = self.names.get(str(ident))
            if not self.fixed:
                col = int(self.acc.columns([str(ident) if name is None else name])[0])
            elif self.names:
                col = self.acc.column_of(name)
            else:
                col = ident if ident < len(self.acc.ids) else -1
            self._id_lookup[ident] = col
        return self._id_lookup[ids]

    def _name_columns(self, names):
        if self.fixed:
            return np.array([self.acc.column_of(n) for n in names], dtype=np.int64)
        return self.acc.columns(names)

    def _flush(self, until_ns):
        """Fill the rows from the pending update's stamp up to ``until_ns`` (excluded)."""
        if self._pending is None or not len(self.table.columns):
            return
        lo = int(np.searchsorted(self.t_ns, self._pending, side='left'))
        hi = (len(self.t_ns) if until_ns is None
              else int(np.searchsorted(self.t_ns, until_ns, side='left')))
        if hi <= lo:
            return
        t = self.t_ns[lo:hi]
        tbl = self.table
        for start in range(0, hi - lo, 256):
            rows = slice(lo + start, min(hi, lo + start + 256))
            pos = tbl.at(t[start:start + 256])
            self.acc.add(rows.start, self.r[rows], self.radius, tbl.columns, pos, tbl.radius)
            if self.keep:
                self._grow(int(tbl.columns.max()) + 1)
                self.position[rows][:, tbl.columns] = pos
                self.velocity[rows][:, tbl.columns] = tbl.velocity[None]

    def _grow(self, m):
        """Give the kept series ``m`` columns: a tracker's obstacles appear as they come."""
        have = self.position.shape[1]
        if m > have:
            pad = np.full((len(self.t_ns), m - have, 3), np.nan)
            self.position = np.concatenate([self.position, pad], axis=1)
            self.velocity = np.concatenate([self.velocity, pad], axis=1)

    def _update(self, t_ns):
        self._flush(t_ns)
        self._pending = t_ns
        self.stamps.append(t_ns)

    def run(self, rejections):
        key = self.topics.obstacles
        topic = self.topics.shared[key]
        if key == 'obstacle_cloud':
            default = self.default_radius or None
            for _topic, _log, data in self.bag.messages([topic]):
                out = rejections.checked(topic, lambda d: check_obstacle_cloud(
                    d, ANY_COUNT, self.world, default), data)
                if out is None:
                    continue
                t_ns, ids, pos, vel, radius = out
                self._update(t_ns)
                self.table.replace(t_ns, self._cloud_columns(ids), pos, vel, radius)
        else:
            decode = self.bag.decoder(self.bag.type_of(topic))
            check = (check_obstacle_states if key == 'obstacle_states' else
                     lambda m, _n, w: check_odometry(m, w))
            for _topic, _log, data in self.bag.messages([topic]):
                out = rejections.checked(topic, lambda d: check(decode(d), ANY_COUNT,
                                                                self.world), data)
                if out is None:
                    continue
                if key == 'obstacle_states':
                    t_ns, names, pos, vel = out
                    radius = np.array([self.radii.get(n, math.nan) for n in names])
                    self._update(t_ns)
                    cols = np.where(np.isfinite(radius), self._name_columns(names), -1)
                    self.table.replace(t_ns, cols, pos.reshape(-1, 3), vel.reshape(-1, 3),
                                       radius)
                else:
                    t_ns, p, v, name = out
                    rad = self.radii.get(name)
                    if rad is None:
                        rejections.add(topic, 'unknown id')
                        continue
                    self._update(t_ns)
                    self.table.put(t_ns, int(self._name_columns([name])[0]), p, v, rad)
        self._flush(None)
        if self.keep:
            self._grow(len(self.acc.ids))
        return self
