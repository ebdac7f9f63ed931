"""
The closed loop in process, Section 4: every vehicle's guidance, filter, law, one plant step.

One vehicle is a fleet of one: the loop steps (V, 3) arrays and the result has a vehicle axis.
Time is counted in integer nanoseconds, ``t_k = k * dt_ns``, and converted to seconds with
:func:`~avo_ismc.core.timebase.ns_to_s`, the same way the ROS nodes convert message stamps; so a
run over DDS repeats this loop's arithmetic exactly. The method's two halves are those of
:mod:`avo_ismc.core.method`, which the nodes use as well.

Step k (states r_k, v_k at t_k; obstacles at t_k), for all vehicles together:

1. every vehicle's reference velocity (ismc: its filter state vbar_k; the baseline: its
   measured velocity) and position are what the others see of it
   (:class:`~avo_ismc.core.reciprocal.Peers`; a single vehicle has none); over DDS each
   vehicle sends its own filter state in its ``peer_state``
   (:meth:`~avo_ismc.core.method.Commander.reference_state`), the same numbers;
2. each vehicle decides among the obstacles and its peers (towards its target, or while it is
   stalled the tie-break's, :mod:`avo_ismc.core.avo.stall`), the fleet in one call
   (:func:`~avo_ismc.core.guidance.decide_fleet`):

   * ``ismc`` (proposed): ``vcheck_k`` = AVO decision from (r_k, vbar_k); the filter gives
     ``vbar_k`` and ``dvbar_k = (vcheck_k - vbar_k) / delta``; ``u_k`` by eq. (6);
     ``vbar_{k+1} = vbar_k + dt dvbar_k``;
   * ``avo`` (baseline): ``vcheck_k`` = AVO decision from (r_k, v_k); ``u_k`` by the
     proportional law. Its "command" is vcheck itself, recorded as ``v_bar`` with
     ``v_bar_dot = 0``;
3. the plants take one explicit Euler step together under ``d_k = d(t_k)``.

A vehicle that has arrived keeps flying its loop (it holds the target, and still gives way).
The run ends when every vehicle is within ``target_tolerance_m`` of its target at the same
instant, or at ``t_final_s``.
"""

from collections import namedtuple
from dataclasses import dataclass
import math
import time
from typing import Optional, Tuple

import numpy as np

from .avo.decision import Obstacles
from .dynamics import Disturbance, PlantState, plant_step
from .guidance import decide_fleet
from .method import get_method, send_all
from .scenario import Scenario
from .avo.stall import Stall
from .timebase import dt_to_ns, ns_to_s

#: the per-step series of a run: (K+1, V, 3), a NaN row where there is no command
STEP_SERIES = ('v_bar', 'v_bar_dot', 'v_check', 'v_pref', 'u', 'd')


@dataclass
class RunResult:
    """
    Time series of a run, in process or read back from its bag; the vehicle is axis 1.

    Every array has one row per instant t_0 .. t_K. States: ``t_ns`` (K+1,) the stamps [ns],
    ``t`` (K+1,) [s] from the start of the run, ``r`` [m] and ``v`` [m/s] (K+1, V, 3). Per
    step, the command taken at t_k: ``v_bar`` and ``v_bar_dot`` (the command and its
    derivative), ``v_check`` and ``v_pref`` [m/s], ``u`` and ``d`` [N], (K+1, V, 3);
    ``admissible`` (K+1, V) 1.0 / 0.0 per decision. NaN marks what was not taken or not
    recorded: in process, the final row of the per-step series (no step follows t_K).
    ``obstacle_position`` and ``obstacle_velocity`` (K+1, M, 3) in the order of
    ``obstacle_ids``; ``radius`` (V,), ``target`` (V, 3) and ``methods`` per vehicle;
    ``reached``: every vehicle within the tolerance at one instant; ``decision_s`` (K+1, V):
    in process, the wall time of the step's decisions (one call for the fleet) shared out
    among its vehicles (None from a bag); ``recording``: what a bag
    adds (None in process); ``clearance``: the obstacles reduced to each vehicle's nearest at
    each instant (:class:`~avo_ismc.core.metrics.ObstacleClearance`), for a run read back from
    a bag too long to hold its obstacles (then ``obstacle_position`` and ``obstacle_velocity``
    have no columns); None where the metrics reduce the arrays themselves.
    """

    scenario: Scenario
    methods: Tuple[str, ...]
    ids: Tuple[str, ...]
    t_ns: np.ndarray
    t: np.ndarray
    r: np.ndarray
    v: np.ndarray
    v_bar: np.ndarray
    v_bar_dot: np.ndarray
    v_check: np.ndarray
    v_pref: np.ndarray
    u: np.ndarray
    d: np.ndarray
    admissible: np.ndarray
    obstacle_ids: Tuple[str, ...]
    obstacle_position: np.ndarray
    obstacle_velocity: np.ndarray
    obstacle_radius: np.ndarray
    radius: np.ndarray
    target: np.ndarray
    reached: bool
    wall_time_s: float = math.nan
    decision_s: Optional[np.ndarray] = None
    recording: Optional[object] = None
    clearance: Optional[object] = None

    @property
    def steps(self) -> int:
        """Number of control steps K."""
        return max(0, len(self.t) - 1)

    @property
    def method(self) -> str:
        """The run's method: that of every vehicle, or ``mixed``."""
        return self.methods[0] if len(set(self.methods)) == 1 else 'mixed'

    def vehicle(self, i: int) -> 'VehicleSeries':
        """Vehicle ``i``'s series in single-vehicle shapes (a :data:`VehicleSeries`)."""
        k = self.steps
        return VehicleSeries(
            method=self.methods[i], id=self.ids[i], t=self.t, r=self.r[:, i], v=self.v[:, i],
            **{name: getattr(self, name)[:k, i] for name in STEP_SERIES},
            admissible=self.admissible[:k, i], radius_m=float(self.radius[i]),
            target=self.target[i])


