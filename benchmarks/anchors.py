"""
The anchors' own scenes: RVO2-3D's sphere of 812, a swap of 256, RMADER's delay sweep.

Usage (from the repository, in the workspace environment)::

    bash scripts/env.sh python benchmarks/anchors.py [--quick] [--parts sphere swap delay]
        [--rvo2-source DIR] [--no-rvo2] [--sphere-time-limit S]
        [--sphere-flights no_disturbance disturbance] [--swap N RADIUS] [--swap-time-limit S]
        [--max-peers K] [--seeds N] [--delays-ms 0 50 100 200 300]

Parts (each in process, the proposed method, ``ismc``, dt 10 ms; every figure from this run):

* ``sphere``: the layout of RVO2-3D's ``examples/Sphere.cc`` (812 vehicles on rings of a
  100 m sphere, each to its antipode, speed bound 2 m/s, at most 10 peers (``max_peers``, as
  Sphere.cc's neighbours), arrived within two
  radii; :func:`~avo_ismc.core.generators.sphere_rings`, radius 1.0 m), through the in-process
  fleet loop with our dynamics, filter and ISMC, with the paper's disturbance switched off and
  on. Beside it, RVO2-3D (kinematic ORCA) on the same scene: ``benchmarks/anchors/
  rvo3d_sphere.cc`` (``../shared/anchors/rvo3d_sphere.cc`` with a layout and a preferred-speed
  argument), built here with g++ against the sources of snape/RVO2-3D (``--rvo2-source``: a
  checkout, or a git directory whose HEAD holds ``src/``; by default ``$RVO2_3D_SOURCE``, then
  ``../.mirror/snape+RVO2-3D/repo`` beside the repository), at its own step of 0.125 s, on
  Sphere.cc's layout and on ours (each ring's vehicles spread evenly), at Sphere.cc's
  preferred speed of 1 m/s and at our v^p's 2 m/s.
* ``swap``: the antipodal swap of 256 vehicles on a Fibonacci sphere of radius 24 m (the
  spacing of the 32-vehicle swap at 8 m), radius 0.5 m, the paper's constants (``--swap N
  RADIUS`` another; ``--max-peers`` its ``guidance.max_peers``: RVO2-3D's 10 by default, 0 for
  every peer).
* ``delay``: RMADER's scene, 10 vehicles on a circle of radius 10 m, each to its antipode, the
  seed moving every start by up to 0.1 m, with every ``peer_state`` link delayed by 0, 50,
  100, 200 and 300 ms (:class:`~avo_ismc.ros.inputs.delayed_fleet.DelayedFleet`: each vehicle
  decides as its realtime guidance node does), ``--seeds`` (20) runs each.

Figures of a flight (every step; a pair's clearance is the distance less both radii, from each
vehicle's nearest peer by the compiled grid, every vehicle having one radius): the time until
all arrive, the minimum pair clearance, the steps in contact and the pairs found in contact
(a vehicle and its nearest peer: whether the two had selected each other at that step's
decisions, and whether either decision was a fallback), max |v| against v_max plus the sliding
band, the decisions with an empty admissible set, the stalls detected and the decisions
taken with the tie-break (:mod:`avo_ismc.core.avo.stall`), the vehicles not arrived, wall time
per simulated second (``rtf``: simulated over wall) and the fleet's decision time per vehicle.
For the sweep, per delay: the collision-free runs in %, the mean arrival time over the
zero-delay run's, the empty admissible sets and the peers avoided as moving obstacles (older
than ``peer_timeout_s``, 0.2 s) per run, and the stalls.

``--quick`` (what the test suite runs): a sphere of 12 m with rings 0.4 rad apart (27
vehicles) with the disturbance to all arrived, the swap of 12 for 5 s, and one seed at 0 and
100 ms; no RVO2-3D. The last
line is one JSON object: the issue's keys (``sphere812_contact_steps``, ``sphere812_all_arrived``,
``sphere812_arrival_s``, ``sphere812_anchor_arrival_s``, ``sphere812_rtf``, ``swap256_rtf``,
``swap256_contact_steps``, ``delay_sweep_collision_free_pct``), ``cases`` with every figure,
and ``targets`` (each target of the issue: met or not).
"""

