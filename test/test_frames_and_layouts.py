"""
What the inputs mean, without DDS: Odometry frames as nav_msgs defines them, goals, and the
PointCloud2 layouts that trackers publish, each compared with the package's own layout.
"""

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2, PointField

from avo_ismc.core.method import METHOD_NAMES
from avo_ismc.ros.wire import conversions, obstacle_cloud
from avo_ismc.ros.wire.validation import (check_goal_pose, check_obstacle_cloud, check_odometry,
                                          Rejected)
import tracker_clouds
import messages

IDS = np.array([4, 9, 2])
POS = np.array([[1.0, 2.0, 3.0], [-4.5, 0.25, 6.0], [7.0, -8.0, 0.5]])
VEL = np.array([[0.5, 0.0, -0.25], [0.0, 1.5, 0.0], [-1.0, 0.0, 0.75]])
RADIUS = np.array([0.5, 1.25, 0.75])


def _odometry(yaw, vx, frame='world'):
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = frame, 'base_link'
    msg.pose.pose.orientation.z = math.sin(yaw / 2)
    msg.pose.pose.orientation.w = math.cos(yaw / 2)
    msg.pose.pose.position.x = 3.0
    msg.twist.twist.linear.x = vx
    return msg


@pytest.mark.parametrize('raw', [False, True], ids=['message', 'cdr'])
def test_the_twist_is_rotated_from_the_child_frame_into_the_world(raw):
    """Yaw 90 degrees, twist.linear.x = 1 in base_link: the world velocity is (0, 1, 0)."""
    msg = _odometry(math.pi / 2, 1.0)
    _t, r, v, child = check_odometry(serialize_message(msg) if raw else msg, 'world')
    assert child == 'base_link' and r.tolist() == [3.0, 0.0, 0.0]
    np.testing.assert_allclose(v, [0.0, 1.0, 0.0], atol=1e-15)
    # a general rotation: the world velocity is R(q) v_child, R from the quaternion's matrix
    yaw, pitch = 0.7, -0.4
    q = np.array([-math.sin(pitch / 2) * math.sin(yaw / 2), math.sin(pitch / 2) *
                  math.cos(yaw / 2), math.cos(pitch / 2) * math.sin(yaw / 2),
                  math.cos(pitch / 2) * math.cos(yaw / 2)])
    msg.pose.pose.orientation.x, msg.pose.pose.orientation.y = q[0], q[1]
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = q[2], q[3]
    msg.twist.twist.linear.y, msg.twist.twist.linear.z = -2.0, 0.5
    x, y, z, w = q
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    _t, _r, v, _ = check_odometry(serialize_message(msg) if raw else msg, 'world')
    np.testing.assert_allclose(v, rot @ [1.0, -2.0, 0.5], atol=1e-12)


@pytest.mark.parametrize('raw', [False, True], ids=['message', 'cdr'])
def test_an_input_in_another_frame_is_rejected_and_named(raw):
    msg = _odometry(0.0, 1.0, frame='odom')
    with pytest.raises(Rejected) as info:
        check_odometry(serialize_message(msg) if raw else msg, 'world')
    assert info.value.kind == 'wrong frame' and info.value.field == 'header.frame_id'
    assert "'odom'" in info.value.reason and "'world'" in info.value.reason
    assert check_odometry(msg, 'odom')[2].tolist() == [1.0, 0.0, 0.0]   # world_frame: odom


def test_an_orientation_that_is_not_a_unit_quaternion_is_rejected():
    msg = _odometry(0.0, 1.0)
    msg.pose.pose.orientation.w = 0.0       # all zero: no rotation can be read from it
    with pytest.raises(Rejected, match='unit quaternion'):
        check_odometry(msg, 'world')


def test_the_plants_odometry_is_read_back_as_its_world_velocity():
    data = conversions.odometry_cdr(5, [1, 2, 3], [0.5, -1, 2])
    assert check_odometry(data, 'world')[2].tolist() == [0.5, -1.0, 2.0]


def test_a_goal_pose_gives_its_position_in_the_world_frame():
    goal = PoseStamped()
    goal.header.frame_id = 'world'
    goal.pose.position.x, goal.pose.position.y, goal.pose.position.z = 4.0, -2.0, 5.0
    assert check_goal_pose(goal, 'world')[1].tolist() == [4.0, -2.0, 5.0]
    goal.header.frame_id = 'map'
    with pytest.raises(Rejected, match='world frame'):
        check_goal_pose(goal, 'world')
    goal.header.frame_id = 'world'
    goal.pose.position.z = math.nan
    with pytest.raises(Rejected, match='not finite'):
        check_goal_pose(goal, 'world')


