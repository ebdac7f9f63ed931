"""
``analyze`` of long realtime flights: peak memory and seconds per MB, for 1 and 10 minutes.

Usage (from the repository, in the workspace environment)::

    bash scripts/env.sh python benchmarks/analyze_memory.py [--minutes 1 10] [--obstacles N]
        [--baseline REV] [--keep DIR] [--quick]

Each bag is a realtime recording as the orchestrator writes it (its run record, every topic of
the interface at its realtime rate, stamps on a 100 Hz timer with jitter, log times a little
after them), of a vehicle flying back and forth along the corridor of
``benchmarks/guidance.py``'s scene of ``--obstacles`` (1,000) obstacles, the obstacles moving
as the scene says: the data of an ``orchestrator --realtime`` run of that length, written
without flying it (a 10-minute realtime run would take 10 minutes and both cores).

For each bag it runs ``analyze BAG`` in a process of its own under ``/usr/bin/time`` and
reports its peak resident memory, its wall time and the seconds per MB of bag. With
``--baseline REV`` it runs that revision's ``analyze`` (from a git worktree) on the 1-minute
bag too, the "today" of the issue (c42fea3 held 9 MB per MB of bag), and gives the ratio of
the two speeds per MB. ``--quick`` writes 10 s and 1 minute at 200 obstacles, to check that it
works. The last line is one JSON object: ``peak_mb_<m>min``, ``s_per_mb_<m>min``,
``bag_mb_<m>min``, and with a baseline ``baseline_peak_mb_1min``, ``baseline_s_per_mb_1min``.
"""

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, '..'))
sys.path.insert(0, REPO)
sys.path.insert(0, HERE)

from avo_ismc.bag.recording import BagWriter, RUN_METADATA  # noqa: E402
from avo_ismc.ros.orchestration.run import run_metadata  # noqa: E402
from avo_ismc.ros.orchestration.run_config import node_parameters, RunConfig  # noqa: E402
from avo_ismc.ros.wire import cdr, conversions  # noqa: E402
from avo_ismc.ros.wire.interface import recorded_topics  # noqa: E402

STEP_NS = 10_000_000
#: the plant's timer start, as a realtime run's stamps are wall-clock times
T0_NS = 1_797_000_000_000_000_000


def write_bag(path, seconds, n_obstacles, seed=0):
    """Write a realtime bag of ``seconds`` at 100 Hz among ``n_obstacles`` (module docstring)."""
    import guidance
    from rclpy.serialization import serialize_message
    from visualization_msgs.msg import MarkerArray
    scenario = guidance.scaled_scenario(n_obstacles)
    config = RunConfig('ismc', scenario, f'{n_obstacles} obstacles', realtime=True,
                       time_limit_s=seconds, output_dir=os.path.dirname(path))
    params = node_parameters(config, 'scenario.yaml')
    field = scenario.obstacle_field()
    ids = np.arange(len(field))
    rng = np.random.default_rng(seed)
    (vehicle,) = scenario.vehicles
    length = float(vehicle.target_position_m[0])
    with BagWriter(path) as w:
        for t in recorded_topics(realtime=True):
            w.add_topic('/' + t.name.lstrip('/'), t.type_name)
        w.add_metadata(RUN_METADATA, run_metadata(config, params))
        w.write('/obstacles/names', cdr.write_diagnostic_array(
            T0_NS, 'world', [(0, 'avo_ismc/obstacle_names', '', 'obstacle_publisher',
                              [(str(i), name) for i, name in enumerate(field.ids)])]), T0_NS)
        w.write('/plant/status', serialize_message(conversions.plant_status(
            T0_NS, False, 'running', 0)), T0_NS)
        omega = 1.4 / (0.5 * length)                # back and forth at up to 1.4 m/s
        for k in range(int(round(seconds * 100))):
            t = k * 0.01
            jitter = int(rng.integers(0, 2_000_000))
            stamp = T0_NS + k * STEP_NS + jitter
            log = stamp + 400_000
            r = np.array([0.5 * length * (1 - math.cos(omega * t)), 1.5 * math.sin(0.3 * t),
                          5.0])
            v = np.array([0.5 * length * omega * math.sin(omega * t), 0.45 * math.cos(0.3 * t),
                          0.0])
            v_bar = v + rng.normal(0.0, 0.005, 3)
            w.write('/odom', cdr.write_odometry(stamp, 'world', 'base_link', r, v), log)
            cloud_ns = T0_NS + k * STEP_NS - 3_000_000   # the tracker's, 3 ms before
            pos, vel = field.state(max(t - 0.003, 0.0))
            w.write('/obstacles/cloud', conversions.obstacle_cloud_cdr(
                cloud_ns, ids, pos, vel, field.radius), cloud_ns + 300_000)
            decided = stamp + 1_500_000
            for topic, vec in (('/cmd_vel', v_bar), ('/target_vel', v_bar)):
                w.write(topic, cdr.write_vector_pair(decided, 'world', vec), decided + 100_000)
            w.write('/cmd_accel', cdr.write_vector_pair(decided, 'world', (0.0, 0.0, 0.0)),
                    decided + 100_000)
            w.write('/peer_state', conversions.peer_state_cdr(
                decided, r, v, v_bar, np.zeros(3), 0.5, 0.5, 'ismc', 'world'), decided + 1)
            w.write('/guidance/status', conversions.decision_status_cdr(
                decided, True, math.inf, 200, n_obstacles, 'ismc', 1.5, 0.5, extra={
                    'odom_age_ms': f'{(decided - stamp) * 1e-6:.3f}',
                    'obstacles_age_ms': f'{(decided - cloud_ns) * 1e-6:.3f}',
                    'latency_ms': '1.600', 'stale_inputs': ''}), decided + 200_000)
            forced = stamp + 2_500_000
            w.write('/wrench', cdr.write_vector_pair(forced, 'world', (0.1, -0.1, 9.81)),
                    forced + 100_000)
            w.write('/disturbance', cdr.write_vector_pair(stamp, 'world', (0.6, -0.6, 0.6)),
                    log)
            w.write('/controller/status', conversions.controller_status_cdr(
                forced, False, 0, 0, False, extra={'latency_ms': '2.500'}), forced + 200_000)
            j = k % n_obstacles                      # one obstacle's odometry per update
            w.write('/obstacles/odom', cdr.write_odometry(cloud_ns, 'world', field.ids[j],
                                                          pos[j], vel[j]), cloud_ns + 400_000)
            if k % 100 == 0:                         # the 1 Hz topics
                markers = MarkerArray(markers=[conversions.sphere_marker(
                    cloud_ns, field.ids[i], i, pos[i], field.radius[i])
                    for i in range(n_obstacles)])
                w.write('/obstacles/markers', serialize_message(markers), cloud_ns + 500_000)
                w.write('/vehicle/markers', serialize_message(conversions.vehicle_markers(
                    decided, r, v, v_bar, vehicle.target_position_m, 0.5)), decided + 1)
    return path


