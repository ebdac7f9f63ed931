"""
``lockstep_stepper``: holds the plants of a lockstep run in step, and ends the run.

In a lockstep run, of one vehicle or several (each with its own lockstep ``plant_simulator``),
this node is the one clock of the run. It joins every vehicle's ``odom`` by stamp
(:class:`~avo_ismc.ros.inputs.stamp_join.ExactTimeJoin`): ``/<id>/odom`` of each vehicle of a
fleet, or its own namespace's ``odom`` for a fleet of one
(:func:`~avo_ismc.ros.wire.interface.vehicle_namespaces`); once all of step k are in, it either

* publishes ``/clock`` = t_k: the obstacle publisher then publishes the obstacles of t_k, and
  each plant may take step k once its wrench of t_k arrives; or
* ends the run, when every vehicle is within ``target_tolerance_m`` of its target at t_k or
  t_k has reached ``t_final_s``: it publishes ``plant/status`` (latched) ``finished``, stamped
  t_k, and no ``/clock`` for it, so that no plant steps past t_k.

The vehicles and their targets come from ``scenario_file`` (its ``vehicles``; "": the installed
paper scenario, one vehicle). With ``recorder_window_steps`` = L > 0 (the orchestrator sets
it) it waits, before the ``/clock`` of step k, until ``recorder/progress`` (rosgraph_msgs/Clock,
the stamp of the last step the recorder has completely written) has reached step k - L: the
recorder then never lags by more than L steps, so no publisher's history can overflow before
it is recorded. Step 0 starts on
``~/start`` (std_srvs/Trigger), or by itself with ``autostart`` once ``/clock`` has a
subscriber.
"""

import numpy as np
from rclpy.clock import Clock, ClockType
from std_srvs.srv import Trigger

from avo_ismc.core.scenario import load_scenario, ScenarioError
from avo_ismc.core.timebase import dt_to_ns, ns_to_s, step_stamp
from avo_ismc.ros.inputs.stamp_join import ExactTimeJoin
from avo_ismc.ros.nodes.common import AvoNode, ConfigError, run_node
from avo_ismc.ros.wire import conversions, interface
from avo_ismc.ros.wire.node_config import STEPPER
from avo_ismc.ros.wire.validation import check_clock, check_odometry


class LockstepStepperNode(AvoNode):
    """The lockstep stepper; see the module docstring."""

    NODE_NAME = STEPPER

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        node, sim = self.values.node, self.values.simulation
        try:
            scenario = load_scenario(node.scenario_file or None)
        except ScenarioError as exc:
            raise ConfigError(f'scenario_file: {exc}') from None
        self.fleet = scenario.vehicles
        self.ids = [v.id for v in self.fleet]
        self.target = np.array([v.target_position_m for v in self.fleet], dtype=float)
        self.tolerance = sim.target_tolerance_m
        self.dt_ns = dt_to_ns(sim.dt_s)
        self.n_max = int(round(sim.t_final_s / ns_to_s(self.dt_ns)))
        self.window = node.recorder_window_steps
        self.join = ExactTimeJoin(self.ids)
        self.started = self.done = False
        self.ready = []                 # complete steps (t_ns, positions) not yet let through
        self.recorded_ns = -1
        self.clock_pub = self.publisher('clock')
        self.status_pub = self.publisher('plant_status')
        for vid, ns in zip(self.ids, interface.vehicle_namespaces(self.ids)):
            # a vehicle at the root (a fleet of one): the odom of the stepper's own namespace
            # (the root, or a user's)
            self.subscribe('odom', check_odometry,
                           lambda t_ns, r, _v, _c, vid=vid: self._on_odom(vid, t_ns, r),
                           vehicle=None if ns == interface.ROOT else vid)
        if self.window:
            self.subscribe('recorder_progress', lambda m: (check_clock(m),), self._on_progress)
        self.start_srv = self.create_service(Trigger, '~/start', self._on_start)
        self._start_timer = self.create_timer(0.05, self._maybe_autostart,
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.parameter_set.on_update()
        self.get_logger().info(f'lockstep stepper of {len(self.ids)} vehicles: '
                               f'{", ".join(self.ids)}')

    def _on_odom(self, vid, t_ns, r):
        done = self.join.add(vid, t_ns, r)
        if done is not None:
            self.ready.append((done.t_ns, np.array([done.values[v] for v in self.ids])))
            self._advance()

    def _maybe_autostart(self):
        if not self.started and self.values.node.autostart and \
                self.clock_pub.get_subscription_count() > 0:
            self._begin()

    def _on_start(self, _request, response):
        if self.started:
            response.success, response.message = False, 'already started'
        else:
            self._begin()
            response.success, response.message = True, 'started'
        return response

    def _begin(self):
        self.started = True
        self._start_timer.cancel()
        self.status_pub.publish(conversions.plant_status(0, False, 'running', 0))
        self._advance()

    def _on_progress(self, t_ns):
        self.recorded_ns = max(self.recorded_ns, t_ns)
        self._advance()

    def _advance(self):
        """Let the complete steps through, in order, as far as the recorder window allows."""
        while self.started and not self.done and self.ready:
            t_ns, r = self.ready[0]
            k = t_ns // self.dt_ns
            if self.window and self.recorded_ns < step_stamp(k - self.window, self.dt_ns):
                return          # again on the recorder's progress
            self.ready.pop(0)
            arrived = np.linalg.norm(r - self.target, axis=1) <= self.tolerance
            if arrived.all() or k >= self.n_max:
                self.done = True
                reason = 'every vehicle at its target' if arrived.all() else 'time limit'
                self.status_pub.publish(conversions.plant_status(t_ns, True,
                                                                 f'finished: {reason}', k))
                self.get_logger().info(f'run complete after {k} steps at t = '
                                       f'{ns_to_s(t_ns):.2f} s ({reason})')
                return
            self.clock_pub.publish(conversions.clock_cdr(t_ns))


def main(args=None):
    """Entry point of ``lockstep_stepper``."""
    return run_node(LockstepStepperNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
