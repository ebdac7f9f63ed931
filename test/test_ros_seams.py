"""
Every seam with the rest of ROS, against clients that are not the package's.

The clients are rclpy publishers and subscriptions made here with ``QoSProfile`` defaults
(reliable, volatile: ``ros2 topic pub``, most nodes) or ``qos_profile_sensor_data`` (best effort:
drivers, PX4's bridge), never with the package's own QoS helpers. The nodes are started bare, as
``ros2 run avo_ismc <node>`` starts them.
"""

import math
import os

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from ros_helpers import REPO
from std_srvs.srv import SetBool

DEFAULT = QoSProfile(depth=10)
SENSOR = qos_profile_sensor_data
PROFILES = {'default': DEFAULT, 'sensor_data': SENSOR}


def _stamped(msg, obs, frame='world'):
    msg.header.stamp = obs.node.get_clock().now().to_msg()
    msg.header.frame_id = frame
    return msg


def _odometry(obs, yaw=0.0, v=(0.0, 0.0, 0.0), frame='world'):
    msg = _stamped(Odometry(), obs, frame)
    msg.child_frame_id = 'base_link'
    msg.pose.pose.position.z = 5.0
    msg.pose.pose.orientation.z = math.sin(yaw / 2)
    msg.pose.pose.orientation.w = math.cos(yaw / 2)
    msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z = v
    return msg


def _ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _values(status):
    return {kv.key: kv.value for kv in status.values}


@pytest.mark.parametrize('odom_qos,cloud_qos', [('default', 'sensor_data'),
                                                ('sensor_data', 'default')])
def test_a_bare_guidance_is_fed_by_ordinary_publishers(nodes, observer, odom_qos, cloud_qos):
    """``ros2 run avo_ismc guidance_node``, fed /odom and an empty /obstacles/cloud."""
    log = nodes.start('guidance', 'guidance_node')
    log.wait_for('realtime guidance', 60)
    obs = observer
    odom = obs.node.create_publisher(Odometry, '/odom', PROFILES[odom_qos])
    cloud = obs.node.create_publisher(PointCloud2, '/obstacles/cloud', PROFILES[cloud_qos])
    got = {'default': [], 'sensor_data': []}
    for name, qos in PROFILES.items():
        obs.node.create_subscription(TwistStamped, '/cmd_vel',
                                     lambda m, n=name: got[n].append(m), qos)
    statuses = obs.statuses()
    obs.every(0.02, lambda: odom.publish(_odometry(obs)))
    obs.every(0.05, lambda: cloud.publish(_stamped(PointCloud2(), obs)))
    obs.wait_for(lambda: len(got['default']) > 20 and len(got['sensor_data']) > 20, 60,
                 'cmd_vel at both QoS')
    msg = got['default'][-1]
    assert msg.header.frame_id == 'world'
    assert all(math.isfinite(x) for x in (msg.twist.linear.x, msg.twist.linear.y))
    # it flies towards the default target (22, 0, 5) once the inputs are fresh
    obs.wait_for(lambda: got['default'][-1].twist.linear.x > 0.1, 30, 'a command to the target')
    obs.wait_for(lambda: 'guidance: inputs' in statuses, 10, 'the inputs status')
    values = _values(statuses['guidance: inputs'])
    assert values['incompatible_qos_total'] == '0' and values['rejected_total'] == '0'
    assert statuses['guidance: inputs'].hardware_id == '/'
    # it decides on each odometry, at 50 Hz here: every other period of its 100 Hz is missed,
    # and its deadlines say so
    obs.wait_for(lambda: 'guidance: deadlines' in statuses
                 and statuses['guidance: deadlines'].level == DiagnosticStatus.WARN, 10,
                 'the deadlines status WARN')
    assert 'periods missed' in statuses['guidance: deadlines'].message


