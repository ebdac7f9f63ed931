"""
The topic interface of the system, in one table used by the nodes, the recorder and the tests.

Topic names are relative (so a namespace applies), except ``/clock``.
"""

from collections import namedtuple

Topic = namedtuple('Topic', 'name type_name publisher subscribers')

PLANT = 'plant_simulator'
OBSTACLES = 'obstacle_publisher'
GUIDANCE = 'guidance'
CONTROLLER = 'velocity_controller'
NODES = (PLANT, OBSTACLES, GUIDANCE, CONTROLLER)

TOPICS = (
    Topic('odom', 'nav_msgs/msg/Odometry', PLANT, (GUIDANCE, CONTROLLER)),
    Topic('obstacles/states', 'sensor_msgs/msg/MultiDOFJointState', OBSTACLES, (GUIDANCE,)),
    Topic('obstacles/odom', 'nav_msgs/msg/Odometry', OBSTACLES, ()),
    Topic('obstacles/markers', 'visualization_msgs/msg/MarkerArray', OBSTACLES, (GUIDANCE,)),
    Topic('cmd_vel', 'geometry_msgs/msg/TwistStamped', GUIDANCE, (CONTROLLER,)),
    Topic('cmd_accel', 'geometry_msgs/msg/AccelStamped', GUIDANCE, (CONTROLLER,)),
    Topic('target_vel', 'geometry_msgs/msg/TwistStamped', GUIDANCE, ()),
    Topic('guidance/status', 'diagnostic_msgs/msg/DiagnosticArray', GUIDANCE, ()),
    Topic('vehicle/markers', 'visualization_msgs/msg/MarkerArray', GUIDANCE, ()),
    Topic('wrench', 'geometry_msgs/msg/WrenchStamped', CONTROLLER, (PLANT,)),
    Topic('controller/status', 'diagnostic_msgs/msg/DiagnosticArray', CONTROLLER, ()),
    Topic('disturbance', 'geometry_msgs/msg/WrenchStamped', PLANT, ()),
    Topic('/clock', 'rosgraph_msgs/msg/Clock', PLANT, (OBSTACLES,)),
)
TOPIC_TYPES = {t.name: t.type_name for t in TOPICS}
