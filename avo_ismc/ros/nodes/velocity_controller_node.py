"""
``velocity_controller_node``: the velocity controller, publishing the force on ``wrench``.

``method: ismc`` (default) is the integral sliding mode law (6),
``u = m (g e3 + dvbar/dt) - K sign(v - vbar)``, with vbar from ``cmd_vel`` and dvbar/dt from
``cmd_accel``. ``method: avo`` is the original AVO's law, ``u = m g e3 + m (vcheck - v) /
delta``, with vcheck from ``cmd_vel``. ``v`` comes from ``odom``. The torque is zero. The laws
are those of :mod:`avo_ismc.core.method`. Every vector is in ``world_frame``; the odometry's
twist is rotated into it from ``child_frame_id``
(:func:`avo_ismc.ros.wire.validation.check_odometry`).

**lockstep**: one force per stamp, once ``odom``, ``cmd_vel`` and ``cmd_accel`` of that stamp
have arrived; the wrench carries the same stamp. **realtime**: a force on every ``odom``, with
the newest command, stamped with the time it is computed (and on a timer at ``rate_hz`` when no
odometry comes for 1.5 periods). The command is first brought to now along the filter (8): with
``cmd_accel`` the controller knows how vbar evolves, so a command that arrived a few
milliseconds late is tracked as it is now. A command older than ``command_timeout_s`` by its
stamp is replaced by a zero-velocity command (hold position: the law brakes the vehicle to rest);
odometry older than that leaves no feedback, and the controller commands the hover thrust
``m g e3`` alone. Either counts as a missed period; the status carries the latency (odometry
stamp to publication) and the missed periods (:mod:`avo_ismc.ros.inputs.deadlines`).

**Saturation** (optional): ``force_limit_n`` = per-axis bounds on |u_i| (0 on an axis: no bound;
the z bound must exceed m g). A clipped force is flagged on ``controller/status`` and counted.

Every wrench is followed by ``controller/status`` (diagnostic_msgs/DiagnosticArray) with the
same stamp: saturated or not, the saturation count, the rejected input count and whether the
command or the odometry was stale. Inputs are checked (:mod:`avo_ismc.ros.wire.validation`), and a
force is published only if it is finite.
"""

import numpy as np

from avo_ismc.core.method import get_method
from avo_ismc.core.params import VehicleParams
from avo_ismc.ros.inputs.deadlines import DeadlineMonitor
from avo_ismc.ros.inputs.stamp_join import LockstepInputs, RealtimeInputs
from avo_ismc.ros.nodes import diagnostics
from avo_ismc.ros.nodes.common import AvoNode, ConfigError, run_node
from avo_ismc.ros.wire import conversions
from avo_ismc.ros.wire.node_config import CONTROLLER
from avo_ismc.ros.wire.validation import check_accel_stamped, check_odometry, check_twist_stamped

STREAMS = ('odom', 'cmd_vel', 'cmd_accel')


