"""
Run metrics of Section 4 from time series (of the reference loop or of a recording).

The metrics of :func:`compute_metrics` (all SI, time in s):

* ``time_to_target_s``: the first instant within ``tolerance_m`` of the target (NaN if never).
* ``min_clearance_m`` (overall) and ``min_clearance_per_obstacle_m``: distance - rho_AB.
* ``collision_steps``, ``collision_time_s`` (steps x dt) and ``max_penetration_m``.
* ``max_speed_mps`` and ``time_above_v_max_s``.
* ``s_max_mps``, ``s_rms_mps`` and ``chattering_amplitude_mps`` of |s| = |v - vbar| over
  t > 0. The chattering amplitude is the 99th percentile of |s(t)| over t > 0: the height of
  the band that |s| chatters in, as in the paper's Figure 3(b), whose "maximum amplitude" is
  0.055 m/s, without the single worst sample. For the baseline, vbar is its command vcheck.
* ``control_effort_ns``: the integral of |u| dt [N s]; ``max_abs_u_n``: max |u_i| per axis.
* ``empty_set_decisions``: guidance decisions where no admissible velocity was found.

:class:`RunSummary`, what ``simulate`` and the orchestrator print, is a subset of them.
"""

from dataclasses import asdict, dataclass
import math

import numpy as np

CHATTER_PERCENTILE = 99.0


@dataclass(frozen=True)
class RunSummary:
    """
    The figures ``simulate`` prints for one run.

    ``min_clearance_m``: min over time and obstacles of |r_A - r_B| - rho_AB (negative means
    overlap); ``collision_steps``: recorded instants with any overlap; ``max_s_norm_mps``:
    max |v - vbar| after t = 0.
    """

    method: str
    reached: bool
    time_to_target_s: float
    steps: int
    min_clearance_m: float
    closest_obstacle: str
    collision_steps: int
    max_penetration_m: float
    max_speed_mps: float
    v_max_mps: float
    max_s_norm_mps: float
    empty_set_decisions: int
    wall_time_s: float

    def as_dict(self):
        """Return a JSON-ready dictionary."""
        return asdict(self)


def clearances(r, obstacle_position, vehicle_radius, obstacle_radius):
    """|r_A - r_B| - rho_AB for every instant and obstacle: (K+1, M) [m]."""
    diff = np.asarray(r)[:, None, :] - np.asarray(obstacle_position)
    rho = vehicle_radius + np.asarray(obstacle_radius)[None, :]
    return np.linalg.norm(diff, axis=2) - rho


def summarize(result) -> RunSummary:
    """Summarise a :class:`~avo_ismc.core.simulation.RunResult` of the reference loop."""
    sc = result.scenario
    return summarize_series(
        method=result.method, t=result.t, r=result.r, v=result.v, v_bar=result.v_bar,
        obstacle_position=result.obstacle_position, obstacle_radius=result.obstacle_radius,
        obstacle_ids=[o.id for o in sc.obstacles], vehicle_radius_m=sc.params.vehicle.radius_m,
        v_max_mps=sc.params.guidance.v_max_mps, target=sc.target_position_m,
        tolerance_m=sc.params.simulation.target_tolerance_m, admissible=result.admissible,
        wall_time_s=result.wall_time_s)


def summarize_series(method, t, r, v, v_bar, obstacle_position, obstacle_radius, obstacle_ids,
                     vehicle_radius_m, v_max_mps, target, tolerance_m, admissible=None,
                     wall_time_s=math.nan) -> RunSummary:
    """
    Summarise time series (states K+1 rows, commands per step) with :func:`compute_metrics`.

    ``admissible`` (per decision) may be None when it was not recorded; the count is then -1.
    """
    m = compute_metrics(method, t, r, v, v_bar, None, obstacle_position, obstacle_ids,
                        obstacle_radius, vehicle_radius_m, v_max_mps, target, tolerance_m,
                        admissible)
    return RunSummary(
        method=method, reached=m['reached'], time_to_target_s=m['time_to_target_s'],
        steps=m['steps'], min_clearance_m=m['min_clearance_m'],
        closest_obstacle=m['closest_obstacle'] or '(none)',
        collision_steps=m['collision_steps'], max_penetration_m=m['max_penetration_m'],
        max_speed_mps=m['max_speed_mps'], v_max_mps=m['v_max_mps'],
        max_s_norm_mps=m['s_max_mps'], empty_set_decisions=m['empty_set_decisions'],
        wall_time_s=float(wall_time_s))


