"""
The orchestrator's waypoints: a list of goals, flown one after another through ``goal_pose``.

:class:`WaypointFeeder` lives on the recorder's node. It publishes the current waypoint as a
geometry_msgs/PoseStamped in the world frame, as RViz's "2D Goal Pose" and mission scripts do,
and moves on to the next one once the recorded odometry is within the tolerance of the current
one; it republishes the current one every :data:`REPEAT_S` (steady clock), so that a guidance
that matched late, or a lost best-effort sample, still gets it. The plant's target is the last
waypoint: reaching it ends the run.
"""

import numpy as np
from rclpy.clock import Clock, ClockType

from avo_ismc.ros.wire import cdr, conversions, interface
from avo_ismc.ros.wire.qos import qos_profile

REPEAT_S = 0.5


class WaypointFeeder:
    """Publish ``waypoints`` on ``goal_pose`` in turn; see the module docstring."""

    def __init__(self, node, waypoints, tolerance_m, world_frame='world'):
        from geometry_msgs.msg import PoseStamped
        self.node, self.waypoints = node, [np.asarray(w, dtype=float) for w in waypoints]
        self.tolerance, self.world = tolerance_m, world_frame
        self.index = 0
        self.stamp_ns = 0
        self._msg = PoseStamped
        spec = interface.topic('goal_pose')
        self.pub = node.create_publisher(PoseStamped, spec.name, qos_profile(spec.qos))
        self._timer = node.create_timer(REPEAT_S, self.publish,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def publish(self):
        """Publish the current waypoint, stamped with the newest odometry's stamp."""
        msg = self._msg()
        msg.header.stamp = conversions.ns_to_stamp(self.stamp_ns)
        msg.header.frame_id = self.world
        x, y, z = (float(c) for c in self.waypoints[self.index])
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
        msg.pose.orientation.w = 1.0
        self.pub.publish(msg)

    def on_odom(self, t_ns, data):
        """Take one recorded odometry (CDR): move on once the current waypoint is reached."""
        self.stamp_ns = max(self.stamp_ns, t_ns)
        if self.index + 1 >= len(self.waypoints):
            return              # the last one: the plant ends the run there
        r = cdr.read_odometry(data)[4][0:3]
        if np.linalg.norm(r - self.waypoints[self.index]) <= self.tolerance:
            self.index += 1
            self.node.get_logger().info(
                f'waypoint {self.index} of {len(self.waypoints)} reached; next '
                f'{self.waypoints[self.index].tolist()}')
            self.publish()
