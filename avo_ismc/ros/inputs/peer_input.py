"""
A guidance node's peers: the lockstep join's streams, and realtime's newest states.

In lockstep, the stream it joins for each peer and the Peers of a step; in realtime the newest
state of each, brought to the decision (:class:`RealtimePeers`).

Each peer vehicle ``<id>`` publishes one ``/<id>/peer_state`` per decision
(:mod:`avo_ismc.ros.wire.peer_state`): its position, velocity and the reference it follows at
the stamp. The lockstep join gets a stream ``peer:<id>`` of them: the peer's state of t_k,
which it announces as soon as its own odometry of t_k arrives, before it waits for its peers
(so no vehicle waits for another's decision). Its reference of t_k is exactly its filter state
then (at t_0 its velocity, Assumption 2; a baseline peer's is its measured velocity), the
previous command advanced by one step (:meth:`~avo_ismc.core.method.Commander.reference_state`).
"""

from dataclasses import dataclass
from typing import Tuple

import numpy as np

from avo_ismc.core.reciprocal import along_filter, Peers
from avo_ismc.core.scenario import load_scenario
from avo_ismc.ros.wire.validation import check_peer_state


@dataclass(frozen=True)
class PeerInputs:
    """The peers of one vehicle, by id."""

    ids: Tuple[str, ...]

    @classmethod
    def none(cls) -> 'PeerInputs':
        """No peers."""
        return cls(())

    @classmethod
    def from_file(cls, path, vehicle_id) -> 'PeerInputs':
        """Read the vehicles of scenario ``path`` but ``vehicle_id`` (which must be one)."""
        fleet = load_scenario(path).vehicles
        ids = [v.id for v in fleet]
        if vehicle_id not in ids:
            raise ValueError(f'{path}: no vehicle {vehicle_id!r} among {", ".join(ids)}')
        return cls(tuple(vid for vid in ids if vid != vehicle_id))

    @classmethod
    def of_guidance(cls, node, namespace) -> 'PeerInputs':
        """
        Return a guidance's peers: ``node.fleet_file`` (none if empty) but itself.

        Itself is ``node.vehicle_id``, or the last part of its ``namespace``.
        """
        if not node.fleet_file:
            return cls.none()
        return cls.from_file(node.fleet_file,
                             node.vehicle_id or namespace.rstrip('/').rsplit('/', 1)[-1])

    def __len__(self):
        return len(self.ids)

    @property
    def streams(self) -> Tuple[str, ...]:
        """The join's streams for the peers."""
        return tuple(f'peer:{vid}' for vid in self.ids)

    def subscribe(self, node, on_state, world=None):
        """Subscribe ``node`` to every peer's ``peer_state``: ``on_state(i, t_ns, state)``."""
        for i, vid in enumerate(self.ids):
            node.subscribe('peer_state', lambda m: check_peer_state(m, world),
                           lambda t_ns, state, i=i: on_state(i, t_ns, state), vehicle=vid)

    def joined(self, inputs):
        """Return the ``on_state`` of :meth:`subscribe` that feeds the lockstep ``inputs``."""
        streams = self.streams
        return lambda i, t_ns, state: inputs.put(streams[i], t_ns, state)

    def at_step(self, values) -> Peers:
        """Return the :class:`~avo_ismc.core.reciprocal.Peers` of a joined step (None: none)."""
        if not self.ids:
            return None
        states = [values[f'peer:{vid}'] for vid in self.ids]
        return Peers(*(np.concatenate([getattr(s, name) for s in states])
                       for name in ('position', 'v_bar', 'radius')))


