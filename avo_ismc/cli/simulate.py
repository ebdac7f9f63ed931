"""
``simulate``: the in-process reference loop of both methods on a scenario, with a summary.

Example::

    ros2 run avo_ismc simulate                       # the paper's scenario, both methods
    ros2 run avo_ismc simulate --method ismc --scenario my.yaml --json out.json

A scenario with ``vehicles`` runs every vehicle together and adds the pairwise clearance and
each vehicle's figures to the summary.
"""

import argparse
import json
import math
import sys

from avo_ismc.core.method import get_method, METHOD_NAMES
from avo_ismc.core.metrics import format_summary, summarize
from avo_ismc.core.scenario import ScenarioError, default_scenario_path, load_scenario
from avo_ismc.core.simulation import run_reference


def build_parser():
    """Build the command-line interface."""
    p = argparse.ArgumentParser(
        prog='simulate',
        description='Run the in-process reference closed loop (guidance -> filter -> '
                    'controller -> plant) for each method and print its run summary.')
    p.add_argument('--scenario', metavar='FILE',
                   help='scenario YAML (default: the installed paper scenario)')
    p.add_argument('--method', choices=METHOD_NAMES + ('both',), default='both',
                   help='ismc: proposed; avo: original AVO baseline (default: both)')
    p.add_argument('--minimizer', choices=('uniform', 'refined'),
                   help="override the scenario's guidance.minimizer")
    p.add_argument('--time-limit', type=float, metavar='S',
                   help="override the scenario's simulation.t_final_s")
    p.add_argument('--json', metavar='FILE', help='also write the summaries as JSON')
    return p


def _override_minimizer(scenario, minimizer):
    import dataclasses
    guidance = dataclasses.replace(scenario.params.guidance, minimizer=minimizer)
    params = dataclasses.replace(scenario.params, guidance=guidance)
    return dataclasses.replace(scenario, params=params)


def main(argv=None):
    """Entry point of the ``simulate`` executable."""
    args = build_parser().parse_args(argv)
    if args.time_limit is not None and not (math.isfinite(args.time_limit)
                                            and args.time_limit > 0):
        print(f'simulate: --time-limit must be > 0, got {args.time_limit}', file=sys.stderr)
        return 2
    try:
        path = args.scenario or default_scenario_path()
        scenario = load_scenario(path)
    except ScenarioError as exc:
        print(f'simulate: {exc}', file=sys.stderr)
        return 2
    if args.minimizer:
        scenario = _override_minimizer(scenario, args.minimizer)
    print(f'scenario: {path} ({scenario.name}, {len(scenario.obstacles)} obstacles, '
          f'minimizer {scenario.params.guidance.minimizer}, '
          f'dt {scenario.params.simulation.dt_s} s)')
    methods = METHOD_NAMES if args.method == 'both' else (args.method,)
    summaries = []
    for method in methods:
        result = run_reference(scenario, method, t_final_s=args.time_limit)
        summary = summarize(result)
        summaries.append(summary)
        print(format_summary(summary, get_method(method).label))
        print(f'  wall time per step    : {1e3 * summary.wall_time_s / max(1, summary.steps):.2f}'
              f' ms (real-time factor {result.t[-1] / max(summary.wall_time_s, 1e-9):.2f})',
              flush=True)
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump({'scenario': path, 'runs': [s.as_dict() for s in summaries]},
                      f, indent=2, allow_nan=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
