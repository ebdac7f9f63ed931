"""
Real time at scale: realtime runs at 45, 300 and 1,000 obstacles, and lockstep speed.

Usage (from the repository, in the workspace environment)::

    bash scripts/env.sh python benchmarks/realtime.py [--quick] [--time-limit S] [--repeats N]
        [--scenes N [N ...]] [--no-lockstep]

1. **A bare timer.** How late a plain 100 Hz loop (``time.sleep`` to absolute deadlines) wakes
   on this machine: idle, and beside each realtime run (a canary process), the floor of any
   realtime figure here.
2. **Realtime.** One orchestrated realtime run (``avo_ismc.ros.orchestration.run``) of the proposed
   method per scene: the paper's (45 obstacles), and the generator's scenes of 300 and 1,000
   obstacles in a corridor 22 m x N / 45 long (the same density, ``benchmarks/guidance.py``), for
   ``--time-limit`` wall seconds (the 45-obstacle run goes to the target). From the bag: the
   decisions per second, the missed periods of the worst node, the p99 latency from the
   odometry's stamp to the wrench's publication, the steps in collision and max |v|, and the
   CPU of each process.
3. **Lockstep.** The real-time factor of lockstep runs at 45 and 1,000 obstacles, the CPU per
   step of each process (from ``/proc/<pid>/stat``), and the 45-obstacle step time over a bare
   two-process rclpy ping-pong round trip measured in the same run (``benchmarks/lockstep.py``).

A run that touched an obstacle is explained from its bag (:mod:`avo_ismc.bag.contacts`: the ages of
the inputs before it, the obstacle's velocity switches, the wrench gaps, the predicted
clearance). ``--repeats N`` runs each realtime scene N times (``--scenes`` picks them,
``--no-lockstep`` skips part 3) and reports, per run and in total, the steps in collision, the
minimum clearance and the obstacle publisher's late periods. ``--quick`` makes every part short
and flies only the 45-obstacle realtime scene (the others are the same code with more
obstacles), to check that it works. The last line is one JSON object.
"""

import argparse
import io
import json
import os
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.join(HERE, '..')
sys.path.insert(0, REPO)
sys.path.insert(0, HERE)

from avo_ismc.bag.reader import read_run  # noqa: E402
from avo_ismc.core.metrics import run_metrics  # noqa: E402
from avo_ismc.ros.orchestration.run import run  # noqa: E402
from avo_ismc.ros.orchestration.run_config import RunConfig  # noqa: E402


def bare_timer(seconds, period_s=0.01):
    """Lateness of a plain periodic loop: (p99 [ms], max [ms], % of periods > half a period)."""
    late = []
    deadline = time.monotonic()
    for _ in range(int(seconds / period_s)):
        deadline += period_s
        time.sleep(max(0.0, deadline - time.monotonic()))
        late.append(time.monotonic() - deadline)
    late = np.array(late) * 1e3
    return (float(np.percentile(late, 99)), float(late.max()),
            float(100 * np.mean(late > 500 * period_s)))


def canary_process(seconds):
    """Start a process that runs :func:`bare_timer` and prints its figures as JSON."""
    import subprocess
    return subprocess.Popen([sys.executable, os.path.abspath(__file__), '--canary',
                             str(seconds)], stdout=subprocess.PIPE, text=True)


def scene(n):
    """Return the paper's scenario (45), or the generator's scene of ``n`` obstacles."""
    import guidance
    return guidance.scaled_scenario(n)


def orchestrated(n, realtime, time_limit):
    """One orchestrated run; return its figures (see the module docstring)."""
    with tempfile.TemporaryDirectory(prefix='avo_ismc_bench_') as out:
        return _orchestrated(n, realtime, time_limit, out)


