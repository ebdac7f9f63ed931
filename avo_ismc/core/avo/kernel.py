r"""
The decision of :mod:`avo_ismc.core.guidance` in compiled code (numba), stage for stage.

The numpy classes of :mod:`avo_ismc.core.guidance` are the readable reference: this module
computes the same things in the same order, one candidate and one hull at a time, so that the
loops can stop at the first hull that contains a candidate, and at the first admissible one of
a batch sorted by distance. Each function names the numpy code it mirrors. The arithmetic is
the reference's, operation for operation: the numpy side sums its three-element dot products in
order (:func:`~avo_ismc.core.avo.hulls.dot3`, :func:`~avo_ismc.core.avo.hulls.norm3`) and hands
over the cube roots of the sampling radii, where numpy and the C library round differently.
The decisions then agree bit for bit, but for a candidate within rounding of a hull's boundary
(numpy's membership test goes through a matrix product); the tests compare the kernels open
loop and closed loop.

What stays in Python (:mod:`avo_ismc.core.avo.compiled`):

* the random draws: the kernels take the draws of ``numpy.random.Generator``
  (``standard_normal``, and ``random`` to the power 1/3: every refinement round's at the start
  of a decision, ``AvoGuidance.refinement_draws``, and the uniform samples of V only when
  the geometric candidates find nothing), so that both kernels consume one seeded stream
  identically (passing the Generator itself into numba costs 17-29 microseconds a call);
* a segment within reach of ``s < _H_MIN_S`` (every velocity inside) and the least-penetration
  fallback, both rare, through the numpy code.

The hulls travel as one (P, N_COLUMNS) array, a row per hull with the fields of
:class:`~avo_ismc.core.avo.hulls.ConeSet`: ``c0`` (3), ``r0``, ``c1`` (3), ``r1``, ``axis`` (3),
``length``, ``sin_phi``, ``cos_phi``, ``nested`` (0 or 1), the end of the lateral part, and the
products that the membership test takes from ConeSet (one array crosses into numba in well
under a microsecond; a tuple of ten costs about ten). The peers' reciprocal half-spaces
(:func:`peer_rows`) are rows of the same array.

Importing this module imports neither numba nor anything compiled: :func:`load` does, once per
process, and returns None when the kernel is ready, else why not (numba cannot be imported or
cannot compile here). The fleet's one call (:func:`fleet_start`, the grid of
:func:`nearest_peers`), which runs on numba's threads, is compiled by :func:`load_fleet`
only, so that a node deciding alone neither loads it nor starts those threads. Compiled
functions are cached on disk (numba's ``cache=True``: next to this file, or in numba's user
cache, or ``NUMBA_CACHE_DIR``): compiling them all takes about 45 s (``scripts/setup.sh``
does it), loading them about a second.
"""

from collections import namedtuple
import math

import numpy as np

from ..dynamics import gamma

# What start() and search_geometric() report, by name (literals here, as the constants below)
EVERY_INSIDE = -1           # every velocity is inside: nothing searched, numpy decides
DECIDED = 0                 # ``best`` is the decision
INCUMBENT = 1               # search_geometric: an admissible candidate to refine from
NO_INCUMBENT = 2            # none after the geometric candidates: uniform samples next
NOT_SEARCHED = 3            # the uniform minimiser: the hulls only, its samples in Python
#: the fields of :func:`start`'s result
Start = namedtuple('Start', 'status best v_pref cost near n_tested tested kept cones')

# The constants of avo_ismc.core.avo.search, .conservative and avo_ismc.core.reciprocal, here
# as literals: numba freezes a global into the compiled code, and its cache is keyed by this
# file alone, so a constant imported from another file could change under a stale cache
# (test_kernel checks that they equal the reference's).
_PUSH_MPS = 1e-9
_SAMPLE_CHUNK = 100
_MAX_PAIRS = 128
_H_MIN_S = 1e-6
HALFSPACE_BALL_MPS = 1e6                # avo_ismc.core.reciprocal's

# Columns of a hull row: the two balls, then what ConeSet derives from them (``y_off``,
# ``c0_sq``, ``r0_sq``, ``r1_sq`` and ``l_sq`` as ConeSet's, and the square of the radius of a
# ball about c0 that holds the whole hull, for a quick test of the points far outside it).
R0, R1, AX, LEN, SIN, COS, NEST, LAT = 3, 7, 8, 11, 12, 13, 14, 15
Y_OFF, C0_SQ, R0_SQ, R1_SQ, L_SQ, OUT_SQ = 16, 17, 18, 19, 20, 21
N_COLUMNS = 22
#: no hull rows (no peers)
NO_ROWS = np.zeros((0, N_COLUMNS))


#: (name, inline, parallel, fleet) of every function that load() or (``fleet``) load_fleet()
#: compiles, in the order of definition
_COMPILED = []
_LOADED = {}
#: the loop over vehicles: ``range`` in plain Python, ``numba.prange`` once compiled (load())
prange = range


def _jit(function=None, inline=False, parallel=False, fleet=False):
    """
    Mark ``function`` for :func:`load` to compile (``inline``: into its callers).

    ``parallel``: its ``prange`` loop runs on numba's threads. ``fleet``: a function of the
    fleet's one call, which :func:`load_fleet` compiles (a node deciding alone never loads it,
    nor starts numba's threads).
    """
    if function is None:
        return lambda f: _jit(f, inline, parallel, fleet)
    _COMPILED.append((function.__name__, inline, parallel, fleet))
    return function


def load():
    """
    Compile every kernel, or load it from numba's cache, once per process; return why not.

    None when the kernel is ready; else a sentence saying why it is not (numba missing, or
    failing to compile), and the functions of this module stay plain Python. Importing this
    module does neither: numba is imported here, at the first decision that asks for it.
    """
    if 'reason' not in _LOADED:
        _LOADED['reason'] = _load()
    return _LOADED['reason']


def load_fleet():
    """
    Compile the fleet's one call as well (:func:`fleet_start`, the grid), once; return why not.

    None when :func:`load` and this are ready; else why not.
    """
    if 'fleet' not in _LOADED:
        _LOADED['fleet'] = load() or _load(fleet=True)
    return _LOADED['fleet']


def _load(fleet=False):
    try:
        import numba
    except Exception as error:  # exercised with numba switched off (test_kernel)
        return f'numba could not be imported ({type(error).__name__}: {error})'
    names = globals()
    names['prange'] = numba.prange
    for name, inline, parallel, of_fleet in _COMPILED:
        if of_fleet != fleet:
            continue
        # error_model='numpy': a division by zero gives inf or nan, as in numpy, not an
        # exception; inline: the small helpers are inlined into their callers (numba calls
        # them as separate functions otherwise, which made the membership loop 5x slower
        # than the same C++)
        options = dict(cache=True, nogil=True, error_model='numpy',
                       inline='always' if inline else 'never')
        names[name] = numba.njit(parallel=parallel, **options)(names[name])
    return _probe_fleet() if fleet else _probe()


@_jit(inline=True)
def _norm3(x, y, z):
    return math.sqrt(x * x + y * y + z * z)


