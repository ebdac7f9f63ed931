"""
``plant_simulator_node``: the 3-DOF translational plant (1)-(2) with its disturbance.

Publishes ``odom`` (nav_msgs/Odometry), ``disturbance`` (geometry_msgs/WrenchStamped, the d(t)
applied over the step) and, in lockstep mode, ``/clock``; subscribes to ``wrench``.

**lockstep** (default): the plant publishes ``/clock`` and ``odom`` for t_k, then advances one
explicit Euler step only when the ``wrench`` stamped t_k has arrived. It stops stepping once
the vehicle is within ``target_tolerance_m`` of ``target_position_m`` or at ``t_final_s``, after
publishing the final ``odom``. Step 0 starts on the ``~/start`` service (std_srvs/Trigger), or by
itself when ``autostart`` is true and ``odom`` has a subscriber and ``wrench`` a publisher.

With ``recorder_window_steps`` = L > 0 (the orchestrator sets it), the plant also waits, before
it publishes the state of step k, until ``recorder/progress`` (rosgraph_msgs/Clock, the stamp of
the last step the recorder has completely written) has reached step k - L. The recorder then
never lags by more than L steps, so no publisher's history can overflow before it is recorded.

**realtime**: a timer at 1/dt_s on the node's clock steps the plant with the last wrench; a
wrench older than ``command_timeout_s`` is dropped and the plant gets zero force. Until the first
wrench arrives the plant holds its initial state (and publishes it).

Inputs are checked (:mod:`avo_ismc.ros.validation`): a ``wrench`` with a NaN or Inf, a force above
1e6 N or a stamp older than the last one is rejected, counted and warned about, and never reaches
the plant; the counts go to ``/diagnostics``.
"""

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_srvs.srv import Trigger

from avo_ismc.core.dynamics import Disturbance, PlantState, plant_step
from avo_ismc.core.params import DISTURBANCE_KINDS, DisturbanceParams, VehicleParams
from avo_ismc.core.simulation import dt_to_ns, ns_to_s
from avo_ismc.ros import conversions as cv
from avo_ismc.ros.common import (ConfigError, InputGuard, STREAM_QOS, declare, declare_mode,
                                 run_node, validate_updates)
from avo_ismc.ros.validation import check_clock, check_wrench_stamped
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMsg


