"""
``guidance_node``: 3-D AVO guidance (12) and the velocity reference filter (8).

Subscribes to ``odom`` (the vehicle) and to the obstacles: ``obstacles/cloud``
(sensor_msgs/PointCloud2, one point per obstacle with its velocity and radius,
:mod:`avo_ismc.ros.wire.obstacle_cloud`) with ``obstacle_input: cloud`` (default); for trackers
that publish those, ``obstacles/states`` (sensor_msgs/MultiDOFJointState, all obstacles in one
message) with ``obstacle_input: states``, or ``obstacles/odom`` (one nav_msgs/Odometry per
obstacle, ``child_frame_id`` = its id) with ``obstacle_input: odometry``; these two take the
radii from ``obstacles/markers``, by id. Publishes, stamped with the time of the state they were
computed from:

* ``cmd_vel`` (TwistStamped): the command vbar. With ``method: avo`` (the baseline, no filter)
  it is vcheck itself;
* ``cmd_accel`` (AccelStamped): dvbar/dt, the controller's feed-forward (zero for ``avo``);
* ``target_vel`` (TwistStamped): vcheck, the AVO decision;
* ``guidance/status`` (diagnostic_msgs/DiagnosticArray): whether the decision was admissible,
  its predicted clearance if not, and the figures an analysis needs (method, v_max, rho_A);
* ``vehicle/markers`` (MarkerArray): the vehicle's sphere, arrows for v and vcheck, the target,
  once per ``markers_period_s`` of stamps.

**lockstep**: one decision per stamp, once the vehicle's ``odom`` of that stamp and the
obstacles of that stamp have arrived (:mod:`avo_ismc.ros.inputs.obstacle_input`). The filter then
advances by ``dt_s``. **realtime**: a decision on every ``odom`` (and, when none comes for 1.5
periods of ``rate_hz``, on a timer), from the newest data, stamped with the time it is made and
applies from; the filter advances by the measured time since the last decision, at most
delta_s / 2, so that a stall of the process does not throw vbar past the target
(:func:`avo_ismc.core.dynamics.realtime_filter_step_s`). The inputs are
first brought to that time: each obstacle at constant velocity from its own stamp, the
vehicle's position with its velocity from the odometry's stamp (see the README for the error
that remains). When the newest odometry or obstacle state is older than ``input_timeout_s`` by
its stamp (or before the first markers), it commands a **safe stop** instead: vcheck = 0, so
vbar goes to zero through the filter, and ``guidance/status`` says ``safe stop: stale ...``.
Its command reaches the vehicle late, by about its own latency and one period of the
controller: the obstacles' radii are inflated by the margin that delay calls for
(:func:`avo_ismc.core.method.latency_margin_m`, from the p99 latency of the recent decisions),
and each obstacle's by the margin that its own age calls for, under the obstacle model's bound
``obstacle_velocity_change_mps`` on a change of its velocity since its stamp
(:func:`avo_ismc.core.method.obstacle_change_margin_m`).
The status carries the inputs' ages, the margin, the latency (odometry stamp to publication)
and the missed periods (:mod:`avo_ismc.ros.inputs.deadlines`).

**Peers** (``fleet_file``): the other vehicles of that scenario's ``vehicles`` are this one's
peers (:mod:`avo_ismc.core.reciprocal`). Every guidance announces its vehicle on
``peer_state`` (:mod:`avo_ismc.ros.wire.peer_state`): position, velocity, the reference it
follows (its filter state; a baseline vehicle's velocity), radius, reciprocity and method; in
lockstep as soon as its odometry of t_k arrives, in realtime at each decision. It takes one
message per peer and update (:mod:`avo_ismc.ros.inputs.peer_input`). In lockstep the decision
of step k waits for each peer's ``/<id>/peer_state`` of t_k. In realtime it takes each peer's
newest, brought to the decision time along the filter, its radius grown by the margin its age
calls for (:func:`~avo_ismc.core.reciprocal.peer_change_margin_m`) and by the command delay's;
a peer older than ``peer_timeout_s`` is avoided as a moving obstacle with the whole share
instead, one silent for ``peer_drop_s`` is dropped; ``guidance/status`` carries every peer's
age (``peer_ages_ms``) and names them (``peers_stale``, ``peers_dropped``, ``peers_unheard``).

**Goals**: a ``goal_pose`` (geometry_msgs/PoseStamped in ``world_frame``, as RViz's "2D Goal
Pose", nav2 and mission scripts send it) replaces the target from the next decision on; only
its position is used. ``guidance/status`` carries the target, the distance to it and whether it
is reached (within ``target_tolerance_m``). The ``~/hold`` service (std_srvs/SetBool) holds the
vehicle: while it is set, every decision is the method's safe stop (vcheck = 0, through the
filter), until it is released.

**Frames**: every input must be in ``world_frame`` (``header.frame_id``); the odometry's twist
is rotated from its ``child_frame_id`` into it by the pose's orientation
(:func:`avo_ismc.ros.wire.validation.check_odometry`).

Every input is checked (:mod:`avo_ismc.ros.wire.validation`); a rejected message is counted and
warned about and changes nothing. The first odometry initialises the filter, vbar(0) = v(0)
(Assumption 2).
"""

