"""
Which peers a vehicle's decision takes: its k nearest, and every peer that takes it.

A fleet of V vehicles that all decide against all others makes V (V - 1) pair constraints a
step. RVO2-3D bounds that by ``maxNeighbors`` (10 in its Sphere.cc); this guidance does the same
with ``guidance.max_peers`` (k, 0 for every peer), and keeps the selection **mutual**, so that
the reciprocal shares of every pair it keeps still add up to 1:

* ``near(i)``: the k vehicles nearest to i, ordered by the squared distance ``dx*dx + dy*dy +
  dz*dz`` and, for equal distances, by the peer's position ``(x, y, z)``, then by its row (so
  that two views of one fleet that list it in different orders select alike);
* vehicle i decides against ``near(i)`` and against every j with ``i`` in ``near(j)``; at most k
  plus the vehicles that count i among their k nearest (in 3-D a bounded number: each of those
  has i nearer than its (k+1)-th neighbour).

Pairs beyond the reach of one decision horizon make no hull in any case (the kernel's prune).
docs/method.md states what the selection keeps of the pairwise guarantee.

This module is the numpy reference; the compiled kernel does the same over a uniform grid
(:func:`avo_ismc.core.avo.kernel.nearest_peers`, :func:`avo_ismc.core.avo.kernel.mutual_peers`)
and ``test/test_neighbours.py`` checks that both select alike.
"""

import numpy as np


def squared_distances(position):
    """
    Return every pair's squared distance, summed as the kernel sums it.

    Parameters
    ----------
    position : array_like, (V, 3)
        The vehicles' positions [m].

    Returns
    -------
    numpy.ndarray, (V, V)
        ``dx*dx + dy*dy + dz*dz`` [m^2], in that order of operations.

    """
    x = np.asarray(position, dtype=float).reshape(-1, 3)
    d = x[None, :, :] - x[:, None, :]
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def nearest(position, k):
    """
    Return every vehicle's k nearest others (the module's order), -1 where there are fewer.

    Parameters
    ----------
    position : array_like, (V, 3)
        The vehicles' positions [m].
    k : int
        How many to keep (> 0).

    Returns
    -------
    numpy.ndarray of int, (V, k)
        Row i: the rows of i's k nearest, nearest first; -1 pads a row of a fleet of k or fewer.

    """
    x = np.asarray(position, dtype=float).reshape(-1, 3)
    n = len(x)
    d2 = squared_distances(x)
    d2[np.arange(n), np.arange(n)] = np.inf             # never its own neighbour: sorted last
    cols = np.broadcast_to(np.arange(n), (n, n))
    # np.lexsort sorts by the last key first, along each row
    order = np.lexsort((cols, x[cols, 2], x[cols, 1], x[cols, 0], d2), axis=-1)
    out = np.full((n, k), -1, dtype=np.int64)
    m = min(k, n - 1)
    out[:, :m] = order[:, :m]
    return out


def mutual(near):
    """
    Return the mutual closure of ``near`` as a matrix: j in ``near[i]`` or i in ``near[j]``.

    Parameters
    ----------
    near : numpy.ndarray of int, (V, k)
        :func:`nearest`'s rows (-1: none).

    Returns
    -------
    numpy.ndarray of bool, (V, V)
        True where row i takes peer j (never on the diagonal).

    """
    n = len(near)
    taken = np.zeros((n, n), dtype=bool)
    rows = np.broadcast_to(np.arange(n)[:, None], near.shape)
    some = near >= 0
    taken[rows[some], near[some]] = True
    return taken | taken.T


def selected(position, k):
    """
    Return which peers each vehicle of a fleet takes: every other one, or the mutual k nearest.

    Parameters
    ----------
    position : array_like, (V, 3)
        The vehicles' positions [m].
    k : int
        ``guidance.max_peers``; 0 (or k >= V - 1) takes every peer.

    Returns
    -------
    numpy.ndarray of bool, (V, V)
        True where row i takes peer j (never on the diagonal).

    """
    x = np.asarray(position, dtype=float).reshape(-1, 3)
    n = len(x)
    if k <= 0 or k >= n - 1:
        return ~np.eye(n, dtype=bool)
    return mutual(nearest(x, k))


def own_peers(position, peer_positions, k):
    """
    Return which peers one vehicle takes, from its own view of the fleet.

    Parameters
    ----------
    position : array_like, (3,)
        The vehicle's position [m].
    peer_positions : array_like, (P, 3)
        Its peers' positions [m], in any order.
    k : int
        ``guidance.max_peers``.

    Returns
    -------
    numpy.ndarray of bool, (P,)
        True for each peer taken: what :func:`selected` gives this vehicle in a fleet of itself
        and these peers.

    """
    peers = np.asarray(peer_positions, dtype=float).reshape(-1, 3)
    every = np.concatenate([np.asarray(position, dtype=float).reshape(1, 3), peers])
    return selected(every, k)[0, 1:]
