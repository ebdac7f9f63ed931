"""
Several vehicles: the antipodal swap against the RVO2-3D anchor, in process and over DDS.

Usage (from the repository, in the workspace environment)::

    bash scripts/env.sh python benchmarks/fleet.py [--quick] [--skip-dds] [--sizes 2 4 8 16 32]
        [--kernel-sizes 8 32]

Cases (the proposed method, ``ismc``; sphere of radius 8 m around (0, 0, 5) m, the anchor's):

* the swap of n = 2, 4, 8, 16, 32 in process, reciprocity 0.5;
* reciprocity 1.0 (peers as moving obstacles) for n = 4 and 16;
* among the paper's 45 obstacles (seed 2023, moved to the sphere's centre) for n = 4, 16, 32;
* the swaps of ``--dds-sizes`` (4 and 8) over DDS in lockstep, n = 4 in the three process
  layouts (``--processes node``, ``vehicle`` and ``packed``), larger ones in the last two, each
  compared with the in-process run (the largest position difference over the run), with the
  real-time factor and the orchestrator's CPU per step of each process;
* the swaps of ``--kernel-sizes`` (8 and 32; 4 with ``--quick``) in process with each decision
  kernel (``guidance.kernel``: numpy, then compiled, side by side): the wall times, their ratio
  and the largest position difference between the two runs (cases ``kernels_<n>``). The peers'
  half-spaces go through the same kernel as the obstacles' hulls.

For each case: the time until all arrive and its ratio to the RVO2-3D figure of
``../shared/anchors`` (kinematic ORCA, no dynamics; swap cases without obstacles), the minimum
pairwise and obstacle clearances, max |v| and the bound v_max plus the sliding band, the steps
in contact, the vehicles late by 3x their straight-line time, the median over vehicles of
each one's median decision time (and the largest), and the wall time.

``--quick``: n = 2 and 4 in process only (what the test suite runs; it asserts no contact and
no timing). The last line is one JSON object: ``cases`` (name -> figures) and ``targets``
(each target of the issue: met or not).
"""

import argparse
import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from avo_ismc.analysis import json_ready as finite  # noqa: E402
from avo_ismc.core.generators import antipodal  # noqa: E402
from avo_ismc.core.metrics import run_metrics  # noqa: E402
from avo_ismc.core.scenario import save_scenario  # noqa: E402
from avo_ismc.core.simulation import run_reference  # noqa: E402

#: RVO2-3D time until all arrive [s], measured here (../shared/anchors/README.md)
ANCHOR_S = {2: 13.44, 4: 20.96, 8: 22.35, 16: 23.80, 32: 30.46}
TIME_RATIO_TARGET = 1.25
DECISION_TARGET_MS = 1.5


def figures(run, scenario, wall_s, n):
    """Return the reported figures of one case (in process or read back)."""
    metrics = run_metrics(run)
    fleet = metrics['fleet']
    per = fleet['per_vehicle'].values()
    decisions = [row['median_decision_ms'] for row in per if 'median_decision_ms' in row]
    band = float(np.linalg.norm(scenario.params.sliding_band_mps()))
    out = dict(vehicles=n, obstacles=len(scenario.obstacles),
               reciprocity=scenario.params.guidance.reciprocity,
               time_all_arrived_s=metrics['time_to_target_s'],
               min_pair_clearance_mm=1e3 * fleet['min_pair_clearance_m'],
               min_obstacle_clearance_mm=1e3 * fleet['min_obstacle_clearance_m'],
               max_speed_mps=metrics['max_speed_mps'],
               speed_bound_mps=scenario.params.guidance.v_max_mps + band,
               contact_steps=metrics['collision_steps'], late=fleet['late'],
               median_decision_ms=float(np.median(decisions)) if decisions else None,
               max_vehicle_median_decision_ms=max(decisions) if decisions else None,
               empty_set_decisions=metrics['empty_set_decisions'], wall_s=wall_s)
    if not scenario.obstacles and n in ANCHOR_S:
        out['anchor_s'] = ANCHOR_S[n]
        out['time_over_anchor'] = out['time_all_arrived_s'] / ANCHOR_S[n]
    return out


def in_process(n, reciprocity=0.5, with_obstacles=False):
    """Run one swap in process; return (figures, result)."""
    scenario = antipodal(n, reciprocity=reciprocity, with_obstacles=with_obstacles)
    start = time.perf_counter()
    result = run_reference(scenario, 'ismc')
    wall = time.perf_counter() - start
    return figures(result, scenario, wall, n), result


def kernels(n):
    """Run the swap of ``n`` with each kernel: wall times, ratio, position difference."""
    out, runs = dict(vehicles=n), {}
    for kernel in ('numpy', 'compiled'):
        scenario = antipodal(n)
        guidance = dataclasses.replace(scenario.params.guidance, kernel=kernel)
        scenario = dataclasses.replace(scenario, params=dataclasses.replace(
            scenario.params, guidance=guidance))
        start = time.perf_counter()
        runs[kernel] = run_reference(scenario, 'ismc')
        out[f'wall_s_{kernel}'] = time.perf_counter() - start
    out['compiled_over_numpy'] = out['wall_s_numpy'] / out['wall_s_compiled']
    a, b = runs['numpy'].r, runs['compiled'].r
    out['same_steps'] = a.shape == b.shape
    out['max_position_difference_m'] = (float(np.abs(a - b).max()) if a.shape == b.shape
                                        else math.inf)
    return out


