"""
Run metrics of Section 4, from a run's time series (in process or read back from a bag).

:func:`run_metrics` takes a :class:`~avo_ismc.core.simulation.RunResult` (V vehicles, V >= 1)
and gives, all SI, time in s:

* ``time_to_target_s``: the first instant at which every vehicle is within ``tolerance_m`` of
  its target (NaN if never), as the RVO2-3D anchor counts arrival; ``reached``: there is one.
* ``min_clearance_m``: min over time of distance - rho to everything a vehicle may touch
  (the obstacles, and the other vehicles); ``min_clearance_per_obstacle_m`` and
  ``closest_obstacle`` over the vehicles. ``collision_steps`` (instants with any overlap),
  ``collision_time_s`` (steps x dt) and ``max_penetration_m``.
* ``max_speed_mps`` over every vehicle and instant, and ``time_above_v_max_s``;
  ``speed_bound_mps``: v_max plus the sliding band ``|dt (K 1 + d_max) / m|`` at the run's step
  dt, the chattering the proposed method is allowed, and ``time_above_speed_bound_s``.
* ``s_max_mps``, ``s_rms_mps`` and ``chattering_amplitude_mps`` of |s| = |v - vbar| over
  t > 0 and the vehicles. The chattering amplitude is the 99th percentile of |s(t)|: the height
  of the band that |s| chatters in, as in the paper's Figure 3(b), whose "maximum amplitude" is
  0.055 m/s, without the single worst sample. For the baseline, vbar is its command vcheck.
* ``control_effort_ns``: the integral of |u| dt summed over the vehicles [N s];
  ``max_abs_u_n``: max |u_i| per axis.
* ``empty_set_decisions``: guidance decisions where no admissible velocity was found.

With several vehicles, ``fleet`` adds the pair terms and each vehicle's own figures:

* ``min_pair_clearance_m`` over time and pairs of ``|r_i - r_j| - r_i - r_j``, the
  ``closest_pair`` and when, ``pair_contact_steps``; ``min_obstacle_clearance_m`` and
  ``obstacle_contact_steps``;
* ``late``: the vehicles not within tolerance by 3x their straight-line time
  ``|target - start| / v_max`` (each one's first arrival counts; a run that ended sooner says
  nothing of it), and ``not_arrived``: those never within it during the run;
* ``per_vehicle``: each vehicle's arrival time, path length, max speed, min clearance to peers
  and to obstacles, and (in process) its median decision time.

:class:`RunSummary`, what ``simulate`` and the orchestrator print, is a subset of them.
"""

from dataclasses import asdict, dataclass, fields
import math
from typing import Optional

import numpy as np

CHATTER_PERCENTILE = 99.0
#: A vehicle is late if it has not arrived by this many times its straight-line time.
LATE_FACTOR = 3.0
_CHUNK = 256


@dataclass(frozen=True)
class RunSummary:
    """
    The figures ``simulate`` and the orchestrator print for one run (module docstring).

    ``max_s_norm_mps``: max |v - vbar| after t = 0. ``fleet``: with several vehicles, the
    ``fleet`` entry of :func:`run_metrics` (pairs, and each vehicle); None for one.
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
    fleet: Optional[dict] = None

    def as_dict(self):
        """Return a JSON-ready dictionary (without ``fleet`` for one vehicle)."""
        out = asdict(self)
        if self.fleet is None:
            del out['fleet']
        return out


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


@dataclass
class ObstacleClearance:
    """
    The clearance of every vehicle to the obstacles, reduced over the obstacles per instant.

    ``by_vehicle`` (K+1, V): min over the obstacles of distance - (r_vehicle + r_obstacle) [m],
    inf where there is none; ``closest`` (K+1, V): the column (in ``ids``) of that obstacle, -1
    where there is none; ``per_obstacle`` (M,): each obstacle's least clearance to any vehicle
    at any instant (inf: never near one); ``ids`` (M,): the obstacles' names. A run read back
    from a long bag keeps only this of its obstacles (:class:`ClearanceAccumulator` fills it
    while the bag streams by); one in process has it from its arrays (:meth:`of_arrays`).
    """

    by_vehicle: np.ndarray
    closest: np.ndarray
    per_obstacle: np.ndarray
    ids: tuple

    @staticmethod
    def of_arrays(r, radius, obstacle_position, obstacle_radius, ids=()):
        """Reduce full series: ``r`` (K+1, V, 3), ``obstacle_position`` (K+1, M, 3)."""
        r = np.asarray(r, dtype=float)
        acc = ClearanceAccumulator(r.shape[0], r.shape[1],
                                   ids if len(ids) else range(len(obstacle_radius)))
        position = np.asarray(obstacle_position, dtype=float)
        columns = np.arange(len(obstacle_radius))
        for lo in range(0, r.shape[0], _CHUNK):     # bounded memory: (chunk, V, M) at a time
            acc.add(lo, r[lo:lo + _CHUNK], radius, columns, position[lo:lo + _CHUNK],
                    obstacle_radius)
        return acc.result()

    @property
    def per_instant(self):
        """(K+1,) min over the vehicles and obstacles (inf where there is none)."""
        return self.by_vehicle.min(axis=1, initial=np.inf)

    @property
    def per_vehicle(self):
        """(V,) each vehicle's least clearance over the run (inf where there is none)."""
        return self.by_vehicle.min(axis=0, initial=np.inf)


