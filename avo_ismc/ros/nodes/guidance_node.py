"""
``guidance_node``: 3-D AVO guidance (12) and the velocity reference filter (8).

Thin ROS glue: it checks the inputs (:mod:`avo_ismc.ros.wire.validation`; a rejected message
is counted, warned about and changes nothing), decides through :mod:`avo_ismc.ros.inputs` and
publishes. In: ``odom``; the obstacles of one source (``obstacle_input``,
:mod:`~avo_ismc.ros.inputs.obstacle_input`); the peers' ``peer_state`` (``fleet_file``);
``goal_pose``; ``~/hold``. Out, stamped with the time of the state they were computed from:
``cmd_vel`` (vbar; for ``method: avo`` vcheck itself), ``cmd_accel`` (dvbar/dt),
``target_vel`` (vcheck), ``guidance/status``, ``vehicle/markers`` and ``peer_state``.
**lockstep**: one decision per stamp, once the odometry, the obstacles and the peers of that
stamp are in; the filter advances by ``dt_s``. **realtime**: a decision on every ``odom`` (and
on a timer when none comes for 1.5 periods) from the newest inputs brought to its time with the
margins, or a safe stop when they are stale (:mod:`~avo_ismc.ros.inputs.realtime_view`). The
first odometry initialises the filter, vbar(0) = v(0) (Assumption 2). docs/interface.md is the
reference for each topic, parameter and status.
"""

import math

from std_srvs.srv import SetBool