import math

import numpy as np
from std_srvs.srv import SetBool

from avo_ismc.core.avo import kernel
from avo_ismc.core.method import get_method
from avo_ismc.core.timebase import due, dt_to_ns, ns_to_s
from avo_ismc.ros.inputs.deadlines import DeadlineMonitor
from avo_ismc.ros.inputs.obstacle_input import obstacle_source, SourceLimits
from avo_ismc.ros.inputs.peer_input import PeerInputs, RealtimePeers
from avo_ismc.ros.inputs.realtime_view import decide, RealtimeView
from avo_ismc.ros.inputs.stamp_join import LockstepInputs, RealtimeInputs
from avo_ismc.ros.nodes import diagnostics
from avo_ismc.ros.nodes.common import AvoNode, ConfigError, run_node
from avo_ismc.ros.wire import conversions, interface
from avo_ismc.ros.wire.node_config import GUIDANCE
from avo_ismc.ros.wire.validation import check_goal_pose, check_odometry

OUTPUTS = ('cmd_vel', 'cmd_accel', 'target_vel', 'guidance_status', 'vehicle_markers',
           'peer_state')


class GuidanceNode(AvoNode):
    """The guidance; see the module docstring."""

    NODE_NAME = GUIDANCE

    @staticmethod
    def prepare():
        """Load (or compile, once per install) the decision kernel, before the node exists."""
        kernel.load()

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        values = self.values
        node = values['node']
        self.mode = node.mode
        self.method = get_method(node.method)
        self.radius = values['vehicle'].radius_m
        self.target = np.array(values['task'].target_position_m)
        self.dt = ns_to_s(dt_to_ns(values['simulation'].dt_s))
        try:
            self.commander = self.method.commander(values['guidance'], self.radius)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.obstacles = obstacle_source(node.obstacle_input)
        self.world = node.world_frame
        self.tolerance = values['simulation'].target_tolerance_m
        self.decisions = 0
        self.safe_stops = 0             # realtime decisions replaced by a safe stop
        self.fallbacks = 0              # decisions without an admissible velocity
        self.held = 0                   # decisions made safe stops by ~/hold
        self.hold = False               # ~/hold: command the safe stop until released
        self._distance = math.nan       # to the target, at the last decision
        self._stale = ()                # the inputs that were stale at the last realtime tick
        self._peer_state = ((), ())     # the stale and dropped peers last named
        self._markers_ns = None         # stamp of the last vehicle/markers
        self.pubs = {key: self.publisher(key) for key in OUTPUTS}
        self.deadlines = self.view = None
        self.peers = self._load_peers(node)
        if self.mode == 'lockstep':
            self.inputs = LockstepInputs(('odom', 'obstacles') + self.peers.streams,
                                         self._on_step)
            self.peers.subscribe(self, self.peers.joined(self.inputs), node.world_frame)
            self._obstacle_sets = self._join_obstacles
            on_odom = self._on_odom_lockstep
            self.watch_lockstep(lambda: self.decisions,
                                'odom and obstacles/cloud of the same stamp (a lockstep plant '
                                'and obstacle publisher, in step with /clock)')
        else:
            self.inputs = RealtimeInputs(('odom',))
            realtime_peers = RealtimePeers(self.peers.ids, values['guidance'].delta_s)
            self.peers.subscribe(self, realtime_peers.take, node.world_frame)
            self._obstacle_sets = _newest_taken_by_the_timer
            self.deadlines = DeadlineMonitor(1.0 / node.rate_hz)
            self.view = RealtimeView(node, realtime_peers, self.deadlines, self.dt,
                                     interface.topic('obstacle_markers').name)
            RealtimeView.configure(self.commander)
            on_odom = self._on_odom_realtime
            # no odometry for 1.5 periods: decide anyway (a safe stop, if it comes to that)
            self._timer = self.create_watchdog(self._tick)
        world = self.world
        self.subscribe('odom', lambda m: check_odometry(m, world), on_odom)
        for source in self.obstacles.inputs:
            self.subscribe(source.key, lambda m, check=source.check: check(m, world, self.limits),
                           lambda *values, key=source.key: self._take_obstacles(key, values),
                           stream=source.stream, raw=source.raw)
        self.subscribe('goal_pose', lambda m: check_goal_pose(m, world), self._on_goal,
                       raw=False, required=False)
        self.hold_srv = self.create_service(SetBool, '~/hold', self._on_hold)
        self.parameter_set.on_update(self._apply_updates)
        self._kernel_noted = False
        self._note_kernel()
        self.get_logger().info(f'{self.mode} guidance for {self.method.name}, minimizer '
                               f'{self.commander.params.minimizer}, tau '
                               f'{self.commander.params.tau_s} s, kernel '
                               f'{self.commander.avo.kernel}')

    def _note_kernel(self):
        """Warn once when the compiled kernel was asked for and numpy decides instead."""
        note = self.commander.avo.kernel_note
        if note and not self._kernel_noted:
            self._kernel_noted = True
            self.get_logger().warning(note)

    def _load_peers(self, node):
        """Read the peers of ``fleet_file`` (a :class:`PeerInputs`)."""
        if not node.fleet_file:
            return PeerInputs.none()
        me = node.vehicle_id or self.get_namespace().rstrip('/').rsplit('/', 1)[-1]
        try:
            return PeerInputs.from_file(node.fleet_file, me)
        except ValueError as exc:
            raise ConfigError(f'fleet_file: {exc}') from None

    def diagnostic_tasks(self, window):
        """Report the decisions (safe stops, fallbacks, the target) and the deadlines."""
        target = self._target_values()
        return [diagnostics.decision_task(self.decisions, self.safe_stops, self.fallbacks,
                                          window, {'hold': str(self.hold).lower(),
                                                   'filter_restarts': str(
                                                       self.view.restarts if self.view else 0),
                                                   **target}, held=self.held)
                ] + self.deadline_tasks(window)

    def stale_outputs(self):
        """Return the safe stops for stale inputs, and which inputs were stale last."""
        return self.safe_stops, ', '.join(self._stale)

    def _target_values(self):
        reached = bool(self._distance <= self.tolerance)
        return {'target_position_m': ' '.join(f'{x:.6g}' for x in self.target),
                'target_distance_m': f'{self._distance:.4f}',
                'reached': str(reached).lower()}

    def _on_goal(self, t_ns, position):
        """Take a new target, from the next decision on."""
        if not np.array_equal(position, self.target):
            self.target = np.array(position, dtype=float)
            self.get_logger().info(f'goal_pose: new target {self.target.tolist()} (stamp '
                                   f'{ns_to_s(t_ns):.3f} s)')

    def _on_hold(self, request, response):
        """``~/hold``: true holds the vehicle (the safe stop), false releases it."""
        changed = self.hold != bool(request.data)
        self.hold = bool(request.data)
        response.success = True
        response.message = (('holding: safe stop until released' if self.hold else 'released')
                            + ('' if changed else ' (unchanged)'))
        if changed:
            self.get_logger().info(f'~/hold: {response.message}')
        return response

    def _apply_updates(self, values, changed):
        """Take validated parameter updates into use (guidance parameters as one set)."""
        if values['guidance'] is not self.values['guidance']:
            self.commander.with_params(values['guidance'])
            self._note_kernel()
        if 'target_position_m' in changed:
            self.target = np.array(values['task'].target_position_m, dtype=float)

    # ------------------------------------------------------------------ inputs
    @property
    def limits(self):
        """What an obstacle message may hold, as the parameters say now."""
        node = self.values['node']
        return SourceLimits(node.max_obstacles, node.default_obstacle_radius_m or None)

    def _take_obstacles(self, key, values):
        sets, rejections = self.obstacles.take(key, values)
        for rejection in rejections:        # earlier states that the markers settle
            self.guard.reject(interface.topic(self.obstacles.key).name, rejection)
        self._obstacle_sets(sets)

    def _join_obstacles(self, sets):
        for s in sets:
            self.inputs.put('obstacles', s.t_ns, s)

    # ------------------------------------------------------------------ the two drivers
    def _on_odom_lockstep(self, t_ns, r, v, _child):
        """Lockstep: announce the state of t_k to the peers at once, then join it."""
        self._announce(t_ns, r, v)
        self.inputs.put('odom', t_ns, (r, v))

    def _on_step(self, t_ns, values):
        """Lockstep: the odometry, the obstacles and the peers of one stamp."""
        r, v = values['odom']
        self.obstacles.discard_through(t_ns)
        self._decide(t_ns, r, v, values['obstacles'], self.dt, peers=self.peers.at_step(values))

    def _announce(self, t_ns, r, v):
        """Publish ``peer_state``: the vehicle at ``t_ns`` as its peers need it."""
        v_bar, v_bar_dot = self.commander.reference_state(v)
        self.pubs['peer_state'].publish(conversions.peer_state_cdr(
            t_ns, r, v, v_bar, v_bar_dot, self.radius, self.commander.params.reciprocity,
            self.method.name, self.world))

    def _on_odom_realtime(self, t_ns, r, v, _child):
        self.inputs.put('odom', t_ns, (r, v))
        self._tick()

    def _tick(self):
        """Realtime: decide from the newest inputs, or stop safely if they are stale."""
        odom = self.inputs.latest.get('odom')
        if odom is None:
            return          # no state to act on yet
        now_ns = self.get_clock().now().nanoseconds
        view = self.view.prepare(now_ns, (odom.t_ns,) + tuple(odom.value),
                                 self.obstacles.snapshot(), self.obstacles.markers_seen,
                                 self.commander)
        stale = view.stale
        if stale:
            self.safe_stops += 1
            if stale != self._stale:
                self.get_logger().warning(
                    f'safe stop: no fresh {", ".join(stale)} within '
                    f'{self.values["node"].input_timeout_s} s; commanding zero velocity through '
                    'the filter')
        elif self._stale:
            self.get_logger().info('inputs fresh again: guidance resumed')
        self._stale = stale
        if view.restarted:
            self.warn_every('restart', f'tracking lost (|v - vbar| = {view.tracking_error:.3f} '
                            'm/s on an axis): the filter restarts at the measured velocity')
        self._note_peers(view.peer_view)
        self._announce(now_ns, view.r, view.v)
        self._decide(now_ns, view.r, view.v, view.obstacles, view.dt, stale, view.values,
                     view.odom_ns, view.peers)

    def _note_peers(self, view):
        """Log when a peer goes stale, is dropped, or cooperates again."""
        state = (view.stale, view.dropped)
        if state != self._peer_state:
            if view.stale or view.dropped:
                self.get_logger().warning(
                    f'peers stale (avoided as moving obstacles): {", ".join(view.stale) or "-"};'
                    f' dropped: {", ".join(view.dropped) or "-"}')
            elif any(self._peer_state):
                self.get_logger().info('every peer cooperating again')
            self._peer_state = state

    # ------------------------------------------------------------------ the decision
    def _decide(self, t_ns, r, v, obstacles, dt, stale=(), realtime=None, odom_ns=None,
                peers=None):
        """Decide (or, with ``stale`` inputs, stop safely), advance the filter, publish."""
        cmd = decide(self.commander, self.target, r, v, obstacles, dt, peers,
                     stop=bool(stale) or self.hold)
        if not cmd.finite:
            self.get_logger().error(f'non-finite command at t = {ns_to_s(t_ns):.2f} s; '
                                    'commanding zero velocity')
        dec = cmd.decision
        self._distance = float(np.linalg.norm(r - self.target))
        if dec is not None and not dec.admissible:
            self.fallbacks += 1
            self.warn_every('fallback', f'no admissible velocity at t = {ns_to_s(t_ns):.2f} s; '
                            'least-penetration fallback (predicted clearance '
                            f'{dec.predicted_clearance_m:.4f} m)')
        world = self.world
        self.pubs['cmd_vel'].publish(conversions.twist_stamped_cdr(t_ns, cmd.v_bar, world))
        self.pubs['cmd_accel'].publish(conversions.accel_stamped_cdr(t_ns, cmd.v_bar_dot, world))
        self.pubs['target_vel'].publish(conversions.twist_stamped_cdr(t_ns, cmd.v_check, world))
        if self.deadlines is not None:
            self.deadlines.output(self.get_clock().now().nanoseconds, odom_ns, not stale)
            self._timer.reset()
        extra = {'rejected_messages': self.guard.total, 'stale_inputs': ','.join(stale),
                 'obstacles_input': str(len(obstacles.radius)),
                 **(realtime or {}), **(self.deadlines.values() if self.deadlines else {}),
                 **self._target_values(), 'hold': str(self.hold).lower()}
        v_max = self.commander.params.v_max_mps
        if dec is None:
            why = 'stale ' + ', '.join(stale) if stale else 'hold (~/hold)'
            self.held += not stale
            status = conversions.decision_status_cdr(
                t_ns, False, math.nan, 0, len(obstacles.radius), self.method.name, v_max,
                self.radius, extra=extra, message='safe stop: ' + why)
        else:
            status = conversions.decision_status_cdr(
                t_ns, dec.admissible, dec.predicted_clearance_m, dec.n_candidates,
                dec.n_obstacles, self.method.name, v_max, self.radius, extra=extra)
        self.pubs['guidance_status'].publish(status)
        if due(t_ns, self._markers_ns, dt_to_ns(self.values['node'].markers_period_s)):
            self._markers_ns = t_ns
            self.pubs['vehicle_markers'].publish(conversions.vehicle_markers(
                t_ns, r, v, cmd.v_check, self.target, self.radius, world))
        self.decisions += 1


def _newest_taken_by_the_timer(_sets):
    """Realtime: complete sets are not queued; the timer takes the newest states."""


def main(args=None):
    """Entry point of ``guidance_node``."""
    return run_node(GuidanceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
