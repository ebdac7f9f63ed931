"""
Autopilot stand-ins for the tests: the package's plant behind PX4's or MAVROS's topics.

``python test/autopilot_standin.py px4 [--offset-us N] [--yaw-deg Y] [--body-velocity]`` (in a
workspace that has px4_msgs) flies the paper's vehicle, with the paper's disturbance, as PX4
would present it through its uXRCE-DDS bridge:

* ``/fmu/out/vehicle_odometry`` at 100 Hz, best effort and transient-local as the bridge's
  writers are: NED, the attitude of a constant heading ``--yaw-deg`` (body FRD to NED), the
  velocity in NED or (``--body-velocity``) in body FRD; ``timestamp`` and ``timestamp_sample``
  in microseconds of its own clock, which runs ``--offset-us`` behind the node's (its boot);
* ``/fmu/out/vehicle_status`` at 5 Hz: disarmed and in position mode at first;
* ``/fmu/in/offboard_control_mode``, ``/fmu/in/trajectory_setpoint``, ``/fmu/in/vehicle_command``
  taken as PX4 takes them: the switch to offboard (DO_SET_MODE, custom main mode 6) is accepted
  only while the offboard stream comes at more than 2 Hz, and PX4 leaves offboard (for
  AUTO_LOITER) once it stops for 0.5 s; arming on COMPONENT_ARM_DISARM; each command answered on
  ``/fmu/out/vehicle_command_ack``.

``python test/autopilot_standin.py mavros [--yaw-deg Y]`` (no message package beyond the
wheels') presents the vehicle as MAVROS's ``local_position`` and ``setpoint_velocity`` plugins do
(mavlink/mavros, branch ros2, ``mavros/src/plugins/local_position.cpp`` and
``setpoint_velocity.cpp``):

* ``/mavros/local_position/odom`` at 100 Hz with SensorDataQoS: nav_msgs/Odometry in frame
  ``map`` (ENU), child ``base_link``, the orientation of the heading ``--yaw-deg`` (0 east,
  ENU's), the twist's linear velocity in ``base_link``; stamped with the node's clock;
* ``/mavros/setpoint_velocity/cmd_vel`` taken with SensorDataQoS: a TwistStamped whose linear
  velocity is ENU whatever its ``frame_id`` (the plugin ignores it; ``mav_frame`` LOCAL_NED);
  there is no feed-forward acceleration on that topic;
* ``~/engage`` (std_srvs/Trigger) stands for MAVROS's ``/mavros/set_mode`` and
  ``/mavros/cmd/arming`` (mavros_msgs, not in the wheels): until it is called the autopilot
  holds, whatever setpoints come, as a vehicle not yet armed in offboard (GUIDED) does.

Either way the autopilot's velocity loop is the package's integral sliding mode law on the
setpoint (the vehicle is fully actuated), holding zero velocity while no fresh setpoint comes
(0.5 s). The plant is :func:`avo_ismc.core.dynamics.plant_step`.

When it first flies it announces ``plant/status`` running, so that the obstacle publisher
(``start_with_plant``) starts the scene with the vehicle. Each line it prints on stdout is a JSON
event: ``mode`` (PX4: every change of arming or nav state, with the run's time), ``started``,
``arrived`` (within the tolerance of the paper's target), and every second ``state`` (the least
clearance so far to the obstacles of ``obstacles/cloud``, each moved to now).
"""

import argparse
import json
import math
import os
import sys

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from avo_ismc.core.dynamics import Disturbance, PlantState, plant_step  # noqa: E402
from avo_ismc.core.method import get_method  # noqa: E402
from avo_ismc.core.scenario import load_scenario  # noqa: E402
from avo_ismc.ros.wire import conversions, obstacle_cloud, px4  # noqa: E402

STEP_S = 0.01
#: a setpoint older than this is none (the stand-in's COM_OF_LOSS_T); the offboard stream too
SETPOINT_LOSS_S = 0.5


def _qos(reliable, transient):
    return QoSProfile(reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                                  else DurabilityPolicy.VOLATILE),
                      history=HistoryPolicy.KEEP_LAST, depth=1 if not reliable else 10)


