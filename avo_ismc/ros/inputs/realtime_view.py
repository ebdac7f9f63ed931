"""
The realtime guidance's view of its inputs at a decision: what it decides from. No rclpy.

A realtime decision at ``now`` takes the newest odometry and obstacles, which are older than
``now`` by their stamps, and whatever the peers last said. :meth:`RealtimeView.prepare` brings
them to ``now`` and adds the margins the realtime guarantee calls for
(:mod:`avo_ismc.core.method`), as ``guidance_node`` does at each tick and as ``analyze
--redecide`` does on a recorded flight:

* **stale inputs**: odometry or obstacles older than ``input_timeout_s`` by their stamps, or no
  markers yet for an input that takes its radii from them, make the decision a safe stop
  (named in :attr:`DecisionInputs.stale`);
* **the filter** restarts at the measured velocity when the vehicle departs from vbar by more
  than ``tracking_tolerance_mps`` (:meth:`~avo_ismc.core.method.Commander.resync`), and
  advances by the time since the previous decision, at most delta / 2
  (:func:`~avo_ismc.core.dynamics.realtime_filter_step_s`);
* **the state** is moved along its velocity from the odometry's stamp to ``now``, each obstacle
  at its own from its own stamp;
* **the margins**: every obstacle's radius grows by the command delay's margin (the p99
  latency of the recent decisions plus one period), and each by its own age's under the
  obstacle model's bound on a change of velocity; each peer by its own age's
  (:func:`~avo_ismc.core.reciprocal.peer_change_margin_m`); peers too old to cooperate become
  moving obstacles (:class:`~avo_ismc.ros.inputs.peer_input.RealtimePeers`).

:attr:`DecisionInputs.values` are the figures ``guidance/status`` carries. :func:`decide` is
the decision itself, a safe stop or (12), in the node, the re-decision and the tests' rollouts.
"""

import dataclasses
from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np

from avo_ismc.core.dynamics import realtime_filter_step_s
from avo_ismc.core.method import latency_margin_m, obstacle_change_margin_m
from avo_ismc.core.reciprocal import peer_change_margin_m, Peers
from avo_ismc.ros.inputs.obstacle_input import ObstacleSet
from avo_ismc.ros.inputs.peer_input import PeerView

#: the seconds of decisions whose latency the margins' delay is the p99 of: recent enough that
#: a stall long past (a start-up) does not inflate every obstacle for good
MARGIN_WINDOW_S = 5.0


@dataclass(frozen=True)
class DecisionInputs:
    """
    What one realtime decision is made from (module docstring).

    ``t_ns``: the decision's time; ``r``, ``v``: the vehicle there; ``obstacles``: moved there,
    inflated, with the stale peers as rows; ``peers``: the cooperating ones (None: none);
    ``peer_view``: all of them; ``stale``: the inputs too old (a safe stop); ``dt``: the filter's
    step; ``odom_ns``: the odometry's stamp; ``tracking_error``, ``restarted``: of the resync;
    ``values``: the status figures.
    """

    t_ns: int
    r: np.ndarray
    v: np.ndarray
    obstacles: ObstacleSet
    peers: Optional[Peers]
    peer_view: PeerView
    stale: Tuple[str, ...]
    dt: float
    odom_ns: int
    tracking_error: float
    restarted: bool
    values: dict


