r"""
Three-dimensional acceleration-velocity obstacle (AVO) guidance, Section 3.2: one decision.

:class:`AvoGuidance` picks v̌ by (12), the admissible velocity nearest the preferred velocity
v^p, outside the conservative AVO of every obstacle and peer and inside the speed ball V. Its
parts are in :mod:`avo_ismc.core.avo`: the velocity-space hulls (``hulls``), the conservative
test of the AVO (``conservative``), the minimisers and the fallback (``search``), and the same
decision through the compiled kernel (``compiled``, :mod:`avo_ismc.core.avo.kernel`). The peers'
reciprocal half-spaces come from :mod:`avo_ismc.core.reciprocal`. docs/method.md derives it.

A decision takes its steps in order: the refinement rounds' random draws, the peers relative to
the vehicle, the minimum of (12) (compiled, or numpy where the kernel is not used or leaves it
to numpy), and, when no candidate is admissible, the least-penetration fallback.

Preferred velocity: ``v^p = v_max * min(1, d / slowdown_radius) * (target - r) / d`` with d the
distance to the target: full speed towards the target, then a linear ramp to zero inside
``slowdown_radius`` (an exponential approach with time constant slowdown_radius / v_max).
"""

import math

import numpy as np

from .avo import compiled
from .avo.conservative import ConservativeAvoTest
from .avo.decision import Decision, Obstacles, preferred_velocity, Setting
from .avo.hulls import ConeSet, norm3
from .avo.search import (ball_draws, clip_to_ball, least_penetration, refined_minimum,
                         RefinedSearch, rescue_into, uniform_ball)