def test_a_running_guidance_takes_every_tracker_layout(nodes, observer):
    """
    Clouds from a tracker, into a running guidance, in every layout the cloud reader accepts
    (float32 or float64, fields reordered and padded, either byte order, any integer id or
    none, no velocities, no radius with ``default_obstacle_radius_m``): each is decided on
    with all its obstacles (a different count each, in the status), none is rejected, and they
    are where the cloud says: in a row on the way to the target, so the target velocity turns
    aside (a cloud misread, say in the wrong byte order, puts them near the origin, 5 m below
    the vehicle, and the target velocity heads straight for the target).
    """
    import tracker_clouds
    log = nodes.start('guidance', 'guidance_node', '-p', 'default_obstacle_radius_m:=0.8')
    log.wait_for('realtime guidance', 60)
    obs = observer
    odom = obs.node.create_publisher(Odometry, '/odom', DEFAULT)
    cloud = obs.node.create_publisher(PointCloud2, '/obstacles/cloud', SENSOR)
    status, target = [], {}
    obs.node.create_subscription(DiagnosticArray, '/guidance/status',
                                 lambda m: status.append((_ns(m.header), m.status[0])), DEFAULT)
    obs.node.create_subscription(TwistStamped, '/target_vel',
                                 lambda m: target.__setitem__(_ns(m.header), m.twist.linear),
                                 DEFAULT)
    statuses = obs.statuses()
    cases = [(f'{name}, {"big" if big else "little"}-endian', layout, big)
             for name, layout in sorted(tracker_clouds.LAYOUTS.items())
             for big in (False, True)]
    cases += [('no radius', tracker_clouds.NO_RADIUS, True),
              ('no velocities, no ids', tracker_clouds.STATIC, False)]
    current = {}

    def publish():
        if current:
            msg = _stamped(current['msg'], obs)
            cloud.publish(msg)
    obs.every(0.02, lambda: odom.publish(_odometry(obs)))
    obs.every(0.05, publish)
    for n, (name, (layout, step), big) in enumerate(cases, start=2):
        k = np.arange(n)
        pos = np.stack([3.0 + k, np.zeros(n), np.full(n, 5.0)], axis=1)
        vel = np.stack([np.zeros(n), np.full(n, -0.25), np.zeros(n)], axis=1)
        current['msg'] = tracker_clouds.cloud(layout, step, pos, vel, 10 + k, np.full(n, 0.5),
                                              big)
        obs.wait_for(lambda n=n: status and _values(status[-1][1]).get('obstacles_input') ==
                     str(n) and _values(status[-1][1])['stale_inputs'] == '', 30,
                     f'a decision on the {n} obstacles of the {name} cloud')
        # that decision's own target velocity (the same stamp; the topics come apart)
        stamp = status[-1][0]
        obs.wait_for(lambda s=stamp: s in target, 5, 'the decision\'s target_vel')
        aside = math.hypot(target[stamp].y, target[stamp].z)
        assert aside > 0.1, (name, target[stamp])
    obs.wait_for(lambda: 'guidance: inputs' in statuses, 10, 'the inputs status')
    assert _values(statuses['guidance: inputs'])['rejected_total'] == '0'
    assert _values(status[-1][1])['rejected_messages'] == '0'


def test_a_guidance_with_no_admissible_velocity_falls_back_and_says_so(nodes, observer):
    """
    An obstacle a tracker reports overlapping the vehicle (0.3 m away, radii 0.5 + 0.5): no
    velocity is admissible, the decision falls back to the least penetration, and both the
    decision's status and ``guidance: decision`` say so (WARN), not a safe stop (ERROR).
    """
    log = nodes.start('guidance', 'guidance_node')
    log.wait_for('realtime guidance', 60)
    obs = observer
    odom = obs.node.create_publisher(Odometry, '/odom', DEFAULT)
    cloud = obs.node.create_publisher(PointCloud2, '/obstacles/cloud', SENSOR)
    statuses = obs.statuses()
    import messages
    overlapping = messages.obstacle_cloud(0, np.array([7]), np.array([[0.3, 0.0, 5.0]]),
                                          np.zeros((1, 3)), np.array([0.5]))
    obs.every(0.02, lambda: odom.publish(_odometry(obs)))
    obs.every(0.05, lambda: cloud.publish(_stamped(overlapping, obs)))
    obs.wait_for(lambda: 'guidance: decision' in statuses
                 and statuses['guidance: decision'].level == DiagnosticStatus.WARN, 30,
                 'the decision status WARN')
    assert 'no admissible velocity in' in statuses['guidance: decision'].message
    assert int(_values(statuses['guidance: decision'])['fallbacks']) > 0
    log.wait_for('least-penetration fallback', 5)