class StandIn(Node):
    """The vehicle, its velocity loop and the referee; a face gives the autopilot's topics."""

    def __init__(self, name, yaw_deg):
        super().__init__(name)
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import PointCloud2
        self.scenario = load_scenario()
        p = self.scenario.params
        (vehicle,) = self.scenario.vehicles
        self.state = PlantState(0.0, np.array([vehicle.start_position_m]), np.zeros((1, 3)))
        self.target = np.array(vehicle.target_position_m)
        self.disturbance = Disturbance(p.disturbance)
        method = get_method('ismc')
        self.controller = method.controller(p.vehicle, p.controller, p.disturbance.d_max_n,
                                            p.guidance.delta_s)
        self.yaw = math.radians(yaw_deg)
        self.setpoint = None                           # (reception ns, v_enu, a_enu)
        self.started_ns = None                         # flying, first
        self.flight_s = 0.0                            # plant time since then
        self.origin_ns, self.k = None, 0               # the first step's time, steps taken
        self.arrived = False
        self.clearance = math.inf
        self.cloud = None                              # (stamp ns, position, velocity, radius)
        self.create_subscription(PointCloud2, '/obstacles/cloud', self._on_cloud,
                                 _qos(False, False))
        self.plant_status = self.create_publisher(DiagnosticArray, '/plant/status',
                                                  _qos(True, True))
        self.create_timer(STEP_S, self._step)
        self.create_timer(1.0, lambda: self._event('state', clearance_m=self.clearance,
                                                   position=self.state.r[0].tolist()))

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def _event(self, kind, **values):
        t = (self._now_ns() - self.started_ns) * 1e-9 if self.started_ns else None
        print(json.dumps({'event': kind, 't_s': t, **values}), flush=True)

    def _on_cloud(self, msg):
        if msg.width:
            fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
            _ids, pos, vel, radius = obstacle_cloud.unpack(
                fields, msg.height, msg.width, msg.point_step, msg.row_step, bytes(msg.data),
                msg.is_bigendian)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self.cloud = (stamp, pos, vel, radius)

    def _fresh_setpoint(self):
        return (self.setpoint is not None
                and self._now_ns() - self.setpoint[0] <= SETPOINT_LOSS_S * 1e9)

    def flying(self):
        """Return whether the autopilot follows the setpoint (a face adds its modes)."""
        return self._fresh_setpoint()

    def before_step(self):
        """Run a face's mode logic, each step."""

    def publish_odometry(self):
        """Publish a face's odometry, each step."""
        raise NotImplementedError

    def _step(self):
        """
        Integrate every step of STEP_S up to now, then publish the odometry once.

        A late timer does not slow the vehicle down, as it does not the package's plant node.
        """
        now = self._now_ns()
        if self.origin_ns is None:
            self.origin_ns = now
        due = (now - self.origin_ns) // int(STEP_S * 1e9) + 1 - self.k
        self.before_step()
        flying = self.flying()
        if flying and self.started_ns is None:
            self.started_ns = now
            self.plant_status.publish(conversions.plant_status(now, False, 'running', 0))
            self._event('started')
        v_bar, v_bar_dot = ((self.setpoint[1], self.setpoint[2]) if flying
                            else (np.zeros(3), np.zeros(3)))
        for _ in range(max(0, due)):        # the autopilot's inner loop, each physics step
            u = self.controller.force(self.state.v[0], v_bar, v_bar_dot).u
            d = self.disturbance(self.flight_s) if self.started_ns else np.zeros(3)
            state = plant_step(self.state, u[None], np.asarray(d)[None], STEP_S,
                               self.scenario.params.vehicle)
            self.state = PlantState(self.state.t + STEP_S, state.r, state.v)
            self.k += 1
            if self.started_ns:
                self.flight_s += STEP_S
        self._judge()
        self.publish_odometry()

    def _judge(self):
        r = self.state.r[0]
        if self.cloud is not None and self.started_ns is not None:
            stamp, pos, vel, radius = self.cloud
            ahead = max(0.0, (self._now_ns() - stamp) * 1e-9)
            rho = self.scenario.params.vehicle.radius_m + radius
            gap = np.linalg.norm(pos + vel * ahead - r, axis=1) - rho
            self.clearance = min(self.clearance, float(gap.min()))
        tol = self.scenario.params.simulation.target_tolerance_m
        if not self.arrived and self.started_ns and np.linalg.norm(r - self.target) <= tol:
            self.arrived = True
            self._event('arrived', clearance_m=self.clearance)


