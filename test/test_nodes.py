"""
Layers 2 and 3: the nodes spun for real in separate processes, on isolated domains.

The orchestrated lockstep runs of the paper's scenario are compared with the in-process
reference loop, and their bags are read back with two independent readers (rosbags' AnyReader
and mcap + mcap_ros2).
"""

import os
import pathlib
import subprocess
import sys
import time

from mcap.reader import make_reader
import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from avo_ismc.bag.reader import read_run
from avo_ismc.core.metrics import run_metrics
from avo_ismc.core.scenario import load_scenario
from avo_ismc.core.simulation import run_reference
from avo_ismc.core.timebase import due_phased_in_lockstep
from avo_ismc.ros.orchestration.run_config import write_default_params
from avo_ismc.ros.wire import obstacle_cloud
from ros_helpers import (analyze, config_errors, Deadline, messages_in_complete_chunks,
                         node_pids, Observer, read_bag, REPO, repo_env, wait_until_recording)
import rosbag2_v9

NODE_PARAMS = os.path.join(REPO, 'config', 'node_params.yaml')
TOPICS = ['/odom', '/obstacles/cloud', '/obstacles/names', '/obstacles/states', '/obstacles/odom',
          '/obstacles/markers', '/cmd_vel',
          '/cmd_accel',
          '/target_vel', '/peer_state', '/wrench', '/disturbance', '/clock', '/guidance/status',
          '/vehicle/markers', '/controller/status', '/plant/status', '/diagnostics',
          '/goal_pose']


@pytest.fixture(scope='module', params=['ismc', 'avo'])
def lockstep_run(request, paper_runs):
    method = request.param
    run = paper_runs(method)
    assert run.code == 0, run.stdout + run.stderr
    return method, run.bag, run.stdout, run_reference(load_scenario(), method)


@pytest.mark.slow
def test_lockstep_run_over_dds_reproduces_the_reference_loop(lockstep_run):
    method, bag, stdout, ref = lockstep_run
    rec = read_run(bag)
    assert rec.r.shape == ref.r.shape, (rec.r.shape, ref.r.shape)
    assert np.max(np.abs(rec.r - ref.r)) <= 1e-9
    np.testing.assert_array_equal(rec.t_ns, np.arange(len(ref.t)) * 10_000_000)
    k = ref.steps
    assert np.max(np.abs(rec.v_check[:k] - ref.v_check[:k])) <= 1e-9
    assert np.max(np.abs(rec.u[:k] - ref.u[:k])) <= 1e-9
    assert np.max(np.abs(rec.d[:k] - ref.d[:k])) <= 1e-12
    assert np.max(np.abs(rec.obstacle_position - ref.obstacle_position)) <= 1e-12
    assert 'reached target        : yes' in stdout


