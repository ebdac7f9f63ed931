"""
``obstacle_publisher_node``: the scenario's moving spherical obstacles.

Loads the obstacles of ``scenario_file`` (default: the installed paper scenario) and publishes,
for each update time t:

* ``obstacles/cloud``: one sensor_msgs/PointCloud2 with a point per obstacle, in the scenario's
  order: position, (piecewise-constant) velocity, radius, and the obstacle's index as ``id``
  (:mod:`avo_ismc.ros.wire.obstacle_cloud`). This is what the guidance uses; one message per
  update, packed with numpy, however many obstacles (an empty cloud when there are none);
* ``obstacles/names`` (latched, once): the name of each id;
* ``obstacles/markers``: a visualization_msgs/MarkerArray with a sphere per obstacle (``ns``
  "obstacles", ``id`` = index, ``text`` = obstacle name, scale = its diameter), at the first
  update and then once per ``markers_period_s`` of stamps (1 s). A scenario without obstacles
  gets a single DELETEALL marker. It also gives the radii to a guidance that reads
  ``obstacles/states`` or ``obstacles/odom``;
* ``obstacles/odom``: one nav_msgs/Odometry per obstacle (``child_frame_id`` = its name), once
  per ``odometry_period_s`` of stamps (1 s; 0: never), for tools that display or consume
  Odometry. They are spread over the period (obstacle i of n at ``i P / n``), never sent in one
  burst, and at most ``odometry_max_rate_hz`` (100) go out per second in all: at 1,000
  obstacles each one's period is 10 s;
* ``obstacles/states``: one sensor_msgs/MultiDOFJointState with every obstacle (``joint_names``
  the names), once per ``states_period_s`` (0, the default: never), for consumers of that type.

Markers, odometry and states go out before the cloud of the same update. The decimation is by
stamp (:func:`avo_ismc.core.timebase.due`), so the recorder knows which stamps carry them.

Everything is in ``world_frame``. A ``/clock`` that goes back in time is rejected, counted
(``/diagnostics``) and warned about.

**lockstep**: an update for every new time on ``/clock``; with ``lookahead_steps`` = L > 0 also
for the next L steps (``dt_s`` apart), ahead of the clock: the obstacles do not depend on the
vehicle, so the guidance has them by the time the plant's odometry comes, one message fewer on
the critical path of a step (the orchestrator sets L = 1; a bag then ends with L clouds past the
final state). **realtime**: a timer at ``rate_hz``, stamped with the node's clock; the
scenario's time 0 is the first update, or with ``start_with_plant`` the start stamp of the
plant's ``plant/status`` (the obstacles hold their initial state until then), so that the
vehicle and the obstacles start together. The achieved rate and the missed periods go to
``/diagnostics``.
"""

import numpy as np

from avo_ismc.core.scenario import load_scenario, ScenarioError
from avo_ismc.core.timebase import due, due_phased, dt_to_ns, ns_to_s
from avo_ismc.ros.inputs.deadlines import DeadlineMonitor
from avo_ismc.ros.nodes.common import AvoNode, ConfigError, run_node
from avo_ismc.ros.wire import conversions, interface
from avo_ismc.ros.wire.cdr_template import CdrTemplate, sentinel_position, sentinel_stamp
from avo_ismc.ros.wire.node_config import OBSTACLES, per_obstacle_period_s
from avo_ismc.ros.wire.qos import open_profile
from avo_ismc.ros.wire.validation import check_clock, check_plant_status
from visualization_msgs.msg import MarkerArray


