"""
Layer 1: the hand-written CDR against rclpy's own serialisation.

Fast DDS leaves its padding bytes uninitialised, so a message written here is compared with
rclpy's by length and by what rclpy reads back from it, not byte for byte.
"""

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2, PointField

from avo_ismc.ros.wire import cdr, obstacle_cloud

T = 1_797_000_123_456_789_012 // 1000          # a stamp with both sec and nanosec
FRAMES = ('world', 'map', '', 'a_frame_of_odd_length')


def _same(data, msg):
    """Our bytes are a message of msg's type, of the same length, that rclpy reads as msg."""
    theirs = bytes(serialize_message(msg))
    assert len(data) == len(theirs)
    assert deserialize_message(data, type(msg)) == msg


@pytest.mark.parametrize('frame', FRAMES)
def test_odometry_writer_is_what_rclpy_serialises(frame):
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T, 1_000_000_000)
    msg.header.frame_id, msg.child_frame_id = frame, frame + '_child'
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = 1.5, -2, 3e5
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = 0.25, -1e-9
    data = cdr.write_odometry(T, frame, frame + '_child', (1.5, -2, 3e5), (0.25, -1e-9, 0))
    _same(data, msg)
    # with an orientation (the PX4 bridge's): x, y, z, w in ROS's order
    q = (0.0, 0.0, math.sin(0.3), math.cos(0.3))
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = q
    _same(cdr.write_odometry(T, frame, frame + '_child', (1.5, -2, 3e5), (0.25, -1e-9, 0), q),
          msg)


@pytest.mark.parametrize('cls, first, second', [
    (TwistStamped, 'linear', 'angular'), (AccelStamped, 'linear', 'angular'),
    (WrenchStamped, 'force', 'torque')])
@pytest.mark.parametrize('frame', FRAMES)
def test_vector_pair_writers_are_what_rclpy_serialises(cls, first, second, frame):
    msg = cls()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T, 1_000_000_000)
    msg.header.frame_id = frame
    part = getattr(msg, {TwistStamped: 'twist', AccelStamped: 'accel',
                         WrenchStamped: 'wrench'}[cls])
    getattr(part, first).x, getattr(part, first).z = 1.25, -3.5
    getattr(part, second).y = 7.0
    data = cdr.write_vector_pair(T, frame, (1.25, 0, -3.5), (0, 7.0, 0))
    _same(data, msg)


def test_clock_writer_is_what_rclpy_serialises():
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(T, 1_000_000_000)
    _same(cdr.write_clock(T), msg)


@pytest.mark.parametrize('n', [0, 1, 45])
def test_point_cloud_writer_is_what_rclpy_serialises(n):
    rng = np.random.default_rng(n)
    data = obstacle_cloud.pack(np.arange(n), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
                               np.full(n, 0.5))
    msg = PointCloud2(height=1, width=n, is_bigendian=False,
                      point_step=obstacle_cloud.POINT_STEP, row_step=len(data), is_dense=True)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T, 1_000_000_000)
    msg.header.frame_id = 'world'
    msg.fields = [PointField(name=a, offset=b, datatype=c, count=1)
                  for a, b, c in obstacle_cloud.LAYOUT]
    msg.data = data
    out = cdr.write_point_cloud(T, 'world', obstacle_cloud.LAYOUT, obstacle_cloud.POINT_STEP,
                                data)
    _same(out, msg)


def test_diagnostic_array_writer_is_what_rclpy_serialises():
    statuses = [(1, 'avo_ismc/guidance', 'empty admissible set', 'guidance',
                 [('admissible', 'false'), ('predicted_clearance_m', repr(-0.0123)), ('', '')]),
                (0, 'second', '', '', [])]
    msg = DiagnosticArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T, 1_000_000_000)
    msg.header.frame_id = 'world'
    msg.status = [DiagnosticStatus(level=bytes([lv]), name=n, message=m, hardware_id=h,
                                   values=[KeyValue(key=k, value=v) for k, v in kv])
                  for lv, n, m, h, kv in statuses]
    _same(cdr.write_diagnostic_array(T, 'world', statuses), msg)
    # and read back from rclpy's bytes: the same statuses, levels as integers
    sec, nanosec, frame, read = cdr.read_diagnostic_array(serialize_message(msg))
    assert (sec * 1_000_000_000 + nanosec, frame) == (T, 'world')
    assert read == [(lv, n, m, h, list(kv)) for lv, n, m, h, kv in statuses]
    with pytest.raises(cdr.CdrError):
        cdr.read_diagnostic_array(serialize_message(msg)[:60])