class VelocityControllerNode(AvoNode):
    """The velocity controller; see the module docstring."""

    NODE_NAME = CONTROLLER

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        values = self.values
        node = values.node
        self.method = get_method(node.method)      # self.mode: AvoNode's, from node.mode
        try:
            vehicle = VehicleParams(mass_kg=values.vehicle.mass_kg,
                                    gravity_mps2=values.vehicle.gravity_mps2)
            self.controller = self.method.controller(vehicle, values.controller, node.d_max_n,
                                                     values.guidance.delta_s,
                                                     node.force_limit_n)
        except ValueError as exc:
            raise ConfigError(f'parameter {exc}' if str(exc).startswith('force_limit_n')
                              else str(exc)) from None
        self.saturations = 0
        self.outputs = 0
        self.world = world = node.world_frame
        self.wrench_pub = self.publisher('wrench')
        self.status_pub = self.publisher('controller_status')
        self.deadlines = None
        if self.mode == 'lockstep':
            self.inputs = LockstepInputs(STREAMS, self._on_step)
            on_odom = lambda t_ns, _r, v, _child: self.inputs.put('odom', t_ns, v)  # noqa: E731
            self.watch_lockstep(lambda: self.outputs, 'odom, cmd_vel and cmd_accel of the same '
                                'stamp (a lockstep plant and guidance)')
        else:
            self.inputs = RealtimeInputs(STREAMS)
            self.deadlines = DeadlineMonitor(1.0 / node.rate_hz)
            on_odom = self._on_odom_realtime
            # no odometry for 1.5 periods: act anyway (the hover thrust, if it comes to that)
            self._timer = self.create_watchdog(self._tick)
        self.subscribe('odom', lambda m: check_odometry(m, world), on_odom)
        self.subscribe('cmd_vel', lambda m: check_twist_stamped(m, world),
                       lambda t_ns, v: self.inputs.put('cmd_vel', t_ns, v))
        self.subscribe('cmd_accel', lambda m: check_accel_stamped(m, world),
                       lambda t_ns, a: self.inputs.put('cmd_accel', t_ns, a))
        self.parameter_set.on_update(self._apply_updates)
        self.get_logger().info(f'{self.mode} {self.method.name} controller')

    def diagnostic_tasks(self, window):
        """Report the saturations and the deadlines (realtime), besides the inputs."""
        return [diagnostics.force_task(self.saturations, window)] + self.deadline_tasks(window)

    def _apply_updates(self, values, changed):
        if 'force_limit_n' in changed:
            self.controller.force_limit_n = self.controller.check_limit(
                values.node.force_limit_n)

    def _publish(self, t_ns, force, command_stale=False, odom_stale=False, odom_ns=None):
        """Publish the (bounded, finite) force, then the status of the same stamp."""
        self.saturations += force.saturated
        if not force.finite:
            self.get_logger().error('non-finite force computed; publishing the hover thrust')
        self.outputs += 1
        self.wrench_pub.publish(conversions.wrench_stamped_cdr(t_ns, force.u, self.world))
        extra = None
        if self.deadlines is not None:
            self.deadlines.output(self.get_clock().now().nanoseconds, odom_ns,
                                  not (command_stale or odom_stale))
            self._timer.reset()
            extra = self.deadlines.values()
        self.status_pub.publish(conversions.controller_status_cdr(
            t_ns, force.saturated, self.saturations, self.guard.total, command_stale,
            odom_stale, extra))

    def _on_step(self, t_ns, values):
        """Lockstep: the odometry and the command of one stamp."""
        self._publish(t_ns, self.controller.force(values['odom'], values['cmd_vel'],
                                                  values['cmd_accel']))

    def _on_odom_realtime(self, t_ns, _r, v, _child):
        self.inputs.put('odom', t_ns, v)
        self._tick()

    def _tick(self):
        """Realtime: the newest odometry and command, judged fresh or stale by their stamps."""
        if 'odom' not in self.inputs.latest:
            return
        now_ns = self.get_clock().now().nanoseconds
        timeout = self.values.node.command_timeout_s
        command_stale = self.inputs.age_s('cmd_vel', now_ns) > timeout
        odom_stale = self.inputs.age_s('odom', now_ns) > timeout
        if command_stale:
            cmd, accel, command_age_s = np.zeros(3), np.zeros(3), 0.0
            self.warn_every('cmd_vel', 'no fresh cmd_vel: holding position (zero velocity)')
        else:
            cmd = self.inputs.value('cmd_vel')
            accel = self.inputs.value('cmd_accel', np.zeros(3))
            command_age_s = self.inputs.age_s('cmd_vel', now_ns)
        if odom_stale:
            self.warn_every('odom', 'no fresh odom: hover thrust only')
            force = self.controller.hover()
        else:
            force = self.controller.force(self.inputs.value('odom'), cmd, accel, command_age_s)
        self._publish(now_ns, force, command_stale, odom_stale,
                      self.inputs.latest['odom'].t_ns)


def main(args=None):
    """Entry point of ``velocity_controller_node``."""
    return run_node(VelocityControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
