"""
In-process reference closed loop: guidance -> filter -> controller -> plant, Section 4.

Time is counted in integer nanoseconds, ``t_k = k * dt_ns``, and converted to seconds with
:func:`~avo_ismc.core.timebase.ns_to_s`, the same way the ROS nodes convert message stamps; so a
run over DDS repeats this loop's arithmetic exactly. The method's two halves are those of
:mod:`avo_ismc.core.method`, which the nodes use as well.

Step k (state r_k, v_k at t_k; obstacles at t_k):

* ``ismc`` (proposed): ``vcheck_k`` = AVO decision from (r_k, vbar_k); the filter gives
  ``vbar_k`` and ``dvbar_k = (vcheck_k - vbar_k) / delta``; ``u_k`` by eq. (6);
  ``vbar_{k+1} = vbar_k + dt dvbar_k``.
* ``avo`` (baseline): ``vcheck_k`` = AVO decision from (r_k, v_k); ``u_k`` by the proportional
  law. Its "command" is vcheck itself, recorded as ``v_bar`` with ``v_bar_dot = 0``.
* Plant: ``d_k = d(t_k)``, one explicit Euler step to (r_{k+1}, v_{k+1}).

The run stops once ``|r_{k+1} - target| <= target_tolerance_m`` or at ``t_final_s``.
"""

from dataclasses import dataclass
import time

import numpy as np

from .dynamics import Disturbance, PlantState, plant_step
from .method import get_method
from .scenario import Scenario
from .timebase import dt_to_ns, ns_to_s


@dataclass
class RunResult:
    """
    Time series of one closed-loop run.

    State arrays have one row per recorded instant t_0..t_K (K steps): ``t`` [s], ``r`` [m],
    ``v`` [m/s], ``obstacle_position`` (K+1, M, 3) [m], ``obstacle_velocity`` [m/s].
    Per-step arrays have K rows: ``v_bar`` and ``v_bar_dot`` (the command and its derivative),
    ``v_check``, ``v_pref`` [m/s], ``u`` and ``d`` [N], ``admissible`` (bool).
    """

    method: str
    scenario: Scenario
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
    obstacle_position: np.ndarray
    obstacle_velocity: np.ndarray
    obstacle_radius: np.ndarray
    reached: bool
    wall_time_s: float

    @property
    def steps(self) -> int:
        """Number of control steps K."""
        return len(self.u)

    @property
    def s(self) -> np.ndarray:
        """Sliding variable s_k = v_k - vbar_k, (K, 3)."""
        return self.v[:-1] - self.v_bar


class ClosedLoop:
    """The components of one method, wired as in Figure 1, stepped one dt at a time."""

    def __init__(self, scenario: Scenario, method: str):
        if scenario.is_fleet:
            raise ValueError(f'{scenario.name}: a multi-vehicle scenario '
                             f'({len(scenario.vehicles)} vehicles): run it with '
                             'avo_ismc.core.fleet.run_fleet')
        p = scenario.params
        self.scenario, self.method = scenario, get_method(method)
        self.dt_ns = dt_to_ns(p.simulation.dt_s)
        self.dt = ns_to_s(self.dt_ns)
        self.disturbance = Disturbance(p.disturbance)
        self.target = np.asarray(scenario.target_position_m, dtype=float)
        self.obstacles = scenario.obstacle_field()
        v0 = np.asarray(scenario.start_velocity_mps, dtype=float)
        self.state = PlantState(0.0, np.asarray(scenario.start_position_m, dtype=float), v0)
        self.commander = self.method.commander(p.guidance, p.vehicle.radius_m)
        self.commander.start(v0)
        self.controller = self.method.controller(p.vehicle, p.controller, p.disturbance.d_max_n,
                                                 p.guidance.delta_s)

    def step(self, k: int):
        """Advance from t_k to t_{k+1}; return the per-step record."""
        t = ns_to_s(k * self.dt_ns)
        obs_pos, obs_vel = self.obstacles.state(t)
        r, v = self.state.r, self.state.v
        cmd = self.commander.command(r, v, self.target, obs_pos, obs_vel, self.obstacles.radius,
                                     self.dt)
        u = self.controller.force(v, cmd.v_bar, cmd.v_bar_dot).u
        d = self.disturbance(t)
        self.state = plant_step(self.state, u, d, self.dt, self.scenario.params.vehicle)
        self.state = PlantState(ns_to_s((k + 1) * self.dt_ns), self.state.r, self.state.v)
        return dict(obs_pos=obs_pos, obs_vel=obs_vel, v_bar=cmd.v_bar, v_bar_dot=cmd.v_bar_dot,
                    v_check=cmd.v_check, v_pref=cmd.decision.v_pref, u=u, d=d,
                    admissible=cmd.decision.admissible)


@dataclass
class Stepped:
    """What :func:`step_until` recorded: per-step ``records``, states ``t``, ``r``, ``v``."""

    records: dict
    t: list
    r: list
    v: list
    reached: bool
    wall_time_s: float


def step_until(loop, keys, t_final_s, done) -> Stepped:
    """
    Step ``loop`` (a ``step(k)`` that returns a record, and a ``state``) from k = 0.

    Until ``done()`` holds after a step (or before the first) or ``t_final_s`` is reached;
    ``keys`` are the entries of each step's record to keep.
    """
    n_max = int(round(t_final_s / loop.dt))
    rec = {k: [] for k in keys}
    ts, rs, vs = [0.0], [loop.state.r], [loop.state.v]
    reached = bool(done())
    start = time.perf_counter()
    k = 0
    while not reached and k < n_max:
        out = loop.step(k)
        for key in keys:
            rec[key].append(out[key])
        k += 1
        ts.append(loop.state.t)
        rs.append(loop.state.r)
        vs.append(loop.state.v)
        reached = bool(done())
    return Stepped(rec, ts, rs, vs, reached, time.perf_counter() - start)


def run_reference(scenario: Scenario, method: str, t_final_s: float = None) -> RunResult:
    """Run ``method`` ('ismc' or 'avo') on ``scenario`` in process and return its time series."""
    loop = ClosedLoop(scenario, method)
    sim = scenario.params.simulation
    tol = sim.target_tolerance_m
    keys = ('obs_pos', 'obs_vel', 'v_bar', 'v_bar_dot', 'v_check', 'v_pref', 'u', 'd',
            'admissible')
    run = step_until(loop, keys, sim.t_final_s if t_final_s is None else t_final_s,
                     lambda: np.linalg.norm(loop.state.r - loop.target) <= tol)
    rec, ts, rs, vs, reached, wall = (run.records, run.t, run.r, run.v, run.reached,
                                      run.wall_time_s)
    final_pos, final_vel = loop.obstacles.state(loop.state.t)
    m = len(loop.obstacles)

    def stack(key, shape):
        return np.array(rec[key]) if rec[key] else np.zeros((0,) + shape)

    return RunResult(
        method=method, scenario=scenario, t=np.array(ts), r=np.array(rs), v=np.array(vs),
        v_bar=stack('v_bar', (3,)), v_bar_dot=stack('v_bar_dot', (3,)),
        v_check=stack('v_check', (3,)), v_pref=stack('v_pref', (3,)),
        u=stack('u', (3,)), d=stack('d', (3,)),
        admissible=np.array(rec['admissible'], dtype=bool),
        obstacle_position=np.concatenate([stack('obs_pos', (m, 3)), final_pos[None]]),
        obstacle_velocity=np.concatenate([stack('obs_vel', (m, 3)), final_vel[None]]),
        obstacle_radius=loop.obstacles.radius.copy(), reached=reached, wall_time_s=wall)
