"""
Layer 1 of the orchestration: a :class:`Run`'s phases driven without DDS or processes.

The children come from an injected spawner (stand-ins that live until signalled or killed by
the test), the recorder and the executor are stand-ins too: what is tested is the run's own
logic, which processes a layout starts, how a lost vehicle is told from a failed run, and when
the run phase ends.
"""

import io
import signal
import types

import pytest

from avo_ismc.core.generators import antipodal
from avo_ismc.ros.orchestration.hosts import SameHost
from avo_ismc.ros.orchestration.run import Run
from avo_ismc.ros.orchestration.run_config import RunConfig
from avo_ismc.ros.orchestration.supervisor import Interrupts, RunError


class StandInChild:
    """A child process that is alive until it is signalled or the test ends it."""

    def __init__(self, name, cmd, env, log_path, enter):
        self.name, self.cmd, self.env, self.log_path, self.enter = name, cmd, env, log_path, enter
        self.proc = types.SimpleNamespace(returncode=None, wait=lambda timeout: None)
        self.stopped_by = None
        self.signals = []

    def alive(self):
        return self.proc.returncode is None

    def signal(self, sig):
        self.signals.append(sig)
        self.proc.returncode = -int(sig)

    def tail(self, n=15):
        return '(its last output)'

    def cpu_seconds(self):
        return 0.0

    def close(self):
        pass


class StandInRecorder:
    """What the run phase asks of a recorder; ``finish()`` ends the run as the plants do."""

    def __init__(self):
        self.lost, self.final_ns, self.last_message_s = [], None, 0.0

    def lose(self, finisher):
        self.lost.append(finisher)

    def finish(self):
        self.final_ns = 1

    def done(self):
        return self.final_ns is not None

    def seconds_since_message(self):
        return 0.0


class StandInExecutor:
    """Spins by calling ``on_spin`` (the test's way of letting time pass)."""

    def __init__(self, on_spin):
        self.on_spin, self.spins = on_spin, 0

    def spin_until_future_complete(self, _future, timeout_sec):
        self.spins += 1
        self.on_spin(self.spins)


def _run(tmp_path, **config):
    scenario = antipodal(3, 4.0)
    config = RunConfig(method='ismc', scenario=scenario, output_dir=str(tmp_path), **config)
    run = Run(config, Interrupts(), out=io.StringIO(), err=io.StringIO(), spawn=StandInChild)
    run._children_phase(str(tmp_path / 'bag'), '/tmp/params.yaml')
    return run


def test_the_children_phase_starts_the_layouts_processes_on_this_host(tmp_path):
    run = _run(tmp_path, realtime=True, processes='vehicle')
    assert isinstance(run.hosts, SameHost) and not run.hosts.separate
    names = [c.name for c in run.children]
    assert names == ['/obstacle_publisher', '/v00', '/v01', '/v02']
    for child in run.children[1:]:
        vid = child.name[1:]
        assert child.cmd[1:4] == ['-m', 'avo_ismc.ros.nodes.vehicle_process', vid]
        assert child.cmd[child.cmd.index('--params-file') + 1] == '/tmp/params.yaml'
        assert child.enter is None          # no host of its own to enter
        assert child.log_path.endswith(f'logs/{vid}.log')
    # lockstep: the stepper too, and every vehicle's three nodes in processes of their own
    lockstep = _run(tmp_path / 'lockstep')
    assert [c.name for c in lockstep.children] == (
        ['/obstacle_publisher', '/lockstep_stepper']
        + [f'/v0{i}/{n}' for i in range(3)
           for n in ('plant_simulator', 'guidance', 'velocity_controller')])