def test_a_parameter_event_is_read_from_what_rclpy_serialises():
    """Every value type; rclpy pads the message after its end, which the reader ignores."""
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterValue
    values = [(1, 'bool_value', True), (2, 'integer_value', -7), (3, 'double_value', 1.25),
              (4, 'string_value', 'refined'), (6, 'bool_array_value', [True, False]),
              (7, 'integer_array_value', [1, -2]), (8, 'double_array_value', [22.0, 0.5]),
              (9, 'string_array_value', ['a', 'bc'])]
    params = [Parameter(name=f'p{kind}', value=ParameterValue(type=kind, **{field: value}))
              for kind, field, value in values]
    msg = ParameterEvent(node='/uav1/guidance', new_parameters=params[:4],
                         changed_parameters=params[4:],
                         deleted_parameters=[Parameter(name='gone')])
    msg.stamp.sec, msg.stamp.nanosec = 3, 45
    sec, nanosec, node, new, changed, deleted = cdr.read_parameter_event(serialize_message(msg))
    assert (sec, nanosec, node) == (3, 45, '/uav1/guidance')
    assert new + changed == [(f'p{kind}', kind, value) for kind, _f, value in values]
    assert deleted == [('gone', 0, None)]


@pytest.mark.parametrize('frame', FRAMES)
def test_readers_read_what_rclpy_serialises(frame):
    odom = Odometry()
    odom.header.stamp.sec, odom.header.stamp.nanosec = 12, 345
    odom.header.frame_id, odom.child_frame_id = frame, 'obs_07'
    odom.pose.pose.position.y = -4.0
    odom.pose.covariance[35] = 9.0
    odom.twist.twist.angular.z = 0.5
    odom.twist.covariance[0] = 2.0
    sec, nanosec, got_frame, child, values = cdr.read_odometry(serialize_message(odom))
    assert (sec, nanosec, got_frame, child) == (12, 345, frame, 'obs_07')
    assert values[1] == -4.0 and values[6] == 1.0         # orientation w defaults to 1
    assert values[7 + 35] == 9.0 and values[43 + 5] == 0.5 and values[49] == 2.0
    tw = TwistStamped()
    tw.header.frame_id = frame
    tw.twist.angular.x = math.pi
    assert cdr.read_vector_pair(serialize_message(tw))[3][3] == math.pi
    cloud = cdr.write_point_cloud(5, frame, obstacle_cloud.LAYOUT, obstacle_cloud.POINT_STEP,
                                  obstacle_cloud.pack([3], [[1, 2, 3]], [[4, 5, 6]], [0.7]))
    back = deserialize_message(cloud, PointCloud2)        # rclpy reads ours ...
    assert back.width == 1 and back.header.frame_id == frame
    fields = cdr.read_point_cloud(serialize_message(back))  # ... and we read rclpy's
    assert fields[3:5] == (1, 1) and fields[5][6] == ('radius', 48, 8, 1)
    ids, pos, vel, radius = obstacle_cloud.unpack(fields[5], 1, 1, fields[7], fields[8],
                                                  fields[9], fields[6])
    assert ids.tolist() == [3] and pos.tolist() == [[1, 2, 3]] and radius.tolist() == [0.7]


def test_truncated_or_foreign_bytes_are_refused():
    data = cdr.write_odometry(T, 'world', 'base_link', (0, 0, 0), (0, 0, 0))
    with pytest.raises(cdr.CdrError, match='do not fit'):
        cdr.read_odometry(data[:200])
    with pytest.raises(cdr.CdrError, match='XCDR1'):
        cdr.read_odometry(b'\x00\x07' + data[2:])
    with pytest.raises(cdr.CdrError):
        cdr.read_clock(data[:6])


def test_a_marker_template_filled_in_is_what_rclpy_serialises():
    """The obstacle publisher's MarkerArray: serialised once, then stamped and moved in place."""
    from visualization_msgs.msg import MarkerArray
    from avo_ismc.ros.wire import conversions
    from avo_ismc.ros.wire.cdr_template import CdrTemplate, sentinel_position, sentinel_stamp
    rng = np.random.default_rng(3)
    names = [f'obs_{i:0{1 + i % 4}d}' for i in range(57)]        # names of several lengths
    radii = rng.uniform(0.1, 2.0, len(names))

    def markers(stamps, positions):
        return MarkerArray(markers=[conversions.sphere_marker(t, n, i, p, r)
                                    for i, (n, t, p, r) in enumerate(
                                        zip(names, stamps, positions, radii))])
    sentinels = markers([s * 10**9 + ns for s, ns in map(sentinel_stamp, range(len(names)))],
                        [sentinel_position(i) for i in range(len(names))])
    template = CdrTemplate(serialize_message(sentinels), len(names))
    for t_ns in (0, 1_500_000_000, 12_345_678_901):
        positions = rng.normal(0, 50, (len(names), 3))
        filled = template.fill(t_ns, positions)
        expected = markers([t_ns] * len(names), positions)
        # rclpy leaves its alignment padding as it finds it: compare the messages (the
        # expected one through rclpy too, for its float32 colours), and the sizes
        reference = serialize_message(expected)
        assert deserialize_message(filled, MarkerArray) == deserialize_message(
            reference, MarkerArray)
        assert len(filled) == len(reference)
    with pytest.raises(ValueError, match='item 0'):
        CdrTemplate(serialize_message(markers([0] * len(names), positions)), len(names))


