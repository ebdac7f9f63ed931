"""
Run metrics and the paper's figures, from time series of a recorded (or reference) run.

No rclpy. The metrics are those of :func:`avo_ismc.core.metrics.compute_metrics`, whose
module docstring defines each of them.
"""

import json
import math

import numpy as np

from avo_ismc.core.metrics import compute_metrics


def metrics_of_recording(rec, tolerance_m=0.1):
    """Return the metrics of a :class:`avo_ismc.bag_io.RecordedRun`, from its topics alone."""
    info = rec.info
    missing = [k for k in ('method', 'v_max_mps', 'vehicle_radius_m', 'target_position_m')
               if k not in info]
    if missing:
        raise ValueError(f'the bag lacks guidance/status or vehicle/markers ({missing})')
    return compute_metrics(info['method'], rec.t, rec.r, rec.v, rec.v_bar, rec.u,
                           rec.obstacle_position, rec.obstacle_ids, rec.obstacle_radius,
                           info['vehicle_radius_m'], info['v_max_mps'],
                           info['target_position_m'], tolerance_m, rec.admissible)


def metrics_of_reference(result, tolerance_m=None):
    """Return the metrics of a :class:`avo_ismc.core.simulation.RunResult`."""
    sc = result.scenario
    tol = sc.params.simulation.target_tolerance_m if tolerance_m is None else tolerance_m
    return compute_metrics(result.method, result.t, result.r, result.v, result.v_bar,
                           result.u, result.obstacle_position, [o.id for o in sc.obstacles],
                           result.obstacle_radius, sc.params.vehicle.radius_m,
                           sc.params.guidance.v_max_mps, sc.target_position_m, tol,
                           result.admissible.astype(float))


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

def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _distances(series):
    diff = np.asarray(series['r'])[:, None, :] - np.asarray(series['obstacle_position'])
    return np.linalg.norm(diff, axis=2)


def method_figure(series, path):
    """
    Write the paper's Figure 3 (ismc) or Figure 4 (avo) layout to ``path``; return the figure.

    ``series``: a dict with t, r, v, v_bar, v_check, u, obstacle_position, obstacle_radius,
    vehicle_radius_m, v_max_mps and method. Figure 3: (a) velocity components and commands,
    (b) |s|, (c) control components, (d) |v| and |vcheck| with the bound, (e) distances to the
    obstacles with rho_AB. Figure 4: (a) velocities, (b) control, (c) speeds, (d) distances,
    (e) a zoom of (d) around the closest approach.
    """
    plt = _plt()
    t = np.asarray(series['t'])
    k = min(len(series['u']), len(t))
    tk = t[:k]
    v, v_bar = np.asarray(series['v']), np.asarray(series['v_bar'])[:k]
    u, v_check = np.asarray(series['u'])[:k], np.asarray(series['v_check'])[:k]
    rho = series['vehicle_radius_m'] + np.asarray(series['obstacle_radius'])
    dist = _distances(series)
    ismc = series['method'] == 'ismc'
    fig, axes = plt.subplots(5, 1, figsize=(8, 14), constrained_layout=True)
    colors = ('tab:blue', 'tab:orange', 'tab:green')
    ax = axes[0]
    for i, name in enumerate('xyz'):
        ax.plot(t, v[:, i], color=colors[i], label=f'$v_{name}$')
        ax.plot(tk, v_bar[:, i], '--', color=colors[i],
                label=(r'$\bar v_' if ismc else r'$\check v_') + name + '$')
    ax.set(title='(a) velocity components and commands', xlabel='t [s]', ylabel='[m/s]')
    ax.legend(ncol=3, fontsize='small')
    panels = list(axes[1:])
    if ismc:
        ax = panels.pop(0)
        ax.plot(tk, np.linalg.norm(v[:k] - v_bar, axis=1), label=r'$\|s\|$')
        ax.set(title='(b) sliding variable', xlabel='t [s]', ylabel=r'$\|v - \bar v\|$ [m/s]')
        ax.legend()
    ax = panels.pop(0)
    for i, name in enumerate('xyz'):
        ax.plot(tk, u[:, i], color=colors[i], label=f'$u_{name}$')
    ax.set(title=f'({"c" if ismc else "b"}) control components', xlabel='t [s]',
           ylabel='[N]')
    ax.legend(ncol=3)
    ax = panels.pop(0)
    ax.plot(t, np.linalg.norm(v, axis=1), label=r'$\|v\|$')
    ax.plot(tk, np.linalg.norm(v_check, axis=1), '--', label='target speed \u2016v\u030c\u2016')
    ax.axhline(series['v_max_mps'], color='k', lw=0.8, label='$v^{max}$')
    ax.set(title=f'({"d" if ismc else "c"}) speed and target speed', xlabel='t [s]',
           ylabel='[m/s]')
    ax.legend()
    ax = panels.pop(0)
    ax.plot(t, dist, lw=0.6)
    ax.axhline(float(np.min(rho)) if len(rho) else 0.0, color='r', lw=1.0,
               label=r'$\rho_{AB}$')
    ax.set(title=f'({"e" if ismc else "d"}) distance to every obstacle', xlabel='t [s]',
           ylabel='[m]', ylim=(0, max(10.0, float(np.min(rho)) * 2 if len(rho) else 1.0)))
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
        ax.set(title='(e) zoom on the closest approach', xlabel='t [s]', ylabel='[m]')
        ax.legend()
    fig.suptitle('Proposed method (AVO + filter + integral SMC)' if ismc
                 else 'Original AVO (proportional law)')
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return fig


def comparison_figure(series_by_method, path):
    """Write speeds and clearances of both methods on shared axes to ``path``."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True, constrained_layout=True)
    for method, s in series_by_method.items():
        t = np.asarray(s['t'])
        axes[0].plot(t, np.linalg.norm(s['v'], axis=1), label=f'{method}: ' + r'$\|v\|$')
        rho = s['vehicle_radius_m'] + np.asarray(s['obstacle_radius'])
        if len(rho):
            clear = (_distances(s) - rho[None, :]).min(axis=1)
        else:
            clear = np.full(len(t), np.nan)
        axes[1].plot(t, clear * 1e3, label=f'{method}')
    v_max = next(iter(series_by_method.values()))['v_max_mps']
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


def series_of_recording(rec):
    """Return the figure input of a :class:`avo_ismc.bag_io.RecordedRun`."""
    return dict(t=rec.t, r=rec.r, v=rec.v, v_bar=rec.v_bar, v_check=rec.v_check, u=rec.u,
                obstacle_position=rec.obstacle_position, obstacle_radius=rec.obstacle_radius,
                vehicle_radius_m=rec.info['vehicle_radius_m'], v_max_mps=rec.info['v_max_mps'],
                method=rec.info['method'])