@pytest.mark.slow
def test_bag_holds_every_message_exactly_once(lockstep_run):
    method, bag, _, ref = lockstep_run
    k, m = ref.steps, len(ref.obstacle_radius)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    stamps = {t: [] for t in TOPICS}
    obstacle_ids = {}
    finished, names = [], {}
    with AnyReader([pathlib.Path(bag)], default_typestore=typestore) as reader:
        assert {c.topic for c in reader.connections} == set(TOPICS)
        for conn, log_time, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == '/clock':
                stamp = msg.clock
            elif conn.topic == '/obstacles/markers':
                stamp = msg.markers[0].header.stamp
                assert len(msg.markers) == m
                assert all(mk.scale.x == 1.0 for mk in msg.markers)    # diameter
            elif conn.topic == '/obstacles/names':
                stamp = msg.header.stamp
                names = {int(kv.key): kv.value for kv in msg.status[0].values}
            elif conn.topic == '/plant/status':
                stamp = msg.header.stamp
                values = {kv.key: kv.value for kv in msg.status[0].values}
                finished.append((values['finished'], msg.status[0].message))
            elif conn.topic == '/vehicle/markers':
                stamp = msg.markers[0].header.stamp
                namespaces = [mk.ns for mk in msg.markers]
                assert namespaces == ['vehicle', 'velocity', 'target_velocity', 'target']
            else:
                stamp = msg.header.stamp
            t_ns = stamp.sec * 10**9 + stamp.nanosec
            assert log_time == t_ns                   # log time = simulated time
            stamps[conn.topic].append(t_ns)
            if conn.topic == '/obstacles/odom':
                obstacle_ids.setdefault(t_ns, []).append(msg.child_frame_id)
            if conn.topic == '/obstacles/cloud':
                assert msg.width == m and msg.height == 1 and msg.point_step == 60
                points = np.frombuffer(msg.data, dtype=obstacle_cloud.DTYPE)
                assert points['id'].tolist() == list(range(m))
                assert np.all(points['radius'] == ref.obstacle_radius)
    step_ns = [i * 10_000_000 for i in range(k)]
    state_ns = step_ns + [k * 10_000_000]
    # the stepper's /clock for every step, none for the final state (nothing steps from it);
    # the obstacle publisher runs one step ahead of /clock (lookahead_steps 1), so the final
    # state has its obstacles, and its decision
    cloud_ns = state_ns
    assert sorted(stamps['/odom']) == state_ns              # steps + 1, each once
    assert sorted(stamps['/clock']) == step_ns
    assert sorted(stamps['/obstacles/cloud']) == cloud_ns
    assert stamps['/obstacles/states'] == []                # not published by default
    assert names == dict(enumerate(o.id for o in ref.scenario.obstacles))
    # markers and per-obstacle odometry once per second of stamps (the defaults)
    per_second = [t for t in cloud_ns if t % 1_000_000_000 == 0]
    assert sorted(stamps['/obstacles/markers']) == per_second
    assert sorted(stamps['/disturbance']) == step_ns
    assert sorted(stamps['/vehicle/markers']) == [t for t in state_ns if t % 10**9 == 0]
    for topic in ('/wrench', '/cmd_vel', '/cmd_accel', '/target_vel', '/guidance/status',
                  '/controller/status', '/peer_state'):
        # every step has its message; the final state has one as well (no step follows it)
        assert sorted(stamps[topic]) == state_ns, topic
    # each obstacle's odometry once per second, obstacle i of m shifted by i/m s: no burst
    # after the first update, which has them all
    names = [o.id for o in ref.scenario.obstacles]
    spread = {t: sorted(np.array(names)[due_phased_in_lockstep(t, 10_000_000, 10**9, m)])
              for t in cloud_ns}
    assert {t: sorted(v) for t, v in obstacle_ids.items()} == {
        t: v for t, v in spread.items() if v}
    assert len(obstacle_ids[0]) == m
    assert max(len(v) for t, v in obstacle_ids.items() if t > 0) <= 1
    # the run's status, the stepper's: running from step 0, finished at the final state
    assert sorted(stamps['/plant/status']) == [0, state_ns[-1]]
    assert finished == [('false', 'running'), ('true', 'finished: every vehicle at its target')]
    per_obstacle = {}
    for t, ids in obstacle_ids.items():
        for ident in ids:
            per_obstacle.setdefault(ident, []).append(t)
    assert sorted(per_obstacle) == sorted(names)
    assert all(np.all(np.diff(v[1:]) == 10**9) for v in per_obstacle.values())


@pytest.mark.slow
def test_bag_schemas_and_encodings(lockstep_run):
    _, bag, _, _ = lockstep_run
    files = [f for f in os.listdir(bag) if f.endswith('.mcap')]
    assert len(files) == 1 and os.path.isfile(os.path.join(bag, 'metadata.yaml'))
    with open(os.path.join(bag, files[0]), 'rb') as f:
        summary = make_reader(f).get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
    odom_schema = next(s for s in summary.schemas.values() if s.name == 'nav_msgs/msg/Odometry')
    text = odom_schema.data.decode()
    for dep in ('MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time',
                'MSG: geometry_msgs/PoseWithCovariance', 'MSG: geometry_msgs/Quaternion'):
        assert dep in text
    # as ros2 bag info opens it: rosbag2's version-9 rules, and every message by two readers
    meta = rosbag2_v9.check_bag(bag)
    assert meta['topics']['/diagnostics']['message_count'] > 0          # recorded too
    qos = meta['topics']['/odom']['offered_qos_profiles']
    assert qos == [dict(qos[0], history='keep_last', reliability='reliable',
                        durability='transient_local', liveliness='automatic')]