def measure(bag, out, env, repo=REPO):
    """Run ``analyze BAG`` from ``repo`` under /usr/bin/time; return (peak MB, wall s)."""
    cmd = ['/usr/bin/time', '-f', '%M', sys.executable, '-m', 'avo_ismc.cli.analyze', bag,
           '--out', out]
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f'analyze failed on {bag}:\n{proc.stdout}\n{proc.stderr}')
    peak_kb = int(proc.stderr.strip().splitlines()[-1])
    return peak_kb / 1024.0, wall


def bag_mb(path):
    """Return the size of a bag directory [MB]."""
    return sum(os.path.getsize(os.path.join(path, f)) for f in os.listdir(path)
               if os.path.isfile(os.path.join(path, f))) / 1e6


def _env(repo):
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([repo] + [p for p in env.get('PYTHONPATH', '').split(
        os.pathsep) if p and not p.startswith(REPO)])
    return env


def main(argv=None):
    """Write the bags, analyse each, print the figures and the JSON line."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--minutes', type=float, nargs='+', default=[1.0, 10.0])
    p.add_argument('--obstacles', type=int, default=1000)
    p.add_argument('--baseline', metavar='REV',
                   help='also run this revision\'s analyze on the shortest bag')
    p.add_argument('--keep', metavar='DIR', help='write the bags here and keep them')
    p.add_argument('--quick', action='store_true')
    args = p.parse_args(argv)
    if args.quick:
        args.minutes, args.obstacles = [1 / 6, 1.0], 200
    root = args.keep or tempfile.mkdtemp(prefix='avo_ismc_analyze_')
    os.makedirs(root, exist_ok=True)
    out = {'obstacles': args.obstacles}
    try:
        baseline_repo = None
        if args.baseline:
            baseline_repo = os.path.join(root, 'baseline')
            if not os.path.isdir(baseline_repo):
                subprocess.run(['git', 'worktree', 'add', '--detach', baseline_repo,
                                args.baseline], cwd=REPO, check=True, capture_output=True)
        for minutes in sorted(args.minutes):
            name = f'{minutes:g}min'.replace('.', '_')
            bag = os.path.join(root, f'flight_{name}')
            if not os.path.isdir(bag):
                start = time.perf_counter()
                write_bag(bag, minutes * 60.0, args.obstacles)
                print(f'{name}: wrote {bag} ({bag_mb(bag):.1f} MB) in '
                      f'{time.perf_counter() - start:.1f} s', flush=True)
            size = bag_mb(bag)
            peak, wall = measure(bag, os.path.join(root, 'out'), _env(REPO))
            out.update({f'bag_mb_{name}': size, f'peak_mb_{name}': peak,
                        f'wall_s_{name}': wall, f's_per_mb_{name}': wall / size})
            print(f'{name}: {size:.1f} MB bag, analyze peak {peak:.0f} MB, {wall:.1f} s '
                  f'({wall / size:.3f} s per MB)', flush=True)
            if baseline_repo and minutes == min(args.minutes):
                peak_b, wall_b = measure(bag, os.path.join(root, 'out_baseline'),
                                         _env(baseline_repo), baseline_repo)
                out.update({f'baseline_peak_mb_{name}': peak_b,
                            f'baseline_s_per_mb_{name}': wall_b / size,
                            f'speed_vs_baseline_{name}': wall_b / wall})
                print(f'{name}: baseline {args.baseline}: peak {peak_b:.0f} MB, {wall_b:.1f} s '
                      f'({wall_b / size:.3f} s per MB)', flush=True)
    finally:
        if args.baseline and os.path.isdir(os.path.join(root, 'baseline')):
            subprocess.run(['git', 'worktree', 'remove', '--force',
                            os.path.join(root, 'baseline')], cwd=REPO, capture_output=True)
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
