"""
``guidance_node``: 3-D AVO guidance (12) and the velocity reference filter (8).

Subscribes to ``odom`` (the vehicle), ``obstacles/markers`` (the obstacles' radii, by id) and the
obstacle states: ``obstacles/states`` (sensor_msgs/MultiDOFJointState, all obstacles in one
message) with ``obstacle_input: states`` (default), or ``obstacles/odom`` (one nav_msgs/Odometry
per obstacle, ``child_frame_id`` = its id, as a tracker may publish them) with
``obstacle_input: odometry``. Publishes, stamped with the time of the state they were computed
from:

* ``cmd_vel`` (TwistStamped): the command vbar. With ``method: avo`` (the baseline, no filter)
  it is vcheck itself;
* ``cmd_accel`` (AccelStamped): dvbar/dt, the controller's feed-forward (zero for ``avo``);
* ``target_vel`` (TwistStamped): vcheck, the AVO decision;
* ``guidance/status`` (diagnostic_msgs/DiagnosticArray): whether the decision was admissible,
  its predicted clearance if not, and the figures an analysis needs (method, v_max, rho_A);
* ``vehicle/markers`` (MarkerArray): the vehicle's sphere, arrows for v and vcheck, the target,
  on the first decision and every ``markers_every_n`` decisions.

**lockstep**: one decision per stamp, once the vehicle's ``odom`` of that stamp and the
obstacles of that stamp have arrived: its ``obstacles/states`` message, or (``odometry``) an
Odometry of that stamp for every obstacle whose radius is known; the radii are those of the
latest markers. The filter then advances by ``dt_s``. **realtime**: a timer at ``rate_hz``
decides from the latest data and advances the filter by the measured time since the last
decision. Without odometry or obstacle states for ``input_timeout_s`` (or before the first
markers) it commands a **safe stop** instead: vcheck = 0, so vbar goes to zero through the
filter, and ``guidance/status`` says ``safe stop: stale ...``.

Every input is checked (:mod:`avo_ismc.ros.validation`); a rejected message is counted and
warned about and changes nothing. A state naming an obstacle that no marker has given a radius
is rejected as an unknown id.

The first odometry initialises the filter, vbar(0) = v(0) (Assumption 2).
"""

import dataclasses
import math

import numpy as np
from rclpy.node import Node

from avo_ismc.core.dynamics import VelocityFilter
from avo_ismc.core.guidance import AvoGuidance
from avo_ismc.core.params import GuidanceParams, MINIMIZERS
from avo_ismc.core.simulation import METHODS, dt_to_ns, ns_to_s
from avo_ismc.ros import conversions as cv
from avo_ismc.ros.common import (ConfigError, InputGuard, STREAM_QOS, declare, declare_mode,
                                 run_node, validate_updates)
from avo_ismc.ros.validation import (check_obstacle_markers, check_obstacle_states,
                                     check_odometry, DEFAULT_MAX_OBSTACLES, Rejected)
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import MultiDOFJointState
from visualization_msgs.msg import MarkerArray

OBSTACLE_INPUTS = ('states', 'odometry')


