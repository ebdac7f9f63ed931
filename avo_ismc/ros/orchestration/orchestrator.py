"""
``orchestrator``: start the four nodes as separate processes, record the run, summarise it.

::

    orchestrator --method {ismc,avo} [--scenario FILE] [--seed N] [--output DIR]
                 [--time-limit S] [--realtime] [--domain-id N]
                 [--discovery-range {localhost,subnet}] [--waypoints FILE]
                 [--force-limit FX FY FZ] [--processes {node,vehicle,packed,host}]
                 [--fault KIND:VEHICLE@AT[+FOR] ...]

One vehicle flies in the root namespace, and each vehicle of a scenario with several
``vehicles`` in its own, in lockstep or in realtime
(:class:`avo_ismc.ros.orchestration.layout.Layout`); ``--processes host`` puts each
vehicle on a network host of its own (:mod:`avo_ismc.ros.orchestration.hosts`, needs root), and
``--fault`` rehearses a link cut, a stopped or a killed vehicle
(:mod:`avo_ismc.ros.orchestration.faults`).

A thin command over :func:`avo_ismc.ros.orchestration.run.run`, which documents what a run does.
The last line printed is ``bag: <bag directory>``. The exit code is 0 for a complete run, 1 if a
node died or the run failed (naming the node, with its last log lines), 2 for bad arguments, 130
when a second Ctrl-C stopped it at once.
"""

import argparse
import dataclasses
import math
import sys

from avo_ismc.core.method import METHOD_NAMES
from avo_ismc.core.scenario import load_scenario, ScenarioError
from avo_ismc.ros.orchestration.faults import parse_fault
from avo_ismc.ros.orchestration.run_config import (DISCOVERY_RANGES, load_waypoints,
                                                   PROCESS_LAYOUTS, RunConfig,
                                                   write_default_params)
from avo_ismc.ros.orchestration.supervisor import REQUESTABLE_DOMAINS, RunError


def build_parser():
    """Build the command-line interface."""
    p = argparse.ArgumentParser(prog='orchestrator', description=(
        'Start the guidance, controller, plant and obstacle nodes as separate processes on an '
        'isolated ROS domain, record the run to a rosbag2 MCAP bag and print its summary.'))
    p.add_argument('--method', choices=METHOD_NAMES, required=True,
                   help='ismc: proposed (filter + sliding mode); avo: original AVO baseline')
    p.add_argument('--scenario', metavar='FILE', help='scenario YAML (default: the paper\'s)')
    p.add_argument('--seed', type=int, metavar='N', help='seed of the guidance sampler')
    p.add_argument('--output', metavar='DIR', default='runs',
                   help='directory for the bag directories (default: ./runs)')
    p.add_argument('--time-limit', type=float, metavar='S',
                   help="simulated seconds (realtime: wall seconds); default: the scenario's")
    p.add_argument('--realtime', action='store_true',
                   help="wall-clock mode at 1 / dt_s (100 Hz) instead of lockstep simulated "
                   'time; a fleet shares that out among this machine\'s cores (--rate)')
    p.add_argument('--rate', type=float, metavar='HZ',
                   help="realtime: every node's rate, at most 1 / dt_s (default: 1 / dt_s, "
                   'for a fleet divided to fit this machine\'s cores)')
    p.add_argument('--domain-id', type=int, metavar='N',
                   help='ROS_DOMAIN_ID to use, 0..101 (default: a free one in 1..101; one that '
                   'another run holds is refused)')
    p.add_argument('--discovery-range', choices=DISCOVERY_RANGES, default='localhost',
                   help='ROS_AUTOMATIC_DISCOVERY_RANGE of the run: localhost (default), or '
                   'subnet to watch it from another machine')
    p.add_argument('--waypoints', metavar='FILE',
                   help='a YAML list of goals [x, y, z] flown one after another through '
                   'goal_pose; the run ends at the last one')
    p.add_argument('--force-limit', type=float, nargs=3, metavar=('FX', 'FY', 'FZ'),
                   help="the controller's per-axis actuator bound [N] (0: none on that axis)")
    p.add_argument('--processes', choices=PROCESS_LAYOUTS, default='node',
                   help='with several vehicles: node (default), every node its own process; '
                   "vehicle, each vehicle's three nodes in one process and executor; packed "
                   '(lockstep), the vehicles in as many such processes as there are cores, '
                   'with the stepper and the obstacle publisher; '
                   'host, as vehicle, each vehicle in a network namespace of its own on one '
                   'bridge (needs root)')
    p.add_argument('--fault', action='append', default=[], metavar='KIND:VEHICLE@AT[+FOR]',
                   help='realtime fleet: at AT s of the run, cut VEHICLE\'s link (cut, host '
                   'layout), stop its process (stop) for FOR s, or kill it (kill); repeatable, '
                   'e.g. cut:uav2@3+1 stop:uav1@4+0.5 kill:uav3@5')
    return p


