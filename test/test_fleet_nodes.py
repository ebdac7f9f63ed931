"""
Several vehicles over DDS: namespaced nodes in lockstep, three process layouts, one bag.

Each lockstep run of the antipodal swap of 4 is read back with rosbags (an independent reader)
and compared with the in-process fleet loop, and its bag is checked message by message.
"""

import functools
import os
import re
from pathlib import Path
import time

import numpy as np
import pytest

from avo_ismc.bag.reader import read_run
from avo_ismc.core.generators import antipodal
from avo_ismc.core.metrics import run_metrics
from avo_ismc.core.scenario import save_scenario
from avo_ismc.core.simulation import run_reference
from ros_helpers import config_errors
import rosbag2_v9

N = 4
SWAP_RADIUS_M = 4.0     # the swap across a sphere of 4 m takes 9.07 s
LIMIT_S = 4.0           # this cuts it at 400 steps, past the encounter, before anyone arrives
#: the time limit of each process layout's run: the vehicle layout runs to the stepper's own end
LAYOUTS = {'node': LIMIT_S, 'vehicle': None, 'packed': LIMIT_S}


@functools.lru_cache(maxsize=None)
def _reference(limit):
    return run_reference(antipodal(N, SWAP_RADIUS_M), 'ismc', t_final_s=limit)


@pytest.fixture(scope='module', params=sorted(LAYOUTS))
def fleet_run(request, module_runs, tmp_path_factory):
    """``(layout, bag, stdout, the in-process run of the same length)`` of a swap of 4."""
    path = tmp_path_factory.mktemp('scenario') / 'antipodal_4.yaml'
    save_scenario(antipodal(N, SWAP_RADIUS_M), str(path))
    limit = LAYOUTS[request.param]
    run = module_runs.run('--scenario', str(path), '--processes', request.param,
                          *(('--time-limit', str(limit)) if limit else ()))
    assert run.code == 0, run.stdout + run.stderr
    return request.param, run.bag, run.stdout, _reference(limit)


@pytest.mark.slow
def test_a_fleet_over_dds_equals_the_in_process_loop(fleet_run, bag_messages):
    layout, bag, stdout, reference = fleet_run
    assert f'4 vehicles ({layout} processes)' in stdout
    by_topic = bag_messages(bag)
    k = reference.steps
    limit = LAYOUTS[layout]
    # cut at the time limit, or (none) at the instant every vehicle is at its target
    assert k == int(round(limit / 0.01)) if limit else reference.reached
    for i, vid in enumerate(reference.ids):
        odom = sorted(by_topic[f'/{vid}/odom'], key=lambda x: x[0])
        r = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                      for _, m in odom])
        assert r.shape == reference.r[:, i].shape
        assert np.abs(r - reference.r[:, i]).max() <= 1e-9
        # the commands of every step (the final state's too, which steps nothing: the
        # in-process loop has none there)
        target = sorted(by_topic[f'/{vid}/target_vel'], key=lambda x: x[0])
        v_check = np.array([[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z]
                            for _, m in target])
        assert len(v_check) == k + 1
        assert np.abs(v_check[:k] - reference.v_check[:k, i]).max() <= 1e-9
        wrench = sorted(by_topic[f'/{vid}/wrench'], key=lambda x: x[0])
        u = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]
                      for _, m in wrench])
        assert len(u) == k + 1 and np.abs(u[:k] - reference.u[:k, i]).max() <= 1e-9
    # the package's own reader gives the same
    rec = read_run(bag)
    assert rec.ids == reference.ids and np.abs(rec.r - reference.r).max() <= 1e-9
    if limit is None:       # the whole swap, to the stepper's own end: as safe as in process
        m = run_metrics(rec)
        band = float(np.linalg.norm(rec.scenario.params.sliding_band_mps()))
        assert m['reached'] and m['time_to_target_s'] == reference.t[-1]
        assert m['collision_steps'] == 0 and m['fleet']['pair_contact_steps'] == 0
        assert m['max_speed_mps'] <= rec.scenario.params.guidance.v_max_mps + band


