"""
Collision and speed-bound rates of both methods over seeded scenarios (reference loop).

Usage: python benchmarks/seed_sweep.py [--seeds 20] [--first-seed 0] [--jobs 2]
                                       [--safety-margin M]

Each seed draws a scenario with :func:`avo_ismc.core.generators.generate_scenario` (the paper's
settings, obstacles from that seed) and runs both methods in process. ``--safety-margin``
overrides ``guidance.safety_margin_m`` (default: the scenario's, the derived 1.03 mm; 0 gives
the paper's unmargined AVO). Prints one row per run, then the rates side by side.
"""

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from avo_ismc.core.generators import generate_scenario  # noqa: E402
from avo_ismc.core.metrics import summarize  # noqa: E402
from avo_ismc.core.simulation import run_reference  # noqa: E402


def _run(job):
    seed, method, margin = job
    scenario = generate_scenario(seed=seed)
    if margin is not None:
        guidance = dataclasses.replace(scenario.params.guidance, safety_margin_m=margin)
        params = dataclasses.replace(scenario.params, guidance=guidance)
        scenario = dataclasses.replace(scenario, params=params)
    return seed, summarize(run_reference(scenario, method))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, default=20)
    parser.add_argument('--first-seed', type=int, default=0)
    parser.add_argument('--jobs', type=int, default=2)
    parser.add_argument('--safety-margin', type=float, metavar='M')
    args = parser.parse_args()
    jobs = [(s, m, args.safety_margin)
            for s in range(args.first_seed, args.first_seed + args.seeds) for m in ('ismc', 'avo')]
    rows = {}
    print(f'{"seed":>4} {"method":>6} {"reached":>7} {"t_goal":>7} {"clear_mm":>9} '
          f'{"coll":>5} {"vmax":>7} {"max_s":>7} {"empty":>5}', flush=True)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for seed, s in pool.map(_run, jobs):
            rows[(seed, s.method)] = s
            print(f'{seed:>4} {s.method:>6} {str(s.reached):>7} {s.time_to_target_s:>7.2f} '
                  f'{s.min_clearance_m * 1e3:>9.3f} {s.collision_steps:>5} '
                  f'{s.max_speed_mps:>7.4f} {s.max_s_norm_mps:>7.4f} '
                  f'{s.empty_set_decisions:>5}', flush=True)
    n = args.seeds
    print()
    print('| method | runs with a collision | runs above v_max | mean collision steps '
          '| deepest penetration [mm] | max speed [m/s] |')
    print('|---|---|---|---|---|---|')
    for m in ('ismc', 'avo'):
        runs = [rows[(s, m)] for s in range(args.first_seed, args.first_seed + n)]
        coll = sum(r.collision_steps > 0 for r in runs)
        over = sum(r.max_speed_mps > r.v_max_mps for r in runs)
        print(f'| {m} | {coll}/{n} | {over}/{n} | '
              f'{sum(r.collision_steps for r in runs) / n:.1f} | '
              f'{max(r.max_penetration_m for r in runs) * 1e3:.3f} | '
              f'{max(r.max_speed_mps for r in runs):.4f} |')


if __name__ == '__main__':
    main()
