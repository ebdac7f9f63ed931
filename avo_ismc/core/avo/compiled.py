"""
A guidance decision through the compiled kernel (:mod:`avo_ismc.core.avo.kernel`).

:func:`decide` runs what :meth:`~avo_ismc.core.guidance.AvoGuidance.decide` runs, stage for
stage, with the kernel in place of the numpy classes of this package; :func:`choose` says
whether the kernel can be used here. docs/kernel.md has the design.
"""

import math

import numpy as np

from . import kernel
from .decision import Decision
from .hulls import norm3
from .search import clip_to_ball, least_penetration, uniform_ball

_ZERO3 = np.zeros(3)
_NO_DRAWS = (np.zeros((0, 1, 3)), np.zeros((0, 1)))


def choose(asked):
    """
    Return the kernel that decides, and why it is not the one asked for.

    Parameters
    ----------
    asked : str
        ``'compiled'`` or ``'numpy'`` (``guidance.kernel``).

    Returns
    -------
    kernel : str
        ``'compiled'`` if asked and it loads here (:func:`avo_ismc.core.avo.kernel.load`), else
        ``'numpy'``.
    note : str or None
        Why numpy decides when the compiled kernel was asked for; None otherwise.

    """
    if asked != 'compiled':
        return 'numpy', None
    reason = kernel.load()
    if reason is not None:
        return 'numpy', f'the compiled kernel is not available, numpy decides: {reason}'
    return 'compiled', None


def plain(x):
    """
    Return ``x`` as a C-contiguous, writable float array, copied only if it is not one.

    numba compiles a kernel once per argument type, and read-only or strided arrays (a message's
    buffer, a column) are other types: they would compile anew, for seconds, in the middle of a
    run.

    Parameters
    ----------
    x : array_like
        Any array or sequence of numbers.

    Returns
    -------
    numpy.ndarray
        ``x`` as float64, C-contiguous and writable.

    """
    x = np.ascontiguousarray(x, dtype=float)
    return x if x.flags.writeable else x.copy()