def test_without_numba_the_guidance_says_so_once_and_numpy_flies(nodes, observer, tmp_path):
    """A machine where numba cannot load: one warning, the reason, and the same service."""
    shadow = tmp_path / 'shadow'
    shadow.mkdir()
    (shadow / 'numba.py').write_text('raise ImportError("numba is switched off by the test")\n')
    path = os.pathsep.join([str(shadow), REPO, os.environ.get('PYTHONPATH', '')])
    log = nodes.start('guidance', 'guidance_node', '-p', 'target_position_m:=[3.0, 0.0, 5.0]',
                      env={'PYTHONPATH': path})
    log.wait_for('realtime guidance', 60)
    obs = observer
    odom = obs.node.create_publisher(Odometry, '/odom', DEFAULT)
    cloud = obs.node.create_publisher(PointCloud2, '/obstacles/cloud', DEFAULT)
    got = []
    obs.node.create_subscription(TwistStamped, '/cmd_vel', got.append, DEFAULT)
    obs.every(0.02, lambda: odom.publish(_odometry(obs)))
    obs.every(0.05, lambda: cloud.publish(_stamped(PointCloud2(), obs)))
    obs.wait_for(lambda: got and got[-1].twist.linear.x > 0.1, 60, 'a command to the target')
    text = log.text(1.0)
    assert 'kernel numpy' in text
    warning = ('the compiled kernel is not available, numpy decides: numba could not be '
               'imported (ImportError: numba is switched off by the test)')
    assert text.count(warning) == 1, text


def test_the_controller_reads_the_odometry_twist_in_the_child_frame(nodes, observer):
    """
    Yaw 90 degrees and twist.linear.x = 1 is the world velocity (0, 1, 0). With the command
    vbar = (0.5, 0.5, 0) the sliding variable v - vbar is (-0.5, 0.5, 0), so the law
    u = m g e3 - K sign(v - vbar) pushes +x and -y; read as a world velocity (1, 0, 0) it
    would push -x and +y. The horizontal force is bounded at 0.5 N (``force_limit_n``): the K of
    1 N saturates, and ``velocity_controller: force`` says so (WARN).
    """
    log = nodes.start('controller', 'velocity_controller_node', '-p',
                      'force_limit_n:=[0.5, 0.5, 0.0]')
    log.wait_for('realtime ismc controller', 60)
    obs = observer
    statuses = obs.statuses()
    odom = obs.node.create_publisher(Odometry, '/odom', SENSOR)
    cmd = obs.node.create_publisher(TwistStamped, '/cmd_vel', DEFAULT)
    accel = obs.node.create_publisher(AccelStamped, '/cmd_accel', DEFAULT)
    forces = []
    obs.node.create_subscription(WrenchStamped, '/wrench', forces.append, DEFAULT)

    def feed():
        command = _stamped(TwistStamped(), obs)
        command.twist.linear.x = command.twist.linear.y = 0.5
        cmd.publish(command)
        accel.publish(_stamped(AccelStamped(), obs))
        odom.publish(_odometry(obs, yaw=math.pi / 2, v=(1.0, 0.0, 0.0)))
    obs.every(0.02, feed)
    # until the command is in effect: before the controller has matched cmd_vel it holds
    # (hover force only); either reading of the twist then pushes sideways
    obs.wait_for(lambda: len(forces) > 5 and forces[-1].wrench.force.x != 0.0, 60,
                 'a wrench of the command')
    f = forces[-1].wrench.force
    assert forces[-1].header.frame_id == 'world'
    assert f.x == pytest.approx(0.5) and f.y == pytest.approx(-0.5)
    assert f.z == pytest.approx(9.81)
    obs.wait_for(lambda: 'velocity_controller: force' in statuses
                 and statuses['velocity_controller: force'].level == DiagnosticStatus.WARN, 10,
                 'the force status WARN')
    assert 'saturated in' in statuses['velocity_controller: force'].message


