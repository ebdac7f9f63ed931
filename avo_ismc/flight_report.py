"""
What ``analyze`` reports of a recorded flight, per vehicle, and its figure. No rclpy.

For any bag (:class:`~avo_ismc.bag.flight.Flight`), :func:`flight_summary` gives, for every
vehicle, from what the bag holds:

* ``min_clearance_m`` to the recorded obstacles (each moved at its recorded velocity to each
  odometry stamp), the ``closest_obstacle`` and when (``min_clearance_t_s``);
* ``max_speed_mps`` against ``v_max_mps`` and ``speed_bound_mps`` (v_max plus the sliding band
  at the odometry's period) and the time above that bound;
* ``tracking_error_max_mps``, ``..._rms_mps`` and ``..._p99_mps`` of |v - vbar| where its
  ``cmd_vel`` is recorded (for the baseline vbar is its vcheck);
* ``input_ages_ms``: the median, 99th percentile and largest ``odom_age_ms``,
  ``obstacles_age_ms`` and ``latency_ms`` where its realtime ``guidance/status`` is recorded;
* ``goal_distance_m``: its distance at the end to the last ``goal_pose``, where one is.

and for the flight: the topics taken, where the parameters came from, the messages the checks
rejected, the vehicles refused, and what is missing (``obstacles``, ``commands``).
:func:`flight_figure` draws the path, the speeds, the clearance and the tracking error.
"""

import math

import numpy as np

from avo_ismc.bag import run_parameters
from avo_ismc.core.metrics import CHATTER_PERCENTILE

#: what each missing input costs, for the one line that says so
MISSING = {'obstacles': 'no obstacles recorded: no clearance',
           'commands': 'no cmd_vel recorded: no tracking error'}


def _stats(values):
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if not len(values):
        return None
    return {'median': float(np.median(values)), 'p99': float(np.percentile(values, 99)),
            'max': float(values.max())}


def vehicle_summary(run, i, record, metrics):
    """Return vehicle ``i``'s figures (module docstring)."""
    t = np.asarray(run.t, dtype=float)
    v, r = np.asarray(run.v)[:, i], np.asarray(run.r)[:, i]
    speed = np.linalg.norm(v, axis=1)
    dt = metrics['dt_s']
    out = {'odometry': record.topics.get('odom'), 'commands': record.topics.get('cmd_vel'),
           'method': run.methods[i], 'parameters': run_parameters.describe(record.parameters),
           'max_speed_mps': float(speed.max(initial=0.0)), 'v_max_mps': metrics['v_max_mps'],
           'speed_bound_mps': metrics['speed_bound_mps'],
           'time_above_speed_bound_s': float(np.count_nonzero(
               speed > metrics['speed_bound_mps']) * dt)}
    clearance = run.clearance
    least = clearance.by_vehicle[:, i] if clearance is not None else np.full(len(t), np.inf)
    if np.isfinite(least).any():
        k = int(np.argmin(least))
        column = int(clearance.closest[k, i])
        out.update(min_clearance_m=float(least[k]), min_clearance_t_s=float(t[k]),
                   closest_obstacle=clearance.ids[column] if column >= 0 else '',
                   contact_steps=int(np.count_nonzero(least < 0.0)))
    else:
        out.update(min_clearance_m=math.inf, min_clearance_t_s=math.nan, closest_obstacle='',
                   contact_steps=0)
    s = np.linalg.norm(v[1:] - np.asarray(run.v_bar)[1:, i], axis=1)
    s = s[np.isfinite(s)]
    out.update(tracking_error_max_mps=float(s.max()) if len(s) else math.nan,
               tracking_error_rms_mps=float(np.sqrt(np.mean(s ** 2))) if len(s) else math.nan,
               tracking_error_p99_mps=(float(np.percentile(s, CHATTER_PERCENTILE)) if len(s)
                                       else math.nan))
    ages = {key: _stats(values) for key, values in record.ages.items()}
    out['input_ages_ms'] = {k: a for k, a in ages.items() if a is not None}
    if record.goals:
        goal = np.asarray(record.goals[-1][1], dtype=float)
        out.update(goals=len(record.goals), last_goal_m=[float(x) for x in goal],
                   goal_distance_m=float(np.linalg.norm(r[-1] - goal)) if len(r) else math.nan)
    else:
        out.update(goals=0, goal_distance_m=math.nan)
    return out


def flight_summary(flight, metrics):
    """Return the ``flight`` entry of a bag's metrics (module docstring)."""
    run = flight.run
    return {
        'recorded_by': 'avo_ismc orchestrator' if flight.own else 'another recorder',
        'obstacles': flight.topics.shared.get(flight.topics.obstacles) if flight.topics.obstacles
        else None,
        'missing': list(flight.missing), 'rejected': flight.rejected,
        'refused': list(flight.refused), 'notes': list(flight.notes),
        'vehicles': {vid: vehicle_summary(run, i, record, metrics)
                     for i, (vid, record) in enumerate(zip(run.ids, flight.vehicles))}}


def _mm(x):
    return f'{1e3 * x:+.3f} mm' if math.isfinite(x) else 'n/a'


