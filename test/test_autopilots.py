"""
Real autopilots: the PX4 bridge and the MAVROS recipe, each flown through a stand-in.

The PX4 bridge's conversions (:mod:`avo_ismc.ros.wire.px4`) need no px4_msgs and always run.
Its flight needs px4_msgs, which the PyPI ROS wheels lack and which this repository does not
carry (it is PX4's, built in the user's workspace to match their firmware): where it is
importable, the paper's scenario flies through ``guidance_node`` -> ``px4_bridge_node`` -> the
PX4 stand-in (``test/autopilot_standin.py px4``) and back; elsewhere that test is skipped,
saying so, and fails instead with ``AVO_ISMC_REQUIRE_PX4_MSGS=1``.

The MAVROS recipe (docs/interface.md) needs no message package of MAVROS's: ``guidance_node``
remapped onto MAVROS's names flies the paper's scenario through the MAVROS stand-in
(``test/autopilot_standin.py mavros``), whose endpoints have MAVROS's QoS and frames.
"""

import importlib.util
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from ros_helpers import Deadline, LineReader, repo_env

from avo_ismc.ros.nodes.px4_bridge_node import vehicle_task
from avo_ismc.ros.wire import px4
from avo_ismc.ros.wire.validation import check_odometry, Rejected, rotate
from avo_ismc.ros.wire import cdr

HERE = os.path.dirname(os.path.abspath(__file__))
HAVE_PX4_MSGS = importlib.util.find_spec('px4_msgs') is not None
NEEDS_PX4_MSGS = pytest.mark.skipif(
    not HAVE_PX4_MSGS and not os.environ.get('AVO_ISMC_REQUIRE_PX4_MSGS'),
    reason='px4_msgs is not importable here (not in the PyPI ROS wheels; build PX4/px4_msgs '
           'in the workspace, or set AVO_ISMC_REQUIRE_PX4_MSGS=1 to make this a failure)')


def q_yaw(deg):
    """PX4's attitude (w, x, y, z; body FRD to NED) of a heading ``deg`` (0 north, 90 east)."""
    half = math.radians(deg) / 2
    return np.array([math.cos(half), 0.0, 0.0, math.sin(half)])


def test_ned_becomes_enu_and_a_heading_of_90_degrees_points_the_body_east():
    # facing east (yaw 90 in NED): forward is east, left is north, up is up: base_link has the
    # axes of ENU itself
    r, q, v = px4.odometry(px4.POSE_FRAME_NED, (1.0, 2.0, -3.0), q_yaw(90),
                           px4.VELOCITY_FRAME_NED, (0.5, -0.25, 0.125))
    assert np.allclose(r, [2.0, 1.0, 3.0])                  # north 1, east 2, 3 m up
    assert np.allclose(q, [0.0, 0.0, 0.0, 1.0], atol=1e-12)
    assert np.allclose(v, [-0.25, 0.5, -0.125])             # east, north, down -> ENU
    # facing north (yaw 0): forward is +y in ENU, base_link turned 90 degrees left of east
    _r, q, _v = px4.odometry(px4.POSE_FRAME_NED, (0, 0, 0), q_yaw(0), px4.VELOCITY_FRAME_NED,
                             (0, 0, 0))
    assert np.allclose(q, [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])
    assert px4.yaw_of(q_yaw(90)) == pytest.approx(math.pi / 2)
    assert px4.yaw_of(q_yaw(-30)) == pytest.approx(math.radians(-30))


@pytest.mark.parametrize('yaw', [0.0, 90.0, -135.0])
def test_a_body_frd_velocity_reaches_the_world_frame_through_the_odometry(yaw):
    """Forward at 1 m/s in body FRD is the heading's direction, whichever the heading."""
    _r, q, v_child = px4.odometry(px4.POSE_FRAME_NED, (0, 0, 0), q_yaw(yaw),
                                  px4.VELOCITY_FRAME_BODY_FRD, (1.0, 0.0, -0.5))
    # in base_link (FLU): forward, and up 0.5 (FRD's z is down)
    assert np.allclose(v_child, [1.0, 0.0, 0.5], atol=1e-12)
    # and the world frame's, as the guidance reads the odometry (the twist rotated by q)
    heading = math.radians(yaw)
    expected = [math.sin(heading), math.cos(heading), 0.5]     # east, north, up
    assert np.allclose(rotate(q, v_child), expected, atol=1e-12)
    data = cdr.write_odometry(0, 'world', 'base_link', (0, 0, 0), v_child, q)
    assert np.allclose(check_odometry(data, 'world')[2], expected, atol=1e-12)