@_jit(inline=True)
def _clip_row(v, radius, out):
    """clip_to_ball for one row, into ``out`` (3,)."""
    n = _norm3(v[0], v[1], v[2])
    s = radius / max(n, 1e-300) if n > radius else 1.0
    out[0], out[1], out[2] = v[0] * s, v[1] * s, v[2] * s


@_jit(inline=True)
def _reach_time(rx, ry, rz, vx, vy, vz, rho, v_max, dv_max, c_max):
    """``ConservativeAvoTest.earliest_contact`` for one row: r_AB, v_B, rho, the two bounds."""
    gap = _norm3(rx, ry, rz) - rho - c_max * dv_max
    rate = v_max + _norm3(vx, vy, vz) + dv_max
    return max(gap, 0.0) / max(rate, 1e-12)


@_jit(inline=True)
def _segment_ends(rx, ry, rz, vx, vy, vz, v_ref0, t0, t1, g0, g1):
    """Return the ends a0, a1 of a segment of the relative path, ``r_AB - t v_B - g(t) vbar0``."""
    return (rx - t0 * vx - g0 * v_ref0[0], ry - t0 * vy - g0 * v_ref0[1],
            rz - t0 * vz - g0 * v_ref0[2], rx - t1 * vx - g1 * v_ref0[0],
            ry - t1 * vy - g1 * v_ref0[1], rz - t1 * vz - g1 * v_ref0[2])


@_jit
def build_cones(r, obs_pos, obs_vel, rho, v_ref0, speed_ref, v_max, tau, c_max, table):
    """
    Prune the obstacles and build their hulls: ``AvoGuidance.decide``'s prune, then ``cones``.

    ``rho`` (M,) is rho_AB + margin per obstacle, ``speed_ref`` is ``|v_ref0|``, ``v_max`` the
    speed bound, one for all (1,) or one per obstacle (M,) as ``ConservativeAvoTest.cones``
    takes it (pruning by ``tau`` drops exactly the obstacles whose segments ``cones`` would
    skip); ``table`` (7, S) the segment table of
    :class:`~avo_ismc.core.avo.conservative.ConservativeAvoTest` (:func:`segment_table`). Returns
    ``(kept, contains_all, cones)``: the obstacles that survive pruning, whether a reachable
    segment starts before _H_MIN_S, and the hulls in the numpy order (obstacle-major, then
    segment).
    """
    t0, t1, g0, g1, cc, h0, h1 = table
    m = obs_pos.shape[0]
    ns = t0.shape[0]
    per_row = v_max.shape[0] > 1
    kept = np.empty(m, np.int64)
    smin = np.empty(m)
    n_kept = 0
    for i in range(m):
        vm = v_max[i if per_row else 0]
        dv_max = vm + speed_ref
        s = _reach_time(r[0] - obs_pos[i, 0], r[1] - obs_pos[i, 1], r[2] - obs_pos[i, 2],
                        obs_vel[i, 0], obs_vel[i, 1], obs_vel[i, 2], rho[i], vm, dv_max, c_max)
        if s <= tau:
            kept[n_kept] = i
            smin[n_kept] = s
            n_kept += 1
    cones = np.empty((n_kept * ns, N_COLUMNS))
    p = 0
    for q in range(n_kept):
        i = kept[q]
        vm = v_max[i if per_row else 0]
        dv_max = vm + speed_ref
        rx, ry, rz = r[0] - obs_pos[i, 0], r[1] - obs_pos[i, 1], r[2] - obs_pos[i, 2]
        vbx, vby, vbz = obs_vel[i, 0], obs_vel[i, 1], obs_vel[i, 2]
        for j in range(ns):
            if t1[j] < smin[q]:
                continue
            a0x, a0y, a0z, a1x, a1y, a1z = _segment_ends(rx, ry, rz, vbx, vby, vbz, v_ref0,
                                                         t0[j], t1[j], g0[j], g1[j])
            thr = rho[i] + cc[j] * dv_max
            dx, dy, dz = a1x - a0x, a1y - a0y, a1z - a0z
            lam = -(a0x * dx + a0y * dy + a0z * dz) / max(dx * dx + dy * dy + dz * dz, 1e-300)
            lam = min(max(lam, 0.0), 1.0)
            near = _norm3(a0x + lam * dx, a0y + lam * dy, a0z + lam * dz)
            if not near - h1[j] * vm < thr:
                continue
            if h0[j] < _H_MIN_S:
                # within micrometres of contact: every velocity counts as inside
                return kept[:n_kept], True, cones[:0]
            row = cones[p]
            row[0], row[1], row[2] = -a0x / h0[j], -a0y / h0[j], -a0z / h0[j]
            row[R0] = thr / h0[j]
            row[4], row[5], row[6] = -a1x / h1[j], -a1y / h1[j], -a1z / h1[j]
            row[R1] = thr / h1[j]
            _derive_row(row)
            p += 1
    return kept[:n_kept], False, cones[:p]


@_jit
def prune(r_ab, v_b, rho, speed_ref, v_max, tau, c_max):
    """
    Return the rows that some ``|v| <= v_max`` may reach within tau: ``ConservativeAvoTest.prune``.

    ``r_ab`` (P, 3) and ``v_b`` (P, 3) relative states, ``rho`` (P,), ``speed_ref`` |vbar0|;
    the rule of :func:`build_cones`, for rows that are not obstacles (the peers).
    """
    dv_max = v_max + speed_ref
    kept = np.empty(r_ab.shape[0], np.int64)
    n = 0
    for i in range(r_ab.shape[0]):
        if _reach_time(r_ab[i, 0], r_ab[i, 1], r_ab[i, 2], v_b[i, 0], v_b[i, 1], v_b[i, 2],
                       rho[i], v_max, dv_max, c_max) <= tau:
            kept[n] = i
            n += 1
    return kept[:n]


@_jit(inline=True)
def _derive_row(row):
    """Fill in the fields that ``ConeSet.__init__`` derives from the two end balls."""
    bx, by, bz = row[4] - row[0], row[5] - row[1], row[6] - row[2]
    ln = _norm3(bx, by, bz)
    d = max(ln, 1e-300)
    row[AX], row[AX + 1], row[AX + 2] = bx / d, by / d, bz / d
    row[LEN] = ln
    nested = ln <= row[R0] - row[R1]
    sp = 0.0 if nested else (row[R0] - row[R1]) / d
    cp = math.sqrt(max(1.0 - sp * sp, 0.0))
    row[SIN], row[COS] = sp, cp
    row[NEST] = 1.0 if nested else 0.0
    row[LAT] = -1.0 if nested else ln * cp
    row[Y_OFF] = row[0] * row[AX] + row[1] * row[AX + 1] + row[2] * row[AX + 2]
    row[C0_SQ] = row[0] * row[0] + row[1] * row[1] + row[2] * row[2]
    row[R0_SQ], row[R1_SQ], row[L_SQ] = row[R0] * row[R0], row[R1] * row[R1], ln * ln
    out = max(row[R0], ln + row[R1])
    row[OUT_SQ] = out * out * (1.0 + 1e-9)


