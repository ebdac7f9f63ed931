"""
A fleet in real time: the run's pieces without ROS (layers 1-2), and a run across hosts (3-4).

The run: three vehicles swap across a 4 m sphere, each ``vehicle_process`` on a network host of
its own (``--processes host``: network namespaces on one bridge), with every fault of the
orchestrator's ``--fault`` on the way: a link cut for 1 s, a process stopped for 0.5 s, and a
vehicle killed. Watched by a default-QoS subscriber on the ground station's host, read back by
rosbags (an independent reader) and by the package's reader.
"""

import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

from avo_ismc.bag.reader import read_run, read_run_metadata
from avo_ismc.bag.series import odom_rows, row_stamps, table_of
from avo_ismc.core.generators import antipodal
from avo_ismc.core.scenario import load_scenario, save_scenario
from avo_ismc.ros.orchestration import hosts
from avo_ismc.ros.orchestration.faults import Fault, FaultPlan, parse_fault
from avo_ismc.ros.orchestration.run_config import (CORE_BUDGET, fleet_load, node_parameters,
                                                   RunConfig)
from avo_ismc.ros.wire import interface
from avo_ismc.ros.wire.node_config import CONTROLLER, GUIDANCE, OBSTACLES, PLANT
from ros_helpers import REPO, repo_env, require_root
import rosbag2_v9

SWAP_RADIUS_M = 4.0
DT_NS = 10_000_000


# ----------------------------------------------------------------------------- faults
def test_faults_are_parsed_and_bad_ones_named():
    assert parse_fault('cut:uav2@3+1') == Fault('cut', 'uav2', 3.0, 1.0)
    assert parse_fault(' stop:v_1@0.5+0.25 ') == Fault('stop', 'v_1', 0.5, 0.25)
    assert parse_fault('kill:uav3@4') == Fault('kill', 'uav3', 4.0, 0.0)
    assert str(parse_fault('cut:uav2@3+1')) == 'cut:uav2@3+1'
    for text, words in (('cut:uav2', 'expected KIND:VEHICLE@AT'), ('melt:uav2@3+1', 'kind'),
                        ('cut:uav2@x+1', 'numbers'), ('stop:uav2@3', 'needs +FOR'),
                        ('kill:uav2@3+1', 'no +FOR'), ('cut:uav2@-1+1', '>= 0'),
                        ('cut:uav2@inf+1', 'finite')):
        with pytest.raises(ValueError, match=re.escape(words)):
            parse_fault(text)


def test_a_fault_plan_applies_each_action_at_its_time_and_undoes_what_is_left():
    signals, links = [], []
    plan = FaultPlan([parse_fault('stop:b@1+0.5'), parse_fault('cut:a@0.5+2'),
                      parse_fault('kill:c@1')],
                     lambda v, sig: signals.append((v, sig)),
                     lambda v, up: links.append((v, up)))
    assert plan.poll(0.4) == [] and not signals and not links
    assert [text for _, text in plan.poll(0.5)] == ['a: link cut']
    assert [text for _, text in plan.poll(1.2)] == ['b: stopped (SIGSTOP)', 'c: killed (SIGKILL)']
    # b was stopped 0.2 s late: it stays stopped for the 0.5 s asked, from when it was
    assert plan.poll(1.5) == [] and plan.poll(1.69) == []
    assert [text for _, text in plan.poll(1.7)] == ['b: continued (SIGCONT)']
    assert signals == [('b', signal.SIGSTOP), ('c', signal.SIGKILL), ('b', signal.SIGCONT)]
    plan.restore()          # the run ends at 1.8 s: the cut link comes up, nothing is pending
    assert links == [('a', False), ('a', True)]
    assert plan.poll(10.0) == [] and len(plan.events) == 4