def test_odometry_in_another_frame_is_rejected_counted_and_named(nodes, observer):
    log = nodes.start('guidance', 'guidance_node')
    log.wait_for('realtime guidance', 60)
    obs = observer
    odom = obs.node.create_publisher(Odometry, '/odom', DEFAULT)
    statuses = obs.statuses()
    obs.every(0.05, lambda: odom.publish(_odometry(obs, frame='odom')))
    obs.wait_for(lambda: log.has("odom: rejected a message (wrong frame): header.frame_id: "
                                 "frame 'odom' is not the world frame 'world'"), 30,
                 'the warning naming the frame')

    def counted():
        status = statuses.get('guidance: inputs')
        return status is not None and int(_values(status).get('rejected odom wrong frame', 0))
    obs.wait_for(counted, 15, 'the wrong-frame count on /diagnostics')
    assert statuses['guidance: inputs'].level == DiagnosticStatus.WARN
    # odom has a publisher (it is rejected, not missing); nothing publishes the obstacles
    assert _values(statuses['guidance: inputs'])['unmatched_inputs'] == '/obstacles/cloud'


def test_a_publisher_of_another_type_on_an_input_is_named_and_counted(nodes, observer):
    """
    A std_msgs/String publisher on /odom (a wrong remap): DDS matches nothing, so no message
    reaches the node to be rejected; the node sees it in the graph, warns once naming the
    topic, the type and the publisher's node, and counts it.
    """
    from std_msgs.msg import String
    log = nodes.start('guidance', 'guidance_node')
    log.wait_for('realtime guidance', 60)
    obs = observer
    statuses = obs.statuses()
    wrong = obs.node.create_publisher(String, '/odom', DEFAULT)
    obs.every(0.05, lambda: wrong.publish(String(data='not an odometry')))
    obs.wait_for(lambda: 'guidance: inputs' in statuses and _values(
        statuses['guidance: inputs']).get('incompatible_type /odom subscription', '0') != '0',
        30, 'the other type counted on /diagnostics')
    status = statuses['guidance: inputs']
    assert _values(status)['rejected_total'] == '0'       # nothing arrived to be rejected
    assert int(_values(status)['incompatible_type_total']) >= 1
    log.wait_for('/odom: a publisher of another message type is on this topic '
                 "(std_msgs/msg/String, node 'observer", 10)