class Px4StandIn(StandIn):
    """PX4 behind its uXRCE-DDS bridge; see the module docstring."""

    def __init__(self, offset_us, yaw_deg, body_velocity):
        super().__init__('px4_standin', yaw_deg)
        from px4_msgs.msg import (OffboardControlMode, TrajectorySetpoint, VehicleCommand,
                                  VehicleCommandAck, VehicleOdometry, VehicleStatus)
        self.classes = dict(odometry=VehicleOdometry, status=VehicleStatus,
                            ack=VehicleCommandAck)
        self.offset_us = int(offset_us)
        self.body_velocity = body_velocity
        self.armed, self.nav_state = False, 2          # disarmed, POSCTL
        self.offboard_ns = []                          # receptions of the offboard stream
        best_effort_out = _qos(False, True)            # the bridge's writers
        self.pub = {'odometry': self.create_publisher(VehicleOdometry,
                                                      '/fmu/out/vehicle_odometry',
                                                      best_effort_out),
                    'status': self.create_publisher(
                        VehicleStatus, f'/fmu/out/vehicle_status_v{VehicleStatus.MESSAGE_VERSION}'
                        if VehicleStatus.MESSAGE_VERSION else '/fmu/out/vehicle_status',
                        best_effort_out),
                    'ack': self.create_publisher(VehicleCommandAck,
                                                 f'/fmu/out/vehicle_command_ack_v'
                                                 f'{VehicleCommandAck.MESSAGE_VERSION}',
                                                 best_effort_out)}
        readers = _qos(False, False)                   # the bridge's readers
        self.create_subscription(OffboardControlMode, '/fmu/in/offboard_control_mode',
                                 self._on_offboard, readers)
        self.create_subscription(TrajectorySetpoint, '/fmu/in/trajectory_setpoint',
                                 self._on_setpoint, readers)
        self.create_subscription(VehicleCommand, '/fmu/in/vehicle_command', self._on_command,
                                 readers)
        self.create_timer(0.2, self._publish_status)

    def _px4_us(self):
        return self._now_ns() // 1000 - self.offset_us

    def _on_offboard(self, msg):
        if msg.velocity:
            self.offboard_ns.append(self._now_ns())
            self.offboard_ns = self.offboard_ns[-20:]

    def _streaming(self):
        now = self._now_ns()
        recent = [t for t in self.offboard_ns if now - t <= 1e9]
        return len(recent) > 2 and now - recent[-1] <= SETPOINT_LOSS_S * 1e9

    def _on_setpoint(self, msg):
        if all(math.isnan(x) for x in msg.position):     # velocity control
            self.setpoint = (self._now_ns(), px4.NED_ENU @ np.asarray(msg.velocity, float),
                             px4.NED_ENU @ np.nan_to_num(np.asarray(msg.acceleration, float)))

    def _on_command(self, msg):
        result = 3                                       # unsupported
        if msg.command == px4.VEHICLE_CMD_DO_SET_MODE and msg.param2 == 6.0:
            result = 0 if self._streaming() else 1       # accepted, or temporarily rejected
            if result == 0:
                self._set(self.armed, px4.NAVIGATION_STATE_OFFBOARD)
        elif msg.command == px4.VEHICLE_CMD_COMPONENT_ARM_DISARM:
            result = 0
            self._set(msg.param1 > 0.5, self.nav_state)
        ack = self.classes['ack'](timestamp=self._px4_us(), command=int(msg.command),
                                  result=result, from_external=True)
        self.pub['ack'].publish(ack)

    def _set(self, armed, nav_state):
        if (armed, nav_state) != (self.armed, self.nav_state):
            self.armed, self.nav_state = armed, nav_state
            self._event('mode', armed=armed,
                        nav_state=px4.NAVIGATION_STATES.get(nav_state, nav_state))
            self._publish_status()

    def flying(self):
        """Return whether it is armed, in offboard, with a fresh setpoint."""
        return (self.armed and self.nav_state == px4.NAVIGATION_STATE_OFFBOARD
                and self._fresh_setpoint())

    def before_step(self):
        """Leave offboard (for AUTO_LOITER) once its stream has stopped."""
        if self.nav_state == px4.NAVIGATION_STATE_OFFBOARD and not self._streaming():
            self._set(self.armed, 4)

    def publish_odometry(self):
        """Publish a VehicleOdometry: NED, the velocity in NED or body FRD, in microseconds."""
        msg = self.classes['odometry']()
        now_us = self._px4_us()
        msg.timestamp, msg.timestamp_sample = now_us, now_us - 500
        msg.pose_frame = px4.POSE_FRAME_NED
        msg.position = (px4.NED_ENU @ self.state.r[0]).astype(np.float32)
        half = 0.5 * self.yaw                            # a heading about NED's down axis
        msg.q = np.array([math.cos(half), 0.0, 0.0, math.sin(half)], dtype=np.float32)
        v_ned = px4.NED_ENU @ self.state.v[0]
        if self.body_velocity:
            msg.velocity_frame = px4.VELOCITY_FRAME_BODY_FRD
            msg.velocity = (px4.matrix_of(msg.q).T @ v_ned).astype(np.float32)
        else:
            msg.velocity_frame = px4.VELOCITY_FRAME_NED
            msg.velocity = v_ned.astype(np.float32)
        self.pub['odometry'].publish(msg)

    def _publish_status(self):
        msg = self.classes['status'](timestamp=self._px4_us(), nav_state=self.nav_state,
                                     arming_state=px4.ARMING_STATE_ARMED if self.armed else 1)
        self.pub['status'].publish(msg)