def test_faults_that_do_not_fit_the_run_are_refused(tmp_path):
    scenario = antipodal(2, SWAP_RADIUS_M)
    with pytest.raises(ValueError, match='realtime run of several vehicles'):
        RunConfig('ismc', scenario, faults=(parse_fault('kill:v00@1'),))
    with pytest.raises(ValueError, match="no vehicle 'v07'"):
        RunConfig('ismc', scenario, realtime=True, faults=(parse_fault('kill:v07@1'),))
    with pytest.raises(ValueError, match='needs --processes host'):
        RunConfig('ismc', scenario, realtime=True, processes='vehicle',
                  faults=(parse_fault('cut:v00@1+1'),))
    RunConfig('ismc', scenario, realtime=True, processes='vehicle',
              faults=(parse_fault('stop:v00@1+1'),))


# ----------------------------------------------------------------------------- the layout
def test_a_realtime_fleet_has_no_stepper_and_no_clock_and_the_obstacles_follow_a_plant():
    ids = ['v00', 'v01', 'v02']
    graph = interface.run_graph(ids, realtime=True)
    names = {e.full_name for e in graph}
    assert '/clock' not in names and '/plant/status' not in names
    assert not any(interface.STEPPER in (e.publisher[1], *[s[1] for s in e.subscribers])
                   for e in graph)
    status = {e.full_name: e for e in graph if e.topic.key == 'plant_status'}
    assert set(status) == {f'/{v}/plant/status' for v in ids}
    assert (interface.ROOT, interface.OBSTACLES) in status['/v00/plant/status'].subscribers
    peers = {e.full_name: e.subscribers for e in graph if e.topic.key == 'peer_state'}
    assert sorted(peers['/v01/peer_state']) == [('/v00', 'guidance'), ('/v02', 'guidance')]
    # the lockstep graph keeps its stepper
    assert '/clock' in {e.full_name for e in interface.run_graph(ids)}


def test_realtime_fleet_parameters_run_every_plant_on_its_own_timer_from_its_start():
    config = RunConfig('ismc', antipodal(2, SWAP_RADIUS_M), realtime=True,
                       processes='vehicle')
    params = node_parameters(config, '/tmp/scenario.yaml')
    assert '/lockstep_stepper' not in params
    for vid in ('v00', 'v01'):
        plant = params[f'/{vid}/plant_simulator']
        assert plant['mode'] == 'realtime' and plant['autostart'] is False
        assert 'fleet_member' not in plant and plant['use_sim_time'] is False
        assert params[f'/{vid}/guidance']['fleet_file'] == '/tmp/scenario.yaml'
    assert params['/obstacle_publisher']['start_with_plant'] is True


def test_realtime_runs_keep_every_node_at_the_scenarios_step():
    """A scenario at 50 Hz (dt_s 0.02) is a run at 50 Hz: the plant's step sets every rate."""
    fleet = antipodal(2, SWAP_RADIUS_M)
    for scenario, rate in ((fleet, 100.0), (fleet.with_step(0.02), 50.0)):
        config = RunConfig('ismc', scenario, realtime=True, processes='vehicle', cores=2)
        params = node_parameters(config, '/tmp/scenario.yaml')
        rates = {name: values['rate_hz'] for name, values in params.items()
                 if 'rate_hz' in values}
        assert set(rates) == {'/obstacle_publisher'} | {
            f'/{v}/{n}' for v in ('v00', 'v01')
            for n in ('guidance', 'velocity_controller', 'plant_simulator')}
        assert set(rates.values()) == {rate}
        assert params['/v00/plant_simulator']['dt_s'] == pytest.approx(1.0 / rate)
    paper = load_scenario()
    assert paper.params.simulation.dt_s == 0.01
    for scenario, rate in ((paper, 100.0), (paper.with_step(0.02), 50.0)):
        single = node_parameters(RunConfig('ismc', scenario, realtime=True), '/tmp/paper.yaml')
        assert {single['/' + name]['rate_hz']
                for name in (OBSTACLES, GUIDANCE, CONTROLLER, PLANT)} == {rate}