def test_goal_pose_moves_the_target_and_hold_stops_until_released(nodes, observer):
    log = nodes.start('guidance', 'guidance_node')
    log.wait_for('realtime guidance', 60)
    obs = observer
    odom = obs.node.create_publisher(Odometry, '/odom', DEFAULT)
    cloud = obs.node.create_publisher(PointCloud2, '/obstacles/cloud', DEFAULT)
    goal = obs.node.create_publisher(PoseStamped, '/goal_pose', DEFAULT)   # as RViz sends it
    status = []
    obs.node.create_subscription(DiagnosticArray, '/guidance/status',
                                 lambda m: status.append(m.status[0]), DEFAULT)
    obs.every(0.02, lambda: odom.publish(_odometry(obs)))
    obs.every(0.05, lambda: cloud.publish(_stamped(PointCloud2(), obs)))
    obs.wait_for(lambda: status and _values(status[-1])['target_position_m'] == '22 0 5',
                 60, 'the default target in the status')
    pose = _stamped(PoseStamped(), obs)
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = 0.0, 0.05, 5.0
    obs.wait_for(lambda: goal.get_subscription_count() > 0, 30, 'the goal_pose subscription')
    goal.publish(pose)
    obs.wait_for(lambda: _values(status[-1])['target_position_m'] == '0 0.05 5', 15,
                 'the new target')
    values = _values(status[-1])
    assert abs(float(values['target_distance_m']) - 0.05) < 1e-9
    assert values['reached'] == 'true'          # within target_tolerance_m (0.1 m)
    log.wait_for('goal_pose: new target [0.0, 0.05, 5.0]', 5)
    # a far target again: the guidance commands motion, until ~/hold stops it
    commands = []
    obs.node.create_subscription(TwistStamped, '/cmd_vel', commands.append, DEFAULT)
    statuses = obs.statuses()
    pose.pose.position.x, pose.pose.position.y = 22.0, 0.0
    goal.publish(_stamped(pose, obs))

    def speed(msg):
        return math.sqrt(msg.twist.linear.x ** 2 + msg.twist.linear.y ** 2
                         + msg.twist.linear.z ** 2)
    obs.wait_for(lambda: commands and speed(commands[-1]) > 0.1, 15, 'a command to the target')
    client = obs.node.create_client(SetBool, '/guidance/hold')
    obs.wait_for(client.service_is_ready, 30, 'the ~/hold service')
    for hold, message in ((True, 'safe stop: hold (~/hold)'), (False, 'admissible')):
        future = client.call_async(SetBool.Request(data=hold))
        obs.wait_for(future.done, 15, f'the answer to hold {hold}')
        assert future.result().success
        obs.wait_for(lambda m=message: status[-1].message == m, 15, f'status {message!r}')
        assert _values(status[-1])['hold'] == str(hold).lower()
        if hold:
            # a commanded safe stop: the decision task says so, as a WARN (not a fault)
            obs.wait_for(lambda: 'guidance: decision' in statuses
                         and statuses['guidance: decision'].message.startswith('held by'),
                         10, 'the decision status held')
            assert statuses['guidance: decision'].level == DiagnosticStatus.WARN
            assert int(_values(statuses['guidance: decision'])['held_decisions']) > 0
            # the filter brings vbar to rest (delta 0.2 s), and it stays there: the next
            # 50 commands (0.5 s) are all at rest
            obs.wait_for(lambda: speed(commands[-1]) < 0.02, 5, 'vbar at rest while held')
            held = len(commands)
            obs.wait_for(lambda: len(commands) >= held + 50, 5, '50 commands while held')
            assert max(speed(m) for m in commands[held:]) < 0.02
        else:
            obs.wait_for(lambda: speed(commands[-1]) > 0.1, 5, 'motion again once released')


@pytest.mark.parametrize('tolerance', [0.0, 0.05])
def test_a_vehicle_that_does_not_follow_vbar_restarts_the_filter_only_when_asked(
        nodes, observer, tolerance):
    """
    The odometry stays at rest while vbar heads for the target: tracking is lost.

    With ``tracking_tolerance_mps`` (as the orchestrator sets it) the filter restarts at the
    measured velocity, and says so; with the default 0 it is left to the vehicle's own loop.
    """
    log = nodes.start('guidance', 'guidance_node', '-p', f'tracking_tolerance_mps:={tolerance}')
    log.wait_for('realtime guidance', 60)
    obs = observer
    odom = obs.node.create_publisher(Odometry, '/odom', DEFAULT)
    cloud = obs.node.create_publisher(PointCloud2, '/obstacles/cloud', DEFAULT)
    status, commands = [], []
    obs.node.create_subscription(DiagnosticArray, '/guidance/status',
                                 lambda m: status.append(_values(m.status[0])), DEFAULT)
    obs.node.create_subscription(TwistStamped, '/cmd_vel',
                                 lambda m: commands.append(m.twist.linear.x), DEFAULT)
    statuses = obs.statuses()
    obs.every(0.02, lambda: odom.publish(_odometry(obs)))
    obs.every(0.05, lambda: cloud.publish(_stamped(PointCloud2(), obs)))
    obs.wait_for(lambda: sum(s['stale_inputs'] == '' for s in status) > 100, 60,
                 '100 decisions on fresh inputs')
    fresh = [s for s in status if s['stale_inputs'] == '']
    restarts = int(fresh[-1]['filter_restarts'])
    errors = [float(s['tracking_error_mps']) for s in fresh]
    if tolerance:
        assert restarts > 10 and max(errors) > tolerance
        # vbar restarts at rest whenever it has gone one step (up to delta/2) ahead: it stays
        # far below the 1.5 m/s it heads for without restarts
        assert max(commands) < 0.5
    else:
        assert restarts == 0
        assert max(errors) > 1.0                     # vbar went on towards v_max
        assert max(commands) > 1.0

    def restarts_on_diagnostics():
        status = statuses.get('guidance: decision')
        return None if status is None else int(_values(status)['filter_restarts'])
    if tolerance:
        obs.wait_for(lambda: (restarts_on_diagnostics() or 0) > 0, 10,
                     'the restarts on /diagnostics')
    else:
        obs.wait_for(lambda: restarts_on_diagnostics() is not None, 10, 'the decision status')
        assert restarts_on_diagnostics() == 0
    # the inputs it needs are matched; goal_pose, which it does not need, is not named
    obs.wait_for(lambda: 'guidance: inputs' in statuses, 10, 'the inputs status')
    assert _values(statuses['guidance: inputs'])['unmatched_inputs'] == ''