def config_from_args(args) -> RunConfig:
    """Check the arguments and build the run's configuration; ValueError says what is wrong."""
    if args.time_limit is not None and not (math.isfinite(args.time_limit)
                                            and args.time_limit > 0):
        raise ValueError(f'--time-limit must be > 0, got {args.time_limit}')
    if args.force_limit and not all(math.isfinite(x) and x >= 0 for x in args.force_limit):
        raise ValueError(f'--force-limit values must be finite and >= 0, got {args.force_limit}')
    if args.domain_id is not None and args.domain_id not in REQUESTABLE_DOMAINS:
        raise ValueError(f'--domain-id must be in {REQUESTABLE_DOMAINS.start}..'
                         f'{REQUESTABLE_DOMAINS.stop - 1}, got {args.domain_id}')
    if args.seed is not None and args.seed < 0:
        raise ValueError('--seed must be >= 0')
    if args.processes == 'host':
        from avo_ismc.ros.orchestration.hosts import HostError, require_root
        try:
            require_root()
        except HostError as exc:
            raise ValueError(str(exc)) from None
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise ValueError(str(exc)) from None
    waypoints = load_waypoints(args.waypoints) if args.waypoints else ()
    faults = tuple(parse_fault(text) for text in args.fault)
    if waypoints:       # the run ends at the last one: that is the vehicle's target
        try:
            scenario = scenario.with_target(waypoints[-1])
        except ValueError:
            raise ValueError('--waypoints flies one vehicle; a scenario with vehicles has '
                             'their targets') from None
    if args.seed is not None:
        guidance = dataclasses.replace(scenario.params.guidance, seed=args.seed)
        scenario = dataclasses.replace(
            scenario, params=dataclasses.replace(scenario.params, guidance=guidance))
    return RunConfig(method=args.method, scenario=scenario,
                     scenario_source=args.scenario or 'paper scenario', realtime=args.realtime,
                     time_limit_s=args.time_limit,
                     force_limit_n=tuple(args.force_limit) if args.force_limit else None,
                     domain_id=args.domain_id, output_dir=args.output,
                     processes=args.processes, discovery_range=args.discovery_range,
                     waypoints=waypoints, faults=faults, rate_hz=args.rate)


def main(argv=None):
    """Entry point of the ``orchestrator`` executable."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--write-default-params'] and len(argv) == 2:
        write_default_params(argv[1])
        return 0
    args = build_parser().parse_args(argv)
    try:
        config = config_from_args(args)
    except ValueError as exc:
        print(f'orchestrator: {exc}', file=sys.stderr)
        return 2
    from avo_ismc.ros.orchestration.run import run
    try:
        return run(config).code
    except RunError as exc:
        print(f'orchestrator: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:       # a Ctrl-C while the summary was read back
        return 130


if __name__ == '__main__':
    sys.exit(main())