def _vector(msg):
    """The numbers a message of the bag is about, whichever reader decoded it."""
    if hasattr(msg, 'clock'):
        return [msg.clock.sec, msg.clock.nanosec]
    if hasattr(msg, 'markers'):
        return [len(msg.markers)] + [mk.pose.position.x for mk in msg.markers]
    if hasattr(msg, 'data'):                                     # PointCloud2
        return list(bytes(msg.data))
    if hasattr(msg, 'status'):
        return [(kv.key, kv.value) for st in msg.status for kv in st.values]
    if hasattr(msg, 'name'):                                     # MultiDOFJointState
        return list(msg.name)
    stamp = [msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id]
    if hasattr(msg, 'pose'):                                     # Odometry
        p, v = msg.pose.pose.position, msg.twist.twist.linear
        return stamp + [msg.child_frame_id, p.x, p.y, p.z, v.x, v.y, v.z]
    part = getattr(msg, 'twist', None) or getattr(msg, 'accel', None) or msg.wrench
    vec = part.force if hasattr(part, 'force') else part.linear
    return stamp + [vec.x, vec.y, vec.z]


@pytest.mark.slow
def test_mcap_ros2_reads_the_same_bag_as_rosbags(lockstep_run):
    """The second reader of the README: mcap + mcap_ros2, message by message against rosbags."""
    from mcap_ros2.decoder import DecoderFactory
    _, bag, _, _ = lockstep_run
    mcap_file = next(os.path.join(bag, f) for f in os.listdir(bag) if f.endswith('.mcap'))
    by_mcap = {}
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            by_mcap.setdefault(channel.topic, []).append((message.log_time, _vector(msg)))
    by_rosbags = {topic: [(log_time, _vector(msg)) for log_time, msg in rows]
                  for topic, rows in read_bag(bag).items()}
    assert set(by_mcap) == set(by_rosbags) and len(by_mcap) >= 10
    for topic in by_rosbags:
        # the same messages in the same order (ties of log time in file order)
        assert by_mcap[topic] == by_rosbags[topic], topic


def test_nodes_run_on_their_own_beside_other_ros_tools(domain, nodes):
    """Each node started alone with defaults; an echo-like process with default QoS listens."""
    params = ('--params-file', NODE_PARAMS)
    nodes.start('stepper', 'lockstep_stepper_node', *params, '-p', 't_final_s:=30.0')
    nodes.start('plant', 'plant_simulator_node', *params)
    nodes.start('obstacles', 'obstacle_publisher_node', *params)
    nodes.start('guidance', 'guidance_node', *params)
    nodes.start('controller', 'velocity_controller_node', *params)
    specs = ['/odom:nav_msgs/msg/Odometry', '/cmd_vel:geometry_msgs/msg/TwistStamped',
             '/cmd_accel:geometry_msgs/msg/AccelStamped',
             '/target_vel:geometry_msgs/msg/TwistStamped',
             '/wrench:geometry_msgs/msg/WrenchStamped',
             '/disturbance:geometry_msgs/msg/WrenchStamped',
             '/obstacles/cloud:sensor_msgs/msg/PointCloud2',
             '/obstacles/odom:nav_msgs/msg/Odometry',
             '/obstacles/markers:visualization_msgs/msg/MarkerArray',
             '/peer_state:sensor_msgs/msg/PointCloud2', '/clock:rosgraph_msgs/msg/Clock']
    probe = subprocess.run([sys.executable, os.path.join(REPO, 'test', 'echo_probe.py'),
                            '60', *specs], env=domain.env(), capture_output=True, text=True,
                           timeout=120)
    assert probe.returncode == 0, probe.stderr
    counts = {line.split()[0]: int(line.split()[1]) for line in probe.stdout.splitlines()}
    assert all(counts[s.split(':')[0]] >= 5 for s in specs), counts
    assert all(p.poll() is None for p in nodes.procs.values()), 'a node died'
    # and each stops cleanly on Ctrl-C: the fixture checks their exit codes


@pytest.mark.slow
def test_analyze_reads_a_real_lockstep_bag(lockstep_run, tmp_path):
    """``analyze`` on the orchestrated paper run: the metrics of the run, its figure."""
    method, bag, _, ref = lockstep_run
    _, metrics = analyze(bag, tmp_path)
    out = tmp_path / os.path.basename(bag)
    assert metrics['method'] == method and metrics['reached']
    assert metrics['steps'] == ref.steps and metrics['collision_steps'] == 0
    assert metrics['min_clearance_m'] == pytest.approx(run_metrics(ref)['min_clearance_m'],
                                                       abs=1e-9)
    assert 'fleet' not in metrics and (out / 'figure.png').stat().st_size > 10_000


