"""
``velocity_controller_node``: the velocity controller, publishing the force on ``wrench``.

``law: ismc`` (default) is the integral sliding mode law (6),
``u = m (g e3 + dvbar/dt) - K sign(v - vbar)``, with vbar from ``cmd_vel`` and dvbar/dt from
``cmd_accel``. ``law: proportional`` is the original AVO's law, ``u = m g e3 + m (vcheck - v) /
delta``, with vcheck from ``cmd_vel``. ``v`` comes from ``odom``. The torque is zero.

**lockstep**: one force per stamp, once ``odom``, ``cmd_vel`` (and for ismc ``cmd_accel``) of
that stamp have arrived; the wrench carries the same stamp. **realtime**: a timer at ``rate_hz``
uses the latest messages. A command older than ``command_timeout_s`` is replaced by a
zero-velocity command (hold position: the law brakes the vehicle to rest); odometry older than
that leaves no feedback, and the controller commands the hover thrust ``m g e3`` alone.

**Saturation** (optional): ``force_limit_n`` = per-axis bounds on |u_i| (0 on an axis: no bound;
the z bound must exceed m g). A clipped force is flagged on ``controller/status`` and counted.

Every wrench is followed by ``controller/status`` (diagnostic_msgs/DiagnosticArray) with the
same stamp: saturated or not, the saturation count, the rejected input count and whether the
command or the odometry was stale. Inputs are checked (:mod:`avo_ismc.ros.validation`), and a
force is published only if it is finite.
"""

import numpy as np
from rclpy.node import Node

from avo_ismc.core.dynamics import IntegralSlidingModeController, ProportionalController
from avo_ismc.core.params import ControllerParams, VehicleParams
from avo_ismc.ros import conversions as cv
from avo_ismc.ros.common import (ConfigError, InputGuard, STREAM_QOS, declare, declare_mode,
                                 run_node, validate_updates)
from avo_ismc.ros.validation import check_accel_stamped, check_odometry, check_twist_stamped
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry

LAWS = ('ismc', 'proportional')