# ----------------------------------------------------------------------------- tracker clouds
def _cloud(layout, point_step, bigendian=False, ids=IDS, radius=RADIUS, vel=VEL):
    """A PointCloud2 of POS with ``layout`` = [(name, offset, 'f4'|'f8'|'u2'|...)]."""
    return tracker_clouds.cloud(layout, point_step, POS, vel, ids, radius, bigendian)


STANDARD = messages.obstacle_cloud(0, IDS.astype(np.uint32), POS, VEL, RADIUS)


def _read(msg, default_radius=None):
    return check_obstacle_cloud(serialize_message(msg), 100, 'world', default_radius)


def _same(got, ids=IDS, pos=POS, vel=VEL, radius=RADIUS, rtol=0.0):
    _t, g_ids, g_pos, g_vel, g_radius = got
    assert g_ids.tolist() == list(ids)
    np.testing.assert_allclose(g_pos, pos, rtol=rtol)
    np.testing.assert_allclose(g_vel, vel, rtol=rtol)
    np.testing.assert_allclose(g_radius, radius, rtol=rtol)


def test_the_standard_layout_reads_back_exactly():
    _same(_read(STANDARD))


@pytest.mark.parametrize('name', sorted(tracker_clouds.LAYOUTS))
@pytest.mark.parametrize('bigendian', [False, True], ids=['little', 'big'])
def test_tracker_layouts_read_as_the_standard_one(name, bigendian):
    layout, step = tracker_clouds.LAYOUTS[name]
    # float32 holds these values exactly (multiples of 1/4), so the comparison is exact
    _same(_read(_cloud(layout, step, bigendian)))


def test_a_cloud_without_radius_takes_the_default_or_is_rejected():
    msg = _cloud(*tracker_clouds.NO_RADIUS)
    _same(_read(msg, default_radius=0.8), radius=np.full(3, 0.8))
    with pytest.raises(Rejected, match="no field 'radius'"):
        _read(msg)


def test_a_cloud_without_velocities_or_ids_is_static_and_numbered_by_index():
    msg = _cloud(*tracker_clouds.STATIC)
    _same(_read(msg), ids=[0, 1, 2], vel=np.zeros((3, 3)))


def test_a_partial_velocity_or_position_is_rejected_by_name():
    msg = _cloud([('x', 0, 'f8'), ('y', 8, 'f8'), ('z', 16, 'f8'), ('vx', 24, 'f8'),
                  ('radius', 32, 'f8')], 40)
    with pytest.raises(Rejected, match="no field 'vy'"):
        _read(msg)
    msg = _cloud([('x', 0, 'f8'), ('z', 16, 'f8'), ('radius', 32, 'f8')], 40)
    with pytest.raises(Rejected, match="no field 'y'"):
        _read(msg)


def test_tracker_clouds_go_through_the_same_checks():
    layout, step = tracker_clouds.LAYOUTS['float32, reordered, padded']
    bad = _cloud(layout, step, radius=np.array([0.5, -1.0, 0.75]))
    with pytest.raises(Rejected, match=r'data\[1\].radius'):
        _read(bad)
    with pytest.raises(Rejected, match='repeated obstacle id'):
        _read(_cloud(layout, step, ids=np.array([4, 4, 2])))
    moved = _cloud(layout, step)
    moved.header.frame_id = 'camera'
    with pytest.raises(Rejected, match='world frame'):
        _read(moved)


def test_an_empty_cloud_is_no_obstacles_in_any_layout_or_frame():
    empty = PointCloud2()                   # as `ros2 topic pub` sends it: no fields at all
    empty.header.frame_id = 'velodyne'
    _t, ids, pos, vel, radius = check_obstacle_cloud(serialize_message(empty), 100, 'world')
    assert len(ids) == 0 and pos.shape == (0, 3) and vel.shape == (0, 3) and len(radius) == 0
    assert obstacle_cloud.unpack([], 0, 0, 0, 0, b'')[1].shape == (0, 3)


# ----------------------------------------------------------------------------- peer states
PEER = dict(position=[[1.0, -2.0, 5.0]], velocity=[[0.5, 0.25, 0.0]],
            v_bar=[[0.75, 0.25, -0.125]], v_bar_dot=[[0.0, 1.5, -2.0]], radius=[0.5],
            reciprocity=[0.5], method=['ismc'])


