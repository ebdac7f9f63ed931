"""
Layers 2 and 3: bad input, stale data, limits, parameters and processes, with real nodes.

Every test runs its processes on an isolated domain (a unique ROS_DOMAIN_ID, localhost-only
discovery) against steady-clock deadlines.
"""

import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from avo_ismc.bag.reader import read_run
from ros_helpers import (config_errors, Deadline, LineReader, node_pids, read_bag, REPO,
                         repo_env, wait_until_recording)
import rosbag2_v9

NODE_PARAMS = os.path.join(REPO, 'config', 'node_params.yaml')
STEP_NS = 10_000_000
# which node subscribes to which input topic
RECEIVERS = {'odom': ('guidance', 'velocity_controller', 'lockstep_stepper'),
             'obstacles/cloud': ('guidance',),
             'cmd_vel': ('velocity_controller',), 'cmd_accel': ('velocity_controller',),
             'wrench': ('plant_simulator',), 'recorder/progress': ('lockstep_stepper',),
             '/clock': ('obstacle_publisher', 'plant_simulator')}


def _rejections(log_file):
    """{(topic, kind): n} from a node's shutdown summary line."""
    counts = {}
    for line in pathlib.Path(log_file).read_text().splitlines():
        if 'rejected input messages:' in line:
            for item in line.split('rejected input messages:', 1)[1].split(','):
                words = item.split()
                counts[(words[0], ' '.join(words[1:-1]))] = int(words[-1])
    return counts


def _vec(v):
    return np.array([v.x, v.y, v.z])


def _domain_of(run):
    """Read a started run's first line (``run: ..., ROS_DOMAIN_ID=<n>``); return it and n."""
    first = run.proc.stdout.readline()
    domain_id = first.strip().rsplit('ROS_DOMAIN_ID=', 1)[-1]
    assert domain_id.isdigit(), first
    return first, domain_id


