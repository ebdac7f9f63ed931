"""
Checks of every input message before a node uses it.

Each ``check_*`` function takes a message and returns the arrays the node needs, or raises
:class:`Rejected` naming the offending field and why. What is rejected:

* a NaN or an infinity in any numeric field the message carries (covariances, orientations and
  angular parts included, even where the node does not use them);
* absurd magnitudes: ``|position| > POSITION_LIMIT_M``, ``|velocity| > VELOCITY_LIMIT_MPS``,
  ``|acceleration| > ACCEL_LIMIT_MPS2``, ``|force| > FORCE_LIMIT_N``;
* an obstacle radius that is not a finite number > 0, a MarkerArray with no marker or more than
  ``max_obstacles``, obstacle states with mismatched arrays, repeated ids or more than
  ``max_obstacles`` entries;
* an obstacle cloud whose fields are missing or of the wrong type, whose ``point_step``,
  ``row_step`` or data length do not match, or whose ids repeat or are negative;
* a stamp older than the last accepted one on the same stream (:class:`StampOrder`);
* a ``header.frame_id`` that is not the world frame, when the caller names one (``world``);
  there is no tf2 here to transform it, so the message is refused rather than misread. An
  empty obstacle cloud has nothing to transform, and is taken in any frame;
* an Odometry whose orientation is not a unit quaternion (norm off 1 by more than
  ``QUATERNION_TOLERANCE``): its twist could not be rotated into the world frame;
* an obstacle id that no marker has given a radius (checked by the guidance);
* a ``peer_state`` without every field of its layout, of more or less than one vehicle, with a
  radius that is not > 0 or a reciprocity outside [0, 1].

The checks of the per-step messages take either a message object or its CDR bytes (what a
``raw=True`` subscription delivers; read with :mod:`avo_ismc.ros.wire.cdr`), and check both the
same way. Bytes that are not a message of the type are rejected as malformed.

The module has no rclpy import; the nodes count the rejections and warn (``common.InputGuard``).
"""

import math

import numpy as np

from avo_ismc.ros.wire import cdr, obstacle_cloud, peer_state

POSITION_LIMIT_M = 1e6
VELOCITY_LIMIT_MPS = 1e3
ACCEL_LIMIT_MPS2 = 1e4
FORCE_LIMIT_N = 1e6
DEFAULT_MAX_OBSTACLES = 10_000
QUATERNION_TOLERANCE = 0.01
_SPHERE, _ADD, _DELETEALL = 2, 0, 3        # visualization_msgs/Marker constants


class Rejected(ValueError):
    """
    An input message that a node will not use: its fault ``kind``, ``field`` and ``reason``.

    The kinds, which the nodes count by: non-finite, absurd magnitude, bad radius, unknown id,
    out of order, empty, oversized, malformed, wrong frame.
    """

    def __init__(self, kind, field, reason):
        super().__init__(f'{field}: {reason}')
        self.kind, self.field, self.reason = kind, field, reason


def _finite(field, values):
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise Rejected('non-finite', field, 'not finite (NaN or Inf)')
    return arr


def _bounded(field, vec, limit, unit):
    norm = float(np.linalg.norm(vec))
    if norm > limit:
        raise Rejected('absurd magnitude', field,
                       f'magnitude {norm:.3g} {unit} exceeds the limit {limit:.0e} {unit}')
    return vec


def _xyz(v):
    return (v.x, v.y, v.z)


def _stamp(field, stamp):
    return _time(field, int(stamp.sec), int(stamp.nanosec))


def _time(field, sec, nanosec):
    if sec < 0 or not 0 <= nanosec < 1_000_000_000:
        raise Rejected('malformed', field, f'invalid time (sec {sec}, nanosec {nanosec})')
    return sec * 1_000_000_000 + nanosec


def _raw(msg):
    return isinstance(msg, (bytes, bytearray, memoryview))


def _read(reader, data):
    try:
        return reader(data)
    except cdr.CdrError as exc:
        raise Rejected('malformed', 'cdr', str(exc)) from None


