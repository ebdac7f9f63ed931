"""
Monte Carlo campaign: N seeded scenarios, both methods, tabulated, on a Dask cluster.

Case ``seed``: the obstacles of ``generate_scenario(seed)`` and a disturbance phase drawn
uniformly in [0, 2 pi) from ``numpy.random.default_rng([seed, 1])``; everything else is the
paper's. Each case runs in process (the reference loop) by default, or through DDS with the
orchestrator (``dds=True``).

Every case is a task of a Dask cluster (``dask.distributed``): the one at ``scheduler``
(``tcp://host:port``), or else a ``LocalCluster`` of ``jobs`` worker processes on this machine.
A :class:`Case` carries everything it needs (the scenario itself, the method, the time limit),
so a worker on another host needs only this package. A case that raises is run once more; if it
fails again, or its workers keep dying, it is reported with its seed, its method and its error,
never dropped. Results are gathered as they finish. They depend on the seeds only, not on the
order, the number of workers or the hosts: what depends on the machine (wall times, host names)
is under ``timing``.

With ``vehicles`` (``analyze --campaign N --vehicles V``) each case is a swap of V vehicles
among that seed's obstacles (:func:`fleet_campaign_scenario`); a collision is then any contact,
between vehicles or with an obstacle, and reached means that every vehicle arrived, none late
(:func:`case_row`).

Per method the table gives: the collision rate (runs with any overlap), the speed-bound
violation rate (runs whose max |v| exceeds v_max by more than the sliding band
``|dt (K 1 + d_max) / m|`` that the proposed method is allowed), and the strict rate (any
excess), the reached rate, each with its 95 % Wilson interval, then the minimum and mean over
runs of the minimum clearance, the mean time to target, and the max |s|.
"""

import contextlib
import csv
import dataclasses
import logging
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from typing import Optional
import uuid

import numpy as np

from avo_ismc.core.generators import (antipodal, generate_scenario, PAPER_CORRIDOR_MIDDLE,
                                      paper_obstacles_among)
from avo_ismc.core.method import METHOD_NAMES
from avo_ismc.core.metrics import run_metrics
from avo_ismc.core.scenario import save_scenario, Scenario
from avo_ismc.core.simulation import run_reference

CSV_FIELDS = ('seed', 'method', 'reached', 'time_to_target_s', 'min_clearance_m',
              'collision_steps', 'max_penetration_m', 'max_speed_mps', 'v_max_mps',
              'speed_tolerance_mps', 'time_above_v_max_s', 's_max_mps',
              'chattering_amplitude_mps', 'control_effort_ns', 'empty_set_decisions',
              'vehicles', 'min_pair_clearance_m', 'min_obstacle_clearance_m', 'late')
#: a case that raises is run this many more times before it is reported as failed
RETRIES = 1
#: the Dask settings of a local cluster's workers (see :func:`cluster_client`)
QUIET_WORKERS = {'distributed.worker.profile.enabled': False,
                 'distributed.admin.tick.interval': '1s',
                 'distributed.admin.system-monitor.interval': '5s',
                 'distributed.worker.memory.monitor-interval': '1s'}
#: z of a two-sided 95 % interval
Z95 = 1.959963984540054


def campaign_scenario(seed):
    """Return the scenario of case ``seed``: its own obstacles and disturbance phase."""
    sc = generate_scenario(seed=seed)
    phase = float(np.random.default_rng([seed, 1]).uniform(0.0, 2.0 * math.pi))
    dist = dataclasses.replace(sc.params.disturbance, phase_rad=phase)
    return dataclasses.replace(sc, params=dataclasses.replace(sc.params, disturbance=dist),
                               name=f'campaign-seed-{seed}')


