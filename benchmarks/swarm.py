"""
A fleet in real time: the antipodal swap of 4 and 8 vehicles, on hosts of their own or not.

Usage (from the repository, in the workspace environment; the host layout needs root)::

    bash scripts/env.sh python benchmarks/swarm.py [--quick] [--sizes 4 8]
        [--layouts host vehicle] [--radius 8] [--time-limit S] [--repeats N]
        [--lockstep-sizes 8] [--dt S] [--rate HZ]

For each size n and layout (``host``: each ``vehicle_process`` in a network namespace of its
own on one bridge; ``vehicle``: every process on this host), one orchestrated realtime run of the
proposed method (``avo_ismc.ros.orchestration.run``) of n vehicles swapping across a sphere of
``--radius`` m, beside a bare 100 Hz canary loop in a process of its own (the floor of any
realtime figure on this machine). Each run is a process of its own: Fast DDS keeps the network
interfaces it found first for the life of a process, and a host run's recorder finds those of
the ground namespace. From the bag and the orchestrator:

* per vehicle: the guidance's decision rate, the missed periods of its worst node (late, or
  from stale inputs), the controller's p99 latency from the odometry's stamp to the wrench,
  the CPU per 10 ms step of its process, and its arrival time against the same swap in process
  (``run_reference``);
* per run: the steps in pair contact and the minimum pair clearance, max |v| against v_max plus
  the sliding band, the peer messages published and taken per vehicle and update (from the bag's
  counts and the graph: each vehicle's ``peer_state`` goes to its n - 1 peers), the CPU of every
  process, and the canary's late periods.

A run with a pair in contact keeps its bag in ``runs/swarm_contacts/``, to be explained.
``--lockstep-sizes``: the lockstep figures of ``benchmarks/fleet.py`` over DDS for those sizes, in
the vehicle layout (``lockstep_8``) and the packed one (``lockstep_8_packed``: the vehicles in one
process per core, with the stepper and the obstacle publisher): the real-time factor of the run
(``run_real_time_factor``, the orchestrator's speed line, which the 0.6x target is judged on;
``real_time_factor`` counts the start-up of every process too) and the CPU per step of each
process. ``--quick``: two vehicles across a 4 m sphere, in the host layout if root (else the
vehicle layout), no lockstep run. ``--dt 0.02``: the realtime runs at 50 Hz (every node at 1/dt;
the cases are named ``realtime_8_host_50hz``, ...; the canary stays at 100 Hz). By default the
orchestrator shares 1 / dt out among this machine's cores (``RunConfig.realtime_rate_hz``: 4
vehicles on 2 cores fly at 50 Hz); ``--rate 100`` flies every node at that rate instead (cases
``..._at_100hz``). Each case gives its ``rate_hz``; its speed bound is v_max plus the sliding band
of a controller at that rate. The last line is one JSON object: ``cases`` and ``targets`` (each
target of the issue: met or not).
"""

import argparse
import io
import json
import math
import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, '..'))
sys.path.insert(0, HERE)

from avo_ismc.analysis import json_ready  # noqa: E402
from avo_ismc.bag.reader import read_run  # noqa: E402
from avo_ismc.core.generators import antipodal  # noqa: E402
from avo_ismc.core.metrics import first_arrival, run_metrics  # noqa: E402
from avo_ismc.core.simulation import run_reference  # noqa: E402
from avo_ismc.ros.orchestration.run import run  # noqa: E402
from avo_ismc.ros.orchestration.run_config import RunConfig  # noqa: E402

ARRIVAL_RATIO_TARGET = 1.2
MISSED_OVER_CANARY_POINTS = 1.0
CPU_TARGET_MS = 2.0
STARTUP_S = 6.0


def arrivals(result):
    """Each vehicle's first arrival at its target [s] (NaN: never)."""
    tol = result.scenario.params.simulation.target_tolerance_m
    return first_arrival(result.t, result.r, result.target, tol)


def swap(n, radius_m, dt_s=None):
    """Return the antipodal swap of ``n`` vehicles across ``radius_m``, at a step of ``dt_s``."""
    scenario = antipodal(n, radius_m)
    return scenario if dt_s is None else scenario.with_step(dt_s)