#: the doubles of an Odometry (:func:`avo_ismc.ros.wire.cdr.read_odometry`), by field
_ODOMETRY = (('pose.pose.position', 0, 3), ('pose.pose.orientation', 3, 7),
             ('twist.twist.linear', 43, 46), ('twist.twist.angular', 46, 49),
             ('pose.covariance', 7, 43), ('twist.covariance', 49, 85))


def check_frame(frame_id, world):
    """Raise Rejected unless ``frame_id`` is ``world`` (no check when ``world`` is None)."""
    if world is not None and frame_id != world:
        raise Rejected('wrong frame', 'header.frame_id',
                       f'frame {frame_id!r} is not the world frame {world!r} (no tf2 lookup '
                       'here: publish in the world frame, or set the parameter world_frame)')


def rotate(q, v):
    """Return ``v`` rotated by the unit quaternion ``q = (x, y, z, w)``: R(q) v."""
    u, w = q[:3], q[3]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def check_odometry(msg, world=None):
    """
    Return ``(t_ns, r, v, child_frame_id)`` of a nav_msgs/Odometry, or raise Rejected.

    ``r`` is the pose's position in ``header.frame_id``; ``v`` the linear twist, which
    nav_msgs/Odometry gives in ``child_frame_id``, rotated into ``header.frame_id`` by the
    pose's orientation. ``world``: the frame ``header.frame_id`` must be (None: any).
    """
    if _raw(msg):
        sec, nanosec, frame, child, values = _read(cdr.read_odometry, msg)
        t_ns = _time('header.stamp', sec, nanosec)
    else:
        t_ns = _stamp('header.stamp', msg.header.stamp)
        frame = msg.header.frame_id
        pose, twist, child = msg.pose.pose, msg.twist.twist, msg.child_frame_id
        q = pose.orientation
        values = np.concatenate([_xyz(pose.position), (q.x, q.y, q.z, q.w),
                                 msg.pose.covariance, _xyz(twist.linear), _xyz(twist.angular),
                                 msg.twist.covariance])
    if not np.all(np.isfinite(values)):
        for field, lo, hi in _ODOMETRY:
            _finite(field, values[lo:hi])
    check_frame(frame, world)
    r, q, v = values[0:3], values[3:7], values[43:46]
    if q[0] or q[1] or q[2] or q[3] != 1.0:         # not the identity: rotate
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise Rejected('malformed', 'pose.pose.orientation',
                           f'not a unit quaternion (norm {norm:.4g}): the twist, given in '
                           'child_frame_id, cannot be rotated into the world frame')
        v = rotate(q / norm, v)
    _bounded('pose.pose.position', r, POSITION_LIMIT_M, 'm')
    _bounded('twist.twist.linear', v, VELOCITY_LIMIT_MPS, 'm/s')
    return t_ns, r, v, child


def check_goal_pose(msg, world=None):
    """Return ``(t_ns, position)`` of a geometry_msgs/PoseStamped goal in frame ``world``."""
    t_ns = _stamp('header.stamp', msg.header.stamp)
    pose = msg.pose
    q = pose.orientation
    _finite('pose.orientation', (q.x, q.y, q.z, q.w))
    p = _finite('pose.position', _xyz(pose.position))
    check_frame(msg.header.frame_id, world)
    return t_ns, _bounded('pose.position', p, POSITION_LIMIT_M, 'm')


def _vector_pair(msg, body, main, other, limit, unit, world):
    """Check the stamp, frame and both vectors of ``msg.<body>``; return (t_ns, main vector)."""
    if _raw(msg):
        sec, nanosec, frame, values = _read(cdr.read_vector_pair, msg)
        t_ns = _time('header.stamp', sec, nanosec)
    else:
        t_ns = _stamp('header.stamp', msg.header.stamp)
        frame = msg.header.frame_id
        part = getattr(msg, body)
        values = np.array(_xyz(getattr(part, main)) + _xyz(getattr(part, other)), dtype=float)
    vec = _finite(f'{body}.{main}', values[:3])
    _finite(f'{body}.{other}', values[3:])
    check_frame(frame, world)
    return t_ns, _bounded(f'{body}.{main}', vec, limit, unit)


