"""
``plant_simulator_node``: the 3-DOF translational plant (1)-(2) with its disturbance.

Publishes ``odom`` (nav_msgs/Odometry), ``disturbance`` (geometry_msgs/WrenchStamped, the d(t)
applied over the step) and, in realtime, ``plant/status`` (latched: running, or the target
reached); subscribes to ``wrench``, and in lockstep to ``/clock``.

**lockstep** (default): the plant is stepped by the lockstep stepper
(:mod:`avo_ismc.ros.nodes.lockstep_stepper_node`), which owns ``/clock``, the recorder window and
the end of the run, for one vehicle as for many. The plant publishes ``odom`` of t_k and takes
one explicit Euler step once both the ``wrench`` stamped t_k has arrived and ``/clock`` has
reached t_k; so no plant steps past the run's final state (the stepper sends no ``/clock`` for
it). It goes on holding its target while others fly, and stops stepping at ``t_final_s``. Step 0
(the initial ``odom``) is published on the ``~/start`` service (std_srvs/Trigger), or by itself
when ``autostart`` is true and ``odom`` has a subscriber and ``wrench`` a publisher.

**realtime**: a timer at ``rate_hz`` (default 1/dt_s) on the node's clock, its periods counted
from the start, integrates every step of dt_s up to now and publishes the state once (a vehicle
whose controller runs slower than its physics: each step takes the wrench of its own time, from
its stamp on); a
wrench older than ``command_timeout_s`` by its stamp, at the time of the step it would apply to, is
dropped (the period counts as missed) and the plant applies what ``command_loss`` says: ``hover``
(the default), the thrust m g that holds the vehicle against gravity, as a flight controller's
failsafe holds a vehicle whose offboard commands stop (it coasts at the velocity it had, which is
how its peers extrapolate a silent vehicle); ``zero``, no force (the motors stop, it falls). With
``autostart`` (the default) the run starts at once: the plant publishes its initial state, and
holds it until the first wrench arrives. Without it, the plant publishes nothing until its
``~/start`` service is called (the orchestrator does so once every node is matched). The start is
announced on ``plant/status`` (``running``, stamped with the start: the run's time 0, which the
obstacle publisher can follow), and so is reaching the target; the plant goes on stepping. The
missed periods and the achieved rate go to ``/diagnostics``.

**Frames**: ``odom`` is in ``world_frame`` with ``child_frame_id`` = ``base_frame``; the model is
translational, so the orientation is the identity and the twist, which nav_msgs/Odometry gives
in the child frame, has the world frame's axes. The ``wrench`` must be in ``world_frame``.

Inputs are checked (:mod:`avo_ismc.ros.wire.validation`): a ``wrench`` with a NaN or Inf, a force
above 1e6 N or a stamp older than the last one is rejected, counted and warned about, and never
reaches the plant; the counts go to ``/diagnostics``.
"""

import numpy as np
from rclpy.clock import Clock, ClockType
from std_srvs.srv import Trigger

from avo_ismc.core.dynamics import (Disturbance, hover_force, PlantState, plant_step,
                                    steps_with_forces)
from avo_ismc.core.params import VehicleParams
from avo_ismc.core.timebase import dt_to_ns, ns_to_s, step_stamp
from avo_ismc.ros.inputs.deadlines import DeadlineMonitor
from avo_ismc.ros.inputs.stamp_join import RealtimeInputs
from avo_ismc.ros.nodes.common import AvoNode, ConfigError, run_node
from avo_ismc.ros.wire import conversions
from avo_ismc.ros.wire.node_config import PLANT
from avo_ismc.ros.wire.validation import check_clock, check_wrench_stamped


MAX_CATCH_UP_STEPS = 100           # realtime: at most 1 s of integration in one tick


