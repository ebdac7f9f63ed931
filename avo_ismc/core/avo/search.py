r"""
The minimisers of (12): samplers, the refined search, the least-penetration fallback.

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
  points of the segment from the incumbent to v^p. See :class:`RefinedSearch`.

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

With ``rescue_empty`` (the realtime guidance) an empty search first tries :func:`rescue`, from
the previous decision and from v^p: the optimum of (12) can have three active hulls in 3-D, or
two and the speed bound, and the geometric candidates above reach two hulls from v^p.
"""

import itertools
import math

import numpy as np

from .hulls import ConeSet, dot3

# Candidates on a cone's boundary are moved this far outwards [m/s].
PUSH_MPS = 1e-9
# Uniform samples are tested in chunks of this many, nearest to v^p first.
SAMPLE_CHUNK = 100
# At most this many (foot, blocking cone) pairs per decision.
MAX_PAIRS = 128
# A rescue keeps at most this many tangent half-spaces.
RESCUE_PLANES = 6


def ball_points(normals, roots, radius: float, centre=None):
    """
    Map draws to points of the 3-D ball of ``radius`` around ``centre``.

    Parameters
    ----------
    normals : numpy.ndarray, (n, 3)
        Standard normal draws: the directions.
    roots : numpy.ndarray, (n,)
        Cube roots of uniform draws on [0, 1): the radii, in units of ``radius``.
    radius : float
        The ball's radius [m/s].
    centre : array_like, (3,), optional
        The ball's centre (default the origin).

    Returns
    -------
    numpy.ndarray, (n, 3)
        The points, uniform in the ball when the draws are.

    """
    direction = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    points = direction * (radius * roots)[:, None]
    return points if centre is None else points + np.asarray(centre, dtype=float)


def ball_draws(rng: np.random.Generator, shape):
    """
    Draw what :func:`ball_points` maps to points of a ball, for ``shape`` points.

    Parameters
    ----------
    rng : numpy.random.Generator
        The stream: ``standard_normal(shape + (3,))``, then ``random(shape)``.
    shape : tuple of int
        The points' shape: ``(n,)``, or ``(rounds, samples)`` for the refinement.

    Returns
    -------
    normals : numpy.ndarray, shape + (3,)
        The directions.
    roots : numpy.ndarray, shape
        The cube roots of the uniform draws, by numpy's power, which the compiled kernel takes
        as they are (the C library's differs in the last bit).

    """
    normals = rng.standard_normal(tuple(shape) + (3,))
    return normals, rng.random(shape) ** (1.0 / 3.0)


def uniform_ball(rng: np.random.Generator, n: int, radius: float, centre=None):
    """
    Draw ``n`` points uniform in the 3-D ball of ``radius`` around ``centre``.

    Parameters
    ----------
    rng : numpy.random.Generator
        The stream (:func:`ball_draws`).
    n : int
        How many points.
    radius, centre
        As :func:`ball_points` takes them.

    Returns
    -------
    numpy.ndarray, (n, 3)
        The points (:func:`ball_points` of the draws).

    """
    return ball_points(*ball_draws(rng, (n,)), radius, centre)


def clip_to_ball(v, radius):
    """
    Scale the rows whose norm exceeds ``radius`` back onto the sphere.

    Parameters
    ----------
    v : array_like, (N, 3) or (3,)
        Velocities [m/s].
    radius : float
        The speed bound [m/s].

    Returns
    -------
    numpy.ndarray, (N, 3)
        The rows inside the ball unchanged, the others on its sphere.

    """
    v = np.atleast_2d(np.asarray(v, dtype=float))
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    scale = np.where(norm > radius, radius / np.maximum(norm, 1e-300), 1.0)
    return v * scale