@pytest.mark.slow
def test_a_namespace_moves_every_topic_and_the_lockstep_run_is_the_same(domain, nodes):
    """
    The five nodes under ``__ns:=/uav1`` with the installed parameters file: every topic and
    service moves into /uav1 except /clock and /diagnostics, and the run is the reference run.
    The test paces the stepper as the recorder does (``recorder/progress``), so it loses nothing.
    """
    from nav_msgs.msg import Odometry
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger
    from avo_ismc.ros.wire import interface
    from avo_ismc.ros.nodes.common import qos_profile
    names = ('lockstep_stepper', 'plant_simulator', 'obstacle_publisher', 'guidance',
             'velocity_controller')
    ns = ('-r', '__ns:=/uav1', '--params-file', NODE_PARAMS)
    obs = Observer(domain, events=True)
    try:
        progress = obs.node.create_publisher(Clock, '/uav1/recorder/progress',
                                             qos_profile('command'))

        def on_odom(msg):
            obs.log['/uav1/odom'].append((time.monotonic(), msg))
            progress.publish(Clock(clock=msg.header.stamp))      # "recorded up to here"
        obs.log['/uav1/odom'] = []
        obs.node.create_subscription(Odometry, '/uav1/odom', on_odom, qos_profile('state'))
        obs.listen('/uav1/plant/status', DiagnosticArray, qos_profile('scene'))
        for n, extra in zip(names, (('-p', 'autostart:=false', '-p',
                                     'recorder_window_steps:=20'), (), (), (), ())):
            nodes.start(n, f'{n}_node', *ns, *extra)
        # every topic of the table (obstacles/states is off by default) under /uav1, except the
        # two that are global by design
        root = {'/clock', '/diagnostics'}
        expected = {t.name if t.name in root else '/uav1/' + t.name.lstrip('/')
                    for t in interface.TOPICS if t.key != 'obstacle_states'}

        def graph():
            return {name for name, _ in obs.node.get_topic_names_and_types()}
        obs.wait_for(lambda: expected <= graph(), 60, f'the topics {sorted(expected)}')
        obs.wait_for(lambda: {(n, '/uav1') for n in names}
                     <= set(obs.node.get_node_names_and_namespaces()), 30,
                     f'the nodes {names} in /uav1')
        in_graph = set(obs.node.get_node_names_and_namespaces())
        # nothing else outside /uav1 but what every ROS node has
        outside = {n for n in graph() if not n.startswith('/uav1/')}
        assert outside <= root | {'/parameter_events', '/rosout'}, outside
        assert not [n for n, space in in_graph if n in names and space != '/uav1']
        # the parameters file applied in the namespace: use_sim_time is true there, false by
        # default
        from rcl_interfaces.srv import GetParameters
        for n in names:
            getter = obs.node.create_client(GetParameters, f'/uav1/{n}/get_parameters')
            obs.wait_for(getter.service_is_ready, 30, f'/uav1/{n}/get_parameters')
            answer = getter.call_async(GetParameters.Request(names=['use_sim_time']))
            obs.wait_for(answer.done, 30, f'the parameters of {n}')
            assert [v.bool_value for v in answer.result().values] == [True], n
        client = obs.node.create_client(Trigger, '/uav1/lockstep_stepper/start')
        obs.wait_for(client.service_is_ready, 30, 'the /uav1/lockstep_stepper/start service')
        obs.wait_for(lambda: obs.node.count_subscribers('/uav1/recorder/progress') > 0
                     and obs.node.count_publishers('/uav1/odom') > 0, 30, 'the stepper')
        future = client.call_async(Trigger.Request())
        obs.wait_for(future.done, 30, 'the answer of the start service')
        assert future.result().success, future.result().message

        def finished():
            return any(kv.key == 'finished' and kv.value == 'true'
                       for _, m in obs.log['/uav1/plant/status'] for kv in m.status[0].values)
        obs.wait_for(finished, 300, 'the stepper to say the run is finished')
        ref = run_reference(load_scenario(), 'ismc')
        obs.wait_for(lambda: len(obs.log['/uav1/odom']) >= len(ref.t), 30, 'the final state')
        odom = obs.log['/uav1/odom']
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in odom]
        assert stamps == [k * 10_000_000 for k in range(len(ref.t))]
        r = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                      for _, m in odom])
        assert np.max(np.abs(r - ref.r[:, 0])) <= 1e-9
    finally:
        obs.close()