class MavrosStandIn(StandIn):
    """MAVROS's local_position and setpoint_velocity plugins; see the module docstring."""

    def __init__(self, yaw_deg):
        super().__init__('mavros_standin', yaw_deg)
        from geometry_msgs.msg import TwistStamped
        from nav_msgs.msg import Odometry
        self.odometry_cls = Odometry
        self.odom_pub = self.create_publisher(Odometry, '/mavros/local_position/odom',
                                              qos_profile_sensor_data)
        self.frames = set()                            # the frame_ids of the setpoints
        self.create_subscription(TwistStamped, '/mavros/setpoint_velocity/cmd_vel',
                                 self._on_cmd_vel, qos_profile_sensor_data)
        from std_srvs.srv import Trigger
        self.engaged = False
        self.create_service(Trigger, '~/engage', self._on_engage)

    def _on_engage(self, _request, response):
        if not self.engaged:
            self.engaged = True
            self._event('mode', armed=True, nav_state='OFFBOARD')
        response.success = True
        return response

    def flying(self):
        """Return whether it is engaged, with a fresh setpoint."""
        return self.engaged and self._fresh_setpoint()

    def _on_cmd_vel(self, msg):
        v = msg.twist.linear
        self.setpoint = (self._now_ns(), np.array([v.x, v.y, v.z]), np.zeros(3))
        if msg.header.frame_id not in self.frames:
            self.frames.add(msg.header.frame_id)
            self._event('setpoint_frame', frame_id=msg.header.frame_id)

    def publish_odometry(self):
        """Publish a nav_msgs/Odometry in map (ENU), the twist in base_link, the node's clock."""
        msg = self.odometry_cls()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id, msg.child_frame_id = 'map', 'base_link'
        r, v = self.state.r[0], self.state.v[0]
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = map(
            float, r)
        msg.pose.pose.orientation.z = math.sin(0.5 * self.yaw)
        msg.pose.pose.orientation.w = math.cos(0.5 * self.yaw)
        c, s = math.cos(self.yaw), math.sin(self.yaw)   # base_link's axes: the heading's
        v_body = (c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])
        lin = msg.twist.twist.linear
        lin.x, lin.y, lin.z = map(float, v_body)
        self.odom_pub.publish(msg)


def main(argv=None):
    """Run a stand-in until SIGINT."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('autopilot', choices=('px4', 'mavros'))
    parser.add_argument('--offset-us', type=int, default=1_797_000_000_000_000,
                        help="px4: how far PX4's clock runs behind the node's")
    parser.add_argument('--yaw-deg', type=float, default=30.0,
                        help="the vehicle's constant heading, in the autopilot's world frame")
    parser.add_argument('--body-velocity', action='store_true',
                        help='px4: the odometry velocity in body FRD, not NED')
    args = parser.parse_args(argv)
    rclpy.init()
    node = (Px4StandIn(args.offset_us, args.yaw_deg, args.body_velocity)
            if args.autopilot == 'px4' else MavrosStandIn(args.yaw_deg))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