def declare_guidance_params(node) -> GuidanceParams:
    """Declare the :class:`GuidanceParams` fields as ROS parameters and build them."""
    d = GuidanceParams()
    values = dict(
        v_max_mps=declare(node, 'v_max_mps', d.v_max_mps, 'speed bound [m/s]', low=1e-6,
                          high=1e3),
        delta_s=declare(node, 'delta_s', d.delta_s, 'filter time constant [s]', low=1e-6,
                        high=1e3, read_only=True),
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
        self.obstacle_input = declare(
            self, 'obstacle_input', 'states',
            'states: obstacles/states (one message per update); odometry: obstacles/odom '
            '(one per obstacle)', choices=OBSTACLE_INPUTS, read_only=True)
        self.markers_every_n = declare(self, 'markers_every_n', 10,
                                       'publish vehicle/markers every n decisions', low=1,
                                       high=1_000_000)
        self.input_timeout_s = declare(
            self, 'input_timeout_s', 0.5,
            'realtime: odom or obstacle data older than this commands a safe stop [s]',
            low=1e-3, high=1e3)
        self.max_obstacles = declare(self, 'max_obstacles', DEFAULT_MAX_OBSTACLES,
                                     'reject obstacle messages with more obstacles', low=1,
                                     high=10_000_000)
        self.params = declare_guidance_params(self)
        self.radius = radius
        self.guidance = AvoGuidance(self.params, radius)
        self.dt = ns_to_s(dt_to_ns(dt))
        self.filter = None
        self.odom = {}          # stamp ns -> (r, v)
        self.obstacles = {}     # stamp ns -> {id: (position, velocity)}
        self.radii = {}         # id -> radius, from the latest markers
        self._markers_seen = False
        self.last_decided_ns = -1
        self.decisions = 0
        self.safe_stops = 0     # realtime decisions replaced by a safe stop
        self._stale = ()        # the inputs that were stale at the last realtime tick
        self._complete = set()  # stamps whose obstacles/states message has arrived
        self._last_tick_ns = None

        self.guard = InputGuard(self, extra=lambda: {'safe_stops': self.safe_stops})
        self.cmd_vel_pub = self.create_publisher(TwistStamped, 'cmd_vel', STREAM_QOS)
        self.cmd_accel_pub = self.create_publisher(AccelStamped, 'cmd_accel', STREAM_QOS)
        self.target_pub = self.create_publisher(TwistStamped, 'target_vel', STREAM_QOS)
        self.status_pub = self.create_publisher(DiagnosticArray, 'guidance/status', STREAM_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, 'vehicle/markers', STREAM_QOS)
        g = self.guard
        self.create_subscription(Odometry, 'odom',
                                 g.callback('odom', check_odometry, self._on_odom), STREAM_QOS)
        if self.obstacle_input == 'states':
            self.create_subscription(
                MultiDOFJointState, 'obstacles/states',
                g.callback('obstacles/states',
                           lambda m: check_obstacle_states(m, self.max_obstacles),
                           self._on_states), STREAM_QOS)
        else:
            self.create_subscription(
                Odometry, 'obstacles/odom',
                g.callback('obstacles/odom', check_odometry, self._on_obstacle,
                           stream=lambda values: values[3]), STREAM_QOS)
        self.create_subscription(
            MarkerArray, 'obstacles/markers',
            g.callback('obstacles/markers',
                       lambda m: check_obstacle_markers(m, self.max_obstacles),
                       self._on_markers), STREAM_QOS)
        validate_updates(self, self._apply_updates,
                         attributes=('markers_every_n', 'input_timeout_s', 'max_obstacles'))
        if self.mode == 'realtime':
            self._timer = self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(f'{self.mode} guidance for {self.method}, minimizer '
                               f'{self.params.minimizer}, tau {self.params.tau_s} s')

    def _apply_updates(self, values):
        """Take validated parameter updates into use (guidance parameters as one set)."""
        fields = {f: values[f] for f in GuidanceParams.__dataclass_fields__ if f in values}
        if fields:
            params = dataclasses.replace(self.params, **fields)     # raises ValueError
            guidance = AvoGuidance(params, self.radius)
            guidance._previous = self.guidance._previous
            self.params, self.guidance = params, guidance
        if 'target_position_m' in values:
            self.target = np.array(values['target_position_m'], dtype=float)

    # ------------------------------------------------------------------ inputs
    def _unknown(self, topic, ids):
        """Return the Rejected for obstacles without a radius, once markers have come."""
        unknown = [i for i in ids if i not in self.radii]
        if unknown and self._markers_seen:
            return Rejected(
                'unknown id', 'joint_names' if topic.endswith('states') else 'child_frame_id',
                f'no marker gives a radius for {", ".join(map(repr, unknown[:3]))}')
        return None

    def _on_odom(self, t_ns, r, v, _child):
        if t_ns <= self.last_decided_ns and self.mode == 'lockstep':
            return
        self.odom[t_ns] = (r, v)
        self._try_decide(t_ns)

    def _on_obstacle(self, t_ns, r, v, ident):
        unknown = self._unknown('obstacles/odom', [ident])
        if unknown:
            raise unknown
        if t_ns <= self.last_decided_ns and self.mode == 'lockstep':
            return
        self.obstacles.setdefault(t_ns, {})[ident] = (r, v)
        self._try_decide(t_ns)

    def _on_states(self, t_ns, ids, pos, vel):
        unknown = self._unknown('obstacles/states', ids)
        if unknown:
            raise unknown
        if t_ns <= self.last_decided_ns and self.mode == 'lockstep':
            return
        # one message is the whole update: a later one of the same stamp replaces it
        self.obstacles[t_ns] = {i: (pos[k], vel[k]) for k, i in enumerate(ids)}
        self._complete.add(t_ns)
        self._try_decide(t_ns)

    def _on_markers(self, _t_ns, radii, clear):
        if clear:
            self.radii = {}
        self.radii.update(radii)
        self._markers_seen = True
        # states that came before their markers: decide them now, or reject them
        for t_ns in sorted(self.obstacles):
            topic = 'obstacles/states' if self.obstacle_input == 'states' else 'obstacles/odom'
            unknown = self._unknown(topic, list(self.obstacles[t_ns]))
            if unknown:
                self.guard.reject(topic, unknown)
                del self.obstacles[t_ns]
                self._complete.discard(t_ns)
        for t_ns in sorted(self.odom):
            self._try_decide(t_ns)

    # ------------------------------------------------------------------ lockstep
    def _try_decide(self, t_ns):
        if self.mode != 'lockstep' or t_ns not in self.odom:
            return
        states = self.obstacles.get(t_ns, {})
        if self.obstacle_input == 'states':
            if t_ns not in self._complete or any(i not in self.radii for i in states):
                return
            ids = list(states)
        else:
            if not self._markers_seen or any(i not in states for i in self.radii):
                return
            ids = list(self.radii)
        r, v = self.odom[t_ns]
        pos = np.array([states[i][0] for i in ids]).reshape(-1, 3)
        vel = np.array([states[i][1] for i in ids]).reshape(-1, 3)
        radii = np.array([self.radii[i] for i in ids])
        self._decide(t_ns, r, v, pos, vel, radii, self.dt)
        self.last_decided_ns = t_ns
        for buf in (self.odom, self.obstacles):
            for key in [k for k in buf if k <= t_ns]:
                del buf[key]
        self._complete = {k for k in self._complete if k > t_ns}

    def _decide(self, t_ns, r, v, pos, vel, radii, dt, stale=()):
        """Decide (or, with ``stale`` inputs, stop safely), advance the filter, publish."""
        if self.filter is None:
            self.filter = VelocityFilter(self.params.delta_s, v)
        if stale:
            dec = None
            v_check = np.zeros(3)
        else:
            v_ref0 = self.filter.v_bar if self.method == 'ismc' else v
            dec = self.guidance.decide(r, v_ref0, self.target, pos, vel, radii)
            v_check = dec.v_check
        if self.method == 'ismc':
            v_bar, v_bar_dot = self.filter.output(v_check)
            self.filter.advance(dt)
        else:
            v_bar, v_bar_dot = v_check, np.zeros(3)
        if not cv.all_finite(v_bar, v_bar_dot, v_check):
            # never publish a non-finite command: stop, and restart the filter from rest
            self.get_logger().error(f'non-finite command at t = {ns_to_s(t_ns):.2f} s; '
                                    'commanding zero velocity')
            self.filter = VelocityFilter(self.params.delta_s, np.zeros(3))
            v_bar = v_bar_dot = v_check = np.zeros(3)
        if dec is not None and not dec.admissible:
            self.get_logger().warning(
                f'no admissible velocity at t = {ns_to_s(t_ns):.2f} s; least-penetration '
                f'fallback (predicted clearance {dec.predicted_clearance_m:.4f} m)',
                throttle_duration_sec=1.0)
        self.cmd_vel_pub.publish(cv.twist_stamped(t_ns, v_bar))
        self.cmd_accel_pub.publish(cv.accel_stamped(t_ns, v_bar_dot))
        self.target_pub.publish(cv.twist_stamped(t_ns, v_check))
        extra = {'rejected_messages': self.guard.total, 'stale_inputs': ','.join(stale)}
        if dec is None:
            status = cv.decision_status(t_ns, False, math.nan, 0, len(radii), self.method,
                                        self.params.v_max_mps, self.radius, extra=extra,
                                        message='safe stop: stale ' + ', '.join(stale))
        else:
            status = cv.decision_status(
                t_ns, dec.admissible, dec.predicted_clearance_m, dec.n_candidates,
                dec.n_obstacles, self.method, self.params.v_max_mps, self.radius, extra=extra)
        self.status_pub.publish(status)
        if self.decisions % self.markers_every_n == 0:
            self.marker_pub.publish(cv.vehicle_markers(t_ns, r, v, v_check, self.target,
                                                       self.radius))
        self.decisions += 1

    # ------------------------------------------------------------------ realtime
    def _tick(self):
        if not self.odom:
            return          # no state to act on yet
        now_ns = self.get_clock().now().nanoseconds
        obstacle_topic = ('obstacles/states' if self.obstacle_input == 'states'
                          else 'obstacles/odom')
        stale = tuple(name for name, topic in (('odom', 'odom'), ('obstacles', obstacle_topic))
                      if self.guard.stale(topic, now_ns, self.input_timeout_s))
        if not self._markers_seen:
            stale += ('obstacles/markers',)
        if stale:
            self.safe_stops += 1
            if stale != self._stale:
                self.get_logger().warning(
                    f'safe stop: no fresh {", ".join(stale)} within {self.input_timeout_s} s; '
                    'commanding zero velocity through the filter')
        elif self._stale:
            self.get_logger().info('inputs fresh again: guidance resumed')
        self._stale = stale
        r, v = self.odom[max(self.odom)]
        latest = {}
        if self.obstacle_input == 'states' and self.obstacles:
            latest = self.obstacles[max(self.obstacles)]     # each message is the whole set
        else:
            for stamp in sorted(self.obstacles):
                latest.update(self.obstacles[stamp])
        known = [i for i in latest if i in self.radii]
        pos = np.array([latest[i][0] for i in known]).reshape(-1, 3)
        vel = np.array([latest[i][1] for i in known]).reshape(-1, 3)
        rad = np.array([self.radii[i] for i in known])
        dt = self.dt if self._last_tick_ns is None else (now_ns - self._last_tick_ns) * 1e-9
        self._last_tick_ns = now_ns
        self._decide(now_ns, r, v, pos, vel, rad, max(0.0, dt) if math.isfinite(dt) else 0.0,
                     stale)
        # keep only the newest of each buffer
        self.odom = {max(self.odom): self.odom[max(self.odom)]}
        newest = max(self.obstacles, default=0)
        self.obstacles = {newest: latest} if latest else {}
        self._complete.clear()


def main(args=None):
    """Entry point of ``guidance_node``."""
    return run_node(GuidanceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