def realtime_case(n, layout, radius_m, time_limit_s, reference, dt_s=None, rate_hz=None):
    """One realtime run of ``n`` vehicles in ``layout`` (at ``dt_s``, ``rate_hz``): its figures."""
    import realtime as rt       # the canary of benchmarks/realtime.py
    scenario = swap(n, radius_m, dt_s)
    with tempfile.TemporaryDirectory(prefix='avo_ismc_swarm_') as out:
        config = RunConfig(method='ismc', scenario=scenario, scenario_source=f'antipodal {n}',
                           realtime=True, time_limit_s=time_limit_s, output_dir=out,
                           processes=layout, rate_hz=rate_hz)
        # beside the run's start-up (about 6 s) and its flight
        canary = rt.canary_process(min(time_limit_s, STARTUP_S + np.nanmax(arrivals(reference))))
        text = io.StringIO()
        outcome = run(config, out=text, err=text)
        lines = canary.communicate(timeout=time_limit_s + 60)[0].strip().splitlines()
        canary_figures = json.loads(lines[-1]) if lines else None
        if outcome.summary is None:
            raise SystemExit(f'{n} vehicles, {layout}: the run failed:\n{text.getvalue()}')
        rec = read_run(outcome.bag_dir)
        m = run_metrics(rec)
        kept = None
        if m['fleet']['pair_contact_steps']:     # kept, to be explained
            import shutil
            kept = os.path.abspath(os.path.join('runs', 'swarm_contacts',
                                                os.path.basename(outcome.bag_dir)))
            shutil.copytree(outcome.bag_dir, kept)
            print(f'contact: the bag is kept in {kept}', file=sys.stderr, flush=True)
    fleet = m['fleet']
    steps = max(len(rec.t) - 1, 1)
    wall = outcome.summary.wall_time_s
    d = rec.recording.deadlines
    ids = list(rec.ids)
    own = arrivals(rec)
    ref = arrivals(reference)
    per = {}
    for i, vid in enumerate(ids):
        nodes = {k.split('/', 1)[1]: f for k, f in d.items() if k.startswith(vid + '/')}
        cpu = outcome.cpu_s.get(f'/{vid}', math.nan)
        per[vid] = dict(
            decision_hz=nodes['guidance']['rate_hz'],
            missed_pct=max(f['miss_pct'] for f in nodes.values()),
            latency_ms_p99=nodes['velocity_controller']['latency_ms_p99'],
            cpu_per_step_ms=1e3 * cpu * rec.scenario.params.simulation.dt_s / wall,
            cpu_per_update_ms=1e3 * cpu / (wall * config.realtime_rate_hz),
            arrival_s=float(own[i]), in_process_arrival_s=float(ref[i]),
            arrival_ratio=float(own[i] / ref[i]))
    counts = rec.recording.counts
    decisions = {vid: counts.get(f'/{vid}/guidance/status', 0) for vid in ids}
    published = {vid: counts.get(f'/{vid}/peer_state', 0) / max(1, decisions[vid])
                 for vid in ids}
    # the band of a controller acting once per period of the run's rate
    rate = config.realtime_rate_hz
    band = float(np.linalg.norm(rec.scenario.params.sliding_band_mps(1.0 / rate)))
    return dict(
        vehicles=n, layout=layout, radius_m=radius_m, dt_s=rec.scenario.params.simulation.dt_s,
        rate_hz=rate,
        wall_s=wall, steps=steps,
        contact_steps=fleet['pair_contact_steps'],
        min_pair_clearance_mm=1e3 * fleet['min_pair_clearance_m'],
        not_arrived=fleet['not_arrived'], max_speed_mps=m['max_speed_mps'],
        speed_bound_mps=rec.scenario.params.guidance.v_max_mps + band,
        peer_messages_published_per_update=float(np.mean(list(published.values()))),
        peer_messages_taken_per_update=n - 1,
        per_vehicle=per, canary=canary_figures,
        obstacle_publisher_missed_pct=d['obstacle_publisher']['miss_pct'],
        cpu_share_pct={k: 100 * v / wall for k, v in outcome.cpu_s.items()},
        failure=outcome.failure, kept_bag=kept)


def realtime_case_alone(n, layout, radius_m, time_limit_s, dt_s=None, rate_hz=None):
    """:func:`realtime_case` in a process of its own (Fast DDS keeps a process's interfaces)."""
    import subprocess
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), '--one', str(n), layout,
                           str(radius_m), str(time_limit_s), str(dt_s or ''),
                           str(rate_hz or '')],
                          capture_output=True, text=True)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise SystemExit(f'{n} vehicles, {layout}: {proc.stdout[-3000:]}{proc.stderr[-3000:]}')
    return json.loads(lines[-1])