def _peer_message(**changes):
    from avo_ismc.ros.wire import peer_state
    values = {**PEER, **changes}
    data = conversions.peer_state_cdr(7_000_000, *(values[k] for k in (
        'position', 'velocity', 'v_bar', 'v_bar_dot', 'radius', 'reciprocity', 'method')))
    assert peer_state.POINT_STEP == 113
    return data


def test_a_peer_state_reads_back_exactly_as_rosbags_and_rclpy_see_it():
    from rclpy.serialization import deserialize_message
    from avo_ismc.ros.wire.validation import check_peer_state
    data = _peer_message()
    t_ns, state = check_peer_state(data, 'world')
    assert t_ns == 7_000_000 and len(state) == 1 and state.method == ('ismc',)
    for name in ('position', 'velocity', 'v_bar', 'v_bar_dot', 'radius', 'reciprocity'):
        assert np.asarray(getattr(state, name)).tolist() == PEER[name], name
    # an ordinary PointCloud2 to any other client: named fields, one point, frame world
    msg = deserialize_message(data, PointCloud2)
    assert (msg.header.frame_id, msg.height, msg.width, msg.point_step) == ('world', 1, 1, 113)
    assert [f.name for f in msg.fields][:3] == ['x', 'y', 'z'] and msg.fields[-1].name == 'method'
    # and the same message object, in another layout (float32, reordered, big-endian)
    from avo_ismc.ros.wire import peer_state
    fields = list(reversed(peer_state.FLOAT_FIELDS))
    layout = [(name, 4 * i, 'f4') for i, name in enumerate(fields)] + [('method', 56, 'u1')]
    dtype = np.dtype({'names': [n for n, _, _ in layout],
                      'formats': ['>' + f for _, _, f in layout],
                      'offsets': [o for _, o, _ in layout], 'itemsize': 60})
    points = np.zeros(1, dtype)
    for i, f in enumerate(peer_state.VECTORS['position']):
        points[f] = PEER['position'][0][i]
    for group in ('velocity', 'v_bar', 'v_bar_dot'):
        for i, f in enumerate(peer_state.VECTORS[group]):
            points[f] = PEER[group][0][i]
    points['radius'], points['reciprocity'] = 0.5, 0.5
    points['method'] = METHOD_NAMES.index('ismc')
    foreign = PointCloud2()
    foreign.header.frame_id = 'world'
    foreign.height = foreign.width = 1
    kinds = {'f4': 7, 'u1': 2}
    foreign.fields = [PointField(name=n, offset=o, datatype=kinds[f], count=1)
                      for n, o, f in layout]
    foreign.is_bigendian, foreign.point_step, foreign.row_step = True, 60, 60
    foreign.data = points.tobytes()
    _t, other = check_peer_state(serialize_message(foreign), 'world')
    for name in ('position', 'velocity', 'v_bar', 'v_bar_dot', 'radius', 'reciprocity'):
        assert np.asarray(getattr(other, name)).tolist() == PEER[name], name
    assert other.method == ('ismc',)


@pytest.mark.parametrize('change, field', [
    ({'v_bar': [[math.nan, 0.0, 0.0]]}, 'data[0].vbar_x vbar_y vbar_z'),
    ({'radius': [0.0]}, 'data[0].radius'),
    ({'reciprocity': [1.5]}, 'data[0].reciprocity'),
    ({'position': [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], 'velocity': [[0.0] * 3] * 2,
      'v_bar': [[0.0] * 3] * 2, 'v_bar_dot': [[0.0] * 3] * 2, 'radius': [0.5, 0.5],
      'reciprocity': [0.5, 0.5], 'method': ['ismc', 'avo']}, 'width'),
])
def test_a_bad_peer_state_is_rejected_naming_the_field(change, field):
    from avo_ismc.ros.wire.validation import check_peer_state
    with pytest.raises(Rejected) as info:
        check_peer_state(_peer_message(**change), 'world')
    assert info.value.field == field


def test_a_peer_state_without_a_field_or_in_another_frame_is_rejected():
    from rclpy.serialization import deserialize_message
    from avo_ismc.ros.wire.validation import check_peer_state
    msg = deserialize_message(_peer_message(), PointCloud2)
    msg.header.frame_id = 'map'
    with pytest.raises(Rejected, match='world frame'):
        check_peer_state(serialize_message(msg), 'world')
    msg.header.frame_id = 'world'
    msg.fields = [f for f in msg.fields if f.name != 'reciprocity']
    with pytest.raises(Rejected, match="no field 'reciprocity'"):
        check_peer_state(serialize_message(msg), 'world')