def fleet_campaign_scenario(seed, n_vehicles):
    """
    Return the fleet case ``seed``: the antipodal swap of ``n_vehicles``, among obstacles.

    The sphere (radius 8 m around the middle of the paper's corridor) is turned by a uniformly
    random rotation drawn from ``default_rng([seed, 2])``; the obstacles are those of
    ``generate_scenario(seed)`` placed as :func:`~avo_ismc.core.generators.antipodal` places
    them, and the disturbance phase is that of :func:`campaign_scenario`.
    """
    centre = np.asarray(PAPER_CORRIDOR_MIDDLE)
    w, x, y, z = _unit(np.random.default_rng([seed, 2]).standard_normal(4))
    rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])

    def turn(p):
        return tuple(float(c) for c in centre + rotation @ (np.asarray(p) - centre))
    base = antipodal(n_vehicles, 8.0, centre)
    vehicles = tuple(dataclasses.replace(v, start_position_m=turn(v.start_position_m),
                                         target_position_m=turn(v.target_position_m))
                     for v in base.vehicles)
    phase = float(np.random.default_rng([seed, 1]).uniform(0.0, 2.0 * math.pi))
    dist = dataclasses.replace(base.params.disturbance, phase_rad=phase)
    return dataclasses.replace(
        base, params=dataclasses.replace(base.params, disturbance=dist), vehicles=vehicles,
        obstacles=paper_obstacles_among(vehicles, centre, base.params, seed),
        generator=dict(base.generator, obstacle_seed=int(seed), rotation_seed=[int(seed), 2]),
        name=f'campaign-{n_vehicles}-vehicles-seed-{seed}')


def _unit(q):
    return q / np.linalg.norm(q)


def speed_tolerance(sc):
    """Return the sliding band norm |dt (K 1 + d_max) / m| [m/s] of a scenario."""
    return float(np.linalg.norm(sc.params.sliding_band_mps()))


@dataclasses.dataclass(frozen=True)
class Case:
    """
    One campaign case, with everything a worker on any host needs to run it.

    ``bag_root``: where a ``dds`` case keeps its bag, a directory on the worker's host (None:
    a temporary directory, removed once the metrics are read).
    """

    seed: int
    method: str
    scenario: Scenario
    time_limit_s: Optional[float] = None
    dds: bool = False
    bag_root: Optional[str] = None


def make_cases(n, first_seed=0, dds=False, time_limit=None, bag_root=None, vehicles=None):
    """
    Return the cases of seeds ``first_seed .. first_seed + n - 1``, both methods each.

    ``vehicles``: the fleet cases of that many vehicles (:func:`fleet_campaign_scenario`).
    """
    def scenario(seed):
        return campaign_scenario(seed) if not vehicles else fleet_campaign_scenario(seed,
                                                                                    vehicles)
    return [Case(seed, method, scenario(seed), time_limit, dds, bag_root)
            for seed in range(first_seed, first_seed + n) for method in METHOD_NAMES]


def case_row(metrics):
    """
    Return the campaign's fields of a run's :func:`~avo_ismc.core.metrics.run_metrics`.

    With several vehicles, also the pair and obstacle clearances and the late vehicles' count,
    and a run with a late vehicle has not reached.
    """
    row = {k: metrics[k] for k in CSV_FIELDS if k in metrics}
    fleet = metrics.get('fleet')
    if fleet is not None:
        row.update(vehicles=fleet['vehicles'], late=len(fleet['late']),
                   reached=bool(metrics['reached'] and not fleet['late']),
                   min_pair_clearance_m=fleet['min_pair_clearance_m'],
                   min_obstacle_clearance_m=fleet['min_obstacle_clearance_m'])
    return row


def _dds_run(case, root):
    """Run ``case`` through the orchestrator with its bag under ``root``; return it read back."""
    from avo_ismc.bag.reader import read_run
    path = os.path.join(root, 'scenarios', f'seed_{case.seed}.yaml')
    os.makedirs(os.path.dirname(path), exist_ok=True)
    save_scenario(case.scenario, path)
    # the orchestrator picks a domain that is free on this host (a lock file per domain)
    cmd = [sys.executable, '-m', 'avo_ismc.ros.orchestration.orchestrator', '--method',
           case.method, '--scenario', path, '--output', os.path.join(root, 'bags')]
    if case.time_limit_s:
        cmd += ['--time-limit', str(case.time_limit_s)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f'orchestrator exited {proc.returncode}:\n{proc.stderr[-2000:]}')
    return read_run(proc.stdout.strip().splitlines()[-1][len('bag: '):])


def run_case(case):
    """Run one case; return its row (the CSV fields, and ``timing``: wall time and host)."""
    start = time.perf_counter()
    if not case.dds:
        metrics = run_metrics(run_reference(case.scenario, case.method,
                                            t_final_s=case.time_limit_s))
    elif case.bag_root is not None:
        metrics = run_metrics(_dds_run(case, case.bag_root))
    else:
        with tempfile.TemporaryDirectory(prefix='avo_ismc_case_') as root:
            metrics = run_metrics(_dds_run(case, root))
    row = case_row(metrics)
    row.update(seed=case.seed, method=case.method,
               speed_tolerance_mps=speed_tolerance(case.scenario))
    row['timing'] = {'wall_s': time.perf_counter() - start, 'host': socket.gethostname()}
    return row


