"""
Campaigns on Dask: the same results on any cluster, failures named, intervals that are right.

The cluster tests start ``dask scheduler`` and ``dask worker`` as separate processes, as a user
would on several hosts, and compare with a campaign on a local cluster.
"""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest

from avo_ismc import campaign
from ros_helpers import Deadline, repo_env


# ---------------------------------------------------------------------------- local cluster
def test_campaign_is_reproducible_by_seed_whatever_the_parallelism():
    a = campaign.run_campaign(2, first_seed=5, jobs=2, time_limit=0.5, progress=None)
    b = campaign.run_campaign(2, first_seed=5, jobs=1, time_limit=0.5, progress=None)
    assert a.failures == [] and b.failures == []
    ra = campaign.without_timing(campaign.campaign_record(a, 5, 2, False, 0.5))
    rb = campaign.without_timing(campaign.campaign_record(b, 5, 2, False, 0.5))
    assert repr(ra) == repr(rb)        # NaN-aware: equal to the last digit
    expected = [(5, 'ismc'), (5, 'avo'), (6, 'ismc'), (6, 'avo')]
    assert [(r['seed'], r['method']) for r in a.rows] == expected
    assert a.timing['workers'] == 2 and b.timing['workers'] == 1
    assert all(set(r['timing']) == {'wall_s', 'host'} for r in a.rows)
    c = campaign.run_campaign(1, first_seed=7, jobs=1, time_limit=0.5, progress=None)
    assert c.rows[0]['min_clearance_m'] != a.rows[0]['min_clearance_m']


def test_campaign_cases_differ_in_obstacles_and_disturbance_phase():
    s5, s6 = campaign.campaign_scenario(5), campaign.campaign_scenario(6)
    assert s5.params.disturbance.phase_rad != s6.params.disturbance.phase_rad
    assert s5.obstacles != s6.obstacles
    assert campaign.campaign_scenario(5) == s5
    # a case carries its scenario, not a path of the client's
    case = campaign.make_cases(1, first_seed=5)[0]
    assert case.scenario == s5 and case.method == 'ismc'


def test_campaign_tables(tmp_path):
    result = campaign.run_campaign(1, first_seed=3, jobs=1, time_limit=0.3, progress=None)
    agg = campaign.aggregate(result.rows)
    table = campaign.markdown_table(agg)
    assert table.count('\n') == 3 and '| ismc | 1 |' in table and '| avo | 1 |' in table
    # one run, no collision: 0 % with its Wilson interval [0 %, 79 %]
    assert '0% [0%, 79%]' in table
    assert agg['ismc']['collision_rate_ci95'] == pytest.approx([0.0, 0.7935], abs=1e-4)
    campaign.write_csv(result.rows, str(tmp_path / 'c.csv'))
    lines = (tmp_path / 'c.csv').read_text().splitlines()
    assert lines[0].startswith('seed,method,') and len(lines) == 3
    assert 'timing' not in lines[0]


def test_wilson_intervals_against_known_values():
    # Wilson (1927) score interval at 95 %; values as in Newcombe (1998), table I
    assert campaign.wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert campaign.wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert campaign.wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert campaign.wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    lo, hi = campaign.wilson_interval(3, 20)
    assert lo < 3 / 20 < hi
    assert campaign.wilson_interval(17, 20) == pytest.approx(
        tuple(1 - x for x in reversed(campaign.wilson_interval(3, 20))))


def fails_on_its_first_attempt(case):
    """A campaign task that raises the first time it sees a case, then runs it."""
    marker = os.path.join(case.bag_root, f'attempted_{case.seed}_{case.method}')
    if not os.path.exists(marker):
        open(marker, 'w').close()
        raise RuntimeError('first attempt')
    return campaign.run_case(dataclasses.replace(case, bag_root=None))


