"""
``analyze`` on bags that the package's recorder did not write, and ``analyze --redecide``.

One orchestrated paper run (lockstep) is the source: its topics are written again by rosbags'
own rosbag2 writer (MCAP with zstd chunks, sqlite3, a bag split over two files), by
``mcap_ros2``'s writer (lz4 chunks, one ``.mcap`` and no ``metadata.yaml``) and by ``mcap``'s
unchunked and unindexed (``--storage-preset-profile fastwrite``), which is what
``ros2 bag record`` of a flown vehicle leaves: the same messages, without the orchestrator's
run record. Each must give the metrics of the run's own bag; bags with less in them give what
their data allows and say what is missing; bad input exits 2 with one line.
"""

import json
import math
import os
import pathlib

import numpy as np
import pytest
from foreign_bags import (FLIGHT_TOPICS, rewrite_unchunked, rewrite_with_mcap_ros2,
                          rewrite_with_rosbags, tracker_cloud_cdr)
from ros_helpers import analyze

from avo_ismc.bag.reader import read_run
from avo_ismc.ros.wire import cdr, obstacle_cloud

pytestmark = pytest.mark.slow

#: the metrics that need only the odometry, the obstacles and the commands
FLIGHT_METRICS = ('steps', 'dt_s', 'min_clearance_m', 'collision_steps', 'collision_time_s',
                  'max_penetration_m', 'max_speed_mps', 'v_max_mps', 'time_above_v_max_s',
                  'speed_bound_mps', 'time_above_speed_bound_s', 's_max_mps', 's_rms_mps',
                  'chattering_amplitude_mps', 'control_effort_ns', 'max_abs_u_n')
#: and those that need the target, which the guidance's status carries
TARGET_METRICS = ('reached', 'time_to_target_s', 'final_distance_to_target_m')


@pytest.fixture(scope='module')
def paper(paper_runs, tmp_path_factory):
    """The paper's lockstep run: its bag, and its own analysis."""
    run = paper_runs('ismc')
    assert run.code == 0, run.stdout + run.stderr
    out = tmp_path_factory.mktemp('own')
    _proc, metrics = analyze(run.bag, out)
    return run.bag, metrics


def _names(bag):
    """Map each obstacle cloud id to its name, from the bag's own obstacles/names."""
    msgs = read_bag_topics(bag, ['/obstacles/names'])
    return {kv.key: kv.value for kv in msgs['/obstacles/names'][0][1].status[0].values}


def read_bag_topics(bag, topics):
    from ros_helpers import read_bag
    return read_bag(bag, topics)


def _close(ours, theirs, keys, tol=1e-9):
    for key in keys:
        a, b = ours[key], theirs[key]
        if isinstance(a, list):
            assert np.allclose(a, b, rtol=0, atol=tol), (key, a, b)
        elif isinstance(a, (bool, str)) or a is None:
            assert a == b, (key, a, b)
        else:
            assert math.isclose(a, b, rel_tol=0, abs_tol=tol), (key, a, b)


@pytest.mark.parametrize('writer', ['rosbags-mcap-zstd', 'rosbags-sqlite3', 'rosbags-split',
                                    'mcap_ros2-lz4', 'mcap-unchunked'])