@pytest.mark.parametrize('module, override, needle', [
    ('avo_ismc.ros.nodes.plant_simulator_node', 'mass_kg:=-1.0', 'mass_kg'),
    ('avo_ismc.ros.nodes.guidance_node', 'delta_s:=0.0', 'delta_s'),
    ('avo_ismc.ros.nodes.guidance_node', 'minimizer:=best', 'minimizer'),
    ('avo_ismc.ros.nodes.guidance_node', 'tau_s:=0.0', 'tau_s'),
    ('avo_ismc.ros.nodes.guidance_node', 'v_max_mps:=-1.5', 'v_max_mps'),
    ('avo_ismc.ros.nodes.plant_simulator_node', 'dt_s:=0.0', 'dt_s'),
    ('avo_ismc.ros.nodes.velocity_controller_node', 'mass_kg:=0.0', 'mass_kg'),
    ('avo_ismc.ros.nodes.velocity_controller_node', 'force_limit_n:=[1.0,1.0,5.0]',
     'hover thrust'),
    ('avo_ismc.ros.nodes.velocity_controller_node', 'k_gain_n:=[0.5,0.5,0.5]', 'K*1 > d_max'),
    ('avo_ismc.ros.nodes.obstacle_publisher_node', 'scenario_file:=/nonexistent.yaml',
     'cannot read'),
])
def test_invalid_parameter_exits_at_once_with_one_line_error(module, override, needle):
    code, errors, stderr = config_errors(module, '-p', override)
    assert code == 2
    assert len(errors) == 1 and needle in errors[0], stderr


def test_orchestrator_rejects_bad_arguments(orchestrate, tmp_path):
    assert orchestrate.run('--time-limit', '-1').code == 2
    assert orchestrate.run(method='pid').code == 2
    run = orchestrate.run('--scenario', str(tmp_path / 'no.yaml'))
    assert run.code == 2 and 'cannot read' in run.stderr
    run = orchestrate.run('--domain-id', '102')
    assert run.code == 2 and '--domain-id must be in 0..101, got 102' in run.stderr
    run = orchestrate.run('--discovery-range', 'world')
    assert run.code == 2 and "invalid choice: 'world'" in run.stderr


def test_orchestrator_takes_domain_0_and_the_subnet_range():
    """Domain 0 (where every ROS tool is by default) and subnet discovery, to watch a run."""
    from avo_ismc.ros.orchestration.orchestrator import build_parser, config_from_args
    config = config_from_args(build_parser().parse_args(
        ['--method', 'ismc', '--domain-id', '0', '--discovery-range', 'subnet']))
    assert config.domain_id == 0 and config.discovery_range == 'subnet'
    assert config_from_args(build_parser().parse_args(
        ['--method', 'avo'])).discovery_range == 'localhost'


def test_a_run_on_domain_0_with_subnet_discovery_gives_its_children_both(tmp_path):
    """
    ``--domain-id 0 --discovery-range subnet`` end to end. Subnet discovery multicasts on every
    interface, so the run is made in a network namespace of its own with only its loopback
    (multicast on, a route for 224.0.0.0/4): nothing leaves it. Every node process gets
    ROS_DOMAIN_ID=0 and ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, and the run completes.
    """
    from ros_helpers import require_root
    require_root('a network namespace needs root')
    name = f'avo_ismc_d0_{os.getpid()}'
    subprocess.run(['ip', 'netns', 'add', name], check=True)
    try:
        for args in (('link', 'set', 'lo', 'up'), ('link', 'set', 'lo', 'multicast', 'on'),
                     ('route', 'add', '224.0.0.0/4', 'dev', 'lo')):
            subprocess.run(['ip', '-n', name, *args], check=True)
        out = tmp_path / 'd0'
        out.mkdir()
        proc = subprocess.Popen(
            ['ip', 'netns', 'exec', name, sys.executable, '-m',
             'avo_ismc.ros.orchestration.orchestrator', '--method', 'ismc', '--output',
             str(out), '--domain-id', '0', '--discovery-range', 'subnet', '--time-limit', '2'],
            env=repo_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        environments = {}
        deadline = Deadline(120)
        while proc.poll() is None and len(environments) < 5 and not deadline.passed():
            for module, pid in node_pids(out).items():
                if module not in environments:
                    try:
                        raw = pathlib.Path(f'/proc/{pid}/environ').read_bytes()
                    except OSError:
                        continue
                    environments[module] = dict(item.split('=', 1) for item in
                                                raw.decode().split('\0') if '=' in item)
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=deadline.left() + 30)
    finally:
        if 'proc' in locals() and proc.poll() is None:
            proc.kill()                 # its nodes die with it
            proc.communicate(timeout=30)
        subprocess.run(['ip', 'netns', 'del', name], capture_output=True)
    assert not node_pids(out), 'node processes left behind'
    assert proc.returncode == 0, stdout + stderr
    assert 'ROS_DOMAIN_ID=0' in stdout.splitlines()[0], stdout
    assert sorted(environments) == ['guidance_node', 'lockstep_stepper_node',
                                    'obstacle_publisher_node', 'plant_simulator_node',
                                    'velocity_controller_node']
    for module, env in environments.items():
        assert (env.get('ROS_DOMAIN_ID'), env.get('ROS_AUTOMATIC_DISCOVERY_RANGE')) == (
            '0', 'SUBNET'), module