class RefinedSearch:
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
        """
        Take the admissible candidate nearest to v^p as incumbent if it beats the current one.

        Parameters
        ----------
        cands : numpy.ndarray, (N, 3)
            Candidates.
        admissible : numpy.ndarray of bool, (N,)
            Which of them are outside every hull.

        """
        if admissible.any():
            cost = np.where(admissible, np.linalg.norm(cands - self.v_pref, axis=1), np.inf)
            i = int(np.argmin(cost))
            if cost[i] < self.cost:
                self.best, self.cost = cands[i], float(cost[i])
                self.near = self.near.subset(self.near.distance_lower_bound(self.v_pref)
                                             < cost[i])

    def test(self, cands):
        """
        Test the candidates closer to v^p than the incumbent against the hulls near v^p.

        Parameters
        ----------
        cands : numpy.ndarray, (N, 3)
            Candidates; those that could beat the incumbent are recorded as tested.

        """
        cands = cands[np.linalg.norm(cands - self.v_pref, axis=1) < self.cost]
        if len(cands):
            self.tested.append(cands)
            self.consider(cands, ~self.near.inside(cands))

    def project_out(self, cones: ConeSet, containing):
        """
        Test the foot of v^p on each cone that contains it, then the two-cone points.

        A foot is the optimum when one cone is active. For each foot blocked by another cone, the
        nearest point to v^p outside both tangent half-spaces is the optimum when two cones are
        active, to first order (a tangent half-space lies outside its convex cone).

        Parameters
        ----------
        cones : ConeSet
            Every hull of the decision.
        containing : numpy.ndarray of int
            The cones that contain v^p.

        """
        v_pref = self.v_pref
        feet, normals = cones.project(np.repeat(v_pref[None], len(containing), 0), containing)
        first = clip_to_ball(feet + PUSH_MPS * normals, self.v_max)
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
        i, j = i[:MAX_PAIRS], j[:MAX_PAIRS]
        if len(i):
            feet2, normals2 = near.project(first[i], j)
            n1, n2 = normals[i], normals2
            x, valid = nearest_outside_two_halfspaces(
                v_pref, n1, dot3(n1, feet[i]),
                n2, dot3(n2, feet2))
            self.test(clip_to_ball(x[valid] + PUSH_MPS * (n1[valid] + n2[valid]),
                                   self.v_max))

    def sample(self, cands):
        """
        Test uniform samples, nearest to v^p first (an admissible chunk bounds the rest).

        Parameters
        ----------
        cands : numpy.ndarray, (N, 3)
            The samples, tested in chunks of ``SAMPLE_CHUNK``.

        """
        cands = cands[np.argsort(np.linalg.norm(cands - self.v_pref, axis=1))]
        for lo in range(0, len(cands), SAMPLE_CHUNK):
            self.test(cands[lo:lo + SAMPLE_CHUNK])

    def refine(self, normals, roots):
        """
        Run local rounds around the incumbent, in a ball whose radius halves each round.

        Each round also tests points of the segment from the incumbent to v^p. A round is skipped,
        its draws unused, once the incumbent is v^p itself.

        Parameters
        ----------
        normals : numpy.ndarray, (R, S, 3)
            Standard normal draws of the R rounds (``AvoGuidance.refinement_draws``).
        roots : numpy.ndarray, (R, S)
            Cube roots of uniform draws of the R rounds: round k's samples are
            ``ball_points(normals[k], roots[k], ...)``.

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


def nearest_outside_two_halfspaces(o, n1, b1, n2, b2):
    """
    Return the nearest point to ``o`` of ``{v : n1.v >= b1, n2.v >= b2}``, row by row.

    Parameters
    ----------
    o : numpy.ndarray, (3,)
        The point (v^p).
    n1, n2 : numpy.ndarray, (K, 3)
        Unit normals of the two half-spaces of each row.
    b1, b2 : numpy.ndarray, (K,)
        Their offsets.

    Returns
    -------
    points : numpy.ndarray, (K, 3)
        The nearest point of each intersection.
    valid : numpy.ndarray of bool, (K,)
        False where the planes are parallel and both constraints bind.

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


