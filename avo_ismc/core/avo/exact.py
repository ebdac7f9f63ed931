"""
The exact AVO, by brute force: the oracle of the conservative test and of the minimisers.

Slow, and meant to be: no chords, no inflation, no pruning.

:class:`ExactAvo` samples eq. (9) relative to each obstacle on a fine time grid (1 ms on
[0, 2 s], 2 ms after). Between grid times the sampled minimum of ``|p(s)|`` exceeds the true one
by at most ``(spacing / 2)^2 / 2 (|p''| + |p'|^2 / |p|)``, under :attr:`ExactAvo.GRID_ERROR_M`
here; a velocity counts as admissible only with a sampled clearance above that.
:meth:`ExactAvo.precise_clearance` refines each obstacle's minimum in time by golden-section
search. :func:`reference_optimum` minimises (12) over the exact admissible set: uniform samples
of V, then shrinking-ball searches around the best few.
"""

import math

import numpy as np

from ..dynamics import filtered_position, gamma
from .search import uniform_ball


#: only obstacles whose sampled clearance is below this get their minimum refined in time
NEAR_M = 0.05


class ExactAvo:
    """
    The exact AVO of one state on a fine time grid (see the module docstring).

    ``r``, ``v_ref0`` (vbar0, or v for the baseline), and the ``obstacles``
    (:class:`~avo_ismc.core.avo.decision.Obstacles`: positions (M, 3), velocities (M, 3) and
    radii (M,)); ``params`` the guidance's (tau, delta, margin).
    """

    GRID_ERROR_M = 1e-5
    CHUNK = 32          # obstacles per block of the grid (M x S x 3 would not fit at M = 1,000)

    def __init__(self, r, v_ref0, obstacles, params, vehicle_radius_m):
        obs_pos, obs_vel, obs_radius = obstacles
        self.p = params
        self.s = np.concatenate([np.arange(0.0, 2.0, 1e-3),
                                 np.arange(2.0, params.tau_s, 2e-3), [params.tau_s]])[1:]
        self.g = gamma(self.s, params.delta_s)
        self.h = self.s + self.g
        self.r_ab = np.asarray(r, dtype=float)[None] - np.asarray(obs_pos, dtype=float)
        self.v_b = np.asarray(obs_vel, dtype=float).reshape(-1, 3)
        self.v_ref0 = np.asarray(v_ref0, dtype=float)
        self.rho = vehicle_radius_m + np.asarray(obs_radius, dtype=float) + params.safety_margin_m

    def _a(self, obstacles):
        """a(s) of some obstacles: p(s) = a(s) + h(s) v, shape (len(obstacles), S, 3)."""
        return (self.r_ab[obstacles, None, :] - self.s[None, :, None] * self.v_b[obstacles, None]
                - self.g[None, :, None] * self.v_ref0[None, None, :])

    def _blocks(self):
        for lo in range(0, len(self.rho), self.CHUNK):
            idx = np.arange(lo, min(lo + self.CHUNK, len(self.rho)))
            yield idx, self._a(idx)

    def clearance(self, cands, centre, radius):
        """Min over obstacles and the grid of |p(s)| - rho for candidates in B(centre, r)."""
        cands = np.atleast_2d(cands)
        out = np.full(len(cands), np.inf)
        vv = np.einsum('nk,nk->n', cands, cands)
        for obstacles, a_block in self._blocks():
            # only times where some candidate of the ball can be within rho:
            # |p(s; c)| - h r < rho
            pc = a_block + self.h[None, :, None] * centre[None, None, :]
            reach = (np.linalg.norm(pc, axis=2) - self.h[None] * radius
                     < self.rho[obstacles, None])
            for row in np.flatnonzero(reach.any(axis=1)):
                idx = np.flatnonzero(reach[row])
                a, h = a_block[row, idx], self.h[idx]
                for lo in range(0, len(idx), 400):
                    sl = slice(lo, lo + 400)
                    d2 = (np.einsum('sk,sk->s', a[sl], a[sl])[:, None]
                          + 2.0 * h[sl, None] * (a[sl] @ cands.T) + (h[sl] ** 2)[:, None] * vv)
                    out = np.minimum(out, np.sqrt(np.maximum(d2.min(axis=0), 0.0))
                                     - self.rho[obstacles[row]])
        return out

    def precise_clearance(self, v):
        """Min of |p(s)| - rho for one velocity, each obstacle's minimum refined in time."""
        best = np.inf
        for obstacles, a_block in self._blocks():
            dist = np.linalg.norm(a_block + self.h[None, :, None] * v[None, None, :], axis=2)
            # the golden search only where the grid comes within a grid step of contact
            grid = dist.min(axis=1) - self.rho[obstacles]
            near = grid < NEAR_M
            best = min(best, float(grid.min()))
            for row in np.flatnonzero(near):
                best = min(best, self._refined(v, obstacles[row], dist[row]))
        return best

    def _refined(self, v, m, dist):
        """Obstacle m's minimum of |p(s)| - rho, refined in time around the grid's minimum."""
        k = int(np.argmin(dist))
        lo = self.s[k - 1] if k > 0 else 0.0
        hi = self.s[min(k + 1, len(self.s) - 1)]

        def f(s):
            # eq. (9) relative to obstacle m
            rel = filtered_position([s], self.r_ab[m], v, self.v_ref0, self.p.delta_s)[0]
            return float(np.linalg.norm(rel - s * self.v_b[m]))
        return min(golden_minimum(f, lo, hi), float(dist[k])) - self.rho[m]


def golden_minimum(f, lo, hi, tol=1e-9):
    """Minimum of ``f`` on [lo, hi] by golden-section search (f unimodal there)."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = f(d)
    return min(fc, fd, f(lo), f(hi))


def reference_optimum(exact, v_pref, v_max, rng, n_global, n_local, rounds):
    """Brute-force (12) over the exact AVO; returns the best admissible velocity or None."""
    cands = np.concatenate([v_pref[None], uniform_ball(rng, n_global, v_max)])
    ok = exact.clearance(cands, np.zeros(3), v_max) >= exact.GRID_ERROR_M
    if not ok.any():
        return None
    cost = np.linalg.norm(cands - v_pref, axis=1)
    order = np.argsort(np.where(ok, cost, np.inf))
    seeds = [cands[i] for i in order[:4] if ok[i]]
    best, best_cost = seeds[0], float(cost[order[0]])
    if best_cost == 0.0:
        return best
    for seed in seeds:
        centre, radius = seed, 0.25 * v_max
        for _ in range(rounds):
            local = uniform_ball(rng, n_local, radius, centre)
            local = local[(np.linalg.norm(local, axis=1) <= v_max)
                          & (np.linalg.norm(local - v_pref, axis=1) < best_cost)]
            if len(local):
                good = exact.clearance(local, centre, radius) >= exact.GRID_ERROR_M
                if good.any():
                    c = np.where(good, np.linalg.norm(local - v_pref, axis=1), np.inf)
                    i = int(np.argmin(c))
                    best, best_cost, centre = local[i], float(c[i]), local[i]
            radius *= 0.6
    return best
