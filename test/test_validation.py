"""Layer 1: the input checks reject every fault kind of the robustness issue, and only those."""

import math

import numpy as np
import pytest

from avo_ismc.ros.wire import conversions
from avo_ismc.ros.wire.validation import (check_accel_stamped, check_clock, check_obstacle_markers,
                                          check_obstacle_states, check_odometry,
                                          check_twist_stamped, check_wrench_stamped, Rejected,
                                          StampOrder)
from rosgraph_msgs.msg import Clock
from visualization_msgs.msg import MarkerArray
import messages

NAN, INF = math.nan, math.inf
T = 1_230_000_000


def _reason(check, msg, *args):
    with pytest.raises(Rejected) as info:
        check(msg, *args)
    return info.value


def _states(n=3):
    ids = [f'obs_{i}' for i in range(n)]
    return conversions.obstacle_states(T, ids, np.arange(3 * n).reshape(n, 3), np.ones((n, 3)))


def _markers(n=3, radius=0.5):
    return MarkerArray(markers=[conversions.sphere_marker(T, f'obs_{i}', i, [i, 0, 0], radius)
                                for i in range(n)])


def test_valid_messages_pass_with_their_values():
    t, r, v, child = check_odometry(messages.odometry(T, [1, 2, 3], [0.1, 0.2, 0.3]))
    assert t == T and child == 'base_link'
    np.testing.assert_array_equal(r, [1, 2, 3])
    np.testing.assert_array_equal(v, [0.1, 0.2, 0.3])
    assert check_twist_stamped(messages.twist_stamped(T, [1, 0, 0]))[0] == T
    assert check_accel_stamped(messages.accel_stamped(T, [1, 0, 0]))[0] == T
    wrench = messages.wrench_stamped(T, [0, 0, 9.81])
    np.testing.assert_array_equal(check_wrench_stamped(wrench)[1], [0, 0, 9.81])
    t, ids, pos, vel = check_obstacle_states(_states())
    assert ids == ['obs_0', 'obs_1', 'obs_2'] and pos.shape == vel.shape == (3, 3)
    t, radii, clear = check_obstacle_markers(_markers())
    assert radii == {'obs_0': 0.5, 'obs_1': 0.5, 'obs_2': 0.5} and not clear
    cleared = check_obstacle_markers(MarkerArray(markers=[conversions.delete_all_marker(T)]))
    assert cleared[1:] == ({}, True)
    assert check_clock(conversions.clock(T)) == T
    empty = conversions.obstacle_states(T, [], np.zeros((0, 3)), np.zeros((0, 3)))
    assert check_obstacle_states(empty)[1] == []


@pytest.mark.parametrize('path', ['pose.pose.position.x', 'pose.pose.orientation.w',
                                  'twist.twist.linear.y', 'twist.twist.angular.z'])
@pytest.mark.parametrize('bad', [NAN, INF, -INF])
def test_odometry_with_a_non_finite_field_is_rejected(path, bad):
    msg = messages.odometry(T, [1, 2, 3], [0, 0, 0])
    *parents, leaf = path.split('.')
    obj = msg
    for p in parents:
        obj = getattr(obj, p)
    setattr(obj, leaf, bad)
    err = _reason(check_odometry, msg)
    assert err.kind == 'non-finite' and err.field == path.rsplit('.', 1)[0]


def test_covariance_nan_is_rejected():
    msg = messages.odometry(T, [1, 2, 3], [0, 0, 0])
    cov = np.zeros(36)
    cov[7] = NAN
    msg.twist.covariance = cov
    assert _reason(check_odometry, msg).field == 'twist.covariance'


