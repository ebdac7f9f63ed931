"""
Shared set-up of the multi-process tests: a domain, an observer, nodes, orchestrated runs, bags.

Each fixture cleans up on every way out, a failed assertion included: the nodes are stopped
(SIGINT, then SIGKILL), their logs closed, and their exit codes checked at teardown; an
orchestrated run still going is killed, and any process it left behind fails the test.
"""

import fcntl
import io
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import pytest
from ros_helpers import (IsolatedDomain, LineReader, Observer, processes_mentioning, read_bag,
                         repo_env, start_node, stop)

from avo_ismc.bag.reader import read_run

# Every DDS participant of the tests stays on this host: the observers made in this process,
# and every child that inherits its environment (a test that builds network namespaces gives
# its processes their own range, hosts.environment()). Without it rclpy's default range is the
# subnet, and discovery would multicast beyond loopback.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


#: the scope of every ``realtime`` test in the scheduler (:func:`pytest_xdist_make_scheduler`)
REALTIME_SCOPE = 'realtime'
#: where the workers say which tests are realtime, for the controller's scheduler
_REALTIME_IDS = 'AVO_ISMC_TEST_REALTIME_IDS'


def _is_realtime(item):
    return item is not None and item.get_closest_marker('realtime') is not None


def pytest_configure(config):
    """Make, in the controller (xdist's, or a run in one process), a file for the workers."""
    if not hasattr(config, 'workerinput') and _REALTIME_IDS not in os.environ:
        handle, path = tempfile.mkstemp(prefix='avo_ismc_realtime_', suffix='.txt')
        os.close(handle)
        os.environ[_REALTIME_IDS] = path
        config.add_cleanup(lambda: (os.unlink(path), os.environ.pop(_REALTIME_IDS, None)))


def pytest_collection_modifyitems(config, items):
    """Name, in a worker, the realtime tests for the controller's scheduler (each alike)."""
    path = os.environ.get(_REALTIME_IDS)
    if hasattr(config, 'workerinput') and path:
        ids = '\n'.join(item.nodeid for item in items if _is_realtime(item))
        temporary = f'{path}.{config.workerinput["workerid"]}'
        with open(temporary, 'w', encoding='utf-8') as f:
            f.write(ids)
        os.replace(temporary, path)


def pytest_xdist_make_scheduler(config, log):
    """
    ``--dist loadscope``, with every ``realtime`` test in one scope of its own.

    Each module's tests stay together, so that its module fixtures are made once; the realtime
    tests, wherever they are, form one scope, which one worker runs in a row while the others
    wait (:func:`pytest_runtest_protocol`): the others then wait once for the block, rather
    than once for each realtime test, each wait letting the test running there finish first.
    """
    if config.getvalue('dist') != 'loadscope':
        return None
    from xdist.scheduler import LoadScopeScheduling

    class RealtimeBlock(LoadScopeScheduling):
        """Module scopes, and the realtime tests' scope (read once, when the scheduling starts)."""

        realtime = None

        def _split_scope(self, nodeid):
            if self.realtime is None:
                with open(os.environ[_REALTIME_IDS], encoding='utf-8') as f:
                    self.realtime = set(f.read().split('\n')) - {''}
            return REALTIME_SCOPE if nodeid in self.realtime else super()._split_scope(nodeid)
    return RealtimeBlock(config, log)


class _Turn:
    """
    This worker's hold on a readers-writer lock shared by the pytest-xdist workers.

    Held shared for a test, or alone (exclusive) for a run of consecutive realtime tests. A
    turnstile in front of the lock lets a waiting writer in before the next reader. Without
    xdist (one process) it holds nothing.
    """

    def __init__(self):
        self.files, self.alone = None, None

    def take(self, config, alone):
        """Hold the lock shared, or alone; already held so, keep it."""
        if self.files is not None and self.alone == alone:
            return
        self.give()
        uid = getattr(config, 'workerinput', {}).get('testrunuid')
        if uid is None:
            return
        base = os.path.join(tempfile.gettempdir(), f'avo_ismc_tests_{uid}')
        turnstile, lock = open(base + '.turnstile', 'a'), open(base + '.lock', 'a')
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        if not alone:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        if alone:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        self.files, self.alone = (turnstile, lock), alone

    def give(self):
        """Let the lock go."""
        if self.files is not None:
            turnstile, lock = self.files
            fcntl.flock(lock, fcntl.LOCK_UN)
            lock.close()
            turnstile.close()
        self.files, self.alone = None, None


_TURN = _Turn()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """
    Run a ``realtime`` test alone: the other workers wait until it ends, its set-up included.

    Realtime nodes keep to the wall clock, and their deadlines and ages are what these tests
    judge; a lockstep test beside them on a 2-core machine would change what they measure. A
    realtime test followed by another keeps the lock for it (the realtime group's block).
    """
    alone = _is_realtime(item)
    _TURN.take(item.config, alone)
    try:
        yield
    finally:
        if not (alone and _is_realtime(nextitem)):
            _TURN.give()


@pytest.fixture
def domain():
    """Hold a ROS_DOMAIN_ID of the test's own, with localhost-only discovery."""
    held = IsolatedDomain()
    yield held
    held.release()


@pytest.fixture
def observer(domain):
    """Give an rclpy node of the test's own on ``domain``: a foreign client of the package."""
    obs = Observer(domain)
    yield obs
    obs.close()