def refined_minimum(cones: ConeSet, v_pref, previous, v_max, draws, rng, n_samples,
                    rescue_empty=False):
    """
    Run the ``refined`` minimiser of (12).

    1. v^p and the previous decision (warm start).
    2. The foot of v^p on the boundary of every cone that contains it, and the points outside
       two tangent half-spaces (:meth:`RefinedSearch.project_out`).
    3. If none of these is admissible, ``n_samples`` uniform samples of V.
    3a. With ``rescue_empty``, if none of those either: :func:`rescue` from the previous decision,
       then from v^p.
    4. The rounds of local samples (:meth:`RefinedSearch.refine`).

    Parameters
    ----------
    cones : ConeSet
        Every hull of the decision (obstacles, then peers).
    v_pref : numpy.ndarray, (3,)
        The preferred velocity v^p [m/s].
    previous : numpy.ndarray, (3,) or None
        The last decision (the warm start).
    v_max : float
        The speed bound [m/s].
    draws : tuple of numpy.ndarray
        The rounds' samples, ``(normals (R, S, 3), roots (R, S))``.
    rng : numpy.random.Generator
        The stream of the uniform samples of step 3, drawn only if step 2 finds nothing.
    n_samples : int
        How many uniform samples.
    rescue_empty : bool
        Whether step 3a runs.

    Returns
    -------
    best : numpy.ndarray, (3,) or None
        The admissible velocity nearest v^p that the search found, or None.
    tested : list of numpy.ndarray
        The candidate arrays tested, in order (for the fallback).

    """
    seeds = [v_pref]
    if previous is not None:
        seeds.append(clip_to_ball(previous, v_max)[0])
    seeds = np.array(seeds)
    search = RefinedSearch(cones, v_pref, v_max)
    search.tested.append(seeds)
    blocking = cones.inside_matrix(seeds)
    ok = ~blocking.any(axis=1)
    if ok[0]:
        return v_pref, search.tested
    search.consider(seeds, ok)
    if not cones.contains_all:
        search.project_out(cones, np.flatnonzero(blocking[0]))
    if search.best is None:
        search.sample(uniform_ball(rng, n_samples, v_max))
    if search.best is None and rescue_empty:
        rescue_into(search, cones, seeds[::-1], v_max)
    if search.best is None:
        return None, search.tested
    search.refine(*draws)
    return search.best, search.tested


def rescue_into(search: RefinedSearch, cones: ConeSet, seeds, v_max):
    """
    Run step 3a of :func:`refined_minimum`: the first point :func:`rescue` finds from ``seeds``.

    A point found is recorded as tested and becomes the incumbent of ``search``.

    Parameters
    ----------
    search : RefinedSearch
        The search to rescue.
    cones : ConeSet
        Every hull of the decision.
    seeds : sequence of numpy.ndarray, (3,)
        Where to start, in the order tried (the previous decision first: the sliver is near it).
    v_max : float
        The speed bound [m/s].

    Returns
    -------
    bool
        Whether a point was found.

    """
    if cones.contains_all:
        return False
    for seed in seeds:
        found = rescue(cones, seed, v_max)
        if found is not None:
            search.tested.append(found[None])
            search.consider(found[None], np.ones(1, dtype=bool))
            return True
    return False


