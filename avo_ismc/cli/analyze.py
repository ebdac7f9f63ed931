"""
``analyze``: metrics, the paper's figures and method comparisons from recorded bags; campaigns.

::

    analyze BAG [BAG ...] [--out DIR] [--tolerance M]
    analyze --campaign N [--seed S] [--jobs J | --scheduler tcp://HOST:PORT] [--dds]
            [--time-limit S] [--vehicles V] [--out DIR]

A bag of several vehicles also gets the pair clearances and each vehicle's figures in its
metrics, and its figure shows the 3-D trajectories with a top view.

With bags it reads only the bags (the topics, and the run's ``avo_ismc.run`` metadata record
for the target, v_max and the radii). For each bag it writes ``<out>/<bag name>/metrics.json`` and
``figure.png`` (for one vehicle the layout of the paper's Figure 3 for an ismc run, Figure 4 for
a baseline run) and prints a table. Given one bag of each method it also writes
``comparison.md`` and ``comparison.png``.

With ``--campaign N`` it runs seeds S..S+N-1 with both methods (in process; ``--dds`` runs each
case through the orchestrator), each case a task of a Dask cluster: the one at ``--scheduler``,
or a local one of ``--jobs`` worker processes; with ``--vehicles V`` each case is a swap of V
vehicles among that seed's obstacles. It writes ``campaign.csv``, ``campaign.md`` and
``campaign.json``, and exits 1 if a case failed (after a retry), naming its seed and method.
"""

import argparse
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
    p.add_argument('--jobs', type=int, default=2, metavar='J',
                   help='campaign: worker processes of the local Dask cluster (default 2)')
    p.add_argument('--scheduler', metavar='ADDRESS',
                   help='campaign: run the cases on the Dask cluster of this scheduler '
                        '(tcp://HOST:PORT) instead of a local one')
    p.add_argument('--dds', action='store_true', help='campaign cases through the orchestrator')
    p.add_argument('--time-limit', type=float, metavar='S', help='campaign: simulated seconds')
    p.add_argument('--vehicles', type=int, metavar='V',
                   help='campaign: each case a swap of V vehicles among its obstacles')
    return p


def _analyse_bags(args):
    from avo_ismc.bag.reader import read_run
    from avo_ismc.core.metrics import fleet_lines, run_metrics
    columns, runs = [], {}
    for bag in args.bags:
        name = os.path.basename(os.path.normpath(bag))
        try:
            rec = read_run(bag)
            metrics = run_metrics(rec, args.tolerance)
        except (OSError, ValueError, KeyError) as exc:
            print(f'analyze: {bag}: cannot analyse: {exc}', file=sys.stderr)
            return 2
        out = os.path.join(args.out, name)
        os.makedirs(out, exist_ok=True)
        analysis.write_json(metrics, os.path.join(out, 'metrics.json'))
        analysis.figure(rec, os.path.join(out, 'figure.png'), metrics)
        columns.append((f'{metrics["method"]} ({name})', metrics))
        runs.setdefault(metrics['method'], rec)
        print(f'{bag}: {out}/metrics.json, {out}/figure.png')
    print(analysis.format_table(columns))
    for title, metrics in columns:
        if 'fleet' in metrics:
            print('\n'.join([f'{title}:'] + fleet_lines(metrics['fleet'])))
    methods = [m['method'] for _, m in columns]
    if len(columns) == 2 and sorted(methods) == ['avo', 'ismc']:
        with open(os.path.join(args.out, 'comparison.md'), 'w', encoding='utf-8') as f:
            f.write(analysis.format_table(columns, markdown=True) + '\n')
        analysis.comparison_figure(runs, os.path.join(args.out, 'comparison.png'))
        print(f'comparison: {args.out}/comparison.md, {args.out}/comparison.png')
    return 0


def _campaign(args):
    from avo_ismc import campaign
    os.makedirs(args.out, exist_ok=True)
    # a local cluster's workers share this filesystem: their --dds bags go under --out; a
    # remote worker keeps none (each case's bag is in a temporary directory on its host)
    bag_root = (os.path.abspath(os.path.join(args.out, 'dds'))
                if args.dds and not args.scheduler else None)
    try:
        result = campaign.run_campaign(args.campaign, args.seed, args.jobs, args.dds, bag_root,
                                       args.time_limit, args.scheduler,
                                       vehicles=args.vehicles)
    except OSError as exc:          # no scheduler at that address
        print(f'analyze: campaign: cannot reach the scheduler {args.scheduler}: {exc}',
              file=sys.stderr)
        return 2
    campaign.write_csv(result.rows, os.path.join(args.out, 'campaign.csv'))
    record = campaign.campaign_record(result, args.seed, args.campaign, args.dds,
                                      args.time_limit)
    table = campaign.markdown_table(record['methods'])
    command = ' '.join(['analyze'] + sys.argv[1:]) if sys.argv[0].endswith('analyze') else ''
    failed = ''.join(f'- seed {f["seed"]} {f["method"]}: {f["error"]}\n'
                     for f in result.failures)
    with open(os.path.join(args.out, 'campaign.md'), 'w', encoding='utf-8') as f:
        f.write(f'Seeds {args.seed}..{args.seed + args.campaign - 1}, '
                f'{"DDS (orchestrator)" if args.dds else "in-process reference loop"}'
                + (f'; `{command}`' if command else '') + '\n\n' + table + '\n'
                + (f'\nFailed cases (not in the table):\n\n{failed}' if failed else ''))
    analysis.write_json(record, os.path.join(args.out, 'campaign.json'))
    print(table)
    timing = result.timing
    print(f'campaign: {len(result.rows)} cases in {timing["wall_s"]:.1f} s '
          f'({timing["cases_per_minute"] or 0:.1f} per minute) on {timing["workers"]} '
          f'workers ({timing["scheduler"]}); {args.out}/campaign.csv, {args.out}/campaign.md, '
          f'{args.out}/campaign.json')
    if result.failures:
        print(f'analyze: campaign: {len(result.failures)} cases failed:\n{failed}',
              file=sys.stderr, end='')
        return 1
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
        if args.scheduler is not None and '://' not in args.scheduler:
            parser.error(f'--scheduler must be an address like tcp://HOST:PORT, '
                         f'got {args.scheduler!r}')
        if args.time_limit is not None and not args.time_limit > 0:
            parser.error('--time-limit must be > 0')
        if args.vehicles is not None and args.vehicles < 2:
            parser.error('--vehicles must be >= 2')
        return _campaign(args)
    if not args.bags:
        parser.error('give at least one bag directory, or --campaign N')
    if not args.tolerance > 0:
        parser.error('--tolerance must be > 0')
    return _analyse_bags(args)


if __name__ == '__main__':
    sys.exit(main())
