"""
The conservative AVO test of Section 3.2: :class:`ConservativeAvoTest`.

The AVO test
------------
Under the filter (8) and exact tracking, eq. (9), the position of the vehicle relative to
obstacle B, ``s = t - t0`` seconds after the decision, for a target velocity ``v`` is::

    p(s) = r_AB(t0) + s (v - v_B) + gamma(s) (v - vbar0),   gamma(s) = delta (exp(-s/delta) - 1)

(``gamma`` is the paper's g(t), renamed so as not to clash with gravity). ``v`` is in
AVO_AB^tau when ``|p(s)| < rho_AB`` for some s in (0, tau], eqs. (10)-(11). For the baseline the
measured velocity takes the place of ``vbar0`` (docs/method.md, correction 4).

``p`` is affine in ``v`` at fixed s: ``p(s) = a(s) + h(s) v`` with
``a(s) = r_AB - s v_B - gamma(s) vbar0`` and ``h(s) = s + gamma(s)``. The test here replaces the
curve by line segments whose distance to the origin has a closed form, and inflates rho_AB so that
**no collision between samples is ever missed** (conservative):

* On ``[0, t_s]`` with ``t_s = min(10 delta, tau)`` the curve is cut at breakpoints
  ``s_{j+1} = s_j + min(chord_step 2^(j-8), chord_step exp(s_j / (2 delta)))`` into chords
  between exact curve points (the first chords are short, so that the inflation vanishes as
  s -> 0 and a vehicle close to an obstacle still has admissible velocities).
  On ``[s_j, s_{j+1}]`` the curve stays within ``(s_{j+1} - s_j)^2 / 8 * max |p''|`` of its chord,
  and ``|p''(s)| = exp(-s/delta) |v - vbar0| / delta``. Chord j is therefore tested against
  ``rho_AB + c_j |v - vbar0|`` with ``c_j = (s_{j+1} - s_j)^2 exp(-s_j/delta) / (8 delta)``.
  With the defaults (chord_step 0.02 s, delta 0.2 s) ``c_j <= 2.5e-4 s``: at most 0.75 mm of
  inflation for |v - vbar0| <= 2 v_max = 3 m/s.
* On ``[t_s, tau]`` the curve is within ``delta exp(-s/delta) |v - vbar0|`` of its asymptote
  ``r_AB + delta vbar0 - s v_B + (s - delta) v``, a straight line: one exact segment, tested
  against ``rho_AB + delta exp(-t_s/delta) |v - vbar0|`` (9.1e-6 s * |v - vbar0|, 27 micrometres
  at 3 m/s).

So the set that is excluded, AVO_hat, satisfies ``AVO subset AVO_hat subset {v : min_s |p(s)| <
rho_AB + 0.75 mm}`` with the defaults.

An obstacle that already overlaps the vehicle at t0 (``|r_AB| < rho_AB``, after a disturbance
or an obstacle's manoeuvre) puts every velocity in the AVO, so the decision is the fallback below,
which then picks the fastest way out. So does a segment within reach that starts before
``h = 1e-6 s`` (``s < 0.63 ms``), which V can reach only within micrometres of contact: its hull
would have a radius over 1e6 m/s, and it is treated as containing every velocity.

Velocity space
--------------
Segment j of obstacle B excludes ``{v : min_lambda |a_lambda + h_lambda v| < thr_j}``, and that
set is the convex hull of two balls (a "round cone", :class:`ConeSet`), ``thr_j = rho_AB +
c_j (v_max + |vbar0|)`` (the largest inflation over V). The decisions test candidates against
these hulls in closed form, and project onto their boundaries; the p-space form
(:meth:`ConservativeAvoTest.evaluate`) is kept for the fallback's clearance. The tail segment is
the truncated velocity obstacle of the asymptote: its hull is the classical VO cone with apex
v_B, cut at ``s = t_s`` and at ``tau``.

Pruning, all of it exact (nothing that could be inside is dropped):

* obstacles, by ``|p(s) - r_AB| <= s (|v| + |v_B| + |v - vbar0|)`` (as ``|gamma(s)| <= s``):
  no contact with B is possible before ``s_min = (|r_AB| - rho_AB - inflation) / (v_max + |v_B|
  + v_max + |vbar0|)``, so obstacles with ``s_min > tau`` are dropped (an obstacle further than
  ``(2 v_max + |v_B| + |vbar0|) tau + rho_AB`` away: 83.5 m at full speed with the defaults and
  a 1 m/s obstacle), and
  so are the segments that end before ``s_min``;
* segments that no ``|v| <= v_max`` reaches: ``dist(0, [a_0, a_1]) - h_1 v_max >= thr_j``;
* during the search, hulls further from v^p than the incumbent: candidates closer to v^p than the
  incumbent are only tested against hulls that come that close (a lower bound on the distance
  from v^p to a hull: to its axis, minus the larger radius).

The cost is linear in the obstacles that survive the first rule and, for the rest, in the
hulls that the speed ball reaches.
"""

