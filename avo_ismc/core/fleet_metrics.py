"""
Metrics of a multi-vehicle run, from its time series (in process or read from a bag).

:func:`fleet_metrics` gives, all SI:

* ``time_all_arrived_s``: the first instant at which every vehicle is within the tolerance of
  its target (NaN if never), as the RVO2-3D anchor counts it;
* ``min_pair_clearance_m`` over time and pairs of ``|r_i - r_j| - r_i - r_j`` (and the pair),
  ``pair_contact_steps`` (instants with any pair overlapping);
* ``min_obstacle_clearance_m`` over vehicles, obstacles and time of distance - rho, and
  ``obstacle_contact_steps``;
* ``max_speed_mps`` over every vehicle and instant;
* ``late``: the vehicles not within tolerance by 3x their straight-line time
  ``|target - start| / v_max`` (each one's first arrival counts; a run that ended sooner
  says nothing of it), and ``not_arrived``: those never within it during the run;
* ``per_vehicle``: each vehicle's arrival time, path length, max speed, min clearance to peers
  and to obstacles, and (if given) its median decision time.
"""

import math

import numpy as np

#: A vehicle is late if it has not arrived by this many times its straight-line time.
LATE_FACTOR = 3.0
_CHUNK = 256


def pair_clearances(r, radius):
    """(K+1, P) clearance of every pair i < j at every instant, and the pairs (P, 2)."""
    r = np.asarray(r, dtype=float)
    radius = np.asarray(radius, dtype=float)
    i, j = np.triu_indices(r.shape[1], 1)
    gap = np.linalg.norm(r[:, i] - r[:, j], axis=-1) - (radius[i] + radius[j])[None]
    return gap, np.stack([i, j], axis=1)


def obstacle_clearances(r, radius, obstacle_position, obstacle_radius):
    """(K+1, V, M) distance - (r_vehicle + r_obstacle), every vehicle to every obstacle."""
    r = np.asarray(r, dtype=float)
    obs = np.asarray(obstacle_position, dtype=float)
    rho = np.asarray(radius, dtype=float)[:, None] + np.asarray(obstacle_radius, dtype=float)
    return np.linalg.norm(r[:, :, None] - obs[:, None], axis=-1) - rho[None]


def first_arrival(t, r, target, tolerance_m):
    """(V,) the first instant each vehicle is within ``tolerance_m`` of its target (or NaN)."""
    within = np.linalg.norm(np.asarray(r) - np.asarray(target)[None], axis=-1) <= tolerance_m
    seen = within.any(axis=0)
    first = np.argmax(within, axis=0)
    return np.where(seen, np.asarray(t)[first], np.nan)


def fleet_metrics(ids, t, r, v, radius, target, tolerance_m, v_max_mps, obstacle_position,
                  obstacle_radius, decision_s=None):
    """Return the metrics of one multi-vehicle run as a JSON-ready dictionary (module doc)."""
    t, r, v = np.asarray(t, dtype=float), np.asarray(r, dtype=float), np.asarray(v, float)
    target = np.asarray(target, dtype=float)
    ids = list(ids)
    n = len(ids)
    all_in = (np.linalg.norm(r - target[None], axis=-1) <= tolerance_m).all(axis=1)
    time_all = float(t[np.argmax(all_in)]) if all_in.any() else math.nan
    arrival = first_arrival(t, r, target, tolerance_m)
    straight = np.linalg.norm(target - r[0], axis=1) / v_max_mps
    # late: not there by 3x the straight-line time (known only if the run lasted that long)
    t_end = float(t[-1]) if len(t) else 0.0
    late = [ids[i] for i in range(n)
            if arrival[i] > LATE_FACTOR * straight[i]
            or (np.isnan(arrival[i]) and t_end >= LATE_FACTOR * straight[i])]
    not_arrived = [ids[i] for i in range(n) if np.isnan(arrival[i])]
    speed = np.linalg.norm(v, axis=-1)
    out = dict(vehicles=n, steps=int(len(t) - 1), reached=bool(all_in.any()),
               time_all_arrived_s=time_all, max_speed_mps=float(speed.max(initial=0.0)),
               v_max_mps=float(v_max_mps), late=late, not_arrived=not_arrived,
               duration_s=t_end)
    per = {vid: dict(arrival_s=float(arrival[i]), straight_line_s=float(straight[i]),
                     path_length_m=float(np.linalg.norm(np.diff(r[:, i], axis=0),
                                                        axis=1).sum()),
                     max_speed_mps=float(speed[:, i].max(initial=0.0)),
                     min_pair_clearance_m=math.inf, min_obstacle_clearance_m=math.inf)
           for i, vid in enumerate(ids)}
    if n > 1:
        gap, pairs = pair_clearances(r, radius)
        k, p = np.unravel_index(int(np.argmin(gap)), gap.shape)
        out.update(min_pair_clearance_m=float(gap[k, p]),
                   closest_pair=[ids[pairs[p, 0]], ids[pairs[p, 1]]],
                   min_pair_clearance_t_s=float(t[k]),
                   pair_contact_steps=int((gap < 0.0).any(axis=1).sum()))
        per_pair, nearest = gap.min(axis=0), np.full(n, np.inf)
        np.minimum.at(nearest, pairs[:, 0], per_pair)
        np.minimum.at(nearest, pairs[:, 1], per_pair)
        for i, vid in enumerate(ids):
            per[vid]['min_pair_clearance_m'] = float(nearest[i])
    else:
        out.update(min_pair_clearance_m=math.inf, closest_pair=[], min_pair_clearance_t_s=0.0,
                   pair_contact_steps=0)
    obstacle_position = np.asarray(obstacle_position, dtype=float)
    if obstacle_position.size:
        per_vehicle_min, contact = np.full(n, np.inf), 0
        for lo in range(0, len(t), _CHUNK):     # bounded memory: (chunk, V, M) at a time
            gap = obstacle_clearances(r[lo:lo + _CHUNK], radius,
                                      obstacle_position[lo:lo + _CHUNK], obstacle_radius)
            per_vehicle_min = np.minimum(per_vehicle_min, gap.min(axis=(0, 2)))
            contact += int((gap < 0.0).any(axis=(1, 2)).sum())
        out.update(min_obstacle_clearance_m=float(per_vehicle_min.min()),
                   obstacle_contact_steps=contact)
        for i, vid in enumerate(ids):
            per[vid]['min_obstacle_clearance_m'] = float(per_vehicle_min[i])
    else:
        out.update(min_obstacle_clearance_m=math.inf, obstacle_contact_steps=0)
    if decision_s is not None and len(decision_s):
        med = np.median(np.asarray(decision_s, dtype=float), axis=0) * 1e3
        for i, vid in enumerate(ids):
            per[vid]['median_decision_ms'] = float(med[i])
        out['median_decision_ms'] = float(np.median(med))
    out['per_vehicle'] = per
    return out