#: One vehicle's view of a :class:`RunResult` (:meth:`RunResult.vehicle`): ``t`` and the
#: states ``r``, ``v`` (K+1, 3); the per-step series (K, 3) and ``admissible`` (K,) 1.0 / 0.0
#: (NaN where not recorded); its ``method``, ``id``, ``radius_m`` and ``target``.
VehicleSeries = namedtuple('VehicleSeries', ('method', 'id', 't', 'r', 'v') + STEP_SERIES
                           + ('admissible', 'radius_m', 'target'))


class ClosedLoop:
    """Every vehicle's method wired as in Figure 1, with peers, stepped one dt at a time."""

    def __init__(self, scenario: Scenario, method: str = 'ismc'):
        p = scenario.params
        self.scenario = scenario
        self.vehicles = scenario.vehicles
        self.methods = tuple(get_method(spec.method or method) for spec in self.vehicles)
        self.dt_ns = dt_to_ns(p.simulation.dt_s)
        self.dt = ns_to_s(self.dt_ns)
        self.disturbance = Disturbance(p.disturbance)
        self.obstacles = scenario.obstacle_field()
        self.radius = np.array([spec.radius_m for spec in self.vehicles])
        self.target = np.array([spec.target_position_m for spec in self.vehicles], dtype=float)
        r0 = np.array([spec.start_position_m for spec in self.vehicles], dtype=float)
        v0 = np.array([spec.start_velocity_mps for spec in self.vehicles], dtype=float)
        self.state = PlantState(0.0, r0, v0)
        self.commanders, self.controllers = [], []
        for m, spec, v in zip(self.methods, self.vehicles, v0):
            commander = m.commander(p.guidance, spec.radius_m)
            commander.start(v)
            self.commanders.append(commander)
            self.controllers.append(m.controller(p.vehicle, p.controller, p.disturbance.d_max_n,
                                                 p.guidance.delta_s))
        #: every vehicle's stall watch and tie-break (:mod:`avo_ismc.core.avo.stall`)
        self.stall = Stall(p.guidance, len(self.vehicles))
        #: the vehicles of each method, which step together: (method, rows)
        names = [m.name for m in self.methods]
        self.groups = [(name, np.flatnonzero(np.array(names) == name))
                       for name in dict.fromkeys(names)]

    def __len__(self):
        return len(self.vehicles)

    def references(self, v):
        """(V, 3): what each vehicle's peers take as its reference velocity at this step."""
        return np.array([c.reference_velocity(vi) for c, vi in zip(self.commanders, v)])

    def step(self, k: int) -> dict:
        """Advance every vehicle from t_k to t_{k+1}; return the per-step record."""
        t = ns_to_s(k * self.dt_ns)
        obs_pos, obs_vel = self.obstacles.state(t)
        obstacles = Obstacles(obs_pos, obs_vel, self.obstacles.radius)
        r, v = self.state.r, self.state.v
        reference = self.references(v)
        n = len(self)
        out = {key: np.zeros((n, 3)) for key in STEP_SERIES}
        out['admissible'] = np.zeros(n)
        # every vehicle's decision as its own guidance node takes it, the fleet in one call
        start = time.perf_counter()
        decisions = decide_fleet([c.avo for c in self.commanders], r, reference,
                                 self.stall.aim(r, self.target), obstacles)
        out['decision_s'] = np.full(n, (time.perf_counter() - start) / n)
        self.stall.observe(r, self.target, [d.admissible for d in decisions], self.dt)
        v_check = np.array([d.v_check for d in decisions]).reshape(n, 3)
        for _, rows in self.groups:
            # the filter and the law over the vehicle axis, for the vehicles of one method
            sent = send_all([self.commanders[i] for i in rows], v_check[rows], self.dt)
            out['v_bar'][rows], out['v_bar_dot'][rows], out['v_check'][rows] = sent[:3]
            out['u'][rows] = self.controllers[rows[0]].forces(v[rows], sent[0], sent[1])[0]
        out['v_pref'][:] = [d.v_pref for d in decisions]
        out['admissible'][:] = [d.admissible for d in decisions]
        out['d'][:] = self.disturbance(t)
        state = plant_step(self.state, out['u'], out['d'], self.dt, self.scenario.params.vehicle)
        self.state = PlantState(ns_to_s((k + 1) * self.dt_ns), state.r, state.v)
        out['obs_pos'], out['obs_vel'] = obs_pos, obs_vel
        return out

    def arrived(self) -> np.ndarray:
        """(V,) whether each vehicle is within the tolerance of its target now."""
        tol = self.scenario.params.simulation.target_tolerance_m
        return np.linalg.norm(self.state.r - self.target, axis=1) <= tol