def test_absurd_magnitudes_are_rejected():
    assert _reason(check_odometry, messages.odometry(T, [2e6, 0, 0], [0, 0, 0])).kind == \
        'absurd magnitude'
    err = _reason(check_odometry, messages.odometry(T, [0, 0, 0], [0, 2e3, 0]))
    assert err.kind == 'absurd magnitude' and err.field == 'twist.twist.linear'
    assert _reason(check_twist_stamped, messages.twist_stamped(T, [1e4, 0, 0])).kind == \
        'absurd magnitude'
    assert _reason(check_accel_stamped, messages.accel_stamped(T, [0, 0, 1e5])).kind == \
        'absurd magnitude'
    assert _reason(check_wrench_stamped, messages.wrench_stamped(T, [0, 0, 1e7])).kind == \
        'absurd magnitude'
    states = conversions.obstacle_states(T, ['a', 'b'], [[0, 0, 0], [0, 3e6, 0]], np.zeros((2, 3)))
    err = _reason(check_obstacle_states, states)
    assert err.field == 'transforms[1].translation'
    states = conversions.obstacle_states(T, ['a', 'b'], np.zeros((2, 3)), [[5e3, 0, 0], [0, 0, 0]])
    assert _reason(check_obstacle_states, states).field == 'twist[0].linear'
    markers = _markers()
    markers.markers[2].pose.position.z = -1e7
    assert _reason(check_obstacle_markers, markers).field == 'markers[2].pose.position'
    # just inside the limits is fine
    check_odometry(messages.odometry(T, [9.9e5, 0, 0], [0, 999.0, 0]))


@pytest.mark.parametrize('make', [
    lambda m: setattr(m.transforms[1].translation, 'y', NAN),
    lambda m: setattr(m.transforms[0].rotation, 'x', INF),
    lambda m: setattr(m.twist[2].linear, 'z', NAN),
    lambda m: setattr(m.twist[2].angular, 'x', -INF),
])
def test_obstacle_states_with_a_non_finite_field_are_rejected(make):
    msg = _states()
    make(msg)
    assert _reason(check_obstacle_states, msg).kind == 'non-finite'


def test_malformed_and_oversized_obstacle_states_are_rejected():
    msg = _states()
    msg.twist = msg.twist[:2]
    assert _reason(check_obstacle_states, msg).kind == 'malformed'
    msg = _states()
    msg.joint_names = ['a', 'a', 'b']
    assert _reason(check_obstacle_states, msg).kind == 'malformed'
    assert _reason(check_obstacle_states, _states(5), 4).kind == 'oversized'
    check_obstacle_states(_states(4), 4)


@pytest.mark.parametrize('radius', [0.0, -0.5, NAN, INF])
def test_obstacle_radius_must_be_a_finite_number_above_zero(radius):
    msg = _markers()
    msg.markers[1].scale.x = 2 * radius
    err = _reason(check_obstacle_markers, msg)
    assert err.kind == 'bad radius' and err.field == 'markers[1].scale.x'


def test_empty_oversized_and_anonymous_marker_arrays_are_rejected():
    assert _reason(check_obstacle_markers, MarkerArray()).kind == 'empty'
    assert _reason(check_obstacle_markers, _markers(6), 4).kind == 'oversized'
    msg = _markers()
    msg.markers[0].text = ''
    assert _reason(check_obstacle_markers, msg).kind == 'malformed'
    msg = _markers()
    msg.markers[2].text = 'obs_0'
    assert _reason(check_obstacle_markers, msg).kind == 'malformed'


def test_non_finite_commands_and_forces_are_rejected():
    for check, msg in ((check_twist_stamped, messages.twist_stamped(T, [NAN, 0, 0])),
                       (check_accel_stamped, messages.accel_stamped(T, [0, INF, 0])),
                       (check_wrench_stamped, messages.wrench_stamped(T, [0, 0, NAN]))):
        assert _reason(check, msg).kind == 'non-finite'
    msg = messages.wrench_stamped(T, [0, 0, 1])
    msg.wrench.torque.x = NAN
    assert _reason(check_wrench_stamped, msg).field == 'wrench.torque'


def test_invalid_times_are_malformed():
    clock = Clock()
    clock.clock.sec, clock.clock.nanosec = 1, 2_000_000_000
    assert _reason(check_clock, clock).kind == 'malformed'
    msg = messages.twist_stamped(T, [0, 0, 0])
    msg.header.stamp.sec = -5
    assert _reason(check_twist_stamped, msg).kind == 'malformed'


def test_stamp_order_rejects_only_strictly_older_stamps_per_stream():
    order = StampOrder()
    order.check('odom', 10)
    order.accept('odom', 10)
    order.check('odom', 10)                    # a repeat is not out of order
    order.check('other', 5)                    # streams are independent
    with pytest.raises(Rejected) as info:
        order.check('odom', 9)
    assert info.value.kind == 'out of order'
    order.accept('odom', 20)
    order.accept('odom', 15)                   # accept never moves the mark back
    assert order.last['odom'] == 20
