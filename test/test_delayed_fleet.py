"""
Layer 1: the in-process fleet whose peer links are late (the delay sweep's loop).

Each vehicle decides from what its realtime guidance node would have: its peers' states exactly
the delay old, brought forward along their filters; beyond ``peer_timeout_s`` they are avoided
as moving obstacles. RMADER's circle of 10 stays collision-free at 100 ms.
"""

import numpy as np
import pytest

from avo_ismc.core.generators import circle
from avo_ismc.core.avo.neighbours import squared_distances
from avo_ismc.ros.inputs.delayed_fleet import DelayedFleet
from avo_ismc.ros.inputs.obstacle_input import ObstacleSet


def min_clearance(loop):
    """The least pair clearance now [m]."""
    d = np.sqrt(squared_distances(loop.state.r)) - loop.radius[:, None] - loop.radius[None]
    np.fill_diagonal(d, np.inf)
    return d.min()


def ages_seen(loop, k):
    """Every vehicle's view of its peers' ages at step k [s], (V, V - 1)."""
    t_ns = k * loop.dt_ns
    return np.array([view.peers.at(t_ns, 1e9, 1e9, lambda a: 0.0 * a).ages_s
                     for view in loop.views])


@pytest.mark.parametrize('delay_ms', [0, 100])
def test_every_peer_is_seen_exactly_the_delay_late(delay_ms):
    loop = DelayedFleet(circle(10, 10.0, seed=1), 1e-3 * delay_ms)
    lag = delay_ms // 10
    for k in range(lag + 5):
        loop.step(k)
        if k >= lag:
            # the messages of step k - lag arrived before the decisions of step k
            assert np.allclose(ages_seen(loop, k), 1e-3 * delay_ms), k
        else:
            assert np.isnan(ages_seen(loop, k)).all(), k       # nothing has arrived yet


def test_a_late_fleet_stays_apart_and_arrives():
    loop = DelayedFleet(circle(10, 10.0, seed=2), 0.1)
    clearance = np.inf
    for k in range(4000):
        loop.step(k)
        clearance = min(clearance, min_clearance(loop))
        if loop.arrived().all():
            break
    assert loop.arrived().all()
    assert clearance > 0.0
    assert loop.peers_as_obstacles == 0            # 100 ms is within peer_timeout_s


def test_peers_older_than_the_timeout_are_avoided_as_obstacles():
    loop = DelayedFleet(circle(10, 10.0, seed=3), 0.3)
    for k in range(40):
        loop.step(k)
    # from step 30 on, each of the 10 sees its 9 peers 300 ms old: stale
    assert loop.peers_as_obstacles == 10 * 9 * (40 - 30)
    view = loop.views[0]
    inputs = view.prepare(40 * loop.dt_ns, (40 * loop.dt_ns, loop.state.r[0], loop.state.v[0]),
                          ObstacleSet.empty(40 * loop.dt_ns), True, loop.commanders[0])
    assert inputs.peers is None and len(inputs.obstacles.radius) == 9


def test_a_negative_delay_is_refused():
    with pytest.raises(ValueError, match='delay_s'):
        DelayedFleet(circle(4, 5.0), -0.01)
