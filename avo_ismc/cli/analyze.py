"""
``analyze``: metrics, figures and comparisons of recorded flights, re-decisions, campaigns.

::

    analyze BAG [BAG ...] [--out DIR] [--tolerance M] [--odom TOPIC ...] [--obstacles TOPIC]
            [--command TOPIC ...] [--world-frame FRAME] [--params FILE]
    analyze --redecide BAG [--params FILE] [--kernel {compiled,numpy}] [--out DIR] [...]
    analyze --campaign N [--seed S] [--jobs J | --scheduler tcp://HOST:PORT] [--dds]
            [--time-limit S] [--vehicles V] [--out DIR]

A bag is any rosbag2 recording that rosbags reads (:mod:`avo_ismc.bag.storage`): one the
orchestrator recorded, or one of your own flight (``ros2 bag record``). The vehicles, their
commands and the obstacles are found by type and name, or named with ``--odom``,
``--command`` (each repeatable, one per vehicle) and ``--obstacles``
(:mod:`avo_ismc.bag.layout`); every input must be in ``--world-frame``; the method's
parameters come from ``--params`` (a node parameters file), from the bag, or are the defaults
(:mod:`avo_ismc.bag.run_parameters`). For each bag it writes ``<out>/<bag name>/metrics.json``
(the run's metrics, and under ``flight`` each vehicle's clearance, speed, tracking and input
ages: :mod:`avo_ismc.flight_report`) and ``figure.png`` (for a run of the orchestrator with one
vehicle the layout of the paper's Figure 3 for ismc, Figure 4 for the baseline; for several,
the 3-D trajectories with a top view; for another recorder's flight its path, speeds,
clearance and tracking error), and prints a table and each vehicle's figures. Given one bag of
each method it also writes ``comparison.md`` and ``comparison.png``.

With ``--redecide`` it runs the guidance in process, open loop, on the bag's own odometry and
obstacles at their stamps, with the bag's parameters or ``--params``, and writes what it would
have commanded beside what was commanded (``redecide.csv``, ``redecide.png``,
``redecide.json``: :mod:`avo_ismc.bag.redecide`).

With ``--campaign N`` it runs seeds S..S+N-1 with both methods (in process; ``--dds`` runs each
case through the orchestrator), each case a task of a Dask cluster: the one at ``--scheduler``,
or a local one of ``--jobs`` worker processes; with ``--vehicles V`` each case is a swap of V
vehicles among that seed's obstacles. It writes ``campaign.csv``, ``campaign.md`` and
``campaign.json``, and exits 1 if a case failed (after a retry), naming its seed and method.

A bag that cannot be read, an option that names a topic the bag lacks or of another type, and
a bag without a vehicle's odometry exit 2 with one line that says why.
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
    p.add_argument('bags', nargs='*', metavar='BAG',
                   help='rosbag2 bags: directories, or .mcap or .db3 files')
    p.add_argument('--out', metavar='DIR', default='analysis', help='output directory')
    p.add_argument('--tolerance', type=float, default=0.1, metavar='M',
                   help='distance to the target that counts as reached [m] (default 0.1)')
    p.add_argument('--odom', action='append', default=[], metavar='TOPIC',
                   help="a vehicle's nav_msgs/Odometry (repeatable; default: every Odometry "
                        'topic but obstacles/odom, one vehicle per namespace)')
    p.add_argument('--obstacles', metavar='TOPIC',
                   help='the obstacles: a sensor_msgs/PointCloud2 (default: obstacles/cloud, '
                        'or the one cloud that is not a peer_state)')
    p.add_argument('--command', action='append', default=[], metavar='TOPIC',
                   help="a vehicle's cmd_vel (geometry_msgs/TwistStamped), one per --odom in "
                        "its order (default: cmd_vel in the vehicle's namespace)")
    p.add_argument('--world-frame', metavar='FRAME',
                   help="the frame every input must be in (default: the guidance's world_frame"
                        ' parameter, world)')
    p.add_argument('--params', metavar='FILE',
                   help='a node parameters file (as --ros-args --params-file takes): the '
                        "method's parameters, before the bag's own and the defaults")
    p.add_argument('--redecide', action='store_true',
                   help='re-decide the recorded flight in process with the bag\'s or --params '
                        'parameters, and compare with the recorded commands')
    p.add_argument('--kernel', choices=('compiled', 'numpy'),
                   help='--redecide: who decides (default: the parameters\' kernel)')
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


def _read(args, bag, keep='auto'):
    from avo_ismc.bag.flight import read_flight
    return read_flight(bag, odom=tuple(args.odom), obstacles=args.obstacles,
                       commands=tuple(args.command), world_frame=args.world_frame,
                       params_file=args.params, keep_obstacles=keep)


def _analyse_bags(args):
    from avo_ismc.bag.storage import BagError
    from avo_ismc.core.metrics import fleet_lines, run_metrics
    from avo_ismc.flight_report import flight_figure, flight_lines, flight_summary
    columns, runs = [], {}
    for bag in args.bags:
        name = os.path.splitext(os.path.basename(os.path.normpath(bag)))[0]
        try:
            flight = _read(args, bag)
            rec = flight.run
            metrics = run_metrics(rec, args.tolerance)
        except (BagError, OSError, ValueError, KeyError) as exc:
            print(f'analyze: {bag}: cannot analyse: {exc}', file=sys.stderr)
            return 2
        metrics['flight'] = flight_summary(flight, metrics)
        out = os.path.join(args.out, name)
        os.makedirs(out, exist_ok=True)
        analysis.write_json(metrics, os.path.join(out, 'metrics.json'))
        if flight.own:
            analysis.figure(rec, os.path.join(out, 'figure.png'), metrics)
        else:
            flight_figure(rec, os.path.join(out, 'figure.png'), metrics['flight'])
        columns.append((f'{metrics["method"]} ({name})', metrics))
        runs.setdefault(metrics['method'], rec)
        print(f'{bag}: {out}/metrics.json, {out}/figure.png')
        print('\n'.join(flight_lines(metrics['flight'])))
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
    if args.command and len(args.command) != len(args.odom):
        parser.error('give one --command per --odom, in the same order')
    if args.redecide:
        if len(args.bags) != 1:
            parser.error('--redecide takes one bag')
        from avo_ismc.bag.redecide import main_redecide
        return main_redecide(args)
    if args.kernel:
        parser.error('--kernel is an option of --redecide')
    return _analyse_bags(args)


if __name__ == '__main__':
    sys.exit(main())
