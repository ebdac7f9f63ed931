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

The minimiser (12)
------------------
``vcheck = argmin_{v in V_AV} |v^p - v|`` over V_AV = V \\ AVO_hat, V = {|v| <= v_max}.

* ``uniform`` (the paper): ``n_samples`` uniform samples of the ball V, plus v^p itself; the
  admissible sample closest to v^p wins.
* ``refined`` (default): v^p, then the previous decision (warm start), then geometric candidates
  built from the structure of the AVO: the foot of v^p on the boundary of each hull that contains
  it (the optimum when one hull is active) and, for each foot blocked by another hull, the nearest
  point to v^p outside both tangent half-spaces (the optimum when two hulls are active, to first
  order; a tangent half-space lies outside its convex hull). If none of these is admissible,
  ``n_samples`` uniform samples of V, nearest to v^p first. Then ``refine_rounds`` rounds of
  ``refine_samples`` samples in a ball around the incumbent whose radius halves each round, and
  points of the segment from the incumbent to v^p. See :class:`_RefinedSearch`.

Both draw from one seeded ``numpy.random.Generator``: a guidance object gives the same decisions
for the same seed and the same sequence of inputs. ``refined`` draws the samples of all its
rounds at the start of each decision (``standard_normal((rounds, samples, 3))``, then
``random((rounds, samples))``), whether or not a round uses them, then the uniform samples of V
only where it needs them: so the stream does not depend on how the search goes, and the
compiled kernel takes the draws and runs the whole search in one call.

When no candidate is admissible (V_AV empty, or too thin for the samples), the decision is the
candidate with the **largest predicted minimum clearance** from ``delta`` to ``tau`` (the least
penetration: min over obstacles and segments of ``distance - inflation - rho_AB``; ties broken by
closeness to v^p), and :class:`Decision` reports ``admissible=False`` with that clearance. Before
``delta`` the filter has not yet moved the vehicle much whatever vcheck is, so that part would
only tie the candidates. The decision never raises. With peer vehicles
(:mod:`avo_ismc.core.reciprocal`) the obstacles come first: if some tested candidate is
outside every obstacle's AVO, the fallback is the one of those with the least penetration of
the peers (as moving obstacles), since the peers give way and the obstacles do not.

Preferred velocity: ``v^p = v_max * min(1, d / slowdown_radius) * (target - r) / d`` with d the
distance to the target: full speed towards the target, then a linear ramp to zero inside
``slowdown_radius`` (an exponential approach with time constant slowdown_radius / v_max).
"""

from dataclasses import dataclass
import math

import numpy as np

from .dynamics import gamma
from .hulls import ConeSet, dot3
from .params import GuidanceParams
from .reciprocal import pair_constraints

# Elements of one (obstacles x segments x candidates) block; caps peak memory near 20 MiB.
_BLOCK_ELEMENTS = 250_000


def norm3(v) -> float:
    """
    Return the length of one 3-vector, its squares summed in order (as :func:`dot3`).

    ``np.linalg.norm`` of one vector is a BLAS dot product, which may use fused multiply-adds:
    its last bit can differ from the compiled kernel's, and the sliding mode's sign() turns a
    last bit into a different closed-loop run.
    """
    return math.sqrt(float(dot3(v, v)))


def preferred_velocity(r, target, v_max_mps, slowdown_radius_m):
    """v^p: v_max towards the target, ramped down linearly inside ``slowdown_radius_m``."""
    e = np.asarray(target, dtype=float) - np.asarray(r, dtype=float)
    dist = norm3(e)
    if dist < 1e-12:
        return np.zeros(3)
    return e / dist * (v_max_mps * min(1.0, dist / slowdown_radius_m))


def ball_points(normals, roots, radius: float, centre=None):
    """
    Map draws to points of the 3-D ball of ``radius`` around ``centre`` (default 0).

    ``normals``: (n, 3) standard normal draws (the directions); ``roots``: (n,) cube roots of
    uniform draws on [0, 1) (the radii, in units of ``radius``).
    """
    direction = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    points = direction * (radius * roots)[:, None]
    return points if centre is None else points + np.asarray(centre, dtype=float)


def uniform_ball(rng: np.random.Generator, n: int, radius: float, centre=None):
    """``n`` samples uniform in the 3-D ball of ``radius`` around ``centre`` (default 0)."""
    normals = rng.standard_normal((n, 3))
    return ball_points(normals, rng.random(n) ** (1.0 / 3.0), radius, centre)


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
    t1: np.ndarray      # (P,) segment end times [s]
    rho: np.ndarray     # (P,) rho_AB + margin of the pair's obstacle [m]
    obs: np.ndarray     # (P,) the obstacle of each row


# Candidates on a cone's boundary are moved this far outwards [m/s].
_PUSH_MPS = 1e-9
# Uniform samples are tested in chunks of this many, nearest to v^p first.
_SAMPLE_CHUNK = 100
# At most this many (foot, blocking cone) pairs per decision.
_MAX_PAIRS = 128
# Segments that start this close to s = 0 would map to balls of radius > rho / _H_MIN_S in
# velocity space; the test treats them as containing every velocity (see ConeSet).
_H_MIN_S = 1e-6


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
        dv_max = v_max + norm3(v_ref0)
        return np.flatnonzero(self.earliest_contact(r_ab, v_b, rho, v_max, dv_max)
                              <= self.tau_s)

    def cones(self, r_ab, v_b, v_ref0, rho, v_max) -> ConeSet:
        """
        Build the velocity-space form of the test for candidates with ``|v| <= v_max``.

        Segments that no ``|v| <= v_max`` can bring within their threshold are dropped
        (``dist(0, [a_0, a_1]) - h_1 v_max >= thr``, as ``|a_lambda + h_lambda v| >=
        |a_lambda| - h_1 |v|``), so what is left are the segments that V can reach.
        ``v_max`` is a number or one bound per obstacle (M,).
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
        if np.any(h0 < _H_MIN_S):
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