class Nodes:
    """Start nodes in processes of their own, each with its log read line by line."""

    def __init__(self, domain, log_dir):
        self.domain, self.log_dir = domain, log_dir
        self.procs = {}
        self.lines = {}

    def start(self, name, module, *ros_args, env=None):
        """Start ``python -m avo_ismc.ros.nodes.<module> --ros-args ...``; return its log."""
        proc = start_node(f'avo_ismc.ros.nodes.{module}', self.domain, *ros_args, env=env)
        self.procs[name] = proc
        self.lines[name] = LineReader(io.TextIOWrapper(proc.stdout, encoding='utf-8',
                                                       errors='replace'))
        return self.lines[name]

    def stop(self, name):
        """Stop one node now (SIGINT, then SIGKILL); return its exit code."""
        return stop(self.procs[name])

    def log(self, name):
        """Return the output of node ``name`` (whole once it has exited)."""
        return self.lines[name].text(5.0 if self.procs[name].poll() is not None else 0.5)

    def stop_all(self):
        """Stop every node; return ``{name: exit code}``, and write each log to the log dir."""
        codes = {name: stop(proc) for name, proc in self.procs.items()}
        for name, reader in self.lines.items():
            with open(os.path.join(self.log_dir, f'{name}.log'), 'w', encoding='utf-8') as f:
                f.write(reader.text(5.0))
        return codes


@pytest.fixture
def nodes(domain, tmp_path):
    """Give a factory of node processes on ``domain``; each must exit 0 on SIGINT at teardown."""
    factory = Nodes(domain, tmp_path)
    try:
        yield factory
    finally:
        codes = factory.stop_all()
    assert all(code == 0 for code in codes.values()), f'exit codes {codes}; logs in {tmp_path}'


class Orchestrated:
    """One orchestrator process writing under ``out_dir``: its exit code, output and bag."""

    def __init__(self, args, out_dir):
        self.out_dir = out_dir
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'avo_ismc.ros.orchestration.orchestrator', '--output',
             str(out_dir), *args], env=repo_env(), stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        self.code = self.stdout = self.stderr = None

    def wait(self, timeout=900):
        """Wait for the run to end; return self (``code``, ``stdout``, ``stderr`` are set)."""
        self.stdout, self.stderr = self.proc.communicate(timeout=timeout)
        self.code = self.proc.returncode
        return self

    @property
    def bag(self):
        """The bag directory of the last line, ``bag: <dir>``."""
        last = self.stdout.strip().splitlines()[-1] if self.stdout.strip() else ''
        assert last.startswith('bag: '), self.stdout + self.stderr
        return last[len('bag: '):]

    def read(self):
        """Read the bag back (:func:`avo_ismc.bag.reader.read_run`)."""
        return read_run(self.bag)


class Runs:
    """Start orchestrated runs, each in a directory of its own under ``root``."""

    def __init__(self, root):
        self.root, self.runs = root, []

    def start(self, *args, method='ismc'):
        """Start ``orchestrator --method <method> args``; return it running."""
        out = self.root / f'run{len(self.runs)}'
        out.mkdir(parents=True, exist_ok=True)
        run = Orchestrated(('--method', method) + args, out)
        self.runs.append(run)
        return run

    def run(self, *args, method='ismc', timeout=900):
        """Run ``orchestrator`` to its end; return it."""
        return self.start(*args, method=method).wait(timeout)

    def close(self):
        """Kill the runs still going; return the processes left behind by any run (killed)."""
        for run in self.runs:
            if run.proc.poll() is None:
                run.proc.kill()
                run.proc.communicate(timeout=30)
        deadline = time.monotonic() + 10.0          # the nodes die with their orchestrator
        while True:
            left = {pid: cmd for run in self.runs
                    for pid, cmd in processes_mentioning(run.out_dir).items()}
            if not left or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        return {pid: ' '.join(cmd) for pid, cmd in left.items()}


def _runs_under(root):
    runs = Runs(root)
    try:
        yield runs
    finally:
        orphans = runs.close()
    assert not orphans, f'processes left behind: {orphans}'


@pytest.fixture
def orchestrate(tmp_path):
    """Give a factory of orchestrated runs; at teardown, kill them and fail on orphans."""
    yield from _runs_under(tmp_path)


@pytest.fixture(scope='module')
def module_runs(tmp_path_factory):
    """Give the same factory to a module's fixtures (one run shared by its tests)."""
    yield from _runs_under(tmp_path_factory.mktemp('runs'))


class _Finished:
    """A run another worker made: its exit code, output and bag, as :class:`Orchestrated`."""

    def __init__(self, record):
        self.code, self.stdout, self.stderr = record['code'], record['stdout'], record['stderr']

    bag = Orchestrated.bag


@pytest.fixture(scope='session')
def paper_runs(tmp_path_factory, worker_id):
    """
    Give ``run(method)``: the paper's lockstep run of ``method``, made once for the session.

    Several modules read the same run (a bag is only read); under pytest-xdist the workers
    share it through a directory beside their own and a file lock: the first to ask makes it,
    the others wait for it and read its record.
    """
    base = tmp_path_factory.getbasetemp()
    root = (base.parent if worker_id != 'master' else base) / 'paper_runs'
    root.mkdir(exist_ok=True)
    runs = Runs(root / worker_id)

    def run(method):
        record = root / f'{method}.json'
        with open(root / f'{method}.lock', 'a') as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                if not record.exists():
                    done = runs.run(method=method)
                    record.write_text(json.dumps({'code': done.code, 'stdout': done.stdout,
                                                  'stderr': done.stderr}))
                return _Finished(json.loads(record.read_text()))
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
    try:
        yield run
    finally:
        orphans = runs.close()
    assert not orphans, f'processes left behind: {orphans}'


@pytest.fixture(scope='session')
def bag_messages():
    """Give the one independent bag reader: ``{topic: [(log time ns, message)]}`` by rosbags."""
    return read_bag