def test_one_vehicle_is_a_fleet_of_one_in_the_root_namespace_with_the_stepper(tmp_path):
    from avo_ismc.core.scenario import load_scenario
    config = RunConfig(method='ismc', scenario=load_scenario(), output_dir=str(tmp_path))
    run = Run(config, Interrupts(), out=io.StringIO(), err=io.StringIO(), spawn=StandInChild)
    run._children_phase(str(tmp_path / 'bag'), '/tmp/params.yaml')
    names = [c.name for c in run.children]
    assert names == ['/obstacle_publisher', '/lockstep_stepper', '/plant_simulator',
                     '/guidance', '/velocity_controller']
    for child in run.children:              # no namespace moved: the root's topics
        assert not any(arg.startswith('__ns:=') for arg in child.cmd), child.cmd
    # its loss is the run's: one vehicle is never "lost" while the others fly on
    assert run.layout.vehicle_of('/guidance') is None
    assert run.layout.status_topic('vehicle') == '/plant/status'


def test_the_recorder_alone_gets_its_dds_profile_and_a_set_one_is_kept(monkeypatch):
    import os
    from avo_ismc.ros.orchestration.run import DDS_PROFILE_VARIABLES, recorder_profile
    for key in DDS_PROFILE_VARIABLES:
        monkeypatch.delenv(key, raising=False)
    with recorder_profile():
        paths = {os.environ.get(key) for key in DDS_PROFILE_VARIABLES}
        (path,) = paths
        assert path.endswith('fastdds_recorder.xml') and os.path.isfile(path)
    # the children, spawned after, inherit none
    assert not any(key in os.environ for key in DDS_PROFILE_VARIABLES)
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/users/own.xml')
    with recorder_profile():
        assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/users/own.xml'
        assert 'FASTDDS_DEFAULT_PROFILES_FILE' not in os.environ
    assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/users/own.xml'


def test_a_dead_vehicle_is_lost_in_realtime_and_the_run_fails_once_all_are(tmp_path):
    run = _run(tmp_path, realtime=True, processes='vehicle')
    recorder = StandInRecorder()
    run._check_children(recorder)
    assert run.lost == {}
    by_name = {c.name: c for c in run.children}
    by_name['/v01'].proc.returncode = -9
    run._check_children(recorder)
    assert run.lost == {'v01': 'node /v01 died (exit code -9)'}
    assert recorder.lost == ['/v01/plant/status']        # the run no longer waits for it
    run._check_children(recorder)                         # counted once
    assert recorder.lost == ['/v01/plant/status']
    for vid in ('v00', 'v02'):
        by_name[f'/{vid}'].proc.returncode = 1
    with pytest.raises(RunError, match='every vehicle is lost'):
        run._check_children(recorder)


def test_a_dead_shared_node_or_any_node_in_lockstep_fails_the_run(tmp_path):
    run = _run(tmp_path, realtime=True, processes='vehicle')
    run.children[0].proc.returncode = 2                   # the obstacle publisher
    with pytest.raises(RunError, match=r'node /obstacle_publisher died \(exit code 2\)'):
        run._check_children(StandInRecorder())
    lockstep = _run(tmp_path / 'lockstep')
    lockstep.children[3].proc.returncode = 1              # one vehicle's guidance
    with pytest.raises(RunError, match='node /v00/guidance died'):
        lockstep._check_children(StandInRecorder())
    assert lockstep.lost == {}


def test_the_run_phase_ends_when_the_recording_is_complete_and_the_end_stops_every_child(
        tmp_path):
    run = _run(tmp_path, realtime=True, processes='vehicle', time_limit_s=1e6)
    recorder = StandInRecorder()
    executor = StandInExecutor(lambda spins: recorder.finish() if spins == 3 else None)
    assert run._run_phase(executor, recorder) is None
    assert executor.spins == 3 and run.cpu_s is not None
    run._end_phase(None, None)
    assert all(c.signals == [signal.SIGINT] for c in run.children)
    # a vehicle that dies while the run goes on is lost, and the others fly on
    run = _run(tmp_path / 'again', realtime=True, processes='vehicle', time_limit_s=1e6)
    recorder = StandInRecorder()

    def spin(spins):
        if spins == 2:
            run.children[2].proc.returncode = -9
        if spins == 5:
            recorder.finish()
    assert run._run_phase(StandInExecutor(spin), recorder) is None
    assert list(run.lost) == ['v01'] and recorder.lost == ['/v01/plant/status']