def segment_table(avo_test):
    """Return the (7, S) segment table of a ConservativeAvoTest: t0, t1, g0, g1, c, h0, h1."""
    t = avo_test
    return np.ascontiguousarray(np.stack([t._t0, t._t1, t._g0, t._g1, t._c, t._h0, t._h1]))


@_jit(inline=True)
def _inside(cones, k, vx, vy, vz):
    """Whether (vx, vy, vz) lies in hull k: ``ConeSet._inside_block`` for one pair."""
    cx, cy, cz = cones[k, 0], cones[k, 1], cones[k, 2]
    q2 = (vx * vx + vy * vy + vz * vz) - 2.0 * (vx * cx + vy * cy + vz * cz) + cones[k, C0_SQ]
    if q2 >= cones[k, OUT_SQ]:
        return False
    if q2 < cones[k, R0_SQ]:
        return True
    y = (vx * cones[k, AX] + vy * cones[k, AX + 1] + vz * cones[k, AX + 2]) - cones[k, Y_OFF]
    if q2 - 2.0 * cones[k, LEN] * y + cones[k, L_SQ] < cones[k, R1_SQ]:
        return True
    x = math.sqrt(max(q2 - y * y, 0.0))
    w = y * cones[k, COS] - x * cones[k, SIN]
    return (w >= 0.0 and w <= cones[k, LAT]
            and y * cones[k, SIN] + x * cones[k, COS] < cones[k, R0])


@_jit(inline=True)
def _inside_any(cones, near, vx, vy, vz):
    for k in near:
        if _inside(cones, k, vx, vy, vz):
            return True
    return False


@_jit
def inside_any(cones, near, v):
    """(N,) whether each candidate lies in the union of the hulls ``near``: ConeSet.inside."""
    out = np.empty(v.shape[0], np.bool_)
    for n in range(v.shape[0]):
        out[n] = _inside_any(cones, near, v[n, 0], v[n, 1], v[n, 2])
    return out


@_jit(inline=True)
def _axial(cones, k, px, py, pz):
    """
    Coordinates of a point in the plane through hull k's axis, as ConeSet's methods take them.

    Returns the axis, ``q = p - c0``, the axial coordinate ``y``, the radial distance ``x``
    and the unit radial direction (``radial / max(x, 1e-300)``).
    """
    ax, ay, az = cones[k, AX], cones[k, AX + 1], cones[k, AX + 2]
    qx, qy, qz = px - cones[k, 0], py - cones[k, 1], pz - cones[k, 2]
    y = qx * ax + qy * ay + qz * az
    rx, ry, rz = qx - y * ax, qy - y * ay, qz - y * az
    x = _norm3(rx, ry, rz)
    d = max(x, 1e-300)
    return ax, ay, az, qx, qy, qz, y, x, rx / d, ry / d, rz / d


@_jit(inline=True)
def _project(cones, k, px, py, pz, foot, normal):
    """Nearest boundary point of hull k to a point inside it: ``ConeSet.project``, one row."""
    ax, ay, az, qx, qy, qz, y, x, rx, ry, rz = _axial(cones, k, px, py, pz)
    if x <= 1e-12:
        # on the axis: any unit vector normal to it (ConeSet.project's choice)
        ox, oy, oz = 0.0, az, -ay                     # axis x (1, 0, 0)
        if not _norm3(ox, oy, oz) > 0.5:
            ox, oy, oz = -az, 0.0, ax                 # axis x (0, 1, 0)
        on = _norm3(ox, oy, oz)
        rx, ry, rz = ox / on, oy / on, oz / on
    sp, cp, nested = cones[k, SIN], cones[k, COS], cones[k, NEST] != 0.0
    w = y * cp - x * sp
    inf = math.inf
    depth_lat = cones[k, R0] - (y * sp + x * cp) if (w >= 0.0 and w <= cones[k, LAT]) else inf
    qn = _norm3(qx, qy, qz)
    if qn > 1e-12:
        d0x, d0y, d0z = qx / qn, qy / qn, qz / qn
    else:
        d0x, d0y, d0z = -ax, -ay, -az
    depth0 = cones[k, R0] - qn if (nested or w <= 0.0) else inf
    bx, by, bz = px - cones[k, 4], py - cones[k, 5], pz - cones[k, 6]
    qbn = _norm3(bx, by, bz)
    if qbn > 1e-12:
        d1x, d1y, d1z = bx / qbn, by / qbn, bz / qbn
    else:
        d1x, d1y, d1z = ax, ay, az
    cap1 = (not nested) and (y - cones[k, LEN]) * cp - x * sp >= 0.0
    depth1 = cones[k, R1] - qbn if cap1 else inf
    if depth_lat < 0.0:
        depth_lat = inf
    if depth0 < 0.0:
        depth0 = inf
    if depth1 < 0.0:
        depth1 = inf
    # np.argmin over (lateral, cap 0, cap 1): the first of equal depths
    best = depth_lat
    nx, ny, nz = cp * rx + sp * ax, cp * ry + sp * ay, cp * rz + sp * az
    if depth0 < best:
        best, nx, ny, nz = depth0, d0x, d0y, d0z
    if depth1 < best:
        best, nx, ny, nz = depth1, d1x, d1y, d1z
    step = best if best < inf else 0.0
    normal[0], normal[1], normal[2] = nx, ny, nz
    foot[0], foot[1], foot[2] = px + step * nx, py + step * ny, pz + step * nz


@_jit(inline=True)
def _lower_bound(cones, k, px, py, pz):
    """``ConeSet.distance_lower_bound`` for hull k."""
    qx, qy, qz = px - cones[k, 0], py - cones[k, 1], pz - cones[k, 2]
    ax, ay, az = cones[k, AX], cones[k, AX + 1], cones[k, AX + 2]
    lam = min(max(qx * ax + qy * ay + qz * az, 0.0), cones[k, LEN])
    return _norm3(qx - lam * ax, qy - lam * ay, qz - lam * az) - cones[k, R0]


@_jit
def _shrink(cones, near, v_pref, cost):
    """Return the hulls of ``near`` that come closer to v^p than ``cost``."""
    out = np.empty(near.shape[0], np.int64)
    n = 0
    for k in near:
        if _lower_bound(cones, k, v_pref[0], v_pref[1], v_pref[2]) < cost:
            out[n] = k
            n += 1
    return out[:n]


@_jit
def _consider(cones, cands, admissible, v_pref, best, cost, near):
    """``RefinedSearch.consider``: returns (cost, near); ``best`` (3,) is updated in place."""
    i_best = -1
    c_best = math.inf
    for i in range(cands.shape[0]):
        if admissible[i]:
            c = _norm3(cands[i, 0] - v_pref[0], cands[i, 1] - v_pref[1], cands[i, 2] - v_pref[2])
            if c < c_best:
                c_best, i_best = c, i
    if i_best >= 0 and c_best < cost:
        best[0], best[1], best[2] = cands[i_best, 0], cands[i_best, 1], cands[i_best, 2]
        return c_best, _shrink(cones, near, v_pref, c_best)
    return cost, near


