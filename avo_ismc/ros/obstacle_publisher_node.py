"""
``obstacle_publisher_node``: the scenario's moving spherical obstacles.

Loads the obstacles of ``scenario_file`` (default: the installed paper scenario) and publishes,
for each update time t:

* ``obstacles/odom``: one nav_msgs/Odometry per obstacle, in the scenario's order, with
  ``child_frame_id`` = the obstacle's id, the position and the (piecewise-constant) velocity;
* ``obstacles/markers``: one visualization_msgs/MarkerArray with a sphere per obstacle
  (``ns`` "obstacles", ``id`` = index, ``text`` = obstacle id, scale = its diameter). It is
  published after the burst of odometry, so it closes the burst. A scenario without obstacles
  gets a single DELETEALL marker, whose stamp still closes the (empty) update.

**lockstep**: an update for every new time on ``/clock``. **realtime**: a timer at ``rate_hz``,
stamped with the node's clock; the scenario's time 0 is the first update.
"""

from rclpy.node import Node

from avo_ismc.core.scenario import ScenarioError, load_scenario
from avo_ismc.core.simulation import ns_to_s
from avo_ismc.ros import conversions as cv
from avo_ismc.ros.common import ConfigError, STREAM_QOS, declare, declare_mode, run_node
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMsg
from visualization_msgs.msg import MarkerArray


class ObstaclePublisherNode(Node):
    """The obstacle publisher; see the module docstring."""

    NODE_NAME = 'obstacle_publisher'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.mode = declare_mode(self)
        path = declare(self, 'scenario_file', '',
                       'scenario YAML with the obstacles ("" = the installed paper scenario)',
                       read_only=True)
        rate = declare(self, 'rate_hz', 100.0, 'realtime: update rate [Hz]', low=0.1,
                       high=1e4, read_only=True)
        try:
            scenario = load_scenario(path or None)
        except ScenarioError as exc:
            raise ConfigError(f"parameter 'scenario_file': {exc}") from None
        self.field = scenario.obstacle_field()
        self.last_t_ns = -1
        self._t0_ns = None      # realtime: scenario time 0 is the first update
        self.odom_pub = self.create_publisher(Odometry, 'obstacles/odom', STREAM_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, 'obstacles/markers', STREAM_QOS)
        if self.mode == 'lockstep':
            self.clock_sub = self.create_subscription(ClockMsg, '/clock', self._on_clock,
                                                      STREAM_QOS)
        else:
            self._timer = self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(f'{len(self.field)} obstacles from {path or "paper scenario"}, '
                               f'{self.mode}')

    def _on_clock(self, msg):
        t_ns = cv.stamp_to_ns(msg.clock)
        if t_ns > self.last_t_ns:
            self.publish_at(t_ns)

    def _tick(self):
        now_ns = self.get_clock().now().nanoseconds
        if self._t0_ns is None:
            self._t0_ns = now_ns
        self.publish_at(now_ns, scenario_t_ns=now_ns - self._t0_ns)

    def publish_at(self, t_ns, scenario_t_ns=None):
        """Publish every obstacle's state at ``t_ns`` (scenario time, if other), then markers."""
        self.last_t_ns = t_ns
        pos, vel = self.field.state(ns_to_s(t_ns if scenario_t_ns is None else scenario_t_ns))
        markers = MarkerArray()
        for i, ident in enumerate(self.field.ids):
            self.odom_pub.publish(cv.odometry(t_ns, pos[i], vel[i], child_frame_id=ident))
            markers.markers.append(cv.sphere_marker(t_ns, ident, i, pos[i],
                                                    self.field.radius[i]))
        if not markers.markers:
            # no obstacle: a DELETEALL marker still carries the stamp that closes the update
            markers.markers.append(cv.delete_all_marker(t_ns))
        self.marker_pub.publish(markers)


def main(args=None):
    """Entry point of ``obstacle_publisher_node``."""
    return run_node(ObstaclePublisherNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