def flight_lines(summary):
    """Return the lines ``analyze`` prints of a flight's summary (module docstring)."""
    lines = []
    if summary['missing']:
        lines.append('  missing: ' + '; '.join(MISSING.get(m, m) for m in summary['missing']))
    for why in summary['refused']:
        lines.append(f'  refused: {why}')
    for topic, kinds in sorted(summary['rejected'].items()):
        counted = ', '.join(f'{n} {kind}' for kind, n in sorted(kinds.items()))
        lines.append(f'  rejected: {topic}: {counted}')
    for note in summary['notes']:
        lines.append(f'  note: {note}')
    for vid, row in summary['vehicles'].items():
        lines.append(f'  {vid}: odometry {row["odometry"]}, commands {row["commands"] or "none"}'
                     f', obstacles {summary["obstacles"] or "none"}')
        lines.append(f'    parameters: {row["parameters"]}')
        closest = f' ({row["closest_obstacle"]} at {row["min_clearance_t_s"]:.2f} s)' \
            if row['closest_obstacle'] else ''
        lines.append(f'    min clearance {_mm(row["min_clearance_m"])}{closest}, '
                     f'{row["contact_steps"]} steps in contact')
        lines.append(f'    max |v| {row["max_speed_mps"]:.4f} m/s vs v_max '
                     f'{row["v_max_mps"]:.4f} + band = {row["speed_bound_mps"]:.4f} m/s '
                     f'({row["time_above_speed_bound_s"]:.2f} s above)')
        if math.isfinite(row['tracking_error_max_mps']):
            lines.append(f'    |v - vbar| max {row["tracking_error_max_mps"]:.4f}, rms '
                         f'{row["tracking_error_rms_mps"]:.4f}, p99 '
                         f'{row["tracking_error_p99_mps"]:.4f} m/s')
        for key, a in row['input_ages_ms'].items():
            lines.append(f'    {key}: median {a["median"]:.2f}, p99 {a["p99"]:.2f}, max '
                         f'{a["max"]:.2f}')
        if row['goals']:
            lines.append(f'    last goal_pose {row["last_goal_m"]} of {row["goals"]}: '
                         f'{row["goal_distance_m"]:.3f} m away at the end')
    return lines


def flight_figure(run, path, summary=None):
    """Write the path (top view), speeds, clearance and tracking error of every vehicle."""
    from avo_ismc.analysis import _plt, envelope, path_points
    plt = _plt()
    t, r, v = np.asarray(run.t), np.asarray(run.r), np.asarray(run.v)
    n = r.shape[1]
    fig, axes = plt.subplots(2, 2, figsize=(13, 9), constrained_layout=True)
    colours = plt.cm.viridis(np.linspace(0.0, 1.0, max(n, 2)))
    top, speed, clear, track = axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]
    v_max = run.scenario.params.guidance.v_max_mps
    bound = (summary or {}).get('vehicles', {})
    for i, vid in enumerate(run.ids):
        c = colours[i]
        track_xy = path_points(r[:, i])
        top.plot(track_xy[:, 0], track_xy[:, 1], color=c, lw=1.0, label=vid)
        if len(r):
            top.plot(*r[0, i, :2], 'o', color=c, ms=4)
            target = np.asarray(run.target)[i]
            if np.isfinite(target).all():
                top.plot(*target[:2], 'x', color=c, ms=6)
        speed.plot(*envelope(t, np.linalg.norm(v[:, i], axis=1)), color=c, lw=0.8,
                   label=f'{vid} |v|')
        vbar = np.linalg.norm(np.asarray(run.v_bar)[:, i], axis=1)
        if np.isfinite(vbar).any():
            speed.plot(*envelope(t, vbar), '--', color=c, lw=0.8, label=f'{vid} |vbar|')
            track.plot(*envelope(t, np.linalg.norm(v[:, i] - np.asarray(run.v_bar)[:, i],
                                                   axis=1)), color=c, lw=0.6, label=vid)
        if run.clearance is not None:
            least = run.clearance.by_vehicle[:, i]
            clear.plot(*envelope(t, np.where(np.isfinite(least), least, np.nan) * 1e3), color=c,
                       lw=0.8, label=vid)
    speed.axhline(v_max, color='k', lw=0.8, label='v_max')
    first = next(iter(bound.values()), None)
    if first:
        speed.axhline(first['speed_bound_mps'], color='k', lw=0.8, ls=':',
                      label='v_max + sliding band')
    clear.axhline(0.0, color='r', lw=1.0, label='contact')
    top.set(title='path (top view; o start, x target)', xlabel='x [m]', ylabel='y [m]')
    top.set_aspect('equal', adjustable='datalim')
    speed.set(title='speed', xlabel='t [s]', ylabel='[m/s]')
    clear.set(title='clearance to the nearest recorded obstacle (distance - rho)',
              xlabel='t [s]', ylabel='[mm]')
    clear.set_yscale('symlog', linthresh=1.0)
    track.set(title='tracking error |v - vbar| (where cmd_vel is recorded)', xlabel='t [s]',
              ylabel='[m/s]')
    for ax in axes.flat:
        if ax.get_legend_handles_labels()[0] and n <= 16:
            ax.legend(fontsize=7, loc='best')
    fig.suptitle(f'{run.scenario.name}: {n} vehicle{"s" if n > 1 else ""}')
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return fig
