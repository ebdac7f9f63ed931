"""
In process: a fleet that decides as its realtime guidance nodes do, its peer links delayed.

Each vehicle's decision is prepared by its own :class:`~avo_ismc.ros.inputs.realtime_view.
RealtimeView` and made by its :func:`~avo_ismc.ros.inputs.realtime_view.decide`, the code of
``guidance_node``'s realtime tick: its peers' newest ``peer_state`` brought to the decision
along their filters, their radii grown by the margins of their ages, a peer older than
``peer_timeout_s`` avoided as a moving obstacle. What differs from a realtime run is only the
transport: every ``peer_state`` (the sender's position, velocity, filter state and radius at
its stamp) reaches the other vehicles exactly ``delay_s`` after its stamp, as a relay that holds
each link back by the delay would deliver it, and the odometry is the plant's own state, fresh.

Step k at ``t_k``: every vehicle announces its state of ``t_k``; every message stamped at or
before ``t_k - delay_s`` has arrived; then every vehicle decides, its controller applies the
command at once (no command delay) and the plants take one step together. At a delay of 0
each decision sees its peers of the same instant, as in lockstep. The margins' command delay is
one period (the node's: no latency measured, plus one period).
"""

from collections import deque

import numpy as np

from avo_ismc.core.dynamics import PlantState, plant_step
from avo_ismc.core.simulation import ClosedLoop
from avo_ismc.core.timebase import dt_to_ns, ns_to_s
from avo_ismc.ros.inputs.deadlines import DeadlineMonitor
from avo_ismc.ros.inputs.obstacle_input import ObstacleSet
from avo_ismc.ros.inputs.peer_input import RealtimePeers
from avo_ismc.ros.inputs.realtime_view import decide, RealtimeView
from avo_ismc.ros.wire.node_config import GuidanceNodeConfig
from avo_ismc.ros.wire.peer_state import PeerState


class DelayedFleet(ClosedLoop):
    """
    The fleet of ``scenario`` with every ``peer_state`` link ``delay_s`` late (module docstring).

    ``node``: the guidance nodes' :class:`~avo_ismc.ros.wire.node_config.GuidanceNodeConfig`
    (realtime; its peer timeouts decide which late peers still cooperate). After each
    :meth:`step`: ``fallbacks`` counts the decisions with an empty admissible set and
    ``peers_as_obstacles`` the peers avoided as moving obstacles, over all decisions so far.
    """

    def __init__(self, scenario, delay_s, method='ismc', node=None):
        super().__init__(scenario, method)
        if not delay_s >= 0.0:
            raise ValueError(f'delay_s must be >= 0, got {delay_s!r}')
        self.delay_ns = dt_to_ns(delay_s) if delay_s > 0.0 else 0
        self.node = node or GuidanceNodeConfig(mode='realtime')
        ids = [spec.id for spec in self.vehicles]
        delta = scenario.params.guidance.delta_s
        self.views = []
        for i, commander in enumerate(self.commanders):
            peers = RealtimePeers([vid for vid in ids if vid != ids[i]], delta)
            self.views.append(RealtimeView(self.node, peers, DeadlineMonitor(self.dt), self.dt))
            RealtimeView.configure(commander)
        self.in_flight = deque()            # (stamp ns, sender, PeerState), oldest first
        self.fallbacks = 0
        self.peers_as_obstacles = 0

    def _announce(self, t_ns):
        """Send every vehicle's ``peer_state`` of ``t_ns``, as its guidance publishes it."""
        r, v = self.state.r, self.state.v
        for i, commander in enumerate(self.commanders):
            v_bar, v_bar_dot = commander.reference_state(v[i])
            state = PeerState(t_ns, r[i][None].copy(), v[i][None].copy(), v_bar[None],
                              v_bar_dot[None], self.radius[i:i + 1].copy(),
                              np.array([commander.params.reciprocity]),
                              (self.methods[i].name,))
            self.in_flight.append((t_ns, i, state))

    def _deliver(self, t_ns):
        """Hand every message stamped at or before ``t_ns - delay`` to the other vehicles."""
        while self.in_flight and self.in_flight[0][0] + self.delay_ns <= t_ns:
            stamp, sender, state = self.in_flight.popleft()
            for j, view in enumerate(self.views):
                if j != sender:
                    view.peers.take(sender if sender < j else sender - 1, stamp, state)

    def step(self, k: int) -> dict:
        """Advance every vehicle from t_k to t_{k+1}; return the step's commands and forces."""
        t_ns = k * self.dt_ns
        t = ns_to_s(t_ns)
        self._announce(t_ns)
        self._deliver(t_ns)
        r, v = self.state.r, self.state.v
        n = len(self)
        out = {'u': np.zeros((n, 3)), 'v_check': np.zeros((n, 3)), 'admissible': np.ones(n)}
        for i, (commander, view) in enumerate(zip(self.commanders, self.views)):
            inputs = view.prepare(t_ns, (t_ns, r[i], v[i]), ObstacleSet.empty(t_ns), True,
                                  commander)
            cmd = decide(commander, self.target[i], inputs.r, inputs.v, inputs.obstacles,
                         inputs.dt, inputs.peers, stop=bool(inputs.stale))
            view.deadlines.output(t_ns, t_ns, not inputs.stale)
            self.peers_as_obstacles += len(inputs.peer_view.stale)
            if cmd.decision is not None and not cmd.decision.admissible:
                self.fallbacks += 1
                out['admissible'][i] = 0.0
            out['v_check'][i] = cmd.v_check
            out['u'][i] = self.controllers[i].force(v[i], cmd.v_bar, cmd.v_bar_dot).u
        state = plant_step(self.state, out['u'], self.disturbance(t), self.dt,
                           self.scenario.params.vehicle)
        self.state = PlantState(ns_to_s((k + 1) * self.dt_ns), state.r, state.v)
        return out
