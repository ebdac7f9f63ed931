"""
``px4_bridge_node``: a PX4 vehicle behind its uXRCE-DDS bridge, for ``guidance_node``.

The only module that imports ``px4_msgs``: the user's own, built in their workspace to match
the PX4 they fly (it is not in the PyPI ROS wheels). Without it the node says so and exits 2.
The conversions are :mod:`avo_ismc.ros.wire.px4`'s.

* **Odometry in.** ``/fmu/out/vehicle_odometry`` becomes ``odom``: the position in the world
  frame (ENU from NED; the FLU mirror of an FRD pose frame), the orientation of ``base_link``
  (FLU) and the twist in ``base_link`` (nav_msgs/Odometry's), stamped with
  ``timestamp_sample`` on the node's clock through PX4's clock offset (``stamp_source``).
  Every message is checked: NaN, an unknown frame, a pose frame other than the first one, a
  stamp out of order are refused and counted, as any node's inputs are.
* **Commands out.** ``cmd_vel`` and ``cmd_accel`` of one stamp become a
  ``/fmu/in/trajectory_setpoint``: velocity in the pose frame, position NaN, the acceleration
  as feed-forward, the yaw held at its value at engagement (``yaw_mode``). A command older than
  ``command_timeout_s`` is replaced by zero velocity (a hold).
* **Offboard stream.** ``/fmu/in/offboard_control_mode`` (velocity) goes out at
  ``offboard_rate_hz`` from the start, in a hold or a safe stop too: PX4 accepts the switch to
  offboard only while that stream comes, and leaves offboard when it stops for longer than
  ``COM_OF_LOSS_T``. While no fresh command is forwarded, the stream carries a zero-velocity
  setpoint beside it.
* **State.** ``/fmu/out/vehicle_status`` says whether the guidance is in charge: armed and in
  offboard. Otherwise the setpoints are zero velocity, and ``/diagnostics`` says why (``px4_bridge:
  vehicle``: OK while it forwards, WARN when it holds, ERROR without odometry or status).
* **Services.** Offboard and arming are the user's to ask for, never the bridge's at start:
  ``~/offboard`` (std_srvs/Trigger) sends ``VEHICLE_CMD_DO_SET_MODE`` (custom main mode 6,
  offboard), ``~/arm`` (std_srvs/SetBool) ``VEHICLE_CMD_COMPONENT_ARM_DISARM``; PX4's answer on
  ``/fmu/out/vehicle_command_ack`` is logged.

**Topics.** ``/[px4_namespace/]fmu/<in|out>/<name>``, with ``_v<N>`` for a message whose
``MESSAGE_VERSION`` is N > 0 (``versioned_topics``). QoS as PX4's bridge makes its endpoints
(``utilities.hpp``): its writers are best effort, so the subscriptions here are best effort,
volatile, keep-last 1 (sensor data); its readers are best effort, which the reliable, volatile
publishers here match. Every endpoint takes ``qos_overrides.<topic>.<publisher|subscription>``
like the other nodes. The guidance's own topics (``odom``, ``cmd_vel``, ``cmd_accel``) keep their
names, so ``ros2 run avo_ismc guidance_node`` and ``ros2 run avo_ismc px4_bridge_node`` fly
together with no remapping.
"""

import math
import sys

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from avo_ismc.ros.inputs.stamp_join import RealtimeInputs
from avo_ismc.ros.nodes import diagnostics
from avo_ismc.ros.nodes.common import AvoNode, run_node
from avo_ismc.ros.wire import cdr, px4
from avo_ismc.ros.wire.node_config import PX4_BRIDGE
from avo_ismc.ros.wire.qos import overriding_options
from avo_ismc.ros.wire.validation import check_accel_stamped, check_twist_stamped, Rejected

#: PX4's topics: (key, base name, direction, px4_msgs class name)
PX4_TOPICS = (('odometry', 'vehicle_odometry', 'out', 'VehicleOdometry'),
              ('status', 'vehicle_status', 'out', 'VehicleStatus'),
              ('timesync', 'timesync_status', 'out', 'TimesyncStatus'),
              ('ack', 'vehicle_command_ack', 'out', 'VehicleCommandAck'),
              ('setpoint', 'trajectory_setpoint', 'in', 'TrajectorySetpoint'),
              ('mode', 'offboard_control_mode', 'in', 'OffboardControlMode'),
              ('command', 'vehicle_command', 'in', 'VehicleCommand'))