@dataclass(frozen=True)
class PeerView:
    """
    Realtime: the peers at a decision (:meth:`RealtimePeers.at`).

    ``peers``: the cooperating ones, brought to the decision time (None: none); ``obstacles``:
    ``(position, velocity, radius)`` rows of those too old to count as cooperating, avoided as
    moving obstacles with the whole share; ``ids`` every peer, ``ages_s`` its age (NaN: never
    heard); ``stale``, ``dropped`` and ``unheard`` name them.
    """

    ids: Tuple[str, ...]
    peers: Peers
    obstacles: Tuple[np.ndarray, np.ndarray, np.ndarray]
    ages_s: np.ndarray
    stale: Tuple[str, ...]
    dropped: Tuple[str, ...]
    unheard: Tuple[str, ...]

    def values(self):
        """Return the ``guidance/status`` values of the peers."""
        return {'peers_cooperating': str(0 if self.peers is None else len(self.peers)),
                'peers_as_obstacles': str(len(self.obstacles[2])),
                'peer_ages_ms': ' '.join(f'{vid}={1e3 * a:.1f}' for vid, a in
                                         zip(self.ids, self.ages_s) if a == a),
                'peers_stale': ','.join(self.stale), 'peers_dropped': ','.join(self.dropped),
                'peers_unheard': ','.join(self.unheard)}


class RealtimePeers:
    """
    Realtime: the newest ``peer_state`` of each peer, one row each, taken to each decision.

    :meth:`take` is the ``on_state`` of :meth:`PeerInputs.subscribe`.

    A peer's state is brought to the decision time along its filter, its command held
    (:func:`~avo_ismc.core.reciprocal.along_filter`, with the filter constant ``delta_s`` that
    the fleet shares); its radius grows by the margin its age calls for
    (:func:`~avo_ismc.core.reciprocal.peer_change_margin_m`, passed in as ``margin``). A
    peer older than ``timeout_s`` does not count as cooperating any more: it is avoided as a
    moving obstacle at that reference, with the whole share (the guidance's obstacles), and
    named stale. One silent for longer than ``drop_s`` is dropped, and one never heard is not
    avoided at all: both are named.
    """

    def __init__(self, ids, delta_s):
        n = len(ids)
        self.ids = tuple(ids)
        self.delta_s = float(delta_s)
        self.stamp_ns = np.full(n, -1, dtype=np.int64)      # -1: never heard
        self.position = np.zeros((n, 3))
        self.v_bar, self.v_bar_dot = np.zeros((n, 3)), np.zeros((n, 3))
        self.radius = np.zeros(n)
        z = np.zeros((0, 3))
        #: the view of no peers, which every decision of a vehicle without peers gets
        self._none = PeerView((), None, (z, z, np.zeros(0)), np.zeros(0), (), (), ())

    def take(self, i, t_ns, state):
        """Keep peer ``i``'s state of ``t_ns`` (the input guard keeps the stamps in order)."""
        self.stamp_ns[i] = t_ns
        self.position[i] = state.position[0]
        self.v_bar[i], self.v_bar_dot[i] = state.v_bar[0], state.v_bar_dot[0]
        self.radius[i] = state.radius[0]

    def at(self, now_ns, timeout_s, drop_s, margin) -> PeerView:
        """Return the :class:`PeerView` at ``now_ns``; ``margin(ages_s)`` the radius margins."""
        if not self.ids:
            return self._none
        heard = self.stamp_ns >= 0
        ages = np.where(heard, np.maximum(now_ns - self.stamp_ns, 0) * 1e-9, np.nan)
        age0 = np.where(heard, ages, 0.0)
        fresh = heard & (age0 <= timeout_s)
        stale = heard & (age0 > timeout_s) & (age0 <= drop_s)
        dropped = heard & (age0 > drop_s)
        position, reference = along_filter(self.position, self.v_bar, self.v_bar_dot,
                                           self.delta_s, age0)
        radius = self.radius + margin(age0)
        ids = np.array(self.ids, dtype=object)
        cooperating = (Peers(position[fresh], reference[fresh], radius[fresh]) if fresh.any()
                       else None)
        return PeerView(
            self.ids, cooperating, (position[stale], reference[stale], radius[stale]), ages,
            tuple(ids[stale]), tuple(ids[dropped]), tuple(ids[~heard]))