from .avo.neighbours import own_peers, selected
from .params import GuidanceParams
from .reciprocal import pair_constraints, Peers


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
        self.kernel, self.kernel_note = compiled.choose(params.kernel)
        self._table = None
        #: evaluate only the fallback candidates that can win (realtime: the same choice up to
        #: the last bit of the clearances; lockstep keeps the exact reference)
        self.prune_fallback = False
        #: before an empty decision of the refined minimiser, rescue the search from the
        #: previous decision and v^p (:func:`~avo_ismc.core.avo.search.rescue`; realtime, where
        #: asynchronous peers make slivers that samples miss; lockstep keeps the exact reference)
        self.rescue_empty = False

    @property
    def previous(self):
        """The last decision, from which the next one starts (the warm start), or None."""
        return self._previous

    def segment_table(self):
        """
        Return the conservative test's segment table, as the kernel takes it (built once).

        Returns
        -------
        numpy.ndarray, (7, S)
            ``kernel.segment_table`` of :attr:`avo_test`.

        """
        if self._table is None:
            self._table = compiled.kernel.segment_table(self.avo_test)
        return self._table

    def with_params(self, params: GuidanceParams) -> 'AvoGuidance':
        """
        Return a guidance with new parameters that keeps this one's warm start.

        Parameters
        ----------
        params : GuidanceParams
            The new parameters; the sampler starts again from ``params.seed``.

        Returns
        -------
        AvoGuidance
            The new guidance, for the same vehicle radius.

        """
        out = AvoGuidance(params, self.vehicle_radius_m)
        out._previous = self._previous
        out.prune_fallback = self.prune_fallback
        out.rescue_empty = self.rescue_empty
        return out

    def warm_start(self, v_check):
        """
        Set the decision the next one starts from, as after a decision.

        Parameters
        ----------
        v_check : array_like, (3,) or None
            The decision to start from [m/s]; None for none.

        """
        self._previous = None if v_check is None else np.asarray(v_check, dtype=float)

    def _relative(self, r, obstacles):
        obs_pos, obs_vel, obs_radius = obstacles
        obs_pos = np.asarray(obs_pos, dtype=float).reshape(-1, 3)
        r_ab = np.asarray(r, dtype=float)[None, :] - obs_pos
        v_b = np.asarray(obs_vel, dtype=float).reshape(-1, 3)
        rho = (self.vehicle_radius_m + np.asarray(obs_radius, dtype=float).reshape(-1)
               + self.params.safety_margin_m)
        return r_ab, v_b, rho

    def inside_avo(self, candidates, r, v_ref0, obstacles):
        """
        Return whether each candidate lies in the conservative union of the obstacles' AVOs.

        Parameters
        ----------
        candidates : array_like, (N, 3)
            Candidate velocities [m/s].
        r : array_like, (3,)
            The vehicle's position [m].
        v_ref0 : array_like, (3,)
            The filter state vbar(t0) (the measured velocity for the baseline).
        obstacles : Obstacles
            The obstacles' positions [m], velocities [m/s] and radii [m].

        Returns
        -------
        numpy.ndarray of bool, (N,)
            True where a candidate is inside (the test is built for the candidates' largest speed).

        """
        r_ab, v_b, rho = self._relative(r, Obstacles.of(obstacles))
        candidates = np.asarray(candidates, dtype=float).reshape(-1, 3)
        bound = float(np.linalg.norm(candidates, axis=1).max(initial=0.0)) * (1.0 + 1e-12)
        cones = self.avo_test.cones(r_ab, v_b, v_ref0, rho, max(bound, 1e-12))
        return cones.inside(candidates)

    def _peer_states(self, r, v_ref0, peers):
        """Return the peers relative to this vehicle: ``(r_ab, v_b, rho, bound or None)``."""
        p = self.params
        r_ab, v_b, _ = self._relative(r, Obstacles(peers.position, peers.reference_velocity,
                                                   peers.radius))
        rho = self.vehicle_radius_m + peers.radius + 2.0 * p.safety_margin_m
        if p.reciprocity >= 1.0:
            return r_ab, v_b, rho, None
        bound = (2.0 * p.v_max_mps
                 + (norm3(v_ref0) + np.linalg.norm(v_b, axis=1)))
        return r_ab, v_b, rho, bound

    def decide(self, r, v_ref0, target, obstacles, peers=None) -> Decision:
        """
        Select vcheck by (12).

        Parameters
        ----------
        r : array_like, (3,)
            The vehicle's position [m].
        v_ref0 : array_like, (3,)
            The filter state vbar(t0), or the measured velocity for the baseline [m/s].
        target : array_like, (3,)
            The target position [m].
        obstacles : Obstacles
            The obstacles' positions (M, 3) [m] and velocities (M, 3) [m/s], at the decision
            time, and their radii (M,) [m] (or (1,), one for all).
        peers : Peers, optional
            The other vehicles that run this guidance (:class:`~avo_ismc.core.reciprocal.Peers`),
            as this vehicle sees them; the decision takes those that ``max_peers`` selects
            (:func:`~avo_ismc.core.avo.neighbours.own_peers`).

        Returns
        -------
        Decision
            The target velocity and how it was found; never raises for an empty admissible set.

        """
        draws = self.refinement_draws()
        k = self.params.max_peers
        if peers is not None and 0 < k < len(peers):
            peers = peers.subset(own_peers(r, peers.position, k))
        return self.decide_drawn(r, v_ref0, target, obstacles, peers, draws)

    def decide_drawn(self, r, v_ref0, target, obstacles, peers, draws) -> Decision:
        """
        Select vcheck by (12) with the rounds' draws taken and the peers selected.

        :meth:`decide` after its first draws (:meth:`refinement_draws`) and its selection of
        the peers.

        Parameters
        ----------
        r, v_ref0, target, obstacles
            As :meth:`decide` takes them.
        peers : Peers or None
            The peers to decide against, every one of them (selected already).
        draws : tuple of numpy.ndarray or None
            What :meth:`refinement_draws` drew for this decision.

        Returns
        -------
        Decision
            As :meth:`decide`'s.

        """
        v_ref0 = np.asarray(v_ref0, dtype=float)
        obstacles = Obstacles.of(obstacles)
        if peers is not None and len(peers):
            peers = (peers.position, self._peer_states(r, v_ref0, peers))
        else:
            peers = None
        found = None
        if self.kernel == 'compiled':
            setting = Setting(self.params, self.avo_test, self.segment_table(),
                              self.vehicle_radius_m, self._previous, self.rng,
                              self.prune_fallback)
            found = compiled.decide(setting, r, v_ref0, target, obstacles, peers, draws)
        if (found is not None and self.rescue_empty and not found.admissible
                and draws is not None):
            # the compiled kernel has no rescue: only the rescue runs in numpy, the kernel's
            # fallback stands if it finds nothing
            found = self._rescued(r, v_ref0, target, obstacles, peers, draws, found)
        if found is None:
            found = self._minimise(r, v_ref0, target, obstacles, peers, draws)
        self._previous = found.v_check
        return found

    def _rescued(self, r, v_ref0, target, obstacles, peers, draws, found):
        """
        Return the kernel's empty decision ``found`` rescued, or ``found`` itself.

        Rescued: refined from the point :func:`~avo_ismc.core.avo.search.rescue` finds; if it
        finds none, the kernel's fallback stands.
        """
        p = self.params
        v_pref, cones, _ = self._hulls(r, v_ref0, target, obstacles, peers)
        search = RefinedSearch(cones, v_pref, p.v_max_mps)
        seeds = [v_pref] if self._previous is None else [self._previous, v_pref]
        if not rescue_into(search, cones, seeds, p.v_max_mps):
            return found
        search.refine(*draws)
        return Decision(clip_to_ball(search.best, p.v_max_mps)[0], v_pref, True, math.inf,
                        found.n_candidates + sum(len(c) for c in search.tested),
                        found.n_obstacles)

    def _hulls(self, r, v_ref0, target, obstacles, peers):
        """
        Return ``(v_pref, cones, (r_ab, v_b, rho, keep, split))``: (12)'s hulls, in numpy.

        ``peers`` as :meth:`_minimise` takes them; the last item is what its fallback needs.
        """
        p = self.params
        v_pref = preferred_velocity(r, target, p.v_max_mps, p.slowdown_radius_m)
        r_ab, v_b, rho = self._relative(r, obstacles)
        n_all_obstacles = len(rho)
        peer_cones = None
        if peers is not None:
            pr, pv, prho, bound = peers[1]
            if bound is not None:
                peer_cones = pair_constraints(self.avo_test, pr, v_ref0 - pv, prho, bound,
                                              v_ref0, p.reciprocity, p.v_max_mps)
            r_ab, v_b, rho = (np.concatenate([r_ab, pr]), np.concatenate([v_b, pv]),
                              np.concatenate([rho, prho]))
        keep = self.avo_test.prune(r_ab, v_b, v_ref0, rho, p.v_max_mps)
        r_ab, v_b, rho = r_ab[keep], v_b[keep], rho[keep]
        if peer_cones is None:
            cones = self.avo_test.cones(r_ab, v_b, v_ref0, rho, p.v_max_mps)
        else:
            n_obstacles = int(np.count_nonzero(keep < n_all_obstacles))
            obstacle_cones = self.avo_test.cones(r_ab[:n_obstacles], v_b[:n_obstacles], v_ref0,
                                                 rho[:n_obstacles], p.v_max_mps)
            cones = ConeSet.concatenate([obstacle_cones, peer_cones])
        split = None if peer_cones is None else (n_obstacles, obstacle_cones.inside)
        return v_pref, cones, (r_ab, v_b, rho, keep, split)

    def _minimise(self, r, v_ref0, target, obstacles, peers, draws):
        """
        Run (12) with numpy; return its :class:`Decision`.

        ``peers``: None or ``(position, (r_ab, v_b, rho, bound or None))``; the reciprocal
        half-spaces replace the peers' obstacle hulls, and at reciprocity 1 (no bound) the
        peers are moving obstacles. The fallback's clearance counts them as moving obstacles.
        """
        p = self.params
        v_pref, cones, (r_ab, v_b, rho, keep, split) = self._hulls(r, v_ref0, target, obstacles,
                                                                   peers)
        if p.minimizer == 'uniform':
            cands = np.concatenate([v_pref[None], uniform_ball(self.rng, p.n_samples,
                                                               p.v_max_mps)])
            ok = ~cones.inside(cands)
            best, tested = None, [cands]
            if ok.any():
                cost = np.where(ok, np.linalg.norm(cands - v_pref, axis=1), np.inf)
                best = cands[np.argmin(cost)]
        else:
            best, tested = refined_minimum(cones, v_pref, self._previous, p.v_max_mps, draws,
                                           self.rng, p.n_samples, self.rescue_empty)
        n_tested = sum(len(c) for c in tested)
        if best is not None:
            return Decision(clip_to_ball(best, p.v_max_mps)[0], v_pref, True, math.inf,
                            n_tested, len(keep))
        v, clearance = least_penetration(self.avo_test, np.concatenate(tested), v_pref, v_ref0,
                                         (r_ab, v_b, rho), split, min(p.delta_s, p.tau_s),
                                         self.prune_fallback)
        return Decision(clip_to_ball(v, p.v_max_mps)[0], v_pref, False, clearance, n_tested,
                        len(keep))

    def refinement_draws(self):
        """
        Draw the samples of every refinement round, the first draws of a decision.

        Returns
        -------
        tuple of numpy.ndarray or None
            ``(normals (R, S, 3), roots (R, S))``: ``ball_points(normals[k], roots[k], ...)``
            are round k's samples; None for the ``uniform`` minimiser, which has no rounds.

        """
        p = self.params
        if p.minimizer != 'refined':
            return None
        return ball_draws(self.rng, (p.refine_rounds, p.refine_samples))