class PlantSimulatorNode(AvoNode):
    """The plant simulator; see the module docstring."""

    NODE_NAME = PLANT

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        values = self.values
        node, sim, task = values.node, values.simulation, values.task
        try:
            self.vehicle = VehicleParams(mass_kg=values.vehicle.mass_kg,
                                         gravity_mps2=values.vehicle.gravity_mps2)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.disturbance = Disturbance(values.disturbance)
        self.hover = hover_force(self.vehicle)      # command_loss: hover
        self.target = np.array(task.target_position_m)
        self.tolerance = sim.target_tolerance_m
        self.dt_ns = dt_to_ns(sim.dt_s)
        self.dt = ns_to_s(self.dt_ns)
        self.n_max = int(round(sim.t_final_s / self.dt))
        self.state = PlantState(0.0, np.array(task.start_position_m, dtype=float),
                                np.array(task.start_velocity_mps, dtype=float))
        self.k = 0
        self.started = False
        self.done = False

        self.frames = dict(frame_id=node.world_frame, child_frame_id=node.base_frame)
        self.odom_pub = self.publisher('odom')
        self.dist_pub = self.publisher('disturbance')
        self.status_pub = None if self.mode == 'lockstep' else self.publisher('plant_status')
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._start_timer = None
        self._t0_ns = None              # realtime: the start; d(t) counts from it
        self.deadlines = None
        if self.mode == 'lockstep':
            on_wrench = self._step_lockstep
            self._start_timer = self.create_timer(0.05, self._maybe_autostart, clock=steady)
            self.watch_lockstep(lambda: (self.started, self.k),
                                'the wrench of the current step (a lockstep controller), /clock '
                                '(the lockstep stepper), or the ~/start service')
        else:
            self.inputs = RealtimeInputs(('wrench',))
            on_wrench = self._on_wrench_realtime
            period = 1.0 / node.rate_hz if node.rate_hz > 0 else self.dt
            self.deadlines = DeadlineMonitor(period)
            self._timer = self.create_timer(period, self._step_realtime)
        self.wrenches = []              # realtime: the wrenches since the last step, oldest first
        self.clock_ns = -1              # lockstep: the newest /clock, the steps allowed
        self.held = None                # lockstep: a wrench that came before its /clock
        if self.mode == 'lockstep':
            self.subscribe('clock', lambda m: (check_clock(m),), self._on_clock)
        self.wrench_sub = self.subscribe(
            'wrench', lambda m: check_wrench_stamped(m, node.world_frame), on_wrench)
        self.start_srv = self.create_service(Trigger, '~/start', self._on_start)
        self.parameter_set.on_update()
        self.get_logger().info(f'{self.mode} plant, dt {self.dt} s, mass {self.vehicle.mass_kg} '
                               f'kg, disturbance {self.disturbance.params.kind}')

    def diagnostic_tasks(self, window):
        """Report the deadlines (realtime), besides the inputs."""
        return self.deadline_tasks(window)

    def _odometry(self, t_ns):
        """Return the state as Odometry: identity orientation, so the twist has the world axes."""
        return conversions.odometry_cdr(t_ns, self.state.r, self.state.v, **self.frames)

    def _reached(self):
        return bool(np.linalg.norm(self.state.r - self.target) <= self.tolerance)

    def _on_clock(self, t_ns):
        self.clock_ns = max(self.clock_ns, t_ns)
        if self.held is not None and self.held[0] <= self.clock_ns:
            held, self.held = self.held, None
            self._step_lockstep(*held)

    def _status(self, t_ns, finished, message):
        self.status_pub.publish(conversions.plant_status(t_ns, finished, message, self.k))

    # ------------------------------------------------------------------ lockstep
    def _maybe_autostart(self):
        if self.started or not self.values.node.autostart:
            return
        if self.odom_pub.get_subscription_count() > 0 and self.wrench_sub.get_publisher_count():
            self._begin()

    def _on_start(self, request, response):
        if self.started:
            response.success, response.message = False, 'already started'
        else:
            self._begin()
            response.success, response.message = True, (
                'step 0 published' if self.mode == 'lockstep' else 'running')
        return response

    def _begin(self):
        self.started = True
        if self._start_timer is not None:
            self._start_timer.cancel()
        if self.mode == 'lockstep':
            self._publish_state()
        else:
            self._t0_ns = self.get_clock().now().nanoseconds
            # the timer's periods from the start on: each tick then lands just after a step's
            # end, and the state it publishes is that late, not up to a step (a start on
            # ~/start came at any phase of the timer)
            self._timer.reset()
            self._status(self._t0_ns, False, 'running')

    def _publish_state(self):
        self.odom_pub.publish(self._odometry(step_stamp(self.k, self.dt_ns)))

    def _step_lockstep(self, t_ns, force):
        if not self.started or self.done or t_ns != step_stamp(self.k, self.dt_ns):
            return      # not the wrench of the current step (stale or early)
        if t_ns > self.clock_ns:
            self.held = (t_ns, force)       # taken when /clock reaches t_ns
            return
        d = self.disturbance(ns_to_s(t_ns))
        self.state = plant_step(self.state, force, d, self.dt, self.vehicle)
        self.k += 1
        self.done = self.k >= self.n_max
        self._publish_state()       # first: the next step waits for it
        self.dist_pub.publish(conversions.wrench_stamped_cdr(t_ns, d))

    # ------------------------------------------------------------------ realtime
    def _on_wrench_realtime(self, t_ns, force):
        """Queue a wrench for the steps it covers (stamps never go back: the guard checks)."""
        self.inputs.put('wrench', t_ns, force)
        self.wrenches.append((t_ns, force))

    def _step_realtime(self):
        """
        Realtime: integrate up to the clock, and publish the state.

        A late timer does not slow the plant down: it integrates every step of ``dt_s`` up to
        now (with the newest wrench), so the vehicle's time keeps to the clock, as the
        obstacles' does; the state is stamped with its own time, ``t0 + k dt``.
        """
        if not self.started:
            if not self.values.node.autostart:
                return          # nothing before ~/start
            self._begin()
        now_ns = self.get_clock().now().nanoseconds
        due = min((now_ns - self._t0_ns) // self.dt_ns - self.k, MAX_CATCH_UP_STEPS)
        if due < 1:
            return              # early: the step of this period is done
        if 'wrench' not in self.inputs.latest:
            # hold the initial state until a controller is there, rather than free-fall
            self.k += due
            self.odom_pub.publish(self._odometry(self._t0_ns + self.k * self.dt_ns))
            return
        # each step takes the wrench of its own time, judged stale at the step's own time, not
        # when the timer runs: when the whole machine stalls, a late timer applies each queued
        # wrench to the steps it covers, and zero force only beyond command_timeout_s (judged
        # at the time of the timer, a catch-up of 0.11 s gave 11 steps of free fall, 1 m/s)
        wrench_ns = self.inputs.latest['wrench'].t_ns
        queue = self.wrenches
        # times of the run (from t0): the disturbance's time, and exact enough in float
        step_s = (self.k + np.arange(due)) * self.dt_ns / 1e9
        stamps_s = [ns_to_s(t - self._t0_ns) for t, _ in queue]
        node = self.values.node
        hover = node.command_loss == 'hover'
        self.state, fresh, index = steps_with_forces(
            self.state, stamps_s, [f for _, f in queue], step_s, node.command_timeout_s,
            self.disturbance, self.dt, self.vehicle, self.hover if hover else None)
        # what the steps to come may still need: the wrench of the last step taken, and the
        # ones stamped after it
        self.wrenches = queue[int(index[-1]):]
        if not fresh.all():
            self.warn_every('wrench', 'wrench: stale, applying '
                            + ('the hover thrust (m g up)' if hover else 'zero force'))
        self.k += due
        d = self.disturbance(ns_to_s((self.k - 1) * self.dt_ns))
        t_ns = self._t0_ns + self.k * self.dt_ns
        self.odom_pub.publish(self._odometry(t_ns))
        self.dist_pub.publish(conversions.wrench_stamped_cdr(t_ns - self.dt_ns, d))
        self.deadlines.output(now_ns, wrench_ns, bool(fresh[-1]))
        if not self.done and self._reached():
            self.done = True
            self._status(t_ns, True, 'finished: target reached')


def main(args=None):
    """Entry point of ``plant_simulator_node``."""
    return run_node(PlantSimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