class RealtimeView:
    """
    One realtime guidance's preparation of its decisions (module docstring).

    ``node``: its :class:`~avo_ismc.ros.wire.node_config.GuidanceNodeConfig` (the timeouts, the
    obstacle model's bound, the tracking tolerance); ``peers``: its
    :class:`~avo_ismc.ros.inputs.peer_input.RealtimePeers`; ``deadlines``: its
    :class:`~avo_ismc.ros.inputs.deadlines.DeadlineMonitor` (its period and latencies set the
    command delay); ``markers_topic``: the name a missing markers input is reported by.
    """

    def __init__(self, node, peers, deadlines, dt_s, markers_topic='obstacles/markers'):
        self.node = node
        self.peers = peers
        self.deadlines = deadlines
        self.dt_s = float(dt_s)
        self.markers_topic = markers_topic
        self.last_ns = None
        self.restarts = 0           # filter restarts at the measured velocity

    @staticmethod
    def configure(commander):
        """Set a commander up as a realtime guidance decides (the node and the re-decision)."""
        # a fallback that costs its decision's period raises the latency, the margins and so
        # the next fallbacks: evaluate only the candidates that can win
        commander.avo.prune_fallback = True
        # peers' states of different ages can leave a sliver between their half-spaces that
        # the samples miss: search it before falling back
        commander.avo.rescue_empty = True

    def command_delay_s(self):
        """Return the command delay the margins cover: the recent p99 latency and one period."""
        period_ns = self.deadlines.period_ns
        recent = max(1, round(MARGIN_WINDOW_S * 1e9 / period_ns))
        p99 = self.deadlines.latency_s(99.0, recent=recent)
        return min(self.node.input_timeout_s,
                   (p99 if math.isfinite(p99) else period_ns * 1e-9) + period_ns * 1e-9)

    def prepare(self, now_ns, odom, snapshot, markers_seen, commander) -> DecisionInputs:
        """
        Return what the decision at ``now_ns`` is made from.

        Parameters
        ----------
        now_ns : int
            The decision's time [ns].
        odom : tuple
            The newest odometry: ``(stamp ns, r, v)``.
        snapshot : ObstacleSet or None
            The newest obstacles (None: none yet).
        markers_seen : bool
            Whether the radii have come (always, for the cloud input).
        commander : Commander
            The vehicle's guidance side (its filter may restart here).

        Returns
        -------
        DecisionInputs
            The inputs brought to ``now_ns`` with their margins.

        """
        node = self.node
        timeout = node.input_timeout_s
        odom_ns, r, v = odom
        stale = ('odom',) if (now_ns - odom_ns) * 1e-9 > timeout else ()
        if snapshot is None or (now_ns - snapshot.t_ns) * 1e-9 > timeout:
            stale += ('obstacles',)
        if not markers_seen:
            stale += (self.markers_topic,)
        dt = self.dt_s if self.last_ns is None else (now_ns - self.last_ns) * 1e-9
        self.last_ns = now_ns
        obstacles = snapshot or ObstacleSet.empty(now_ns)
        age_s = (now_ns - odom_ns) * 1e-9
        error, restarted = commander.resync(v, age_s, node.tracking_tolerance_mps)
        self.restarts += restarted
        values = {'odom_age_ms': f'{(now_ns - odom_ns) * 1e-6:.3f}',
                  'obstacles_age_ms': f'{1e3 * obstacles.age_s(now_ns):.3f}',
                  'tracking_error_mps': f'{error:.4f}', 'filter_restarts': str(self.restarts)}
        # the state and the obstacles at the time the command applies: now
        r = r + v * age_s
        obstacle_ages_s = (now_ns - obstacles.stamps_ns) * 1e-9
        obstacles = obstacles.at(now_ns)
        delay = self.command_delay_s()
        period = self.deadlines.period_ns * 1e-9
        p = commander.params
        margin = latency_margin_m(p.v_max_mps, p.delta_s, delay)
        # each obstacle may have changed velocity since its stamp (the obstacle model's bound)
        change = obstacle_change_margin_m(node.obstacle_velocity_change_mps, obstacle_ages_s,
                                          delay, period)
        values['latency_margin_mm'] = f'{1e3 * margin:.3f}'
        values['obstacle_change_margin_mm'] = (
            f'{1e3 * (change.max() if len(change) else 0.0):.3f}')
        obstacles = dataclasses.replace(obstacles, radius=obstacles.radius + margin + change)
        view = self.peers.at(
            now_ns, node.peer_timeout_s, node.peer_drop_s,
            lambda age: margin + peer_change_margin_m(p.v_max_mps, p.delta_s, age, delay,
                                                      period))
        values.update(view.values())
        obstacles = obstacles.with_rows(*view.obstacles)
        return DecisionInputs(now_ns, r, v, obstacles, view.peers, view, stale,
                              realtime_filter_step_s(dt, p.delta_s), odom_ns, error, restarted,
                              values)


def decide(commander, target, r, v, obstacles, dt, peers=None, stop=False):
    """
    Return one decision's :class:`~avo_ismc.core.method.Command`: a safe stop or (12).

    ``stop`` (stale inputs, or ``~/hold``): zero velocity through the filter; otherwise the AVO
    decision towards ``target`` from the state ``(r, v)``, the ``obstacles`` (an
    :class:`~avo_ismc.ros.inputs.obstacle_input.ObstacleSet`, or anything with ``position``,
    ``velocity`` and ``radius``) and the cooperating ``peers``; either advances the filter by
    ``dt``.
    """
    if stop:
        return commander.safe_stop(v, dt)
    return commander.command(r, v, target, obstacles, dt, peers)