def over_dds(n, processes, reference, root):
    """Run the swap of ``n`` through the orchestrator; compare with ``reference``."""
    from avo_ismc.bag.reader import read_run
    scenario = antipodal(n)
    path = os.path.join(root, f'antipodal_{n}.yaml')
    save_scenario(scenario, path)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, '-m', 'avo_ismc.ros.orchestration.orchestrator',
                           '--method', 'ismc', '--scenario', path, '--output',
                           os.path.join(root, 'bags'), '--processes', processes],
                          capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f'orchestrator exited {proc.returncode}:\n{proc.stderr[-2000:]}')
    lines = proc.stdout.strip().splitlines()
    rec = read_run(lines[-1][len('bag: '):])
    out = figures(rec, scenario, wall, n)
    same = rec.r.shape == reference.r.shape
    out['max_position_difference_m'] = (float(np.abs(rec.r - reference.r).max()) if same
                                        else None)
    out['rows'] = [len(rec.t), len(reference.t)]
    speed = [line.strip() for line in lines if line.strip().startswith('speed ')]
    out['speed_line'] = speed[0] if speed else ''
    cpu = [line.split(':', 1)[1].strip() for line in lines
           if line.strip().startswith('cpu per step')]
    out['cpu_per_step_ms'] = cpu[0] if cpu else ''
    # with the start-up of every process; the run alone: the orchestrator's speed line
    out['real_time_factor'] = (len(rec.t) - 1) * scenario.params.simulation.dt_s / wall
    run_factor = re.search(r'\(([0-9.]+)x real time\)', out['speed_line'])
    out['run_real_time_factor'] = float(run_factor.group(1)) if run_factor else None
    return out


def targets(cases):
    """Each target of the issue, over the cases run: met (True/False)."""
    rows = [c for name, c in cases.items() if not name.startswith('kernels_')]
    out = dict(
        zero_contact=all(c['contact_steps'] == 0 for c in rows),
        all_arrive=all(not c['late'] and math.isfinite(c['time_all_arrived_s'] or math.nan)
                       for c in rows),
        speed_within_band=all(c['max_speed_mps'] <= c['speed_bound_mps'] for c in rows),
        time_within_1_25_of_anchor=all(c['time_over_anchor'] <= TIME_RATIO_TARGET
                                       for c in rows if 'time_over_anchor' in c))
    big = cases.get('antipodal_32_obstacles')
    if big is not None:
        out['decision_median_ms_31_peers_45_obstacles'] = big['median_decision_ms']
        out['decision_within_1_5_ms'] = big['max_vehicle_median_decision_ms'] <= \
            DECISION_TARGET_MS
    for name, c in cases.items():
        if name.startswith('kernels_'):
            out[f'{name}_compiled_5x_faster'] = c['compiled_over_numpy'] >= 5.0
            out[f'{name}_same_run_1e_9'] = c['max_position_difference_m'] <= 1e-9
    dds = [c for name, c in cases.items() if name.startswith('dds_')]
    if dds:
        out['dds_equals_in_process_1e_9'] = all(
            c['max_position_difference_m'] is not None and c['max_position_difference_m'] <= 1e-9
            for c in dds)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='n = 2 and 4 in process only')
    parser.add_argument('--skip-dds', action='store_true', help='no DDS cases')
    parser.add_argument('--sizes', type=int, nargs='+', default=[2, 4, 8, 16, 32])
    parser.add_argument('--dds-sizes', type=int, nargs='*', default=[4, 8],
                        help='swaps run over DDS in lockstep (4: both process layouts; more: '
                        'the vehicle layout)')
    parser.add_argument('--kernel-sizes', type=int, nargs='*', default=[8, 32],
                        help='swaps run with both decision kernels, side by side')
    args = parser.parse_args()
    sizes = [2, 4] if args.quick else args.sizes
    cases, results = {}, {}
    for n in [4] if args.quick else args.kernel_sizes:
        cases[f'kernels_{n}'] = kernels(n)
        print(f'kernels, {n}: {json.dumps(finite(cases[f"kernels_{n}"]))}', flush=True)
    for n in sizes:
        cases[f'antipodal_{n}'], results[n] = in_process(n)
        print(f'antipodal {n}: {json.dumps(finite(cases[f"antipodal_{n}"]))}', flush=True)
    if not args.quick:
        for n in (4, 16):
            if n in sizes:
                cases[f'antipodal_{n}_reciprocity_1'], _ = in_process(n, reciprocity=1.0)
                print(f'reciprocity 1.0, {n}: {json.dumps(cases[f"antipodal_{n}_reciprocity_1"])}',
                      flush=True)
        for n in (4, 16, 32):
            if n in sizes:
                cases[f'antipodal_{n}_obstacles'], _ = in_process(n, with_obstacles=True)
                print(f'obstacles, {n}: {json.dumps(cases[f"antipodal_{n}_obstacles"])}',
                      flush=True)
        if not args.skip_dds:
            with tempfile.TemporaryDirectory(prefix='avo_ismc_fleet_') as root:
                for n in args.dds_sizes:
                    reference = results[n] if n in results else in_process(n)[1]
                    for processes in (('node', 'vehicle', 'packed') if n <= 4
                                      else ('vehicle', 'packed')):
                        name = f'dds_antipodal_{n}_{processes}'
                        cases[name] = over_dds(n, processes, reference, root)
                        print(f'DDS, {n} vehicles, {processes} processes: '
                              f'{json.dumps(cases[name])}', flush=True)
    print(json.dumps(finite({'cases': cases, 'targets': targets(cases)})))


if __name__ == '__main__':
    main()
