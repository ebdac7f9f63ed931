"""
The multi-vehicle closed loop in process: every vehicle's guidance, filter, law, one plant step.

Step k, for all vehicles together (the same order as the lockstep over DDS):

1. every vehicle's reference velocity ``vbar_k`` (ismc: its filter state; the baseline: its
   measured velocity) and position are what the others see of it
   (:class:`~avo_ismc.core.reciprocal.Peers`); over DDS a peer's filter state comes from its
   previous ``cmd_vel`` by :func:`~avo_ismc.core.reciprocal.predicted_reference`, the same
   arithmetic;
2. each vehicle decides among the obstacles and its peers, filters and computes its force, as
   :class:`~avo_ismc.core.simulation.ClosedLoop` does for one;
3. the plants take one explicit Euler step together, (V, 3) arrays, under d(t_k).

A vehicle that has arrived keeps flying its loop (it holds the target, and still gives way).
The run ends when every vehicle is within ``target_tolerance_m`` of its target at the same
instant, or at ``t_final_s``.
"""

from dataclasses import dataclass
import time
from typing import Tuple

import numpy as np

from .dynamics import Disturbance, PlantState, plant_step
from .method import get_method
from .reciprocal import Peers
from .scenario import Scenario, VehicleSpec
from .simulation import step_until
from .timebase import dt_to_ns, ns_to_s


@dataclass
class FleetResult:
    """
    Time series of a multi-vehicle run; the vehicle is axis 1.

    ``t`` (K+1,), ``r`` and ``v`` (K+1, V, 3); per step ``v_bar``, ``v_bar_dot``, ``v_check``,
    ``u`` (K, V, 3), ``admissible`` (K, V), ``decision_s`` (K, V) the wall time of each
    decision; ``obstacle_position`` (K+1, M, 3); ``radius`` (V,); ``reached`` whether all
    arrived together.
    """

    scenario: Scenario
    methods: Tuple[str, ...]
    vehicles: Tuple[VehicleSpec, ...]
    t: np.ndarray
    r: np.ndarray
    v: np.ndarray
    v_bar: np.ndarray
    v_bar_dot: np.ndarray
    v_check: np.ndarray
    u: np.ndarray
    admissible: np.ndarray
    decision_s: np.ndarray
    obstacle_position: np.ndarray
    obstacle_radius: np.ndarray
    radius: np.ndarray
    target: np.ndarray
    reached: bool
    wall_time_s: float

    @property
    def ids(self):
        """The vehicles' ids, in axis order."""
        return [spec.id for spec in self.vehicles]


class FleetLoop:
    """Every vehicle's method wired as in Figure 1, with peers, stepped one dt at a time."""

    def __init__(self, scenario: Scenario, method: str = 'ismc'):
        p = scenario.params
        self.scenario = scenario
        self.vehicles = scenario.fleet()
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

    def __len__(self):
        return len(self.vehicles)

    def references(self, v):
        """(V, 3): what each vehicle's peers take as its reference velocity at this step."""
        return np.array([c.reference_velocity(vi) for c, vi in zip(self.commanders, v)])

    def peers_of(self, i, r, reference) -> Peers:
        """Vehicle ``i``'s view of the others."""
        others = np.arange(len(self)) != i
        return Peers(r[others], reference[others], self.radius[others])

    def step(self, k: int):
        """Advance every vehicle from t_k to t_{k+1}; return the per-step record."""
        t = ns_to_s(k * self.dt_ns)
        obs_pos, obs_vel = self.obstacles.state(t)
        r, v = self.state.r, self.state.v
        reference = self.references(v)
        n = len(self)
        out = {key: np.zeros((n, 3)) for key in ('v_bar', 'v_bar_dot', 'v_check', 'u')}
        out['admissible'] = np.zeros(n, dtype=bool)
        out['decision_s'] = np.zeros(n)
        for i, (commander, controller) in enumerate(zip(self.commanders, self.controllers)):
            # one decision per vehicle, as each vehicle's own guidance node takes it
            start = time.perf_counter()
            cmd = commander.command(r[i], v[i], self.target[i], obs_pos, obs_vel,
                                    self.obstacles.radius, self.dt,
                                    self.peers_of(i, r, reference))
            out['decision_s'][i] = time.perf_counter() - start
            out['v_bar'][i], out['v_bar_dot'][i] = cmd.v_bar, cmd.v_bar_dot
            out['v_check'][i] = cmd.v_check
            out['admissible'][i] = cmd.decision is not None and cmd.decision.admissible
            out['u'][i] = controller.force(v[i], cmd.v_bar, cmd.v_bar_dot).u
        d = self.disturbance(t)
        state = plant_step(self.state, out['u'], d, self.dt, self.scenario.params.vehicle)
        self.state = PlantState(ns_to_s((k + 1) * self.dt_ns), state.r, state.v)
        out['obs_pos'] = obs_pos
        return out

    def arrived(self) -> np.ndarray:
        """(V,) whether each vehicle is within the tolerance of its target now."""
        tol = self.scenario.params.simulation.target_tolerance_m
        return np.linalg.norm(self.state.r - self.target, axis=1) <= tol


def run_fleet(scenario: Scenario, method: str = 'ismc', t_final_s: float = None) -> FleetResult:
    """Run every vehicle of ``scenario`` in process (``method`` unless a vehicle names its own)."""
    loop = FleetLoop(scenario, method)
    sim = scenario.params.simulation
    keys = ('v_bar', 'v_bar_dot', 'v_check', 'u', 'admissible', 'decision_s', 'obs_pos')
    run = step_until(loop, keys, sim.t_final_s if t_final_s is None else t_final_s,
                     lambda: loop.arrived().all())
    rec, ts, rs, vs, reached, wall = (run.records, run.t, run.r, run.v, run.reached,
                                      run.wall_time_s)
    final_pos, _ = loop.obstacles.state(loop.state.t)
    n, m = len(loop), len(loop.obstacles)

    def stack(key, shape, dtype=float):
        return np.array(rec[key], dtype=dtype) if rec[key] else np.zeros((0,) + shape, dtype)

    return FleetResult(
        scenario=scenario, methods=tuple(x.name for x in loop.methods),
        vehicles=loop.vehicles, t=np.array(ts), r=np.array(rs), v=np.array(vs),
        v_bar=stack('v_bar', (n, 3)), v_bar_dot=stack('v_bar_dot', (n, 3)),
        v_check=stack('v_check', (n, 3)), u=stack('u', (n, 3)),
        admissible=stack('admissible', (n,), bool), decision_s=stack('decision_s', (n,)),
        obstacle_position=np.concatenate([stack('obs_pos', (m, 3)), final_pos[None]]),
        obstacle_radius=loop.obstacles.radius.copy(), radius=loop.radius.copy(),
        target=loop.target.copy(), reached=reached, wall_time_s=wall)