@pytest.mark.parametrize('n,cores,rate', [(2, 2, 100.0), (3, 2, 50.0), (4, 2, 50.0),
                                          (5, 2, 100.0 / 3), (6, 2, 25.0), (8, 2, 100.0 / 6),
                                          (8, 4, 100.0 / 3), (4, 8, 100.0)])
def test_a_fleet_on_one_machine_shares_its_cores_out(n, cores, rate):
    """A fleet's nodes slow to 1 / (k dt) to fit the cores; the plant still integrates at dt."""
    assert fleet_load(n, rate) <= CORE_BUDGET * cores < fleet_load(n, 100.0) or rate == 100.0
    config = RunConfig('ismc', antipodal(n, SWAP_RADIUS_M), realtime=True, processes='host',
                       cores=cores)
    assert config.realtime_rate_hz == pytest.approx(rate)
    params = node_parameters(config, '/tmp/scenario.yaml')
    assert params['/v00/plant_simulator']['rate_hz'] == pytest.approx(rate)
    assert params['/v00/plant_simulator']['dt_s'] == 0.01
    assert params['/v00/guidance']['rate_hz'] == pytest.approx(rate)
    # the filter restarts beyond 3 bands of a controller acting once per period
    k, d, m = 1.0, 0.6, 1.0
    assert params['/v00/guidance']['tracking_tolerance_mps'] == pytest.approx(
        3 * (k + d) / m / rate)
    # --rate chooses; lockstep steps at dt whatever the cores
    chosen = RunConfig('ismc', antipodal(n, SWAP_RADIUS_M), realtime=True, processes='host',
                       cores=cores, rate_hz=100.0)
    assert chosen.realtime_rate_hz == 100.0
    lockstep = RunConfig('ismc', antipodal(n, SWAP_RADIUS_M), processes='vehicle', cores=cores)
    assert lockstep.realtime_rate_hz == 100.0
    assert node_parameters(lockstep, '/tmp/s.yaml')['/v00/guidance'][
        'tracking_tolerance_mps'] == 0.0


def test_the_start_line_says_how_the_rate_was_chosen_and_warns_past_the_budget():
    fleet = antipodal(4, SWAP_RADIUS_M)
    shared = RunConfig('ismc', fleet, realtime=True, processes='host', cores=2)
    assert shared.rate_description() == (
        'realtime at 50 Hz (1 / dt_s = 100 Hz shared among 4 vehicles on 2 cores; --rate to '
        'choose)')
    forced = RunConfig('ismc', fleet, realtime=True, processes='host', cores=2, rate_hz=100.0)
    warning = 'realtime at 100 Hz; WARNING: 4 vehicles at 100 Hz need about 2.6 cores'
    assert forced.rate_description().startswith(warning)
    assert RunConfig('ismc', fleet, processes='vehicle').rate_description() == 'lockstep'
    assert RunConfig('ismc', load_scenario(), realtime=True).rate_description() == \
        'realtime at 100 Hz'


def test_a_rate_beyond_the_step_or_in_lockstep_is_refused():
    fleet = antipodal(2, SWAP_RADIUS_M)
    with pytest.raises(ValueError, match='at most the scenario'):
        RunConfig('ismc', fleet, realtime=True, rate_hz=200.0)
    with pytest.raises(ValueError, match='must be > 0'):
        RunConfig('ismc', fleet, realtime=True, rate_hz=0.0)
    with pytest.raises(ValueError, match='lockstep steps at dt_s'):
        RunConfig('ismc', fleet, rate_hz=50.0)