@_jit
def _test(cones, cands, v_pref, best, cost, near):
    """
    ``RefinedSearch.test``: returns ``(cost, near, candidates tested)``.

    The candidates closer than the incumbent are tested nearest first (a stable sort, so that
    equal distances keep their order, as ``np.argmin`` does), up to the first admissible one:
    the incumbent that the numpy path picks from all of them.
    """
    n_all = cands.shape[0]
    dist = np.empty(n_all)
    n = 0
    for i in range(n_all):
        dist[i] = _norm3(cands[i, 0] - v_pref[0], cands[i, 1] - v_pref[1],
                         cands[i, 2] - v_pref[2])
        if dist[i] < cost:
            n += 1
    if n == 0:
        return cost, near, 0
    for i in np.argsort(dist, kind='mergesort')[:n]:
        if not _inside_any(cones, near, cands[i, 0], cands[i, 1], cands[i, 2]):
            best[0], best[1], best[2] = cands[i, 0], cands[i, 1], cands[i, 2]
            return dist[i], _shrink(cones, near, v_pref, dist[i]), n
    return cost, near, n


@_jit(inline=True)
def _two_halfspaces(o, n1, b1, n2, b2, out):
    """``search.nearest_outside_two_halfspaces`` for one pair; returns valid."""
    g1 = b1 - (n1[0] * o[0] + n1[1] * o[1] + n1[2] * o[2])
    g2 = b2 - (n2[0] * o[0] + n2[1] * o[1] + n2[2] * o[2])
    m1, m2 = max(g1, 0.0), max(g2, 0.0)
    ok1 = (n2[0] * (o[0] + m1 * n1[0]) + n2[1] * (o[1] + m1 * n1[1])
           + n2[2] * (o[2] + m1 * n1[2])) >= b2
    ok2 = (n1[0] * (o[0] + m2 * n2[0]) + n1[1] * (o[1] + m2 * n2[1])
           + n1[2] * (o[2] + m2 * n2[2])) >= b1
    c = n1[0] * n2[0] + n1[1] * n2[1] + n1[2] * n2[2]
    det = 1.0 - c * c
    safe = max(det, 1e-12)
    alpha = (g1 - c * g2) / safe
    beta = (g2 - c * g1) / safe
    for d in range(3):
        if ok1:
            out[d] = o[d] + m1 * n1[d]
        elif ok2:
            out[d] = o[d] + m2 * n2[d]
        else:
            out[d] = o[d] + alpha * n1[d] + beta * n2[d]
    return ok1 or ok2 or det > 1e-9


@_jit(inline=True)
def _nearest(cones, k, px, py, pz, out):
    """Nearest point of hull k to a point outside it: ``ConeSet.nearest``, one row."""
    ax, ay, az, qx, qy, qz, y, x, rx, ry, rz = _axial(cones, k, px, py, pz)
    sp, cp, nested = cones[k, SIN], cones[k, COS], cones[k, NEST] != 0.0
    w = y * cp - x * sp
    if (not nested) and w >= 0.0 and w <= cones[k, LAT]:
        dist = y * sp + x * cp - cones[k, R0]
        out[0] = px - dist * (cp * rx + sp * ax)
        out[1] = py - dist * (cp * ry + sp * ay)
        out[2] = pz - dist * (cp * rz + sp * az)
        return
    base, radius = (4, cones[k, R1]) if ((not nested) and w > cones[k, LAT]) else \
        (0, cones[k, R0])
    ex, ey, ez = px - cones[k, base], py - cones[k, base + 1], pz - cones[k, base + 2]
    s = radius / max(_norm3(ex, ey, ez), 1e-300)
    out[0] = cones[k, base] + s * ex
    out[1] = cones[k, base + 1] + s * ey
    out[2] = cones[k, base + 2] + s * ez


@_jit
def peer_rows(r_ab, u, rho, bound, v_ref0, alpha, v_max, tau, c_max, table):
    """
    Build a vehicle's half-spaces from its peers: ``reciprocal.pair_constraints``, as rows.

    ``r_ab`` (P, 3), ``u = vbar_A - vbar_B`` (P, 3), ``rho`` (P,), ``bound`` (P,) the bound on
    |dw| (:func:`avo_ismc.core.reciprocal.relative_hulls`), ``alpha`` the reciprocity.
    Returns ``(contains_all, rows)``: a pair within micrometres of contact excludes every
    velocity (nothing is built then).
    """
    zero = np.zeros(3)
    _, contains_all, hulls = build_cones(zero, -r_ab, -u, rho, zero, 0.0, bound, tau, c_max,
                                         table)
    n = hulls.shape[0]
    if contains_all:
        return True, hulls[:0]
    rows = np.empty((n, N_COLUMNS))
    q = np.empty(3)
    normal = np.empty(3)
    kept = 0
    for k in range(n):
        if _inside(hulls, k, 0.0, 0.0, 0.0):
            _project(hulls, k, 0.0, 0.0, 0.0, q, normal)
        else:
            _nearest(hulls, k, 0.0, 0.0, 0.0, q)
            d = max(_norm3(q[0], q[1], q[2]), 1e-300)
            normal[0], normal[1], normal[2] = -q[0] / d, -q[1] / d, -q[2] / d
        px = v_ref0[0] + alpha * q[0]
        py = v_ref0[1] + alpha * q[1]
        pz = v_ref0[2] + alpha * q[2]
        if not normal[0] * px + normal[1] * py + normal[2] * pz > -v_max:
            continue                      # the plane does not cut the speed ball
        # halfspace_balls: a ball of radius R + eps centred R behind the plane
        reach = v_max + _norm3(px, py, pz)
        eps = 1.21 * (reach * reach) / (2.0 * HALFSPACE_BALL_MPS) + 1e-12
        row = rows[kept]
        row[0] = row[4] = px - HALFSPACE_BALL_MPS * normal[0]
        row[1] = row[5] = py - HALFSPACE_BALL_MPS * normal[1]
        row[2] = row[6] = pz - HALFSPACE_BALL_MPS * normal[2]
        row[R0] = row[R1] = HALFSPACE_BALL_MPS + eps
        _derive_row(row)
        kept += 1
    return False, rows[:kept]


@_jit(inline=True)
def _preferred(r, target, v_max, slowdown):
    """``guidance.preferred_velocity``."""
    ex, ey, ez = target[0] - r[0], target[1] - r[1], target[2] - r[2]
    dist = _norm3(ex, ey, ez)
    out = np.zeros(3)
    if dist < 1e-12:
        return out
    scale = v_max * min(1.0, dist / slowdown)
    out[0], out[1], out[2] = ex / dist * scale, ey / dist * scale, ez / dist * scale
    return out


