"""
``guidance_node``: 3-D AVO guidance (12) and the velocity reference filter (8).

Subscribes to ``odom`` (the vehicle), ``obstacles/odom`` and ``obstacles/markers`` (the obstacle
states and radii). Publishes, stamped with the time of the state they were computed from:

* ``cmd_vel`` (TwistStamped): the command vbar. With ``method: avo`` (the baseline, no filter)
  it is vcheck itself;
* ``cmd_accel`` (AccelStamped): dvbar/dt, the controller's feed-forward (zero for ``avo``);
* ``target_vel`` (TwistStamped): vcheck, the AVO decision;
* ``guidance/status`` (diagnostic_msgs/DiagnosticArray): whether the decision was admissible,
  its predicted clearance if not, and the figures an analysis needs (method, v_max, rho_A);
* ``vehicle/markers`` (MarkerArray): the vehicle's sphere, arrows for v and vcheck, the target.

**lockstep**: one decision per stamp, once the vehicle's ``odom`` and the state of every
obstacle of that stamp's ``obstacles/markers`` have arrived; the filter then advances by
``dt_s``. **realtime**: a timer at ``rate_hz`` decides from the latest data and advances the
filter by the measured time since the last decision.

The first odometry initialises the filter, vbar(0) = v(0) (Assumption 2).
"""

import math

import numpy as np
from rclpy.node import Node

from avo_ismc.core.dynamics import VelocityFilter
from avo_ismc.core.guidance import AvoGuidance
from avo_ismc.core.params import GuidanceParams, MINIMIZERS
from avo_ismc.core.simulation import METHODS, dt_to_ns, ns_to_s
from avo_ismc.ros import conversions as cv
from avo_ismc.ros.common import ConfigError, STREAM_QOS, declare, declare_mode, run_node
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, TwistStamped
from nav_msgs.msg import Odometry
from visualization_msgs.msg import MarkerArray


def declare_guidance_params(node) -> GuidanceParams:
    """Declare the :class:`GuidanceParams` fields as ROS parameters and build them."""
    d = GuidanceParams()
    values = dict(
        v_max_mps=declare(node, 'v_max_mps', d.v_max_mps, 'speed bound [m/s]', low=1e-6,
                          high=1e3),
        delta_s=declare(node, 'delta_s', d.delta_s, 'filter time constant [s]', low=1e-6,
                        high=1e3),
        tau_s=declare(node, 'tau_s', d.tau_s, 'AVO time horizon [s]', low=1e-6, high=1e4),
        minimizer=declare(node, 'minimizer', d.minimizer, 'uniform (paper) or refined',
                          choices=MINIMIZERS),
        n_samples=declare(node, 'n_samples', d.n_samples, 'uniform samples per decision',
                          low=1, high=1_000_000),
        refine_rounds=declare(node, 'refine_rounds', d.refine_rounds,
                              'refinement rounds (refined)', low=0, high=100),
        refine_samples=declare(node, 'refine_samples', d.refine_samples,
                               'samples per refinement round', low=1, high=100_000),
        slowdown_radius_m=declare(node, 'slowdown_radius_m', d.slowdown_radius_m,
                                  'v^p ramps down within this distance [m]', low=1e-6,
                                  high=1e6),
        safety_margin_m=declare(node, 'safety_margin_m', d.safety_margin_m,
                                'added to rho_AB [m]', low=0.0, high=1e3),
        chord_step_s=declare(node, 'chord_step_s', d.chord_step_s,
                             'chord length of the AVO test [s]', low=1e-6, high=1e3),
        seed=declare(node, 'seed', d.seed, 'seed of the sampler', low=0, high=2**62),
    )
    try:
        return GuidanceParams(**values)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