def test_an_frd_pose_frame_is_mirrored_into_a_z_up_frame_and_locked():
    r, q, v = px4.odometry(px4.POSE_FRAME_FRD, (1.0, 2.0, -3.0), q_yaw(0),
                           px4.VELOCITY_FRAME_FRD, (1.0, 0.0, 0.0))
    assert np.allclose(r, [1.0, -2.0, 3.0]) and np.allclose(q, [0, 0, 0, 1], atol=1e-12)
    assert np.allclose(v, [1.0, 0.0, 0.0])
    with pytest.raises(Rejected, match='after the first odometry came in NED') as err:
        px4.odometry(px4.POSE_FRAME_FRD, (0, 0, 0), q_yaw(0), px4.VELOCITY_FRAME_FRD,
                     (0, 0, 0), locked_frame=px4.POSE_FRAME_NED)
    assert err.value.kind == 'wrong frame'
    for pose, vel in ((px4.POSE_FRAME_UNKNOWN, px4.VELOCITY_FRAME_NED),
                      (px4.POSE_FRAME_NED, px4.VELOCITY_FRAME_FRD),
                      (px4.POSE_FRAME_FRD, px4.VELOCITY_FRAME_NED),
                      (px4.POSE_FRAME_NED, px4.VELOCITY_FRAME_UNKNOWN)):
        with pytest.raises(Rejected) as err:
            px4.odometry(pose, (0, 0, 0), q_yaw(0), vel, (0, 0, 0))
        assert err.value.kind == 'wrong frame', (pose, vel)


def test_nan_marks_what_px4_does_not_know():
    nan = math.nan
    for position, velocity in (((nan, 0, 0), (0, 0, 0)), ((0, 0, 0), (0, nan, 0))):
        with pytest.raises(Rejected) as err:
            px4.odometry(px4.POSE_FRAME_NED, position, q_yaw(0), px4.VELOCITY_FRAME_NED,
                         velocity)
        assert err.value.kind == 'non-finite'
    # no attitude: a world-frame velocity goes out with the identity orientation ...
    r, q, v = px4.odometry(px4.POSE_FRAME_NED, (1, 0, 0), (nan, nan, nan, nan),
                           px4.VELOCITY_FRAME_NED, (1.0, 0.0, 0.0))
    assert np.allclose(q, [0, 0, 0, 1]) and np.allclose(v, [0.0, 1.0, 0.0])
    # ... a body-frame one cannot be placed
    with pytest.raises(Rejected, match='without a known attitude'):
        px4.odometry(px4.POSE_FRAME_NED, (0, 0, 0), (nan, 0, 0, 0),
                     px4.VELOCITY_FRAME_BODY_FRD, (1, 0, 0))
    with pytest.raises(Rejected, match='not a unit quaternion'):
        px4.odometry(px4.POSE_FRAME_NED, (0, 0, 0), (2.0, 0, 0, 0), px4.VELOCITY_FRAME_NED,
                     (0, 0, 0))


def test_the_stamp_offset_from_reception_timesync_or_none():
    """PX4's clock runs 10 s behind the node's; messages arrive 1 to 4 ms after their stamp."""
    offset_ns = 10_000_000_000
    clock = px4.ClockOffset('reception', window_s=1.0)
    delays_us = [4000, 1500, 3000, 1000, 2500]
    for k, delay in enumerate(delays_us):
        px4_us = 5_000_000 + 10_000 * k
        clock.observe(px4_us * 1000 + offset_ns + delay * 1000, px4_us)
    # the least delay of the window stands: the offset plus 1 ms
    assert clock.offset_ns == offset_ns + 1_000_000
    assert clock.to_node_ns(6_000_000) == 6_000_000_000 + offset_ns + 1_000_000
    assert clock.to_px4_us(clock.to_node_ns(6_000_000)) == 6_000_000
    # 1 s later the samples of the window are new ones: a clock that stepped is followed
    clock.observe(7_000_000_000 + offset_ns + 2_000_000_000, 7_000_000)
    assert clock.offset_ns == offset_ns + 2_000_000_000
    synced = px4.ClockOffset('timesync')
    assert not synced.known
    synced.timesync(-250)
    assert synced.known and synced.to_node_ns(1000) == 1_000_000 - 250_000
    assert px4.ClockOffset('none').to_node_ns(42) == 42_000
    with pytest.raises(ValueError, match='stamp source'):
        px4.ClockOffset('gps')