def _orchestrated(n, realtime, time_limit, out):
    config = RunConfig(method='ismc', scenario=scene(n), scenario_source=f'{n} obstacles',
                       realtime=realtime, time_limit_s=time_limit, output_dir=out)
    text = io.StringIO()
    canary = canary_process(time_limit or 30.0) if realtime else None
    outcome = run(config, out=text, err=text)
    if canary is not None:
        canary_figures = json.loads(canary.communicate(timeout=120)[0].strip().splitlines()[-1])
    if outcome.code != 0:
        raise SystemExit(f'{n} obstacles: the run failed:\n{text.getvalue()}')
    rec = read_run(outcome.bag_dir)
    m = run_metrics(rec)
    steps = max(len(rec.t) - 1, 1)
    wall = outcome.summary.wall_time_s
    if m['collision_steps']:        # say why, from the bag, before it is gone
        from avo_ismc.bag.contacts import describe, explain_contacts
        for contact in explain_contacts(outcome.bag_dir):
            print(f'    contact: {describe(contact)}', flush=True)
    figures = dict(collision_steps=m['collision_steps'], max_speed_mps=m['max_speed_mps'],
                   min_clearance_mm=1e3 * m['min_clearance_m'], wall_s=wall,
                   cpu={k: round(v, 3) for k, v in outcome.cpu_s.items()})
    if realtime:
        d = rec.recording.deadlines
        obstacles = d['obstacle_publisher']
        figures.update(canary=canary_figures, decision_hz=d['guidance']['rate_hz'],
                       obstacles_late_pct=100.0 * obstacles['late'] / max(
                           1, obstacles['outputs'] + obstacles['late']),
                       miss_pct=max(f['miss_pct'] for f in d.values()),
                       latency_ms_p99=d['velocity_controller']['latency_ms_p99'],
                       deadlines=d)
    else:
        figures.update(rtf=steps * 0.01 / wall,
                       cpu_per_step_ms={k: round(1e3 * v / steps, 3)
                                        for k, v in outcome.cpu_s.items()}, step_ms=1e3 * wall
                       / steps)
    return figures


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--canary']:
        p99, worst, late = bare_timer(float(argv[1]))
        print(json.dumps({'p99_ms': p99, 'max_ms': worst, 'late_pct': late}))
        return None
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='short runs, to check it works')
    parser.add_argument('--time-limit', type=float, default=60.0,
                        help='wall seconds of the 300- and 1,000-obstacle realtime runs')
    parser.add_argument('--repeats', type=int, default=1, metavar='N',
                        help='realtime runs of each scene (default 1)')
    parser.add_argument('--scenes', type=int, nargs='+', default=[45, 300, 1000], metavar='N',
                        help='the realtime scenes, by obstacle count (45: the paper\'s)')
    parser.add_argument('--no-lockstep', action='store_true', help='skip the lockstep part')
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error('--repeats must be >= 1')
    quick = args.quick
    figures = {}
    p99, worst, late = bare_timer(1.0 if quick else 10.0)
    print(f'bare 100 Hz loop: lateness p99 {p99:.2f} ms, max {worst:.2f} ms, {late:.1f} % of '
          'the periods more than 5 ms late', flush=True)
    figures.update(bare_timer_p99_ms=round(p99, 3), bare_timer_late_pct=round(late, 2))
    for n in args.scenes:
        limit = (2.0 if quick else None) if n == 45 else (3.0 if quick else args.time_limit)
        if quick and n != 45:
            continue
        runs = []
        for rep in range(args.repeats):
            f = orchestrated(n, True, limit)
            runs.append(f)
            print(f'realtime, {n} obstacles, run {rep + 1} of {args.repeats} ({f["wall_s"]:.1f} '
                  f's): {f["decision_hz"]:.1f} decisions per second, worst node missed '
                  f'{f["miss_pct"]:.2f} % of its periods, the obstacle publisher was late in '
                  f'{f["obstacles_late_pct"]:.2f} %, p99 latency odom -> wrench '
                  f'{f["latency_ms_p99"]:.2f} ms, {f["collision_steps"]} steps in collision '
                  f'(min clearance {f["min_clearance_mm"]:+.3f} mm), max |v| '
                  f'{f["max_speed_mps"]:.4f} m/s; cpu [s] {f["cpu"]}; a bare 100 Hz loop beside '
                  f'it: p99 lateness {f["canary"]["p99_ms"]:.2f} ms, '
                  f'{f["canary"]["late_pct"]:.1f} % of its periods more than 5 ms late',
                  flush=True)
            for node, d in f['deadlines'].items():
                print(f'    {node}: {d["rate_hz"]:.1f} Hz, {d["missed"]} missed ({d["late"]} '
                      f'late, {d["stale"]} stale), p99 latency {d["latency_ms_p99"]:.2f} ms',
                      flush=True)
        f = runs[-1]
        contact = [r for r in runs if r['collision_steps']]
        print(f'realtime, {n} obstacles, {len(runs)} runs: {len(runs) - len(contact)} without '
              f'contact, {sum(r["collision_steps"] for r in runs)} steps in collision in all, '
              f'min clearance {min(r["min_clearance_mm"] for r in runs):+.3f} mm, obstacle '
              f'publisher late {max(r["obstacles_late_pct"] for r in runs):.2f} % at most',
              flush=True)
        figures.update({f'decision_hz_{n}': round(f['decision_hz'], 2),
                        f'miss_pct_{n}': round(f['miss_pct'], 3),
                        f'latency_ms_p99_{n}': round(f['latency_ms_p99'], 3),
                        f'collision_steps_{n}': [r['collision_steps'] for r in runs],
                        f'min_clearance_mm_{n}': [round(r['min_clearance_mm'], 3)
                                                  for r in runs],
                        f'obstacles_late_pct_{n}': [round(r['obstacles_late_pct'], 3)
                                                    for r in runs],
                        f'canary_late_pct_{n}': [round(r['canary']['late_pct'], 2)
                                                 for r in runs],
                        f'max_speed_mps_{n}': round(max(r['max_speed_mps'] for r in runs), 4)})
    if args.no_lockstep:
        print(json.dumps(figures))
        return figures
    import lockstep
    rtt, _ = lockstep.ping(100 if quick else 1000)
    for n in (45, 1000):
        f = orchestrated(n, False, (1.0 if quick else 30.0) if n == 1000 else
                         (1.0 if quick else None))
        print(f'lockstep, {n} obstacles: {f["step_ms"]:.2f} ms per step, real-time factor '
              f'{f["rtf"]:.2f}, {f["collision_steps"]} steps in collision; cpu per step [ms] '
              f'{f["cpu_per_step_ms"]}', flush=True)
        figures[f'rtf_lockstep_{n}'] = round(f['rtf'], 3)
        figures[f'cpu_per_step_ms_{n}'] = f['cpu_per_step_ms']
        figures[f'collision_steps_lockstep_{n}'] = f['collision_steps']
        if n == 45:
            figures['step_over_pingpong_45'] = round(f['step_ms'] / (rtt * 1e3), 2)
            print(f'ping-pong round trip {rtt * 1e3:.3f} ms; step / round trip '
                  f'{figures["step_over_pingpong_45"]:.1f}', flush=True)
    figures['pingpong_rtt_ms'] = round(rtt * 1e3, 4)
    print(json.dumps(figures))
    return figures


if __name__ == '__main__':
    main()