def test_a_flight_recorded_by_another_writer_gives_the_runs_own_metrics(paper, tmp_path,
                                                                        writer):
    bag, own = paper
    dst = tmp_path / 'flight'
    if writer == 'rosbags-mcap-zstd':
        path = rewrite_with_rosbags(bag, dst, FLIGHT_TOPICS)
    elif writer == 'rosbags-sqlite3':
        path = rewrite_with_rosbags(bag, dst, FLIGHT_TOPICS, storage='sqlite3')
        assert list(pathlib.Path(path).glob('*.db3'))
    elif writer == 'rosbags-split':
        path = rewrite_with_rosbags(bag, dst, FLIGHT_TOPICS, split_at=8_000_000_000)
        assert len(list(pathlib.Path(path).glob('*.mcap'))) == 2
    elif writer == 'mcap_ros2-lz4':
        path = rewrite_with_mcap_ros2(bag, str(dst / 'flight.mcap'), FLIGHT_TOPICS)
    else:           # the file itself, not a directory
        path = rewrite_unchunked(bag, str(dst / 'flight.mcap'), FLIGHT_TOPICS)
    proc, theirs = analyze(path, tmp_path / 'out')
    _close(own, theirs, FLIGHT_METRICS)
    # per obstacle: the same clearances, named by the tracker's ids (no obstacles/names here)
    names = _names(bag)
    assert {names[i]: c for i, c in theirs['min_clearance_per_obstacle_m'].items()} == \
        pytest.approx(own['min_clearance_per_obstacle_m'], abs=1e-9)
    assert names[theirs['closest_obstacle']] == own['closest_obstacle']
    # nothing lacks but the target: no status, no parameter gave one
    flight = theirs['flight']
    assert flight['recorded_by'] == 'another recorder' and flight['missing'] == []
    assert theirs['time_to_target_s'] is None and not theirs['reached']
    row = flight['vehicles']['vehicle']
    assert row['odometry'] == '/odom' and row['commands'] == '/cmd_vel'
    assert 'no target' in row['parameters'] and 'defaults for the rest' in row['parameters']
    assert row['min_clearance_m'] == pytest.approx(own['min_clearance_m'], abs=1e-9)
    assert row['tracking_error_max_mps'] == pytest.approx(own['s_max_mps'], abs=1e-9)
    assert 'min clearance +1.741 mm' in proc.stdout


def test_the_guidance_status_in_the_bag_gives_the_target_and_the_parameters(paper, tmp_path):
    bag, own = paper
    path = rewrite_with_rosbags(bag, tmp_path / 'flight', FLIGHT_TOPICS + ('/guidance/status',))
    _proc, theirs = analyze(path, tmp_path / 'out')
    _close(own, theirs, FLIGHT_METRICS + TARGET_METRICS + ('empty_set_decisions',))
    params = theirs['flight']['vehicles']['vehicle']['parameters']
    assert params.startswith('guidance/status (method, target_position_m, v_max_mps, '
                             'vehicle_radius_m)')


def test_parameters_come_from_a_file_then_from_parameter_events(paper, tmp_path):
    """A ParameterEvent of the guidance declares v_max 1.2; --params overrides it with 1.4."""
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterType, ParameterValue
    from rclpy.serialization import serialize_message
    bag, _own = paper
    event = ParameterEvent(node='/guidance', new_parameters=[
        Parameter(name='v_max_mps', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                         double_value=1.2)),
        Parameter(name='target_position_m', value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[22.0, 0.0, 5.0]))])
    path = rewrite_with_rosbags(bag, tmp_path / 'flight', FLIGHT_TOPICS, extra=[
        ('/parameter_events', 'rcl_interfaces/msg/ParameterEvent',
         [(0, serialize_message(event))])])
    _proc, theirs = analyze(path, tmp_path / 'events')
    assert theirs['v_max_mps'] == 1.2 and theirs['time_to_target_s'] == pytest.approx(17.65)
    assert theirs['flight']['vehicles']['vehicle']['parameters'].startswith(
        '/parameter_events (target_position_m, v_max_mps)')
    params = tmp_path / 'params.yaml'
    params.write_text('/**/guidance:\n  ros__parameters:\n    v_max_mps: 1.4\n')
    _proc, theirs = analyze(path, tmp_path / 'file', '--params', str(params))
    assert theirs['v_max_mps'] == 1.4
    assert theirs['flight']['vehicles']['vehicle']['parameters'].startswith(
        '--params (1 parameters); /parameter_events (target_position_m)')