def decide_fleet(guidances, r, v_ref0, target, obstacles):
    """
    Select every vehicle's vcheck by (12) at one step, each against its selected peers.

    What each vehicle's :meth:`AvoGuidance.decide` gives with the others as its
    :class:`~avo_ismc.core.reciprocal.Peers` (positions ``r``, references ``v_ref0``, radii),
    decision for decision and draw for draw: each draws its rounds from its own sampler, takes
    the peers of :func:`~avo_ismc.core.avo.neighbours.selected`, and its warm start moves on. Where
    every guidance decides with the compiled kernel and the refined minimiser, at a reciprocity
    below 1 and with the same parameters, the fleet goes through one kernel call
    (:func:`~avo_ismc.core.avo.kernel.fleet_start`, over numba's threads for
    :data:`PARALLEL_FROM` vehicles or more) and the peers are selected over a grid
    (:func:`~avo_ismc.core.avo.kernel.nearest_peers`); a vehicle that the call leaves
    undecided (no admissible geometric candidate, a peer in contact) and every vehicle of any
    other fleet decide through their own guidance (a fleet's undecided vehicles in threads,
    numba's count of them: the kernels release the GIL, and each vehicle has its own guidance,
    sampler and rows, so the decisions are those of one thread).

    Parameters
    ----------
    guidances : sequence of AvoGuidance
        One per vehicle, in the fleet's order.
    r, v_ref0, target : array_like, (V, 3)
        Positions [m], references (vbar, or the measured velocity for the baseline) [m/s] and
        targets [m].
    obstacles : Obstacles
        The obstacles at the decision time, which every vehicle avoids.

    Returns
    -------
    list of Decision
        One per vehicle.

    """
    n = len(guidances)
    r, v_ref0, target = (np.ascontiguousarray(x, dtype=float).reshape(n, 3)
                         for x in (r, v_ref0, target))
    obstacles = Obstacles.of(obstacles)
    radius = np.array([g.vehicle_radius_m for g in guidances])
    draws = [g.refinement_draws() for g in guidances]
    p = guidances[0].params
    fast = (all(g.kernel == 'compiled' and (g.params is p or g.params == p) and not g.rescue_empty
                for g in guidances)
            and p.minimizer == 'refined' and p.reciprocity < 1.0
            and compiled.kernel.load_fleet() is None)
    k = p.max_peers if 0 < p.max_peers < n - 1 else 0
    if fast:
        kernel = compiled.kernel
        if k:
            indptr, indices = kernel.mutual_peers(kernel.nearest_peers(r, k))
        else:
            indices = np.nonzero(~np.eye(n, dtype=bool))[1]       # row-major: ascending
            indptr = (n - 1) * np.arange(n + 1)
        status, best, v_pref, n_tested, n_kept = _fleet_call(guidances, r, v_ref0, target,
                                                             obstacles, radius, draws,
                                                             indptr, indices)

        def peers_of(i):
            return indices[indptr[i]:indptr[i + 1]]
    else:
        taken = selected(r, k)

        def peers_of(i):
            return np.flatnonzero(taken[i])
    out = [None] * n
    alone = []
    for i, g in enumerate(guidances):
        if fast and status[i] == compiled.kernel.DECIDED:
            out[i] = Decision(best[i], v_pref[i], True, math.inf, int(n_tested[i]),
                              int(n_kept[i]))
            g.warm_start(out[i].v_check)
        else:
            alone.append(i)

    def finish(i):
        j = peers_of(i)
        peers = Peers(r[j], v_ref0[j], radius[j]) if len(j) else None
        out[i] = guidances[i].decide_drawn(r[i], v_ref0[i], target[i], obstacles, peers,
                                           draws[i])

    if fast and n >= PARALLEL_FROM and len(alone) > 1:
        # each on its own guidance, sampler and peers: the kernels release the GIL, and the
        # decisions are those of one thread
        list(_finishers().map(finish, alone))
    else:
        for i in alone:
            finish(i)
    return out