class ClearanceAccumulator:
    """
    Fill an :class:`ObstacleClearance` a block of instants at a time; obstacles may be added.

    :meth:`add` takes instants ``lo .. lo + n - 1``: the vehicles there (``r`` (n, V, 3),
    ``radius`` (V,)) and the obstacles seen there (``position`` (n, M', 3) or (M', 3) for all n,
    ``obstacle_radius`` (M',), ``columns`` (M',) their columns). Each instant is filled once,
    with :func:`obstacle_clearances`, the arithmetic of the in-process metrics. NaN positions
    (an obstacle not seen at that instant) count as far away.
    """

    def __init__(self, instants, vehicles, ids=()):
        self.by_vehicle = np.full((instants, vehicles), np.inf)
        self.closest = np.full((instants, vehicles), -1, dtype=np.int64)
        self.ids = [str(i) for i in ids]
        self._columns = {ident: j for j, ident in enumerate(self.ids)}
        self.per_obstacle = np.full(len(self.ids), np.inf)

    def columns(self, idents):
        """Return the column of each of ``idents`` (an array), adding the new obstacles."""
        new = [str(i) for i in dict.fromkeys(idents) if str(i) not in self._columns]
        if new:
            for ident in new:
                self._columns[ident] = len(self.ids)
                self.ids.append(ident)
            self.per_obstacle = np.concatenate([self.per_obstacle, np.full(len(new), np.inf)])
        return np.array([self._columns[str(i)] for i in idents], dtype=np.int64)

    def column_of(self, ident):
        """Return the column of obstacle ``ident`` (-1 when it is not one of them)."""
        return self._columns.get(str(ident), -1)

    def add(self, lo, r, radius, columns, position, obstacle_radius):
        """Fill the instants from ``lo`` with the obstacles ``columns`` (class docstring)."""
        r = np.asarray(r, dtype=float)
        n = r.shape[0]
        columns = np.asarray(columns, dtype=np.int64)
        if not n or not len(columns):
            return
        position = np.asarray(position, dtype=float)
        if position.ndim == 2:
            position = np.broadcast_to(position, (n,) + position.shape)
        gap = obstacle_clearances(r, radius, position, obstacle_radius)      # (n, V, M')
        gap = np.where(np.isfinite(gap), gap, np.inf)
        nearest = np.argmin(gap, axis=2)
        least = np.take_along_axis(gap, nearest[..., None], axis=2)[..., 0]
        self.by_vehicle[lo:lo + n] = least
        self.closest[lo:lo + n] = np.where(np.isfinite(least), columns[nearest], -1)
        np.minimum.at(self.per_obstacle, columns, gap.min(axis=(0, 1)))

    def result(self) -> ObstacleClearance:
        """Return what was filled."""
        return ObstacleClearance(self.by_vehicle, self.closest, self.per_obstacle.copy(),
                                 tuple(self.ids))