class AvoGuidance:
    """AVO target-velocity selection (12) for one vehicle of radius ``vehicle_radius_m``."""

    def __init__(self, params: GuidanceParams, vehicle_radius_m: float):
        if not vehicle_radius_m > 0:
            raise ValueError(f'vehicle_radius_m must be > 0, got {vehicle_radius_m!r}')
        self.params = params
        self.vehicle_radius_m = float(vehicle_radius_m)
        self.avo_test = ConservativeAvoTest(params.delta_s, params.tau_s, params.chord_step_s)
        self.rng = np.random.default_rng(params.seed)
        self._previous = None
        #: the kernel that decides, 'compiled' or 'numpy', and why it is not the one asked for
        self.kernel, self.kernel_note = _choose_kernel(params.kernel)
        self._table = None

    def with_params(self, params: GuidanceParams) -> 'AvoGuidance':
        """
        Return a guidance with new parameters that keeps this one's warm start.

        Its sampler starts again from ``params.seed``.
        """
        out = AvoGuidance(params, self.vehicle_radius_m)
        out._previous = self._previous
        return out

    def warm_start(self, v_check):
        """Set the decision the next one starts from (None: none), as after a decision."""
        self._previous = None if v_check is None else np.asarray(v_check, dtype=float)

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
        candidates = np.asarray(candidates, dtype=float).reshape(-1, 3)
        bound = float(np.linalg.norm(candidates, axis=1).max(initial=0.0)) * (1.0 + 1e-12)
        cones = self.avo_test.cones(r_ab, v_b, v_ref0, rho, max(bound, 1e-12))
        return cones.inside(candidates)

    def _peer_cones(self, r, v_ref0, peers):
        """
        Build the peers' part of the test: reciprocal half-spaces, or obstacles at 1.0.

        Returns ``(cones or None, (r_ab, v_b, rho))``: the second the peers as obstacles at
        their reference velocities, for the fallback's clearance (and the test at 1.0).
        A pair's rho adds both vehicles' margins (:mod:`avo_ismc.core.reciprocal`).
        """
        p = self.params
        r_ab, v_b, rho, bound = self._peer_states(r, v_ref0, peers)
        if bound is None:
            return None, (r_ab, v_b, rho)
        cones = pair_constraints(self.avo_test, r_ab, v_ref0 - v_b, rho, bound, v_ref0,
                                 p.reciprocity, p.v_max_mps)
        return cones, (r_ab, v_b, rho)

    def _peer_states(self, r, v_ref0, peers):
        """Return the peers relative to this vehicle: ``(r_ab, v_b, rho, bound or None)``."""
        p = self.params
        r_ab, v_b, _ = self._relative(r, peers.position, peers.reference_velocity,
                                      peers.radius)
        rho = self.vehicle_radius_m + peers.radius + 2.0 * p.safety_margin_m
        if p.reciprocity >= 1.0:
            return r_ab, v_b, rho, None
        bound = (2.0 * p.v_max_mps
                 + (norm3(v_ref0) + np.linalg.norm(v_b, axis=1)))
        return r_ab, v_b, rho, bound

    def decide(self, r, v_ref0, target, obs_pos, obs_vel, obs_radius, peers=None) -> Decision:
        """
        Select vcheck by (12).

        ``r``: position; ``v_ref0``: filter state vbar(t0), or v for the baseline; ``target``;
        obstacles: positions (M, 3), velocities (M, 3), radii (M,); ``peers``: other vehicles
        that run this guidance (:class:`~avo_ismc.core.reciprocal.Peers`), or None.
        """
        p = self.params
        v_ref0 = np.asarray(v_ref0, dtype=float)
        draws = self._refinement_draws()
        if self.kernel == 'compiled':
            decision = self._decide_compiled(r, v_ref0, target, obs_pos, obs_vel, obs_radius,
                                             peers, draws)
            if decision is not None:
                return decision
        v_pref = preferred_velocity(r, target, p.v_max_mps, p.slowdown_radius_m)
        r_ab, v_b, rho = self._relative(r, obs_pos, obs_vel, obs_radius)
        n_all_obstacles = len(rho)
        peer_cones = None
        if peers is not None and len(peers):
            peer_cones, (pr, pv, prho) = self._peer_cones(r, v_ref0, peers)
            r_ab, v_b, rho = (np.concatenate([r_ab, pr]), np.concatenate([v_b, pv]),
                              np.concatenate([rho, prho]))
        keep = self.avo_test.prune(r_ab, v_b, v_ref0, rho, p.v_max_mps)
        r_ab, v_b, rho = r_ab[keep], v_b[keep], rho[keep]
        if peer_cones is None:
            cones = self.avo_test.cones(r_ab, v_b, v_ref0, rho, p.v_max_mps)
        else:
            # the reciprocal half-spaces replace the peers' obstacle hulls; the fallback's
            # clearance below still counts the peers as moving obstacles
            n_obstacles = int(np.count_nonzero(keep < n_all_obstacles))
            obstacle_cones = self.avo_test.cones(r_ab[:n_obstacles], v_b[:n_obstacles], v_ref0,
                                                 rho[:n_obstacles], p.v_max_mps)
            cones = ConeSet.concatenate([obstacle_cones, peer_cones])
        if p.minimizer == 'uniform':
            cands = np.concatenate([v_pref[None], uniform_ball(self.rng, p.n_samples,
                                                               p.v_max_mps)])
            ok = ~cones.inside(cands)
            best, tested = None, [cands]
            if ok.any():
                cost = np.where(ok, np.linalg.norm(cands - v_pref, axis=1), np.inf)
                best = cands[np.argmin(cost)]
        else:
            best, tested = self._refined(cones, v_pref, draws)
        n_tested = sum(len(c) for c in tested)
        if best is None:
            split = None if peer_cones is None else (n_obstacles, obstacle_cones.inside)
            return self._fallback(np.concatenate(tested), v_pref, v_ref0, (r_ab, v_b, rho),
                                  split, n_tested, len(keep))
        return self._admissible(best, v_pref, n_tested, len(keep))

    def _refinement_draws(self):
        """
        Draw the samples of every refinement round: ``(normals (R, S, 3), roots (R, S))``.

        ``ball_points(normals[k], roots[k], ...)`` are round k's samples; None for the
        ``uniform`` minimiser, which has no rounds.
        """
        p = self.params
        if p.minimizer != 'refined':
            return None
        shape = (p.refine_rounds, p.refine_samples)
        normals = self.rng.standard_normal(shape + (3,))
        return normals, self.rng.random(shape) ** (1.0 / 3.0)

    def _admissible(self, best, v_pref, n_tested, n_kept) -> Decision:
        v_check = clip_to_ball(best, self.params.v_max_mps)[0]
        self._previous = v_check
        return Decision(v_check, v_pref, True, math.inf, n_tested, n_kept)

    def _fallback(self, cands, v_pref, v_ref0, relative, split, n_tested, n_kept) -> Decision:
        """
        Decide for the least penetration among the tested candidates ``cands``.

        ``relative``: ``(r_ab, v_b, rho)`` of the obstacles (then the peers) left by pruning;
        ``split``: None, or with peers ``(n_obstacles, inside)``, the obstacles' rows and the
        membership test of their hulls alone.
        """
        p = self.params
        r_ab, v_b, rho = relative
        rows = slice(None)
        if split is not None:
            # obstacles do not give way and peers do: keep out of every obstacle's AVO if
            # a tested candidate can, and among those take the least penetration of the
            # peers (as moving obstacles); only if none can, the least of everything
            n_obstacles, inside_obstacles = split
            free = ~inside_obstacles(cands)
            if free.any():
                cands, rows = cands[free], slice(n_obstacles, None)
        _, clearance = self.avo_test.evaluate(cands, r_ab[rows], v_b[rows], v_ref0,
                                              rho[rows], need_clearance=True,
                                              clearance_from_s=min(p.delta_s, p.tau_s))
        cost = np.linalg.norm(cands - v_pref, axis=1)
        top = clearance.max()
        near_top = np.flatnonzero(clearance >= top - 1e-12)
        v_check = clip_to_ball(cands[near_top[np.argmin(cost[near_top])]], p.v_max_mps)[0]
        self._previous = v_check
        return Decision(v_check, v_pref, False, float(top), n_tested, n_kept)

    def _decide_compiled(self, r, v_ref0, target, obs_pos, obs_vel, obs_radius, peers, draws):
        """
        :meth:`decide` through :mod:`avo_ismc.core.kernel`, or None to leave it to numpy.

        ``draws``: the rounds' samples, drawn already (:meth:`_refinement_draws`). None comes
        before any other draw, so the numpy path that follows consumes the sampler's stream as
        it would have alone: where every velocity is inside (a segment within ``_H_MIN_S`` of
        contact, for obstacles or peers).
        """
        p, t = self.params, self.avo_test
        if self._table is None:
            self._table = _kernel.segment_table(t)
        r, v_ref0, target = _plain(r), _plain(v_ref0), _plain(target)
        obs_pos, obs_vel = _plain(obs_pos).reshape(-1, 3), _plain(obs_vel).reshape(-1, 3)
        obs_radius = _plain(obs_radius).reshape(-1)
        if len(obs_radius) not in (1, len(obs_pos)):
            raise ValueError(f'{len(obs_radius)} obstacle radii for {len(obs_pos)} obstacles')
        radius, margin = self.vehicle_radius_m, p.safety_margin_m
        extra, peer_rows = _kernel.NO_ROWS, None
        if peers is not None and len(peers):
            pr, pv, prho, bound = self._peer_states(r, v_ref0, peers)
            if bound is None:
                # reciprocity 1: the peers are moving obstacles, pruned and built with them
                rho = radius + np.broadcast_to(obs_radius, (len(obs_pos),)) + margin
                obs_pos = np.concatenate([obs_pos, np.reshape(peers.position, (-1, 3))])
                obs_vel = np.concatenate([obs_vel, pv])
                obs_radius = np.concatenate([rho, prho])
                radius, margin = 0.0, 0.0      # rho is complete: 0 + rho + 0 is rho
            else:
                everything, extra = _kernel.peer_rows(pr, v_ref0 - pv, prho, bound, v_ref0,
                                                      p.reciprocity, p.v_max_mps, t.tau_s,
                                                      t.c_max, self._table)
                if everything:
                    return None
                peer_rows = (pr, pv, prho)
        previous = self._previous
        normals, roots = _NO_DRAWS if draws is None else draws
        status, best, v_pref, cost, near, n_tested, tested, kept, cones = _kernel.start(
            r, target, p.v_max_mps, p.slowdown_radius_m, v_ref0, obs_pos, obs_vel, obs_radius,
            radius, margin, _ZERO3 if previous is None else _plain(previous),
            previous is not None, t.tau_s, t.c_max, self._table, extra, draws is not None,
            normals, roots)
        if status < 0:
            return None
        peer_kept = None
        if peer_rows is not None:
            # the peers left by pruning: counted in n_obstacles, and the fallback's rows
            peer_kept = t.prune(peer_rows[0], peer_rows[1], v_ref0, peer_rows[2], p.v_max_mps)
        n_kept = len(kept) + (0 if peer_kept is None else len(peer_kept))
        if status == 0:
            self._previous = best
            return Decision(best, v_pref, True, math.inf, n_tested, n_kept)

        def fallback(cands, n_tested):
            rho = radius + np.broadcast_to(obs_radius, (len(obs_pos),)) + margin
            relative = (r - obs_pos[kept], obs_vel[kept], rho[kept])
            split = None
            if peer_rows is not None:
                relative = tuple(np.concatenate([a, b[peer_kept]])
                                 for a, b in zip(relative, peer_rows))
                obstacles = cones[:len(cones) - len(extra)]
                every = np.arange(len(obstacles))
                split = (len(kept), lambda v: _kernel.inside_any(obstacles, every, v))
            return self._fallback(cands, v_pref, v_ref0, relative, split, n_tested, n_kept)

        if status == 3:
            # the uniform minimiser
            cands = np.concatenate([v_pref[None], uniform_ball(self.rng, p.n_samples,
                                                               p.v_max_mps)])
            i = _kernel.nearest_admissible(cones, cands, v_pref)
            if i < 0:
                return fallback(cands, len(cands))
            return self._admissible(cands[i], v_pref, len(cands), n_kept)
        # status 2: no incumbent yet; uniform samples of V, then the rounds
        samples = uniform_ball(self.rng, p.n_samples, p.v_max_mps)
        cost, near, n = _kernel.search_samples(cones, samples, v_pref, best, cost, near)
        n_tested += n
        if cost == math.inf:
            ordered = samples[np.argsort(np.linalg.norm(samples - v_pref, axis=1))]
            return fallback(np.concatenate([tested, ordered]), n_tested)
        v_check, _, n = _kernel.search_refine(cones, normals, roots, v_pref, best, cost, near,
                                              p.v_max_mps)
        self._previous = v_check
        return Decision(v_check, v_pref, True, math.inf, n_tested + n, n_kept)

    def _refined(self, cones: ConeSet, v_pref, draws):
        """
        Run the ``refined`` minimiser; return ``(best or None, [candidate arrays tested])``.

        ``draws``: the samples of the refinement rounds (:meth:`_refinement_draws`).

        1. v^p and the previous decision (warm start).
        2. The foot of v^p on the boundary of every cone that contains it, and the points
           outside two tangent half-spaces (:meth:`_RefinedSearch.project_out`).
        3. If none of these is admissible, ``n_samples`` uniform samples of V.
        4. ``refine_rounds`` rounds of local samples (:meth:`_RefinedSearch.refine`).
        """
        p = self.params
        seeds = [v_pref]
        if self._previous is not None:
            seeds.append(clip_to_ball(self._previous, p.v_max_mps)[0])
        seeds = np.array(seeds)
        search = _RefinedSearch(cones, v_pref, p.v_max_mps)
        search.tested.append(seeds)
        blocking = cones.inside_matrix(seeds)
        ok = ~blocking.any(axis=1)
        if ok[0]:
            return v_pref, search.tested
        search.consider(seeds, ok)
        if not cones.contains_all:
            search.project_out(cones, np.flatnonzero(blocking[0]))
        if search.best is None:
            search.sample(uniform_ball(self.rng, p.n_samples, p.v_max_mps))
        if search.best is None:
            return None, search.tested
        search.refine(*draws)
        return search.best, search.tested