def lockstep_case(n, root, layout='vehicle'):
    """Return the lockstep figures of benchmarks/fleet.py over DDS (``layout``)."""
    import fleet
    _, reference = fleet.in_process(n)
    return fleet.over_dds(n, layout, reference, root)


def targets(cases):
    """Each target of the issue over the cases run: met (True/False), with the figure."""
    out = {}
    for name, c in cases.items():
        if name.startswith('lockstep_'):
            out[f'{name}_rtf_0_6'] = (c['run_real_time_factor'] or 0.0) >= 0.6
            continue
        per = c['per_vehicle'].values()
        out[f'{name}_zero_contact'] = c['contact_steps'] == 0
        out[f'{name}_all_arrive'] = not c['not_arrived']
        out[f'{name}_one_peer_message_published'] = abs(
            c['peer_messages_published_per_update'] - 1.0) < 0.01
        if c['vehicles'] <= 4:
            out[f'{name}_arrival_within_1_2'] = all(
                r['arrival_ratio'] <= ARRIVAL_RATIO_TARGET for r in per)
            out[f'{name}_speed_within_band'] = c['max_speed_mps'] <= c['speed_bound_mps']
            canary = (c['canary'] or {}).get('late_pct', math.nan)
            out[f'{name}_missed_within_canary_plus_1'] = all(
                r['missed_pct'] <= canary + MISSED_OVER_CANARY_POINTS for r in per)
        out[f'{name}_cpu_2_ms_per_step'] = all(r['cpu_per_step_ms'] <= CPU_TARGET_MS
                                               for r in per)
    return out


def main(argv=None):
    """Run the cases; print each, then one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='two vehicles, 4 m, one layout')
    parser.add_argument('--sizes', type=int, nargs='+', default=[4, 8])
    parser.add_argument('--layouts', nargs='+', default=['host', 'vehicle'],
                        choices=['host', 'vehicle', 'node'])
    parser.add_argument('--radius', type=float, default=8.0, help='sphere radius [m]')
    parser.add_argument('--time-limit', type=float, default=45.0,
                        help='wall seconds at most per run (it ends when all arrive)')
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--lockstep-sizes', type=int, nargs='*', default=[8])
    parser.add_argument('--dt', type=float, default=None,
                        help="the realtime runs' step [s] (default: the swap's 0.01, 100 Hz); "
                        'every node runs at 1/dt')
    parser.add_argument('--rate', type=float, default=None,
                        help="every realtime node's rate [Hz] (default: the orchestrator's, 1/dt "
                        "shared out among the machine's cores)")
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--one']:
        n, layout, radius, limit = int(argv[1]), argv[2], float(argv[3]), float(argv[4])
        dt = float(argv[5]) if len(argv) > 5 and argv[5] else None
        rate = float(argv[6]) if len(argv) > 6 and argv[6] else None
        reference = run_reference(swap(n, radius, dt), 'ismc')
        print(json.dumps(json_ready(realtime_case(n, layout, radius, limit, reference, dt,
                                                  rate))))
        return
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.radius, args.time_limit, args.lockstep_sizes = [2], 4.0, 30.0, []
        args.layouts = ['host' if os.geteuid() == 0 else 'vehicle']
    cases = {}
    for n in args.sizes:
        for layout in args.layouts:
            for k in range(args.repeats):
                name = (f'realtime_{n}_{layout}' + (f'_{1 / args.dt:g}hz' if args.dt else '')
                        + (f'_at_{args.rate:g}hz' if args.rate else '')
                        + (f'_{k}' if args.repeats > 1 else ''))
                cases[name] = realtime_case_alone(n, layout, args.radius, args.time_limit,
                                                  args.dt, args.rate)
                print(f'{name}: {json.dumps(json_ready(cases[name]))}', flush=True)
    with tempfile.TemporaryDirectory(prefix='avo_ismc_swarm_') as root:
        for n in args.lockstep_sizes:
            for layout in ('vehicle', 'packed'):
                name = f'lockstep_{n}' + ('' if layout == 'vehicle' else f'_{layout}')
                cases[name] = lockstep_case(n, root, layout)
                print(f'{name}: {json.dumps(json_ready(cases[name]))}', flush=True)
    print(json.dumps(json_ready({'cases': cases, 'targets': targets(cases)})))


if __name__ == '__main__':
    main()