_FINISHERS = []


def _finishers():
    """Return the threads that finish a fleet's undecided vehicles (numba's thread count)."""
    if not _FINISHERS:
        import concurrent.futures
        import numba
        _FINISHERS.append(concurrent.futures.ThreadPoolExecutor(
            max_workers=numba.config.NUMBA_NUM_THREADS, thread_name_prefix='avo_ismc_finish'))
    return _FINISHERS[0]


#: the fleets that :func:`decide_fleet` spreads over numba's threads (smaller ones: one thread)
PARALLEL_FROM = 16


def _fleet_call(guidances, r, v_ref0, target, obstacles, radius, draws, indptr, indices):
    """Run :func:`~avo_ismc.core.avo.kernel.fleet_start` for :func:`decide_fleet`."""
    g0 = guidances[0]
    p, t = g0.params, g0.avo_test
    plain = compiled.plain
    previous = np.zeros((len(guidances), 3))
    has_previous = np.zeros(len(guidances), dtype=bool)
    for i, g in enumerate(guidances):
        if g.previous is not None:
            previous[i] = g.previous
            has_previous[i] = True
    obs_pos = plain(obstacles.position).reshape(-1, 3)
    obs_radius = plain(obstacles.radius).reshape(-1)
    if len(obs_radius) not in (1, len(obs_pos)):
        raise ValueError(f'{len(obs_radius)} obstacle radii for {len(obs_pos)} obstacles')
    normals = np.stack([d[0] for d in draws])
    roots = np.stack([d[1] for d in draws])
    kernel = compiled.kernel
    call = kernel.fleet_start if len(guidances) >= PARALLEL_FROM else kernel.fleet_start_serial
    return call(r, v_ref0, target, radius, obs_pos, plain(obstacles.velocity).reshape(-1, 3),
                obs_radius, p.safety_margin_m, p.v_max_mps, p.slowdown_radius_m, p.reciprocity,
                t.tau_s, t.c_max, g0.segment_table(), previous, has_previous, normals, roots,
                indptr, indices)
