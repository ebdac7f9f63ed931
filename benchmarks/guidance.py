"""
AVO decision speed, accuracy against a brute-force optimum, memory, and the end-to-end rate.

Usage (from the repository, in the workspace environment)::

    bash scripts/env.sh python benchmarks/guidance.py [--quick] [--no-dds] [--repeats 3]

1. **Speed.** Wall time of ``AvoGuidance.decide`` (pruning, eq. (12) and the membership tests)
   at states of closed-loop runs: the paper's default scenario (45 obstacles), then scenarios
   of 200 and 1,000 obstacles from the same generator in a corridor whose length grows with the
   obstacle count (22 m x N / 45: the same density). Each decision gets the previous decision
   of the run as its warm start, as it would in operation. Median and p99 over states and
   repeats, for both kernels side by side (``guidance.kernel``: the numpy reference and the
   compiled one, :mod:`avo_ismc.core.avo.kernel`, timed in alternation), their ratio, and the
   stages of one decision in each: preferred velocity, relative states, pruning, segments and
   hulls, the minimiser's membership tests, projections and sampling, and the fallback (numpy,
   by cProfile's own time of the functions of each stage; compiled, by timing the kernel's
   entry points). Then how often the kernels agree to 1e-9 m/s, open loop, with guidances
   seeded alike at every state.
2. **Accuracy.** At a subset of the 45-obstacle states, a brute-force optimum of (12) over the
   *exact* AVO (no chords, no inflation): eq. (9) on a fine time grid (1 ms on [0, 2 s],
   2 ms after), uniform samples of V, then shrinking-ball searches around the best few.
   Sub-optimality is ``|vcheck - v^p| - |vcheck* - v^p|`` (negative when the brute force did
   worse). A pick is unsafe when it lies inside the exact AVO, with the time of closest
   approach refined by a bounded scalar search around the grid minimum.
   At the 200- and 1,000-obstacle states, every admissible pick is checked against the exact
   AVO of all the obstacles, none pruned: pruning drops nothing that matters.
3. **Memory.** Peak of numpy's allocations (tracemalloc) during one 1,000-obstacle decision.
4. **End to end.** The lockstep DDS run of the default scenario (the orchestrator), its
   real-time factor, and its per-step wall time over a bare two-process rclpy ping-pong round
   trip measured in the same run (``benchmarks/lockstep.py``).

``--quick`` takes few states and a short DDS run, to check that it works. The last line is
one JSON object of the figures.
"""

import argparse
import dataclasses
import json
import os
import sys
import time
import tracemalloc

import numpy as np

REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from avo_ismc.core.avo.search import ball_draws  # noqa: E402
from avo_ismc.core.avo.decision import Obstacles  # noqa: E402
from avo_ismc.core.avo.exact import ExactAvo, reference_optimum  # noqa: E402
from avo_ismc.core.generators import generate_scenario  # noqa: E402
from avo_ismc.core.guidance import AvoGuidance, preferred_velocity  # noqa: E402
from avo_ismc.core.scenario import load_scenario  # noqa: E402
from avo_ismc.core.simulation import ClosedLoop  # noqa: E402

DEFAULT_SCENARIO = os.path.join(REPO, 'config', 'paper_scenario.yaml')


@dataclasses.dataclass
class State:
    """One guidance input of a closed-loop run, with the decision made there before it."""

    r: np.ndarray
    v_ref0: np.ndarray
    target: np.ndarray
    obs_pos: np.ndarray
    obs_vel: np.ndarray
    obs_radius: np.ndarray
    previous: np.ndarray


def scaled_scenario(n_obstacles):
    """Return the generator's scenario of ``n_obstacles`` in a corridor of 22 m x n / 45."""
    if n_obstacles == 45:
        return load_scenario(DEFAULT_SCENARIO)
    length = 22.0 * n_obstacles / 45.0
    return generate_scenario(seed=2023, n_obstacles=n_obstacles,
                             n_static=round(5 * n_obstacles / 45),
                             n_switching=round(12 * n_obstacles / 45),
                             target=(length, 0.0, 5.0))


