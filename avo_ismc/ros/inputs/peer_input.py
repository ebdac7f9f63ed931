"""
A guidance node's peers: the stream it joins for each, and the Peers of one step.

Each peer vehicle ``<id>`` publishes one ``/<id>/peer_state`` per decision
(:mod:`avo_ismc.ros.wire.peer_state`): its position, velocity and the reference it follows at
the stamp. The lockstep join gets a stream ``peer:<id>`` of them: the peer's state of t_k,
which it announces as soon as its own odometry of t_k arrives, before it waits for its peers
(so no vehicle waits for another's decision). Its reference of t_k is exactly its filter state
then (at t_0 its velocity, Assumption 2; a baseline peer's is its measured velocity), the
previous command advanced by one step (:func:`~avo_ismc.core.reciprocal.predicted_reference`).
"""

from dataclasses import dataclass
from typing import Tuple

import numpy as np

from avo_ismc.core.reciprocal import Peers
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
        fleet = load_scenario(path).fleet()
        ids = [v.id for v in fleet]
        if vehicle_id not in ids:
            raise ValueError(f'{path}: no vehicle {vehicle_id!r} among {", ".join(ids)}')
        return cls(tuple(vid for vid in ids if vid != vehicle_id))

    def __len__(self):
        return len(self.ids)

    @property
    def streams(self) -> Tuple[str, ...]:
        """The join's streams for the peers."""
        return tuple(f'peer:{vid}' for vid in self.ids)

    def subscribe(self, node, inputs, world=None):
        """Subscribe ``node`` to every peer's ``peer_state``, feeding the lockstep ``inputs``."""
        for vid in self.ids:
            node.subscribe('peer_state', lambda m: check_peer_state(m, world),
                           lambda t_ns, state, vid=vid: inputs.put(f'peer:{vid}', t_ns, state),
                           vehicle=vid)

    def at_step(self, values) -> Peers:
        """Return the :class:`~avo_ismc.core.reciprocal.Peers` of a joined step (None: none)."""
        if not self.ids:
            return None
        states = [values[f'peer:{vid}'] for vid in self.ids]
        return Peers(*(np.concatenate([getattr(s, name) for s in states])
                       for name in ('position', 'v_bar', 'radius')))