class GuidanceNode(Node):
    """The guidance; see the module docstring."""

    NODE_NAME = 'guidance'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.mode = declare_mode(self)
        self.method = declare(self, 'method', 'ismc',
                              'ismc (filter, for the sliding mode controller) or avo (baseline)',
                              choices=METHODS, read_only=True)
        radius = declare(self, 'vehicle_radius_m', 0.5, 'rho_A [m]', low=1e-6, high=1e3,
                         read_only=True)
        self.target = np.array(declare(self, 'target_position_m', [22.0, 0.0, 5.0],
                                       'target position [m]', low=-1e6, high=1e6))
        dt = declare(self, 'dt_s', 0.01, 'lockstep: step of the filter [s]', low=1e-6,
                     high=1.0, read_only=True)
        rate = declare(self, 'rate_hz', 100.0, 'realtime: decision rate [Hz]', low=0.1,
                       high=1e4, read_only=True)
        self.params = declare_guidance_params(self)
        self.guidance = AvoGuidance(self.params, radius)
        self.dt = ns_to_s(dt_to_ns(dt))
        self.filter = None
        self.odom = {}          # stamp ns -> (r, v)
        self.obstacles = {}     # stamp ns -> {id: (position, velocity)}
        self.markers = {}       # stamp ns -> (ids, radii)
        self.last_decided_ns = -1
        self._last_tick_ns = None

        self.cmd_vel_pub = self.create_publisher(TwistStamped, 'cmd_vel', STREAM_QOS)
        self.cmd_accel_pub = self.create_publisher(AccelStamped, 'cmd_accel', STREAM_QOS)
        self.target_pub = self.create_publisher(TwistStamped, 'target_vel', STREAM_QOS)
        self.status_pub = self.create_publisher(DiagnosticArray, 'guidance/status', STREAM_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, 'vehicle/markers', STREAM_QOS)
        self.create_subscription(Odometry, 'odom', self._on_odom, STREAM_QOS)
        self.create_subscription(Odometry, 'obstacles/odom', self._on_obstacle, STREAM_QOS)
        self.create_subscription(MarkerArray, 'obstacles/markers', self._on_markers, STREAM_QOS)
        if self.mode == 'realtime':
            self._timer = self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(f'{self.mode} guidance for {self.method}, minimizer '
                               f'{self.params.minimizer}, tau {self.params.tau_s} s')

    # ------------------------------------------------------------------ inputs
    def _on_odom(self, msg):
        t_ns, r, v, _ = cv.from_odometry(msg)
        if t_ns <= self.last_decided_ns and self.mode == 'lockstep':
            return
        self.odom[t_ns] = (r, v)
        self._try_decide(t_ns)

    def _on_obstacle(self, msg):
        t_ns, r, v, ident = cv.from_odometry(msg)
        if t_ns <= self.last_decided_ns and self.mode == 'lockstep':
            return
        self.obstacles.setdefault(t_ns, {})[ident] = (r, v)
        self._try_decide(t_ns)

    def _on_markers(self, msg):
        if not msg.markers:
            return
        t_ns = cv.stamp_to_ns(msg.markers[0].header.stamp)
        if t_ns <= self.last_decided_ns and self.mode == 'lockstep':
            return
        spheres = [m for m in msg.markers if cv.is_obstacle_marker(m)]
        ids = [m.text for m in spheres]
        radii = np.array([cv.marker_radius(m) for m in spheres])
        self.markers[t_ns] = (ids, radii)
        self._try_decide(t_ns)

    # ------------------------------------------------------------------ lockstep
    def _try_decide(self, t_ns):
        if self.mode != 'lockstep' or t_ns not in self.odom or t_ns not in self.markers:
            return
        ids, radii = self.markers[t_ns]
        states = self.obstacles.get(t_ns, {})
        if any(i not in states for i in ids):
            return
        r, v = self.odom[t_ns]
        pos = np.array([states[i][0] for i in ids]).reshape(-1, 3)
        vel = np.array([states[i][1] for i in ids]).reshape(-1, 3)
        self._decide(t_ns, r, v, pos, vel, radii, self.dt)
        self.last_decided_ns = t_ns
        for buf in (self.odom, self.obstacles, self.markers):
            for key in [k for k in buf if k <= t_ns]:
                del buf[key]

    def _decide(self, t_ns, r, v, pos, vel, radii, dt):
        if self.filter is None:
            self.filter = VelocityFilter(self.params.delta_s, v)
        if self.method == 'ismc':
            dec = self.guidance.decide(r, self.filter.v_bar, self.target, pos, vel, radii)
            v_bar, v_bar_dot = self.filter.output(dec.v_check)
            self.filter.advance(dt)
        else:
            dec = self.guidance.decide(r, v, self.target, pos, vel, radii)
            v_bar, v_bar_dot = dec.v_check, np.zeros(3)
        if not dec.admissible:
            self.get_logger().warning(
                f'no admissible velocity at t = {ns_to_s(t_ns):.2f} s; least-penetration '
                f'fallback (predicted clearance {dec.predicted_clearance_m:.4f} m)',
                throttle_duration_sec=1.0)
        self.cmd_vel_pub.publish(cv.twist_stamped(t_ns, v_bar))
        self.cmd_accel_pub.publish(cv.accel_stamped(t_ns, v_bar_dot))
        self.target_pub.publish(cv.twist_stamped(t_ns, dec.v_check))
        self.status_pub.publish(cv.decision_status(
            t_ns, dec.admissible, dec.predicted_clearance_m, dec.n_candidates, dec.n_obstacles,
            self.method, self.params.v_max_mps, self.guidance.vehicle_radius_m))
        self.marker_pub.publish(cv.vehicle_markers(t_ns, r, v, dec.v_check, self.target,
                                                   self.guidance.vehicle_radius_m))

    # ------------------------------------------------------------------ realtime
    def _tick(self):
        if not self.odom or not self.markers:
            return
        now_ns = self.get_clock().now().nanoseconds
        r, v = self.odom[max(self.odom)]
        ids, radii = self.markers[max(self.markers)]
        latest = {}
        for stamp in sorted(self.obstacles):
            latest.update(self.obstacles[stamp])
        known = [i for i in ids if i in latest]
        pos = np.array([latest[i][0] for i in known]).reshape(-1, 3)
        vel = np.array([latest[i][1] for i in known]).reshape(-1, 3)
        rad = np.array([radii[ids.index(i)] for i in known])
        dt = self.dt if self._last_tick_ns is None else (now_ns - self._last_tick_ns) * 1e-9
        self._last_tick_ns = now_ns
        self._decide(now_ns, r, v, pos, vel, rad, max(0.0, dt) if math.isfinite(dt) else 0.0)
        # keep only the newest of each buffer
        self.odom = {max(self.odom): self.odom[max(self.odom)]}
        self.markers = {max(self.markers): self.markers[max(self.markers)]}
        self.obstacles = {0: latest}


def main(args=None):
    """Entry point of ``guidance_node``."""
    return run_node(GuidanceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