def test_a_command_becomes_a_velocity_setpoint_in_the_pose_frame():
    sp = px4.setpoint(px4.POSE_FRAME_NED, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), math.radians(90))
    assert np.allclose(sp['velocity'], [2.0, 1.0, -3.0])
    assert np.allclose(sp['acceleration'], [0.2, 0.1, -0.3])
    assert all(math.isnan(x) for x in sp['position'] + sp['jerk'])
    assert sp['yaw'] == pytest.approx(math.pi / 2) and math.isnan(sp['yawspeed'])
    frd = px4.setpoint(px4.POSE_FRAME_FRD, (1.0, 2.0, 3.0), (0, 0, 0), 0.0)
    assert np.allclose(frd['velocity'], [1.0, -2.0, -3.0])


def test_topic_names_follow_the_client_namespace_and_the_message_version():
    assert px4.topic_name('vehicle_odometry', 'out') == '/fmu/out/vehicle_odometry'
    assert px4.topic_name('vehicle_status', 'out', version=4) == '/fmu/out/vehicle_status_v4'
    assert px4.topic_name('vehicle_status', 'out', version=4, versioned=False) == \
        '/fmu/out/vehicle_status'
    assert px4.topic_name('trajectory_setpoint', 'in', namespace='px4_1') == \
        '/px4_1/fmu/in/trajectory_setpoint'


def test_the_vehicle_status_says_who_flies_and_why_not():
    clock = px4.ClockOffset('none')
    counts = {'odometry': 3}
    now = 10_000_000_000

    def level(status, odom_ns=now - 10_000_000, fresh=True, engaged=True):
        task = vehicle_task(status, odom_ns, now, fresh, engaged, counts, clock,
                            px4.POSE_FRAME_NED, 0.1)
        return task.level, task.message

    assert level(None) == (2, 'no vehicle_status from PX4')
    assert level((True, 14), odom_ns=now - 600_000_000)[0] == 2
    assert level((False, 2), engaged=False) == (1, 'holding: PX4 is disarmed')
    assert level((True, 4), engaged=False) == (1, 'holding: PX4 is not in offboard '
                                                  '(AUTO_LOITER)')
    assert level((True, 14), fresh=False) == (1, 'holding: no cmd_vel younger than 0.1 s')
    assert level((True, 14)) == (0, "forwarding the guidance's commands")


