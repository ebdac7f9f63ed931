"""
``obstacle_publisher_node``: the scenario's moving spherical obstacles.

Loads the obstacles of ``scenario_file`` (default: the installed paper scenario) and publishes,
for each update time t:

* ``obstacles/states``: one sensor_msgs/MultiDOFJointState with every obstacle, in the
  scenario's order: ``joint_names`` the ids, ``transforms[i].translation`` the positions and
  ``twist[i].linear`` the (piecewise-constant) velocities. This is what the guidance uses; one
  message per update, however many obstacles (an empty one when there are none);
* ``obstacles/markers``: a visualization_msgs/MarkerArray with a sphere per obstacle (``ns``
  "obstacles", ``id`` = index, ``text`` = obstacle id, scale = its diameter), on the first update
  and then every ``markers_every_n`` updates. It carries the radii. A scenario without obstacles
  gets a single DELETEALL marker;
* ``obstacles/odom``: one nav_msgs/Odometry per obstacle (``child_frame_id`` = its id), every
  ``odometry_every_n`` updates (0: never), for tools that display or consume Odometry.

Markers and odometry go out before the states of the same update. Each message costs the
publisher about 0.1 ms in rclpy, so the default decimation (10) keeps the burst of 45 per-obstacle
messages out of every step.

A ``/clock`` that goes back in time is rejected, counted (``/diagnostics``) and warned about.

**lockstep**: an update for every new time on ``/clock``. **realtime**: a timer at ``rate_hz``,
stamped with the node's clock; the scenario's time 0 is the first update.
"""

from rclpy.node import Node

from avo_ismc.core.scenario import ScenarioError, load_scenario
from avo_ismc.core.simulation import ns_to_s
from avo_ismc.ros import conversions as cv
from avo_ismc.ros.common import (ConfigError, InputGuard, STREAM_QOS, declare, declare_mode,
                                 run_node, validate_updates)
from avo_ismc.ros.validation import check_clock
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import MultiDOFJointState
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
        self.markers_every_n = declare(self, 'markers_every_n', 10,
                                       'publish obstacles/markers every n updates', low=1,
                                       high=1_000_000)
        self.odometry_every_n = declare(self, 'odometry_every_n', 10,
                                        'publish obstacles/odom every n updates (0: never)',
                                        low=0, high=1_000_000)
        try:
            scenario = load_scenario(path or None)
        except ScenarioError as exc:
            raise ConfigError(f"parameter 'scenario_file': {exc}") from None
        self.field = scenario.obstacle_field()
        self.last_t_ns = -1
        self.updates = 0
        self._t0_ns = None      # realtime: scenario time 0 is the first update
        self.states_pub = self.create_publisher(MultiDOFJointState, 'obstacles/states',
                                                STREAM_QOS)
        self.odom_pub = self.create_publisher(Odometry, 'obstacles/odom', STREAM_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, 'obstacles/markers', STREAM_QOS)
        self.guard = InputGuard(self)
        validate_updates(self, attributes=('markers_every_n', 'odometry_every_n'))
        if self.mode == 'lockstep':
            self.clock_sub = self.create_subscription(
                ClockMsg, '/clock',
                self.guard.callback('/clock', lambda m: (check_clock(m),), self._on_clock),
                STREAM_QOS)
        else:
            self._timer = self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(f'{len(self.field)} obstacles from {path or "paper scenario"}, '
                               f'{self.mode}')

    def _on_clock(self, t_ns):
        if t_ns > self.last_t_ns:
            self.publish_at(t_ns)

    def _tick(self):
        now_ns = self.get_clock().now().nanoseconds
        if self._t0_ns is None:
            self._t0_ns = now_ns
        self.publish_at(now_ns, scenario_t_ns=now_ns - self._t0_ns)

    def publish_at(self, t_ns, scenario_t_ns=None):
        """Publish the obstacles at ``t_ns`` (scenario time, if other): see the docstring."""
        self.last_t_ns = t_ns
        pos, vel = self.field.state(ns_to_s(t_ns if scenario_t_ns is None else scenario_t_ns))
        ids = self.field.ids
        if self.updates % self.markers_every_n == 0:
            markers = MarkerArray(markers=[
                cv.sphere_marker(t_ns, ident, i, pos[i], self.field.radius[i])
                for i, ident in enumerate(ids)] or [cv.delete_all_marker(t_ns)])
            self.marker_pub.publish(markers)
        if self.odometry_every_n and self.updates % self.odometry_every_n == 0:
            for i, ident in enumerate(ids):
                self.odom_pub.publish(cv.odometry(t_ns, pos[i], vel[i], child_frame_id=ident))
        self.states_pub.publish(cv.obstacle_states(t_ns, ids, pos, vel))
        self.updates += 1


def main(args=None):
    """Entry point of ``obstacle_publisher_node``."""
    return run_node(ObstaclePublisherNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