def _inject_faults(run, *vehicle):
    """
    Run test/fault_injector.py into a started run (into ``vehicle``'s topics, if given), wait
    for the run's end; return the run's first line and ``{topic: {kind: count}}`` sent.
    """
    first, domain_id = _domain_of(run)
    injector = subprocess.run(
        [sys.executable, os.path.join(REPO, 'test', 'fault_injector.py'), '120', *vehicle],
        env=repo_env(ROS_DOMAIN_ID=domain_id, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'),
        capture_output=True, text=True, timeout=180)
    run.wait(timeout=300)
    sent = json.loads(injector.stdout.strip().splitlines()[-1])
    assert 'error' not in sent, injector.stdout + injector.stderr
    return first, sent


def _fault_plan():
    """``{topic: {kind: count}}`` of the injector's whole plan."""
    from fault_injector import faults
    plan = {}
    for topic, kind, _msg in faults(0):
        plan.setdefault(topic, {}).setdefault(kind, 0)
        plan[topic][kind] += 1
    return plan


@pytest.mark.slow
def test_bad_messages_on_every_input_are_rejected_counted_and_the_run_goes_on(
        orchestrate, bag_messages):
    """Faults from a separate process, into every input topic of the four running nodes."""
    run = orchestrate.start()
    first, sent = _inject_faults(run)
    # the run went on to the target, as without the faults
    assert run.code == 0, first + run.stdout + run.stderr
    assert 'reached target        : yes' in run.stdout
    bag = run.bag
    logs = pathlib.Path(bag) / 'logs'
    counted = {node: _rejections(logs / f'{node}.log') for node in
               ('guidance', 'velocity_controller', 'plant_simulator', 'obstacle_publisher',
                'lockstep_stepper')}
    # every fault was rejected and counted by every node that subscribes to its topic
    assert set(sent) == set(RECEIVERS)
    for topic, kinds in sent.items():
        for node in RECEIVERS[topic]:
            for kind, n in kinds.items():
                assert counted[node].get((topic, kind)) == n, (node, topic, kind, counted[node])
    # and the injector sent its whole plan: every fault of every kind, none left out
    assert sent == _fault_plan()
    # with a warning naming the topic and the field (the first one of each topic; the rest
    # are throttled to one per second)
    guidance_log = (logs / 'guidance.log').read_text()
    assert 'obstacles/cloud: rejected a message (non-finite): data[3].x y z' in guidance_log
    controller_log = (logs / 'velocity_controller.log').read_text()
    assert 'odom: rejected a message (non-finite): pose.pose.position' in controller_log
    assert 'cmd_vel: rejected a message (non-finite): twist.linear' in controller_log
    plant_log = (logs / 'plant_simulator.log').read_text()
    assert 'wrench: rejected a message (non-finite): wrench.force' in plant_log
    # nothing lost: the bag has every genuine per-step message, and the faults as well
    msgs = bag_messages(bag)
    steps = len([t for t, _ in msgs['/odom'] if t % STEP_NS == 0])
    for topic in ('/cmd_vel', '/cmd_accel', '/wrench', '/guidance/status',
                  '/controller/status', '/obstacles/cloud'):
        stamps = sorted(t for t, _ in msgs[topic] if t % STEP_NS == 0)
        # the obstacle publisher runs one step ahead of the clock (lookahead_steps 1): the
        # final state has its obstacles, and so its decision
        assert stamps == [k * STEP_NS for k in range(steps)], topic
    injected = {t.lstrip('/'): sum(k.values()) for t, k in sent.items()}
    for topic, n in injected.items():
        if topic != 'recorder/progress':        # not a recorded topic
            extra = [t for t, _ in msgs['/' + topic] if t % STEP_NS != 0]
            assert len(extra) == n, topic
    # and a rejected message changed nothing: the run is the reference run, to 1e-9 m
    from avo_ismc.bag.reader import read_run
    from avo_ismc.core.scenario import load_scenario
    from avo_ismc.core.simulation import run_reference
    rec = read_run(bag)
    steps_only = rec.t_ns % STEP_NS == 0                    # not the injected odometry
    ref = run_reference(load_scenario(), 'ismc')
    assert rec.r[steps_only].shape == ref.r.shape
    assert np.max(np.abs(rec.r[steps_only] - ref.r)) <= 1e-9
    # the nodes never published a non-finite value
    for topic, field in (('/cmd_vel', 'twist'), ('/cmd_accel', 'accel'), ('/wrench', 'wrench')):
        for t, m in msgs[topic]:
            if t % STEP_NS == 0:
                part = getattr(m, field)
                vec = _vec(part.force if field == 'wrench' else part.linear)
                assert np.all(np.isfinite(vec)), (topic, t)


def test_diagnostics_carry_the_rejection_counts(observer, nodes):
    """
    The five nodes, idle (the stepper not started); every fault that does not depend on an
    accepted stamp, into each input: each node's ``<node>: inputs`` status on /diagnostics
    gives its counts exactly, is WARN for the period of the rejections, then OK again.
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from fault_injector import faults, QOS, TOPICS
    names = ('plant_simulator', 'obstacle_publisher', 'guidance', 'velocity_controller',
             'lockstep_stepper')
    obs = observer
    latest, history = {}, []

    def on_diagnostics(msg):
        for status in msg.status:
            latest[status.name] = status
            history.append(status)
    obs.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
    stepper = ('-p', 'autostart:=false', '-p', 'recorder_window_steps:=20')
    for n in names:
        nodes.start(n, f'{n}_node', '--params-file', NODE_PARAMS,
                    *(stepper if n == 'lockstep_stepper' else ()))
    pubs = {t: obs.node.create_publisher(cls, t, QOS) for t, (cls, _) in TOPICS.items()}
    obs.wait_for(lambda: all(pubs[t].get_subscription_count() >= len(RECEIVERS[t])
                             for t in TOPICS), 60, 'every node to subscribe')
    inputs = {n: f'{n}: inputs' for n in names}
    obs.wait_for(lambda: all(latest.get(inputs[n]) is not None
                             and latest[inputs[n]].level == DiagnosticStatus.OK
                             for n in names),
                 30, 'a first status of every node, nothing rejected')
    assert all(latest[inputs[n]].hardware_id == '/' for n in names)
    sent = {}
    for topic, kind, msg in faults(0):
        if kind != 'out of order':              # needs an accepted stamp before it
            pubs[topic].publish(msg)
            sent[(topic, kind)] = sent.get((topic, kind), 0) + 1
    expected = {n: {f'rejected {t} {k}': str(c) for (t, k), c in sent.items()
                    if n in RECEIVERS[t]} for n in names}

    def counts(status):
        values = {kv.key: kv.value for kv in status.values} if status else {}
        return {k: v for k, v in values.items() if k.startswith('rejected ')
                and not k.startswith('rejected_')}
    obs.wait_for(lambda: all(counts(latest.get(inputs[n])) == expected[n] for n in names),
                 30, f'the counts {expected} on /diagnostics')
    for n in names:
        total = sum(int(c) for c in expected[n].values())
        values = {kv.key: kv.value for kv in latest[inputs[n]].values}
        assert values['rejected_total'] == str(total)
        # the periods in which the rejections came were WARN, and named them
        warned = [s for s in history if s.name == inputs[n]
                  and s.level == DiagnosticStatus.WARN]
        assert warned and all('input messages rejected' in s.message for s in warned), n
        assert sum(int({kv.key: kv.value for kv in s.values}['rejected_last_period'])
                   for s in warned) == total, n
    # nothing new: the level comes from the last period, so it is OK again
    obs.wait_for(lambda: all(latest[inputs[n]].level == DiagnosticStatus.OK
                             for n in names), 15, 'every inputs status back to OK')
    assert all(counts(latest[inputs[n]]) == expected[n] for n in names)


def _realtime_nodes(nodes, *extra_guidance):
    """Start the four nodes in realtime on wall time; return ``{name: process}``."""
    params = ('--params-file', NODE_PARAMS, '-p', 'mode:=realtime', '-p', 'use_sim_time:=false')
    nodes.start('plant', 'plant_simulator_node', *params)
    nodes.start('obstacles', 'obstacle_publisher_node', '-p', 'mode:=realtime')
    nodes.start('guidance', 'guidance_node', *params, *extra_guidance)
    nodes.start('controller', 'velocity_controller_node', *params)
    return nodes.procs


def _speed(v):
    return math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)


@pytest.mark.realtime
def test_stale_obstacles_stop_the_guidance_and_a_dead_guidance_makes_the_controller_hold(
        observer, nodes):
    """
    Realtime nodes; the obstacle publisher, then the guidance, stopped in mid-run.

    Every step waits for what it needs to see, each with a deadline, and the moments that
    split the run are taken once a node has exited.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data, QoSProfile
    obs = observer
    # foreign clients: rclpy's defaults and sensor data, not the package's profiles
    obs.listen('odom', Odometry, qos_profile_sensor_data)
    obs.listen('cmd_vel', TwistStamped, QoSProfile(depth=100))
    obs.listen('guidance/status', DiagnosticArray, QoSProfile(depth=100))
    obs.listen('controller/status', DiagnosticArray, QoSProfile(depth=100))
    procs = _realtime_nodes(nodes)
    # flying towards the target, on fresh inputs (the observer takes each topic in its
    # own order, so both are waited for, not read off at one moment)

    def fresh_and_flying():
        recent = [_status_values(m) for m in obs.since('guidance/status', 0)][-20:]
        return (len(recent) == 20
                and all(v['stale_inputs'] == '' and int(v['n_obstacles']) > 0
                        for v in recent)
                and any(_speed(m.twist.twist.linear) > 0.3 for m in obs.since('odom', 0)))
    obs.wait_for(fresh_and_flying, 60, 'the vehicle to fly on fresh inputs')
    assert nodes.stop('obstacles') == 0
    t_obstacles = time.monotonic()              # the publisher is gone
    obs.wait_for(lambda: any('obstacles' in _status_values(m)['stale_inputs']
                             for m in obs.since('guidance/status', t_obstacles)), 10,
                 'a safe stop on stale obstacles')
    t_safe = next(t for t, m in obs.log['guidance/status'] if t >= t_obstacles
                  and 'obstacles' in _status_values(m)['stale_inputs'])
    # vbar goes to zero through the filter (delta = 0.2 s)
    obs.wait_for(lambda: any(_speed(m.twist.linear) < 0.02
                             for m in obs.since('cmd_vel', t_safe)), 10,
                 'the command to fall to zero')
    obs.spin(1.0)
    # a cloud already on its way when the publisher stopped may still be fresh when it is
    # taken (a loaded host delays it past the first safe stop), so the check starts one
    # input timeout (0.5 s) after the first safe stop: from then on no cloud is fresh
    stopping = [(_status_values(m), m.status[0].message)
                for m in obs.since('guidance/status', t_safe + 0.5)]
    assert stopping and all(text.startswith('safe stop: stale')
                            and 'obstacles' in v['stale_inputs']
                            for v, text in stopping), stopping[:5]
    assert nodes.stop('guidance') == 0
    t_guidance = time.monotonic()
    # the controller holds position with a zero velocity command: the vehicle comes to rest
    obs.wait_for(lambda: any(_status_values(m)['command_stale'] == 'true'
                             for m in obs.since('controller/status', t_guidance)), 10,
                 'the controller to see the command go stale')
    t_hold = next(t for t, m in obs.log['controller/status'] if t >= t_guidance
                  and _status_values(m)['command_stale'] == 'true')
    obs.wait_for(lambda: any(_speed(m.twist.twist.linear) < 0.05
                             for m in obs.since('odom', t_hold)), 20,
                 'the vehicle to come to rest')
    t_rest = next(t for t, m in obs.log['odom']
                  if t >= t_hold and _speed(m.twist.twist.linear) < 0.05)
    obs.spin(1.0)
    rest = [_speed(m.twist.twist.linear) for m in obs.since('odom', t_rest)]
    assert np.median(rest) < 0.05                  # and it stays at rest
    held = [_status_values(m) for m in obs.since('controller/status', t_hold)]
    assert held and all(v['command_stale'] == 'true' for v in held)
    alive = {n: p.poll() is None for n, p in procs.items()}
    assert alive['plant'] and alive['controller']
    assert 'safe stop: no fresh obstacles' in nodes.log('guidance')


def test_force_saturation_is_applied_flagged_and_counted(orchestrate, bag_messages):
    limit = (1.5, 1.5, 11.0)       # bites while accelerating, as an actuator bound would
    run = orchestrate.run('--time-limit', '3', '--force-limit', *map(str, limit), timeout=300)
    assert run.code == 0, run.stdout + run.stderr
    msgs = bag_messages(run.bag)
    forces = np.array([_vec(m.wrench.force) for _, m in msgs['/wrench']])
    assert np.all(np.abs(forces) <= np.array(limit) + 1e-12)
    values = [{kv.key: kv.value for kv in m.status[0].values} for _, m in
              msgs['/controller/status']]
    flags = [v['saturated'] == 'true' for v in values]
    assert 10 < sum(flags) < len(flags)          # saturated at the start, not throughout
    assert int(values[-1]['saturation_count']) == sum(flags)
    # the flag is set exactly when a component sits on its bound
    on_bound = np.any(np.isclose(np.abs(forces), limit, rtol=0, atol=1e-12), axis=1)
    np.testing.assert_array_equal(on_bound, flags)


SET_PARAMS = r'''
import sys, rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.srv import SetParameters
rclpy.init()
node = Node('param_client')
client = node.create_client(SetParameters, '/guidance/set_parameters')
assert client.wait_for_service(timeout_sec=30)
for name, value in [('v_max_mps', -1.0), ('tau_s', float('nan')), ('minimizer', 'best'),
                    ('chord_step_s', 0.5), ('delta_s', 0.3), ('v_max_mps', 'fast'),
                    ('target_position_m', [1.0, 2.0]), ('v_max_mps', 1.2),
                    ('target_position_m', [5.0, 1.0, 2.0])]:
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=10)
    result = future.result().results[0]
    print(name, repr(value), result.successful, result.reason.replace('\n', ' '), sep='|',
          flush=True)
'''


def test_parameter_updates_at_run_time_are_validated(domain, nodes):
    nodes.start('guidance', 'guidance_node')
    proc = subprocess.run([sys.executable, '-c', SET_PARAMS], env=domain.env(),
                          capture_output=True, text=True, timeout=120)
    alive = nodes.procs['guidance'].poll() is None
    assert proc.returncode == 0, proc.stderr
    rows = [line.split('|') for line in proc.stdout.splitlines()]
    results = [(r[0], r[2] == 'True', r[3]) for r in rows]
    assert [ok for _, ok, _ in results] == [False] * 7 + [True, True]
    reasons = [reason for _, _, reason in results]
    assert 'v_max_mps' in reasons[0]
    assert 'tau_s' in reasons[1]
    assert 'minimizer' in reasons[2]
    assert 'chord_step_s' in reasons[3]            # the combination: chord_step_s <= delta_s
    assert 'read-only' in reasons[4].lower() or 'read only' in reasons[4].lower()
    assert 'type' in reasons[5].lower()
    assert '3 finite numbers, got 2 elements' in reasons[6]
    assert alive


@pytest.mark.parametrize('content, needle', [
    ('guidance:\n  ros__parameters:\n    v_max_mps: 1.5\n    tau_horizon: 3.0\n',
     "unknown parameter(s) 'tau_horizon'"),
    ('guidance:\n  ros__parameters:\n    v_max_mps: fast\n', 'v_max_mps'),
    ('guidance:\n  ros__parameters:\n    target_position_m: [1.0, 2.0]\n',
     'target_position_m'),
])
def test_parameter_file_errors_name_the_key(tmp_path, content, needle):
    path = tmp_path / 'params.yaml'
    path.write_text(content)
    code, errors, stderr = config_errors('avo_ismc.ros.nodes.guidance_node', '--params-file',
                                         str(path))
    assert code == 2
    assert len(errors) == 1 and needle in errors[0], stderr


def _contiguous_odom(bag):
    stamps = sorted(t for t, _ in read_bag(bag)['/odom'])
    assert stamps == [k * STEP_NS for k in range(len(stamps))]
    return len(stamps)


def test_sigterm_stops_cleanly_with_a_readable_bag(orchestrate):
    run = orchestrate.start()
    wait_until_recording(run.out_dir, run.proc, Deadline(120), min_bytes=300_000)
    run.proc.send_signal(signal.SIGTERM)
    run.wait(timeout=60)
    assert run.code == 1, run.stderr
    assert 'interrupted: stopping the nodes' in run.stderr
    # the nodes stopped on their SIGINT, none needed SIGTERM or SIGKILL; then the bag was
    # read back
    assert 'did not stop on SIGINT' not in run.stderr, run.stderr
    assert 'run failed: interrupted' in run.stderr
    assert _contiguous_odom(run.bag) > 10
    assert not node_pids(run.out_dir)


def test_second_ctrl_c_kills_at_once(orchestrate):
    """
    A node that cannot stop (SIGSTOPped) would hold the orderly stop for the SIGINT and SIGTERM
    grace periods; a second Ctrl-C kills it at once, and the bag is still closed: it opens with
    its metadata.yaml, as ros2 bag info opens it.
    """
    run = orchestrate.start()
    err = LineReader(run.proc.stderr)
    deadline = Deadline(120)
    bag = wait_until_recording(run.out_dir, run.proc, deadline, min_bytes=300_000)
    stuck = node_pids(run.out_dir)['guidance_node']
    os.kill(stuck, signal.SIGSTOP)          # SIGINT and SIGTERM stay pending; SIGKILL does not
    run.proc.send_signal(signal.SIGINT)
    err.wait_for('interrupted: stopping the nodes', 30)
    run.proc.send_signal(signal.SIGINT)
    assert run.proc.wait(timeout=30) == 130, err.text()
    # killed, not stopped in order: the stuck node was sent SIGKILL at once
    assert 'run failed: killed by a second signal' in err.text()
    assert 'guidance did not stop on SIGINT' in err.text() and 'SIGKILL' in err.text()
    end = Deadline(10)
    while node_pids(run.out_dir) and not end.passed():
        time.sleep(0.1)
    assert not node_pids(run.out_dir), 'orphan node processes'
    assert (bag / 'metadata.yaml').is_file()
    meta = rosbag2_v9.check_bag(str(bag))
    assert meta['topics']['/odom']['message_count'] > 10
    assert read_run(str(bag)).recording.run['method'] == 'ismc'


@pytest.mark.parametrize('victim', ['plant_simulator_node', 'obstacle_publisher_node',
                                    'velocity_controller_node'])
def test_a_killed_child_ends_the_run_naming_it_with_every_message_up_to_the_failure(
        orchestrate, victim):
    run = orchestrate.start()
    wait_until_recording(run.out_dir, run.proc, Deadline(120), min_bytes=300_000)
    pid = node_pids(run.out_dir).get(victim)
    assert pid
    os.kill(pid, signal.SIGKILL)
    run.wait(timeout=60)
    assert run.code == 1
    name = victim[:-len('_node')]
    assert f'node /{name} died' in run.stderr
    bag = run.bag
    msgs = read_bag(bag)                         # rosbags reads it: metadata and summary
    n = _contiguous_odom(bag)
    assert n > 10
    # every step before the last recorded state has its command and its force
    for topic in ('/cmd_vel', '/wrench'):
        stamps = sorted(t for t, _ in msgs[topic])
        assert stamps[:n - 2] == [k * STEP_NS for k in range(n - 2)], topic
    assert not node_pids(run.out_dir)


@pytest.mark.slow
def test_guidance_takes_per_obstacle_odometry_in_lockstep(domain, nodes):
    """``obstacle_input: odometry``: one Odometry per obstacle and step, as a tracker sends."""
    params = ('--params-file', NODE_PARAMS)
    nodes.start('stepper', 'lockstep_stepper_node', *params, '-p', 't_final_s:=1.0', '-p',
                'autostart:=false')
    nodes.start('plant', 'plant_simulator_node', *params)
    nodes.start('obstacles', 'obstacle_publisher_node', *params, '-p',
                'odometry_period_s:=0.01', '-p', 'odometry_max_rate_hz:=1e6')
    nodes.start('guidance', 'guidance_node', *params, '-p', 'obstacle_input:=odometry')
    nodes.start('controller', 'velocity_controller_node', *params)
    # step 0 once the watcher hears every topic: nothing is published before it listens
    watch = subprocess.run([sys.executable, os.path.join(REPO, 'test', 'topic_watch.py'),
                            '60', '--start', '--until-finished'], env=domain.env(),
                           capture_output=True, text=True, timeout=120)
    events = [json.loads(line) for line in watch.stdout.splitlines() if line.startswith('{')]
    assert {'started': True} in events, watch.stdout + watch.stderr
    status = [e for e in events if e.get('topic') == 'guidance/status']
    # every step of 1 s; none at the final state, which has no /clock and so no obstacles
    assert len(status) == 100
    assert all(e['values']['n_obstacles'] == '45' and e['message'] == 'admissible'
               for e in status)


@pytest.mark.realtime
def test_a_replayed_old_command_is_stale_by_its_stamp(domain, nodes):
    """
    Commands are transient-local: a publisher's last commands reach a subscriber that matches
    later, a restarted controller among them. Their stamps are old, so the controller must
    hold position, not track them, however recently they arrived. A fresh command is tracked.
    """
    from geometry_msgs.msg import AccelStamped, TwistStamped, WrenchStamped
    from nav_msgs.msg import Odometry
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    import rclpy
    import messages
    from avo_ismc.ros.nodes.common import qos_profile
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain.domain_id)
    node = Node('replayer', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    forces = []
    try:
        clock = node.get_clock()
        odom = node.create_publisher(Odometry, 'odom', qos_profile('state'))
        node.create_subscription(WrenchStamped, 'wrench', lambda m: forces.append(
            (time.monotonic(), m.wrench.force.x)), qos_profile('command'))
        nodes.start('controller', 'velocity_controller_node', '-p', 'mode:=realtime', '-p',
                    'use_sim_time:=false')
        deadline = Deadline(60)

        def spin_for(seconds):
            # fresh odometry at 50 Hz; every wrench taken as it comes (one callback per spin)
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                odom.publish(messages.odometry(clock.now().nanoseconds, (0, 0, 5), (0, 0, 0)))
                tick = time.monotonic() + 0.02
                while time.monotonic() < tick:
                    executor.spin_once(timeout_sec=0.002)

        while len(forces) < 10 and not deadline.passed():
            spin_for(0.05)              # the controller runs, on fresh odometry, no command
        assert len(forces) >= 10, 'the controller did not start'
        # a command publisher whose history holds a command stamped 1.5 s ago: tracking it
        # would push along +x
        cmd_vel = node.create_publisher(TwistStamped, 'cmd_vel', qos_profile('command'))
        cmd_accel = node.create_publisher(AccelStamped, 'cmd_accel', qos_profile('command'))
        t_old = clock.now().nanoseconds - 1_500_000_000
        cmd_vel.publish(messages.twist_stamped(t_old, (1.0, 0.0, 0.0)))
        cmd_accel.publish(messages.accel_stamped(t_old, (0.0, 0.0, 0.0)))
        replayed_from = time.monotonic()
        while not cmd_vel.get_subscription_count() and not deadline.passed():
            spin_for(0.05)
        # the replayed command reached the controller (reliable: it acknowledged it) ...
        assert cmd_vel.wait_for_all_acked(Duration(seconds=5))

        def since(t0):
            return [x for t, x in forces if t >= t0]
        acked = time.monotonic()
        while len(since(acked)) < 50 and not deadline.passed():
            spin_for(0.05)
        held = since(replayed_from)
        # ... and was judged stale: the 50 wrenches after it arrived hold position, no force
        # along x
        assert len(since(acked)) >= 50 and all(x == 0.0 for x in held), held[:20]
        fresh_from = time.monotonic()
        cmd_vel.publish(messages.twist_stamped(clock.now().nanoseconds, (1.0, 0.0, 0.0)))
        cmd_accel.publish(messages.accel_stamped(clock.now().nanoseconds, (0.0, 0.0, 0.0)))
        while (not any(x == pytest.approx(1.0) for x in since(fresh_from))
               and not deadline.passed()):
            spin_for(0.05)
        tracked = since(fresh_from)
        assert any(x == pytest.approx(1.0) for x in tracked), tracked[:20]
    finally:
        executor.shutdown(timeout_sec=0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _status_values(msg):
    return {kv.key: kv.value for kv in msg.status[0].values}


def _stamp_ns(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _realtime_node(nodes, module, *params):
    """Start node ``module`` in realtime on wall time; return its process."""
    nodes.start(module, module, '-p', 'mode:=realtime', '-p', 'use_sim_time:=false', *params)
    return nodes.procs[module]


@pytest.mark.realtime
def test_realtime_guidance_stops_safely_when_odometry_goes_stale(observer, nodes):
    """Obstacles stay fresh, odometry stops: a safe stop naming odom, the command to zero."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud2
    import messages
    from avo_ismc.ros.nodes.common import qos_profile
    obs = observer
    odom = obs.node.create_publisher(Odometry, 'odom', qos_profile('state'))
    cloud = obs.node.create_publisher(PointCloud2, 'obstacles/cloud', qos_profile('state'))
    obs.listen('guidance/status', DiagnosticArray, qos_profile('status'))
    obs.listen('cmd_vel', TwistStamped, qos_profile('command'))
    feed = {'odom': True}

    def publish():
        now = obs.now_ns()
        cloud.publish(messages.obstacle_cloud(now, [0], [[50.0, 50.0, 50.0]],
                                              [[0.0, 0.0, 0.0]], [0.5]))
        if feed['odom']:
            odom.publish(messages.odometry(now, (0, 0, 5), (1.0, 0, 0)))
    obs.every(0.02, publish)
    node = _realtime_node(nodes, 'guidance_node')

    def statuses():
        return [_status_values(m) | {'message': m.status[0].message}
                for m in obs.since('guidance/status', 0)]
    obs.wait_for(lambda: sum(s['stale_inputs'] == '' for s in statuses()) >= 20, 60,
                 '20 decisions on fresh inputs')
    feed['odom'] = False
    stopped = time.monotonic()
    # input_timeout_s 0.5 s: then every decision is a safe stop that names the odometry
    obs.wait_for(lambda: any('odom' in s['stale_inputs'] for s in
                             (_status_values(m) for m in obs.since('guidance/status',
                                                                   stopped))),
                 10, 'a safe stop on stale odometry')
    first = next(t for t, m in obs.log['guidance/status']
                 if t >= stopped and 'odom' in _status_values(m)['stale_inputs'])
    obs.wait_for(lambda: any(abs(m.twist.linear.x) < 0.02
                             for m in obs.since('cmd_vel', first + 1.0)),
                 10, 'the command to fall to zero through the filter')
    later = [(_status_values(m), m.status[0].message)
             for m in obs.since('guidance/status', first)]
    assert later and all('odom' in v['stale_inputs'] and text.startswith('safe stop')
                         for v, text in later)
    assert node.poll() is None


@pytest.mark.realtime
def test_realtime_controller_gives_the_hover_thrust_when_odometry_goes_stale(observer, nodes):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import AccelStamped, TwistStamped, WrenchStamped
    from nav_msgs.msg import Odometry
    import messages
    from avo_ismc.ros.nodes.common import qos_profile
    obs = observer
    odom = obs.node.create_publisher(Odometry, 'odom', qos_profile('state'))
    cmd_vel = obs.node.create_publisher(TwistStamped, 'cmd_vel', qos_profile('command'))
    cmd_accel = obs.node.create_publisher(AccelStamped, 'cmd_accel', qos_profile('command'))
    obs.listen('wrench', WrenchStamped, qos_profile('command'))
    obs.listen('controller/status', DiagnosticArray, qos_profile('status'))
    feed = {'odom': True}

    def publish():
        now = obs.now_ns()
        cmd_vel.publish(messages.twist_stamped(now, (0.5, 0, 0)))
        cmd_accel.publish(messages.accel_stamped(now, (0, 0, 0)))
        if feed['odom']:
            odom.publish(messages.odometry(now, (0, 0, 5), (0, 0, 0)))
    obs.every(0.02, publish)
    node = _realtime_node(nodes, 'velocity_controller_node')
    obs.wait_for(lambda: sum(_status_values(m)['odom_stale'] == 'false'
                             for m in obs.since('controller/status', 0)) >= 20, 60,
                 '20 forces on fresh odometry')
    # Judge the forces whose status (same stamp) says both inputs were fresh: on a loaded host
    # the feed itself may stall past command_timeout_s, and then the hover thrust is right.
    both_fresh = {_stamp_ns(m) for _, m in obs.log['controller/status']
                  if _status_values(m)['odom_stale'] == 'false'
                  and _status_values(m)['command_stale'] == 'false'}
    fresh = [m.wrench.force.x for _, m in obs.log['wrench'] if _stamp_ns(m) in both_fresh][-5:]
    assert len(fresh) == 5 and all(x == pytest.approx(1.0) for x in fresh)   # -K sign(v - vbar)
    feed['odom'] = False
    stopped = time.monotonic()
    obs.wait_for(lambda: any(_status_values(m)['odom_stale'] == 'true'
                             for m in obs.since('controller/status', stopped)), 10,
                 'a force on stale odometry')
    first = next(t for t, m in obs.log['controller/status']
                 if t >= stopped and _status_values(m)['odom_stale'] == 'true')
    obs.wait_for(lambda: len(obs.since('wrench', first)) >= 20, 10, '20 forces since')
    hover = [m.wrench.force for m in obs.since('wrench', first)]
    assert all((f.x, f.y, f.z) == (0.0, 0.0, pytest.approx(9.81)) for f in hover)
    assert node.poll() is None


@pytest.mark.realtime
@pytest.mark.parametrize('loss, slope_after', [('hover', 0.0), ('zero', -9.81)])
def test_realtime_plant_failsafe_once_the_wrench_goes_stale(observer, nodes, loss, slope_after):
    """
    A wrench 1 N above the hover thrust climbs at 1 m/s^2; once it is stale the plant applies
    its command_loss force: hover (the default), and vz holds; zero, and it falls at g.
    """
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    import messages
    from avo_ismc.ros.nodes.common import qos_profile
    obs = observer
    wrench = obs.node.create_publisher(WrenchStamped, 'wrench', qos_profile('command'))
    obs.listen('odom', Odometry, qos_profile('state'))
    feed = {'wrench': True}

    def publish():
        if feed['wrench']:
            wrench.publish(messages.wrench_stamped(obs.now_ns(), (0.0, 0.0, 10.81)))
    obs.every(0.02, publish)
    # a timeout well above this host's stalls (100-180 ms seen, CI failed once on a 60 ms
    # fall at the default 0.1 s): the climb must not see a gap in its own feed
    extra = () if loss == 'hover' else ('-p', 'command_loss:=zero')     # hover: the default
    node = _realtime_node(nodes, 'plant_simulator_node', '-p', 'disturbance_kind:=none',
                          '-p', 'command_timeout_s:=0.5', *extra)
    obs.wait_for(lambda: len(obs.since('odom', 0)) >= 100, 60, '1 s of odometry')

    def stamps_and_vz(msgs):
        return (np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs]),
                np.array([m.twist.twist.linear.z for m in msgs]))
    t, vz = stamps_and_vz([m for m in obs.since('odom', 0) if m.twist.twist.linear.z > 0][-30:])
    assert np.polyfit(t, vz, 1)[0] == pytest.approx(1.0, rel=0.02)      # the wrench climbs
    feed['wrench'] = False
    stopped = time.monotonic()
    obs.wait_for(lambda: len(obs.since('odom', stopped)) >= 120, 10, 'odometry after it')
    t, vz = stamps_and_vz(obs.since('odom', stopped))
    # command_timeout_s 0.5 s by the stamps, then the failsafe force; the last 0.4 s of stamps
    after = t > t[-1] - 0.4
    assert t[-1] - t[0] > 1.0
    assert np.polyfit(t[after], vz[after], 1)[0] == pytest.approx(slope_after, abs=0.1)
    assert node.poll() is None


def _bad_message(type_name):
    """Return ``(message, why)``: a message of ``type_name`` that every check of it refuses."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import (AccelStamped, PoseStamped, TwistStamped, WrenchStamped)
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import MultiDOFJointState, PointCloud2
    from visualization_msgs.msg import MarkerArray
    nan = math.nan
    if type_name == 'nav_msgs/msg/Odometry':
        msg = Odometry()
        msg.header.frame_id, msg.pose.pose.position.x = 'world', nan
        return msg, 'a NaN position'
    if type_name in ('geometry_msgs/msg/TwistStamped', 'geometry_msgs/msg/AccelStamped',
                     'geometry_msgs/msg/WrenchStamped', 'geometry_msgs/msg/PoseStamped'):
        cls = {'TwistStamped': TwistStamped, 'AccelStamped': AccelStamped,
               'WrenchStamped': WrenchStamped, 'PoseStamped': PoseStamped}[
                   type_name.rsplit('/', 1)[1]]
        msg = cls()
        msg.header.frame_id = 'world'
        part = {'TwistStamped': lambda m: m.twist.linear, 'AccelStamped': lambda m: m.accel.linear,
                'WrenchStamped': lambda m: m.wrench.force,
                'PoseStamped': lambda m: m.pose.position}[cls.__name__](msg)
        part.x = nan
        return msg, 'a NaN vector'
    if type_name == 'sensor_msgs/msg/PointCloud2':
        msg = PointCloud2()                 # points, but no fields to read them by
        msg.header.frame_id = 'world'
        msg.height, msg.width, msg.point_step, msg.row_step = 1, 2, 8, 16
        msg.data = bytes(16)
        return msg, 'points without fields'
    if type_name == 'sensor_msgs/msg/MultiDOFJointState':
        msg = MultiDOFJointState()
        msg.header.frame_id, msg.joint_names = 'world', ['obs_00']   # no transform for it
        return msg, 'a name without a transform'
    if type_name == 'visualization_msgs/msg/MarkerArray':
        return MarkerArray(), 'no marker'
    if type_name == 'rosgraph_msgs/msg/Clock':
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = 3, 1_500_000_001
        return msg, 'nanoseconds beyond a second'
    if type_name == 'diagnostic_msgs/msg/DiagnosticArray':
        return DiagnosticArray(), 'no status'
    raise AssertionError(f'no bad message for {type_name}: a new input type needs one')


@pytest.mark.slow
def test_every_subscription_of_every_node_refuses_a_bad_message_and_names_a_wrong_type(
        observer, nodes, domain, tmp_path):
    """
    Every node, in every input mode, idle: the lockstep plant (its wrench, and the stepper's
    /clock), the obstacle publisher (realtime with start_with_plant, and lockstep), the
    guidance (cloud in a fleet with peers, states, odometry), the controller and the lockstep
    stepper (a fleet's odometries, the recorder's progress). Their subscriptions are taken from
    the
    graph, so none is left out: each gets a message of its type that its check refuses, and a
    publisher of another type (std_msgs/String) on the same topic. Each node counts the
    rejection under that topic and the other type's publisher on /diagnostics, and keeps
    running (the fixture checks that each exits 0 at the end).
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    from avo_ismc.core.generators import antipodal
    from avo_ismc.core.scenario import save_scenario
    from avo_ismc.ros.nodes.common import message_class
    from ros_helpers import Observer
    fleet = tmp_path / 'swap3.yaml'
    save_scenario(antipodal(3, 4.0), str(fleet))
    from avo_ismc.ros.wire.node_config import CONTROLLER, GUIDANCE, OBSTACLES, PLANT, STEPPER
    started = {             # (module, node name, namespace, arguments)
        'plant': ('plant_simulator_node', PLANT, '/', (
            '-p', 'mode:=lockstep', '-p', 'autostart:=false')),
        'obstacles': ('obstacle_publisher_node', OBSTACLES, '/', ('-p', 'start_with_plant:=true')),
        'obstacles_lockstep': ('obstacle_publisher_node', OBSTACLES, '/ls',
                               ('-p', 'mode:=lockstep')),
        'guidance_fleet': ('guidance_node', GUIDANCE, '/v00', ('-p', f'fleet_file:={fleet}')),
        'guidance_states': ('guidance_node', GUIDANCE, '/gs', ('-p', 'obstacle_input:=states')),
        'guidance_odometry': ('guidance_node', GUIDANCE, '/go',
                              ('-p', 'obstacle_input:=odometry')),
        'controller': ('velocity_controller_node', CONTROLLER, '/', ()),
        'stepper': ('lockstep_stepper_node', STEPPER, '/', (
            '-p', f'scenario_file:={fleet}', '-p', 'autostart:=false', '-p',
            'recorder_window_steps:=20')),
    }
    for key, (module, _name, ns, args) in started.items():
        nodes.start(key, module, '-r', f'__ns:={ns}', *args)
    obs = observer
    latest = {}

    def on_diagnostics(msg):
        for status in msg.status:
            latest[(status.hardware_id, status.name)] = status
    obs.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
    # each node's subscriptions, as the graph gives them (rclpy's own left aside); discovery
    # brings them in one by one: until the inputs this must cover are all there, and then a
    # second more
    subscriptions = {}

    def graph():
        for key, (_module, name, ns, _args) in started.items():
            subscriptions[key] = {
                topic: types[0] for topic, types in
                obs.node.get_subscriber_names_and_types_by_node(name, ns)
                if topic != '/parameter_events'}
        return {t: ty for subs in subscriptions.values() for t, ty in subs.items()}
    covered = {'/v00/odom', '/v00/goal_pose', '/v01/peer_state', '/v02/peer_state',
               '/gs/obstacles/states', '/gs/obstacles/markers', '/go/obstacles/odom',
               '/plant/status', '/clock', '/wrench', '/cmd_vel', '/cmd_accel',
               '/recorder/progress', '/v01/odom', '/v00/obstacles/cloud'}

    def complete():
        try:
            return covered <= set(graph())
        except Exception:              # a node not discovered yet
            return False
    try:
        obs.wait_for(complete, 60, 'the subscriptions to cover in the graph')
    except AssertionError:
        raise AssertionError(f'missing {sorted(covered - set(graph()))}; the graph: '
                             f'{subscriptions}') from None
    obs.spin(1.0)
    every = graph()
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = {t: obs.node.create_publisher(message_class(ty), t, qos) for t, ty in every.items()}
    bad = {t: _bad_message(ty) for t, ty in every.items()}
    # another program, another participant: a publisher of another type on every input topic
    other = Observer(domain, name='wrong_types')
    try:
        wrong = {t: other.node.create_publisher(String, t, qos) for t in every}

        def resolved(ns, topic):
            return topic if topic.startswith('/') else f'{ns.rstrip("/")}/{topic}'

        def counted(key):
            _module, name, ns, _args = started[key]
            status = latest.get((ns, f'{name}: inputs'))
            if status is None:
                return set(), set()
            values = {kv.key: kv.value for kv in status.values}
            rejected = {resolved(ns, k.split(' ')[1]) for k in values
                        if k.startswith('rejected ') and not k.startswith('rejected_')}
            other_type = {k.split(' ')[1] for k in values
                          if k.startswith('incompatible_type ')}
            return rejected, other_type

        def done():
            for t, pub in pubs.items():      # again, for a reader that matched late
                pub.publish(bad[t][0])
            for t, pub in wrong.items():
                pub.publish(String(data='not this topic\'s type'))
            return all(counted(k) == (set(subs), set(subs)) for k, subs in subscriptions.items())
        deadline = Deadline(60)
        while not done() and not deadline.passed():
            obs.spin(0.5)
            other.spin(0.05)
        missing = {k: (sorted(set(subs) - counted(k)[0]), sorted(set(subs) - counted(k)[1]))
                   for k, subs in subscriptions.items() if counted(k) != (set(subs), set(subs))}
        assert not missing, f'(not rejected, other type not named) per node: {missing}'
    finally:
        other.close()
    dead = [key for key in started if nodes.procs[key].poll() is not None]
    assert not dead, f'nodes died: {dead}'


@pytest.mark.slow
def test_hold_in_lockstep_brings_vbar_to_rest_and_release_flies_on(orchestrate):
    """
    ``~/hold`` during the paper's lockstep run, from a client of ours it is not: the held
    steps are safe stops whose vbar comes to rest (under 0.02 m/s) and stays there; once
    released the vehicle flies on and reaches the target.
    """
    import types
    from std_srvs.srv import SetBool
    from ros_helpers import Observer
    run = orchestrate.start()
    _first, domain_id = _domain_of(run)
    obs = Observer(types.SimpleNamespace(domain_id=int(domain_id)), name='pilot')
    try:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile
        seen = []
        obs.node.create_subscription(DiagnosticArray, '/guidance/status',
                                     lambda m: seen.append(m.status[0].message),
                                     QoSProfile(depth=100))
        client = obs.node.create_client(SetBool, '/guidance/hold')
        obs.wait_for(client.service_is_ready, 60, 'the ~/hold service')
        wait_until_recording(run.out_dir, run.proc, Deadline(120))
        for hold in (True, False):
            future = client.call_async(SetBool.Request(data=hold))
            obs.wait_for(future.done, 15, f'the answer to hold {hold}')
            assert future.result().success
            if hold:            # held for 200 steps (2 s of the run), counted as they come
                obs.wait_for(lambda: seen.count('safe stop: hold (~/hold)') >= 200, 120,
                             '200 held steps')
    finally:
        obs.close()
    run.wait(timeout=300)
    assert run.code == 0 and 'reached target        : yes' in run.stdout, run.stdout + run.stderr
    msgs = read_bag(run.bag, ['/guidance/status', '/cmd_vel'])
    held = sorted(t for t, m in msgs['/guidance/status']
                  if m.status[0].message == 'safe stop: hold (~/hold)')
    speed = {t: float(np.linalg.norm(_vec(m.twist.linear))) for t, m in msgs['/cmd_vel']}
    assert len(held) >= 200, len(held)          # every held step the pilot saw is recorded
    # contiguous steps, vbar at rest from 1 s into the hold (5 time constants) to its end
    assert np.all(np.diff(held) == STEP_NS)
    settled = [t for t in held if t >= held[0] + 1_000_000_000]
    assert settled and max(speed[t] for t in settled) < 0.02
    after = [speed[t] for t in speed if t > held[-1]]
    assert max(after) > 0.1


@pytest.mark.slow
def test_bad_messages_into_a_fleet_run_are_rejected_by_each_receiver_and_change_nothing(
        orchestrate, tmp_path):
    """
    The fault plan into one vehicle of a lockstep fleet (its own topics in ``/v00``) and the
    topics the fleet shares (the obstacles, ``/clock``, ``recorder/progress``): every node that
    subscribes to a topic rejects and counts each fault (the other vehicle's guidance the shared
    obstacles, both plants ``/clock``, the stepper ``/v00/odom`` and the recorder's progress),
    the run goes on to its end, and the bag reads back as the in-process fleet, to 1e-9 m.
    """
    from avo_ismc.core.generators import antipodal
    from avo_ismc.core.scenario import save_scenario
    from avo_ismc.core.simulation import run_reference
    scenario = antipodal(2, 4.0)
    path = tmp_path / 'swap2.yaml'
    save_scenario(scenario, str(path))
    run = orchestrate.start('--scenario', str(path))
    first, sent = _inject_faults(run, 'v00')
    assert run.code == 0, first + run.stdout + run.stderr
    assert sent == _fault_plan()
    logs = pathlib.Path(run.bag) / 'logs'
    # (log, the topic as that node names it) of every receiver of each fault topic
    receivers = {
        'odom': [('v00.guidance', 'odom'), ('v00.velocity_controller', 'odom'),
                 ('lockstep_stepper', '/v00/odom')],
        'obstacles/cloud': [('v00.guidance', 'obstacles/cloud'),
                            ('v01.guidance', 'obstacles/cloud')],
        'cmd_vel': [('v00.velocity_controller', 'cmd_vel')],
        'cmd_accel': [('v00.velocity_controller', 'cmd_accel')],
        'wrench': [('v00.plant_simulator', 'wrench')],
        '/clock': [('obstacle_publisher', '/clock'), ('v00.plant_simulator', '/clock'),
                   ('v01.plant_simulator', '/clock')],
        'recorder/progress': [('lockstep_stepper', 'recorder/progress')]}
    assert set(receivers) == set(sent)
    for topic, kinds in sent.items():
        for log, name in receivers[topic]:
            counted = _rejections(logs / f'{log}.log')
            for kind, n in kinds.items():
                assert counted.get((name, kind)) == n, (log, name, kind, counted)
    # the other vehicle's own inputs saw none of it
    assert not any(name.startswith(('odom', 'cmd_', 'wrench'))
                   for name, _ in _rejections(logs / 'v01.velocity_controller.log'))
    rec = read_run(run.bag)
    steps = rec.t_ns % STEP_NS == 0                     # not the injected odometry
    reference = run_reference(scenario, 'ismc')
    assert rec.ids == reference.ids and rec.r[steps].shape == reference.r.shape
    assert np.max(np.abs(rec.r[steps] - reference.r)) <= 1e-9
    rosbag2_v9.check_bag(run.bag)