# ----------------------------------------------------------------------------- the reader
def test_vehicles_on_timers_of_their_own_are_brought_to_common_rows():
    # a at k dt, b 3 ms later, both at constant velocity: exact at every row
    va, vb = np.array([1.0, 0.0, 0.0]), np.array([0.0, -2.0, 0.5])
    a = {k * DT_NS: (tuple(va * k * 0.01), tuple(va)) for k in range(50)}
    b = {k * DT_NS + 3_000_000: (tuple(vb * (k * 0.01 + 0.003)), tuple(vb)) for k in range(40)
         if not 10 <= k < 15}          # b's plant caught up after a stall: 5 steps unpublished
    t = row_stamps([table_of(a, 6), table_of(b, 6)])
    # the rows: a's stamps (heard longest), from when both are heard
    assert t[0] == DT_NS and t[-1] == 49 * DT_NS and len(t) == 49
    pos, vel = odom_rows(t, table_of(b, 6), DT_NS)
    heard = t <= 39 * DT_NS + 3_000_000 + 2 * DT_NS
    # interpolated across the stall, moved on for two periods after the last
    assert np.allclose(pos[heard], vb * (t[heard, None] * 1e-9), atol=1e-12)
    # b is silent after its last odometry: held there, not flown on
    last = np.array(b[39 * DT_NS + 3_000_000][0])
    assert np.allclose(pos[~heard], last) and (~heard).sum() == 8
    assert np.allclose(vel, vb)
    # a vehicle's own stamps give its own odometry, unchanged
    pos_a, _ = odom_rows(t, table_of(a, 6), DT_NS)
    assert np.array_equal(pos_a, np.array([a[s][0] for s in t]))
    assert len(row_stamps([table_of(a, 6), table_of({}, 6)])) == 0
    # accelerating: interpolation between the two around a row, not the velocity of the first
    c = {0: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 2 * DT_NS: ((0.0, 0.0, 1.0), (0.0, 0.0, 2.0))}
    pos_c, vel_c = odom_rows(np.array([DT_NS]), table_of(c, 6), DT_NS)
    assert np.allclose(pos_c, [[0, 0, 0.5]]) and np.allclose(vel_c, [[0, 0, 1.0]])


# ----------------------------------------------------------------------------- hosts
def test_without_root_the_host_layout_says_what_it_needs(monkeypatch):
    monkeypatch.setattr(os, 'geteuid', lambda: 1000)
    with pytest.raises(hosts.HostError, match='needs root.*--processes vehicle'):
        hosts.require_root()


def test_namespaces_of_a_dead_run_are_removed_and_those_of_a_live_one_kept():
    require_root('network namespaces need root')
    dead = subprocess.Popen(['true'])
    dead.wait()
    gone = f'{hosts.PREFIX}-{dead.pid}-{hosts.GROUND}'
    kept = f'{hosts.PREFIX}-{os.getpid()}-test'
    try:
        for name in (gone, kept):
            subprocess.run(['ip', 'netns', 'add', name], check=True)
        assert gone in hosts.remove_stale()
        assert gone not in hosts.namespaces() and kept in hosts.namespaces()
    finally:
        for name in (gone, kept):
            subprocess.run(['ip', 'netns', 'del', name], capture_output=True)


# ----------------------------------------------------------------------------- a run
@pytest.fixture(scope='module')
def fault_run(module_runs, tmp_path_factory):
    require_root('the host layout needs root')
    path = tmp_path_factory.mktemp('scenario') / 'antipodal_3.yaml'
    save_scenario(antipodal(3, SWAP_RADIUS_M), str(path))
    before = set(hosts.namespaces())
    run = module_runs.start('--scenario', str(path), '--realtime', '--processes', 'host',
                            '--time-limit', '40', '--fault', 'cut:v01@2+1',
                            '--fault', 'stop:v02@3+0.5', '--fault', 'kill:v00@6')
    # a client of ours it is not: ros2 topic echo's QoS, on the ground station's host, as the
    # start line tells a user to watch the run
    head = []
    while not head or 'watch it' not in head[-1]:
        head.append(run.proc.stdout.readline())
        assert head[-1], ''.join(head)
    ground = re.search(r'ip netns exec (\S+) ', head[-1]).group(1)
    domain = re.search(r'ROS_DOMAIN_ID=(\d+)', head[-1]).group(1)
    probe = subprocess.run(
        ['ip', 'netns', 'exec', ground, sys.executable, os.path.join(REPO, 'test',
                                                                     'echo_probe.py'), '30',
         '/v01/peer_state:sensor_msgs/msg/PointCloud2', '/v02/odom:nav_msgs/msg/Odometry'],
        env=repo_env(ROS_DOMAIN_ID=domain, **hosts.environment()), capture_output=True,
        text=True, timeout=90)
    run.wait(timeout=300)
    run.stdout = ''.join(head) + run.stdout
    return run, before, probe