def test_a_realtime_flight_recorded_by_another_writer_gives_its_own_metrics(tmp_path):
    """
    A realtime bag, as the orchestrator records one (stamps on a jittered 100 Hz timer, the
    clouds 3 ms before the odometry, log times after the stamps; benchmarks/analyze_memory.py
    writes it): its copy by rosbags gives the same clearance (each obstacle moved from its
    cloud's stamp to the odometry's), speed, tracking and input ages.
    """
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), 'benchmarks'))
    from analyze_memory import write_bag
    bag = write_bag(str(tmp_path / 'realtime'), 10.0, 60)
    _proc, own = analyze(bag, tmp_path / 'own')
    copy = rewrite_with_rosbags(bag, tmp_path / 'copy', FLIGHT_TOPICS + ('/guidance/status',))
    _proc, theirs = analyze(copy, tmp_path / 'out')
    _close(own, theirs, FLIGHT_METRICS)
    mine, other = (m['flight']['vehicles']['vehicle'] for m in (own, theirs))
    assert set(mine['input_ages_ms']) == {'odom_age_ms', 'obstacles_age_ms', 'latency_ms'}
    assert other['input_ages_ms'] == mine['input_ages_ms']
    # the writer's statuses: decisions 1.5 ms after the odometry, stamped 0-2 ms late itself,
    # and the clouds' 3 ms before it
    assert 4.5 <= other['input_ages_ms']['obstacles_age_ms']['median'] < 6.5
    assert other['input_ages_ms']['latency_ms']['max'] == 1.6
    assert math.isfinite(own['min_clearance_m']) and own['time_to_target_s'] is None
    # re-decided in realtime at each recorded command's stamp, with the defaults; the target
    # is the user's to give: neither the statuses nor the bag say it
    proc, _ = analyze(copy, tmp_path / 'redecided', '--redecide', code=2)
    assert 'no target to decide for' in proc.stderr
    params = tmp_path / 'target.yaml'
    params.write_text('/**:\n  ros__parameters:\n    target_position_m: [20.0, 0.0, 5.0]\n')
    _proc, summary = analyze(copy, tmp_path / 'redecided', '--redecide', '--params', str(params))
    assert summary['mode'] == 'realtime' and summary['decisions'] == summary['compared'] == 1000
    assert summary['max_speed_redecided_mps'] <= 1.5 + 1e-12