@_jit
def start(r, target, v_max, slowdown, v_ref0, obs_pos, obs_vel, obs_radius, radius, margin,
          previous, has_previous, tau, c_max, table, extra, geometric, normals, roots):
    """
    Run ``AvoGuidance.decide`` after its first draws, in one call, as far as it goes.

    v^p (:func:`_preferred`), rho = ``radius + obs_radius + margin`` (``obs_radius`` (M,) or
    (1,)), the hulls of the obstacles left by pruning (:func:`build_cones`) followed by the
    rows ``extra`` (the peers' half-spaces, or none), then, if ``geometric`` (the refined
    minimiser), :func:`search_geometric` and, with an incumbent, :func:`search_refine` on the
    rounds' draws ``normals`` (R, S, 3) and ``roots`` (R, S).

    Returns the fields of :data:`Start`, ``(status, best, v_pref, cost, near, n_tested,
    tested, kept, cones)``: status :data:`DECIDED` with the decision ``best`` (clipped to V),
    :data:`EVERY_INSIDE` when every velocity is inside (nothing searched, for the numpy
    path), :data:`NO_INCUMBENT` after the geometric candidates (uniform samples next;
    ``tested`` holds every candidate tested), :data:`NOT_SEARCHED` for the uniform minimiser.
    """
    v_pref = _preferred(r, target, v_max, slowdown)
    speed_ref = _norm3(v_ref0[0], v_ref0[1], v_ref0[2])
    n = obs_pos.shape[0]
    rho = np.empty(n)
    one = obs_radius.shape[0] == 1
    for i in range(n):
        rho[i] = radius + obs_radius[0 if one else i] + margin
    kept, contains_all, cones = build_cones(r, obs_pos, obs_vel, rho, v_ref0, speed_ref,
                                            np.full(1, v_max), tau, c_max, table)
    if extra.shape[0]:
        cones = np.concatenate((cones, extra))
    none = np.zeros((0, 3))
    if contains_all or not geometric:
        return (EVERY_INSIDE if contains_all else NOT_SEARCHED, v_pref, v_pref, math.inf, kept,
                0, none, kept, cones)
    status, best, cost, near, n_tested, tested = search_geometric(cones, v_pref, previous,
                                                                  has_previous, v_max)
    if status == DECIDED:
        _clip_row(v_pref, v_max, best)
    elif status == INCUMBENT:
        best, n = search_refine(cones, normals, roots, v_pref, best, cost, near, v_max)
        n_tested += n
        status = DECIDED
    return status, best, v_pref, cost, near, n_tested, tested, kept, cones


@_jit
def search_geometric(cones, v_pref, previous, has_previous, v_max):
    """
    Run steps 1 and 2 of ``AvoGuidance._refined``: v^p, the warm start, ``project_out``.

    Returns ``(status, best, cost, near, n_tested, tested)``: status :data:`DECIDED` when v^p
    is admissible, :data:`INCUMBENT` with an incumbent, :data:`NO_INCUMBENT` without one
    (``tested`` then holds every candidate tested, for the sampling and the fallback that
    follow).
    """
    n_cones = cones.shape[0]
    every = np.arange(n_cones)
    best = np.zeros(3)
    seeds = np.empty((2 if has_previous else 1, 3))
    seeds[0] = v_pref
    if has_previous:
        _clip_row(previous, v_max, seeds[1])
    containing = np.empty(n_cones, np.int64)
    n_contain = 0
    for k in range(n_cones):
        if _inside(cones, k, v_pref[0], v_pref[1], v_pref[2]):
            containing[n_contain] = k
            n_contain += 1
    if n_contain == 0:
        best[:] = v_pref
        return DECIDED, best, 0.0, every, seeds.shape[0], seeds
    ok = np.zeros(seeds.shape[0], np.bool_)
    if has_previous:
        ok[1] = not _inside_any(cones, every, seeds[1, 0], seeds[1, 1], seeds[1, 2])
    cost, near = _consider(cones, seeds, ok, v_pref, best, math.inf, every)
    n_tested = seeds.shape[0]
    # project_out: the foot of v^p on each hull that contains it
    first = np.empty((n_contain, 3))
    feet = np.empty((n_contain, 3))
    normals = np.empty((n_contain, 3))
    fcost = np.empty(n_contain)
    x = np.empty(3)
    for q in range(n_contain):
        _project(cones, containing[q], v_pref[0], v_pref[1], v_pref[2], feet[q], normals[q])
        for d in range(3):
            x[d] = feet[q, d] + _PUSH_MPS * normals[q, d]
        _clip_row(x, v_max, first[q])
        fcost[q] = _norm3(first[q, 0] - v_pref[0], first[q, 1] - v_pref[1],
                          first[q, 2] - v_pref[2])
    n_first = 0
    for q in range(n_contain):
        if fcost[q] < cost:
            n_first += 1
    order = np.argsort(fcost)[:n_first]
    tested = seeds
    if n_first == 0:
        return ((INCUMBENT if cost < math.inf else NO_INCUMBENT), best, cost, near, n_tested,
                tested)
    first, feet, normals = first[order], feet[order], normals[order]
    old_near = near
    # the membership matrix of the feet in the hulls of ``near``: whole rows while the pairs
    # below need them (the first _MAX_PAIRS entries, row-major), then only whether a row has any
    inside = np.zeros((n_first, old_near.shape[0]), np.bool_)
    free = np.empty(n_first, np.bool_)
    n_hits = 0
    for q in range(n_first):
        if n_hits < _MAX_PAIRS:
            for col in range(old_near.shape[0]):
                hit = _inside(cones, old_near[col], first[q, 0], first[q, 1], first[q, 2])
                inside[q, col] = hit
                n_hits += hit
            free[q] = not inside[q].any()
        else:
            free[q] = not _inside_any(cones, old_near, first[q, 0], first[q, 1], first[q, 2])
    n_tested += n_first
    if cost == math.inf:
        tested = np.concatenate((tested, first))
    cost, near = _consider(cones, first, free, v_pref, best, cost, near)
    # pairs of the nearest feet first, row-major, at most _MAX_PAIRS
    pts = np.empty((_MAX_PAIRS, 3))
    n_pts = 0
    n_pairs = 0
    foot2 = np.empty(3)
    normal2 = np.empty(3)
    for q in range(n_first):
        if n_pairs >= _MAX_PAIRS:
            break
        b1 = normals[q, 0] * feet[q, 0] + normals[q, 1] * feet[q, 1] + normals[q, 2] * feet[q, 2]
        for col in range(old_near.shape[0]):
            if not inside[q, col]:
                continue
            if n_pairs >= _MAX_PAIRS:
                break
            n_pairs += 1
            _project(cones, old_near[col], first[q, 0], first[q, 1], first[q, 2], foot2,
                     normal2)
            b2 = normal2[0] * foot2[0] + normal2[1] * foot2[1] + normal2[2] * foot2[2]
            if _two_halfspaces(v_pref, normals[q], b1, normal2, b2, x):
                for d in range(3):
                    x[d] = x[d] + _PUSH_MPS * (normals[q, d] + normal2[d])
                _clip_row(x, v_max, pts[n_pts])
                n_pts += 1
    if n_pts:
        old_cost = cost
        cost, near, n = _test(cones, pts[:n_pts], v_pref, best, cost, near)
        n_tested += n
        if old_cost == math.inf and n:
            # every candidate was kept (no incumbent bounds them)
            tested = np.concatenate((tested, pts[:n_pts]))
    return (INCUMBENT if cost < math.inf else NO_INCUMBENT), best, cost, near, n_tested, tested