def rescue(cones: ConeSet, seed, v_max):
    """
    Return a velocity of the speed ball outside every cone, near ``seed``, or None.

    The last resort of a search whose candidates were all inside: the admissible set can be a
    sliver that samples miss. Where three peers' reciprocal half-spaces bind at once near the
    speed bound (a realtime swap of 4 vehicles, the peers' states 20 ms old), 600 uniform
    samples of the ball found none of it and 2,000,000 found 25. Each round projects the point
    onto the nearest boundary of the cones that still contain it, adds the tangent half-space
    there (which lies outside its convex cone) to those kept, and moves to the point nearest
    ``seed`` of all of them within the ball (:func:`nearest_in_halfspaces`), until no cone
    contains it, for at most :data:`RESCUE_PLANES` rounds.

    Parameters
    ----------
    cones : ConeSet
        Every hull of the decision.
    seed : numpy.ndarray, (3,)
        Where to start (the previous decision, v^p).
    v_max : float
        The speed bound [m/s].

    Returns
    -------
    numpy.ndarray, (3,) or None
        The velocity, tested outside every cone, or None.

    """
    origin = clip_to_ball(np.asarray(seed, dtype=float), v_max)[0]
    point = origin
    normals, offsets = [], []
    for _ in range(RESCUE_PLANES):
        blocking = np.flatnonzero(cones.inside_matrix(point[None])[0])
        if not len(blocking):
            return point
        feet, outward = cones.project(np.repeat(point[None], len(blocking), 0), blocking)
        k = int(np.argmin(np.linalg.norm(feet - point, axis=1)))
        normals.append(outward[k])
        offsets.append(float(outward[k] @ feet[k]))
        found = nearest_in_halfspaces(origin, np.array(normals), np.array(offsets), v_max)
        if found is None:
            return None
        point, active = found
        point = clip_to_ball(point + PUSH_MPS * active.sum(axis=0), v_max)[0]
    return None if cones.inside_matrix(point[None])[0].any() else point


def nearest_in_halfspaces(o, normals, offsets, radius):
    """
    Return the point nearest ``o`` of ``{v : n_i . v >= b_i, |v| <= radius}``, and what binds.

    A convex problem in 3-D: at its optimum at most three planes bind, or the sphere and at most
    two planes. Every such set is tried: the projection of ``o`` on the planes (their affine
    intersection), or the point nearest ``o`` of the sphere cut by them (a circle, or the two
    points of a line); the nearest of those that satisfy every constraint is the optimum.

    Parameters
    ----------
    o : numpy.ndarray, (3,)
        The point, in the ball.
    normals : numpy.ndarray, (m, 3)
        Unit normals.
    offsets : numpy.ndarray, (m,)
        The offsets b_i.
    radius : float
        The ball's radius.

    Returns
    -------
    tuple or None
        ``(point (3,), the normals of the planes that bind (a, 3))``, or None if nothing
        satisfies every constraint.

    """
    tol = 1e-12

    def feasible(x):
        return np.all(normals @ x >= offsets - tol) and x @ x <= radius * radius * (1 + tol)

    if feasible(o):
        return o, normals[:0]
    best, best_d = None, math.inf
    m = len(offsets)
    for size in range(1, min(3, m) + 1):
        for rows in itertools.combinations(range(m), size):
            n, b = normals[list(rows)], offsets[list(rows)]
            gram = n @ n.T
            if abs(np.linalg.det(gram)) < 1e-12:
                continue
            # on every plane of the set: the affine projection, then the sphere's cut
            lam = np.linalg.solve(gram, b - n @ o)
            x = o + lam @ n
            points = [x]
            if size < 3:
                # the nearest point of the set's planes to the origin, and the sphere's cut
                centre = np.linalg.solve(gram, b) @ n
                left = radius * radius - centre @ centre
                if left > 0.0:
                    along = x - centre
                    if size == 1:
                        length = np.linalg.norm(along)
                        if length > 1e-15:
                            points.append(centre + math.sqrt(left) * along / length)
                    else:
                        line = np.cross(n[0], n[1])
                        line /= np.linalg.norm(line)
                        points += [centre + math.sqrt(left) * line,
                                   centre - math.sqrt(left) * line]
            for x in points:
                d = float(np.linalg.norm(x - o))
                if d < best_d and feasible(x):
                    best, best_d = (x, n), d
    return best


#: a pruned fallback first bounds every candidate's clearance with the nearest obstacles...
PRUNE_NEAREST = 2
#: ...then evaluates the most promising candidates in batches of this many
PRUNE_BATCH = 64


