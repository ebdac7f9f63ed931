"""
Typed message builders for the tests: the objects that the package's CDR writers stand for.

The nodes publish CDR bytes (:mod:`avo_ismc.ros.wire.cdr`, through the ``*_cdr`` builders of
:mod:`avo_ismc.ros.wire.conversions`). These build the same messages as rclpy objects, field
by field, for the tests that publish through an ordinary typed publisher or compare with what
rclpy serialises.
"""

from geometry_msgs.msg import AccelStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2, PointField

from avo_ismc.ros.wire import obstacle_cloud as cloud_layout
from avo_ismc.ros.wire.conversions import BODY_FRAME, ns_to_stamp, vector3, WORLD_FRAME


def _stamped(msg, t_ns, frame_id):
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    return msg


def odometry(t_ns, r, v, frame_id=WORLD_FRAME, child_frame_id=BODY_FRAME) -> Odometry:
    """Build position and velocity as nav_msgs/Odometry (identity orientation)."""
    msg = _stamped(Odometry(), t_ns, frame_id)
    msg.child_frame_id = child_frame_id
    p = msg.pose.pose.position
    p.x, p.y, p.z = float(r[0]), float(r[1]), float(r[2])
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear = vector3(v)
    return msg


def twist_stamped(t_ns, v, frame_id=WORLD_FRAME) -> TwistStamped:
    """Build a geometry_msgs/TwistStamped of a linear velocity."""
    msg = _stamped(TwistStamped(), t_ns, frame_id)
    msg.twist.linear = vector3(v)
    return msg


def accel_stamped(t_ns, a, frame_id=WORLD_FRAME) -> AccelStamped:
    """Build a geometry_msgs/AccelStamped of a linear acceleration."""
    msg = _stamped(AccelStamped(), t_ns, frame_id)
    msg.accel.linear = vector3(a)
    return msg


def wrench_stamped(t_ns, force, frame_id=WORLD_FRAME) -> WrenchStamped:
    """Build a geometry_msgs/WrenchStamped of a force (zero torque)."""
    msg = _stamped(WrenchStamped(), t_ns, frame_id)
    msg.wrench.force = vector3(force)
    return msg


def obstacle_cloud(t_ns, ids, positions, velocities, radii, frame_id=WORLD_FRAME) -> PointCloud2:
    """Build the package's obstacle cloud (:mod:`avo_ismc.ros.wire.obstacle_cloud`)."""
    data = cloud_layout.pack(ids, positions, velocities, radii)
    msg = _stamped(PointCloud2(), t_ns, frame_id)
    msg.height, msg.width = 1, len(data) // cloud_layout.POINT_STEP
    msg.fields = [PointField(name=name, offset=offset, datatype=datatype, count=1)
                  for name, offset, datatype in cloud_layout.LAYOUT]
    msg.is_bigendian = False
    msg.point_step = cloud_layout.POINT_STEP
    msg.row_step = len(data)
    msg.data = data
    msg.is_dense = True
    return msg