class PlantSimulatorNode(Node):
    """The plant simulator; see the module docstring."""

    NODE_NAME = 'plant_simulator'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.mode = declare_mode(self)
        mass = declare(self, 'mass_kg', 1.0, 'vehicle mass [kg]', low=1e-6, read_only=True)
        gravity = declare(self, 'gravity_mps2', 9.81, 'gravity [m/s^2]', low=0.0, high=100.0,
                          read_only=True)
        dt = declare(self, 'dt_s', 0.01, 'integration step [s]', low=1e-6, high=1.0,
                     read_only=True)
        kind = declare(self, 'disturbance_kind', 'sinusoid', 'sinusoid, constant or none',
                       choices=DISTURBANCE_KINDS, read_only=True)
        amp = declare(self, 'disturbance_amplitude_n', [0.6, -0.6, 0.6],
                      'disturbance amplitude [N]', low=-1e4, high=1e4, read_only=True)
        omega = declare(self, 'disturbance_angular_frequency_radps', 0.2,
                        'disturbance angular frequency [rad/s]', low=0.0, high=1e4,
                        read_only=True)
        phase = declare(self, 'disturbance_phase_rad', 0.0, 'disturbance phase [rad]',
                        low=-1e4, high=1e4, read_only=True)
        r0 = declare(self, 'start_position_m', [0.0, 0.0, 5.0], 'initial position [m]',
                     low=-1e6, high=1e6, read_only=True)
        v0 = declare(self, 'start_velocity_mps', [0.0, 0.0, 0.0], 'initial velocity [m/s]',
                     low=-1e3, high=1e3, read_only=True)
        self.target = np.array(declare(self, 'target_position_m', [22.0, 0.0, 5.0],
                                       'stop when within tolerance of this [m]',
                                       low=-1e6, high=1e6, read_only=True))
        self.tolerance = declare(self, 'target_tolerance_m', 0.1, 'target tolerance [m]',
                                 low=0.0, high=1e6, read_only=True)
        self.t_final_s = declare(self, 't_final_s', 60.0, 'stop stepping at this time [s]',
                                 low=1e-6, high=1e7, read_only=True)
        self.autostart = declare(self, 'autostart', True,
                                 'lockstep: start step 0 once odom and wrench are matched')
        self.window = declare(self, 'recorder_window_steps', 0,
                              'lockstep: wait for the recorder to be within this many steps '
                              '(0: do not wait)', low=0, high=100000, read_only=True)
        self.command_timeout_s = declare(self, 'command_timeout_s', 0.1,
                                         'realtime: drop a wrench older than this [s]',
                                         low=0.0, high=1e3)
        try:
            self.vehicle = VehicleParams(mass_kg=mass, gravity_mps2=gravity)
            self.disturbance = Disturbance(DisturbanceParams(
                kind=kind, amplitude_n=tuple(amp), angular_frequency_radps=omega,
                phase_rad=phase))
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.dt_ns = dt_to_ns(dt)
        self.dt = ns_to_s(self.dt_ns)
        self.n_max = int(round(self.t_final_s / self.dt))
        self.state = PlantState(0.0, np.array(r0, dtype=float), np.array(v0, dtype=float))
        self.k = 0
        self.started = False
        self.done = False
        self.recorded_ns = -1
        self.pending = False

        self.odom_pub = self.create_publisher(Odometry, 'odom', STREAM_QOS)
        self.dist_pub = self.create_publisher(WrenchStamped, 'disturbance', STREAM_QOS)
        self.clock_pub = self.create_publisher(ClockMsg, '/clock', STREAM_QOS)
        self.guard = InputGuard(self)
        self.wrench_sub = self.create_subscription(
            WrenchStamped, 'wrench',
            self.guard.callback('wrench', check_wrench_stamped, self._on_wrench), STREAM_QOS)
        self.start_srv = self.create_service(Trigger, '~/start', self._on_start)
        if self.window:
            self.create_subscription(
                ClockMsg, 'recorder/progress',
                self.guard.callback('recorder/progress', lambda m: (check_clock(m),),
                                    self._on_progress), STREAM_QOS)
        self._last_force = None         # realtime: the latest wrench's force
        self._t0_ns = None              # realtime: d(t) counts from the first step
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.mode == 'lockstep':
            self._start_timer = self.create_timer(0.05, self._maybe_autostart, clock=steady)
        else:
            self._start_timer = None
            self.started = True
            self._timer = self.create_timer(self.dt, self._realtime_tick)
        validate_updates(self, attributes=('command_timeout_s', 'autostart'))
        self.get_logger().info(f'{self.mode} plant, dt {self.dt} s, mass {mass} kg, '
                               f'disturbance {kind}')

    # ------------------------------------------------------------------ lockstep
    def _maybe_autostart(self):
        if self.started or not self.autostart:
            return
        if self.odom_pub.get_subscription_count() > 0 and self.wrench_sub.get_publisher_count():
            self._begin()

    def _on_start(self, request, response):
        if self.mode != 'lockstep':
            response.success, response.message = False, 'start is for lockstep mode'
        elif self.started:
            response.success, response.message = False, 'already started'
        else:
            self._begin()
            response.success, response.message = True, 'step 0 published'
        return response

    def _begin(self):
        self.started = True
        if self._start_timer is not None:
            self._start_timer.cancel()
        self._publish_state()

    def _on_progress(self, t_ns):
        self.recorded_ns = max(self.recorded_ns, t_ns)
        if self.pending:
            self._publish_state()

    def _publish_state(self):
        t_ns = self.k * self.dt_ns
        if self.window and self.recorded_ns < (self.k - self.window) * self.dt_ns:
            self.pending = True     # published by _on_progress when the recorder catches up
            return
        self.pending = False
        self.clock_pub.publish(cv.clock(t_ns))
        self.odom_pub.publish(cv.odometry(t_ns, self.state.r, self.state.v))

    def _finished(self):
        reached = np.linalg.norm(self.state.r - self.target) <= self.tolerance
        return bool(reached) or self.k >= self.n_max

    def _on_wrench(self, t_ns, force):
        if self.mode == 'realtime':
            self._last_force = force
            return
        if not self.started or self.done or t_ns != self.k * self.dt_ns:
            return      # not the wrench of the current step (stale or early)
        t = ns_to_s(t_ns)
        d = self.disturbance(t)
        self.state = plant_step(self.state, force, d, self.dt, self.vehicle)
        self.dist_pub.publish(cv.wrench_stamped(t_ns, d))
        self.k += 1
        self._publish_state()
        if self._finished():
            self.done = True
            self.get_logger().info(f'run complete after {self.k} steps at t = '
                                   f'{ns_to_s(self.k * self.dt_ns):.2f} s')

    # ------------------------------------------------------------------ realtime
    def _realtime_tick(self):
        now_ns = self.get_clock().now().nanoseconds
        if self._last_force is None:
            # hold the initial state until a controller is there, rather than free-fall
            self.odom_pub.publish(cv.odometry(now_ns, self.state.r, self.state.v))
            return
        force = np.zeros(3)
        if not self.guard.stale('wrench', now_ns, self.command_timeout_s):
            force = self._last_force
        else:
            self.get_logger().warning('wrench: stale, applying zero force',
                                      throttle_duration_sec=1.0)
        if self._t0_ns is None:
            self._t0_ns = now_ns
        d = self.disturbance(ns_to_s(now_ns - self._t0_ns))
        self.state = plant_step(self.state, force, d, self.dt, self.vehicle)
        self.dist_pub.publish(cv.wrench_stamped(now_ns, d))
        self.odom_pub.publish(cv.odometry(now_ns, self.state.r, self.state.v))


def main(args=None):
    """Entry point of ``plant_simulator_node``."""
    return run_node(PlantSimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