def run_metrics(run, tolerance_m: float = None) -> dict:
    """
    Return the metrics of a run as a JSON-ready dictionary (module docstring).

    Parameters
    ----------
    run : RunResult
        The run's series; per-step rows from K on, and NaN rows, are ignored.
    tolerance_m : float, optional
        The distance to the target that counts as arrived [m]; the scenario's
        ``simulation.target_tolerance_m`` by default.

    Returns
    -------
    dict
        The metrics; ``fleet`` only with several vehicles.

    """
    p = run.scenario.params
    tol = p.simulation.target_tolerance_m if tolerance_m is None else tolerance_m
    v_max = p.guidance.v_max_mps
    t, r, v = np.asarray(run.t, float), np.asarray(run.r, float), np.asarray(run.v, float)
    target, radius = np.asarray(run.target, float), np.asarray(run.radius, float)
    n, steps = r.shape[1], max(0, len(t) - 1)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    dist = np.linalg.norm(r - target[None], axis=-1)
    bound = float(v_max + np.linalg.norm(p.sliding_band_mps(dt if dt > 0 else None)))
    within = np.flatnonzero((dist <= tol).all(axis=1))
    clearance = run.clearance
    if clearance is None:
        clearance = ObstacleClearance.of_arrays(r, radius, run.obstacle_position,
                                                run.obstacle_radius, run.obstacle_ids)
    per_instant, per_vehicle = clearance.per_instant, clearance.per_vehicle
    per_obstacle = clearance.per_obstacle
    obstacle_contact = per_instant < 0.0
    gap, pairs = pair_clearances(r, radius)         # (K+1, 0) for one vehicle
    gap = np.where(np.isfinite(gap), gap, np.inf)
    per_instant = np.minimum(per_instant, gap.min(axis=1, initial=np.inf))
    in_collision = per_instant < 0.0
    speed = np.linalg.norm(v, axis=-1)
    k = min(len(run.v_bar), steps)
    s = np.linalg.norm(v[:k] - np.asarray(run.v_bar, float)[:k], axis=-1)[1:]
    s = s[np.isfinite(s)]
    u = np.asarray(run.u, float)[:steps].reshape(-1, 3)
    u = u[np.all(np.isfinite(u), axis=1)]
    decided = np.asarray(run.admissible, float)[:steps]
    ids = list(clearance.ids)
    out = {
        'method': run.method,
        'steps': int(steps),
        'dt_s': dt,
        'reached': bool(len(within)),
        'time_to_target_s': float(t[within[0]]) if len(within) else math.nan,
        'final_distance_to_target_m': float(dist[-1].max()) if len(dist) else math.nan,
        'min_clearance_m': float(per_instant.min()) if len(t) else math.inf,
        'closest_obstacle': ids[int(np.argmin(per_obstacle))] if ids else '',
        'min_clearance_per_obstacle_m': dict(zip(ids, map(float, per_obstacle))),
        'collision_steps': int(np.count_nonzero(in_collision)),
        'collision_time_s': float(np.count_nonzero(in_collision) * dt),
        'max_penetration_m': float(max(0.0, -per_instant.min())) if len(t) else 0.0,
        'max_speed_mps': float(speed.max()) if speed.size else 0.0,
        'v_max_mps': float(v_max),
        'time_above_v_max_s': float(np.count_nonzero((speed > v_max).any(axis=1)) * dt),
        'speed_bound_mps': bound,
        'time_above_speed_bound_s': float(np.count_nonzero((speed > bound).any(axis=1)) * dt),
        's_max_mps': float(s.max()) if len(s) else math.nan,
        's_rms_mps': float(np.sqrt(np.mean(s ** 2))) if len(s) else math.nan,
        'chattering_amplitude_mps': (float(np.percentile(s, CHATTER_PERCENTILE)) if len(s)
                                     else math.nan),
        'control_effort_ns': float(np.linalg.norm(u, axis=1).sum() * dt),
        'max_abs_u_n': [float(x) for x in (np.abs(u).max(axis=0) if len(u) else np.zeros(3))],
        'empty_set_decisions': int(np.count_nonzero(decided[np.isfinite(decided)] < 0.5)),
    }
    if n > 1:
        out['fleet'] = _fleet_terms(run, t, r, speed, gap, pairs, per_vehicle, obstacle_contact,
                                    tol, v_max)
    return out