@pytest.mark.slow
def test_one_bag_holds_every_vehicles_topics_once_per_step(fleet_run, bag_messages):
    layout, bag, _, reference = fleet_run
    by_topic = bag_messages(bag)
    k = reference.steps
    steps = np.arange(k) * 10_000_000
    states = np.arange(k + 1) * 10_000_000
    for vid in reference.ids:
        assert [t for t, _ in by_topic[f'/{vid}/odom']] == list(states)
        # a decision at every state, the final one included (its obstacles came one step
        # ahead); a disturbance for every step taken
        for name in ('cmd_vel', 'cmd_accel', 'target_vel', 'guidance/status', 'wrench',
                     'controller/status', 'disturbance'):
            stamps = sorted(t for t, _ in by_topic[f'/{vid}/{name}'])
            assert stamps == list(steps if name == 'disturbance' else states), (vid, name)
        # a lockstep plant says nothing of the run: its start and end are the stepper's
        assert f'/{vid}/plant/status' not in by_topic
    # one /clock per step: none for the final state, so nothing is stepped past it; an
    # obstacle cloud for every state, one step ahead of the clock
    assert sorted(t for t, _ in by_topic['/clock']) == list(steps)
    assert sorted(t for t, _ in by_topic['/obstacles/cloud']) == list(states)
    status = by_topic['/plant/status']
    finished = [m for _, m in status if {kv.key: kv.value for kv in m.status[0].values}
                .get('finished') == 'true']
    reason = 'time limit' if LAYOUTS[layout] else 'every vehicle at its target'
    assert len(finished) == 1 and reason in finished[0].status[0].message
    logs = sorted(os.listdir(os.path.join(bag, 'logs')))
    shared = ['lockstep_stepper.log', 'obstacle_publisher.log']
    if layout == 'vehicle':       # one process per vehicle, and the two shared nodes
        assert logs == sorted([f'{v}.log' for v in reference.ids] + shared)
    elif layout == 'packed':      # the vehicles in one process per core, in order
        from avo_ismc.ros.orchestration.run_config import available_cores
        packs = min(N, available_cores())
        # the stepper in the first, the obstacle publisher in the last
        assert logs == sorted(f'pack{k}.log' for k in range(packs))
        heads = [Path(bag, 'logs', f'pack{k}.log').read_text() for k in range(packs)]
        for k, head in enumerate(heads):     # each pack's nodes log their namespaces
            members = reference.ids[k * N // packs:(k + 1) * N // packs]
            assert all(f'[{vid}.guidance]' in head for vid in members), (k, head[:2000])
        assert '[lockstep_stepper]: run complete after' in heads[0], heads[0][-2000:]
        assert re.search(r'\[obstacle_publisher\]: \d+ obstacles from', heads[-1]), (
            heads[-1][:2000])
    else:
        assert len(logs) == 3 * N + 2
    # as ros2 bag info opens it, every vehicle's goal_pose channel and /diagnostics in it
    meta = rosbag2_v9.check_bag(bag)
    assert {f'/{vid}/goal_pose' for vid in reference.ids} <= set(meta['topics'])
    assert meta['topics']['/diagnostics']['message_count'] > 0


def test_the_orchestrator_names_what_does_not_fit_a_fleet_run(orchestrate, tmp_path):
    path = tmp_path / 'antipodal_2.yaml'
    save_scenario(antipodal(2, SWAP_RADIUS_M), str(path))
    for args, words in (
            (('--processes', 'vehicle'), 'lays out several vehicles'),
            (('--scenario', str(path), '--fault', 'kill:v00@1'), 'realtime run of several'),
            (('--scenario', str(path), '--realtime', '--fault', 'cut:v00@1+1'),
             'needs --processes host'),
            (('--scenario', str(path), '--realtime', '--processes', 'packed'),
             "'packed' is for lockstep"),
            (('--scenario', str(path), '--realtime', '--fault', 'stop:v09@1+1'),
             "no vehicle 'v09'"),
            (('--scenario', str(path), '--realtime', '--fault', 'stop:v00'),
             'expected KIND:VEHICLE@AT')):
        run = orchestrate.run(*args)
        assert run.code == 2 and words in run.stderr, (args, run.stderr)


@pytest.mark.parametrize('n, cores, sizes', [(8, 2, [4, 4]), (5, 2, [2, 3]), (3, 4, [1, 1, 1]),
                                             (7, 3, [2, 2, 3]), (2, 1, [2])])
def test_packed_puts_the_vehicles_in_order_in_one_process_per_core(n, cores, sizes):
    from avo_ismc.ros.orchestration.layout import Layout
    from avo_ismc.ros.orchestration.run_config import RunConfig
    scenario = antipodal(n, SWAP_RADIUS_M)
    fleet = Layout(RunConfig('ismc', scenario, processes='packed', cores=cores))
    packs = fleet.packs()
    assert [len(p) for p in packs] == sizes and sum(packs, []) == fleet.ids
    commands = fleet.commands('params.yaml')
    # the shared nodes in the packs: the stepper in the first, the obstacle publisher in the last
    assert sorted(commands) == [f'/pack{k}' for k in range(len(sizes))]
    hosted = [[] for _ in packs]
    hosted[0] += ['--with', 'lockstep_stepper']
    hosted[-1] += ['--with', 'obstacle_publisher']
    for k, pack in enumerate(packs):
        args = commands[f'/pack{k}']
        start = args.index('avo_ismc.ros.nodes.vehicle_process') + 1
        assert args[start:args.index('--ros-args') + 1] == pack + hosted[k] + ['--ros-args']


@pytest.mark.parametrize('ids', [
    [], ['v00', 'v00'], ['1v'], ['v00', 'a-b'], ['v00', '--verbose'], ['v00', '--with'],
    ['v00', '--with', 'guidance'], ['--with', 'lockstep_stepper'],
    ['v00', '--with', 'obstacle_publisher', '--with', 'obstacle_publisher'],
    ['v00', '--with', 'lockstep_stepper', 'v01']])
def test_vehicle_process_refuses_a_bad_or_repeated_id_or_shared_node(ids, capsys):
    from avo_ismc.ros.nodes import vehicle_process
    assert vehicle_process.main(['vehicle_process', *ids, '--ros-args']) == 2
    assert 'usage: vehicle_process <vehicle id> [<vehicle id> ...] [--with' in (
        capsys.readouterr().err)


def test_a_guidance_given_a_fleet_checks_it(tmp_path):
    path = tmp_path / 'antipodal_2.yaml'
    save_scenario(antipodal(2, SWAP_RADIUS_M), str(path))
    code, errors, stderr = config_errors('avo_ismc.ros.nodes.guidance_node', '-p',
                                         f'fleet_file:={path}', '-p', 'vehicle_id:=v07',
                                         '-p', 'mode:=lockstep')
    assert code == 2 and len(errors) == 1 and "no vehicle 'v07'" in errors[0], stderr
    code, errors, stderr = config_errors('avo_ismc.ros.nodes.guidance_node', '-p',
                                         f'fleet_file:={path}', '-p', 'vehicle_id:=v07', '-p',
                                         'mode:=realtime')
    assert code == 2 and len(errors) == 1 and "no vehicle 'v07'" in errors[0], stderr


def test_a_guidance_takes_one_message_per_peer_and_announces_its_own(nodes, observer,
                                                                     tmp_path):
    """
    Of its peers it takes ``peer_state`` only (n - 1 subscriptions, no odometry or commands),
    and it announces its own state as soon as its odometry arrives, before any decision.
    """
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from sensor_msgs.msg import PointCloud2
    from avo_ismc.ros.wire.validation import check_peer_state
    from rclpy.serialization import serialize_message
    path = tmp_path / 'antipodal_4.yaml'
    save_scenario(antipodal(N, SWAP_RADIUS_M), str(path))
    log = nodes.start('guidance', 'guidance_node', '-p', f'fleet_file:={path}', '-p',
                      'mode:=lockstep', '-r', '__ns:=/v00')
    log.wait_for('lockstep guidance', 60)
    node = observer.node
    peers = {f'/v0{i}/peer_state' for i in range(1, N)}

    def subscribed():
        from rclpy.node import NodeNameNonExistentError
        try:
            return {name for name, _ in node.get_subscriber_names_and_types_by_node(
                'guidance', '/v00')}
        except NodeNameNonExistentError:     # not discovered yet
            return set()
    observer.wait_for(lambda: peers <= subscribed(), 30, 'the peer subscriptions')
    assert {t for t in subscribed() if not t.startswith('/v00/')} == peers
    published = {name for name, _ in node.get_publisher_names_and_types_by_node('guidance',
                                                                                '/v00')}
    assert '/v00/peer_state' in published
    # its odometry of t = 0 (lockstep inputs are transient-local, so is this publisher)
    observer.listen('/v00/peer_state', PointCloud2, 10)
    odom = node.create_publisher(Odometry, '/v00/odom',
                                 QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = 'world', 'base_link'
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = 1.0, 2.0, 3.0
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.x = 0.5
    odom.publish(msg)
    observer.wait_for(lambda: observer.log['/v00/peer_state'], 30, 'its peer_state')
    t_ns, state = check_peer_state(serialize_message(observer.log['/v00/peer_state'][0][1]),
                                   'world')
    # at t = 0 the filter starts at the velocity (Assumption 2), with no derivative yet
    assert t_ns == 0 and state.position.tolist() == [[1.0, 2.0, 3.0]]
    assert state.velocity.tolist() == state.v_bar.tolist() == [[0.5, 0.0, 0.0]]
    assert state.v_bar_dot.tolist() == [[0.0, 0.0, 0.0]]
    assert (state.radius.tolist(), state.reciprocity.tolist(), state.method) == (
        [0.5], [0.5], ('ismc',))


def _vehicle_process_pid(out_dir, vehicle_id):
    from ros_helpers import processes_mentioning
    return next((pid for pid, cmd in processes_mentioning(out_dir).items()
                 if 'avo_ismc.ros.nodes.vehicle_process' in cmd and vehicle_id in cmd), None)


@pytest.mark.slow
def test_a_dead_vehicle_process_is_named_and_the_fleet_bag_stays_readable(orchestrate, tmp_path):
    from ros_helpers import Deadline, wait_until_recording
    path = tmp_path / 'antipodal_4.yaml'
    save_scenario(antipodal(N, SWAP_RADIUS_M), str(path))
    run = orchestrate.start('--scenario', str(path), '--processes', 'vehicle')
    deadline = Deadline(120)
    wait_until_recording(run.out_dir, run.proc, deadline)
    pid = _vehicle_process_pid(run.out_dir, 'v01')
    assert pid is not None, 'the run did not get under way'
    os.kill(pid, 9)
    run.wait(timeout=deadline.left() + 30)
    assert run.code == 1 and 'node /v01 died' in run.stderr, run.stderr
    rec = run.read()
    assert rec.ids == ('v00', 'v01', 'v02', 'v03') and len(rec.t) > 10
    # the other vehicles' processes are gone: the fixture fails on any process left behind


@pytest.mark.slow
def test_analyze_gives_per_vehicle_metrics_and_a_3d_figure_of_a_fleet_bag(fleet_run, tmp_path):
    from ros_helpers import analyze
    _, bag, _, reference = fleet_run
    proc, metrics = analyze(bag, tmp_path)
    assert 'vehicles              : 4' in proc.stdout and 'min pair clearance' in proc.stdout
    out = tmp_path / os.path.basename(bag)
    metrics = metrics['fleet']
    assert sorted(metrics['per_vehicle']) == list(reference.ids)
    # each vehicle's least clearance to any other (radii 0.5 each), over the run's steps: the
    # bag's states are the in-process run's to 1e-9 m
    r = reference.r
    for i, vid in enumerate(reference.ids):
        others = [j for j in range(N) if j != i]
        gap = np.linalg.norm(r[:, [i]] - r[:, others], axis=-1) - 1.0
        assert metrics['per_vehicle'][vid]['min_pair_clearance_m'] == pytest.approx(
            gap.min(), abs=1e-8), vid
    assert metrics['pair_contact_steps'] == 0 and metrics['vehicles'] == N
    assert (out / 'figure.png').stat().st_size > 10_000


def _peer_cloud(stamp, position, velocity):
    """Return a peer_state as any program builds it: a PointCloud2 of the documented layout."""
    from sensor_msgs.msg import PointCloud2, PointField
    from avo_ismc.ros.wire import peer_state
    points = np.zeros(1, peer_state.DTYPE)
    for name, value in (('position', position), ('velocity', velocity), ('v_bar', velocity)):
        for field, x in zip(peer_state.VECTORS[name], value):
            points[field] = x
    points['radius'], points['reciprocity'], points['method'] = 0.5, 0.5, 0
    msg = PointCloud2()
    msg.header.stamp, msg.header.frame_id = stamp, 'world'
    msg.height = msg.width = 1
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=1)
                  for n, o, d in peer_state.LAYOUT]
    msg.point_step = msg.row_step = peer_state.POINT_STEP
    msg.data = points.tobytes()
    return msg