@pytest.mark.slow
@pytest.mark.realtime
def test_a_fleet_across_hosts_survives_a_cut_link_a_stopped_and_a_killed_vehicle(
        fault_run, bag_messages):
    run, before, probe = fault_run
    # the ground station's default-QoS subscriber got the vehicles' topics across the bridge
    got = {line.split()[0]: int(line.split()[1]) for line in probe.stdout.splitlines()}
    assert got.get('/v01/peer_state', 0) > 0 and got.get('/v02/odom', 0) > 0, (
        probe.stdout + probe.stderr)
    # the lost vehicle fails the run, named; the others fly on to their targets
    assert run.code == 1, run.stderr
    assert 'run failed: lost v00 (node /v00 died (exit code -9))' in run.stderr
    for text in ('v01: link cut', 'v01: link restored', 'v02: stopped (SIGSTOP)',
                 'v02: continued (SIGCONT)', 'v00: killed (SIGKILL)'):
        assert text in run.stdout, run.stdout
    assert 'not arrived: v00;' in run.stdout
    # every namespace of the run is gone
    assert not [n for n in set(hosts.namespaces()) - before if n.startswith(hosts.PREFIX)]
    bag = run.bag
    rec = read_run(bag)
    assert rec.ids == ('v00', 'v01', 'v02')
    gaps = np.linalg.norm(rec.r[:, :, None] - rec.r[:, None, :], axis=-1)
    pairs = np.triu_indices(3, 1)
    clearance = gaps[:, pairs[0], pairs[1]] - (rec.radius[pairs[0]] + rec.radius[pairs[1]])
    assert clearance.min() > 0, clearance.min()
    target = np.array([v.target_position_m for v in load_scenario(
        os.path.join(bag, 'scenario.yaml')).vehicles])
    arrived = (np.linalg.norm(rec.r - target[None], axis=-1)
               <= rec.scenario.params.simulation.target_tolerance_m).any(axis=0)
    # the cut and the stopped vehicle fly on to their targets
    assert arrived.tolist() == [False, True, True]
    # the others keep flying: heard to the end of the run, the killed one not after its death
    read = [f'/{v}/{name}' for v in rec.ids
            for name in ('odom', 'peer_state', 'guidance/status')]
    by_topic = bag_messages(bag, read)
    last = {v: max(t for t, _ in by_topic[f'/{v}/odom']) for v in rec.ids}
    end = max(last.values())
    assert end - last['v01'] < 0.5e9 and end - last['v02'] < 0.5e9
    assert end - last['v00'] > 5e9
    # the faults are in the bag, and the bag is whole: rosbags reads it, ros2 bag info opens it
    assert read_run_metadata(bag)['mode'] == 'realtime'
    events = rec.recording.faults['events']
    # each vehicle's in its order, each lasting as long as asked from when it was applied (a
    # loaded host may apply one late, and then the cut's end and the stop may swap)
    by_vehicle = {}
    for t, text in events:
        by_vehicle.setdefault(text.split(':')[0], []).append((t, text.split(': ', 1)[1]))
    assert [[what for _, what in by_vehicle[v]] for v in ('v01', 'v02', 'v00')] == [
        ['link cut', 'link restored'], ['stopped (SIGSTOP)', 'continued (SIGCONT)'],
        ['killed (SIGKILL)']]
    assert by_vehicle['v01'][1][0] - by_vehicle['v01'][0][0] >= 1.0
    assert by_vehicle['v02'][1][0] - by_vehicle['v02'][0][0] >= 0.5
    assert list(rec.recording.faults['lost']) == ['v00']
    for vid in ('v00', 'v01', 'v02'):
        assert by_topic[f'/{vid}/peer_state'] and by_topic[f'/{vid}/guidance/status']
    assert rosbag2_v9.check_bag(bag)['topics']['/v01/odom']['message_count'] == len(
        by_topic['/v01/odom'])
    # v02's peers saw v01 go stale while its link was down, and named it
    stale = [{kv.key: kv.value for kv in m.status[0].values}.get('peers_stale', '')
             for _, m in by_topic['/v02/guidance/status']]
    assert any('v01' in s for s in stale)


