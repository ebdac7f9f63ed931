"""
Why a recorded run touched an obstacle: each contact explained from the bag alone. No rclpy.

For each contact (a run of consecutive states in which the vehicle is inside one obstacle's
rho_AB), :func:`explain_contacts` gives:

* its first and last stamp, its steps and its depth;
* the decisions of the ``window_s`` before it: the ages of the odometry and the obstacles they
  used, and the margins they added (``guidance/status``: ``odom_age_ms``, ``obstacles_age_ms``,
  ``latency_margin_mm``, ``obstacle_change_margin_mm``), the largest and the median;
* whether that obstacle switched velocity within the age of the states those decisions used
  (from the scenario's schedule in the bag), by how much, and when;
* what the plant applied during a stall: the largest gap between consecutive wrenches in the
  window, and whether it exceeded the plant's ``command_timeout_s`` (zero force then);
* the clearance the decisions predicted (``predicted_clearance_m``; infinite for an admissible
  decision) against the one that occurred, and how many were not admissible.

``python -m avo_ismc.bag.contacts BAG`` prints one paragraph per contact and a JSON line;
``benchmarks/realtime.py`` uses it on a run that touched. Lockstep runs have no ages: there a
contact can only come from the method itself (an obstacle that switches velocity too close).
"""

import argparse
import json
import math
import sys

import numpy as np
import yaml

from avo_ismc.bag.reader import iter_messages, read_run, stamp_ns
from avo_ismc.core.metrics import obstacle_clearances

STATUS_KEYS = ('odom_age_ms', 'obstacles_age_ms', 'latency_margin_mm',
               'obstacle_change_margin_mm', 'predicted_clearance_m', 'admissible')


def _status_and_wrenches(bag):
    """Return ``(status stamps, {key: values}, wrench stamps)`` of a bag's guidance and wrench."""
    stamps, values, wrenches = [], {k: [] for k in STATUS_KEYS}, []
    for topic, _t, msg in iter_messages(bag):
        if topic.endswith('/guidance/status') and msg.status:
            kv = {x.key: x.value for x in msg.status[0].values}
            stamps.append(stamp_ns(msg.header.stamp))
            for key in STATUS_KEYS:
                text = kv.get(key)
                if key == 'admissible':
                    values[key].append(1.0 if text == 'true' else 0.0)
                else:
                    try:
                        values[key].append(float(text))
                    except (TypeError, ValueError):
                        values[key].append(math.nan)
        elif topic.endswith('/wrench'):
            wrenches.append(stamp_ns(msg.header.stamp))
    order = np.argsort(stamps, kind='stable')
    return (np.asarray(stamps, dtype=np.int64)[order],
            {k: np.asarray(v, dtype=float)[order] for k, v in values.items()},
            np.sort(np.asarray(wrenches, dtype=np.int64)))


def _episodes(inside):
    """Yield ``(first, last)`` indices of the runs of True in a boolean array."""
    k = 0
    while k < len(inside):
        if inside[k]:
            j = k
            while j + 1 < len(inside) and inside[j + 1]:
                j += 1
            yield k, j
            k = j + 1
        else:
            k += 1


def _stat(values, how):
    values = values[np.isfinite(values)]
    if not len(values):
        return math.nan
    return float(np.max(values) if how == 'max' else np.median(values))