class VelocityControllerNode(Node):
    """The velocity controller; see the module docstring."""

    NODE_NAME = 'velocity_controller'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.mode = declare_mode(self)
        self.law = declare(self, 'law', 'ismc', 'ismc or proportional', choices=LAWS,
                           read_only=True)
        mass = declare(self, 'mass_kg', 1.0, 'vehicle mass [kg]', low=1e-6, read_only=True)
        gravity = declare(self, 'gravity_mps2', 9.81, 'gravity [m/s^2]', low=0.0, high=100.0,
                          read_only=True)
        k_gain = declare(self, 'k_gain_n', [1.0, 1.0, 1.0], 'sliding mode gain diag(K) [N]',
                         low=0.0, high=1e6, read_only=True)
        d_max = declare(self, 'd_max_n', [0.6, 0.6, 0.6], 'disturbance bound [N]', low=0.0,
                        high=1e6, read_only=True)
        delta = declare(self, 'delta_s', 0.2, 'proportional: time constant [s]', low=1e-6,
                        high=1e3, read_only=True)
        rate = declare(self, 'rate_hz', 100.0, 'realtime: control rate [Hz]', low=0.1,
                       high=1e4, read_only=True)
        self.command_timeout_s = declare(self, 'command_timeout_s', 0.1,
                                         'realtime: drop a command older than this [s]',
                                         low=0.0, high=1e3)
        limit = declare(self, 'force_limit_n', [0.0, 0.0, 0.0],
                        'per-axis bound on |u_i| [N] (0: no bound on that axis)', low=0.0,
                        high=1e6)
        self.hover_n = np.array([0.0, 0.0, mass * gravity])
        self.force_limit = self._check_limit(limit)
        self.saturations = 0
        try:
            vehicle = VehicleParams(mass_kg=mass, gravity_mps2=gravity)
            if self.law == 'ismc':
                self.controller = IntegralSlidingModeController(
                    vehicle, ControllerParams(k_gain_n=tuple(k_gain)), d_max)
            else:
                self.controller = ProportionalController(vehicle, delta)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.odom, self.cmd_vel, self.cmd_accel = {}, {}, {}
        self.last_ns = -1
        self.guard = InputGuard(self, extra=lambda: {'saturations': self.saturations})
        self.wrench_pub = self.create_publisher(WrenchStamped, 'wrench', STREAM_QOS)
        self.status_pub = self.create_publisher(DiagnosticArray, 'controller/status', STREAM_QOS)
        g = self.guard
        self.create_subscription(Odometry, 'odom',
                                 g.callback('odom', check_odometry, self._on_odom), STREAM_QOS)
        self.create_subscription(TwistStamped, 'cmd_vel',
                                 g.callback('cmd_vel', check_twist_stamped, self._on_cmd_vel),
                                 STREAM_QOS)
        self.create_subscription(AccelStamped, 'cmd_accel',
                                 g.callback('cmd_accel', check_accel_stamped,
                                            self._on_cmd_accel), STREAM_QOS)
        validate_updates(self, self._apply_updates, attributes=('command_timeout_s',))
        if self.mode == 'realtime':
            self._timer = self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(f'{self.mode} {self.law} controller')

    def _check_limit(self, limit):
        limit = np.array(limit, dtype=float)
        if 0.0 < limit[2] <= self.hover_n[2]:
            raise ConfigError(f"parameter 'force_limit_n': the z bound {limit[2]} N must exceed "
                              f'the hover thrust m g = {self.hover_n[2]:.3f} N (or be 0)')
        return limit

    def _apply_updates(self, values):
        if 'force_limit_n' in values:
            self.force_limit = self._check_limit(values['force_limit_n'])

    def _store(self, buf, t_ns, value):
        if self.mode == 'lockstep' and t_ns <= self.last_ns:
            return
        buf[t_ns] = value
        if self.mode == 'lockstep':
            self._try_control(t_ns)

    def _on_odom(self, t_ns, _r, v, _child):
        self._store(self.odom, t_ns, v)

    def _on_cmd_vel(self, t_ns, v):
        self._store(self.cmd_vel, t_ns, v)

    def _on_cmd_accel(self, t_ns, a):
        self._store(self.cmd_accel, t_ns, a)

    def _force(self, v, cmd, accel):
        if self.law == 'ismc':
            return self.controller.force(v, cmd, accel)
        return self.controller.force(v, cmd)

    def _publish(self, t_ns, u, command_stale=False, odom_stale=False):
        """Saturate, check and publish the force, then the status of the same stamp."""
        saturated = False
        bounded = self.force_limit > 0.0
        if bounded.any():
            clipped = np.where(bounded, np.clip(u, -self.force_limit, self.force_limit), u)
            saturated = bool(np.any(clipped != u))
            u = clipped
            self.saturations += saturated
        if not cv.all_finite(u):
            self.get_logger().error('non-finite force computed; publishing the hover thrust')
            u = self.hover_n
        self.wrench_pub.publish(cv.wrench_stamped(t_ns, u))
        self.status_pub.publish(cv.controller_status(t_ns, saturated, self.saturations,
                                                     self.guard.total, command_stale,
                                                     odom_stale))

    def _try_control(self, t_ns):
        needed = (self.odom, self.cmd_vel) + ((self.cmd_accel,) if self.law == 'ismc' else ())
        if any(t_ns not in buf for buf in needed):
            return
        accel = self.cmd_accel.get(t_ns, np.zeros(3))
        self._publish(t_ns, self._force(self.odom[t_ns], self.cmd_vel[t_ns], accel))
        self.last_ns = t_ns
        for buf in (self.odom, self.cmd_vel, self.cmd_accel):
            for key in [k for k in buf if k <= t_ns]:
                del buf[key]

    def _tick(self):
        if not self.odom:
            return
        now_ns = self.get_clock().now().nanoseconds
        v = self.odom[max(self.odom)]
        command_stale = (not self.cmd_vel
                         or self.guard.stale('cmd_vel', now_ns, self.command_timeout_s))
        odom_stale = self.guard.stale('odom', now_ns, self.command_timeout_s)
        if command_stale:
            cmd, accel = np.zeros(3), np.zeros(3)
            self.get_logger().warning('no fresh cmd_vel: holding position (zero velocity)',
                                      throttle_duration_sec=1.0)
        else:
            cmd = self.cmd_vel[max(self.cmd_vel)]
            accel = self.cmd_accel[max(self.cmd_accel)] if self.cmd_accel else np.zeros(3)
        if odom_stale:
            self.get_logger().warning('no fresh odom: hover thrust only',
                                      throttle_duration_sec=1.0)
            u = self.hover_n
        else:
            u = self._force(v, cmd, accel)
        self._publish(now_ns, u, command_stale, odom_stale)
        for buf in (self.odom, self.cmd_vel, self.cmd_accel):
            if buf:
                newest = max(buf)
                for key in [k for k in buf if k != newest]:
                    del buf[key]


def main(args=None):
    """Entry point of ``velocity_controller_node``."""
    return run_node(VelocityControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
