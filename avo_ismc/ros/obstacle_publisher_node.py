"""
``obstacle_publisher_node``: the scenario's moving spherical obstacles.

Loads the obstacles of ``scenario_file`` (default: the installed paper scenario) and publishes,
for each update time t:

* ``obstacles/states``: one sensor_msgs/MultiDOFJointState with every obstacle, in the
  scenario's order: ``joint_names`` the ids, ``transforms[i].translation`` the positions and
  ``twist[i].linear`` the (piecewise-constant) velocities. This is what the guidance uses; one
  message per update, however many obstacles (an empty one when there are none);
* ``obstacles/markers``: a visualization_msgs/MarkerArray with a sphere per obstacle (``ns``
  "obstacles", ``id`` = index, ``text`` = obstacle id, scale = its diameter), at the first update
  and then once per ``markers_period_s`` of stamps. It carries the radii. A scenario without
  obstacles gets a single DELETEALL marker;
* ``obstacles/odom``: one nav_msgs/Odometry per obstacle (``child_frame_id`` = its id), once per
  ``odometry_period_s`` of stamps (0: never), for tools that display or consume Odometry.

Markers and odometry go out before the states of the same update. The decimation is by stamp
(:func:`avo_ismc.core.timebase.due`), so the recorder knows which stamps carry them.

A ``/clock`` that goes back in time is rejected, counted (``/diagnostics``) and warned about.

**lockstep**: an update for every new time on ``/clock``. **realtime**: a timer at ``rate_hz``,
stamped with the node's clock; the scenario's time 0 is the first update.
"""

from avo_ismc.core.scenario import load_scenario, ScenarioError
from avo_ismc.core.timebase import due, dt_to_ns, ns_to_s
from avo_ismc.ros import conversions
from avo_ismc.ros.common import AvoNode, ConfigError, run_node
from avo_ismc.ros.node_config import OBSTACLES
from avo_ismc.ros.validation import check_clock
from visualization_msgs.msg import MarkerArray


class ObstaclePublisherNode(AvoNode):
    """The obstacle publisher; see the module docstring."""

    NODE_NAME = OBSTACLES

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        node = self.values['node']
        self.mode = node.mode
        try:
            scenario = load_scenario(node.scenario_file or None)
        except ScenarioError as exc:
            raise ConfigError(f"parameter 'scenario_file': {exc}") from None
        self.field = scenario.obstacle_field()
        self.last_t_ns = -1
        self._sent_ns = {'markers': None, 'odometry': None}    # stamps of the last of each
        self._t0_ns = None      # realtime: scenario time 0 is the first update
        self.states_pub = self.publisher('obstacle_states')
        self.odom_pub = self.publisher('obstacle_odom')
        self.marker_pub = self.publisher('obstacle_markers')
        if self.mode == 'lockstep':
            self.subscribe('clock', lambda m: (check_clock(m),), self._on_clock)
        else:
            self._timer = self.create_timer(1.0 / node.rate_hz, self._tick)
        self.parameter_set.on_update()
        self.get_logger().info(f'{len(self.field)} obstacles from '
                               f'{node.scenario_file or "paper scenario"}, {self.mode}')

    def _on_clock(self, t_ns):
        if t_ns > self.last_t_ns:
            self.publish_at(t_ns)

    def _tick(self):
        now_ns = self.get_clock().now().nanoseconds
        if self._t0_ns is None:
            self._t0_ns = now_ns
        self.publish_at(now_ns, scenario_t_ns=now_ns - self._t0_ns)

    def _due(self, stream, t_ns, period_s):
        if due(t_ns, self._sent_ns[stream], dt_to_ns(period_s)):
            self._sent_ns[stream] = t_ns
            return True
        return False

    def publish_at(self, t_ns, scenario_t_ns=None):
        """Publish the obstacles at ``t_ns`` (scenario time, if other): see the docstring."""
        self.last_t_ns = t_ns
        node = self.values['node']
        pos, vel = self.field.state(ns_to_s(t_ns if scenario_t_ns is None else scenario_t_ns))
        ids = self.field.ids
        if self._due('markers', t_ns, node.markers_period_s):
            self.marker_pub.publish(MarkerArray(markers=[
                conversions.sphere_marker(t_ns, ident, i, pos[i], self.field.radius[i])
                for i, ident in enumerate(ids)] or [conversions.delete_all_marker(t_ns)]))
        if self._due('odometry', t_ns, node.odometry_period_s):
            for i, ident in enumerate(ids):
                self.odom_pub.publish(conversions.odometry(t_ns, pos[i], vel[i],
                                                           child_frame_id=ident))
        self.states_pub.publish(conversions.obstacle_states(t_ns, ids, pos, vel))


def main(args=None):
    """Entry point of ``obstacle_publisher_node``."""
    return run_node(ObstaclePublisherNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