@pytest.mark.skipif(HAVE_PX4_MSGS, reason='px4_msgs is importable here: the bridge starts')
def test_without_px4_msgs_the_bridge_says_what_it_needs_and_exits_2():
    proc = subprocess.run([sys.executable, '-m', 'avo_ismc.ros.nodes.px4_bridge_node'],
                          env=repo_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'px4_bridge_node needs px4_msgs' in proc.stderr and 'Traceback' not in proc.stderr


@NEEDS_PX4_MSGS
@pytest.mark.slow
@pytest.mark.realtime
@pytest.mark.parametrize('standin', [(), ('--body-velocity', '--yaw-deg', '90')])
def test_the_paper_scenario_flies_through_px4s_topics(nodes, observer, standin):
    """
    guidance_node -> px4_bridge_node -> the PX4 stand-in and back, in realtime: PX4 disarmed in
    position mode at first; offboard and arming asked for through the bridge's services; the
    vehicle reaches the target with no contact, within 1.2x of the in-process arrival
    (17.65 s), and the stand-in's modes change as PX4's would. Offboard is asked for once the
    guidance says its inputs are fresh, as a pilot would.
    """
    from std_srvs.srv import SetBool, Trigger
    nodes.start('obstacles', 'obstacle_publisher_node', '-p', 'mode:=realtime', '-p',
                'start_with_plant:=true')
    nodes.start('guidance', 'guidance_node')
    bridge = nodes.start('bridge', 'px4_bridge_node')

    def engage():
        bridge.wait_for('PX4: disarmed, POSCTL', 60)
        _wait_until_guidance_is_ready(observer)
        # PX4 accepts offboard only once the stream has come for a while: ask until it does,
        # as a pilot would; then arm
        for name, cls, request, answer in (
                ('/px4_bridge/offboard', Trigger, Trigger.Request(), 'command 176: result 0'),
                ('/px4_bridge/arm', SetBool, SetBool.Request(data=True), 'command 400: result 0')):
            client = observer.node.create_client(cls, name)
            assert client.wait_for_service(timeout_sec=30), name
            deadline = Deadline(20)
            while not bridge.has(answer):
                assert not deadline.passed(), (name, nodes.log('bridge'))
                future = client.call_async(request)
                observer.wait_for(future.done, 10, name)
                assert future.result().success, name
                observer.spin(0.5)
    events = _fly_through(nodes, ['px4', *standin], engage)
    modes = [(e['armed'], e['nav_state']) for e in events if e['event'] == 'mode']
    assert modes == [(False, 'OFFBOARD'), (True, 'OFFBOARD')], modes
    assert 'engaged: the guidance flies the vehicle' in nodes.log('bridge')


@pytest.mark.slow
@pytest.mark.realtime
def test_the_paper_scenario_flies_through_mavros_names(nodes, observer):
    """
    The recipe of docs/interface.md, as it stands: ``guidance_node`` with ``odom`` and
    ``cmd_vel`` remapped onto MAVROS's topics and ``world_frame:=map`` flies the paper's scenario
    through the MAVROS stand-in (best-effort odometry in ``map``, the twist in a ``base_link``
    turned 30 degrees; a best-effort setpoint subscription), engaged once the guidance says its
    inputs are fresh, with no contact and within 1.2x of the in-process arrival; its setpoints
    say ``map``, and it rejects nothing.
    """
    nodes.start('obstacles', 'obstacle_publisher_node', '-p', 'mode:=realtime', '-p',
                'start_with_plant:=true', '-p', 'world_frame:=map')
    guidance = nodes.start('guidance', 'guidance_node', *MAVROS_RECIPE)
    guidance.wait_for('realtime guidance', 60)
    statuses = {}

    def engage():
        # the pilot switches to offboard and arms once the guidance says its inputs are fresh
        statuses.update(inputs=_wait_until_guidance_is_ready(observer))
        from std_srvs.srv import Trigger
        client = observer.node.create_client(Trigger, '/mavros_standin/engage')
        assert client.wait_for_service(timeout_sec=30)
        future = client.call_async(Trigger.Request())
        observer.wait_for(future.done, 10, 'engage')
    events = _fly_through(nodes, ['mavros', '--yaw-deg', '30'], engage)
    frames = [e['frame_id'] for e in events if e['event'] == 'setpoint_frame']
    assert frames == ['map'], frames
    values = {kv.key: kv.value for kv in statuses['inputs']['guidance: inputs'].values}
    assert values['rejected_total'] == '0' and values['incompatible_qos_total'] == '0', values


#: docs/interface.md's MAVROS recipe, word for word
MAVROS_RECIPE = ('-r', 'odom:=/mavros/local_position/odom',
                 '-r', 'cmd_vel:=/mavros/setpoint_velocity/cmd_vel',
                 '-p', 'world_frame:=map')


def _wait_until_guidance_is_ready(observer):
    """Wait for ``guidance: inputs`` OK on /diagnostics; return the newest status of each name."""
    from diagnostic_msgs.msg import DiagnosticStatus
    latest = observer.statuses()
    observer.wait_for(lambda: 'guidance: inputs' in latest
                      and latest['guidance: inputs'].level == DiagnosticStatus.OK, 60,
                      'the guidance with fresh inputs')
    return latest


def _fly_through(nodes, standin_args, engage):
    """
    Run the stand-in with ``standin_args``, ``engage()`` it, wait for the arrival; check no
    contact and the arrival within 1.2x of the in-process one (17.65 s); return its events.
    """
    proc = subprocess.Popen([sys.executable, os.path.join(HERE, 'autopilot_standin.py'),
                             *standin_args], env=nodes.domain.env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        lines = LineReader(proc.stdout)
        engage()
        lines.wait_for('"event": "arrived"', 60)
    finally:
        proc.send_signal(2)
        proc.wait(timeout=20)
    text = lines.text(5.0)
    with open(os.path.join(nodes.log_dir, f'{standin_args[0]}_standin.log'), 'w',
              encoding='utf-8') as f:
        f.write(text)
    events = [json.loads(line) for line in text.splitlines() if line.startswith('{')]
    arrived = next(e for e in events if e['event'] == 'arrived')
    assert arrived['t_s'] <= 1.2 * 17.65 and arrived['clearance_m'] > 0.0, arrived
    return events