@_jit
def search_samples(cones, samples, v_pref, best, cost, near):
    """``RefinedSearch.sample`` (step 3): returns ``(cost, near, n_tested)``."""
    dist = np.empty(samples.shape[0])
    for i in range(samples.shape[0]):
        dist[i] = _norm3(samples[i, 0] - v_pref[0], samples[i, 1] - v_pref[1],
                         samples[i, 2] - v_pref[2])
    ordered = samples[np.argsort(dist)]
    n_tested = 0
    for lo in range(0, ordered.shape[0], _SAMPLE_CHUNK):
        cost, near, n = _test(cones, ordered[lo:lo + _SAMPLE_CHUNK], v_pref, best, cost, near)
        n_tested += n
    return cost, near, n_tested


@_jit
def ball_points(normals, roots, radius, centre):
    """
    ``uniform_ball`` from its draws: ``standard_normal((n, 3))`` and ``random(n) ** (1 / 3)``.

    The cube roots come from numpy: its SIMD power differs from the C library's (which numba
    calls) in the last bit of about 6 % of the values.
    """
    n = roots.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        d = max(_norm3(normals[i, 0], normals[i, 1], normals[i, 2]), 1e-300)
        s = radius * roots[i]
        for k in range(3):
            out[i, k] = normals[i, k] / d * s + centre[k]
    return out


@_jit
def search_refine(cones, normals, roots, v_pref, best, cost, near, v_max):
    """
    ``RefinedSearch.refine`` (step 4) from the draws of every round (R, S, 3), (R, S).

    Returns ``(v_check, n_tested)``: the incumbent clipped to V (as ``AvoGuidance.decide``
    clips it); a round is skipped, and its draws unused, once the incumbent is v^p itself.
    """
    radius = min(cost, 0.25 * v_max)
    rounds = roots.shape[0]
    n_local = roots.shape[1]
    n_tested = 0
    cands = np.empty((n_local + 6, 3))
    for rnd in range(rounds):
        if cost == 0.0:
            break
        local = ball_points(normals[rnd], roots[rnd], radius, best)
        for i in range(n_local):
            _clip_row(local[i], v_max, cands[i])
        f = 1.0
        row = np.empty(3)
        for i in range(6):
            f *= 0.5
            for k in range(3):
                row[k] = best[k] + f * (v_pref[k] - best[k])
            _clip_row(row, v_max, cands[n_local + i])
        cost, near, n = _test(cones, cands, v_pref, best, cost, near)
        n_tested += n
        radius *= 0.5
    v_check = np.empty(3)
    _clip_row(best, v_max, v_check)
    return v_check, n_tested


@_jit
def nearest_admissible(cones, cands, v_pref):
    """
    Return the uniform minimiser's pick: the admissible candidate nearest to v^p, or -1.

    The candidates are tested nearest first, so the search stops at the first admissible one;
    ties keep the lower index, as ``np.argmin`` does.
    """
    n = cands.shape[0]
    dist = np.empty(n)
    for i in range(n):
        dist[i] = _norm3(cands[i, 0] - v_pref[0], cands[i, 1] - v_pref[1],
                         cands[i, 2] - v_pref[2])
    every = np.arange(cones.shape[0])
    for i in np.argsort(dist, kind='mergesort'):
        if not _inside_any(cones, every, cands[i, 0], cands[i, 1], cands[i, 2]):
            return i
    return -1


@_jit
def clearances(cands, r_ab, v_b, v_ref0, rho, table, c_max, clearance_from_s):
    """
    Return each candidate's predicted clearance: ``ConservativeAvoTest.evaluate``'s, compiled.

    ``cands`` (N, 3), ``r_ab``, ``v_b`` (M, 3), ``v_ref0`` (3,), ``rho`` (M,): a lower bound on
    the minimum of distance - rho over ``[clearance_from_s, tau]`` for each candidate, the
    minimum over the segments that any candidate may reach (``earliest_contact`` with the
    candidates' largest |v| and |v - vbar0|) of ``sqrt(dist2) - rho - c |v - vbar0|``; inf
    where none is. The same terms in the same order as the numpy test, but the dot products
    summed in order where numpy multiplies matrices: the last bits may differ.
    """
    t0, t1, g0, g1, cc, h0, h1 = table
    n = cands.shape[0]
    out = np.full(n, np.inf)
    if n == 0 or r_ab.shape[0] == 0:
        return out
    vv = np.empty(n)
    dv = np.empty(n)
    speed_max = 0.0
    dv_max = 0.0
    for i in range(n):
        vx, vy, vz = cands[i, 0], cands[i, 1], cands[i, 2]
        vv[i] = vx * vx + vy * vy + vz * vz
        dv[i] = _norm3(vx - v_ref0[0], vy - v_ref0[1], vz - v_ref0[2])
        speed_max = max(speed_max, vv[i])
        dv_max = max(dv_max, dv[i])
    speed_max = math.sqrt(speed_max)
    for m in range(r_ab.shape[0]):
        rx, ry, rz = r_ab[m, 0], r_ab[m, 1], r_ab[m, 2]
        bx, by, bz = v_b[m, 0], v_b[m, 1], v_b[m, 2]
        s_min = _reach_time(rx, ry, rz, bx, by, bz, rho[m], speed_max, dv_max, c_max)
        for j in range(t0.shape[0]):
            if t1[j] < s_min or t1[j] < clearance_from_s:
                continue
            a0x, a0y, a0z, a1x, a1y, a1z = _segment_ends(rx, ry, rz, bx, by, bz, v_ref0,
                                                         t0[j], t1[j], g0[j], g1[j])
            aa0 = a0x * a0x + a0y * a0y + a0z * a0z
            aa1 = a1x * a1x + a1y * a1y + a1z * a1z
            a01 = a0x * a1x + a0y * a1y + a0z * a1z
            hh0, hh1 = h0[j], h1[j]
            for i in range(n):
                vx, vy, vz = cands[i, 0], cands[i, 1], cands[i, 2]
                av0 = a0x * vx + a0y * vy + a0z * vz
                av1 = a1x * vx + a1y * vy + a1z * vz
                p00 = aa0 + 2.0 * hh0 * av0 + (hh0 * hh0) * vv[i]
                p11 = aa1 + 2.0 * hh1 * av1 + (hh1 * hh1) * vv[i]
                p01 = a01 + hh1 * av0 + hh0 * av1 + (hh0 * hh1) * vv[i]
                pd = p01 - p00
                dd = max(p11 - 2.0 * p01 + p00, 1e-300)
                lam = min(max(-pd / dd, 0.0), 1.0)
                dist2 = p00 + lam * (2.0 * pd + lam * dd)
                gap = math.sqrt(max(dist2, 0.0)) - (rho[m] + cc[j] * dv[i])
                if gap < out[i]:
                    out[i] = gap
    return out