def collect_states(scenario, n_states, t_final_s, t_first_s=0.0):
    """Run the ISMC loop to ``t_final_s`` (or the target); take ``n_states`` evenly spaced."""
    loop = ClosedLoop(scenario, 'ismc')
    n_max = int(round(t_final_s / loop.dt))
    k_first = int(round(t_first_s / loop.dt))
    every = max(1, (n_max - k_first) // n_states)
    states, previous = [], None
    tol = scenario.params.simulation.target_tolerance_m
    for k in range(n_max):
        if k >= k_first and (k - k_first) % every == 0 and len(states) < n_states:
            obs_pos, obs_vel = loop.obstacles.state(k * loop.dt)
            states.append(State(loop.state.r[0].copy(), loop.commanders[0].filter.v_bar.copy(),
                                loop.target[0], obs_pos, obs_vel, loop.obstacles.radius.copy(),
                                None if previous is None else previous.copy()))
        out = loop.step(k)
        previous = out['v_check'][0]
        if np.linalg.norm(loop.state.r - loop.target) <= tol:
            break
    return states


def decide(guidance, st):
    """One decision at ``st``, warm-started from the run's previous decision."""
    guidance.warm_start(st.previous)
    return guidance.decide(st.r, st.v_ref0, st.target,
                           Obstacles(st.obs_pos, st.obs_vel, st.obs_radius))


def time_decisions(guidance, states, repeats):
    """Wall time [ms] of every decision, ``repeats`` times per state."""
    times = []
    for _ in range(repeats):
        for st in states:
            start = time.perf_counter()
            decide(guidance, st)
            times.append((time.perf_counter() - start) * 1e3)
    return np.array(times)


def agreement(params, states):
    """States at which the two kernels, seeded alike, decide the same to 1e-9 m/s: (n, of)."""
    same = 0
    for i, st in enumerate(states):
        out = []
        for name in ('numpy', 'compiled'):
            g = AvoGuidance(dataclasses.replace(params.guidance, kernel=name, seed=i),
                            params.vehicle.radius_m)
            out.append(decide(g, st))
        same += bool(np.abs(out[0].v_check - out[1].v_check).max() <= 1e-9
                     and out[0].admissible == out[1].admissible)
    return same, len(states)


# The functions of each stage of a numpy decision (cProfile's own time is summed per stage).
STAGES = {
    'preferred velocity': ('preferred_velocity',),
    'relative states': ('_relative',),
    'pruning': ('prune', 'earliest_contact'),
    'segments and hulls': ('cones', '_segments', '__init__', 'concatenate', 'subset'),
    'membership tests': ('inside', 'inside_matrix', '_inside_block', 'distance_lower_bound',
                         'consider', 'test'),
    'projection': ('project', 'project_out', 'nearest_outside_two_halfspaces', 'refined_minimum',
                   'dot3'),
    'sampling': ('uniform_ball', 'ball_points', 'refinement_draws', 'sample', 'refine',
                 'clip_to_ball'),
    'fallback': ('evaluate', 'least_penetration'),
}


def numpy_stages(guidance, states):
    """Microseconds per decision in each stage of the numpy path (cProfile, own time)."""
    import cProfile
    import pstats
    profile = cProfile.Profile()
    profile.enable()
    for st in states:
        decide(guidance, st)
    profile.disable()
    stats = pstats.Stats(profile).stats
    total = sum(v[2] for v in stats.values())
    out = {name: 0.0 for name in STAGES}
    for (filename, _, function), value in stats.items():
        if 'avo_ismc' not in filename:
            continue
        for name, functions in STAGES.items():
            if function in functions:
                out[name] += value[2]
                break
    out['numpy calls and the rest'] = total - sum(out.values())
    return {k: v / len(states) * 1e6 for k, v in out.items()}


def compiled_stages(guidance, states, repeats=3):
    """Microseconds per decision in the compiled kernel's call (built, searched) and around it."""
    from avo_ismc.core.avo import kernel
    p, t = guidance.params, guidance.avo_test
    table = kernel.segment_table(t)
    out = {'pruning, segments and hulls': 0.0, 'the search (v^p, projections, rounds)': 0.0,
           'Python around the call, and the draws': 0.0}
    rng = np.random.default_rng(0)
    draws = ball_draws(rng, (p.refine_rounds, p.refine_samples))
    for st in states:
        prev = np.zeros(3) if st.previous is None else st.previous
        args = (st.r, st.target, p.v_max_mps, p.slowdown_radius_m, st.v_ref0, st.obs_pos,
                st.obs_vel, st.obs_radius, guidance.vehicle_radius_m, p.safety_margin_m, prev,
                st.previous is not None, t.tau_s, t.c_max, table, kernel.NO_ROWS)
        timed = {}
        for _ in range(repeats):
            start = time.perf_counter()
            kernel.start(*args, False, *draws)
            build = time.perf_counter()
            kernel.start(*args, True, *draws)
            search = time.perf_counter()
            decide(guidance, st)
            whole = time.perf_counter()
            for key, value in (('build', build - start), ('search', search - build),
                               ('whole', whole - search)):
                timed[key] = min(timed.get(key, np.inf), value)
        out['pruning, segments and hulls'] += timed['build']
        searched = max(timed['search'] - timed['build'], 0.0)
        out['the search (v^p, projections, rounds)'] += searched
        out['Python around the call, and the draws'] += max(timed['whole'] - timed['search'],
                                                            0.0)
    return {k: v / len(states) * 1e6 for k, v in out.items()}


def stage_text(stages):
    """One line of stages in microseconds, largest first."""
    return ', '.join(f'{name} {us:.1f}' for name, us in
                     sorted(stages.items(), key=lambda kv: -kv[1])) + ' us per decision'


def accuracy(guidance, states, rng, n_global, n_local, rounds):
    """Sub-optimality [m/s] per state with an admissible optimum, and the unsafe pick count."""
    p = guidance.params
    gaps, unsafe, fallbacks, missed = [], 0, 0, 0
    for st in states:
        dec = decide(guidance, st)
        exact = ExactAvo(st.r, st.v_ref0, Obstacles(st.obs_pos, st.obs_vel, st.obs_radius), p,
                         guidance.vehicle_radius_m)
        v_pref = preferred_velocity(st.r, st.target, p.v_max_mps, p.slowdown_radius_m)
        ref = reference_optimum(exact, v_pref, p.v_max_mps, rng, n_global, n_local, rounds)
        if not dec.admissible:
            fallbacks += 1
            missed += ref is not None
            continue
        if exact.precise_clearance(dec.v_check) < 0.0 or np.linalg.norm(dec.v_check) > \
                p.v_max_mps * (1.0 + 1e-12):
            unsafe += 1
        if ref is not None:
            gaps.append(np.linalg.norm(dec.v_check - v_pref) - np.linalg.norm(ref - v_pref))
    return np.array(gaps), unsafe, fallbacks, missed


def unsafe_picks(guidance, states):
    """Admissible decisions inside the exact AVO of every (unpruned) obstacle, or beyond V."""
    p = guidance.params
    unsafe = 0
    for st in states:
        dec = decide(guidance, st)
        if not dec.admissible:
            continue
        exact = ExactAvo(st.r, st.v_ref0, Obstacles(st.obs_pos, st.obs_vel, st.obs_radius), p,
                         guidance.vehicle_radius_m)
        unsafe += bool(exact.precise_clearance(dec.v_check) < 0.0
                       or np.linalg.norm(dec.v_check) > p.v_max_mps * (1.0 + 1e-12))
    return unsafe


def peak_memory_mib(guidance, st):
    """Peak traced allocation [MiB] of one decision."""
    decide(guidance, st)
    tracemalloc.start()
    tracemalloc.reset_peak()
    decide(guidance, st)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2 ** 20


def end_to_end(time_limit, round_trips):
    """RTF of the orchestrated lockstep run and its step time over a ping-pong round trip."""
    import lockstep
    rtt, _ = lockstep.ping(round_trips)
    steps, wall = lockstep.orchestrated('ismc', time_limit)
    per_step = wall / steps
    return steps * 0.01 / wall, per_step / rtt, per_step, rtt


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true',
                        help='few states, a small reference search and a short DDS run')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--no-dds', action='store_true', help='skip the end-to-end DDS run')
    parser.add_argument('--minimizer', choices=('refined', 'uniform'), default=None,
                        help="override the scenario's guidance.minimizer")
    args = parser.parse_args(argv)
    quick = args.quick
    rng = np.random.default_rng(12345)
    figures = {}
    speed = {}
    states_by_n = {}
    for n in (45, 200, 1000):
        scenario = scaled_scenario(n)
        if args.minimizer:
            scenario = dataclasses.replace(scenario, params=dataclasses.replace(
                scenario.params, guidance=dataclasses.replace(scenario.params.guidance,
                                                              minimizer=args.minimizer)))
        p = scenario.params
        n_states = {45: 12 if quick else 120, 200: 4 if quick else 40,
                    1000: 2 if quick else 20}[n]
        # the obstacles' corridor starts at 2/22 of its length: sample states past that
        t_first = {45: 0.0, 200: 8.0, 1000: 30.0}[n]
        t_final = 18.0 if n == 45 else t_first + (3.0 if quick else 30.0)
        start = time.perf_counter()
        states = collect_states(scenario, n_states, t_final, t_first)
        guidance = AvoGuidance(p.guidance, p.vehicle.radius_m)
        reference = AvoGuidance(dataclasses.replace(p.guidance, kernel='numpy'),
                                p.vehicle.radius_m)
        collect_s = time.perf_counter() - start
        times, numpy_times = [], []
        for _ in range(1 if quick else args.repeats):
            # in alternation, so that both see the same load
            numpy_times.append(time_decisions(reference, states, 1))
            times.append(time_decisions(guidance, states, 1))
        times, numpy_times = np.concatenate(times), np.concatenate(numpy_times)
        states_by_n[n] = (states, guidance)
        speed[n] = times
        kept = np.mean([decide(guidance, st).n_obstacles for st in states])
        same, total = agreement(p, states)
        print(f'{n:5d} obstacles: {len(states)} states ({collect_s:.1f} s to collect), '
              f'{kept:.1f} obstacles left after pruning on average; decision ({guidance.kernel}) '
              f'median {np.median(times):.3f} ms, p99 {np.percentile(times, 99):.3f} ms, max '
              f'{times.max():.3f} ms; numpy median {np.median(numpy_times):.3f} ms, p99 '
              f'{np.percentile(numpy_times, 99):.3f} ms: '
              f'{np.median(numpy_times) / np.median(times):.1f}x; '
              f'the kernels agree at {same} of {total} states', flush=True)
        print('    stages, numpy:    ' + stage_text(numpy_stages(reference, states)))
        if guidance.kernel == 'compiled':
            print('    stages, compiled: ' + stage_text(compiled_stages(guidance, states)))
        figures[f'numpy_decision_ms_median_{n}'] = round(float(np.median(numpy_times)), 4)
        figures[f'speedup_{n}'] = round(float(np.median(numpy_times) / np.median(times)), 2)
        figures[f'kernels_agree_{n}'] = round(same / total, 4)
    figures['kernel'] = guidance.kernel
    figures['decision_ms_median_45'] = round(float(np.median(speed[45])), 4)
    figures['decision_ms_p99_45'] = round(float(np.percentile(speed[45], 99)), 4)
    figures['decision_ms_median_200'] = round(float(np.median(speed[200])), 4)
    figures['decision_ms_median_1000'] = round(float(np.median(speed[1000])), 4)
    figures['growth_1000_over_45'] = round(figures['decision_ms_median_1000']
                                           / figures['decision_ms_median_45'], 2)

    states, guidance = states_by_n[45]
    subset = states[::max(1, len(states) // (3 if quick else 40))]
    start = time.perf_counter()
    gaps, unsafe, fallbacks, missed = accuracy(
        guidance, subset, rng, n_global=500 if quick else 4000,
        n_local=50 if quick else 400, rounds=4 if quick else 14)
    hard = gaps[np.abs(gaps) > 0] if len(gaps) else gaps
    print(f'accuracy at {len(subset)} states ({time.perf_counter() - start:.1f} s): '
          f'sub-optimality median {np.median(gaps):.5f} m/s, max {gaps.max():.5f} m/s, '
          f'min {gaps.min():.5f} m/s; {len(hard)} states where v^p was not admissible '
          f'(median {np.median(hard) if len(hard) else 0.0:.5f} m/s there); '
          f'{unsafe} unsafe picks; {fallbacks} fallback decisions, {missed} of them where '
          f'the brute force found an admissible velocity', flush=True)
    figures['suboptimality_median_mps'] = round(float(np.median(gaps)), 6)
    figures['suboptimality_max_mps'] = round(float(gaps.max()), 6)
    figures['suboptimality_median_blocked_mps'] = round(
        float(np.median(hard)) if len(hard) else 0.0, 6)
    figures['unsafe_picks'] = int(unsafe)
    figures['fallbacks_missed'] = int(missed)

    for n in (200, 1000):
        # pruning is exact: no pick among many obstacles is inside the exact AVO of all of them
        states, guidance = states_by_n[n]
        start = time.perf_counter()
        bad = unsafe_picks(guidance, states)
        figures[f'unsafe_picks_{n}'] = bad
        print(f'{n} obstacles: {bad} unsafe picks at {len(states)} states, against the exact AVO '
              f'of every obstacle ({time.perf_counter() - start:.1f} s)', flush=True)

    states, guidance = states_by_n[1000]
    figures['peak_mib_1000'] = round(max(peak_memory_mib(guidance, st) for st in states), 3)
    print(f'peak memory of a 1000-obstacle decision: {figures["peak_mib_1000"]:.2f} MiB',
          flush=True)

    figures['rtf_lockstep'] = figures['step_over_pingpong'] = None
    if not args.no_dds:
        rtf, ratio, per_step, rtt = end_to_end(1.0 if quick else None,
                                               100 if quick else 1000)
        print(f'lockstep DDS run: {per_step * 1e3:.2f} ms per step, real-time factor '
              f'{rtf:.2f}; ping-pong round trip {rtt * 1e3:.3f} ms; step / round trip '
              f'{ratio:.1f}', flush=True)
        figures['rtf_lockstep'] = round(rtf, 3)
        figures['step_over_pingpong'] = round(ratio, 2)
    print(json.dumps(figures))
    return figures


if __name__ == '__main__':
    main()
