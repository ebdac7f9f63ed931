r"""
Three-dimensional acceleration-velocity obstacle (AVO) guidance, Section 3.2.

The AVO test
------------
Under the filter (8) and exact tracking, eq. (9), the position of the vehicle relative to
obstacle B, ``s = t - t0`` seconds after the decision, for a target velocity ``v`` is::

    p(s) = r_AB(t0) + s (v - v_B) + gamma(s) (v - vbar0),   gamma(s) = delta (exp(-s/delta) - 1)

(``gamma`` is the paper's g(t), renamed so as not to clash with gravity). ``v`` is in
AVO_AB^tau when ``|p(s)| < rho_AB`` for some s in (0, tau], eqs. (10)-(11). For the baseline the
measured velocity takes the place of ``vbar0`` (NOTES.md, correction 4).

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
which then picks the fastest way out.

Pruning, by ``|p(s) - r_AB| <= s (|v| + |v_B| + |v - vbar0|)`` (as ``|gamma(s)| <= s``): no
contact with obstacle B is possible before ``s_min = (|r_AB| - rho_AB - inflation) / (max|v| +
|v_B| + max|v - vbar0|)``. Segments that end before ``s_min`` are skipped, and so are obstacles
with ``s_min > tau``. This keeps the test exact in what it decides and cuts most of the chords of
the obstacles that are not close.

The minimiser (12)
------------------
``vcheck = argmin_{v in V_AV} |v^p - v|`` over V_AV = V \\ AVO_hat, V = {|v| <= v_max}.

* ``uniform`` (the paper): ``n_samples`` uniform samples of the ball V, plus v^p itself; the
  admissible sample closest to v^p wins.
* ``refined``: the same samples and the previous decision (warm start), then ``refine_rounds``
  rounds of ``refine_samples`` uniform samples in a ball around the incumbent whose radius halves
  each round, plus points of the segment from the incumbent to v^p (a bisection towards v^p).

Both draw from one seeded ``numpy.random.Generator``: a guidance object gives the same decisions
for the same seed and the same sequence of inputs.

When no sample is admissible (V_AV empty, or too thin for the samples), the decision is the
sample with the **largest predicted minimum clearance** from ``delta`` to ``tau`` (the least
penetration: min over obstacles and segments of ``distance - inflation - rho_AB``; ties broken by
closeness to v^p), and :class:`Decision` reports ``admissible=False`` with that clearance. Before
``delta`` the filter has not yet moved the vehicle much whatever vcheck is, so that part would
only tie the candidates. The decision never raises.

Preferred velocity: ``v^p = v_max * min(1, d / slowdown_radius) * (target - r) / d`` with d the
distance to the target: full speed towards the target, then a linear ramp to zero inside
``slowdown_radius`` (an exponential approach with time constant slowdown_radius / v_max).
"""

from dataclasses import dataclass
import math

import numpy as np

from .params import GuidanceParams

# Elements of one (obstacles x segments x candidates) block; caps peak memory near 20 MiB.
_BLOCK_ELEMENTS = 250_000


def gamma(s, delta_s):
    """Return the paper's g(t) of eq. (10): ``delta (exp(-s/delta) - 1)``, s = t - t0 >= 0."""
    return delta_s * (np.exp(-np.asarray(s, dtype=float) / delta_s) - 1.0)


def preferred_velocity(r, target, v_max_mps, slowdown_radius_m):
    """v^p: v_max towards the target, ramped down linearly inside ``slowdown_radius_m``."""
    e = np.asarray(target, dtype=float) - np.asarray(r, dtype=float)
    dist = float(np.linalg.norm(e))
    if dist < 1e-12:
        return np.zeros(3)
    return e / dist * (v_max_mps * min(1.0, dist / slowdown_radius_m))


