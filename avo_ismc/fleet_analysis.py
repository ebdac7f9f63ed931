"""
What ``analyze`` and the campaigns make of a run of several vehicles. No rclpy.

* :func:`fleet_series`: the arrays of a run, in process (:class:`~avo_ismc.core.fleet.FleetResult`)
  or recorded (:class:`~avo_ismc.fleet_bag.RecordedFleet`), in one form;
* :func:`fleet_metrics_of`: :func:`~avo_ismc.core.fleet_metrics.fleet_metrics` plus the largest
  sliding variable |v - vbar| and the decisions without an admissible velocity;
* :func:`campaign_row`: the campaign's row of such a run: its collision steps count contact
  between vehicles and with obstacles, ``reached`` means every vehicle arrived, its time is
  the time until all arrived, and its clearance the smaller of the two;
* :func:`fleet_figure`: the 3-D trajectories and a top view, with the closest approach.
"""

import math

import numpy as np

from avo_ismc.core.fleet_metrics import fleet_metrics


def fleet_series(run):
    """Return ``dict(ids, t, r, v, v_bar, admissible, radius, target, obstacle_*, params)``."""
    p = run.scenario.params
    v_bar = np.asarray(run.v_bar, dtype=float)
    if len(v_bar) == len(run.t) - 1:            # in process: one command per step
        v_bar = np.concatenate([v_bar, np.full((1,) + v_bar.shape[1:], np.nan)])
    admissible = np.asarray(run.admissible, dtype=float)
    if len(admissible) == len(run.t) - 1:
        admissible = np.concatenate([admissible, np.full((1,) + admissible.shape[1:], np.nan)])
    return dict(ids=list(run.ids), t=np.asarray(run.t), r=np.asarray(run.r), v=np.asarray(run.v),
                v_bar=v_bar, admissible=admissible, radius=np.asarray(run.radius),
                target=np.asarray(run.target), obstacle_position=run.obstacle_position,
                obstacle_radius=run.obstacle_radius, params=p,
                decision_s=getattr(run, 'decision_s', None), name=run.scenario.name)


def fleet_metrics_of(run):
    """Return the metrics of a run of several vehicles (in process or recorded)."""
    s = fleet_series(run)
    p = s['params']
    m = fleet_metrics(s['ids'], s['t'], s['r'], s['v'], s['radius'], s['target'],
                      p.simulation.target_tolerance_m, p.guidance.v_max_mps,
                      s['obstacle_position'], s['obstacle_radius'], s['decision_s'])
    sliding = np.linalg.norm(s['v'][1:] - s['v_bar'][1:], axis=-1)
    m['s_max_mps'] = float(np.nanmax(sliding)) if np.isfinite(sliding).any() else math.nan
    decided = np.isfinite(s['admissible'])
    m['empty_set_decisions'] = int((decided & (s['admissible'] < 0.5)).sum())
    m['speed_tolerance_mps'] = float(np.linalg.norm(p.sliding_band_mps()))
    return m


def campaign_row(m):
    """Return the campaign's fields of a run's :func:`fleet_metrics_of` (module docstring)."""
    clearance = min(m['min_pair_clearance_m'], m['min_obstacle_clearance_m'])
    return dict(reached=bool(m['reached'] and not m['late']),
                time_to_target_s=m['time_all_arrived_s'], min_clearance_m=clearance,
                collision_steps=int(m['pair_contact_steps'] + m['obstacle_contact_steps']),
                max_penetration_m=max(0.0, -clearance), max_speed_mps=m['max_speed_mps'],
                v_max_mps=m['v_max_mps'], s_max_mps=m['s_max_mps'],
                empty_set_decisions=m['empty_set_decisions'], vehicles=m['vehicles'],
                min_pair_clearance_m=m['min_pair_clearance_m'],
                min_obstacle_clearance_m=m['min_obstacle_clearance_m'],
                late=len(m['late']))


