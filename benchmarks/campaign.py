"""
Campaign throughput: cases per minute on a local Dask cluster of 1 and of 2 workers.

Usage (from the repository, in the workspace environment)::

    bash scripts/env.sh python benchmarks/campaign.py [--seeds 10] [--repeats 3] [--time-limit S]
                                                      [--quick]

1. The same seeds (both methods each, in process) on a ``LocalCluster`` of 1 worker, then of
   2 (``avo_ismc.campaign.run_campaign``); the wall time includes starting the cluster.
2. The same cases on a ``concurrent.futures`` process pool of 2, the engine campaigns used
   before Dask, to show what Dask costs locally.
3. That the three gave the same rows (``timing`` aside).
4. The same cases on the process pool of 2 with each decision kernel (``guidance.kernel``:
   numpy, the reference, and compiled, the default), and whether their rows are the same.

Each part is run ``--repeats`` times, interleaved, and the medians are reported.

The last line is a JSON object: ``cases_per_minute_1``, ``cases_per_minute_2``,
``speedup_2_over_1``, ``cases_per_minute_pool_2``, ``dask_over_pool_2``, the projected
hours of a 1,000-seed campaign (2,000 cases) on 2 workers here, and ``cases_per_minute_numpy``,
``compiled_over_numpy`` and ``kernels_same_rows``.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import dataclasses
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from avo_ismc import campaign  # noqa: E402


def pool_run(cases, jobs):
    """Run the cases on a plain process pool; return (rows, wall seconds)."""
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        rows = list(pool.map(campaign.run_case, cases))
    return rows, time.perf_counter() - start


def with_kernel(cases, kernel):
    """Return the cases with ``guidance.kernel`` set to ``kernel``."""
    def change(case):
        params = case.scenario.params
        guidance = dataclasses.replace(params.guidance, kernel=kernel)
        scenario = dataclasses.replace(case.scenario,
                                       params=dataclasses.replace(params, guidance=guidance))
        return dataclasses.replace(case, scenario=scenario)
    return [change(case) for case in cases]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seeds', type=int, default=10, help='seeds per run (2 cases each)')
    parser.add_argument('--time-limit', type=float, default=None,
                        help='simulated seconds per case (default: each run to its end)')
    parser.add_argument('--repeats', type=int, default=3, help='interleaved runs of each engine')
    parser.add_argument('--quick', action='store_true', help='2 seeds of 1 s, to check it works')
    args = parser.parse_args()
    seeds, limit = (2, 1.0) if args.quick else (args.seeds, args.time_limit)
    repeats = 1 if args.quick else args.repeats
    per_minute = {'1': [], '2': [], 'pool_2': []}
    rows = {}
    # interleaved, so that a change of the host's load hits every engine alike
    for _ in range(repeats):
        for jobs in (1, 2):
            result = campaign.run_campaign(seeds, first_seed=100, jobs=jobs, time_limit=limit,
                                           progress=None)
            if result.failures:
                raise SystemExit(f'failed cases: {result.failures}')
            per_minute[str(jobs)].append(60.0 * len(result.rows) / result.timing['wall_s'])
            rows[str(jobs)] = campaign.without_timing(result.rows)
            print(f'LocalCluster({jobs}): {len(result.rows)} cases in '
                  f'{result.timing["wall_s"]:.1f} s, {per_minute[str(jobs)][-1]:.1f} cases per '
                  f'minute', flush=True)
        pool_rows, wall = pool_run(campaign.make_cases(seeds, 100, time_limit=limit), 2)
        per_minute['pool_2'].append(60.0 * len(pool_rows) / wall)
        rows['pool_2'] = campaign.without_timing(pool_rows)
        print(f'process pool (2): {len(pool_rows)} cases in {wall:.1f} s, '
              f'{per_minute["pool_2"][-1]:.1f} cases per minute', flush=True)
        for kernel in ('numpy', 'compiled'):
            kernel_rows, wall = pool_run(with_kernel(campaign.make_cases(
                seeds, 100, time_limit=limit), kernel), 2)
            per_minute.setdefault(kernel, []).append(60.0 * len(kernel_rows) / wall)
            rows[kernel] = campaign.without_timing(kernel_rows)
            print(f'process pool (2), {kernel} kernel: {len(kernel_rows)} cases in {wall:.1f} s, '
                  f'{per_minute[kernel][-1]:.1f} cases per minute', flush=True)
    kernels_same = repr(rows['numpy']) == repr(rows['compiled'])
    ratio = statistics.median(per_minute['compiled']) / statistics.median(per_minute['numpy'])
    print(f'the same rows with both kernels: {kernels_same}; compiled over numpy {ratio:.2f}x',
          flush=True)
    figures = {f'cases_per_minute_{k}': round(statistics.median(v), 2)
               for k, v in per_minute.items()}
    figures['compiled_over_numpy'] = round(figures['cases_per_minute_compiled']
                                           / figures['cases_per_minute_numpy'], 2)
    figures['kernels_same_rows'] = kernels_same
    same = repr(rows['1']) == repr(rows['2']) == repr(rows['pool_2'])
    print(f'the same rows on all three: {same}; medians of {repeats} runs each: {figures}',
          flush=True)
    figures['speedup_2_over_1'] = round(figures['cases_per_minute_2']
                                        / figures['cases_per_minute_1'], 3)
    figures['dask_over_pool_2'] = round(figures['cases_per_minute_2']
                                        / figures['cases_per_minute_pool_2'], 3)
    figures['hours_1000_seeds_2_workers'] = round(2000 / figures['cases_per_minute_2'] / 60, 2)
    figures['same_rows'] = same
    figures['cases'] = len(pool_rows)
    figures['repeats'] = repeats
    print(json.dumps(figures))
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
