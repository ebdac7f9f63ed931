r"""
Reciprocal AVO among vehicles that all run this guidance: the pairwise form and its guarantee.

The relative motion of two vehicles under the filter model
----------------------------------------------------------
Vehicle A at r_A with reference velocity vbar_A (its filter state; the measured velocity for
the baseline) commands v_A, and peer B does the same. Under exact tracking both follow the
filter (8) with the same delta, so ``s`` seconds after the decision their relative position is::

    p(s) = r_AB + s u + (s + gamma(s)) dw,     u = vbar_A - vbar_B,
                                               dw = (v_A - vbar_A) - (v_B - vbar_B)

(:mod:`avo_ismc.core.guidance`'s p(s) with the peer's own filter in it). It depends on the two
commands only through ``dw``, the change of the relative velocity. The pair collides within tau
exactly when ``dw`` lies in S_AB, the AVO of the relative motion in dw-space; it is the
single-vehicle AVO of an obstacle at velocity ``-u`` with vbar0 = 0, and the conservative test
covers it by round cones H_j (one per segment of the curve, each convex) built with the bound
``|dw| <= W = 2 v_max + |vbar_A| + |vbar_B|``. B builds S_BA = -S_AB: every operation on
negated inputs gives exactly negated results, so the two vehicles' hulls are exact mirror images.

The reciprocal constraint (van den Berg et al. 2011, ORCA applied to each hull)
------------------------------------------------------------------------------
The current relative plan is dw = 0. For each hull H_j, ``q_j`` is the point of its boundary
nearest to 0 and ``n_j`` the outward normal there (when 0 lies outside H_j, ``n_j = -q_j /
|q_j|``). H_j is convex, so the plane through ``q_j`` normal to ``n_j`` supports it:
``H_j`` and ``{dw : (dw - q_j) . n_j >= 0}`` are disjoint. A vehicle with ``reciprocity``
alpha takes the share alpha of ``q_j``::

    A:  (v_A - vbar_A - alpha_A q_j) . n_j >= 0

and B, from its mirrored hull (``-q_j``, ``-n_j``), ``(v_B - vbar_B + alpha_B q_j) . n_j <= 0``.
Subtracting, ``(dw - (alpha_A + alpha_B) q_j) . n_j >= 0``.

**Pairwise guarantee.** With ``alpha_A + alpha_B = 1`` (0.5 each, the default) and both
commands admissible for their own constraints, ``dw`` lies outside every hull, so outside
S_AB: under exact tracking the pair keeps ``|p(s)| >= rho_AB`` over (0, tau] while both hold
their commands, the same receding-horizon statement as the AVO's for one vehicle. (When 0 lies
inside H_j, ``q_j . n_j > 0`` and any sum >= 1 works; outside, ``q_j . n_j < 0`` and any sum
<= 1 does; only 1 works for both.) :func:`pair_constraints` builds these half-spaces;
``test/test_reciprocal.py`` checks the guarantee against exact rollouts of the filter model.

What breaks it, and what covers the discrete loop:

* a disturbance beyond d_max, or any other loss of exact tracking: the vehicle leaves the
  filter's path, as for one vehicle (and for the baseline, whose law only approximates it);
* a peer that does not cooperate (a different reciprocity, a different method or model, no
  decision at all, a stale state): the sum is no longer 1. A non-cooperating peer should be
  given to the guidance as an obstacle, or the vehicle should use reciprocity 1.0;
* inputs that the two vehicles do not share exactly: each takes the other's position and
  reference velocity of the same step (over DDS the sender's own filter state,
  :meth:`~avo_ismc.core.method.Commander.reference_state`);
* an empty admissible set: the decision is the fallback (least penetration), with no guarantee.

The discrete loop departs from the filter's continuous path by at most the one-step margin
:meth:`~avo_ismc.core.params.MethodParams.discretization_margin_m` per vehicle, so a pair adds
twice ``safety_margin_m`` to rho_AB (``r_A + r_B + 2 margin``).

Peers at ``reciprocity`` 1.0 are moving obstacles instead: the ordinary AVO of a body at
constant velocity vbar_B, with no reciprocal share (and no pairwise guarantee, since the peer
manoeuvres too). Obstacles are never reciprocal.

Symmetric encounters and the tie-break
--------------------------------------
In an exact head-on (or a sphere swap) 0 lies on the axis of every hull, and the nearest
boundary point is not unique. :meth:`~avo_ismc.core.avo.hulls.ConeSet.project` then takes the
radial direction ``axis x e_x`` (``axis x e_y`` when the axis is along e_x). The peer's axis
is the negated one, so it takes the negated direction: the two vehicles sidestep to opposite
sides, deterministically, and do not deadlock.

In velocity space each half-space is kept as a ball of radius 1e6 m/s whose surface is within
``eps`` of the plane over the speed ball, grown by ``eps`` so that it covers the half-space
there: the minimiser then handles it as one more convex excluded set.
"""