def _progress(done, total, stream, failed=0):
    width = 30
    filled = int(width * done / max(1, total))
    tail = f', {failed} failed' if failed else ''
    stream.write(f'\r[{"#" * filled}{"." * (width - filled)}] {done}/{total} cases{tail}')
    if done == total:
        stream.write('\n')
    stream.flush()


@dataclasses.dataclass
class CampaignResult:
    """The rows of the cases that ran (by seed, then method), the failed ones, and timing."""

    rows: list
    failures: list
    timing: dict


@contextlib.contextmanager
def cluster_client(scheduler=None, jobs=2):
    """
    Yield a ``distributed.Client`` of the cluster at ``scheduler``, or of a new ``LocalCluster``.

    The local cluster has ``jobs`` worker processes of one thread each (a case is one
    process's work), quiet workers (:data:`QUIET_WORKERS`) and quiet logs.
    """
    import dask
    from distributed import Client, LocalCluster
    if scheduler:
        with Client(scheduler, timeout='30s') as client:
            yield client
        return
    # A case is one long task in a worker thread; the worker's event loop wakes beside it to
    # sample every thread's stack (every 10 ms), to check that the loop is not blocked (every
    # 20 ms), and to watch the system and the memory, and each wake-up takes the GIL from the
    # case. Without the profiler a campaign ran 10 % faster here; with the tick and the
    # monitors slower as well, another 6-9 % (4 of 4 side-by-side runs). The dashboard's
    # HTTP server goes on a free port, beside any other cluster of this host.
    with dask.config.set(QUIET_WORKERS):
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                               dashboard_address=':0', silence_logs=logging.ERROR)
    with cluster, Client(cluster) as client:
        yield client


def run_campaign(n, first_seed=0, jobs=2, dds=False, bag_root=None, time_limit=None,
                 scheduler=None, progress=sys.stderr, vehicles=None):
    """
    Run ``n`` seeds x both methods on a Dask cluster; return a :class:`CampaignResult`.

    ``scheduler``: the address of a running scheduler (``tcp://host:port``); without it a
    ``LocalCluster`` of ``jobs`` processes (see :func:`run_cases`). ``vehicles``: fleet cases.
    """
    return run_cases(make_cases(n, first_seed, dds, time_limit, bag_root, vehicles), jobs,
                     scheduler, progress)


def run_cases(cases, jobs=2, scheduler=None, progress=sys.stderr, task=None):
    """
    Run ``cases`` as tasks of a Dask cluster, gathering each result as it finishes.

    ``task`` is the function a worker calls on each case (default :func:`run_case`); it must be
    importable on the workers.

    Each case is retried once when it raises (:data:`RETRIES`); the scheduler itself
    reschedules the cases of a worker that dies, and fails them (``KilledWorker``) once they
    have been on too many dying workers. A failed case is in ``failures`` with its seed, its
    method and its error.
    """
    from distributed import as_completed
    rows, failures = [], []
    start = time.perf_counter()
    tag = uuid.uuid4().hex[:8]
    with cluster_client(scheduler, jobs) as client:
        workers = len(client.scheduler_info(n_workers=-1)['workers'])
        futures = {client.submit(task or run_case, case, retries=RETRIES, pure=False,
                                 key=f'avo-ismc-{tag}-{i}-{case.seed}-{case.method}'): case
                   for i, case in enumerate(cases)}
        if progress:
            _progress(0, len(cases), progress)
        for future in as_completed(futures):
            case = futures[future]
            if future.status == 'finished':
                rows.append(future.result())
            else:
                exc = future.exception()
                failures.append({'seed': case.seed, 'method': case.method,
                                 'error': f'{type(exc).__name__}: {exc}'.strip()})
            future.release()
            if progress:
                _progress(len(rows) + len(failures), len(cases), progress, len(failures))
    wall = time.perf_counter() - start
    order = {m: i for i, m in enumerate(METHOD_NAMES)}

    def by_case(r):
        return (r['seed'], order.get(r['method'], len(order)), r['method'])
    rows.sort(key=by_case)
    failures.sort(key=by_case)
    timing = {'wall_s': wall, 'cases_per_minute': 60.0 * len(rows) / wall if wall > 0 else None,
              'workers': workers, 'scheduler': scheduler or f'LocalCluster({jobs})',
              'hosts': sorted({r['timing']['host'] for r in rows})}
    return CampaignResult(rows, failures, timing)


