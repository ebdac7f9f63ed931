"""Run metrics of Section 4 from time series (of the reference loop or of a recording)."""

from dataclasses import asdict, dataclass
import math

import numpy as np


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
        v_max_mps=sc.params.guidance.v_max_mps, reached=result.reached,
        admissible=result.admissible, wall_time_s=result.wall_time_s)


def summarize_series(method, t, r, v, v_bar, obstacle_position, obstacle_radius, obstacle_ids,
                     vehicle_radius_m, v_max_mps, reached, admissible=None,
                     wall_time_s=math.nan) -> RunSummary:
    """
    Summarise time series: states (K+1 rows), commands ``v_bar`` (K or K+1 rows).

    ``admissible`` (per decision) may be None when it was not recorded; the count is then -1.
    """
    t, r, v = np.asarray(t), np.asarray(r), np.asarray(v)
    clear = clearances(r, obstacle_position, vehicle_radius_m, obstacle_radius)
    if np.any(np.isfinite(clear)):
        per_instant = np.where(np.isfinite(clear), clear, np.inf).min(axis=1)
        j = np.unravel_index(np.nanargmin(clear), clear.shape)[1]
        min_clear, closest = float(np.nanmin(clear)), obstacle_ids[j]
    else:
        per_instant, min_clear, closest = np.zeros(0), math.inf, '(none)'
    n = min(len(v_bar), len(v))
    s = v[:n] - np.asarray(v_bar)[:n]
    s_norm = np.linalg.norm(s[1:], axis=1) if n > 1 else np.zeros(1)
    return RunSummary(
        method=method, reached=bool(reached),
        time_to_target_s=float(t[-1]) if reached else math.nan,
        steps=len(t) - 1, min_clearance_m=min_clear, closest_obstacle=closest,
        collision_steps=int(np.count_nonzero(per_instant < 0.0)),
        max_penetration_m=float(max(0.0, -min_clear)),
        max_speed_mps=float(np.linalg.norm(v, axis=1).max()),
        v_max_mps=float(v_max_mps),
        max_s_norm_mps=float(np.nanmax(s_norm)) if np.any(np.isfinite(s_norm)) else math.nan,
        empty_set_decisions=(-1 if admissible is None
                             else int(np.count_nonzero(~np.asarray(admissible)))),
        wall_time_s=float(wall_time_s))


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
