"""
The in-process closed loop with late inputs, as a realtime guidance gets them (for the tests).

Each decision at t_k sees the obstacles as they were ``obstacle_delay_steps`` earlier (their
stamp), and its command reaches the controller ``command_delay_steps`` later (until then the
previous one holds, brought forward along the filter as the controller does). The decision is
prepared by the guidance node's own :class:`~avo_ismc.ros.inputs.realtime_view.RealtimeView`
(the obstacles brought to t_k at constant velocity, every radius inflated by the margins of
:mod:`avo_ismc.core.method`, with the obstacle model's bound ``velocity_change_mps``), whose
deadline monitor is told that each decision took ``command_delay_steps - 1`` periods to publish
(the margins' command delay is that latency plus one period), and made by its
:func:`~avo_ismc.ros.inputs.realtime_view.decide`. The contacts are judged against the true
obstacles.
"""

import numpy as np

from avo_ismc.core.dynamics import PlantState, plant_step
from avo_ismc.core.simulation import ClosedLoop
from avo_ismc.core.timebase import ns_to_s
from avo_ismc.ros.inputs.deadlines import DeadlineMonitor
from avo_ismc.ros.inputs.obstacle_input import ObstacleSet
from avo_ismc.ros.inputs.peer_input import RealtimePeers
from avo_ismc.ros.inputs.realtime_view import decide, RealtimeView
from avo_ismc.ros.wire.node_config import GuidanceNodeConfig


class DelayedLoop(ClosedLoop):
    """See the module docstring; ``velocity_change_mps`` is the obstacle model's bound."""

    def __init__(self, scenario, method, obstacle_delay_steps, command_delay_steps,
                 velocity_change_mps):
        super().__init__(scenario, method)
        # one vehicle: its commander, controller and target (the state stays (1, 3))
        self.commander, self.controller = self.commanders[0], self.controllers[0]
        self.target = self.target[0]
        self.obstacle_delay, self.command_delay = obstacle_delay_steps, command_delay_steps
        node = GuidanceNodeConfig(mode='realtime',
                                  obstacle_velocity_change_mps=velocity_change_mps)
        self.deadlines = DeadlineMonitor(self.dt)
        self.view = RealtimeView(node, RealtimePeers((), scenario.params.guidance.delta_s),
                                 self.deadlines, self.dt)
        RealtimeView.configure(self.commander)
        self.commands = []          # (v_bar, v_bar_dot) of each decision, by step
        self.clearance = []         # min over obstacles of |r - p| - rho, per state

    def step(self, k):
        t_ns = k * self.dt_ns
        t = ns_to_s(t_ns)
        p = self.scenario.params
        seen_ns = max(0, k - self.obstacle_delay) * self.dt_ns
        seen_pos, seen_vel = self.obstacles.state(ns_to_s(seen_ns))
        n = len(seen_pos)
        snapshot = ObstacleSet(seen_ns, tuple(range(n)), seen_pos, seen_vel,
                               self.obstacles.radius, np.full(n, seen_ns, dtype=np.int64))
        r, v = self.state.r[0], self.state.v[0]
        inputs = self.view.prepare(t_ns, (t_ns, r, v), snapshot, True, self.commander)
        assert not inputs.stale, inputs.stale
        cmd = decide(self.commander, self.target, inputs.r, inputs.v, inputs.obstacles,
                     inputs.dt, inputs.peers)
        # the decision's publication, command_delay - 1 periods after its odometry
        latency_ns = max(0, self.command_delay - 1) * self.dt_ns
        self.deadlines.output(t_ns + latency_ns, t_ns)
        self.commands.append((cmd.v_bar, cmd.v_bar_dot))
        j = k - self.command_delay
        if j >= 0:      # the command made j steps ago, brought to now along the filter
            v_bar, v_bar_dot = self.commands[j]
            v_bar = v_bar + v_bar_dot * (k - j) * self.dt
        else:
            v_bar, v_bar_dot = v, np.zeros(3)
        u = self.controller.force(v, v_bar, v_bar_dot).u
        true_pos, _ = self.obstacles.state(t)
        rho = self.obstacles.radius + p.vehicle.radius_m
        self.clearance.append(float(np.min(np.linalg.norm(true_pos - r, axis=1) - rho))
                              if len(rho) else np.inf)
        self.state = plant_step(self.state, u, self.disturbance(t), self.dt, p.vehicle)
        self.state = PlantState(ns_to_s((k + 1) * self.dt_ns), self.state.r, self.state.v)
        return dict(admissible=cmd.decision.admissible)


def run_delayed(scenario, obstacle_delay_steps, command_delay_steps, velocity_change_mps,
                method='ismc', t_final_s=None):
    """Run the delayed loop to the target (or ``t_final_s``); return it."""
    loop = DelayedLoop(scenario, method, obstacle_delay_steps, command_delay_steps,
                       velocity_change_mps)
    sim = scenario.params.simulation
    n_max = int(round((t_final_s or sim.t_final_s) / loop.dt))
    for k in range(n_max):
        loop.step(k)
        if np.linalg.norm(loop.state.r - loop.target) <= sim.target_tolerance_m:
            break
    return loop