from avo_ismc.core.avo import kernel
from avo_ismc.core.method import get_method
from avo_ismc.core.timebase import due, dt_to_ns, ns_to_s
from avo_ismc.ros.inputs.deadlines import DeadlineMonitor
from avo_ismc.ros.inputs.guidance_state import DecisionCounts, Notices, status_of, Task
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
        node = values.node
        self.method = get_method(node.method)      # self.mode: AvoNode's, from node.mode
        self.radius = values.vehicle.radius_m
        self.task = Task(values.task.target_position_m, values.simulation.target_tolerance_m)
        self.dt = ns_to_s(dt_to_ns(values.simulation.dt_s))
        try:
            self.commander = self.method.commander(values.guidance, self.radius)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.obstacles = obstacle_source(node.obstacle_input)
        self.world = node.world_frame
        self.counts, self.notices = DecisionCounts(), Notices()
        self._markers_ns = None         # stamp of the last vehicle/markers
        self.pubs = {key: self.publisher(key) for key in OUTPUTS}
        self.deadlines = self.view = None
        try:
            self.peers = PeerInputs.of_guidance(node, self.get_namespace())
        except ValueError as exc:
            raise ConfigError(f'fleet_file: {exc}') from None
        if self.mode == 'lockstep':
            self.inputs = LockstepInputs(('odom', 'obstacles') + self.peers.streams,
                                         self._on_step)
            self.peers.subscribe(self, self.peers.joined(self.inputs), node.world_frame)
            on_odom = self._on_odom_lockstep
            self.watch_lockstep(lambda: self.counts.decisions,
                                'odom and obstacles/cloud of the same stamp (a lockstep plant '
                                'and obstacle publisher, in step with /clock)')
        else:
            self.inputs = RealtimeInputs(('odom',))
            realtime_peers = RealtimePeers(self.peers.ids, values.guidance.delta_s)
            self.peers.subscribe(self, realtime_peers.take, node.world_frame)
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
        self._note_kernel()
        self.get_logger().info(f'{self.mode} guidance for {self.method.name}, minimizer '
                               f'{self.commander.params.minimizer}, tau '
                               f'{self.commander.params.tau_s} s, kernel '
                               f'{self.commander.avo.kernel}')

    def _note_kernel(self):
        """Warn once when the compiled kernel was asked for and numpy decides instead."""
        if self.commander.avo.kernel_note:
            self.warn_every('kernel', self.commander.avo.kernel_note, period_s=math.inf)

    def diagnostic_tasks(self, window):
        """Report the decisions (safe stops, holds, fallbacks, the target) and the deadlines."""
        c = self.counts
        restarts = str(self.view.restarts if self.view else 0)
        return [diagnostics.decision_task(c.decisions, c.safe_stops, c.fallbacks, window,
                                          {'filter_restarts': restarts, **self.task.values()},
                                          held=c.held)] + self.deadline_tasks(window)

    def stale_outputs(self):
        """Return the safe stops for stale inputs, and which inputs were stale last."""
        return self.counts.safe_stops, ', '.join(self.notices.stale)

    def _on_goal(self, t_ns, position):
        """Take a new target, from the next decision on."""
        if self.task.set_target(position):
            self.get_logger().info(f'goal_pose: new target {self.task.target.tolist()} (stamp '
                                   f'{ns_to_s(t_ns):.3f} s)')

    def _on_hold(self, request, response):
        """``~/hold``: true holds the vehicle (the safe stop), false releases it."""
        changed, response.message = self.task.set_hold(request.data)
        response.success = True
        if changed:
            self.get_logger().info(f'~/hold: {response.message}')
        return response

    def _apply_updates(self, values, changed):
        """Take validated parameter updates into use (guidance parameters as one set)."""
        if values.guidance is not self.values.guidance:
            self.commander.with_params(values.guidance)
            self._note_kernel()
        if 'target_position_m' in changed:
            self.task.set_target(values.task.target_position_m)

    # ------------------------------------------------------------------ inputs
    @property
    def limits(self):
        """What an obstacle message may hold, as the parameters say now."""
        node = self.values.node
        return SourceLimits(node.max_obstacles, node.default_obstacle_radius_m or None)

    def _take_obstacles(self, key, values):
        sets, rejections = self.obstacles.take(key, values)
        for rejection in rejections:        # earlier states that the markers settle
            self.guard.reject(interface.topic(self.obstacles.key).name, rejection)
        for s in sets if self.mode == 'lockstep' else ():   # realtime: the newest, at a tick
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
        for notice in (self.notices.of_inputs(view.stale, self.values.node.input_timeout_s)
                       + self.notices.of_peers(view.peer_view)):
            self.say(*notice)
        if view.restarted:
            self.warn_every('restart', f'tracking lost (|v - vbar| = {view.tracking_error:.3f} '
                            'm/s on an axis): the filter restarts at the measured velocity')
        self._announce(now_ns, view.r, view.v)
        self._decide(now_ns, view.r, view.v, view.obstacles, view.dt, view.stale, view.values,
                     view.odom_ns, view.peers)

    # ------------------------------------------------------------------ the decision
    def _decide(self, t_ns, r, v, obstacles, dt, stale=(), realtime=None, odom_ns=None,
                peers=None):
        """Decide (or, with ``stale`` inputs, stop safely), advance the filter, publish."""
        task = self.task
        cmd = decide(self.commander, task.target, r, v, obstacles, dt, peers,
                     stop=bool(stale) or task.hold)
        if not cmd.finite:
            self.get_logger().error(f'non-finite command at t = {ns_to_s(t_ns):.2f} s; '
                                    'commanding zero velocity')
        dec = cmd.decision
        task.observe(r)
        self.counts.count(dec, stale)
        if dec is not None and not dec.admissible:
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
                 **task.values(), **self.commander.stall.values()}
        admissible, clearance, candidates, n_obstacles, message = status_of(
            dec, stale, len(obstacles.radius))
        self.pubs['guidance_status'].publish(conversions.decision_status_cdr(
            t_ns, admissible, clearance, candidates, n_obstacles, self.method.name,
            self.commander.params.v_max_mps, self.radius, extra=extra, message=message))
        if due(t_ns, self._markers_ns, dt_to_ns(self.values.node.markers_period_s)):
            self._markers_ns = t_ns
            self.pubs['vehicle_markers'].publish(conversions.vehicle_markers(
                t_ns, r, v, cmd.v_check, task.target, self.radius, world))


def main(args=None):
    """Entry point of ``guidance_node``."""
    return run_node(GuidanceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