def compute_metrics(method, t, r, v, v_bar, u, obstacle_position, obstacle_ids, obstacle_radius,
                    vehicle_radius_m, v_max_mps, target, tolerance_m=0.1, admissible=None):
    """
    Return the metrics of one run as a JSON-ready dictionary; see the module docstring.

    States ``t``, ``r``, ``v`` and ``obstacle_position`` have one row per instant t_0..t_K;
    ``v_bar``, ``u`` and ``admissible`` one per step: rows from K on, and NaN rows, are
    ignored. ``u`` or ``admissible`` may be None (not recorded): effort and forces are then NaN,
    the empty-set count -1.
    """
    t, r, v = np.asarray(t, float), np.asarray(r, float), np.asarray(v, float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    dist = np.linalg.norm(r - np.asarray(target, float), axis=1)
    within = np.flatnonzero(dist <= tolerance_m)
    clear = clearances(r, obstacle_position, vehicle_radius_m, obstacle_radius)
    clear = np.where(np.isfinite(clear), clear, np.inf)
    per_instant = clear.min(axis=1) if clear.shape[1] else np.full(len(t), np.inf)
    in_collision = per_instant < 0.0
    speed = np.linalg.norm(v, axis=1)
    # per-step quantities of steps 0..K-1 only: a bag also holds the final state's command,
    # which no step follows
    steps = max(0, len(t) - 1)
    n = min(len(v_bar), steps)
    s = np.linalg.norm(v[:n] - np.asarray(v_bar, float)[:n], axis=1)[1:]
    s = s[np.isfinite(s)]
    if u is None:
        effort, max_u = math.nan, [math.nan] * 3
    else:
        u = np.asarray(u, float)[:steps]
        u = u[np.all(np.isfinite(u), axis=1)] if len(u) else np.zeros((0, 3))
        effort = float(np.linalg.norm(u, axis=1).sum() * dt)
        max_u = [float(x) for x in (np.abs(u).max(axis=0) if len(u) else np.zeros(3))]
    per_obstacle = clear.min(axis=0) if len(t) else np.zeros(len(obstacle_ids))
    if admissible is None:
        empty = -1
    else:
        decided = np.asarray(admissible, float)[:steps]
        empty = int(np.count_nonzero(decided[np.isfinite(decided)] < 0.5))
    return {
        'method': method,
        'steps': int(len(t) - 1),
        'dt_s': dt,
        'reached': bool(len(within)),
        'time_to_target_s': float(t[within[0]]) if len(within) else math.nan,
        'final_distance_to_target_m': float(dist[-1]) if len(dist) else math.nan,
        'min_clearance_m': float(per_instant.min()) if len(t) else math.inf,
        'closest_obstacle': (obstacle_ids[int(np.argmin(per_obstacle))]
                             if len(obstacle_ids) else ''),
        'min_clearance_per_obstacle_m': dict(zip(obstacle_ids, map(float, per_obstacle))),
        'collision_steps': int(np.count_nonzero(in_collision)),
        'collision_time_s': float(np.count_nonzero(in_collision) * dt),
        'max_penetration_m': float(max(0.0, -per_instant.min())) if len(t) else 0.0,
        'max_speed_mps': float(speed.max()) if len(speed) else 0.0,
        'v_max_mps': float(v_max_mps),
        'time_above_v_max_s': float(np.count_nonzero(speed > v_max_mps) * dt),
        's_max_mps': float(s.max()) if len(s) else math.nan,
        's_rms_mps': float(np.sqrt(np.mean(s ** 2))) if len(s) else math.nan,
        'chattering_amplitude_mps': (float(np.percentile(s, CHATTER_PERCENTILE)) if len(s)
                                     else math.nan),
        'control_effort_ns': effort,
        'max_abs_u_n': max_u,
        'empty_set_decisions': empty,
    }


def format_summary(summary: RunSummary, label: str = '') -> str:
    """Format the summary's figures as a readable block."""
    s = summary
    reach = (f'yes, at t = {s.time_to_target_s:.2f} s' if s.reached
             else f'no (stopped after {s.steps} steps)')
    over = s.max_speed_mps - s.v_max_mps
    lines = [
        f'== {s.method}: {label}' if label else f'== {s.method}',
        f'  reached target        : {reach}',
        f'  min clearance         : {s.min_clearance_m * 1e3:+.3f} mm '
        f'(distance - rho_AB, closest: {s.closest_obstacle})',
        f'  steps in collision    : {s.collision_steps} of {s.steps + 1} '
        f'(max penetration {s.max_penetration_m * 1e3:.3f} mm)',
        f'  max |v|               : {s.max_speed_mps:.4f} m/s vs v_max {s.v_max_mps:.4f} m/s '
        f'({"above" if over > 0 else "within"} by {abs(over):.4f} m/s)',
        f'  max |s| after t = 0   : {s.max_s_norm_mps:.4f} m/s' + (
            ' (baseline: |v - vcheck|, it has no filter)' if s.method == 'avo' else ''),
        '  empty admissible set  : ' + (
            f'{s.empty_set_decisions} decisions' if s.empty_set_decisions >= 0
            else 'not recorded'),
        f'  wall time             : {s.wall_time_s:.2f} s',
    ]
    return '\n'.join(lines)