def test_a_remaining_mismatch_warns_once_naming_topic_and_policy(nodes, observer):
    """A lockstep node keeps its reliable, transient-local inputs: a volatile one is refused."""
    log = nodes.start('controller', 'velocity_controller_node', '-p', 'mode:=lockstep')
    log.wait_for('lockstep ismc controller', 60)
    obs = observer
    statuses = obs.statuses()
    pub = obs.node.create_publisher(TwistStamped, '/cmd_vel', DEFAULT)
    obs.wait_for(lambda: log.has('/cmd_vel: a publisher offers an incompatible QoS (policy '
                                 'DURABILITY)'), 30, 'the warning')
    obs.wait_for(lambda: 'velocity_controller: inputs' in statuses and _values(
        statuses['velocity_controller: inputs'])['incompatible_qos_total'] != '0', 15,
        'the incompatible-QoS count')
    values = _values(statuses['velocity_controller: inputs'])
    assert values['incompatible_qos /cmd_vel requested DURABILITY'] == '1'
    # once per topic and policy: a second such publisher is counted, not warned about again
    obs.node.create_publisher(TwistStamped, '/cmd_vel', DEFAULT)
    obs.wait_for(lambda: int(_values(statuses['velocity_controller: inputs'])[
        'incompatible_qos_total']) >= 2, 15, 'the second mismatch counted')
    log.has('')
    assert sum('incompatible QoS' in line for line in log.lines) == 1
    obs.node.destroy_publisher(pub)
    # the level comes from the last period: OK again once nothing new happens
    obs.wait_for(lambda: statuses['velocity_controller: inputs'].level == DiagnosticStatus.OK,
                 15, 'the inputs status back to OK')