def test_a_failing_case_is_retried_once_then_reported_with_its_seed_and_method(tmp_path):
    good = campaign.make_cases(1, first_seed=2, time_limit=0.2)[0]
    bad = campaign.Case(seed=4, method='no-such-method', scenario=good.scenario,
                        time_limit_s=0.2)
    result = campaign.run_cases([good, bad], jobs=1, progress=None)
    assert [(r['seed'], r['method']) for r in result.rows] == [(2, 'ismc')]
    assert len(result.failures) == 1
    failure = result.failures[0]
    assert failure['seed'] == 4 and failure['method'] == 'no-such-method'
    assert 'no-such-method' in failure['error']
    # a case that fails once is run again, and its result is the case's own
    flaky = dataclasses.replace(good, bag_root=str(tmp_path))
    again = campaign.run_cases([flaky], jobs=1, progress=None, task=fails_on_its_first_attempt)
    assert again.failures == [] and (tmp_path / 'attempted_2_ismc').exists()
    assert repr(campaign.without_timing(again.rows)) == repr(
        campaign.without_timing(result.rows))


def test_a_campaign_case_through_dds_matches_the_in_process_case(tmp_path):
    """--dds: the orchestrator runs the case; lockstep makes it equal to the reference."""
    sc = campaign.campaign_scenario(4)
    dds = campaign.run_case(campaign.Case(4, 'ismc', sc, 0.5, dds=True, bag_root=str(tmp_path)))
    ref = campaign.run_case(campaign.Case(4, 'ismc', sc, 0.5))
    for key in ('min_clearance_m', 'max_speed_mps', 's_max_mps', 'control_effort_ns'):
        assert dds[key] == pytest.approx(ref[key], abs=1e-9), key
    assert dds['empty_set_decisions'] == ref['empty_set_decisions']
    assert (tmp_path / 'scenarios' / 'seed_4.yaml').is_file()
    assert len(os.listdir(tmp_path / 'bags')) == 1