import argparse
import dataclasses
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
sys.path.insert(0, os.path.join(HERE, '..'))

from avo_ismc.analysis import json_ready  # noqa: E402
from avo_ismc.core.avo import kernel  # noqa: E402
from avo_ismc.core.generators import antipodal, circle, sphere_rings  # noqa: E402
from avo_ismc.core.simulation import ClosedLoop  # noqa: E402
from avo_ismc.ros.inputs.delayed_fleet import DelayedFleet  # noqa: E402

RVO2_DRIVER = os.path.join(HERE, 'anchors', 'rvo3d_sphere.cc')
RVO2_MIRROR = os.path.join(HERE, '..', '..', '.mirror', 'snape+RVO2-3D', 'repo')
ARRIVAL_RATIO_TARGET = 1.1
SPHERE_RTF_TARGET = 0.25
SWAP_RTF_TARGET = 1.0
DELAYS_MS = (0, 50, 100, 200, 300)


def without_disturbance(scenario):
    """Return ``scenario`` with the disturbance switched off."""
    p = scenario.params
    return dataclasses.replace(scenario, params=dataclasses.replace(
        p, disturbance=dataclasses.replace(p.disturbance, kind='none')))


def with_max_peers(scenario, k):
    """Return ``scenario`` with ``guidance.max_peers`` k."""
    p = scenario.params
    return dataclasses.replace(scenario, params=dataclasses.replace(
        p, guidance=dataclasses.replace(p.guidance, max_peers=int(k))))


def nearest_clearance(r, radius):
    """Return each vehicle's clearance to its nearest peer [m] (one radius for all)."""
    near = kernel.nearest_peers(np.ascontiguousarray(r), 1)[:, 0]
    return np.linalg.norm(r - r[near], axis=1) - radius - radius[near]


def flight(scenario, time_limit_s, progress=None):
    """
    Fly ``scenario`` in process to all arrived or ``time_limit_s``; return its figures.

    ``progress``: a label to print a line by every 10 simulated seconds (None: quiet).
    """
    loop = ClosedLoop(scenario, 'ismc')
    radius = loop.radius
    if not np.all(radius == radius[0]):
        raise ValueError('flight: the nearest-peer clearance needs one radius for all')
    p = scenario.params
    dt = loop.dt
    tol = p.simulation.target_tolerance_m
    bound = p.guidance.v_max_mps + float(np.linalg.norm(p.sliding_band_mps()))
    n = len(loop)
    k_peers = p.guidance.max_peers if 0 < p.guidance.max_peers < n - 1 else n - 1
    arrived_at = np.full(n, np.nan)
    min_clearance, contact_steps, fallbacks, max_speed = math.inf, 0, 0, 0.0
    decision_s, steps, all_arrived_s = 0.0, 0, None
    # each pair found in contact: (selected at the step's decisions, either decision a fallback)
    pairs = {'selected': 0, 'dropped': 0, 'with_a_fallback': 0}
    start = time.perf_counter()
    for k in range(int(round(time_limit_s / dt))):
        before = np.ascontiguousarray(loop.state.r)
        rec = loop.step(k)
        steps += 1
        decision_s += float(rec['decision_s'].sum())
        fallbacks += int(np.count_nonzero(rec['admissible'] == 0.0))
        r = loop.state.r
        c = nearest_clearance(r, radius)
        min_clearance = min(min_clearance, float(c.min()))
        if (c < 0.0).any():
            contact_steps += 1
            near = kernel.nearest_peers(np.ascontiguousarray(r), 1)[:, 0]
            indptr, indices = kernel.mutual_peers(kernel.nearest_peers(before, k_peers))
            for i in np.flatnonzero(c < 0.0):
                j = near[i]
                if i < j or c[j] >= 0.0 or near[j] != i:    # each pair once
                    chosen = j in indices[indptr[i]:indptr[i + 1]]
                    pairs['selected' if chosen else 'dropped'] += 1
                    pairs['with_a_fallback'] += bool(rec['admissible'][i] == 0.0
                                                     or rec['admissible'][j] == 0.0)
        max_speed = max(max_speed, float(np.linalg.norm(loop.state.v, axis=1).max()))
        within = np.linalg.norm(r - loop.target, axis=1) <= tol
        arrived_at[within & np.isnan(arrived_at)] = loop.state.t
        if progress and steps % int(round(10.0 / dt)) == 0:
            print(f'{progress}: t = {loop.state.t:.0f} s, wall {time.perf_counter() - start:.0f}'
                  f' s, arrived {int(np.count_nonzero(~np.isnan(arrived_at)))}/{n}, min '
                  f'clearance {1e3 * min_clearance:.0f} mm, {fallbacks} empty sets',
                  file=sys.stderr, flush=True)
        if within.all():
            all_arrived_s = loop.state.t
            break
    wall = time.perf_counter() - start
    simulated = steps * dt
    return dict(
        vehicles=n, all_arrived=all_arrived_s is not None, arrival_s=all_arrived_s,
        not_arrived=int(np.count_nonzero(np.isnan(arrived_at))),
        median_arrival_s=float(np.nanmedian(arrived_at)) if not np.isnan(arrived_at).all()
        else None,
        simulated_s=simulated, min_pair_clearance_mm=1e3 * min_clearance,
        contact_steps=contact_steps, contact_pairs=pairs, max_speed_mps=max_speed,
        speed_bound_mps=bound,
        empty_set_decisions=fallbacks, stalls=int(loop.stall.stalls.sum()),
        tie_break_decisions=int(loop.stall.steps_breaking.sum()), wall_s=wall,
        rtf=simulated / wall,
        wall_per_simulated_s=wall / simulated,
        decision_us_per_vehicle=1e6 * decision_s / (steps * n))