def test_qos_overrides_set_a_topics_policies(nodes, observer, tmp_path):
    """
    qos_overrides in a shared parameters file (the /** section) and on the command line, on
    each of the four nodes: reliability, durability and depth, each where it is asked for and
    nowhere else (a key of the shared section for another node's topic is left to that node).
    """
    params = tmp_path / 'params.yaml'
    params.write_text(
        '/**:\n  ros__parameters:\n    qos_overrides:\n'
        '      /cmd_vel:\n        publisher:\n          reliability: best_effort\n'
        '          depth: 3\n'
        '      /wrench:\n        publisher:\n          durability: volatile\n'
        '      /odom:\n        publisher:\n          durability: volatile\n'
        '      /obstacles/cloud:\n        publisher:\n          reliability: best_effort\n')
    shared = ('--params-file', str(params))
    logs = [nodes.start('guidance', 'guidance_node', *shared, '-p',
                        'qos_overrides./odom.subscription.reliability:=reliable'),
            nodes.start('controller', 'velocity_controller_node', *shared),
            nodes.start('plant', 'plant_simulator_node', *shared, '-p', 'mode:=realtime',
                        '-p', 'autostart:=false'),
            nodes.start('obstacles', 'obstacle_publisher_node', *shared)]
    for log in logs:
        log.wait_for('[INFO]', 60)
    obs = observer

    def endpoint(kind, topic, node):
        """The QoS of ``node``'s publisher or subscription on ``topic``, as discovery gives it."""
        get = (obs.node.get_publishers_info_by_topic if kind == 'publisher'
               else obs.node.get_subscriptions_info_by_topic)
        # each endpoint is discovered on its own: wait for this one
        obs.wait_for(lambda: any(i.node_name == node for i in get(topic)), 30,
                     f"{node}'s {kind} on {topic}")
        return next(i.qos_profile for i in get(topic) if i.node_name == node)

    best, reliable = ReliabilityPolicy.BEST_EFFORT, ReliabilityPolicy.RELIABLE
    volatile, latched = DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL
    cases = (('publisher', '/cmd_vel', 'guidance', best, latched),
             ('publisher', '/target_vel', 'guidance', reliable, latched),     # not overridden
             ('subscription', '/odom', 'guidance', reliable, volatile),
             ('publisher', '/wrench', 'velocity_controller', reliable, volatile),
             ('subscription', '/odom', 'velocity_controller', best, volatile),
             ('publisher', '/odom', 'plant_simulator', reliable, volatile),
             ('publisher', '/obstacles/cloud', 'obstacle_publisher', best, latched))
    for kind, topic, node, reliability, durability in cases:
        qos = endpoint(kind, topic, node)
        assert (qos.reliability, qos.durability) == (reliability, durability), (kind, topic,
                                                                                node)
    # the depth is not in discovery: the node's own read-only parameter says what it took
    from rcl_interfaces.srv import GetParameters
    getter = obs.node.create_client(GetParameters, '/guidance/get_parameters')
    obs.wait_for(getter.service_is_ready, 30, '/guidance/get_parameters')
    names = ['qos_overrides./cmd_vel.publisher.depth',
             'qos_overrides./target_vel.publisher.depth']
    answer = getter.call_async(GetParameters.Request(names=names))
    obs.wait_for(answer.done, 30, 'the depths')
    depths = [v.integer_value for v in answer.result().values]
    assert depths[0] == 3 and depths[1] != 3, depths


def test_an_unknown_qos_override_in_a_nodes_own_section_is_refused():
    from ros_helpers import config_errors
    code, errors, _ = config_errors('avo_ismc.ros.nodes.guidance_node', '-p',
                                    'qos_overrides./odmo.subscription.reliability:=reliable')
    assert code == 2 and len(errors) == 1
    assert "'qos_overrides./odmo.subscription.reliability'" in errors[0]


def test_a_lockstep_node_without_clock_says_what_it_waits_for(nodes):
    log = nodes.start('obstacles', 'obstacle_publisher_node', '-p', 'mode:=lockstep')
    line = log.wait_for('lockstep: no step for 5 s; waiting for /clock', 30)
    assert 'mode:=realtime' in line


def test_a_lockstep_obstacle_publisher_steps_with_a_best_effort_clock(nodes, observer):
    """As ``ros2 bag play --clock`` or a simulator publishes /clock: best effort, volatile."""
    log = nodes.start('obstacles', 'obstacle_publisher_node', '-p', 'mode:=lockstep')
    log.wait_for('45 obstacles', 60)
    obs = observer
    clock = obs.node.create_publisher(Clock, '/clock', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))      # rclcpp::ClockQoS
    clouds = []
    obs.node.create_subscription(PointCloud2, '/obstacles/cloud', clouds.append, SENSOR)
    # only the best-effort subscription matches this publisher (the other one is reliable)
    obs.wait_for(lambda: clock.get_subscription_count() == 1, 30, 'the /clock subscription')
    sent = [0]

    def tick():
        sent[0] += 1
        msg = Clock()
        msg.clock.nanosec = sent[0] * 10_000_000
        clock.publish(msg)
    obs.every(0.02, tick)
    obs.wait_for(lambda: len(clouds) > 10, 30, 'clouds stepped by /clock')
    stamps = [c.header.stamp.nanosec for c in clouds]
    assert stamps == sorted(set(stamps)) and all(s % 10_000_000 == 0 for s in stamps)
    assert clouds[-1].width == 45 and clouds[-1].header.frame_id == 'world'