def test_a_domain_that_another_run_holds_is_refused():
    from avo_ismc.ros.orchestration.supervisor import acquire_domain_id, RunError
    domain, lock = acquire_domain_id(0)
    try:
        assert domain == 0
        with pytest.raises(RunError, match='ROS_DOMAIN_ID 0 is in use by another orchestrator'):
            acquire_domain_id(0)
    finally:
        lock.close()


def test_installed_node_params_file_is_the_paper_scenario(tmp_path):
    fresh = tmp_path / 'node_params.yaml'
    write_default_params(str(fresh))
    assert fresh.read_text() == open(NODE_PARAMS).read()


def test_orchestrator_reports_a_dead_node_and_keeps_the_bag(orchestrate):
    run = orchestrate.start()
    deadline = Deadline(120)
    wait_until_recording(run.out_dir, run.proc, deadline)
    pid = node_pids(run.out_dir).get('guidance_node')
    assert pid is not None, 'the run did not get under way'
    os.kill(pid, 9)
    run.wait(timeout=deadline.left() + 30)
    assert run.code == 1 and 'node /guidance died' in run.stderr
    assert len(run.read().t) > 10           # readable, with the steps up to the failure


@pytest.mark.slow
@pytest.mark.realtime
def test_realtime_mode_runs_on_wall_clock_timers(orchestrate):
    proc = orchestrate.run('--realtime', '--time-limit', '4', timeout=300)
    assert proc.code == 0, proc.stdout + proc.stderr
    bag = proc.bag
    rec = read_run(bag)
    r, v, deadlines = rec.r[:, 0], rec.v[:, 0], rec.recording.deadlines
    assert len(rec.t) > 100                   # about 100 Hz for 4 s
    assert np.all(np.isfinite(r))
    assert r[-1, 0] - r[0, 0] > 0.5           # flying towards the target
    # asynchronous nodes give no exact tracking, and on a loaded 2-core machine a node can
    # stall for tens of milliseconds; the loop stays bounded
    assert np.linalg.norm(v, axis=1).max() < 2 * 1.5
    np.testing.assert_array_equal(r[0], [0.0, 0.0, 5.0])   # held until the first wrench
    # the plant keeps to the clock: its stamps advance in whole steps of 0.01 s, as many as
    # the recorder's own receive times say have passed (late ticks integrate the steps they
    # missed, so a stall delays a stamp, and does not lose the time)
    np.testing.assert_allclose(np.diff(rec.t_ns) % 10_000_000, 0)
    odom = read_bag(bag, ['/odom'])['/odom']
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in odom])
    received = np.array([t for t, _ in odom])
    span, received_span = stamps[-1] - stamps[0], received[-1] - received[0]
    assert abs(span - received_span) < 0.1 * received_span, (span, received_span)
    assert np.all(received - stamps >= 0)      # nothing is stamped ahead of its arrival
    # the summary gives each node's rate, missed periods and (guidance, controller) latency,
    # as the bag's outputs give them when read back
    for node in ('plant_simulator', 'obstacle_publisher', 'guidance', 'velocity_controller'):
        line = next(x for x in proc.stdout.splitlines() if x.strip().startswith(node))
        f = deadlines[node]
        assert f'{f["rate_hz"]:.1f} Hz, {f["missed"]} of {f["outputs"] + f["late"]} periods' \
            in line, (line, f)
        assert ('p99 latency' in line) == (node in ('guidance', 'velocity_controller')), line
        assert f['outputs'] > 0 and f['missed'] == f['late'] + f['stale'], (node, f)
        assert f['miss_pct'] == pytest.approx(100.0 * f['missed'] / (f['outputs'] + f['late']))
    # the plant's figures recounted from its odometry stamps, apart from the deadline monitor:
    # a gap of g steps between two outputs is g - 1 late periods
    steps = np.diff(rec.t_ns) // 10_000_000
    plant = deadlines['plant_simulator']
    assert (plant['outputs'], plant['late']) == (len(rec.t_ns), int(np.sum(steps - 1))), plant
    degraded = any(deadlines[n]['miss_pct'] > 1.0 for n in deadlines)
    assert ('DEGRADED' in proc.stdout) == degraded
    rosbag2_v9.check_bag(bag)


