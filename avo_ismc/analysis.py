"""
What ``analyze``, the orchestrator and the campaigns make of a run: tables and figures. No rclpy.

The metrics are those of :func:`avo_ismc.core.metrics.run_metrics`, whose module docstring
defines each of them. :func:`figure` draws a run: the layout of the paper's Figure 3 (ismc) or
Figure 4 (avo) for one vehicle (:func:`method_figure`), the 3-D trajectories and a top view
for several (:func:`trajectories_figure`).
"""

import json
import math

import numpy as np

from avo_ismc.core.metrics import obstacle_clearances, run_metrics


def json_ready(x):
    """Return ``x`` with every non-finite float as None, at any depth (JSON has no NaN)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    return x


def write_json(metrics, path):
    """Write metrics as JSON (NaN as null)."""
    with open(path, 'w', encoding='utf-8') as f:
        json.dump(json_ready(metrics), f, indent=2)


ROWS = [('time to target [s]', 'time_to_target_s', '{:.2f}'),
        ('min clearance [mm]', 'min_clearance_m', '{:+.3f}', 1e3),
        ('closest obstacle', 'closest_obstacle', '{}'),
        ('collision steps', 'collision_steps', '{}'),
        ('time in collision [s]', 'collision_time_s', '{:.2f}'),
        ('max penetration [mm]', 'max_penetration_m', '{:.3f}', 1e3),
        ('max |v| [m/s]', 'max_speed_mps', '{:.4f}'),
        ('v_max [m/s]', 'v_max_mps', '{:.4f}'),
        ('time above v_max [s]', 'time_above_v_max_s', '{:.2f}'),
        ('max |s| [m/s]', 's_max_mps', '{:.4f}'),
        ('RMS |s| [m/s]', 's_rms_mps', '{:.4f}'),
        ('chattering amplitude [m/s]', 'chattering_amplitude_mps', '{:.4f}'),
        ('control effort [N s]', 'control_effort_ns', '{:.2f}'),
        ('max |u_x|, |u_y|, |u_z| [N]', 'max_abs_u_n', 'vec'),
        ('empty admissible set', 'empty_set_decisions', '{}')]


def _cell(metrics, row):
    value = metrics[row[1]]
    if row[2] == 'vec':
        return ', '.join(f'{x:.2f}' for x in value)
    if isinstance(value, float) and not math.isfinite(value):
        return 'n/a'
    if len(row) > 3:
        value = value * row[3]
    if row[1] == 'empty_set_decisions' and value < 0:
        return 'not recorded'
    return row[2].format(value)


def format_table(columns, markdown=False):
    """Format a table with one column per ``(title, metrics)``, plain or Markdown."""
    titles = [t for t, _ in columns]
    lines = [[name] + [_cell(m, row) for _, m in columns] for row in ROWS for name in [row[0]]]
    if markdown:
        out = ['| metric | ' + ' | '.join(titles) + ' |',
               '|---|' + '---|' * len(titles)]
        out += ['| ' + ' | '.join(line) + ' |' for line in lines]
        return '\n'.join(out)
    widths = [max(len(x) for x in col) for col in zip(['metric'] + titles, *lines)]
    fmt = '  '.join(f'{{:<{w}}}' for w in widths)
    return '\n'.join([fmt.format('metric', *titles), fmt.format(*('-' * w for w in widths))]
                     + [fmt.format(*line) for line in lines])


# ----------------------------------------------------------------------------- figures

#: a line of more points than this is drawn as its envelope (each bin's least and largest),
#: which looks the same at a figure's resolution and keeps a long flight's figure small
MAX_POINTS = 8000


def envelope(t, y, max_points=MAX_POINTS):
    """
    Return ``(t, y)`` of a 1-D series as it is drawn: itself, or its envelope if it is long.

    The envelope keeps, of each of ``max_points / 2`` bins, the samples where ``y`` is least
    and largest, in time order: every extreme is still drawn.
    """
    t, y = np.asarray(t), np.asarray(y)
    n = len(y)
    if n <= max_points:
        return t, y
    size = -(-n // (max_points // 2))
    pad = (-n) % size
    filled = np.concatenate([np.where(np.isfinite(y), y, np.nan), np.full(pad, np.nan)])
    blocks = filled.reshape(-1, size)
    valid = np.isfinite(blocks).any(axis=1)
    lo = np.where(valid, np.nanargmin(np.where(valid[:, None], blocks, 0.0), axis=1), 0)
    hi = np.where(valid, np.nanargmax(np.where(valid[:, None], blocks, 0.0), axis=1), 0)
    base = np.arange(len(blocks)) * size
    idx = np.unique(np.concatenate([base + lo, base + hi, [n - 1]]))
    idx = idx[idx < n]
    return t[idx], y[idx]


def path_points(points, max_points=MAX_POINTS):
    """Return every k-th row of a path (and its last), at most about ``max_points`` rows."""
    points = np.asarray(points)
    if len(points) <= max_points:
        return points
    step = -(-len(points) // max_points)
    return np.concatenate([points[::step], points[-1:]])


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _distances(run):
    diff = np.asarray(run.r)[:, :1] - np.asarray(run.obstacle_position)
    return np.linalg.norm(diff, axis=2)


def _nearest(run):
    """(K+1,) the first vehicle's clearance to its nearest obstacle (NaN where none)."""
    least = run.clearance.by_vehicle[:, 0] if run.clearance is not None else np.full(
        len(run.t), np.inf)
    return np.where(np.isfinite(least), least, np.nan)