def decide(setting, r, v_ref0, target, obstacles, peers, draws):
    """
    Decide as the guidance of ``setting`` would, through the compiled kernel, or return None.

    None comes where every velocity is inside (a segment within ``H_MIN_S`` of contact, for
    obstacles or peers), before any other draw, so that the numpy path consumes the sampler's
    stream as it would have alone.

    Parameters
    ----------
    setting : avo_ismc.core.avo.decision.Setting
        The guidance's parameters, test, segment table, radius, warm start and sampler.
    r, v_ref0, target, obstacles
        As :meth:`avo_ismc.core.guidance.AvoGuidance.decide` takes them (``obstacles`` an
        :class:`~avo_ismc.core.avo.decision.Obstacles`).
    peers : tuple or None
        ``(position, (r_ab, v_b, rho, bound or None))``: the peers' positions and their states
        relative to the vehicle (``AvoGuidance._peer_states``).
    draws : tuple of numpy.ndarray or None
        The rounds' samples (``AvoGuidance.refinement_draws``); None for the ``uniform``
        minimiser.

    Returns
    -------
    Decision or None
        The decision; None to leave it to numpy.

    """
    p, t, table = setting.params, setting.test, setting.table
    r, v_ref0, target = plain(r), plain(v_ref0), plain(target)
    obs_pos = plain(obstacles.position).reshape(-1, 3)
    obs_vel = plain(obstacles.velocity).reshape(-1, 3)
    obs_radius = plain(obstacles.radius).reshape(-1)
    if len(obs_radius) not in (1, len(obs_pos)):
        raise ValueError(f'{len(obs_radius)} obstacle radii for {len(obs_pos)} obstacles')
    radius, margin = setting.vehicle_radius_m, p.safety_margin_m
    extra, peer_rows = kernel.NO_ROWS, None
    if peers is not None:
        position, (pr, pv, prho, bound) = peers
        if bound is None:
            # reciprocity 1: the peers are moving obstacles, pruned and built with them
            rho = radius + np.broadcast_to(obs_radius, (len(obs_pos),)) + margin
            obs_pos = np.concatenate([obs_pos, np.reshape(position, (-1, 3))])
            obs_vel = np.concatenate([obs_vel, pv])
            obs_radius = np.concatenate([rho, prho])
            radius, margin = 0.0, 0.0      # rho is complete: 0 + rho + 0 is rho
        else:
            everything, extra = kernel.peer_rows(pr, v_ref0 - pv, prho, bound, v_ref0,
                                                 p.reciprocity, p.v_max_mps, t.tau_s, t.c_max,
                                                 table)
            if everything:
                return None
            peer_rows = (pr, pv, prho)
    previous = setting.previous
    normals, roots = _NO_DRAWS if draws is None else draws
    s = kernel.Start._make(kernel.start(
        r, target, p.v_max_mps, p.slowdown_radius_m, v_ref0, obs_pos, obs_vel, obs_radius,
        radius, margin, _ZERO3 if previous is None else plain(previous), previous is not None,
        t.tau_s, t.c_max, table, extra, draws is not None, normals, roots))
    if s.status == kernel.EVERY_INSIDE:
        return None
    v_pref, kept, cones = s.v_pref, s.kept, s.cones
    peer_kept = None
    if peer_rows is not None:
        # the peers left by pruning: counted in n_obstacles, and the fallback's rows
        peer_kept = kernel.prune(plain(peer_rows[0]), plain(peer_rows[1]), plain(peer_rows[2]),
                                 norm3(v_ref0), p.v_max_mps, t.tau_s, t.c_max)
    n_kept = len(kept) + (0 if peer_kept is None else len(peer_kept))
    if s.status == kernel.DECIDED:
        return Decision(s.best, v_pref, True, math.inf, s.n_tested, n_kept)

    def fallback(cands, n_tested):
        rho = radius + np.broadcast_to(obs_radius, (len(obs_pos),)) + margin
        relative = (r - obs_pos[kept], obs_vel[kept], rho[kept])
        split = None
        if peer_rows is not None:
            relative = tuple(np.concatenate([a, b[peer_kept]])
                             for a, b in zip(relative, peer_rows))
            obstacles = cones[:len(cones) - len(extra)]
            every = np.arange(len(obstacles))
            split = (len(kept), lambda v: kernel.inside_any(obstacles, every, v))
        v, clearance = least_penetration(t, cands, v_pref, v_ref0, relative, split,
                                         min(p.delta_s, p.tau_s), setting.prune_fallback,
                                         compiled_clearance)
        return Decision(clip_to_ball(v, p.v_max_mps)[0], v_pref, False, clearance, n_tested,
                        n_kept)

    def compiled_clearance(c, r_ab, v_b, v_ref, rho, clearance_from_s):
        return kernel.clearances(plain(c), plain(r_ab), plain(v_b), plain(v_ref), plain(rho),
                                 table, t.c_max, clearance_from_s)

    if s.status == kernel.NOT_SEARCHED:
        # the uniform minimiser
        cands = np.concatenate([v_pref[None], uniform_ball(setting.rng, p.n_samples,
                                                           p.v_max_mps)])
        i = kernel.nearest_admissible(cones, cands, v_pref)
        if i < 0:
            return fallback(cands, len(cands))
        return Decision(clip_to_ball(cands[i], p.v_max_mps)[0], v_pref, True, math.inf,
                        len(cands), n_kept)
    # NO_INCUMBENT: uniform samples of V, then the rounds
    samples = uniform_ball(setting.rng, p.n_samples, p.v_max_mps)
    cost, near, n = kernel.search_samples(cones, samples, v_pref, s.best, s.cost, s.near)
    n_tested = s.n_tested + n
    if cost == math.inf:
        ordered = samples[np.argsort(np.linalg.norm(samples - v_pref, axis=1))]
        return fallback(np.concatenate([s.tested, ordered]), n_tested)
    v_check, n = kernel.search_refine(cones, normals, roots, v_pref, s.best, cost, near,
                                      p.v_max_mps)
    return Decision(v_check, v_pref, True, math.inf, n_tested + n, n_kept)
