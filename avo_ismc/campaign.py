"""
Monte Carlo campaign: N seeded scenarios, both methods, tabulated.

Case ``seed``: the obstacles of ``generate_scenario(seed)`` and a disturbance phase drawn
uniformly in [0, 2 pi) from ``numpy.random.default_rng([seed, 1])``; everything else is the
paper's. Each case runs in process (the reference loop) by default, or through DDS with the
orchestrator (``dds=True``). Cases run in parallel processes; the results depend on the seeds
only, not on the order or the number of processes.

Per method the table gives: the collision rate (runs with any overlap), the speed-bound
violation rate (runs whose max |v| exceeds v_max by more than the sliding band
``|dt (K 1 + d_max) / m|`` that the proposed method is allowed), and the strict rate (any
excess), the minimum and mean over runs of the minimum clearance, the mean time to target, and
the max |s|.
"""

from concurrent.futures import as_completed, ProcessPoolExecutor
import csv
import dataclasses
import math
import os
import subprocess
import sys

import numpy as np

from avo_ismc.analysis import metrics_of_recording, metrics_of_reference
from avo_ismc.core.scenario import generate_scenario, save_scenario
from avo_ismc.core.method import METHOD_NAMES
from avo_ismc.core.simulation import run_reference

CSV_FIELDS = ('seed', 'method', 'reached', 'time_to_target_s', 'min_clearance_m',
              'collision_steps', 'max_penetration_m', 'max_speed_mps', 'v_max_mps',
              'speed_tolerance_mps', 'time_above_v_max_s', 's_max_mps',
              'chattering_amplitude_mps', 'control_effort_ns', 'empty_set_decisions')


def campaign_scenario(seed):
    """Return the scenario of case ``seed``: its own obstacles and disturbance phase."""
    sc = generate_scenario(seed=seed)
    phase = float(np.random.default_rng([seed, 1]).uniform(0.0, 2.0 * math.pi))
    dist = dataclasses.replace(sc.params.disturbance, phase_rad=phase)
    return dataclasses.replace(sc, params=dataclasses.replace(sc.params, disturbance=dist),
                               name=f'campaign-seed-{seed}')


def speed_tolerance(sc):
    """Return the sliding band norm |dt (K 1 + d_max) / m| [m/s] of a scenario."""
    return float(np.linalg.norm(sc.params.sliding_band_mps()))


def run_case(job):
    """Run one (seed, method) case; return its CSV row."""
    seed, method, time_limit, dds_dir = job
    sc = campaign_scenario(seed)
    if dds_dir is None:
        metrics = metrics_of_reference(run_reference(sc, method, t_final_s=time_limit))
    else:
        path = os.path.join(dds_dir, 'scenarios', f'seed_{seed}.yaml')
        os.makedirs(os.path.dirname(path), exist_ok=True)
        if not os.path.exists(path):
            save_scenario(sc, path)
        cmd = [sys.executable, '-m', 'avo_ismc.ros.orchestrator', '--method', method,
               '--scenario', path, '--output', os.path.join(dds_dir, 'bags')]
        if time_limit:
            cmd += ['--time-limit', str(time_limit)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f'seed {seed} {method}: orchestrator failed:\n{proc.stderr}')
        from avo_ismc.bag_io import read_run
        bag = proc.stdout.strip().splitlines()[-1][len('bag: '):]
        metrics = metrics_of_recording(read_run(bag), sc.params.simulation.target_tolerance_m)
    row = {k: metrics[k] for k in CSV_FIELDS if k in metrics}
    row.update(seed=seed, method=method, speed_tolerance_mps=speed_tolerance(sc))
    return row


def _progress(done, total, stream):
    width = 30
    filled = int(width * done / max(1, total))
    stream.write(f'\r[{"#" * filled}{"." * (width - filled)}] {done}/{total} cases')
    if done == total:
        stream.write('\n')
    stream.flush()


def run_campaign(n, first_seed=0, jobs=2, dds_dir=None, time_limit=None, progress=sys.stderr):
    """Run ``n`` seeds x both methods; return the rows sorted by (seed, method)."""
    cases = [(s, m, time_limit, dds_dir) for s in range(first_seed, first_seed + n)
             for m in METHOD_NAMES]
    rows = []
    if progress:
        _progress(0, len(cases), progress)
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        for future in as_completed([pool.submit(run_case, case) for case in cases]):
            rows.append(future.result())
            if progress:
                _progress(len(rows), len(cases), progress)
    return sorted(rows, key=lambda r: (r['seed'], METHOD_NAMES.index(r['method'])))


def aggregate(rows):
    """Per-method figures of a campaign."""
    out = {}
    for method in METHOD_NAMES:
        rs = [r for r in rows if r['method'] == method]
        if not rs:
            continue
        reached = [r['time_to_target_s'] for r in rs if r['reached']]
        out[method] = dict(
            runs=len(rs),
            collision_rate=sum(r['collision_steps'] > 0 for r in rs) / len(rs),
            speed_violation_rate=sum(r['max_speed_mps'] > r['v_max_mps']
                                     + r['speed_tolerance_mps'] for r in rs) / len(rs),
            strict_speed_violation_rate=sum(r['max_speed_mps'] > r['v_max_mps']
                                            for r in rs) / len(rs),
            min_clearance_m=min(r['min_clearance_m'] for r in rs),
            mean_min_clearance_m=float(np.mean([r['min_clearance_m'] for r in rs])),
            reached_rate=len(reached) / len(rs),
            mean_time_to_target_s=float(np.mean(reached)) if reached else math.nan,
            max_s_mps=max(r['s_max_mps'] for r in rs))
    return out


def markdown_table(agg):
    """Format the campaign's Markdown table."""
    lines = ['| method | runs | collision rate | speed-bound violation rate (beyond the '
             'sliding band; any) | min clearance [mm] | mean min clearance [mm] | reached '
             '| mean time to target [s] | max ‖s‖ [m/s] |',
             '|---|---|---|---|---|---|---|---|---|']
    for method, a in agg.items():
        lines.append(
            f'| {method} | {a["runs"]} | {a["collision_rate"]:.0%} | '
            f'{a["speed_violation_rate"]:.0%}; {a["strict_speed_violation_rate"]:.0%} | '
            f'{a["min_clearance_m"] * 1e3:+.3f} | {a["mean_min_clearance_m"] * 1e3:+.3f} | '
            f'{a["reached_rate"]:.0%} | {a["mean_time_to_target_s"]:.2f} | '
            f'{a["max_s_mps"]:.4f} |')
    return '\n'.join(lines)


def write_csv(rows, path):
    """Write the campaign's rows as CSV."""
    with open(path, 'w', newline='', encoding='utf-8') as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction='ignore')
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (repr(v) if isinstance(v, float) else v)
                             for k, v in row.items()})