@pytest.mark.realtime
def test_a_realtime_guidance_reports_its_peers_ages_and_avoids_a_silent_one(
        nodes, observer, tmp_path):
    """
    Realtime, peers from publishers with QoS defaults: v01 is heard, v02 never. v01 falls
    silent: first stale (avoided as one more moving obstacle), then dropped; each named.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2
    import messages
    path = tmp_path / 'antipodal_3.yaml'
    save_scenario(antipodal(3, SWAP_RADIUS_M), str(path))
    obs = observer
    odom = obs.node.create_publisher(Odometry, '/v00/odom', qos_profile_sensor_data)
    cloud = obs.node.create_publisher(PointCloud2, '/v00/obstacles/cloud', 10)
    peer = obs.node.create_publisher(PointCloud2, '/v01/peer_state', 10)
    obs.listen('/v00/guidance/status', DiagnosticArray, 10)
    feed = {'peer': True}

    def publish():
        now = obs.node.get_clock().now()
        cloud.publish(messages.obstacle_cloud(now.nanoseconds, [0], [[50.0, 50.0, 50.0]],
                                              [[0.0, 0.0, 0.0]], [0.5]))
        odom.publish(messages.odometry(now.nanoseconds, (0, 0, 5), (0.5, 0, 0)))
        if feed['peer']:
            peer.publish(_peer_cloud(now.to_msg(), (6.0, 0.0, 5.0), (-0.5, 0.0, 0.0)))
    obs.every(0.02, publish)
    nodes.start('guidance', 'guidance_node', '-p', 'mode:=realtime', '-p',
                'use_sim_time:=false', '-p', f'fleet_file:={path}', '-p', 'peer_drop_s:=1.5',
                '-r', '__ns:=/v00')

    def statuses(since=0.0):
        return [{kv.key: kv.value for kv in m.status[0].values}
                for m in obs.since('/v00/guidance/status', since)]

    def heard(s):
        return 'v01=' in s.get('peer_ages_ms', '') and s['peers_stale'] == ''
    obs.wait_for(lambda: sum(heard(s) for s in statuses()) >= 10, 60, 'decisions with v01')
    fresh = [s for s in statuses() if heard(s)]
    assert all(s['peers_unheard'] == 'v02' and s['peers_dropped'] == '' for s in fresh)
    assert all(float(s['peer_ages_ms'].split('=')[1]) < 200.0 for s in fresh)
    assert all((s['peers_cooperating'], s['peers_as_obstacles']) == ('1', '0') for s in fresh)
    feed['peer'] = False
    silent = time.monotonic()
    obs.wait_for(lambda: any(s['peers_stale'] == 'v01' for s in statuses(silent)), 10,
                 'v01 named stale')
    stale = [s for s in statuses(silent) if s['peers_stale'] == 'v01']
    assert all((s['peers_cooperating'], s['peers_as_obstacles']) == ('0', '1') for s in stale)
    obs.wait_for(lambda: any(s['peers_dropped'] == 'v01' for s in statuses(silent)), 10,
                 'v01 dropped')
    dropped = [s for s in statuses(silent) if s['peers_dropped'] == 'v01']
    assert all(s['peers_stale'] == '' and s['peers_as_obstacles'] == '0' for s in dropped)
    assert 'peers stale (avoided as moving obstacles): v01' in nodes.log('guidance')