@_jit(inline=True, fleet=True)
def _before(d2, x, y, z, j, e2, ex, ey, ez, e):
    """Whether row j (squared distance, position) comes before row e: neighbours' order."""
    if d2 != e2:
        return d2 < e2
    if x != ex:
        return x < ex
    if y != ey:
        return y < ey
    if z != ez:
        return z < ez
    return j < e


@_jit(parallel=True, fleet=True)
def nearest_peers(pos, k):
    """
    Return every row's k nearest other rows, -1 padded: ``neighbours.nearest`` over a grid.

    The rows are binned into a uniform grid of about one row per cell; each row's search visits
    the cells in rings of growing Chebyshev radius s about its own, and stops once it holds k
    rows nearer than ``s * cell`` (every row of a farther ring is at least that far), or the
    rings leave the grid. The order is :mod:`avo_ismc.core.avo.neighbours`' (distance, position,
    row), so the result is the reference's, row for row.
    """
    n = pos.shape[0]
    out = np.full((n, k), -1, np.int64)
    if n < 2 or k < 1:
        return out
    lo = np.empty(3)
    hi = np.empty(3)
    for d in range(3):
        lo[d] = pos[0, d]
        hi[d] = pos[0, d]
    for i in range(n):
        for d in range(3):
            lo[d] = min(lo[d], pos[i, d])
            hi[d] = max(hi[d], pos[i, d])
    extent = max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])
    per_axis = max(1, int(math.ceil(n ** (1.0 / 3.0))))
    cell = extent / per_axis if extent > 0.0 else 1.0
    dims = np.empty(3, np.int64)
    for d in range(3):
        dims[d] = min(per_axis, int((hi[d] - lo[d]) / cell)) + 1
    n_cells = dims[0] * dims[1] * dims[2]
    of = np.empty((n, 3), np.int64)
    cell_of = np.empty(n, np.int64)
    count = np.zeros(n_cells + 1, np.int64)
    for i in range(n):
        for d in range(3):
            of[i, d] = min(dims[d] - 1, int((pos[i, d] - lo[d]) / cell))
        c = (of[i, 0] * dims[1] + of[i, 1]) * dims[2] + of[i, 2]
        cell_of[i] = c
        count[c + 1] += 1
    for c in range(n_cells):
        count[c + 1] += count[c]
    items = np.empty(n, np.int64)
    fill = count[:-1].copy()
    for i in range(n):
        items[fill[cell_of[i]]] = i
        fill[cell_of[i]] += 1
    max_ring = max(dims[0], dims[1], dims[2])
    for i in prange(n):
        best = np.full(k, -1, np.int64)
        best_d2 = np.full(k, np.inf)
        held = 0
        x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
        for s in range(max_ring + 1):
            for a in range(of[i, 0] - s, of[i, 0] + s + 1):
                if a < 0 or a >= dims[0]:
                    continue
                for b in range(of[i, 1] - s, of[i, 1] + s + 1):
                    if b < 0 or b >= dims[1]:
                        continue
                    for c in range(of[i, 2] - s, of[i, 2] + s + 1):
                        if c < 0 or c >= dims[2]:
                            continue
                        if max(abs(a - of[i, 0]), abs(b - of[i, 1]), abs(c - of[i, 2])) != s:
                            continue                    # an inner ring's cell: seen
                        cc = (a * dims[1] + b) * dims[2] + c
                        for q in range(count[cc], count[cc + 1]):
                            j = items[q]
                            if j == i:
                                continue
                            dx, dy, dz = pos[j, 0] - x, pos[j, 1] - y, pos[j, 2] - z
                            d2 = dx * dx + dy * dy + dz * dz
                            if held == k:
                                e = best[k - 1]
                                if not _before(d2, pos[j, 0], pos[j, 1], pos[j, 2], j,
                                               best_d2[k - 1], pos[e, 0], pos[e, 1], pos[e, 2],
                                               e):
                                    continue
                                slot = k - 1
                            else:
                                slot = held
                                held += 1
                            # insertion into the sorted rows
                            while slot > 0:
                                e = best[slot - 1]
                                if not _before(d2, pos[j, 0], pos[j, 1], pos[j, 2], j,
                                               best_d2[slot - 1], pos[e, 0], pos[e, 1],
                                               pos[e, 2], e):
                                    break
                                best[slot] = e
                                best_d2[slot] = best_d2[slot - 1]
                                slot -= 1
                            best[slot] = j
                            best_d2[slot] = d2
            # every row of ring s + 1 or beyond is at least s * cell away (less a rounding)
            bound = s * cell * (1.0 - 1e-9)
            if held == k and best_d2[k - 1] < bound * bound:
                break
        for q in range(k):
            out[i, q] = best[q]
    return out


@_jit(fleet=True)
def mutual_peers(near):
    """
    Return ``neighbours.mutual`` of ``near`` (V, k) as sparse rows ``(indptr, indices)``.

    Row i's peers are ``indices[indptr[i]:indptr[i + 1]]``, ascending: every j with j in
    ``near[i]`` or i in ``near[j]``.
    """
    n, k = near.shape
    degree = np.zeros(n, np.int64)
    for i in range(n):
        for q in range(k):
            j = near[i, q]
            if j >= 0:
                degree[i] += 1
                degree[j] += 1
    start_of = np.zeros(n + 1, np.int64)
    for i in range(n):
        start_of[i + 1] = start_of[i] + degree[i]
    both = np.empty(start_of[n], np.int64)
    fill = start_of[:-1].copy()
    for i in range(n):
        for q in range(k):
            j = near[i, q]
            if j >= 0:
                both[fill[i]] = j
                fill[i] += 1
                both[fill[j]] = i
                fill[j] += 1
    indptr = np.zeros(n + 1, np.int64)
    indices = np.empty(start_of[n], np.int64)
    m = 0
    for i in range(n):
        row = np.sort(both[start_of[i]:start_of[i + 1]])
        for q in range(row.shape[0]):
            if q == 0 or row[q] != row[q - 1]:
                indices[m] = row[q]
                m += 1
        indptr[i + 1] = m
    return indptr, indices[:m]


@_jit(parallel=True, fleet=True)
def fleet_start(r, v_ref, target, radius, obs_pos, obs_vel, obs_radius, margin, v_max,
                slowdown, alpha, tau, c_max, table, previous, has_previous, normals, roots,
                indptr, indices):
    """
    Run :func:`start` for every vehicle of a fleet, with its peers' half-spaces, in one call.

    What ``compiled.decide`` does for each vehicle up to its first result, as that vehicle's
    guidance would do it alone (``AvoGuidance._peer_states``, :func:`peer_rows`,
    :func:`start`, :func:`prune` of the peers): the refined minimiser, reciprocity below 1.
    Vehicle i takes the peers ``indices[indptr[i]:indptr[i + 1]]`` (ascending, as its own
    guidance lists them), its row of ``r``, ``v_ref`` (the references, which its peers see as
    well), ``target``, ``radius``, ``previous`` (``has_previous``), and its rounds' draws
    ``normals[i]`` (R, S, 3), ``roots[i]`` (R, S).

    Returns ``(status, best, v_pref, n_tested, n_kept)``, (V,), (V, 3), (V, 3), (V,), (V,):
    :func:`start`'s status (:data:`EVERY_INSIDE` also when a peer excludes every velocity),
    decision, v^p and candidates tested, and the obstacles and peers left by pruning. A vehicle
    whose status is not :data:`DECIDED` is for its own guidance to finish.
    """
    n = r.shape[0]
    out = _fleet_outputs(n)
    for i in prange(n):
        _fleet_one(i, r, v_ref, target, radius, obs_pos, obs_vel, obs_radius, margin, v_max,
                   slowdown, alpha, tau, c_max, table, previous, has_previous, normals, roots,
                   indptr, indices, out[0], out[1], out[2], out[3], out[4])
    return out