def _peer_cloud(frame='world', fields=None, point_step=None, data=None):
    from avo_ismc.ros.wire import peer_state
    msg = PointCloud2()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345_678_901
    msg.header.frame_id = frame
    layout = fields or peer_state.LAYOUT
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=1) for n, o, d in layout]
    msg.height, msg.width = 1, 1
    msg.point_step = msg.row_step = point_step or peer_state.POINT_STEP
    msg.data = data if data is not None else peer_state.pack(
        [1.0, -2.0, 3.5], [0.25, 0.5, -1.0], [0.125, 0.0, 2.0], [0.5, 0.25, -3.0], [0.4], [0.5],
        ['avo'])
    msg.is_dense = True
    return msg


def test_own_peer_state_messages_are_read_and_written_directly_as_rclpy_has_them():
    from avo_ismc.ros.wire import conversions, peer_state
    from avo_ismc.ros.wire.validation import _general_peer_state, check_peer_state
    msg = _peer_cloud()
    # rclpy leaves what it finds in the alignment padding, and DDS pads to 4 bytes: both read
    rclpy_bytes = serialize_message(msg)
    padded = rclpy_bytes + b'\x00' * ((-len(rclpy_bytes)) % 4)
    own = peer_state.OwnMessage('world')
    for data in (rclpy_bytes, padded):
        assert own.read(data) is not None
        t_ns, fast = check_peer_state(data, 'world')
        _, general = _general_peer_state(data, 'world')
        assert t_ns == 12_345_678_901 and fast.method == general.method == ('avo',)
        for name in ('position', 'velocity', 'v_bar', 'v_bar_dot', 'radius', 'reciprocity'):
            assert np.array_equal(getattr(fast, name), getattr(general, name)), name
    # the direct writer's bytes are rclpy's message
    written = conversions.peer_state_cdr(12_345_678_901, [1.0, -2.0, 3.5], [0.25, 0.5, -1.0],
                                         [0.125, 0.0, 2.0], [0.5, 0.25, -3.0], 0.4, 0.5, 'avo')
    assert deserialize_message(written, PointCloud2) == msg
    # another frame, another layout, another size: not this form (the general path reads them)
    assert own.read(serialize_message(_peer_cloud(frame='map'))) is None
    assert own.read(rclpy_bytes + b'\x00' * 8) is None
    f32 = [(n, 4 * i, 7) for i, (n, _, _) in enumerate(peer_state.LAYOUT[:-1])] + [
        ('method', 4 * len(peer_state.FLOAT_FIELDS), 2)]
    values = np.array([1.0, -2.0, 3.5, 0.25, 0.5, -1.0, 0.125, 0.0, 2.0, 0.5, 0.25, -3.0, 0.4,
                       0.5], dtype='<f4').tobytes() + b'\x01'
    foreign = serialize_message(_peer_cloud(fields=f32, point_step=57, data=values))
    assert own.read(foreign) is None
    _, state = check_peer_state(foreign, 'world')
    assert np.allclose(state.v_bar_dot, [[0.5, 0.25, -3.0]]) and state.method == ('avo',)


@pytest.mark.parametrize('which', ['obstacle', 'peer', 'foreign'])
def test_registered_point_fields_are_recognised_and_others_read_one_by_one(which):
    from avo_ismc.ros.wire import peer_state
    if which == 'obstacle':
        msg = PointCloud2(height=1, width=0, point_step=obstacle_cloud.POINT_STEP, fields=[
            PointField(name=n, offset=o, datatype=d, count=1)
            for n, o, d in obstacle_cloud.LAYOUT])
    elif which == 'peer':
        msg = _peer_cloud()
    else:       # the peer's fields but one name changed: never taken for a registered list
        layout = [('q' if n == 'vbar_y' else n, o, d) for n, o, d in peer_state.LAYOUT]
        msg = _peer_cloud(fields=layout)
    got = cdr.read_point_cloud(serialize_message(msg))
    assert got[5] == [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert (got[3], got[4], got[7]) == (msg.height, msg.width, msg.point_step)