def test_every_process_of_a_host_run_drops_a_udp_send_that_would_block():
    import xml.etree.ElementTree as ET
    env = hosts.environment()
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == env['FASTDDS_DEFAULT_PROFILES_FILE']
    ns = {'d': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ET.parse(env['FASTRTPS_DEFAULT_PROFILES_FILE']).getroot()
    transport = root.find('.//d:transport_descriptor', ns)
    assert transport.find('d:type', ns).text == 'UDPv4'
    assert transport.find('d:non_blocking_send', ns).text == 'true'
    participant = root.find('.//d:participant', ns)
    assert participant.get('is_default_profile') == 'true'
    assert participant.find('.//d:useBuiltinTransports', ns).text == 'false'
    assert participant.find('.//d:userTransports/d:transport_id', ns).text == \
        transport.find('d:transport_id', ns).text


@pytest.mark.slow
@pytest.mark.realtime
def test_a_stopped_vehicle_process_in_the_vehicle_layout_flies_on_after_it_continues(
        orchestrate, tmp_path, bag_messages):
    """
    ``--fault stop`` without network hosts (no root needed): v02's process is stopped for
    0.5 s at 3 s and continued. Its peers avoid it as a stale peer meanwhile and name it;
    every vehicle arrives, no pair touches, and the fault is in the bag.
    """
    path = tmp_path / 'antipodal_3.yaml'
    save_scenario(antipodal(3, SWAP_RADIUS_M), str(path))
    run = orchestrate.run('--scenario', str(path), '--realtime', '--processes', 'vehicle',
                          '--time-limit', '40', '--fault', 'stop:v02@3+0.5', timeout=300)
    assert run.code == 0, run.stdout + run.stderr
    for text in ('v02: stopped (SIGSTOP)', 'v02: continued (SIGCONT)'):
        assert text in run.stdout, run.stdout
    rec = read_run(run.bag)
    gaps = np.linalg.norm(rec.r[:, :, None] - rec.r[:, None, :], axis=-1)
    pairs = np.triu_indices(3, 1)
    clearance = gaps[:, pairs[0], pairs[1]] - (rec.radius[pairs[0]] + rec.radius[pairs[1]])
    assert clearance.min() > 0, clearance.min()
    target = np.array([v.target_position_m for v in rec.scenario.vehicles])
    arrived = (np.linalg.norm(rec.r - target[None], axis=-1)
               <= rec.scenario.params.simulation.target_tolerance_m).any(axis=0)
    assert arrived.all(), arrived
    events = [text for _t, text in rec.recording.faults['events']]
    assert events == ['v02: stopped (SIGSTOP)', 'v02: continued (SIGCONT)'], events
    # while v02 was stopped its peers heard nothing from it: stale, named in their status
    by_topic = bag_messages(run.bag, ['/v00/guidance/status', '/v01/guidance/status'])
    for vid in ('v00', 'v01'):
        stale = [{kv.key: kv.value for kv in m.status[0].values}.get('peers_stale', '')
                 for _, m in by_topic[f'/{vid}/guidance/status']]
        assert any('v02' in s for s in stale), vid