from dataclasses import dataclass

import numpy as np

from .avo.hulls import ConeSet, dot3

#: Radius of the ball that stands for one excluded half-space [m/s].
HALFSPACE_BALL_MPS = 1e6


@dataclass(frozen=True)
class Peers:
    """
    The other vehicles as one vehicle's guidance sees them, one row each.

    ``position`` (P, 3) [m], ``reference_velocity`` (P, 3) [m/s] (vbar for ismc, the measured
    velocity for the baseline), ``radius`` (P,) [m].
    """

    position: np.ndarray
    reference_velocity: np.ndarray
    radius: np.ndarray

    def __post_init__(self):
        for name in ('position', 'reference_velocity'):
            value = np.asarray(getattr(self, name), dtype=float).reshape(-1, 3)
            object.__setattr__(self, name, value)
        radius = np.asarray(self.radius, dtype=float).reshape(-1)
        object.__setattr__(self, 'radius', radius)
        if not (len(self.position) == len(self.reference_velocity) == len(radius)):
            raise ValueError('peers: position, reference_velocity and radius need one row '
                             f'per peer, got {len(self.position)}, '
                             f'{len(self.reference_velocity)}, {len(radius)}')

    def __len__(self):
        return len(self.radius)

    def subset(self, keep) -> 'Peers':
        """Return the peers where ``keep`` (a boolean mask or rows) selects them."""
        return Peers(self.position[keep], self.reference_velocity[keep], self.radius[keep])

    @classmethod
    def none(cls) -> 'Peers':
        """No peers."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


def along_filter(position, v_bar, v_bar_dot, delta_s, age_s):
    """
    Bring peers' states ``age_s`` forward along the filter, their command held.

    Parameters
    ----------
    position, v_bar, v_bar_dot : numpy.ndarray, (P, 3)
        Each peer's position [m], reference [m/s] and the filter's last derivative [m/s^2] at
        its stamp.
    delta_s : float
        The filter constant (8).
    age_s : numpy.ndarray, (P,)
        The time from each stamp to the decision [s] (0: the states as they are).

    Returns
    -------
    position, v_bar : numpy.ndarray, (P, 3)
        With the command ``vcheck = vbar + delta dvbar`` held, the filter gives
        ``vbar(a) = vbar + delta (1 - exp(-a / delta)) dvbar`` and the position its integral,
        ``r + a vbar + delta (a - delta (1 - exp(-a / delta))) dvbar``. The reference stays
        between vbar and vcheck, so in the speed ball.

    """
    a = np.maximum(np.asarray(age_s, dtype=float), 0.0)[:, None]
    grown = delta_s * -np.expm1(-a / delta_s)
    v_bar_dot = np.asarray(v_bar_dot, dtype=float)
    return (np.asarray(position, dtype=float) + a * v_bar + delta_s * (a - grown) * v_bar_dot,
            np.asarray(v_bar, dtype=float) + grown * v_bar_dot)


def peer_change_margin_m(v_max_mps, delta_s, age_s, delay_s, period_s):
    """
    Return the margin on each peer's radius that the age of its state calls for [m].

    Parameters
    ----------
    v_max_mps, delta_s : float
        The guidance's speed bound and filter constant, which the peers share.
    age_s : numpy.ndarray, (P,)
        The age of each peer's state at the decision [s].
    delay_s, period_s : float
        The command delay and the decision period, as for the obstacles
        (:func:`~avo_ismc.core.method.obstacle_change_margin_m`).

    Returns
    -------
    numpy.ndarray, (P,)
        The bound on how far the peer can be from where :func:`along_filter` puts it, over the
        window ``w = age + period + delay`` in which this decision governs (its reference held
        from the decision on). Both the peer's true reference and the predicted one start at
        its vbar and stay in the speed ball; each moves at no more than ``2 v_max / delta``
        (the filter's rate with ``|vcheck - vbar| <= 2 v_max``). Their difference is then at
        most ``min(2 v_max, 4 v_max t / delta)`` at ``t`` after the stamp, and its integral
        over ``w`` is the margin: ``2 v_max w^2 / delta`` up to ``w = delta / 2``, ``2 v_max
        (w - delta / 4)`` beyond; 18 mm at 1.5 m/s, delta 0.2 s and 20 + 10 + 5 ms. This
        holds under exact tracking, whatever the peer commanded since its stamp
        (``test/test_reciprocal.py`` checks it against rollouts of the filter).

    """
    w = np.maximum(np.asarray(age_s, dtype=float), 0.0) + float(period_s) + float(delay_s)
    v_max, delta = float(v_max_mps), float(delta_s)
    return np.where(w <= delta / 2.0, 2.0 * v_max * w * w / delta,
                    2.0 * v_max * (w - delta / 4.0))


def relative_hulls(avo_test, r_ab, u, rho, bound_mps) -> ConeSet:
    """
    Build the conservative AVO of each pair's relative motion in dw-space (round cones).

    ``r_ab`` (P, 3), ``u = vbar_A - vbar_B`` (P, 3), ``rho`` (P,), ``bound_mps`` (P,) the bound
    W on |dw|: as obstacles at velocity ``-u`` seen with vbar0 = 0 (module docstring). Each
    pair's hulls depend only on that pair's row, so the two vehicles' hulls mirror exactly.
    """
    u = np.asarray(u, dtype=float).reshape(-1, 3)
    return avo_test.cones(np.asarray(r_ab, dtype=float).reshape(-1, 3), -u, np.zeros(3),
                          np.asarray(rho, dtype=float), np.asarray(bound_mps, dtype=float))


def pair_constraints(avo_test, r_ab, u, rho, bound_mps, v_ref0, alpha, v_max):
    """
    Return A's excluded half-spaces from its peers as balls, a :class:`ConeSet`.

    For every hull H_j of every peer (:func:`relative_hulls`): the nearest boundary point q_j
    to dw = 0 and the outward normal n_j there; A's permitted side is ``n_j . v >= n_j .
    (vbar_A + alpha q_j)`` (module docstring). Half-spaces that no ``|v| <= v_max`` enters
    are dropped (the vehicle satisfies them anyway). A pair within micrometres of contact
    (a hull that contains every velocity) excludes everything, as for an obstacle.
    """
    v_ref0 = np.asarray(v_ref0, dtype=float)
    hulls = relative_hulls(avo_test, r_ab, u, rho, bound_mps)
    n = len(hulls)
    if hulls.contains_all or n == 0:
        return hulls
    zero = np.zeros((n, 3))
    inside = hulls.inside_matrix(zero[:1])[0]
    q = np.empty((n, 3))
    normal = np.empty((n, 3))
    idx = np.arange(n)
    if inside.any():
        q[inside], normal[inside] = hulls.project(zero[inside], idx[inside])
    out = ~inside
    if out.any():
        q[out] = hulls.nearest(zero[out], idx[out])
        dist = np.linalg.norm(q[out], axis=1)
        normal[out] = -q[out] / np.maximum(dist, 1e-300)[:, None]
    point = v_ref0 + alpha * q                      # on the plane
    b = dot3(normal, point)
    keep = b > -v_max                               # the plane cuts the speed ball
    return halfspace_balls(normal[keep], point[keep], v_max + np.linalg.norm(point[keep],
                                                                             axis=1))


def halfspace_balls(normal, point, reach):
    """
    Balls that cover the open half-spaces ``{v : normal . (v - point) < 0}`` within ``reach``.

    A ball of radius R + eps centred ``R`` behind the plane contains every point of the
    half-space within ``sqrt(2 R eps)`` of ``point``; eps is chosen for ``reach`` (per row,
    the largest |v - point| a candidate can have) with 10 % to spare, ~5e-5 m/s at 9 m/s.
    """
    normal, point = np.asarray(normal, dtype=float), np.asarray(point, dtype=float)
    radius_core = HALFSPACE_BALL_MPS
    eps = 1.21 * np.asarray(reach, dtype=float) ** 2 / (2.0 * radius_core) + 1e-12
    centre = point - radius_core * normal
    r = radius_core + eps
    return ConeSet(centre, r, centre.copy(), r.copy())