def _fleet_terms(run, t, r, speed, gap, pairs, per_vehicle, obstacle_contact, tol, v_max):
    """Return the pair terms and each vehicle's figures of a run of several vehicles."""
    ids, n = list(run.ids), r.shape[1]
    arrival = first_arrival(t, r, run.target, tol)
    straight = np.linalg.norm(np.asarray(run.target) - r[0], axis=1) / v_max
    # late: not there by 3x the straight-line time (known only if the run lasted that long)
    t_end = float(t[-1]) if len(t) else 0.0
    late = [ids[i] for i in range(n) if arrival[i] > LATE_FACTOR * straight[i]
            or (np.isnan(arrival[i]) and t_end >= LATE_FACTOR * straight[i])]
    k, p = np.unravel_index(int(np.argmin(gap)), gap.shape) if gap.size else (0, 0)
    per_pair, nearest = gap.min(axis=0, initial=np.inf), np.full(n, np.inf)
    np.minimum.at(nearest, pairs[:, 0], per_pair)
    np.minimum.at(nearest, pairs[:, 1], per_pair)
    out = dict(vehicles=n, duration_s=t_end, late=late,
               not_arrived=[ids[i] for i in range(n) if np.isnan(arrival[i])],
               min_pair_clearance_m=float(gap[k, p]) if gap.size else math.inf,
               closest_pair=[ids[pairs[p, 0]], ids[pairs[p, 1]]] if gap.size else [],
               min_pair_clearance_t_s=float(t[k]) if gap.size else 0.0,
               pair_contact_steps=int((gap < 0.0).any(axis=1).sum()),
               min_obstacle_clearance_m=float(per_vehicle.min()),
               obstacle_contact_steps=int(np.count_nonzero(obstacle_contact)))
    decision = run.decision_s
    med = (np.nanmedian(np.asarray(decision, float)[:-1], axis=0) * 1e3
           if decision is not None and len(decision) > 1 else None)
    out['per_vehicle'] = {
        vid: dict(arrival_s=float(arrival[i]), straight_line_s=float(straight[i]),
                  path_length_m=float(np.linalg.norm(np.diff(r[:, i], axis=0), axis=1).sum()),
                  max_speed_mps=float(speed[:, i].max(initial=0.0)),
                  min_pair_clearance_m=float(nearest[i]),
                  min_obstacle_clearance_m=float(per_vehicle[i]),
                  **({} if med is None else {'median_decision_ms': float(med[i])}))
        for i, vid in enumerate(ids)}
    if med is not None:
        out['median_decision_ms'] = float(np.median(med))
    return out


def summarize(run, tolerance_m: float = None) -> RunSummary:
    """
    Summarise a run with :func:`run_metrics`.

    Parameters
    ----------
    run : RunResult
        In process or read back from a bag.
    tolerance_m : float, optional
        As for :func:`run_metrics`.

    Returns
    -------
    RunSummary
        Its figures; ``wall_time_s`` is NaN for a run read back from a bag.

    """
    m = run_metrics(run, tolerance_m)
    shared = {f.name for f in fields(RunSummary)} & set(m)    # the metrics of the same name
    return RunSummary(**{**{k: m[k] for k in shared},
                         'closest_obstacle': m['closest_obstacle'] or '(none)',
                         'max_s_norm_mps': m['s_max_mps'], 'wall_time_s': float(run.wall_time_s)})


def format_summary(summary: RunSummary, label: str = '') -> str:
    """Format the summary's figures as a readable block (with the pairs and each vehicle)."""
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
        f'  empty admissible set  : {s.empty_set_decisions} decisions',
        f'  wall time             : {s.wall_time_s:.2f} s',
    ]
    if s.fleet is not None:
        lines += fleet_lines(s.fleet)
    return '\n'.join(lines)


def fleet_lines(f):
    """Return the summary's lines of the ``fleet`` entry of :func:`run_metrics`."""
    pair = f['closest_pair']
    lines = [f'  vehicles              : {f["vehicles"]}; not arrived: '
             f'{", ".join(f["not_arrived"]) or "none"}; late (> 3x straight line): '
             f'{", ".join(f["late"]) or "none"}',
             f'  min pair clearance    : {1e3 * f["min_pair_clearance_m"]:+.3f} mm'
             + (f' ({pair[0]}-{pair[1]} at {f["min_pair_clearance_t_s"]:.2f} s)' if pair else '')
             + f', steps in contact {f["pair_contact_steps"]}',
             f'  min obstacle clearance: {1e3 * f["min_obstacle_clearance_m"]:+.3f} mm, '
             f'steps in contact {f["obstacle_contact_steps"]}']
    for vid, row in f['per_vehicle'].items():
        lines.append(f'  {vid:<22}: arrived {row["arrival_s"]:.2f} s, path '
                     f'{row["path_length_m"]:.2f} m, clearance to peers '
                     f'{1e3 * row["min_pair_clearance_m"]:+.3f} mm')
    return lines