def check_twist_stamped(msg, world=None):
    """Return ``(t_ns, linear velocity)`` of a geometry_msgs/TwistStamped in frame ``world``."""
    return _vector_pair(msg, 'twist', 'linear', 'angular', VELOCITY_LIMIT_MPS, 'm/s', world)


def check_accel_stamped(msg, world=None):
    """Return ``(t_ns, linear acceleration)`` of a geometry_msgs/AccelStamped."""
    return _vector_pair(msg, 'accel', 'linear', 'angular', ACCEL_LIMIT_MPS2, 'm/s^2', world)


def check_wrench_stamped(msg, world=None):
    """Return ``(t_ns, force)`` of a geometry_msgs/WrenchStamped in frame ``world``."""
    return _vector_pair(msg, 'wrench', 'force', 'torque', FORCE_LIMIT_N, 'N', world)


def check_clock(msg):
    """Return the time of a rosgraph_msgs/Clock in ns."""
    if _raw(msg):
        return _time('clock', *_read(cdr.read_clock, msg))
    return _stamp('clock', msg.clock)


def check_plant_status(msg):
    """Return ``(t_ns, running, finished)`` of the plant's ``plant/status``."""
    t_ns = _stamp('header.stamp', msg.header.stamp)
    if not msg.status:
        raise Rejected('empty', 'status', 'no status')
    values = {kv.key: kv.value for kv in msg.status[0].values}
    finished = values.get('finished') == 'true'
    return t_ns, msg.status[0].message == 'running' or finished, finished


def check_obstacle_states(msg, max_obstacles=DEFAULT_MAX_OBSTACLES, world=None):
    """Return ``(t_ns, ids, positions, velocities)`` of a sensor_msgs/MultiDOFJointState."""
    t_ns = _stamp('header.stamp', msg.header.stamp)
    n = len(msg.joint_names)
    if n:
        check_frame(msg.header.frame_id, world)
    if n > max_obstacles:
        raise Rejected('oversized', 'joint_names',
                       f'{n} obstacles, more than max_obstacles ({max_obstacles})')
    if len(msg.transforms) != n or len(msg.twist) != n:
        raise Rejected('malformed', 'transforms/twist',
                       f'lengths ({len(msg.transforms)}, {len(msg.twist)}) differ from '
                       f'joint_names ({n})')
    if len(set(msg.joint_names)) != n:
        raise Rejected('malformed', 'joint_names', 'repeated obstacle id')
    if msg.wrench and len(msg.wrench) != n:
        raise Rejected('malformed', 'wrench',
                       f'length {len(msg.wrench)} differs from joint_names ({n})')
    pos = _finite('transforms[].translation', [_xyz(t.translation) for t in msg.transforms])
    _finite('transforms[].rotation', [(t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w)
                                      for t in msg.transforms])
    vel = _finite('twist[].linear', [_xyz(t.linear) for t in msg.twist])
    _finite('twist[].angular', [_xyz(t.angular) for t in msg.twist])
    pos, vel = pos.reshape(-1, 3), vel.reshape(-1, 3)
    _bounded_rows('transforms', 'translation', pos, POSITION_LIMIT_M, 'm')
    _bounded_rows('twist', 'linear', vel, VELOCITY_LIMIT_MPS, 'm/s')
    return t_ns, list(msg.joint_names), pos, vel