def rvo2_source(given):
    """Return the RVO2-3D sources to build from (a directory or a git directory), or None."""
    for candidate in (given, os.environ.get('RVO2_3D_SOURCE'), RVO2_MIRROR):
        if candidate and os.path.isdir(candidate):
            return os.path.abspath(candidate)
    return None


def build_rvo2(source, work):
    """Build the sphere driver against ``source`` in ``work``; return its path."""
    src = os.path.join(work, 'src')
    if os.path.isdir(os.path.join(source, 'src')):
        shutil.copytree(os.path.join(source, 'src'), src)
    else:                                   # a git directory: its HEAD's src/
        archive = subprocess.run(['git', '--git-dir', source, 'archive', 'HEAD', 'src'],
                                 check=True, capture_output=True).stdout
        subprocess.run(['tar', 'x', '-C', work], input=archive, check=True)
    with open(os.path.join(src, 'Export.h'), 'w') as f:    # CMake generates it
        f.write('#ifndef RVO3D_EXPORT_H_\n#define RVO3D_EXPORT_H_\n#define RVO3D_EXPORT\n'
                '#endif\n')
    binary = os.path.join(work, 'sphere')
    sources = sorted(os.path.join(src, name) for name in os.listdir(src)
                     if name.endswith('.cc'))
    subprocess.run(['g++', '-O2', '-std=c++17', '-I' + src, *sources, RVO2_DRIVER, '-o',
                    binary], check=True)
    return binary


def rvo2_cases(source):
    """RVO2-3D on the sphere: each layout and preferred speed; {} with why where not built."""
    source = rvo2_source(source)
    if source is None or shutil.which('g++') is None:
        return {'rvo2_not_built': 'no RVO2-3D sources (--rvo2-source) or no g++'}
    out = {}
    with tempfile.TemporaryDirectory(prefix='avo_ismc_rvo2_') as work:
        binary = build_rvo2(source, work)
        for layout in ('sphere_cc', 'even'):
            for pref in (1.0, 2.0):
                line = subprocess.run([binary, '1.0', '0.125', layout, str(pref)], check=True,
                                      capture_output=True, text=True).stdout.strip()
                out[f'rvo2_{layout}_pref_{pref:g}'] = json.loads(line.splitlines()[-1])
    return out


