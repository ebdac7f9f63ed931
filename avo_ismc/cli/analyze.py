"""
``analyze``: metrics, the paper's figures and method comparisons from recorded bags; campaigns.

::

    analyze BAG [BAG ...] [--out DIR] [--tolerance M]
    analyze --campaign N [--seed S] [--jobs J] [--dds] [--time-limit S] [--out DIR]

With bags it reads only the bags (the topics, and the run's ``avo_ismc.run`` metadata record
for the target, v_max and the radii). For each bag it writes ``<out>/<bag name>/metrics.json`` and
``figure.png`` (the layout of the paper's Figure 3 for an ismc run, Figure 4 for a baseline run)
and prints a table. Given one bag of each method it also writes ``comparison.md`` and
``comparison.png``.

With ``--campaign N`` it runs seeds S..S+N-1 with both methods (in process; ``--dds`` runs each
case through the orchestrator) and writes ``campaign.csv`` and ``campaign.md``.
"""

import argparse
import json
import os
import sys

from avo_ismc import analysis


def build_parser():
    """Build the command-line interface."""
    p = argparse.ArgumentParser(prog='analyze', description=(
        'Analyse recorded runs (metrics, the paper\'s Figures 3 and 4, comparison), or run a '
        'seeded Monte Carlo campaign of both methods.'))
    p.add_argument('bags', nargs='*', metavar='BAG', help='rosbag2 bag directories')
    p.add_argument('--out', metavar='DIR', default='analysis', help='output directory')
    p.add_argument('--tolerance', type=float, default=0.1, metavar='M',
                   help='distance to the target that counts as reached [m] (default 0.1)')
    p.add_argument('--campaign', type=int, metavar='N', help='run N seeded cases per method')
    p.add_argument('--seed', type=int, default=0, metavar='S', help='first seed (default 0)')
    p.add_argument('--jobs', type=int, default=2, metavar='J', help='parallel processes')
    p.add_argument('--dds', action='store_true', help='campaign cases through the orchestrator')
    p.add_argument('--time-limit', type=float, metavar='S', help='campaign: simulated seconds')
    return p


def _analyse_bags(args):
    from avo_ismc.bag_io import read_run
    columns, series = [], {}
    for bag in args.bags:
        name = os.path.basename(os.path.normpath(bag))
        try:
            rec = read_run(bag)
            metrics = analysis.metrics_of_recording(rec, args.tolerance)
        except (OSError, ValueError, KeyError) as exc:
            print(f'analyze: {bag}: cannot analyse: {exc}', file=sys.stderr)
            return 2
        out = os.path.join(args.out, name)
        os.makedirs(out, exist_ok=True)
        analysis.write_json(metrics, os.path.join(out, 'metrics.json'))
        s = analysis.series_of_recording(rec)
        analysis.method_figure(s, os.path.join(out, 'figure.png'))
        columns.append((f'{metrics["method"]} ({name})', metrics))
        series.setdefault(metrics['method'], s)
        print(f'{bag}: {out}/metrics.json, {out}/figure.png')
    print(analysis.format_table(columns))
    methods = [m['method'] for _, m in columns]
    if len(columns) == 2 and sorted(methods) == ['avo', 'ismc']:
        with open(os.path.join(args.out, 'comparison.md'), 'w', encoding='utf-8') as f:
            f.write(analysis.format_table(columns, markdown=True) + '\n')
        analysis.comparison_figure(series, os.path.join(args.out, 'comparison.png'))
        print(f'comparison: {args.out}/comparison.md, {args.out}/comparison.png')
    return 0


def _campaign(args):
    from avo_ismc import campaign
    os.makedirs(args.out, exist_ok=True)
    dds_dir = os.path.abspath(os.path.join(args.out, 'dds')) if args.dds else None
    rows = campaign.run_campaign(args.campaign, args.seed, args.jobs, dds_dir, args.time_limit)
    campaign.write_csv(rows, os.path.join(args.out, 'campaign.csv'))
    agg = campaign.aggregate(rows)
    table = campaign.markdown_table(agg)
    command = ' '.join(['analyze'] + sys.argv[1:]) if sys.argv[0].endswith('analyze') else ''
    with open(os.path.join(args.out, 'campaign.md'), 'w', encoding='utf-8') as f:
        f.write(f'Seeds {args.seed}..{args.seed + args.campaign - 1}, '
                f'{"DDS (orchestrator)" if args.dds else "in-process reference loop"}'
                + (f'; `{command}`' if command else '') + '\n\n' + table + '\n')
    with open(os.path.join(args.out, 'campaign.json'), 'w', encoding='utf-8') as f:
        json.dump(agg, f, indent=2)
    print(table)
    print(f'campaign: {args.out}/campaign.csv, {args.out}/campaign.md')
    return 0


def main(argv=None):
    """Entry point of the ``analyze`` executable."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.campaign is not None:
        if args.bags:
            parser.error('give either bags or --campaign, not both')
        if args.campaign < 1 or args.jobs < 1 or args.seed < 0:
            parser.error('--campaign and --jobs must be >= 1, --seed >= 0')
        if args.time_limit is not None and not args.time_limit > 0:
            parser.error('--time-limit must be > 0')
        return _campaign(args)
    if not args.bags:
        parser.error('give at least one bag directory, or --campaign N')
    if not args.tolerance > 0:
        parser.error('--tolerance must be > 0')
    return _analyse_bags(args)


if __name__ == '__main__':
    sys.exit(main())