def check_obstacle_cloud(msg, max_obstacles=DEFAULT_MAX_OBSTACLES, world=None,
                         default_radius=None):
    """
    Return ``(t_ns, ids, positions, velocities, radii)`` of an ``obstacles/cloud`` PointCloud2.

    The layouts it reads are those of :func:`avo_ismc.ros.wire.obstacle_cloud.unpack`;
    ``default_radius`` is the radius of the points of a cloud without a ``radius`` field
    (None: such a cloud is rejected). Every check is an operation on whole arrays; the first
    offending point is named.
    """
    if _raw(msg):
        (sec, nanosec, frame, height, width, fields, bigendian, point_step, row_step, data,
         _dense) = _read(cdr.read_point_cloud, msg)
        t_ns = _time('header.stamp', sec, nanosec)
    else:
        t_ns = _stamp('header.stamp', msg.header.stamp)
        frame = msg.header.frame_id
        height, width, bigendian = int(msg.height), int(msg.width), bool(msg.is_bigendian)
        fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
        point_step, row_step, data = int(msg.point_step), int(msg.row_step), msg.data
    n = height * width
    if n > max_obstacles:
        raise Rejected('oversized', 'width', f'{n} obstacles, more than max_obstacles '
                       f'({max_obstacles})')
    if n:
        check_frame(frame, world)
    try:
        ids, pos, vel, radius = obstacle_cloud.unpack(fields, height, width, point_step,
                                                      row_step, data, bigendian, default_radius)
    except obstacle_cloud.LayoutError as exc:
        raise Rejected('malformed', exc.field, exc.reason) from None
    for name, values in (('x y z', pos), ('vx vy vz', vel)):
        bad = ~np.all(np.isfinite(values), axis=1)
        if bad.any():
            raise Rejected('non-finite', f'data[{int(np.argmax(bad))}].{name}',
                           'not finite (NaN or Inf)')
    bad = ~(np.isfinite(radius) & (radius > 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise Rejected('bad radius', f'data[{i}].radius',
                       f'radius {radius[i]:g} m is not a finite number > 0')
    _bounded_rows('data', 'x y z', pos, POSITION_LIMIT_M, 'm')
    _bounded_rows('data', 'vx vy vz', vel, VELOCITY_LIMIT_MPS, 'm/s')
    if len(ids) and ids.min() < 0:
        raise Rejected('malformed', f'data[{int(np.argmin(ids))}].id', 'negative obstacle id')
    if len(np.unique(ids)) != len(ids):
        raise Rejected('malformed', 'data[].id', 'repeated obstacle id')
    return t_ns, ids, pos, vel, radius


#: the limits of the peer_state's vectors, in the order of peer_state.VECTORS
_PEER_LIMITS = ((POSITION_LIMIT_M, 'm'), (VELOCITY_LIMIT_MPS, 'm/s'),
                (VELOCITY_LIMIT_MPS, 'm/s'), (ACCEL_LIMIT_MPS2, 'm/s^2'))


def check_peer_state(msg, world=None):
    """
    Return ``(t_ns, PeerState)`` of one vehicle's ``peer_state`` (:mod:`.peer_state`).

    A message in avo_ismc's own layout and ``world`` frame is read directly
    (:class:`~avo_ismc.ros.wire.peer_state.OwnMessage`), any other through the general
    PointCloud2 path; both are checked alike.
    """
    # without a frame to check, the usual one's form
    fast = peer_state.own_message(world or 'world').read(msg) if _raw(msg) else None
    try:
        if fast is not None:
            sec, nanosec, values, code = fast
            t_ns = _time('header.stamp', sec, nanosec)
            state = peer_state.from_values(t_ns, values, code)
        else:
            t_ns, state = _general_peer_state(msg, world)
    except obstacle_cloud.LayoutError as exc:
        raise Rejected('malformed', exc.field, exc.reason) from None
    block = np.concatenate([state.position, state.velocity, state.v_bar, state.v_bar_dot],
                           axis=1).reshape(4, 3)
    if not np.isfinite(block).all():
        name = list(peer_state.VECTORS)[int(np.argmin(np.isfinite(block).all(axis=1)))]
        raise Rejected('non-finite', f'data[0].{" ".join(peer_state.VECTORS[name])}',
                       'not finite (NaN or Inf)')
    norms = np.sqrt((block * block).sum(axis=1))
    for norm, group, (limit, unit) in zip(norms, peer_state.VECTORS.values(), _PEER_LIMITS):
        if norm > limit:
            raise Rejected('absurd magnitude', f'data[0].{" ".join(group)}',
                           f'magnitude {norm:.3g} {unit} exceeds the limit {limit:.0e} {unit}')
    radius, share = float(state.radius[0]), float(state.reciprocity[0])
    if not (math.isfinite(radius) and radius > 0):
        raise Rejected('bad radius', 'data[0].radius',
                       f'radius {radius:g} m is not a finite number > 0')
    if not 0 <= share <= 1:
        raise Rejected('malformed', 'data[0].reciprocity',
                       f'reciprocity {share:g} is not in [0, 1]')
    return t_ns, state


def _general_peer_state(msg, world):
    (sec, nanosec, frame, height, width, fields, bigendian, point_step, row_step, data,
     _dense) = _read(cdr.read_point_cloud, msg)
    t_ns = _time('header.stamp', sec, nanosec)
    check_frame(frame, world)
    if height * width != 1:
        raise Rejected('malformed', 'width', f'{height * width} points: a peer_state holds '
                       'the one vehicle that publishes it')
    return t_ns, peer_state.unpack(t_ns, fields, height, width, point_step, row_step, data,
                                   bigendian)


def _bounded_rows(array, member, rows, limit, unit):
    if len(rows):
        norms = np.linalg.norm(rows, axis=1)
        i = int(np.argmax(norms))
        if norms[i] > limit:
            raise Rejected('absurd magnitude', f'{array}[{i}].{member}',
                           f'magnitude {norms[i]:.3g} {unit} exceeds the limit {limit:.0e} {unit}')


def check_obstacle_markers(msg, max_obstacles=DEFAULT_MAX_OBSTACLES, world=None):
    """
    Return ``(t_ns, {id: radius}, clear)`` of the obstacles' MarkerArray.

    ``clear`` is True when the array holds a DELETEALL marker (the obstacle set is replaced,
    possibly by none). Only added spheres describe obstacles; other markers are ignored.
    """
    markers = msg.markers
    if not markers:
        raise Rejected('empty', 'markers', 'empty MarkerArray')
    if len(markers) > max_obstacles + 1:
        raise Rejected('oversized', 'markers',
                       f'{len(markers)} markers, more than max_obstacles ({max_obstacles})')
    t_ns = _stamp('markers[0].header.stamp', markers[0].header.stamp)
    radii, clear = {}, False
    for i, m in enumerate(markers):
        if m.action == _DELETEALL:
            clear = True
            continue
        if m.action != _ADD or m.type != _SPHERE:
            continue
        check_frame(m.header.frame_id, world)
        d = m.scale.x
        if not (math.isfinite(d) and d > 0):
            raise Rejected('bad radius', f'markers[{i}].scale.x',
                           f'radius {d / 2:g} m is not a finite number > 0')
        p = _finite(f'markers[{i}].pose.position', _xyz(m.pose.position))
        _bounded(f'markers[{i}].pose.position', p, POSITION_LIMIT_M, 'm')
        if not m.text:
            raise Rejected('malformed', f'markers[{i}].text', 'no obstacle id')
        if m.text in radii:
            raise Rejected('malformed', f'markers[{i}].text', f'repeated obstacle id {m.text!r}')
        radii[m.text] = 0.5 * d
    return t_ns, radii, clear


class StampOrder:
    """The last accepted stamp per stream; a strictly older one is rejected."""

    def __init__(self):
        self.last = {}

    def check(self, key, t_ns):
        """Raise Rejected if ``t_ns`` is older than the last accepted stamp of ``key``."""
        last = self.last.get(key)
        if last is not None and t_ns < last:
            raise Rejected('out of order', 'header.stamp', f'{t_ns} ns after {last} ns')

    def accept(self, key, t_ns):
        """Record ``t_ns`` as the last accepted stamp of ``key``."""
        self.last[key] = max(t_ns, self.last.get(key, t_ns))