def sphere_cases(quick, time_limit_s, which=('no_disturbance', 'disturbance')):
    """Fly the sphere, the disturbance off and on (``quick``: on only); return the figures."""
    if quick:
        scene = with_max_peers(sphere_rings(radius_m=12.0, ring_step_rad=0.4), 10)
        limit, which = 30.0, ['disturbance']
    else:
        scene, limit = with_max_peers(sphere_rings(), 10), time_limit_s
    out = {}
    flights = {'no_disturbance': without_disturbance(scene), 'disturbance': scene}
    for name in which:
        scenario = flights[name]
        out[f'sphere_{name}'] = flight(scenario, limit, progress=f'sphere, {name}')
        print(f'sphere, {name}: {json.dumps(json_ready(out[f"sphere_{name}"]))}', flush=True)
    return out


def swap_case(quick, n=256, radius_m=24.0, max_peers=10, time_limit_s=120.0):
    """Fly the antipodal swap of ``n`` (12 with ``quick``); return its figures."""
    if quick:
        n, radius_m, time_limit_s = 12, 8.0, 5.0
    scenario = with_max_peers(antipodal(n, radius_m), max_peers)
    name = f'swap_{n}' if max_peers == 10 else f'swap_{n}_max_peers_{max_peers}'
    figures = flight(scenario, time_limit_s, progress=name)
    print(f'{name}: {json.dumps(json_ready(figures))}', flush=True)
    return {name: figures}


def delayed_run(delay_ms, seed, time_limit_s=60.0):
    """One run of the circle of 10 with every peer link ``delay_ms`` late: its figures."""
    loop = DelayedFleet(circle(10, 10.0, seed=seed), 1e-3 * delay_ms)
    radius = loop.radius
    tol = loop.scenario.params.simulation.target_tolerance_m
    min_clearance, arrival = math.inf, None
    for k in range(int(round(time_limit_s / loop.dt))):
        loop.step(k)
        r = loop.state.r
        d = np.linalg.norm(r[:, None] - r[None], axis=-1) - radius[:, None] - radius[None]
        np.fill_diagonal(d, np.inf)
        min_clearance = min(min_clearance, float(d.min()))
        if (np.linalg.norm(r - loop.target, axis=1) <= tol).all():
            arrival = loop.state.t
            break
    return dict(delay_ms=delay_ms, seed=seed, arrival_s=arrival,
                min_pair_clearance_mm=1e3 * min_clearance,
                collision_free=min_clearance >= 0.0, empty_set_decisions=loop.fallbacks,
                peers_as_obstacles=loop.peers_as_obstacles,
                stalls=int(sum(c.stall.stalls.sum() for c in loop.commanders)))


def delay_cases(delays_ms, seeds):
    """Run the sweep, ``seeds`` runs per delay; return each delay's figures over its runs."""
    out, zero = {}, None
    for delay in delays_ms:
        runs = [delayed_run(delay, seed) for seed in range(seeds)]
        arrivals = [r['arrival_s'] for r in runs if r['arrival_s'] is not None]
        mean = float(np.mean(arrivals)) if arrivals else None
        if delay == 0:
            zero = mean
        out[f'delay_{delay}ms'] = dict(
            delay_ms=delay, runs=len(runs),
            collision_free_pct=100.0 * sum(r['collision_free'] for r in runs) / len(runs),
            all_arrived_runs=len(arrivals), mean_arrival_s=mean,
            arrival_over_zero_delay=(mean / zero if mean is not None and zero else None),
            min_pair_clearance_mm=min(r['min_pair_clearance_mm'] for r in runs),
            empty_set_decisions_per_run=float(np.mean([r['empty_set_decisions'] for r in runs])),
            peers_as_obstacles_per_run=float(np.mean([r['peers_as_obstacles'] for r in runs])),
            stalls=sum(r['stalls'] for r in runs))
        print(f'delay {delay} ms: {json.dumps(json_ready(out[f"delay_{delay}ms"]))}', flush=True)
    return out