def fleet_figure(run, path, metrics=None):
    """Write the 3-D trajectories and a top view (x-y) of every vehicle to ``path``."""
    from avo_ismc.analysis import _plt
    plt = _plt()
    s = fleet_series(run)
    m = metrics or fleet_metrics_of(run)
    fig = plt.figure(figsize=(13, 6))
    ax3 = fig.add_subplot(1, 2, 1, projection='3d')
    top = fig.add_subplot(1, 2, 2)
    colours = plt.cm.viridis(np.linspace(0.0, 1.0, max(len(s['ids']), 2)))
    for i, vid in enumerate(s['ids']):
        r = s['r'][:, i]
        ax3.plot(r[:, 0], r[:, 1], r[:, 2], color=colours[i], lw=1.0)
        ax3.scatter(*r[0], color=colours[i], marker='o', s=12)
        ax3.scatter(*s['target'][i], color=colours[i], marker='x', s=20)
        top.plot(r[:, 0], r[:, 1], color=colours[i], lw=1.0, label=vid)
        top.plot(*r[0, :2], 'o', color=colours[i], ms=3)
        top.plot(*s['target'][i, :2], 'x', color=colours[i], ms=4)
    obstacles = np.asarray(s['obstacle_position'])
    if obstacles.size:
        for j in range(obstacles.shape[1]):
            ax3.plot(*obstacles[:, j].T, color='0.6', lw=0.5)
            top.plot(obstacles[:, j, 0], obstacles[:, j, 1], color='0.6', lw=0.5)
    pair = m.get('closest_pair') or []
    if pair:
        k = int(np.argmin(np.abs(s['t'] - m['min_pair_clearance_t_s'])))
        a, b = (s['ids'].index(v) for v in pair)
        top.plot([s['r'][k, a, 0], s['r'][k, b, 0]], [s['r'][k, a, 1], s['r'][k, b, 1]], 'r-',
                 lw=2.0, label=f'closest: {pair[0]}-{pair[1]} '
                 f'{1e3 * m["min_pair_clearance_m"]:.2f} mm')
    ax3.set_xlabel('x [m]')
    ax3.set_ylabel('y [m]')
    ax3.set_zlabel('z [m]')
    arrived = m['time_all_arrived_s']
    ax3.set_title(f'{s["name"]}: {len(s["ids"])} vehicles, all arrived '
                  + (f'{arrived:.2f} s' if math.isfinite(arrived) else 'never'))
    top.set_aspect('equal', adjustable='datalim')
    top.set_xlabel('x [m]')
    top.set_ylabel('y [m]')
    top.set_title(f'top view; contact steps: pairs {m["pair_contact_steps"]}, '
                  f'obstacles {m["obstacle_contact_steps"]}')
    if len(s['ids']) <= 16:
        top.legend(fontsize=7, loc='best')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_fleet_summary(m, label=''):
    """Return the lines ``orchestrator`` and ``analyze`` print for several vehicles."""
    lines = [f'{label}: {m["vehicles"]} vehicles' if label else f'{m["vehicles"]} vehicles']
    arrived = m['time_all_arrived_s']
    when = (f'{arrived:.2f} s' if math.isfinite(arrived) else
            f'no (run of {m["duration_s"]:.2f} s; not arrived: {", ".join(m["not_arrived"])})')
    lines.append(f'  all arrived: {when}'
                 + (f'; late (> 3x straight line): {", ".join(m["late"])}' if m['late'] else ''))
    pair = m['closest_pair']
    lines.append(f'  min pairwise clearance: {1e3 * m["min_pair_clearance_m"]:.2f} mm'
                 + (f' ({pair[0]}-{pair[1]} at {m["min_pair_clearance_t_s"]:.2f} s)'
                    if pair else '') + f', steps in contact {m["pair_contact_steps"]}')
    lines.append(f'  min obstacle clearance: {1e3 * m["min_obstacle_clearance_m"]:.2f} mm, '
                 f'steps in contact {m["obstacle_contact_steps"]}')
    lines.append(f'  max speed: {m["max_speed_mps"]:.4f} m/s (v_max {m["v_max_mps"]})')
    for vid, row in m['per_vehicle'].items():
        lines.append(f'  {vid}: arrived {row["arrival_s"]:.2f} s, path {row["path_length_m"]:.2f}'
                     f' m, clearance to peers {1e3 * row["min_pair_clearance_m"]:.2f} mm')
    return '\n'.join(lines)
