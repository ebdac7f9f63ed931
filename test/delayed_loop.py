"""
The in-process closed loop with late inputs, as a realtime guidance gets them (for the tests).

Each decision at t_k sees the obstacles as they were ``obstacle_delay_steps`` earlier (their
stamp), brought to t_k at constant velocity, as the guidance node does, with every radius
inflated by the margins of :mod:`avo_ismc.core.method`; its command reaches the controller
``command_delay_steps`` later (until then the previous one holds, brought forward along the
filter as the controller does). The contacts are judged against the true obstacles.
"""

import numpy as np

from avo_ismc.core.dynamics import PlantState, plant_step
from avo_ismc.core.method import latency_margin_m, obstacle_change_margin_m
from avo_ismc.core.simulation import ClosedLoop
from avo_ismc.core.timebase import ns_to_s


class DelayedLoop(ClosedLoop):
    """See the module docstring; ``velocity_change_mps`` is the obstacle model's bound."""

    def __init__(self, scenario, method, obstacle_delay_steps, command_delay_steps,
                 velocity_change_mps):
        super().__init__(scenario, method)
        # one vehicle: its commander, controller and target (the state stays (1, 3))
        self.commander, self.controller = self.commanders[0], self.controllers[0]
        self.target = self.target[0]
        self.obstacle_delay, self.command_delay = obstacle_delay_steps, command_delay_steps
        self.velocity_change = velocity_change_mps
        self.commands = []          # (v_bar, v_bar_dot) of each decision, by step
        self.clearance = []         # min over obstacles of |r - p| - rho, per state

    def step(self, k):
        t = ns_to_s(k * self.dt_ns)
        p = self.scenario.params
        age = self.obstacle_delay * self.dt
        seen_pos, seen_vel = self.obstacles.state(max(0.0, t - age))
        brought = seen_pos + seen_vel * min(age, t)
        delay = self.command_delay * self.dt
        latency = latency_margin_m(p.guidance.v_max_mps, p.guidance.delta_s, delay)
        change = obstacle_change_margin_m(self.velocity_change, min(age, t), delay, self.dt)
        radius = self.obstacles.radius + latency + change
        r, v = self.state.r[0], self.state.v[0]
        cmd = self.commander.command(r, v, self.target, brought, seen_vel, radius, self.dt)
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