def explain_contacts(bag, window_s=0.5):
    """Return one dict per contact of the bag (see the module docstring)."""
    rec = read_run(bag)
    d = obstacle_clearances(rec.r, rec.radius, rec.obstacle_position,
                            rec.obstacle_radius)[:, 0]                          # (K+1, M)
    if d.size == 0:
        return []
    stamps, status, wrenches = _status_and_wrenches(bag)
    params = yaml.safe_load(rec.recording.run.get('node_parameters', '') or '{}') or {}
    plant = next((v for k, v in params.items() if k.rstrip('/').endswith('plant_simulator')), {})
    timeout = float(plant.get('command_timeout_s', math.inf))
    schedules = {o.id: o.velocity_schedule for o in rec.scenario.obstacles}
    t0 = rec.t_ns[0] - int(round(rec.t[0] * 1e9))       # the run's time 0, as a stamp
    out = []
    for j, ident in enumerate(rec.obstacle_ids):
        for first, last in _episodes(d[:, j] < 0):
            start_ns, end_ns = int(rec.t_ns[first]), int(rec.t_ns[last])
            before = (stamps >= start_ns - int(window_s * 1e9)) & (stamps <= start_ns)
            ages = status['obstacles_age_ms'][before]
            oldest_s = 1e-3 * _stat(ages, 'max') if np.isfinite(_stat(ages, 'max')) else 0.0
            # switches of this obstacle from the oldest state those decisions used, to the end
            lo = (start_ns - t0) * 1e-9 - window_s - oldest_s
            hi = (end_ns - t0) * 1e-9
            schedule = schedules.get(ident, ())
            switches = [(float(ts), float(np.linalg.norm(np.subtract(v, schedule[i - 1][1]))))
                        for i, (ts, v) in enumerate(schedule) if i and lo <= ts <= hi]
            gaps = np.diff(wrenches[(wrenches >= start_ns - int(window_s * 1e9))
                                    & (wrenches <= end_ns)]) * 1e-9
            largest_gap = float(gaps.max()) if len(gaps) else math.nan
            predicted = status['predicted_clearance_m'][before]
            out.append({
                'obstacle': ident, 'first_s': float(rec.t[first]), 'last_s': float(rec.t[last]),
                'steps': int(last - first + 1),
                'depth_mm': float(-1e3 * d[first:last + 1, j].min()),
                'decisions_before': int(before.sum()),
                'obstacles_age_ms_max': _stat(status['obstacles_age_ms'][before], 'max'),
                'obstacles_age_ms_median': _stat(status['obstacles_age_ms'][before], 'median'),
                'odom_age_ms_max': _stat(status['odom_age_ms'][before], 'max'),
                'latency_margin_mm_median': _stat(status['latency_margin_mm'][before], 'median'),
                'obstacle_change_margin_mm_median': _stat(
                    status['obstacle_change_margin_mm'][before], 'median'),
                'switches': [{'t_s': ts, 'dv_mps': dv} for ts, dv in switches],
                'switched_within_age': bool(switches),
                'largest_wrench_gap_s': largest_gap,
                'stall_beyond_timeout': bool(np.isfinite(largest_gap) and largest_gap > timeout),
                'not_admissible_before': int((status['admissible'][before] == 0).sum()),
                'predicted_clearance_m_min': (float(np.nanmin(predicted)) if
                                              np.isfinite(predicted).any() else math.inf),
                'clearance_m_min': float(d[first:last + 1, j].min())})
    return sorted(out, key=lambda c: c['first_s'])


def describe(contact):
    """Return one paragraph about a contact of :func:`explain_contacts`."""
    c = contact
    switches = ', '.join(f'at {s["t_s"]:.2f} s by {s["dv_mps"]:.2f} m/s' for s in c['switches'])
    return (f'{c["obstacle"]}: {c["steps"]} steps in contact from {c["first_s"]:.2f} s, '
            f'{c["depth_mm"]:.2f} mm deep. The {c["decisions_before"]} decisions before it used '
            f'obstacle states up to {c["obstacles_age_ms_max"]:.1f} ms old (median '
            f'{c["obstacles_age_ms_median"]:.1f} ms) and odometry up to '
            f'{c["odom_age_ms_max"]:.1f} ms old, with margins of '
            f'{c["latency_margin_mm_median"]:.2f} mm (delay) and '
            f'{c["obstacle_change_margin_mm_median"]:.2f} mm (velocity change). '
            + (f'The obstacle switched velocity {switches}. ' if switches else
               'The obstacle did not switch velocity then. ')
            + f'The largest gap between wrenches was {1e3 * c["largest_wrench_gap_s"]:.1f} ms'
            + (' (beyond the timeout: zero force)' if c['stall_beyond_timeout'] else '')
            + f'; {c["not_admissible_before"]} decisions had no admissible velocity; predicted '
            f'clearance {c["predicted_clearance_m_min"]:.4f} m against '
            f'{c["clearance_m_min"]:.4f} m.')


def main(argv=None):
    """``python -m avo_ismc.bag.contacts BAG [--window S]``."""
    parser = argparse.ArgumentParser(prog='python -m avo_ismc.bag.contacts',
                                     description='Explain each contact of a recorded run.')
    parser.add_argument('bag', help='bag directory')
    parser.add_argument('--window', type=float, default=0.5, metavar='S',
                        help='seconds of decisions before each contact (default 0.5)')
    args = parser.parse_args(argv)
    found = explain_contacts(args.bag, args.window)
    if not found:
        print(f'{args.bag}: no contact')
    for contact in found:
        print(describe(contact))
    print(json.dumps({'contacts': found}, default=float))
    return 0


if __name__ == '__main__':
    sys.exit(main())