def test_scenario_without_obstacles_runs_over_dds(orchestrate, tmp_path):
    """No obstacle at all: the guidance still decides every step (the DELETEALL marker)."""
    import dataclasses
    from avo_ismc.core.scenario import save_scenario
    empty = dataclasses.replace(load_scenario(), obstacles=(), name='empty')
    path = tmp_path / 'empty.yaml'
    save_scenario(empty, str(path))
    run = orchestrate.run('--scenario', str(path), '--time-limit', '1.0', timeout=300)
    assert run.code == 0, run.stdout + run.stderr
    rec = run.read()
    ref = run_reference(empty, 'ismc', t_final_s=1.0)
    assert len(rec.t) == 101 and rec.obstacle_ids == ()
    assert np.max(np.abs(rec.r - ref.r)) <= 1e-9


def test_waypoints_are_flown_through_goal_pose_and_the_last_one_ends_the_run(
        orchestrate, bag_messages, tmp_path):
    import dataclasses
    from avo_ismc.core.scenario import save_scenario
    empty = dataclasses.replace(load_scenario(), obstacles=(), name='empty')
    path = tmp_path / 'empty.yaml'
    save_scenario(empty, str(path))
    waypoints = [[1.5, 0.0, 5.0], [1.5, 1.5, 5.0], [0.0, 1.5, 5.5]]
    (tmp_path / 'bad.yaml').write_text('- [1, 2]\n')
    bad = orchestrate.run('--waypoints', str(tmp_path / 'bad.yaml'))
    assert bad.code == 2 and 'waypoint 0 is [1, 2], not [x, y, z]' in bad.stderr
    (tmp_path / 'waypoints.yaml').write_text(yaml.safe_dump(waypoints))
    proc = orchestrate.run('--scenario', str(path), '--waypoints',
                           str(tmp_path / 'waypoints.yaml'), '--time-limit', '40', timeout=600)
    assert proc.code == 0, proc.stdout + proc.stderr
    assert 'reached target        : yes' in proc.stdout
    # the second line is what another terminal needs to watch the run
    watch = proc.stdout.splitlines()[1]
    domain = proc.stdout.splitlines()[0].rsplit('ROS_DOMAIN_ID=', 1)[-1]
    assert watch.startswith(f'watch it from another terminal: export ROS_DOMAIN_ID={domain} '
                            'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST'), watch
    bag = proc.bag
    r = read_run(bag).r[:, 0]
    # it passed each waypoint within the tolerance, in order, and stopped at the last one
    passed = [int(np.argmax(np.linalg.norm(r - w, axis=1) <= 0.1)) for w in waypoints]
    assert all(np.linalg.norm(r[k] - w) <= 0.1 for k, w in zip(passed, waypoints))
    assert passed == sorted(passed) and passed[0] > 0
    assert np.linalg.norm(r[-1] - waypoints[-1]) <= 0.1
    # the goals on the wire, as the guidance took them (recorded, in order)
    by_topic = {topic: [m for _, m in rows] for topic, rows in bag_messages(bag).items()}

    def distinct(seq):
        return [x for i, x in enumerate(seq) if i == 0 or x != seq[i - 1]]
    goals = distinct([[g.pose.position.x, g.pose.position.y, g.pose.position.z]
                      for g in by_topic['/goal_pose']])
    assert goals == waypoints and all(g.header.frame_id == 'world' for g in by_topic['/goal_pose'])
    targets = distinct([{kv.key: kv.value for kv in m.status[0].values}['target_position_m']
                        for m in by_topic['/guidance/status']])
    assert targets == ['1.5 0 5', '1.5 1.5 5', '0 1.5 5.5']
    rosbag2_v9.check_bag(bag)