def uniform_ball(rng: np.random.Generator, n: int, radius: float, centre=None):
    """``n`` samples uniform in the 3-D ball of ``radius`` around ``centre`` (default 0)."""
    direction = rng.standard_normal((n, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    points = direction * (radius * rng.random(n) ** (1.0 / 3.0))[:, None]
    return points if centre is None else points + np.asarray(centre, dtype=float)


def clip_to_ball(v, radius):
    """Scale rows of ``v`` whose norm exceeds ``radius`` back onto the sphere."""
    v = np.atleast_2d(np.asarray(v, dtype=float))
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    scale = np.where(norm > radius, radius / np.maximum(norm, 1e-300), 1.0)
    return v * scale


@dataclass(frozen=True)
class Decision:
    """
    One guidance decision.

    ``v_check``: the target velocity [m/s]; ``v_pref``: v^p [m/s]; ``admissible``: False when no
    admissible sample existed and the least-penetration fallback was used;
    ``predicted_clearance_m``: for a fallback, the predicted minimum of distance - rho_AB of
    ``v_check`` from delta to tau; inf for an admissible decision; ``n_candidates``:
    samples tested; ``n_obstacles``: obstacles left after pruning.
    """

    v_check: np.ndarray
    v_pref: np.ndarray
    admissible: bool
    predicted_clearance_m: float
    n_candidates: int
    n_obstacles: int


@dataclass(frozen=True)
class _Segments:
    """Active (obstacle, segment) pairs, flattened: row i is one segment of one obstacle."""

    a0: np.ndarray      # (P, 3) affine offsets at segment starts: point = a0 + h0 v
    a1: np.ndarray      # (P, 3) ... at segment ends
    h0: np.ndarray      # (P,) gains of v at segment starts
    h1: np.ndarray      # (P,)
    c: np.ndarray       # (P,) inflation per unit |v - vbar0| [s]
    t0: np.ndarray      # (P,) segment start times [s]
    t1: np.ndarray      # (P,) segment end times [s]
    rho: np.ndarray     # (P,) rho_AB + margin of the pair's obstacle [m]


class AvoTest:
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
        self.t_switch = t_s
        width = np.diff(self.breaks)
        self.c_chord = width ** 2 * np.exp(-self.breaks[:-1] / delta_s) / (8.0 * delta_s)
        self.c_tail = delta_s * math.exp(-t_s / delta_s)
        self.c_max = float(max(self.c_chord.max(initial=0.0), self.c_tail))

    def earliest_contact(self, r_ab, v_b, rho, speed_max, dv_max):
        """
        Bound from below the time of any contact with each obstacle (M,) [s].

        ``|p(s) - r_AB| <= s |v - v_B| + |gamma(s)| |v - vbar0| <= s (speed_max + |v_B| +
        dv_max)`` since ``|gamma(s)| <= s``; the test's inflation adds at most
        ``c_max dv_max``. Contact needs ``|p(s)| < rho`` plus that inflation.
        """
        gap = np.linalg.norm(r_ab, axis=1) - rho - self.c_max * dv_max
        rate = speed_max + np.linalg.norm(v_b, axis=1) + dv_max
        return np.maximum(gap, 0.0) / np.maximum(rate, 1e-12)

    def prune(self, r_ab, v_b, v_ref0, rho, v_max):
        """Return the indices of obstacles that may be reached within tau by any |v| <= v_max."""
        dv_max = v_max + float(np.linalg.norm(v_ref0))
        return np.flatnonzero(self.earliest_contact(r_ab, v_b, rho, v_max, dv_max)
                              <= self.tau_s)

    def _segments(self, r_ab, v_b, v_ref0, rho, s_min) -> _Segments:
        d = self.delta_s
        s = self.breaks
        g = gamma(s, d)
        # exact curve points a(s) + h(s) v on [0, t_s]
        a = (r_ab[:, None, :] - s[None, :, None] * v_b[:, None, :]
             - g[None, :, None] * v_ref0[None, None, :])
        h = s + g
        a0, a1, h0, h1 = [a[:, :-1]], [a[:, 1:]], [h[:-1]], [h[1:]]
        c, t0, t1 = [self.c_chord], [s[:-1]], [s[1:]]
        if self.tau_s > self.t_switch + 1e-12:
            st = np.array([self.t_switch, self.tau_s])
            at = (r_ab[:, None, :] + d * v_ref0[None, None, :]
                  - st[None, :, None] * v_b[:, None, :])
            ht = st - d
            a0.append(at[:, :-1])
            a1.append(at[:, 1:])
            h0.append(ht[:-1])
            h1.append(ht[1:])
            c.append([self.c_tail])
            t0.append(st[:-1])
            t1.append(st[1:])
        t0, t1 = np.concatenate(t0), np.concatenate(t1)
        # a segment is needed only if its obstacle may be reached before the segment ends
        active = t1[None, :] >= s_min[:, None]
        obs, seg = np.nonzero(active)
        # nearest obstacles first: the candidates they exclude are not tested again
        order = np.argsort(s_min[obs], kind='stable')
        obs, seg = obs[order], seg[order]
        a0, a1 = np.concatenate(a0, axis=1), np.concatenate(a1, axis=1)
        return _Segments(a0[obs, seg], a1[obs, seg], np.concatenate(h0)[seg],
                         np.concatenate(h1)[seg], np.concatenate(c)[seg], t0[seg], t1[seg],
                         rho[obs])

    def evaluate(self, candidates, r_ab, v_b, v_ref0, rho, need_clearance=False,
                 clearance_from_s=0.0):
        """
        Test candidates against every obstacle.

        ``candidates`` (N, 3); ``r_ab`` = r_A - r_B (M, 3); ``v_b`` (M, 3); ``v_ref0`` (3,);
        ``rho`` (M,) = rho_AB + margin. Returns ``inside`` (N,) bool, and with
        ``need_clearance`` also a lower bound on the predicted minimum of distance - rho (N,)
        over ``[clearance_from_s, tau]``, exact to the inflation where negative.
        """
        v_all = np.asarray(candidates, dtype=float).reshape(-1, 3)
        v_ref0 = np.asarray(v_ref0, dtype=float)
        n = len(v_all)
        inside = np.zeros(n, dtype=bool)
        clearance = np.full(n, np.inf)
        if len(r_ab) == 0 or n == 0:
            return (inside, clearance) if need_clearance else inside
        vv_all = np.einsum('nk,nk->n', v_all, v_all)
        dv_all = np.linalg.norm(v_all - v_ref0, axis=1)
        s_min = self.earliest_contact(r_ab, v_b, rho, float(np.sqrt(vv_all.max())),
                                      float(dv_all.max()))
        seg = self._segments(r_ab, v_b, v_ref0, rho, s_min)
        aa0 = np.einsum('pk,pk->p', seg.a0, seg.a0)
        aa1 = np.einsum('pk,pk->p', seg.a1, seg.a1)
        a01 = np.einsum('pk,pk->p', seg.a0, seg.a1)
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


class AvoGuidance:
    """AVO target-velocity selection (12) for one vehicle of radius ``vehicle_radius_m``."""

    def __init__(self, params: GuidanceParams, vehicle_radius_m: float):
        if not vehicle_radius_m > 0:
            raise ValueError(f'vehicle_radius_m must be > 0, got {vehicle_radius_m!r}')
        self.params = params
        self.vehicle_radius_m = float(vehicle_radius_m)
        self.test = AvoTest(params.delta_s, params.tau_s, params.chord_step_s)
        self.rng = np.random.default_rng(params.seed)
        self._previous = None

    def reset(self, seed=None):
        """Restart the sampler (from ``seed``, default the parameter); forget the warm start."""
        self.rng = np.random.default_rng(self.params.seed if seed is None else seed)
        self._previous = None

    def _relative(self, r, obs_pos, obs_vel, obs_radius):
        obs_pos = np.asarray(obs_pos, dtype=float).reshape(-1, 3)
        r_ab = np.asarray(r, dtype=float)[None, :] - obs_pos
        v_b = np.asarray(obs_vel, dtype=float).reshape(-1, 3)
        rho = (self.vehicle_radius_m + np.asarray(obs_radius, dtype=float).reshape(-1)
               + self.params.safety_margin_m)
        return r_ab, v_b, rho

    def inside_avo(self, candidates, r, v_ref0, obs_pos, obs_vel, obs_radius):
        """Whether each candidate (N, 3) lies in the (conservative) union of AVOs."""
        r_ab, v_b, rho = self._relative(r, obs_pos, obs_vel, obs_radius)
        return self.test.evaluate(candidates, r_ab, v_b, np.asarray(v_ref0, dtype=float), rho)

    def decide(self, r, v_ref0, target, obs_pos, obs_vel, obs_radius) -> Decision:
        """
        Select vcheck by (12).

        ``r``: position; ``v_ref0``: filter state vbar(t0), or v for the baseline; ``target``;
        obstacles: positions (M, 3), velocities (M, 3), radii (M,).
        """
        p = self.params
        v_ref0 = np.asarray(v_ref0, dtype=float)
        v_pref = preferred_velocity(r, target, p.v_max_mps, p.slowdown_radius_m)
        r_ab, v_b, rho = self._relative(r, obs_pos, obs_vel, obs_radius)
        keep = self.test.prune(r_ab, v_b, v_ref0, rho, p.v_max_mps)
        r_ab, v_b, rho = r_ab[keep], v_b[keep], rho[keep]

        def admissible(cands):
            return ~self.test.evaluate(cands, r_ab, v_b, v_ref0, rho)

        seeds = [v_pref[None, :]]
        if p.minimizer == 'refined' and self._previous is not None:
            seeds.append(clip_to_ball(self._previous, p.v_max_mps))
        seeds.append(uniform_ball(self.rng, p.n_samples, p.v_max_mps))
        cands = np.concatenate(seeds)
        ok = admissible(cands)
        n_tested = len(cands)
        if not ok.any():
            _, clearance = self.test.evaluate(cands, r_ab, v_b, v_ref0, rho,
                                              need_clearance=True,
                                              clearance_from_s=min(p.delta_s, p.tau_s))
            cost = np.linalg.norm(cands - v_pref, axis=1)
            top = clearance.max()
            best = np.flatnonzero(clearance >= top - 1e-12)
            pick = best[np.argmin(cost[best])]
            v_check = clip_to_ball(cands[pick], p.v_max_mps)[0]
            self._previous = v_check
            return Decision(v_check, v_pref, False, float(top), n_tested, len(keep))

        cost = np.linalg.norm(cands - v_pref, axis=1)
        cost[~ok] = np.inf
        best = cands[np.argmin(cost)]
        best_cost = float(cost.min())
        if p.minimizer == 'refined' and best_cost > 0.0:
            radius = 2.0 * p.v_max_mps * p.n_samples ** (-1.0 / 3.0)
            fractions = 0.5 ** np.arange(1, 7)
            for _ in range(p.refine_rounds):
                local = uniform_ball(self.rng, p.refine_samples, min(radius, best_cost), best)
                toward = best + fractions[:, None] * (v_pref - best)
                cands = clip_to_ball(np.concatenate([local, toward]), p.v_max_mps)
                n_tested += len(cands)
                cost = np.linalg.norm(cands - v_pref, axis=1)
                better = cost < best_cost
                if better.any():
                    cand_ok = np.zeros(len(cands), dtype=bool)
                    cand_ok[better] = admissible(cands[better])
                    if cand_ok.any():
                        cost[~cand_ok] = np.inf
                        i = int(np.argmin(cost))
                        best, best_cost = cands[i], float(cost[i])
                radius *= 0.5
                if best_cost == 0.0:
                    break
        v_check = clip_to_ball(best, p.v_max_mps)[0]
        self._previous = v_check
        return Decision(v_check, v_pref, True, math.inf, n_tested, len(keep))