def wilson_interval(k, n, z=Z95):
    """Return the Wilson score interval of ``k`` successes in ``n`` trials (95 % by default)."""
    if n <= 0:
        return (math.nan, math.nan)
    p = k / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def _rate(flags):
    """Return the rate, the count and the 95 % interval of a list of booleans."""
    k, n = int(sum(flags)), len(flags)
    return k / n, k, list(wilson_interval(k, n))


def aggregate(rows):
    """Per-method figures of a campaign; each rate with its count and 95 % Wilson interval."""
    out = {}
    for method in METHOD_NAMES:
        rs = [r for r in rows if r['method'] == method]
        if not rs:
            continue
        reached = [r['time_to_target_s'] for r in rs if r['reached']]
        figures = {'runs': len(rs)}
        for name, flags in (
                ('collision', [r['collision_steps'] > 0 for r in rs]),
                ('speed_violation', [r['max_speed_mps'] > r['v_max_mps']
                                     + r['speed_tolerance_mps'] for r in rs]),
                ('strict_speed_violation', [r['max_speed_mps'] > r['v_max_mps'] for r in rs]),
                ('reached', [bool(r['reached']) for r in rs])):
            rate, count, ci = _rate(flags)
            figures.update({f'{name}_rate': rate, f'{name}_count': count,
                            f'{name}_rate_ci95': ci})
        figures.update(
            min_clearance_m=min(r['min_clearance_m'] for r in rs),
            mean_min_clearance_m=float(np.mean([r['min_clearance_m'] for r in rs])),
            mean_time_to_target_s=float(np.mean(reached)) if reached else math.nan,
            max_s_mps=max(r['s_max_mps'] for r in rs))
        out[method] = figures
    return out


def _with_ci(a, name):
    lo, hi = a[f'{name}_rate_ci95']
    return f'{a[f"{name}_rate"]:.0%} [{lo:.0%}, {hi:.0%}]'


def markdown_table(agg):
    """Format the campaign's Markdown table (rates with their 95 % Wilson intervals)."""
    lines = ['| method | runs | collision rate [95 % CI] | speed-bound violation rate beyond '
             'the sliding band [95 % CI]; any | min clearance [mm] | mean min clearance [mm] '
             '| reached [95 % CI] | mean time to target [s] | max ‖s‖ [m/s] |',
             '|---|---|---|---|---|---|---|---|---|']
    for method, a in agg.items():
        lines.append(
            f'| {method} | {a["runs"]} | {_with_ci(a, "collision")} | '
            f'{_with_ci(a, "speed_violation")}; {a["strict_speed_violation_rate"]:.0%} | '
            f'{a["min_clearance_m"] * 1e3:+.3f} | {a["mean_min_clearance_m"] * 1e3:+.3f} | '
            f'{_with_ci(a, "reached")} | {a["mean_time_to_target_s"]:.2f} | '
            f'{a["max_s_mps"]:.4f} |')
    return '\n'.join(lines)


def campaign_record(result, first_seed, n, dds, time_limit):
    """
    Return ``campaign.json``: the settings, the figures, every case and every failure.

    Everything that depends on the machine is under ``timing``, in the campaign and in each
    case; the rest equals that of any other run of the same seeds.
    """
    vehicles = sorted({r.get('vehicles') for r in result.rows if r.get('vehicles')})
    return {'seeds': {'first': first_seed, 'count': n}, 'vehicles': vehicles or None,
            'mode': 'dds' if dds else 'in process', 'time_limit_s': time_limit,
            'methods': aggregate(result.rows), 'cases': result.rows,
            'failures': result.failures, 'timing': result.timing}


def without_timing(record):
    """Return ``record`` without its ``timing`` entries, at any depth: what must reproduce."""
    if isinstance(record, dict):
        return {k: without_timing(v) for k, v in record.items() if k != 'timing'}
    if isinstance(record, list):
        return [without_timing(v) for v in record]
    return record


def write_csv(rows, path):
    """Write the campaign's rows as CSV."""
    with open(path, 'w', newline='', encoding='utf-8') as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction='ignore')
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (repr(v) if isinstance(v, float) else v)
                             for k, v in row.items()})