def per_instant_clearance(run):
    """(K+1,) the smallest clearance to any obstacle of any vehicle (inf where none)."""
    if run.clearance is not None:
        return run.clearance.per_instant
    return obstacle_clearances(run.r, run.radius, run.obstacle_position,
                               run.obstacle_radius).min(axis=(1, 2), initial=np.inf)


def figure(run, path, metrics=None):
    """Draw ``run`` to ``path``: :func:`method_figure` for one vehicle, else the trajectories."""
    if len(run.ids) == 1:
        return method_figure(run, path)
    return trajectories_figure(run, path, metrics)


def method_figure(run, path):
    """
    Write the paper's Figure 3 (ismc) or Figure 4 (avo) layout to ``path``; return the figure.

    ``run``: a :class:`~avo_ismc.core.simulation.RunResult` of one vehicle. Figure 3: (a)
    velocity components and commands, (b) |s|, (c) control components, (d) |v| and |vcheck|
    with the bound, (e) distances to the obstacles with rho_AB. Figure 4: (a) velocities, (b)
    control, (c) speeds, (d) distances, (e) a zoom of (d) around the closest approach.
    """
    plt = _plt()
    t = np.asarray(run.t)
    v, v_bar, u, v_check = (np.asarray(getattr(run, name))[:, 0]
                            for name in ('v', 'v_bar', 'u', 'v_check'))
    v_max = run.scenario.params.guidance.v_max_mps
    rho = run.radius[0] + np.asarray(run.obstacle_radius)
    dist = _distances(run)
    ismc = run.methods[0] == 'ismc'
    fig, axes = plt.subplots(5, 1, figsize=(8, 14), constrained_layout=True)
    colors = ('tab:blue', 'tab:orange', 'tab:green')
    ax = axes[0]
    for i, name in enumerate('xyz'):
        ax.plot(*envelope(t, v[:, i]), color=colors[i], label=f'$v_{name}$')
        ax.plot(*envelope(t, v_bar[:, i]), '--', color=colors[i],
                label=(r'$\bar v_' if ismc else r'$\check v_') + name + '$')
    ax.set(title='(a) velocity components and commands', xlabel='t [s]', ylabel='[m/s]')
    ax.legend(ncol=3, fontsize='small')
    panels = list(axes[1:])
    if ismc:
        ax = panels.pop(0)
        ax.plot(*envelope(t, np.linalg.norm(v - v_bar, axis=1)), label=r'$\|s\|$')
        ax.set(title='(b) sliding variable', xlabel='t [s]', ylabel=r'$\|v - \bar v\|$ [m/s]')
        ax.legend()
    ax = panels.pop(0)
    for i, name in enumerate('xyz'):
        ax.plot(*envelope(t, u[:, i]), color=colors[i], label=f'$u_{name}$')
    ax.set(title=f'({"c" if ismc else "b"}) control components', xlabel='t [s]',
           ylabel='[N]')
    ax.legend(ncol=3)
    ax = panels.pop(0)
    ax.plot(*envelope(t, np.linalg.norm(v, axis=1)), label=r'$\|v\|$')
    ax.plot(*envelope(t, np.linalg.norm(v_check, axis=1)), '--',
            label='target speed \u2016v\u030c\u2016')
    ax.axhline(v_max, color='k', lw=0.8, label='$v^{max}$')
    ax.set(title=f'({"d" if ismc else "c"}) speed and target speed', xlabel='t [s]',
           ylabel='[m/s]')
    ax.legend()
    ax = panels.pop(0)
    letter = 'e' if ismc else 'd'
    if dist.shape[1]:
        for j in range(dist.shape[1]):
            ax.plot(*envelope(t, dist[:, j]), lw=0.6)
        ax.axhline(float(np.min(rho)) if len(rho) else 0.0, color='r', lw=1.0,
                   label=r'$\rho_{AB}$')
        ax.set(title=f'({letter}) distance to every obstacle', xlabel='t [s]', ylabel='[m]',
               ylim=(0, max(10.0, float(np.min(rho)) * 2 if len(rho) else 1.0)))
    else:           # the obstacles reduced to the nearest at read time (a long bag)
        ax.plot(*envelope(t, _nearest(run) * 1e3), lw=0.8, label='nearest obstacle')
        ax.axhline(0.0, color='r', lw=1.0, label='contact')
        ax.set(title=f'({letter}) clearance to the nearest obstacle (distance - '
               + r'$\rho_{AB}$)', xlabel='t [s]', ylabel='[mm]')
        ax.set_yscale('symlog', linthresh=1.0)
    ax.legend()
    if not ismc:
        ax = panels.pop(0)
        if dist.size:
            clear = dist - rho[None, :]
            i, j = np.unravel_index(np.nanargmin(clear), clear.shape)
            lo, hi = max(0, i - 100), min(len(t), i + 100)
            ax.plot(t[lo:hi], dist[lo:hi, j], label=f'closest obstacle ({j})')
            ax.axhline(rho[j], color='r', lw=1.0, label=r'$\rho_{AB}$')
            span = max(abs(clear[i, j]) * 3, 2e-3)
            ax.set(ylim=(rho[j] - span, rho[j] + span))
        elif np.isfinite(_nearest(run)).any():
            nearest = _nearest(run)
            i = int(np.nanargmin(nearest))
            lo, hi = max(0, i - 100), min(len(t), i + 100)
            ax.plot(t[lo:hi], nearest[lo:hi] * 1e3, label='nearest obstacle')
            ax.axhline(0.0, color='r', lw=1.0, label='contact')
            ax.set(ylabel='clearance [mm]')
        ax.set(title='(e) zoom on the closest approach', xlabel='t [s]', ylabel='[m]')
        ax.legend()
    fig.suptitle('Proposed method (AVO + filter + integral SMC)' if ismc
                 else 'Original AVO (proportional law)')
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return fig