class ObstaclePublisherNode(AvoNode):
    """The obstacle publisher; see the module docstring."""

    NODE_NAME = OBSTACLES

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        node = self.values.node
        try:
            scenario = load_scenario(node.scenario_file or None)
        except ScenarioError as exc:
            raise ConfigError(f"parameter 'scenario_file': {exc}") from None
        self.field = scenario.obstacle_field()
        self.cloud_ids = np.arange(len(self.field), dtype=np.uint32)
        self.dt_ns = dt_to_ns(self.values.simulation.dt_s)
        self.last_t_ns = -1
        self._sent_ns = {'markers': None, 'odometry': None, 'states': None}   # the last of each
        self._t0_ns = None      # realtime: scenario time 0 is the first update
        self._marker_array = None
        self.cloud_pub = self.publisher('obstacle_cloud')
        self.states_pub = self.publisher('obstacle_states')
        self.odom_pub = self.publisher('obstacle_odom')
        self.marker_pub = self.publisher('obstacle_markers')
        self.publisher('obstacle_names').publish(conversions.obstacle_names(0, self.field.ids))
        self.deadlines = None
        if self.mode == 'lockstep':
            # exact with the package's own /clock (reliable, transient-local); a second,
            # best-effort subscription matches ros2 bag play --clock and simulators, and takes
            # /clock only while no publisher matches the first (so nothing counts twice)
            exact = self.subscribe('clock', lambda m: (check_clock(m),), self._on_clock)
            self.subscribe('clock', lambda m: (check_clock(m),), self._on_clock,
                           qos=open_profile(interface.topic('clock').qos), entity_id='external',
                           gate=lambda: exact.get_publisher_count() == 0)
            self.watch_lockstep(lambda: self.last_t_ns, '/clock')
        else:
            self.deadlines = DeadlineMonitor(1.0 / node.rate_hz)
            if node.start_with_plant:
                self.subscribe('plant_status', check_plant_status, self._on_plant_status,
                               raw=False)
            self._timer = self.create_timer(1.0 / node.rate_hz, self._tick)
        self.parameter_set.on_update()
        self.get_logger().info(f'{len(self.field)} obstacles from '
                               f'{node.scenario_file or "paper scenario"}, {self.mode}')

    def diagnostic_tasks(self, window):
        """Report the deadlines (realtime), besides the inputs."""
        return self.deadline_tasks(window)

    def _on_plant_status(self, t_ns, running, _finished):
        if running and self._t0_ns is None:
            self._t0_ns = t_ns

    def _on_clock(self, t_ns):
        for k in range(self.values.node.lookahead_steps + 1):
            stamp = t_ns + k * self.dt_ns
            if stamp > self.last_t_ns:
                self.publish_at(stamp)

    def _tick(self):
        now_ns = self.get_clock().now().nanoseconds
        if self._t0_ns is None and not self.values.node.start_with_plant:
            self._t0_ns = now_ns
        self.publish_at(now_ns, scenario_t_ns=0 if self._t0_ns is None else now_ns - self._t0_ns)
        self.deadlines.output(now_ns)

    def _due(self, stream, t_ns, period_s):
        if due(t_ns, self._sent_ns[stream], dt_to_ns(period_s)):
            self._sent_ns[stream] = t_ns
            return True
        return False

    def _markers(self, t_ns, positions):
        """
        Return the MarkerArray at ``t_ns``, as CDR bytes when there are obstacles.

        The bytes are serialised once, then only stamped and moved in place
        (:mod:`avo_ismc.ros.wire.cdr_template`): rclpy takes 100 ms to serialise 1,000 markers, ten
        periods of this node.
        """
        if not len(positions):
            return MarkerArray(markers=[conversions.delete_all_marker(
                t_ns, frame_id=self.values.node.world_frame)])
        if self._marker_array is None:
            from rclpy.serialization import serialize_message
            sentinels = MarkerArray(markers=[
                conversions.sphere_marker(
                    sec * 1_000_000_000 + nanosec, ident, i, sentinel_position(i),
                    self.field.radius[i], frame_id=self.values.node.world_frame)
                for i, ident in enumerate(self.field.ids)
                for sec, nanosec in (sentinel_stamp(i),)])
            self._marker_array = CdrTemplate(serialize_message(sentinels), len(positions))
        return self._marker_array.fill(t_ns, positions)

    def publish_at(self, t_ns, scenario_t_ns=None):
        """Publish the obstacles at ``t_ns`` (scenario time, if other): see the docstring."""
        self.last_t_ns = t_ns
        node = self.values.node
        pos, vel = self.field.state(ns_to_s(t_ns if scenario_t_ns is None else scenario_t_ns))
        ids = self.field.ids
        if self._due('markers', t_ns, node.markers_period_s):
            self.marker_pub.publish(self._markers(t_ns, pos))
        period = per_obstacle_period_s(node.odometry_period_s, node.odometry_max_rate_hz,
                                       len(ids))
        due = due_phased(t_ns, self._sent_ns['odometry'], dt_to_ns(period), len(ids))
        self._sent_ns['odometry'] = t_ns
        for i in np.flatnonzero(due):       # a few per update: spread over the period
            self.odom_pub.publish(conversions.odometry_cdr(t_ns, pos[i], vel[i],
                                                           frame_id=node.world_frame,
                                                           child_frame_id=ids[i]))
        if self._due('states', t_ns, node.states_period_s):
            self.states_pub.publish(conversions.obstacle_states(t_ns, ids, pos, vel,
                                                                node.world_frame))
        self.cloud_pub.publish(conversions.obstacle_cloud_cdr(
            t_ns, self.cloud_ids, pos, vel, self.field.radius, frame_id=node.world_frame))


def main(args=None):
    """Entry point of ``obstacle_publisher_node``."""
    return run_node(ObstaclePublisherNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