def test_ctrl_c_stops_cleanly_with_a_readable_bag_and_no_orphans(orchestrate):
    run = orchestrate.start()
    wait_until_recording(run.out_dir, run.proc, Deadline(120))
    assert node_pids(run.out_dir)
    run.proc.send_signal(2)
    run.wait(timeout=60)
    assert run.code == 1 and 'interrupted' in run.stderr
    # every node stopped on SIGINT itself: none needed SIGTERM or SIGKILL
    assert 'did not stop on SIGINT' not in run.stderr, run.stderr
    rec = run.read()
    assert len(rec.t) > 10
    np.testing.assert_array_equal(rec.t_ns, np.arange(len(rec.t)) * 10_000_000)
    assert not node_pids(run.out_dir)


def test_sigkill_of_the_orchestrator_leaves_recoverable_messages(orchestrate):
    """
    No metadata.yaml and no MCAP summary: recover_messages returns every message of every
    complete chunk, and each one decodes to what its schema says.
    """
    from avo_ismc.bag.recording import recover_messages
    run = orchestrate.start()
    deadline = Deadline(120)
    bag = wait_until_recording(run.out_dir, run.proc, deadline, min_bytes=600_000)
    run.proc.kill()
    run.proc.wait(timeout=10)
    while node_pids(run.out_dir) and not deadline.passed():   # they die with it
        time.sleep(0.1)
    assert not node_pids(run.out_dir), 'orphan node processes'
    assert not (bag / 'metadata.yaml').exists()
    mcap_file = next(f for f in bag.iterdir() if f.suffix == '.mcap')
    messages = list(recover_messages(str(mcap_file)))
    expected, chunks = messages_in_complete_chunks(mcap_file)
    assert chunks >= 2 and len(messages) == expected
    odom = sorted(t for topic, _, t, _ in messages if topic == '/odom')
    assert len(odom) > 10
    assert odom == [i * 10_000_000 for i in range(len(odom))]    # contiguous from step 0
    # every payload decodes with its own schema, and the stamps are the log times
    typestore = get_typestore(Stores.ROS2_JAZZY)
    decoded = {}
    for topic, schema, t, data in messages:
        msg = typestore.deserialize_cdr(data, schema)
        decoded.setdefault(schema, 0)
        decoded[schema] += 1
        if schema == 'nav_msgs/msg/Odometry' and topic == '/odom':
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t
            assert np.all(np.isfinite([msg.pose.pose.position.x, msg.twist.twist.linear.x]))
        if topic == '/obstacles/cloud':
            points = np.frombuffer(msg.data, dtype=obstacle_cloud.DTYPE)
            assert len(points) == msg.width == 45
    assert {'nav_msgs/msg/Odometry', 'sensor_msgs/msg/PointCloud2',
            'geometry_msgs/msg/WrenchStamped'} <= set(decoded)
    # reindexed, as ros2 bag reindex would: a complete bag with every recovered message
    from avo_ismc.bag.recording import reindex
    assert reindex(str(bag)) == len(messages)
    meta = rosbag2_v9.check_bag(str(bag))
    assert meta['topics']['/odom']['message_count'] == len(odom)
    # and the recovered file still holds the run record: the reader takes the run from it
    rec = read_run(str(bag))
    assert rec.recording.run['method'] == 'ismc' and rec.scenario.name == 'paper'
    assert len(rec.t) == len(odom)


def test_two_runs_at_once_use_different_domains(orchestrate):
    runs = [orchestrate.start('--time-limit', '1.0') for _ in range(2)]
    for run in runs:
        run.wait(timeout=300)
    assert [run.code for run in runs] == [0, 0], [run.stderr for run in runs]
    domains = [run.stdout.split('ROS_DOMAIN_ID=')[1].split()[0] for run in runs]
    assert domains[0] != domains[1]
    for run in runs:
        rec = run.read()
        # each bag holds its own run only: one odom per step, no message of the other run
        assert len(rec.t) == 101 and rec.recording.counts['/odom'] == 101