def test_the_last_goal_pose_is_the_target_and_its_distance_is_reported(paper, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    bag, own = paper
    goals = []
    for t_s, x in ((0.0, 11.0), (5.0, 22.0)):
        goal = PoseStamped()
        goal.header.frame_id = 'world'
        goal.header.stamp.sec = int(t_s)
        goal.pose.position.x, goal.pose.position.z = x, 5.0
        goals.append((int(t_s * 1e9), serialize_message(goal)))
    path = rewrite_with_rosbags(bag, tmp_path / 'goals', FLIGHT_TOPICS, extra=[
        ('/goal_pose', 'geometry_msgs/msg/PoseStamped', goals)])
    proc, theirs = analyze(path, tmp_path / 'out')
    row = theirs['flight']['vehicles']['vehicle']
    assert row['goals'] == 2 and row['last_goal_m'] == [22.0, 0.0, 5.0]
    assert row['goal_distance_m'] == pytest.approx(own['final_distance_to_target_m'], abs=1e-9)
    _close(own, theirs, TARGET_METRICS)
    assert 'last goal_pose [22.0, 0.0, 5.0] of 2:' in proc.stdout


def test_a_bag_of_odometry_only_gives_the_speeds_and_says_what_is_missing(paper, tmp_path):
    bag, own = paper
    path = rewrite_with_rosbags(bag, tmp_path / 'odom', ('/odom',))
    proc, theirs = analyze(path, tmp_path / 'out')
    _close(own, theirs, ('steps', 'max_speed_mps', 'time_above_v_max_s', 'speed_bound_mps'))
    assert theirs['flight']['missing'] == ['obstacles', 'commands']
    assert theirs['min_clearance_m'] is None and theirs['s_max_mps'] is None
    missing = [line for line in proc.stdout.splitlines() if 'missing:' in line]
    assert missing == ['  missing: no obstacles recorded: no clearance; no cmd_vel recorded: '
                       'no tracking error'], proc.stdout


def _float32_tracker(radius):
    """Rewrite every cloud as a tracker's: float32, reordered, big-endian, no id, static."""
    def transform(topic, msgtype, data):
        if topic != '/obstacles/cloud' or data is None:
            return msgtype, data
        (sec, nanosec, frame, height, width, fields, big, step, row_step, body,
         _dense) = cdr.read_point_cloud(data)
        _ids, pos, _vel, rad = obstacle_cloud.unpack(fields, height, width, step, row_step,
                                                     body, big)
        return msgtype, tracker_cloud_cdr(sec * 1_000_000_000 + nanosec, pos,
                                          radius=rad if radius else None, bigendian=True,
                                          reorder=True, pad=4)
    return transform


@pytest.mark.parametrize('radius', [True, False])
def test_a_float32_tracker_cloud_without_id_or_velocities(paper, tmp_path, radius):
    bag, _own = paper
    path = rewrite_with_rosbags(bag, tmp_path / 'tracker', FLIGHT_TOPICS,
                                transform=_float32_tracker(radius))
    args = ()
    if not radius:      # the radius the guidance would take: default_obstacle_radius_m
        params = tmp_path / 'params.yaml'
        params.write_text('guidance:\n  ros__parameters:\n    default_obstacle_radius_m: 0.4\n')
        args = ('--params', str(params))
    proc, theirs = analyze(path, tmp_path / 'out', *args)
    assert theirs['flight']['rejected'] == {}, proc.stdout
    # the expected clearance from the own bag's arrays, with the tracker's float32 positions
    rec = read_run(bag)
    pos = rec.obstacle_position.astype(np.float32).astype(float)
    rho = rec.radius[0] + (rec.obstacle_radius.astype(np.float32).astype(float) if radius
                           else 0.4)
    gap = np.linalg.norm(rec.r[:, :1] - pos, axis=-1) - rho[None]
    assert len(theirs['min_clearance_per_obstacle_m']) == pos.shape[1] == 45
    assert theirs['min_clearance_m'] == pytest.approx(float(gap.min()), abs=1e-12)
    assert theirs['collision_steps'] == int((gap.min(axis=1) < 0).sum())


def test_odometry_in_another_frame_is_refused_by_topic(paper, tmp_path):
    """/uav1 flies in world, /uav2's odometry is in map: uav2 is refused, named by topic."""
    bag, own = paper

    def in_map(data):
        sec, nanosec, _frame, child, values = cdr.read_odometry(data)
        return cdr.write_odometry(sec * 1_000_000_000 + nanosec, 'map', child, values[0:3],
                                  values[43:46])
    path = rewrite_with_rosbags(bag, tmp_path / 'two', FLIGHT_TOPICS,
                                rename={t: '/uav1' + t for t in ('/odom', '/cmd_vel',
                                                                 '/cmd_accel', '/wrench')},
                                copies={'/odom': [('/uav2/odom', in_map)]})
    proc, theirs = analyze(path, tmp_path / 'out')
    assert list(theirs['flight']['vehicles']) == ['uav1']
    assert theirs['flight']['refused'] == [
        "/uav2/odom: every odometry (1766) is in another frame than the world frame 'world' "
        '(--world-frame)']
    assert f'refused: {theirs["flight"]["refused"][0]}' in proc.stdout
    _close(own, theirs, FLIGHT_METRICS)
    # the same bag in frame map: only uav2 has its odometry there, and its clouds are refused
    proc, theirs = analyze(path, tmp_path / 'map', '--world-frame', 'map', '--odom',
                           '/uav2/odom')
    assert list(theirs['flight']['vehicles']) == ['uav2']
    assert theirs['flight']['rejected']['/obstacles/cloud'] == {'wrong frame': 1766}   # each state
    assert theirs['flight']['missing'] == ['obstacles', 'commands']


def test_bad_input_gets_one_line_and_exit_status_2(paper, tmp_path):
    bag, _own = paper
    # a truncated file: metadata.yaml lists it, but it is cut in half
    cut = pathlib.Path(rewrite_with_rosbags(bag, tmp_path / 'cut', FLIGHT_TOPICS))
    mcap = next(cut.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size // 2])
    empty = tmp_path / 'empty'
    empty.mkdir()
    (empty / 'notes.txt').write_text('not a bag')
    cases = {'cut': (cut, (), 'cannot read it as a rosbag2 recording'),
             'empty': (empty, (), 'no bag here: neither metadata.yaml nor a .mcap or .db3 '
                                  'file (it holds notes.txt)'),
             'missing': (tmp_path / 'nothing', (), 'no such file or directory'),
             'type': (bag, ('--odom', '/cmd_vel'), '--odom /cmd_vel: the topic is '
                                                   'geometry_msgs/msg/TwistStamped, not '
                                                   'nav_msgs/msg/Odometry'),
             'topic': (bag, ('--obstacles', '/tracks'), '--obstacles /tracks: no such topic'),
             'no odometry': (rewrite_with_rosbags(bag, tmp_path / 'cmds', ('/cmd_vel',)), (),
                             'no nav_msgs/msg/Odometry topic, so no vehicle to analyse; its '
                             'topics: /cmd_vel (geometry_msgs/msg/TwistStamped)')}
    for name, (path, args, needle) in cases.items():
        for redecide in ((), ('--redecide',)):
            proc, _ = analyze(path, tmp_path / 'out', *args, *redecide, code=2)
            assert needle in proc.stderr, (name, redecide, proc.stderr)
            assert 'Traceback' not in proc.stderr and len(proc.stderr.splitlines()) == 1, (
                name, proc.stderr)


def test_redecide_reproduces_every_recorded_command_bit_for_bit(paper, tmp_path):
    """The exact oracle: the run's own parameters give the recorded cmd_vel, either kernel."""
    bag, _own = paper
    for kernel in ('compiled', 'numpy'):
        proc, summary = analyze(bag, tmp_path / kernel, '--redecide', '--kernel', kernel)
        assert summary['decisions'] == summary['compared'] == 1766, proc.stdout
        assert summary['differ'] == 0 and summary['max_difference_mps'] == 0.0
        assert summary['mode'] == 'lockstep' and summary['kernel'] == kernel
        assert summary['empty_admissible_recorded'] == summary['empty_admissible_redecided']
    name = os.path.basename(bag)
    rows = (tmp_path / 'compiled' / name / 'redecide.csv').read_text().splitlines()
    assert len(rows) == 1767 and rows[0].startswith('t_s,stamp_ns,vehicle,recorded_vbar_x')
    assert (tmp_path / 'compiled' / name / 'redecide.png').stat().st_size > 10_000


def test_redecide_with_another_v_max_differs_and_keeps_the_new_bound(paper, tmp_path):
    bag, _own = paper
    params = tmp_path / 'params.yaml'
    params.write_text('/**/guidance:\n  ros__parameters:\n    v_max_mps: 1.2\n')
    proc, summary = analyze(bag, tmp_path / 'out', '--redecide', '--params', str(params))
    assert summary['v_max_mps'] == {'vehicle': 1.2}
    # every command after the first (v(0) = 0, the same for both) differs
    assert summary['differ'] == 1765 and summary['max_difference_mps'] > 0.1
    assert summary['max_speed_redecided_mps'] <= 1.2 + 1e-12
    assert '--params (1 parameters); the run record (34 parameters)' in proc.stdout
    name = os.path.basename(bag)
    with open(tmp_path / 'out' / name / 'redecide.json', encoding='utf-8') as f:
        assert json.load(f)['differ'] == 1765