def _clearances(avo_test, cands, r_ab, v_b, v_ref0, rho, clearance_from_s, prune,
                clearance=None):
    """
    Return ``(candidates, clearances)``: every candidate's, or (``prune``) those that can win.

    Pruned, the clearance over the :data:`PRUNE_NEAREST` nearest obstacles bounds each
    candidate's from above (a minimum over fewer segments); the candidates are then evaluated
    against everything in batches, the highest bound first, until no bound left is within
    1e-12 of the best clearance found: a candidate left out cannot be among the near-top ones.
    The choice is the unpruned one; only the products' rounding in the last bit may differ, so
    lockstep, which must equal the in-process reference, does not prune.
    """
    if clearance is None:
        def clearance(c, r_ab, v_b, v_ref0, rho, clearance_from_s):
            return avo_test.evaluate(c, r_ab, v_b, v_ref0, rho, need_clearance=True,
                                     clearance_from_s=clearance_from_s)[1]

    def full(c):
        return clearance(c, r_ab, v_b, v_ref0, rho, clearance_from_s)

    if not prune or len(cands) <= PRUNE_BATCH or len(r_ab) <= PRUNE_NEAREST:
        return cands, full(cands)
    near = np.argsort(np.linalg.norm(r_ab, axis=1) - rho, kind='stable')[:PRUNE_NEAREST]
    bound = clearance(cands, r_ab[near], v_b[near], v_ref0, rho[near], clearance_from_s)
    order = np.argsort(-bound, kind='stable')
    chosen, clearances, best = [], [], -np.inf
    for start in range(0, len(order), PRUNE_BATCH):
        batch = order[start:start + PRUNE_BATCH]
        batch = batch[bound[batch] >= best - 1e-12]
        if not len(batch):
            break           # the bounds only fall from here on
        c = full(cands[batch])
        chosen.append(batch)
        clearances.append(c)
        best = max(best, float(c.max()))
    chosen = np.concatenate(chosen)
    return cands[chosen], np.concatenate(clearances)


def least_penetration(avo_test, cands, v_pref, v_ref0, relative, split, clearance_from_s,
                      prune=False, clearance=None):
    """
    Return the tested candidate of least penetration, and its predicted clearance.

    Obstacles do not give way and peers do: if a candidate keeps out of every obstacle's AVO,
    the least penetration of the peers (as moving obstacles) among those wins; only if none
    can, the least of everything. Ties go to the candidate nearest v^p. ``prune`` evaluates only
    the candidates that can win (:func:`_clearances`; realtime decisions).

    Parameters
    ----------
    avo_test : ConservativeAvoTest
        The test whose p-space form gives the clearances.
    cands : numpy.ndarray, (N, 3)
        The candidates tested.
    v_pref, v_ref0 : numpy.ndarray, (3,)
        v^p, and the filter state vbar(t0) (the measured velocity for the baseline).
    relative : tuple of numpy.ndarray
        ``(r_ab, v_b, rho)`` of the obstacles, then the peers, left by pruning.
    split : tuple or None
        With peers, ``(n_obstacles, inside)``: the obstacles' rows, and the membership test of
        their hulls alone.
    clearance_from_s : float
        The clearance is the predicted minimum of distance - rho from then to tau [s].
    prune : bool
        Evaluate only the candidates that can win (the same choice, faster).
    clearance : callable, optional
        ``clearance(cands, r_ab, v_b, v_ref0, rho, clearance_from_s)``: each candidate's
        predicted clearance; ``avo_test.evaluate``'s by default (the compiled kernel passes
        :func:`~avo_ismc.core.avo.kernel.clearances`).

    Returns
    -------
    v : numpy.ndarray, (3,)
        The candidate.
    clearance_m : float
        Its predicted minimum clearance [m] (negative: a penetration).

    """
    r_ab, v_b, rho = relative
    rows = slice(None)
    if split is not None:
        n_obstacles, inside_obstacles = split
        free = ~inside_obstacles(cands)
        if free.any():
            cands, rows = cands[free], slice(n_obstacles, None)
    cands, found = _clearances(avo_test, cands, r_ab[rows], v_b[rows], v_ref0, rho[rows],
                               clearance_from_s, prune, clearance)
    cost = np.linalg.norm(cands - v_pref, axis=1)
    top = found.max()
    near_top = np.flatnonzero(found >= top - 1e-12)
    return cands[near_top[np.argmin(cost[near_top])]], float(top)
