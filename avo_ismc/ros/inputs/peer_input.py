"""
A guidance node's peers: which streams it joins for them, and the Peers of one step.

For each peer vehicle ``<id>`` the lockstep join gets a stream ``odom:<id>`` (its position and
velocity of t_k, from ``/<id>/odom``) and, for a peer that runs the filter, ``vbar:<id>`` and
``vbardot:<id>``: its ``cmd_vel`` and ``cmd_accel`` of t_(k-1), filed under t_k (one ``dt``
later), since its filter state at t_k is the previous command advanced by one step
(:func:`~avo_ismc.core.reciprocal.predicted_reference`). At t = 0 no command precedes: the
peer's filter starts at its velocity (Assumption 2), which its odometry of t_0 gives; so that
odometry also fills the two command streams of t_0, with vbar = v and dvbar = 0.
"""

from dataclasses import dataclass
from typing import Tuple

import numpy as np

from avo_ismc.core.method import get_method
from avo_ismc.core.reciprocal import Peers, predicted_reference
from avo_ismc.core.scenario import load_scenario
from avo_ismc.ros.wire.validation import check_accel_stamped, check_odometry, check_twist_stamped


@dataclass(frozen=True)
class PeerInputs:
    """The peers of one vehicle: ids, radii, whether each runs the filter."""

    ids: Tuple[str, ...]
    radius: np.ndarray
    filtered: Tuple[bool, ...]

    @classmethod
    def none(cls) -> 'PeerInputs':
        """No peers."""
        return cls((), np.zeros(0), ())

    @classmethod
    def from_file(cls, path, vehicle_id, default_method) -> 'PeerInputs':
        """Read the vehicles of scenario ``path`` but ``vehicle_id`` (which must be one)."""
        fleet = load_scenario(path).fleet()
        ids = [v.id for v in fleet]
        if vehicle_id not in ids:
            raise ValueError(f'{path}: no vehicle {vehicle_id!r} among {", ".join(ids)}')
        others = [v for v in fleet if v.id != vehicle_id]
        return cls(tuple(v.id for v in others), np.array([v.radius_m for v in others]),
                   tuple(get_method(v.method or default_method).filtered for v in others))

    def __len__(self):
        return len(self.ids)

    @property
    def streams(self) -> Tuple[str, ...]:
        """The join's streams for the peers."""
        out = []
        for vid, filtered in zip(self.ids, self.filtered):
            out.append(f'odom:{vid}')
            if filtered:
                out += [f'vbar:{vid}', f'vbardot:{vid}']
        return tuple(out)

    def subscribe(self, node, inputs, dt_ns):
        """Subscribe ``node`` to every peer's topics, feeding the lockstep ``inputs``."""
        for vid, filtered in zip(self.ids, self.filtered):
            node.subscribe('odom', check_odometry,
                           lambda t_ns, r, v, _c, vid=vid, f=filtered:
                           self._on_odom(inputs, vid, f, t_ns, r, v), vehicle=vid)
            if filtered:
                node.subscribe('cmd_vel', check_twist_stamped,
                               lambda t_ns, x, vid=vid: inputs.put(f'vbar:{vid}', t_ns + dt_ns,
                                                                   x), vehicle=vid)
                node.subscribe('cmd_accel', check_accel_stamped,
                               lambda t_ns, x, vid=vid: inputs.put(f'vbardot:{vid}',
                                                                   t_ns + dt_ns, x),
                               vehicle=vid)

    @staticmethod
    def _on_odom(inputs, vid, filtered, t_ns, r, v):
        if filtered and t_ns == 0:
            inputs.put(f'vbar:{vid}', 0, v)
            inputs.put(f'vbardot:{vid}', 0, np.zeros(3))
        inputs.put(f'odom:{vid}', t_ns, (r, v))

    def at_step(self, values, dt) -> Peers:
        """Return the :class:`~avo_ismc.core.reciprocal.Peers` of a joined step (None: none)."""
        if not self.ids:
            return None
        position = np.empty((len(self), 3))
        reference = np.empty((len(self), 3))
        for i, (vid, filtered) in enumerate(zip(self.ids, self.filtered)):
            position[i], v = values[f'odom:{vid}']
            reference[i] = (predicted_reference(values[f'vbar:{vid}'], values[f'vbardot:{vid}'],
                                                dt) if filtered else v)
        return Peers(position, reference, self.radius)