def run_reference(scenario: Scenario, method: str = 'ismc',
                  t_final_s: float = None) -> RunResult:
    """
    Run every vehicle of ``scenario`` in process and return the time series.

    Parameters
    ----------
    scenario : Scenario
        The run: one vehicle, or several (``scenario.vehicles``).
    method : str
        ``ismc`` (proposed) or ``avo`` (baseline), for every vehicle that names none.
    t_final_s : float, optional
        The time limit [s]; ``scenario.params.simulation.t_final_s`` by default.

    Returns
    -------
    RunResult
        K+1 rows; the per-step series have a NaN final row.

    """
    loop = ClosedLoop(scenario, method)
    sim = scenario.params.simulation
    n_max = int(round((sim.t_final_s if t_final_s is None else t_final_s) / loop.dt))
    records, ts, rs, vs = [], [0.0], [loop.state.r], [loop.state.v]
    reached = bool(loop.arrived().all())
    start = time.perf_counter()
    while not reached and len(records) < n_max:
        records.append(loop.step(len(records)))
        ts.append(loop.state.t)
        rs.append(loop.state.r)
        vs.append(loop.state.v)
        reached = bool(loop.arrived().all())
    wall = time.perf_counter() - start
    final_pos, final_vel = loop.obstacles.state(loop.state.t)
    n, m = len(loop), len(loop.obstacles)

    def rows(key, shape):
        last = np.full((1,) + shape, np.nan)
        taken = np.array([rec[key] for rec in records], dtype=float)
        return np.concatenate([taken.reshape((len(records),) + shape), last])

    return RunResult(
        scenario=scenario, methods=tuple(x.name for x in loop.methods),
        ids=tuple(spec.id for spec in loop.vehicles),
        t_ns=loop.dt_ns * np.arange(len(ts), dtype=np.int64), t=np.array(ts), r=np.array(rs),
        v=np.array(vs), **{key: rows(key, (n, 3)) for key in STEP_SERIES},
        admissible=rows('admissible', (n,)), decision_s=rows('decision_s', (n,)),
        obstacle_ids=tuple(loop.obstacles.ids),
        obstacle_position=np.concatenate([rows('obs_pos', (m, 3))[:-1], final_pos[None]]),
        obstacle_velocity=np.concatenate([rows('obs_vel', (m, 3))[:-1], final_vel[None]]),
        obstacle_radius=loop.obstacles.radius.copy(), radius=loop.radius.copy(),
        target=loop.target.copy(), reached=reached, wall_time_s=wall)