def summary(cases, delays_ms):
    """Return the issue's keys and targets from the cases run."""
    out, targets = {}, {}
    ours = cases.get('sphere_disturbance')
    anchor = cases.get('rvo2_even_pref_1')
    if ours is not None and ours['vehicles'] == 812:
        out.update(sphere812_contact_steps=ours['contact_steps'],
                   sphere812_all_arrived=ours['all_arrived'],
                   sphere812_arrival_s=ours['arrival_s'], sphere812_rtf=ours['rtf'])
        anchor_s = anchor['arrival_s'] if anchor else None
        out['sphere812_anchor_arrival_s'] = anchor_s
        spheres = [c for name, c in cases.items() if name.startswith('sphere_')]
        targets['sphere_zero_contact'] = all(c['contact_steps'] == 0 for c in spheres)
        targets['sphere_all_arrive'] = all(c['all_arrived'] for c in spheres)
        targets['sphere_speed_within_band'] = all(c['max_speed_mps'] <= c['speed_bound_mps']
                                                  for c in spheres)
        if anchor_s is not None:
            targets['sphere_arrival_within_1_1_of_rvo2'] = all(
                c['all_arrived'] and c['arrival_s'] <= ARRIVAL_RATIO_TARGET * anchor_s
                for c in spheres)
        targets['sphere_rtf_0_25'] = all(c['rtf'] >= SPHERE_RTF_TARGET for c in spheres)
    swap = cases.get('swap_256')
    if swap is not None:
        out.update(swap256_rtf=swap['rtf'], swap256_contact_steps=swap['contact_steps'])
        targets['swap256_rtf_1'] = swap['rtf'] >= SWAP_RTF_TARGET
        targets['swap256_zero_contact'] = swap['contact_steps'] == 0
        targets['swap256_all_arrive'] = swap['all_arrived']
    sweep = {d: cases[f'delay_{d}ms']['collision_free_pct'] for d in delays_ms
             if f'delay_{d}ms' in cases}
    if sweep:
        out['delay_sweep_collision_free_pct'] = {str(d): pct for d, pct in sweep.items()}
        targets['delay_sweep_100_pct'] = all(pct == 100.0 for pct in sweep.values())
    out['targets'] = targets
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='small scenes (the test suite)')
    parser.add_argument('--parts', nargs='+', default=['sphere', 'swap', 'delay'],
                        choices=['sphere', 'swap', 'delay'])
    parser.add_argument('--rvo2-source', default=None,
                        help='RVO2-3D sources: a checkout or a git directory')
    parser.add_argument('--sphere-time-limit', type=float, default=400.0,
                        help='simulated seconds before a sphere flight stops [s]')
    parser.add_argument('--sphere-flights', nargs='+', default=['no_disturbance', 'disturbance'],
                        choices=['no_disturbance', 'disturbance'],
                        help='which sphere flights (to run them in processes side by side)')
    parser.add_argument('--no-rvo2', action='store_true', help='not RVO2-3D on the sphere')
    parser.add_argument('--swap', type=float, nargs=2, default=[256, 24.0],
                        metavar=('N', 'RADIUS'), help='the swap: vehicles, sphere radius [m]')
    parser.add_argument('--swap-time-limit', type=float, default=120.0,
                        help='simulated seconds before the swap stops [s]')
    parser.add_argument('--max-peers', type=int, default=10,
                        help="the swap's guidance.max_peers (default RVO2-3D's 10; 0: every peer)")
    parser.add_argument('--seeds', type=int, default=20, help='runs per delay')
    parser.add_argument('--delays-ms', type=int, nargs='+', default=list(DELAYS_MS))
    args = parser.parse_args()
    if kernel.load_fleet() is not None:
        raise SystemExit(f'the compiled fleet kernel is needed here: {kernel.load_fleet()}')
    cases = {}
    delays = [0, 100] if args.quick else args.delays_ms
    if 'sphere' in args.parts:
        if not args.quick and not args.no_rvo2:
            cases.update(rvo2_cases(args.rvo2_source))
            print(json.dumps(json_ready({k: v for k, v in cases.items()
                                         if k.startswith('rvo2')})), flush=True)
        cases.update(sphere_cases(args.quick, args.sphere_time_limit, args.sphere_flights))
    if 'swap' in args.parts:
        cases.update(swap_case(args.quick, int(args.swap[0]), args.swap[1], args.max_peers,
                               args.swap_time_limit))
    if 'delay' in args.parts:
        cases.update(delay_cases(delays, 1 if args.quick else args.seeds))
    out = summary(cases, delays)
    print(json.dumps(json_ready(dict(out, cases=cases))))


if __name__ == '__main__':
    main()