class _CountingWriter:
    """What the recorder writes to: counts the messages of each topic, keeps nothing else."""

    def __init__(self):
        self.counts = {}

    def add_topic(self, *_):
        pass

    def write(self, topic, _data, _t_ns):
        self.counts[topic] = self.counts.get(topic, 0) + 1


def test_the_recorder_reads_inputs_statuses_from_any_diagnostics_publisher(domain, observer):
    """
    A realtime start waits for every node's ``inputs`` status to name no unmatched input. The
    recorder takes them from ``/diagnostics`` as anyone publishes them (here a plain rclpy
    publisher with default QoS), records every array, and keeps the last word of each node.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diagnostic_msgs.msg import KeyValue
    from avo_ismc.ros.orchestration.recorder import Recorder
    from avo_ismc.ros.wire import interface
    rclpy.init(domain_id=domain.domain_id)
    writer = _CountingWriter()
    recorder = executor = None
    try:
        recorder = Recorder(writer, True, None, interface.run_graph(['v00', 'v01'], True),
                            starters=[('/v00', interface.PLANT)], finishers=[])
        executor = SingleThreadedExecutor()
        executor.add_node(recorder.node)
        pub = observer.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # volatile, like most publishers: what it publishes before both sides match is lost
        sub = recorder.subscriptions['/diagnostics']
        observer.wait_for(lambda: executor.spin_once(timeout_sec=0.01) or (
            pub.get_subscription_count() > 0 and sub.get_publisher_count() > 0), 30,
            'the publisher and the recorder matched')
        waiting = [w.split(' ')[0] for w in recorder.unready_inputs()]
        assert '/v00/guidance' in waiting and '/v00/velocity_controller' in waiting

        def publish(node, unmatched):
            values = [KeyValue(key='rejected_total', value='0')]
            if unmatched is not None:
                values.append(KeyValue(key='unmatched_inputs', value=unmatched))
            array = DiagnosticArray()
            array.status = [DiagnosticStatus(name=f'{node}: inputs', hardware_id='/v00',
                                             values=values)]
            before = writer.counts.get('/diagnostics', 0)
            pub.publish(array)
            observer.wait_for(lambda: executor.spin_once(timeout_sec=0.01) or writer.counts.get(
                '/diagnostics', 0) > before, 10, 'the array recorded')

        def still_waiting():
            return [w for w in recorder.unready_inputs() if w.startswith('/v00/guidance ')]
        publish('guidance', '/obstacles/cloud')
        assert still_waiting() == ['/v00/guidance (/obstacles/cloud)']
        publish('guidance', None)          # an inputs status without the key: no change
        assert still_waiting() == ['/v00/guidance (/obstacles/cloud)']
        publish('guidance', '')
        assert still_waiting() == []
        publish('guidance', '/v00/odom')    # a publisher lost again
        assert still_waiting() == ['/v00/guidance (/v00/odom)']
        assert writer.counts['/diagnostics'] == 4
        # bytes that are no DiagnosticArray (a publisher of the wrong layout): recorded as they
        # came, like every message, rejected, counted and named; the next array still counts
        raw = observer.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        observer.wait_for(lambda: executor.spin_once(timeout_sec=0.01) or (
            sub.get_publisher_count() > 1), 30, 'the second publisher matched')
        raw.publish(b'\x00\x01\x00\x00\xff\xff\xff\x7f')
        observer.wait_for(lambda: executor.spin_once(timeout_sec=0.01) or writer.counts.get(
            '/diagnostics', 0) > 4, 10, 'the bytes recorded')
        assert recorder.rejected == {'/diagnostics': 1}
        assert still_waiting() == ['/v00/guidance (/v00/odom)']
        publish('guidance', '')
        assert still_waiting() == [] and writer.counts['/diagnostics'] == 6
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=0)
        if recorder is not None:
            recorder.node.destroy_node()
        rclpy.try_shutdown()