#: odometry older than this (by its stamp) is an ERROR on /diagnostics
ODOMETRY_STALE_S = 0.5
MISSING = ('px4_bridge_node needs px4_msgs, the ROS messages of the PX4 you fly (PX4/px4_msgs '
           'at the release of your firmware), built in your workspace: it is not in the PyPI '
           'ROS wheels. Source the workspace that has it, then start the bridge again.')


def px4_messages():
    """Return ``{class name: px4_msgs class}``; ImportError when px4_msgs is absent."""
    import px4_msgs.msg as msg
    return {cls: getattr(msg, cls) for _key, _base, _dir, cls in PX4_TOPICS}


def sensor_qos():
    """Best effort, volatile, keep-last 1: what matches the bridge's best-effort writers."""
    return QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                      depth=1, durability=DurabilityPolicy.VOLATILE)


def command_qos():
    """Reliable, volatile, keep-last 10: what PX4's best-effort readers match."""
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=10, durability=DurabilityPolicy.VOLATILE)


class Px4BridgeNode(AvoNode):
    """The bridge; see the module docstring."""

    NODE_NAME = PX4_BRIDGE

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        from std_srvs.srv import SetBool, Trigger
        self.msgs = px4_messages()
        node = self.values.node
        self.mode = 'realtime'
        self.world, self.base = node.world_frame, node.base_frame
        self.clock_offset = px4.ClockOffset(node.stamp_source, node.offset_window_s)
        self.names = {key: px4.topic_name(base, direction, node.px4_namespace,
                                          getattr(self.msgs[cls], 'MESSAGE_VERSION', 0),
                                          node.versioned_topics)
                      for key, base, direction, cls in PX4_TOPICS}
        self.pose_frame = None          # locked at the first odometry
        self.heading = math.nan         # PX4's yaw of the newest odometry [rad]
        self.odom_ns = None             # the newest odometry's stamp, the node's clock
        self.status = None              # (armed, nav_state) of the newest vehicle_status
        self.engaged = False            # armed and in offboard: the guidance flies
        self.yaw = math.nan             # the yaw every setpoint carries
        self.counts = {'odometry': 0, 'forwarded': 0, 'holds': 0, 'commands_sent': 0}
        self._last_setpoint_ns = None
        self.commands = RealtimeInputs(('cmd_vel', 'cmd_accel'))
        self.pub = {key: self.create_publisher(
            self.msgs[cls], self.names[key], command_qos(),
            qos_overriding_options=overriding_options(),
            event_callbacks=self.guard.qos_events.publisher(self.names[key]))
            for key, _b, direction, cls in PX4_TOPICS if direction == 'in'}
        self.odom_pub = self.publisher('odom')
        # the odometry through the input guard, as every node's inputs: checked, in order,
        # counted when refused; the state messages as they come
        callbacks = {'odometry': self.guard.callback(self.names['odometry'],
                                                     self._check_odometry, self._on_odometry),
                     'status': self._on_status, 'timesync': self._on_timesync,
                     'ack': self._on_ack}
        for key, _base, direction, cls in PX4_TOPICS:
            if direction == 'out':
                self._px4_subscription(key, cls, callbacks[key])
        world = self.world
        self.subscribe('cmd_vel', lambda m: check_twist_stamped(m, world),
                       lambda t, v: self._on_command('cmd_vel', t, v))
        self.subscribe('cmd_accel', lambda m: check_accel_stamped(m, world),
                       lambda t, a: self._on_command('cmd_accel', t, a))
        self.offboard_srv = self.create_service(Trigger, '~/offboard', self._on_offboard)
        self.arm_srv = self.create_service(SetBool, '~/arm', self._on_arm)
        self._timer = self.create_timer(1.0 / node.offboard_rate_hz, self._stream)
        self.get_logger().info(
            f'PX4 bridge: {self.names["odometry"]} -> odom, cmd_vel + cmd_accel -> '
            f'{self.names["setpoint"]}, {self.names["mode"]} at {node.offboard_rate_hz:g} Hz; '
            f'stamps by {node.stamp_source}; offboard and arming on ~/offboard and ~/arm')

    def _px4_subscription(self, key, cls, callback):
        name = self.names[key]
        sub = self.create_subscription(
            self.msgs[cls], name, callback, sensor_qos(),
            qos_overriding_options=overriding_options(),
            event_callbacks=self.guard.qos_events.subscription(name))
        if key in ('odometry', 'status'):       # what the bridge cannot work without
            self.guard.required.append((self.resolve_topic_name(name), sub))

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    # ---------------------------------------------------------------- PX4 to the guidance
    def _check_odometry(self, msg):
        """Return ``(t_ns, pose frame, r, q, v, heading)`` of a VehicleOdometry, or refuse it."""
        self.clock_offset.observe(self._now_ns(), msg.timestamp)
        if not self.clock_offset.known:
            raise Rejected('malformed', 'timestamp', 'no timesync_status yet: the stamp '
                           'cannot be placed on the node\'s clock (stamp_source timesync)')
        r, q, v = px4.odometry(msg.pose_frame, msg.position, msg.q, msg.velocity_frame,
                               msg.velocity, self.pose_frame)
        t_ns = self.clock_offset.to_node_ns(msg.timestamp_sample or msg.timestamp)
        heading = px4.yaw_of(msg.q) if np.all(np.isfinite(msg.q)) else self.heading
        return t_ns, int(msg.pose_frame), r, q, v, heading

    def _on_odometry(self, t_ns, pose_frame, r, q, v, heading):
        if self.pose_frame is None:
            self.pose_frame = pose_frame
            self.get_logger().info(f'PX4 odometry in pose frame {px4.POSE_FRAMES[pose_frame]}'
                                   f'; world frame {self.world!r} is its z-up counterpart')
        self.heading = heading
        self.odom_ns = t_ns
        self.counts['odometry'] += 1
        self.odom_pub.publish(cdr.write_odometry(t_ns, self.world, self.base, r, v, q))

    def _on_timesync(self, msg):
        self.clock_offset.timesync(msg.estimated_offset)

    def _on_status(self, msg):
        armed = int(msg.arming_state) == px4.ARMING_STATE_ARMED
        nav = int(msg.nav_state)
        engaged = armed and nav == px4.NAVIGATION_STATE_OFFBOARD
        if (armed, nav) != self.status:
            self.get_logger().info(f'PX4: {"armed" if armed else "disarmed"}, '
                                   f'{px4.NAVIGATION_STATES.get(nav, nav)}')
        self.status = (armed, nav)
        if engaged and not self.engaged:
            node = self.values.node
            self.yaw = (math.radians(node.yaw_deg) if node.yaw_mode == 'fixed'
                        else self.heading)
            self.get_logger().info('engaged: the guidance flies the vehicle (yaw '
                                   f'{math.degrees(self.yaw):.1f} deg)')
        elif self.engaged and not engaged:
            self.get_logger().warning('disengaged: holding (zero velocity) until armed and in '
                                      'offboard again')
        self.engaged = engaged

    def _on_ack(self, msg):
        self.get_logger().info(f'PX4 answered command {int(msg.command)}: result '
                               f'{int(msg.result)} (0 accepted)')

    # ---------------------------------------------------------------- the guidance to PX4
    def _on_command(self, key, t_ns, vec):
        self.commands.put(key, t_ns, np.asarray(vec, dtype=float))
        vel, acc = self.commands.latest.get('cmd_vel'), self.commands.latest.get('cmd_accel')
        if vel is not None and acc is not None and vel.t_ns == acc.t_ns and self._fresh():
            self._send_setpoint(vel.value, acc.value)

    def _fresh(self):
        """Whether the guidance flies now: engaged, with a command younger than the timeout."""
        if not self.engaged or self.pose_frame is None:
            return False
        ages = self.commands.stale(self._now_ns(), {
            'cmd_vel': self.values.node.command_timeout_s})
        return not ages

    def _send_setpoint(self, v_world, a_world, hold=False):
        msg = self.msgs['TrajectorySetpoint']()
        now = self._now_ns()
        fields = px4.setpoint(self.pose_frame or px4.POSE_FRAME_NED, v_world, a_world,
                              self.yaw if math.isfinite(self.yaw) else self.heading)
        msg.timestamp = self.clock_offset.to_px4_us(now)
        for name, value in fields.items():
            setattr(msg, name, value)
        self.pub['setpoint'].publish(msg)
        self._last_setpoint_ns = now
        self.counts['holds' if hold else 'forwarded'] += 1

    def _stream(self):
        """Send the offboard stream, and a hold setpoint beside it while no command is fresh."""
        now = self._now_ns()
        mode = self.msgs['OffboardControlMode'](timestamp=self.clock_offset.to_px4_us(now),
                                                velocity=True)
        self.pub['mode'].publish(mode)
        period_ns = self._timer.timer_period_ns
        if not self._fresh() and (self._last_setpoint_ns is None
                                  or now - self._last_setpoint_ns >= 0.5 * period_ns):
            self._send_setpoint(np.zeros(3), np.zeros(3), hold=True)

    def _command(self, command, **params):
        node = self.values.node
        msg = self.msgs['VehicleCommand'](
            timestamp=self.clock_offset.to_px4_us(self._now_ns()), command=int(command),
            target_system=node.target_system, target_component=node.target_component,
            source_system=node.target_system, source_component=1, from_external=True,
            **{k: float(v) for k, v in params.items()})
        self.pub['command'].publish(msg)
        self.counts['commands_sent'] += 1

    def _on_offboard(self, _request, response):
        self._command(px4.VEHICLE_CMD_DO_SET_MODE, param1=px4.CUSTOM_MODE_ENABLED,
                      param2=px4.PX4_CUSTOM_MAIN_MODE_OFFBOARD)
        response.success = True
        response.message = (f'sent VEHICLE_CMD_DO_SET_MODE (offboard) on '
                            f'{self.names["command"]}; PX4 answers on {self.names["ack"]}')
        self.get_logger().info(f'~/offboard: {response.message}')
        return response

    def _on_arm(self, request, response):
        self._command(px4.VEHICLE_CMD_COMPONENT_ARM_DISARM, param1=1.0 if request.data else 0.0)
        response.success = True
        response.message = (f'sent VEHICLE_CMD_COMPONENT_ARM_DISARM ('
                            f'{"arm" if request.data else "disarm"}); PX4 answers on '
                            f'{self.names["ack"]}')
        self.get_logger().info(f'~/arm: {response.message}')
        return response

    # ---------------------------------------------------------------- diagnostics
    def diagnostic_tasks(self, window):
        """Report the vehicle: who flies it, and why the guidance does not when it does not."""
        return [vehicle_task(self.status, self.odom_ns, self._now_ns(), self._fresh(),
                             self.engaged, self.counts, self.clock_offset, self.pose_frame,
                             self.values.node.command_timeout_s)]