def test_analyze_campaign_writes_the_record_and_refuses_a_bad_scheduler(tmp_path):
    out = tmp_path / 'c'
    proc = subprocess.run([sys.executable, '-m', 'avo_ismc.cli.analyze', '--campaign', '1',
                           '--seed', '3', '--time-limit', '0.3', '--jobs', '1', '--out',
                           str(out)], env=repo_env(), capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    record = json.loads((out / 'campaign.json').read_text())
    assert record['seeds'] == {'first': 3, 'count': 1} and record['failures'] == []
    assert [c['seed'] for c in record['cases']] == [3, 3]
    assert set(record['timing']) >= {'wall_s', 'cases_per_minute', 'workers', 'hosts'}
    assert record['methods']['ismc']['collision_rate_ci95'][0] == 0.0
    bad = subprocess.run([sys.executable, '-m', 'avo_ismc.cli.analyze', '--campaign', '1',
                          '--scheduler', 'localhost', '--out', str(tmp_path / 'd')],
                         env=repo_env(), capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and 'tcp://HOST:PORT' in bad.stderr


# ---------------------------------------------------------------------------- a real cluster
class Cluster:
    """``dask scheduler`` and ``dask worker`` processes, each in its own session."""

    def __init__(self, tmp_path, workers):
        self.env = repo_env()
        self.dask = shutil.which('dask', path=self.env.get('PATH')) or os.path.join(
            os.path.dirname(sys.executable), 'dask')
        self.file = str(tmp_path / 'scheduler.json')
        self.logs = []
        self.scheduler = self._start(tmp_path / 'scheduler.log', 'scheduler', '--host',
                                     '127.0.0.1', '--port', '0', '--no-dashboard',
                                     '--scheduler-file', self.file)
        deadline = Deadline(60)
        while not os.path.exists(self.file) and not deadline.passed():
            assert self.scheduler.poll() is None, self._log_text()
            time.sleep(0.1)
        assert os.path.exists(self.file), 'no scheduler file within 60 s\n' + self._log_text()
        with open(self.file, encoding='utf-8') as f:
            self.address = json.load(f)['address']
        self.workers = {name: self._start(tmp_path / f'{name}.log', 'worker', self.address,
                                          '--name', name, '--nworkers', '1', '--nthreads', '1',
                                          '--no-dashboard')
                        for name in workers}
        self.wait_for_workers(len(workers))

    def _start(self, log_path, *args):
        log = open(log_path, 'wb')
        self.logs.append((log_path, log))
        return subprocess.Popen([self.dask, *args], env=self.env, stdout=log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)

    def _log_text(self):
        return '\n'.join(f'--- {p}\n{p.read_text(errors="replace")[-3000:]}'
                         for p, _ in self.logs if p.exists())

    def client(self):
        """A client of this cluster."""
        from distributed import Client
        return Client(self.address, timeout='30s')

    def wait_for_workers(self, n):
        """Wait until ``n`` workers are registered."""
        with self.client() as client:
            client.wait_for_workers(n, timeout=90)

    def kill(self, name):
        """SIGKILL a worker: its nanny and its worker process."""
        os.killpg(self.workers[name].pid, signal.SIGKILL)
        self.workers[name].wait(timeout=10)

    def close(self):
        """Stop every process of the cluster."""
        for proc in [*self.workers.values(), self.scheduler]:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in [*self.workers.values(), self.scheduler]:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
        for _, log in self.logs:
            log.close()


@pytest.fixture
def cluster_of(tmp_path):
    started = []

    def start(*workers):
        started.append(Cluster(tmp_path, workers))
        return started[-1]
    yield start
    for c in started:
        c.close()


@pytest.mark.slow
def test_a_cluster_of_separate_processes_gives_the_local_results(tmp_path, cluster_of):
    cluster = cluster_of('w1')
    runs = {}
    for name, where in (('cluster', ['--scheduler', cluster.address]),
                        ('local', ['--jobs', '2'])):
        out = tmp_path / name
        proc = subprocess.run([sys.executable, '-m', 'avo_ismc.cli.analyze', '--campaign', '2',
                               '--seed', '11', '--time-limit', '0.5', '--out', str(out),
                               *where], env=repo_env(), capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr + cluster._log_text()
        runs[name] = (json.loads((out / 'campaign.json').read_text()),
                      (out / 'campaign.csv').read_text())
    (cluster_record, cluster_csv), (local_record, local_csv) = runs['cluster'], runs['local']
    assert len(cluster_record['cases']) == 4 and cluster_record['failures'] == []
    assert cluster_record['timing']['scheduler'] == cluster.address
    assert cluster_record['timing']['workers'] == 1
    assert campaign.without_timing(cluster_record) == campaign.without_timing(local_record)
    assert cluster_csv == local_csv
    assert local_record['timing']['workers'] == 2


@pytest.mark.slow
def test_a_worker_killed_in_the_middle_loses_no_case(tmp_path, cluster_of):
    cluster = cluster_of('w1', 'w2')
    outcome = {}

    def run():
        try:
            outcome['result'] = campaign.run_campaign(3, first_seed=20, time_limit=6.0,
                                                      scheduler=cluster.address, progress=None)
        except Exception as exc:        # reported by the assertion below
            outcome['error'] = exc
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    # kill w1 while it is running a case
    killed_while = None
    deadline = Deadline(120)
    with cluster.client() as client:
        while killed_while is None and not deadline.passed() and thread.is_alive():
            info = client.scheduler_info(n_workers=-1)['workers']
            processing = client.processing()
            for address, worker in info.items():
                if worker.get('name') == 'w1' and processing.get(address):
                    killed_while = list(processing[address])
                    cluster.kill('w1')
                    break
            time.sleep(0.05)
    assert killed_while, 'w1 never ran a case within 120 s'
    thread.join(timeout=300)
    assert not thread.is_alive(), 'the campaign did not finish within 300 s of the kill'
    assert 'error' not in outcome, outcome.get('error')
    result = outcome['result']
    # every case either ran (on w2, after the kill) or is named as failed
    assert len(result.rows) + len(result.failures) == 6
    assert result.failures == [], result.failures
    local = campaign.run_campaign(3, first_seed=20, time_limit=6.0, jobs=2, progress=None)
    assert repr(campaign.without_timing(result.rows)) == repr(
        campaign.without_timing(local.rows))