@_jit(fleet=True)
def fleet_start_serial(r, v_ref, target, radius, obs_pos, obs_vel, obs_radius, margin, v_max,
                       slowdown, alpha, tau, c_max, table, previous, has_previous, normals,
                       roots, indptr, indices):
    """
    Run :func:`fleet_start` on one thread.

    A function of its own, not ``fleet_start`` compiled without ``parallel``: numba's cache
    keeps one entry per function, whatever its options, so a twin of the same function would
    load the other's code.
    """
    n = r.shape[0]
    out = _fleet_outputs(n)
    for i in range(n):
        _fleet_one(i, r, v_ref, target, radius, obs_pos, obs_vel, obs_radius, margin, v_max,
                   slowdown, alpha, tau, c_max, table, previous, has_previous, normals, roots,
                   indptr, indices, out[0], out[1], out[2], out[3], out[4])
    return out


@_jit(inline=True, fleet=True)
def _fleet_outputs(n):
    """Return the arrays of :func:`fleet_start`'s result, for ``n`` vehicles."""
    return (np.empty(n, np.int64), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, np.int64),
            np.zeros(n, np.int64))


@_jit(fleet=True)
def _fleet_one(i, r, v_ref, target, radius, obs_pos, obs_vel, obs_radius, margin, v_max,
               slowdown, alpha, tau, c_max, table, previous, has_previous, normals, roots,
               indptr, indices, status, best, v_pref, n_tested, n_kept):
    """Vehicle ``i`` of :func:`fleet_start`, into its rows of the outputs."""
    lo, hi = indptr[i], indptr[i + 1]
    p = hi - lo
    pr = np.empty((p, 3))
    pv = np.empty((p, 3))
    u = np.empty((p, 3))
    prho = np.empty(p)
    bound = np.empty(p)
    speed = _norm3(v_ref[i, 0], v_ref[i, 1], v_ref[i, 2])
    for q in range(p):
        j = indices[lo + q]
        for d in range(3):
            pr[q, d] = r[i, d] - r[j, d]
            pv[q, d] = v_ref[j, d]
            u[q, d] = v_ref[i, d] - v_ref[j, d]
        prho[q] = radius[i] + radius[j] + 2.0 * margin
        bound[q] = 2.0 * v_max + (speed + _norm3(pv[q, 0], pv[q, 1], pv[q, 2]))
    extra = np.zeros((0, N_COLUMNS))
    if p:
        everything, extra = peer_rows(pr, u, prho, bound, v_ref[i], alpha, v_max, tau, c_max,
                                      table)
        if everything:
            status[i] = EVERY_INSIDE
            return
    s = start(r[i], target[i], v_max, slowdown, v_ref[i], obs_pos, obs_vel, obs_radius,
              radius[i], margin, previous[i], has_previous[i], tau, c_max, table, extra, True,
              normals[i], roots[i])
    status[i] = s[0]
    for d in range(3):
        best[i, d] = s[1][d]
        v_pref[i, d] = s[2][d]
    n_tested[i] = s[5]
    n_kept[i] = s[7].shape[0]
    if p:
        n_kept[i] += prune(pr, pv, prho, speed, v_max, tau, c_max).shape[0]


def _probe():
    """Compile (or load from the cache) every kernel on a small problem; return why not."""
    try:
        breaks = np.array([0.0, 0.1, 0.5])
        g = gamma(breaks, 0.2)
        t0, t1 = breaks[:-1], breaks[1:]
        table = np.stack([t0, t1, g[:-1], g[1:], np.full(2, 1e-4), t0 + g[:-1], t1 + g[1:]])
        draws = (np.zeros((1, 2, 3)), np.full((1, 2), 0.5))
        status, best, v_pref, cost, near, _, _, _, cones = start(
            np.zeros(3), np.array([9.0, 0.0, 0.0]), 1.5, 2.0, np.zeros(3),
            np.array([[2.0, 0.0, 0.0]]), np.zeros((1, 3)), np.array([0.2]), 0.3, 0.0,
            np.zeros(3), True, 15.0, 1e-4, table, NO_ROWS, True, *draws)
        cost, near, _ = search_samples(cones, np.zeros((2, 3)), v_pref, best, cost, near)
        search_refine(cones, *draws, v_pref, best, cost, near, 1.5)
        nearest_admissible(cones, np.zeros((2, 3)), v_pref)
        inside_any(cones, near, np.zeros((1, 3)))
        peer_rows(np.array([[3.0, 0.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]]), np.ones(1),
                  np.full(1, 4.0), np.zeros(3), 0.5, 1.5, 15.0, 1e-4, table)
        prune(np.array([[3.0, 0.0, 0.0]]), np.zeros((1, 3)), np.ones(1), 0.0, 1.5, 15.0, 1e-4)
        clearances(np.zeros((2, 3)), np.array([[3.0, 0.0, 0.0]]), np.zeros((1, 3)),
                   np.zeros(3), np.ones(1), table, 1e-4, 0.2)
    except Exception as error:  # compiling failed: say why, the numpy path stays
        return f'numba could not compile the kernel ({type(error).__name__}: {error})'
    return None


def _probe_fleet():
    """Compile (or load from the cache) the fleet's kernels on a small problem; return why not."""
    try:
        breaks = np.array([0.0, 0.1, 0.5])
        g = gamma(breaks, 0.2)
        t0, t1 = breaks[:-1], breaks[1:]
        table = np.stack([t0, t1, g[:-1], g[1:], np.full(2, 1e-4), t0 + g[:-1], t1 + g[1:]])
        positions = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
        indptr, indices = mutual_peers(nearest_peers(positions, 1))
        for fleet in (fleet_start_serial, fleet_start):
            fleet(positions, np.zeros((3, 3)), np.full((3, 3), 9.0), np.full(3, 0.3),
                  np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), 0.0, 1.5, 2.0, 0.5, 15.0,
                  1e-4, table, np.zeros((3, 3)), np.zeros(3, np.bool_), np.zeros((3, 1, 2, 3)),
                  np.full((3, 1, 2), 0.5), indptr, indices)
    except Exception as error:  # compiling failed: say why, the fleet decides vehicle by vehicle
        return f'numba could not compile the fleet kernel ({type(error).__name__}: {error})'
    return None