def comparison_figure(runs_by_method, path):
    """
    Write speeds and clearances of both methods on shared axes to ``path``.

    With several vehicles, the highest speed and the smallest clearance of any of them.
    """
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True, constrained_layout=True)
    for method, run in runs_by_method.items():
        t = np.asarray(run.t)
        axes[0].plot(*envelope(t, np.linalg.norm(run.v, axis=-1).max(axis=1)),
                     label=f'{method}: ' + r'$\|v\|$')
        clear = per_instant_clearance(run)
        axes[1].plot(*envelope(t, np.where(np.isfinite(clear), clear, np.nan) * 1e3),
                     label=f'{method}')
    v_max = next(iter(runs_by_method.values())).scenario.params.guidance.v_max_mps
    axes[0].axhline(v_max, color='k', lw=0.8, label='$v^{max}$')
    axes[0].set(title='speed', ylabel='[m/s]')
    axes[1].axhline(0.0, color='r', lw=1.0, label='contact')
    axes[1].set(title='minimum clearance over all obstacles (distance - rho_AB)',
                ylabel='[mm]', xlabel='t [s]', yscale='symlog')
    for ax in axes:
        ax.legend()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return fig


def trajectories_figure(run, path, metrics=None):
    """Write the 3-D trajectories and a top view (x-y) of every vehicle to ``path``."""
    plt = _plt()
    metrics = metrics or run_metrics(run)
    m = metrics['fleet']
    ids, r_all, target = list(run.ids), np.asarray(run.r), np.asarray(run.target)
    fig = plt.figure(figsize=(13, 6))
    ax3 = fig.add_subplot(1, 2, 1, projection='3d')
    top = fig.add_subplot(1, 2, 2)
    colours = plt.cm.viridis(np.linspace(0.0, 1.0, max(len(ids), 2)))
    for i, vid in enumerate(ids):
        r = path_points(r_all[:, i])
        ax3.plot(r[:, 0], r[:, 1], r[:, 2], color=colours[i], lw=1.0)
        ax3.scatter(*r[0], color=colours[i], marker='o', s=12)
        ax3.scatter(*target[i], color=colours[i], marker='x', s=20)
        top.plot(r[:, 0], r[:, 1], color=colours[i], lw=1.0, label=vid)
        top.plot(*r[0, :2], 'o', color=colours[i], ms=3)
        top.plot(*target[i, :2], 'x', color=colours[i], ms=4)
    obstacles = np.asarray(run.obstacle_position)
    if obstacles.size:
        for j in range(obstacles.shape[1]):
            track = path_points(obstacles[:, j])
            ax3.plot(*track.T, color='0.6', lw=0.5)
            top.plot(track[:, 0], track[:, 1], color='0.6', lw=0.5)
    pair = m.get('closest_pair') or []
    if pair:
        k = int(np.argmin(np.abs(np.asarray(run.t) - m['min_pair_clearance_t_s'])))
        a, b = (ids.index(v) for v in pair)
        top.plot([r_all[k, a, 0], r_all[k, b, 0]], [r_all[k, a, 1], r_all[k, b, 1]], 'r-',
                 lw=2.0, label=f'closest: {pair[0]}-{pair[1]} '
                 f'{1e3 * m["min_pair_clearance_m"]:.2f} mm')
    ax3.set_xlabel('x [m]')
    ax3.set_ylabel('y [m]')
    ax3.set_zlabel('z [m]')
    arrived = metrics['time_to_target_s']
    ax3.set_title(f'{run.scenario.name}: {len(ids)} vehicles, all arrived '
                  + (f'{arrived:.2f} s' if math.isfinite(arrived) else 'never'))
    top.set_aspect('equal', adjustable='datalim')
    top.set_xlabel('x [m]')
    top.set_ylabel('y [m]')
    top.set_title(f'top view; contact steps: pairs {m["pair_contact_steps"]}, '
                  f'obstacles {m["obstacle_contact_steps"]}')
    if len(ids) <= 16:
        top.legend(fontsize=7, loc='best')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