from dataclasses import dataclass
import math

import numpy as np

from ..dynamics import gamma
from .hulls import ConeSet, dot3, norm3

# Elements of one (obstacles x segments x candidates) block; caps peak memory near 20 MiB.
_BLOCK_ELEMENTS = 250_000
# Segments that start this close to s = 0 would map to balls of radius > rho / H_MIN_S in
# velocity space; the test treats them as containing every velocity (see ConeSet).
H_MIN_S = 1e-6


@dataclass(frozen=True)
class _Segments:
    """Active (obstacle, segment) pairs, flattened: row i is one segment of one obstacle."""

    a0: np.ndarray      # (P, 3) affine offsets at segment starts: point = a0 + h0 v
    a1: np.ndarray      # (P, 3) ... at segment ends
    h0: np.ndarray      # (P,) gains of v at segment starts
    h1: np.ndarray      # (P,)
    c: np.ndarray       # (P,) inflation per unit |v - vbar0| [s]
    t1: np.ndarray      # (P,) segment end times [s]
    rho: np.ndarray     # (P,) rho_AB + margin of the pair's obstacle [m]
    obs: np.ndarray     # (P,) the obstacle of each row


class ConservativeAvoTest:
    """Conservative membership test of the union of AVOs; see the module docstring."""

    def __init__(self, delta_s: float, tau_s: float, chord_step_s: float = 0.02):
        self.delta_s = float(delta_s)
        self.tau_s = float(tau_s)
        t_s = min(10.0 * delta_s, tau_s)
        s = [0.0]
        first = chord_step_s / 256.0
        while s[-1] < t_s - 1e-12:
            width = min(first * 2.0 ** (len(s) - 1),
                        chord_step_s * math.exp(s[-1] / (2.0 * delta_s)))
            s.append(min(t_s, s[-1] + width))
        self.breaks = np.array(s)
        width = np.diff(self.breaks)
        self.c_chord = width ** 2 * np.exp(-self.breaks[:-1] / delta_s) / (8.0 * delta_s)
        self.c_tail = delta_s * math.exp(-t_s / delta_s)
        self.c_max = float(max(self.c_chord.max(initial=0.0), self.c_tail))
        # Segment table: segment j runs from s = t0[j] to t1[j]; its ends are
        # a = r_AB - s v_B - G vbar0 and h (the gain of v), with G = gamma(s), h = s + gamma(s)
        # on the chords and G = -delta, h = s - delta on the asymptote of the tail.
        gammas = gamma(self.breaks, delta_s)
        t0, t1, g0, g1 = self.breaks[:-1], self.breaks[1:], gammas[:-1], gammas[1:]
        c = self.c_chord
        if tau_s > t_s + 1e-12:
            t0, t1 = np.append(t0, t_s), np.append(t1, tau_s)
            g0, g1 = np.append(g0, -delta_s), np.append(g1, -delta_s)
            c = np.append(c, self.c_tail)
        self._t0, self._t1, self._g0, self._g1, self._c = t0, t1, g0, g1, c
        self._h0, self._h1 = t0 + g0, t1 + g1

    def earliest_contact(self, r_ab, v_b, rho, speed_max, dv_max):
        """
        Bound from below the time of any contact with each obstacle.

        ``|p(s) - r_AB| <= s |v - v_B| + |gamma(s)| |v - vbar0|``, which is at most
        ``s (speed_max + |v_B| + dv_max)`` since ``|gamma(s)| <= s``; the test's inflation adds
        at most ``c_max dv_max``. Contact needs ``|p(s)| < rho`` plus that inflation.

        Parameters
        ----------
        r_ab, v_b : numpy.ndarray, (M, 3)
            The obstacles' positions relative to the vehicle (r_A - r_B) [m], and their velocities.
        rho : numpy.ndarray, (M,)
            rho_AB plus the margin [m].
        speed_max : float or numpy.ndarray, (M,)
            The bound on |v| [m/s].
        dv_max : float or numpy.ndarray, (M,)
            The bound on |v - vbar0| [m/s].

        Returns
        -------
        numpy.ndarray, (M,)
            A time [s] before which no contact with each obstacle is possible.

        """
        gap = np.linalg.norm(r_ab, axis=1) - rho - self.c_max * dv_max
        rate = speed_max + np.linalg.norm(v_b, axis=1) + dv_max
        return np.maximum(gap, 0.0) / np.maximum(rate, 1e-12)

    def prune(self, r_ab, v_b, v_ref0, rho, v_max):
        """
        Return the obstacles that some ``|v| <= v_max`` may reach within tau.

        Parameters
        ----------
        r_ab, v_b : numpy.ndarray, (M, 3)
            Relative positions [m] and the obstacles' velocities [m/s].
        v_ref0 : numpy.ndarray, (3,)
            The filter state vbar(t0) (the measured velocity for the baseline).
        rho : numpy.ndarray, (M,)
            rho_AB plus the margin [m].
        v_max : float
            The speed bound [m/s].

        Returns
        -------
        numpy.ndarray of int
            The indices of the obstacles kept, in order.

        """
        dv_max = v_max + norm3(v_ref0)
        return np.flatnonzero(self.earliest_contact(r_ab, v_b, rho, v_max, dv_max)
                              <= self.tau_s)

    def cones(self, r_ab, v_b, v_ref0, rho, v_max) -> ConeSet:
        """
        Build the velocity-space form of the test for candidates with ``|v| <= v_max``.

        Segments that no ``|v| <= v_max`` can bring within their threshold are dropped
        (``dist(0, [a_0, a_1]) - h_1 v_max >= thr``, as ``|a_lambda + h_lambda v| >= |a_lambda| -
        h_1 |v|``), so what is left are the segments that V can reach.

        Parameters
        ----------
        r_ab, v_b : numpy.ndarray, (M, 3)
            Relative positions [m] and the obstacles' velocities [m/s].
        v_ref0 : array_like, (3,)
            The filter state vbar(t0) (the measured velocity for the baseline).
        rho : numpy.ndarray, (M,)
            rho_AB plus the margin [m].
        v_max : float or numpy.ndarray, (M,)
            The speed bound, one for all or one per obstacle [m/s].

        Returns
        -------
        ConeSet
            One hull per reachable segment, obstacle by obstacle; the set of everything when a
            reachable segment starts within ``H_MIN_S`` of the decision.

        """
        v_ref0 = np.asarray(v_ref0, dtype=float)
        v_max = np.broadcast_to(np.asarray(v_max, dtype=float), (len(rho),))
        dv_max = v_max + norm3(v_ref0)
        s_min = self.earliest_contact(r_ab, v_b, rho, v_max, dv_max)
        seg = self._segments(r_ab, v_b, v_ref0, rho, s_min, nearest_first=False)
        thr = seg.rho + seg.c * dv_max[seg.obs]
        d = seg.a1 - seg.a0
        lam = np.clip(-dot3(seg.a0, d)
                      / np.maximum(dot3(d, d), 1e-300), 0.0, 1.0)
        near = np.linalg.norm(seg.a0 + lam[:, None] * d, axis=1)
        keep = near - seg.h1 * v_max[seg.obs] < thr
        h0, h1, thr = seg.h0[keep], seg.h1[keep], thr[keep]
        if np.any(h0 < H_MIN_S):
            # within micrometres of contact: every velocity counts as inside
            return ConeSet.empty(contains_all=True)
        return ConeSet(-seg.a0[keep] / h0[:, None], thr / h0, -seg.a1[keep] / h1[:, None],
                       thr / h1)

    def _segments(self, r_ab, v_b, v_ref0, rho, s_min, nearest_first=True) -> _Segments:
        # a segment is needed only if its obstacle may be reached before the segment ends
        obs, seg = np.nonzero(self._t1[None, :] >= s_min[:, None])
        if nearest_first:
            # the candidates that the nearest obstacles exclude are not tested again
            order = np.argsort(s_min[obs], kind='stable')
            obs, seg = obs[order], seg[order]
        r, vb = r_ab[obs], v_b[obs]
        t0, t1 = self._t0[seg], self._t1[seg]
        a0 = r - t0[:, None] * vb - self._g0[seg, None] * v_ref0
        a1 = r - t1[:, None] * vb - self._g1[seg, None] * v_ref0
        return _Segments(a0, a1, self._h0[seg], self._h1[seg], self._c[seg], t1, rho[obs], obs)

    def evaluate(self, candidates, r_ab, v_b, v_ref0, rho, need_clearance=False,
                 clearance_from_s=0.0):
        """
        Test candidates against every obstacle in position space.

        Parameters
        ----------
        candidates : array_like, (N, 3)
            Candidate velocities [m/s].
        r_ab, v_b : numpy.ndarray, (M, 3)
            Relative positions (r_A - r_B) [m] and the obstacles' velocities [m/s].
        v_ref0 : array_like, (3,)
            The filter state vbar(t0).
        rho : numpy.ndarray, (M,)
            rho_AB plus the margin [m].
        need_clearance : bool
            Also return each candidate's clearance.
        clearance_from_s : float
            The clearance counts from this time on [s].

        Returns
        -------
        inside : numpy.ndarray of bool, (N,)
            Whether each candidate is in the conservative AVO of some obstacle.
        clearance : numpy.ndarray, (N,)
            With ``need_clearance``: a lower bound on the predicted minimum of distance - rho over
            ``[clearance_from_s, tau]`` [m], exact to the inflation where negative.

        """
        v_all = np.asarray(candidates, dtype=float).reshape(-1, 3)
        v_ref0 = np.asarray(v_ref0, dtype=float)
        n = len(v_all)
        inside = np.zeros(n, dtype=bool)
        clearance = np.full(n, np.inf)
        if len(r_ab) == 0 or n == 0:
            return (inside, clearance) if need_clearance else inside
        vv_all = dot3(v_all, v_all)
        dv_all = np.linalg.norm(v_all - v_ref0, axis=1)
        s_min = self.earliest_contact(r_ab, v_b, rho, float(np.sqrt(vv_all.max())),
                                      float(dv_all.max()))
        seg = self._segments(r_ab, v_b, v_ref0, rho, s_min)
        aa0 = dot3(seg.a0, seg.a0)
        aa1 = dot3(seg.a1, seg.a1)
        a01 = dot3(seg.a0, seg.a1)
        live = np.arange(n)
        lo = 0
        while lo < len(seg.h0) and len(live):
            chunk = max(1, _BLOCK_ELEMENTS // len(live))
            sl = slice(lo, lo + chunk)
            lo += chunk
            v, vv, dv = v_all[live], vv_all[live], dv_all[live]
            h0, h1 = seg.h0[sl, None], seg.h1[sl, None]
            av0, av1 = seg.a0[sl] @ v.T, seg.a1[sl] @ v.T
            p00 = aa0[sl, None] + 2.0 * h0 * av0 + (h0 * h0) * vv
            p11 = aa1[sl, None] + 2.0 * h1 * av1 + (h1 * h1) * vv
            p01 = a01[sl, None] + h1 * av0 + h0 * av1 + (h0 * h1) * vv
            pd = p01 - p00
            dd = np.maximum(p11 - 2.0 * p01 + p00, 1e-300)
            lam = np.clip(-pd / dd, 0.0, 1.0)
            dist2 = p00 + lam * (2.0 * pd + lam * dd)
            thr = seg.rho[sl, None] + seg.c[sl, None] * dv
            hit = dist2 < thr * thr
            hit_any = hit.any(axis=0)
            inside[live[hit_any]] = True
            if need_clearance:
                # distance - inflation - rho, per segment; its minimum over segments
                gap = np.sqrt(np.maximum(dist2, 0.0)) - thr
                gap[seg.t1[sl] < clearance_from_s] = np.inf
                gap = gap.min(axis=0)
                clearance[live] = np.minimum(clearance[live], gap)
            else:
                live = live[~hit_any]
        return (inside, clearance) if need_clearance else inside