class _RefinedSearch:
    """
    One ``refined`` search of (12): the incumbent, its cost, and the hulls that still matter.

    Once there is an incumbent at distance D from v^p, only candidates closer than D are
    tested, and only against the cones that come closer than D to v^p (``near``).
    """

    def __init__(self, cones: ConeSet, v_pref, v_max):
        self.v_pref, self.v_max = v_pref, v_max
        self.best, self.cost, self.near = None, math.inf, cones
        self.tested = []

    def consider(self, cands, admissible):
        """Take the admissible candidate nearest to v^p as incumbent if it beats the current."""
        if admissible.any():
            cost = np.where(admissible, np.linalg.norm(cands - self.v_pref, axis=1), np.inf)
            i = int(np.argmin(cost))
            if cost[i] < self.cost:
                self.best, self.cost = cands[i], float(cost[i])
                self.near = self.near.subset(self.near.distance_lower_bound(self.v_pref)
                                             < cost[i])

    def test(self, cands):
        """Test the candidates closer than the incumbent against the hulls near v^p."""
        cands = cands[np.linalg.norm(cands - self.v_pref, axis=1) < self.cost]
        if len(cands):
            self.tested.append(cands)
            self.consider(cands, ~self.near.inside(cands))

    def project_out(self, cones: ConeSet, containing):
        """
        Test the foot of v^p on each cone that contains it, then the two-cone points.

        A foot is the optimum when one cone is active. For each foot blocked by another cone,
        the nearest point to v^p outside both tangent half-spaces is the optimum when two
        cones are active, to first order (a tangent half-space lies outside its convex cone).
        """
        v_pref = self.v_pref
        feet, normals = cones.project(np.repeat(v_pref[None], len(containing), 0), containing)
        first = clip_to_ball(feet + _PUSH_MPS * normals, self.v_max)
        cost = np.linalg.norm(first - v_pref, axis=1)
        order = np.argsort(cost)[:np.count_nonzero(cost < self.cost)]
        first, feet, normals = first[order], feet[order], normals[order]
        if not len(first):
            return
        near = self.near
        inside = near.inside_matrix(first)
        self.tested.append(first)
        self.consider(first, ~inside.any(axis=1))
        # pairs of the nearest feet first (np.nonzero is row-major)
        i, j = np.nonzero(inside)
        i, j = i[:_MAX_PAIRS], j[:_MAX_PAIRS]
        if len(i):
            feet2, normals2 = near.project(first[i], j)
            n1, n2 = normals[i], normals2
            x, valid = _nearest_outside_two_halfspaces(
                v_pref, n1, dot3(n1, feet[i]),
                n2, dot3(n2, feet2))
            self.test(clip_to_ball(x[valid] + _PUSH_MPS * (n1[valid] + n2[valid]),
                                   self.v_max))

    def sample(self, cands):
        """Test uniform samples, nearest to v^p first (an admissible chunk bounds the rest)."""
        cands = cands[np.argsort(np.linalg.norm(cands - self.v_pref, axis=1))]
        for lo in range(0, len(cands), _SAMPLE_CHUNK):
            self.test(cands[lo:lo + _SAMPLE_CHUNK])

    def refine(self, normals, roots):
        """
        Local rounds around the incumbent, in a ball whose radius halves each round.

        Round k's samples are ``ball_points(normals[k], roots[k])`` (draws of
        :meth:`AvoGuidance._refinement_draws`). Each round also tests points of the segment
        from the incumbent to v^p.
        """
        radius = min(self.cost, 0.25 * self.v_max)
        fractions = 0.5 ** np.arange(1, 7)
        for k in range(len(roots)):
            best = self.best
            if self.cost == 0.0:
                break
            local = ball_points(normals[k], roots[k], radius, best)
            toward = best + fractions[:, None] * (self.v_pref - best)
            self.test(clip_to_ball(np.concatenate([local, toward]), self.v_max))
            radius *= 0.5