def vehicle_task(status, odom_ns, now_ns, fresh, engaged, counts, clock_offset, pose_frame,
                 command_timeout_s):
    """
    Return the bridge's ``vehicle`` task: OK while it forwards, WARN when it holds, ERROR blind.

    ERROR without odometry for :data:`ODOMETRY_STALE_S` or without any ``vehicle_status``; WARN
    while PX4 is disarmed or not in offboard, or no command is fresh; OK while the guidance's
    commands go to PX4.
    """
    values = {'armed': str(bool(status and status[0])).lower(),
              'nav_state': (px4.NAVIGATION_STATES.get(status[1], str(status[1])) if status
                            else ''),
              'engaged': str(engaged).lower(),
              'pose_frame': px4.POSE_FRAMES.get(pose_frame, ''),
              'clock_offset_ms': f'{clock_offset.offset_ns * 1e-6:.3f}',
              **{k: str(v) for k, v in counts.items()}}
    age = math.inf if odom_ns is None else (now_ns - odom_ns) * 1e-9
    if status is None:
        return diagnostics.Task('vehicle', diagnostics.ERROR, 'no vehicle_status from PX4',
                                values)
    if age > ODOMETRY_STALE_S:
        return diagnostics.Task('vehicle', diagnostics.ERROR, 'no fresh vehicle_odometry '
                                f'(newest {age:.2f} s old)', values)
    if not status[0] or not engaged:
        why = ('disarmed' if not status[0] else
               f'not in offboard ({values["nav_state"]})')
        return diagnostics.Task('vehicle', diagnostics.WARN, f'holding: PX4 is {why}', values)
    if not fresh:
        return diagnostics.Task('vehicle', diagnostics.WARN, 'holding: no cmd_vel younger than '
                                f'{command_timeout_s:g} s', values)
    return diagnostics.Task('vehicle', diagnostics.OK, "forwarding the guidance's commands",
                            values)


def main(args=None):
    """Entry point of ``px4_bridge_node``."""
    try:
        px4_messages()
    except ImportError as exc:
        print(f'px4_bridge_node: {MISSING} ({exc})', file=sys.stderr, flush=True)
        return 2
    return run_node(Px4BridgeNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