def _nearest_outside_two_halfspaces(o, n1, b1, n2, b2):
    """
    Nearest point to ``o`` of ``{v : n1.v >= b1, n2.v >= b2}`` for rows of unit normals.

    Returns ``(points (K, 3), valid (K,))``; invalid where the planes are parallel and both
    constraints bind.
    """
    g1 = b1 - dot3(n1, o)
    g2 = b2 - dot3(n2, o)
    x1 = o + np.maximum(g1, 0.0)[:, None] * n1
    x2 = o + np.maximum(g2, 0.0)[:, None] * n2
    ok1 = dot3(n2, x1) >= b2
    ok2 = dot3(n1, x2) >= b1
    c = dot3(n1, n2)
    det = 1.0 - c * c
    safe = np.maximum(det, 1e-12)
    alpha = (g1 - c * g2) / safe
    beta = (g2 - c * g1) / safe
    line = o + alpha[:, None] * n1 + beta[:, None] * n2
    x = np.where(ok1[:, None], x1, np.where(ok2[:, None], x2, line))
    return x, ok1 | ok2 | (det > 1e-9)


_kernel = None
_ZERO3 = np.zeros(3)
_NO_DRAWS = (np.zeros((0, 1, 3)), np.zeros((0, 1)))


def _plain(x):
    """
    Return ``x`` as a C-contiguous, writable float array, copied only if it is not one.

    numba compiles a kernel once per argument type, and read-only or strided arrays (a
    message's buffer, a column) are other types: they would compile anew, for seconds, in the
    middle of a run.
    """
    x = np.ascontiguousarray(x, dtype=float)
    return x if x.flags.writeable else x.copy()


def _choose_kernel(asked):
    """Return ``(kernel, note)``: the compiled kernel if asked and it loads, else numpy."""
    global _kernel
    if asked != 'compiled':
        return 'numpy', None
    if _kernel is None:
        from . import kernel
        if not kernel.AVAILABLE:
            return 'numpy', f'the compiled kernel is not available, numpy decides: ' \
                            f'{kernel.UNAVAILABLE_REASON}'
        _kernel = kernel
    return 'compiled', None
