"""
Velocity-space hulls of the conservative AVO test: :class:`ConeSet`, :func:`dot3`, :func:`norm3`.

Each segment of :class:`~avo_ismc.core.avo.conservative.ConservativeAvoTest` excludes a convex
"round cone", the hull of two balls; the peers' reciprocal half-spaces
(:mod:`avo_ismc.core.reciprocal`) are balls of the same set. The test, the search and the
reciprocal form build on this module, which imports none of them.
"""

import math

import numpy as np

# Elements of one (candidates x cones) block of the v-space test.
_CONE_BLOCK = 200_000


def dot3(a, b):
    """
    Return the row-wise dot products of two (..., 3) arrays, summed in order.

    ``a0 b0 + a1 b1 + a2 b2``: elementwise operations round the same on every machine and in the
    compiled kernel, which sums the same way; ``einsum`` and BLAS may use fused multiply-adds,
    whose last bit differs, and the sliding mode's sign() turns a last bit into a different
    closed-loop run.

    Parameters
    ----------
    a, b : array_like, (..., 3)
        The vectors, broadcast against each other.

    Returns
    -------
    numpy.ndarray, (...)
        The dot product of each pair of rows.

    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def norm3(v) -> float:
    """
    Return the length of one 3-vector, its squares summed in order (as :func:`dot3`).

    ``np.linalg.norm`` of one vector is a BLAS dot product, which may use fused multiply-adds:
    its last bit can differ from the compiled kernel's.

    Parameters
    ----------
    v : array_like, (3,)
        The vector.

    Returns
    -------
    float
        ``sqrt(v0 v0 + v1 v1 + v2 v2)``.

    """
    return math.sqrt(float(dot3(v, v)))


class ConeSet:
    r"""
    The conservative test in velocity space: each segment excludes a convex "round cone".

    For a segment with ends ``a_k + h_k v`` (k = 0, 1; ``h_1 > h_0 > 0``) and threshold
    ``thr``, ``min_lambda |a_lambda + h_lambda v| < thr`` holds exactly when ``v`` lies in a
    ball ``B(-a_lambda / h_lambda, thr / h_lambda)``. Centre and radius are both affine in
    ``1 / h_lambda``, so the union of these balls is the convex hull of the two end balls
    ``B(c_k, R_k)``, ``c_k = -a_k / h_k``, ``R_k = thr / h_k`` (``R_0 > R_1``). Membership of
    this hull and the nearest point of its boundary have closed forms, in the plane through
    the axis: ``y`` the axial and ``x`` the radial coordinate from ``c_0``, ``l = |c_1 - c_0|``
    and ``sin(phi) = (R_0 - R_1) / l``. The lateral surface is the line
    ``y sin(phi) + x cos(phi) = R_0`` between its tangent points; a point belongs to the
    lateral part when ``0 <= y cos(phi) - x sin(phi) <= l cos(phi)``, otherwise to a cap.
    When one ball contains the other (``l <= R_0 - R_1``) the hull is ``B(c_0, R_0)``.

    The threshold is ``rho + c_j (v_max + |vbar0|)``, the largest inflation over V, so this
    set contains the p-space test's set
    (:meth:`avo_ismc.core.avo.conservative.ConservativeAvoTest.evaluate`).
    """

    def __init__(self, c0, r0, c1, r1, contains_all=False):
        self.c0, self.r0, self.c1, self.r1 = c0, r0, c1, r1
        #: a segment within reach starts at s < conservative.H_MIN_S: every velocity is inside
        self.contains_all = bool(contains_all)
        ba = c1 - c0
        length = np.sqrt(dot3(ba, ba))
        self.length = length
        self.axis = ba / np.maximum(length, 1e-300)[:, None]
        self.nested = length <= r0 - r1
        self.sin_phi = np.where(self.nested, 0.0, (r0 - r1) / np.maximum(length, 1e-300))
        self.cos_phi = np.sqrt(np.maximum(1.0 - self.sin_phi ** 2, 0.0))
        # v @ _lin gives (v.axis, v.c0) for every cone at once
        self._lin = np.concatenate([self.axis, c0]).T
        self._y_off = dot3(c0, self.axis)
        self._c0_sq = dot3(c0, c0)
        self._r0_sq, self._r1_sq, self._l_sq = r0 * r0, r1 * r1, length * length
        self._lat_end = np.where(self.nested, -1.0, length * self.cos_phi)

    def __len__(self):
        return len(self.r0)

    @classmethod
    def empty(cls, contains_all=False) -> 'ConeSet':
        """
        Return a set of no cones.

        Parameters
        ----------
        contains_all : bool
            True for the set that contains every velocity (a segment within reach of contact).

        Returns
        -------
        ConeSet
            The empty set, or the set of everything.

        """
        none = np.zeros((0, 3))
        return cls(none, np.zeros(0), none, np.zeros(0), contains_all=contains_all)

    @classmethod
    def concatenate(cls, sets) -> 'ConeSet':
        """
        Return one set of the cones of several.

        Parameters
        ----------
        sets : sequence of ConeSet
            The sets, in order.

        Returns
        -------
        ConeSet
            Their cones in that order; the set of everything if any of them contains everything.

        """
        if any(s.contains_all for s in sets):
            return cls.empty(contains_all=True)
        if not sets:
            return cls.empty()
        return cls(np.concatenate([s.c0 for s in sets]), np.concatenate([s.r0 for s in sets]),
                   np.concatenate([s.c1 for s in sets]), np.concatenate([s.r1 for s in sets]))

    def subset(self, keep):
        """
        Return some of the cones.

        Parameters
        ----------
        keep : numpy.ndarray
            An index or boolean mask array over the cones.

        Returns
        -------
        ConeSet
            The cones ``keep``, with their derived fields.

        """
        out = ConeSet.__new__(ConeSet)
        for name, value in vars(self).items():
            if name == '_lin':
                continue
            out.__dict__[name] = value[keep] if isinstance(value, np.ndarray) else value
        out._lin = np.concatenate([out.axis, out.c0]).T
        return out

    def _inside_block(self, v):
        n = len(self)
        lin = v @ self._lin
        y = lin[:, :n] - self._y_off
        q2 = dot3(v, v)[:, None] - 2.0 * lin[:, n:] + self._c0_sq
        x = np.sqrt(np.maximum(q2 - y * y, 0.0))
        w = y * self.cos_phi - x * self.sin_phi
        inside = q2 < self._r0_sq
        inside |= q2 - 2.0 * self.length * y + self._l_sq < self._r1_sq
        inside |= ((w >= 0.0) & (w <= self._lat_end)
                   & (y * self.sin_phi + x * self.cos_phi < self.r0))
        return inside

    def inside_matrix(self, v):
        """
        Return the membership of each candidate in each cone (the open hulls).

        Parameters
        ----------
        v : array_like, (N, 3)
            Candidate velocities [m/s].

        Returns
        -------
        numpy.ndarray of bool, (N, P)
            Whether candidate i lies in cone j; (N, 1) of True for the set of everything.

        """
        v = np.asarray(v, dtype=float).reshape(-1, 3)
        if self.contains_all:
            return np.ones((len(v), max(len(self), 1)), dtype=bool)
        return self._inside_block(v)

    def inside(self, v):
        """
        Return whether each candidate lies in the union of the cones.

        Parameters
        ----------
        v : array_like, (N, 3)
            Candidate velocities [m/s], tested in blocks of bounded memory.

        Returns
        -------
        numpy.ndarray of bool, (N,)
            True where a candidate is inside some cone.

        """
        v = np.asarray(v, dtype=float).reshape(-1, 3)
        if self.contains_all:
            return np.ones(len(v), dtype=bool)
        if len(self) == 0:
            return np.zeros(len(v), dtype=bool)
        step = max(1, _CONE_BLOCK // len(self))
        if len(v) <= step:
            return self._inside_block(v).any(axis=1)
        return np.concatenate([self._inside_block(v[lo:lo + step]).any(axis=1)
                               for lo in range(0, len(v), step)])

    def distance_lower_bound(self, point):
        """
        Return a lower bound on the distance from a point to each cone.

        Parameters
        ----------
        point : array_like, (3,)
            The point [m/s] (v^p in the search).

        Returns
        -------
        numpy.ndarray, (P,)
            The distance to each cone's axis segment minus its larger radius: at most the
            distance to the cone, and <= 0 inside it.

        """
        q = np.asarray(point, dtype=float) - self.c0
        lam = np.clip(dot3(q, self.axis), 0.0, self.length)
        return np.linalg.norm(q - lam[:, None] * self.axis, axis=1) - self.r0

    def nearest(self, points, cone):
        """
        Return the nearest point of a cone to each point outside it.

        In the plane through the axis: the lateral line between its tangent points, else the cap
        whose side of the tangent line the point is on (exact for outside points).

        Parameters
        ----------
        points : array_like, (K, 3)
            Points outside their cones.
        cone : numpy.ndarray of int, (K,)
            The cone of each point.

        Returns
        -------
        numpy.ndarray, (K, 3)
            The nearest point of ``cone[k]`` to ``points[k]``.

        """
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        c0, c1, axis = self.c0[cone], self.c1[cone], self.axis[cone]
        r0, r1 = self.r0[cone], self.r1[cone]
        sin_phi, cos_phi, nested = self.sin_phi[cone], self.cos_phi[cone], self.nested[cone]
        q = points - c0
        y = dot3(q, axis)
        radial = q - y[:, None] * axis
        x = np.linalg.norm(radial, axis=1)
        radial = radial / np.maximum(x, 1e-300)[:, None]
        w = y * cos_phi - x * sin_phi
        lateral = ~nested & (w >= 0.0) & (w <= self._lat_end[cone])
        normal_lat = cos_phi[:, None] * radial + sin_phi[:, None] * axis
        dist_lat = y * sin_phi + x * cos_phi - r0
        foot_lat = points - dist_lat[:, None] * normal_lat
        cap1 = ~nested & (w > self._lat_end[cone])
        centre = np.where(cap1[:, None], c1, c0)
        radius = np.where(cap1, r1, r0)
        rel = points - centre
        norm = np.maximum(np.linalg.norm(rel, axis=1), 1e-300)
        foot_cap = centre + (radius / norm)[:, None] * rel
        return np.where(lateral[:, None], foot_lat, foot_cap)

    def project(self, points, cone):
        """
        Return the nearest boundary point of a cone to each point inside it, and the normal there.

        Of the three pieces of the boundary (cap 0, lateral surface, cap 1), the nearest foot that
        lies on its own piece is taken.

        Parameters
        ----------
        points : array_like, (K, 3)
            Points inside their cones.
        cone : numpy.ndarray of int, (K,)
            The cone of each point.

        Returns
        -------
        feet : numpy.ndarray, (K, 3)
            The nearest boundary point of ``cone[k]`` to ``points[k]``.
        normals : numpy.ndarray, (K, 3)
            The outward unit normal at each foot.

        """
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        c0, c1, axis = self.c0[cone], self.c1[cone], self.axis[cone]
        r0, r1, length = self.r0[cone], self.r1[cone], self.length[cone]
        sin_phi, cos_phi, nested = self.sin_phi[cone], self.cos_phi[cone], self.nested[cone]
        q = points - c0
        y = dot3(q, axis)
        radial = q - y[:, None] * axis
        x = np.linalg.norm(radial, axis=1)
        on_axis = x <= 1e-12
        radial = radial / np.maximum(x, 1e-300)[:, None]
        if on_axis.any():
            # on the axis any unit vector normal to it will do
            ortho = np.cross(axis, np.array([1.0, 0.0, 0.0]))
            alt = np.cross(axis, np.array([0.0, 1.0, 0.0]))
            ortho = np.where((np.linalg.norm(ortho, axis=1) > 0.5)[:, None], ortho, alt)
            ortho /= np.linalg.norm(ortho, axis=1, keepdims=True)
            radial[on_axis] = ortho[on_axis]
        # lateral foot, valid between the two tangent circles
        w = y * cos_phi - x * sin_phi
        ok_lat = (w >= 0.0) & (w <= self._lat_end[cone])
        depth_lat = np.where(ok_lat, r0 - (y * sin_phi + x * cos_phi), np.inf)
        normal_lat = cos_phi[:, None] * radial + sin_phi[:, None] * axis
        # cap feet, radially from either centre; a direction d is on cap 0 when
        # d_axial cos(phi) - d_radial sin(phi) <= 0 and on cap 1 when >= 0
        qn = np.linalg.norm(q, axis=1)
        dir0 = np.where((qn > 1e-12)[:, None], q / np.maximum(qn, 1e-300)[:, None], -axis)
        depth0 = np.where(nested | (w <= 0.0), r0 - qn, np.inf)
        qb = points - c1
        qbn = np.linalg.norm(qb, axis=1)
        dir1 = np.where((qbn > 1e-12)[:, None], qb / np.maximum(qbn, 1e-300)[:, None], axis)
        depth1 = np.where(~nested & ((y - length) * cos_phi - x * sin_phi >= 0.0),
                          r1 - qbn, np.inf)
        depth = np.stack([depth_lat, depth0, depth1])
        depth = np.where(depth < 0.0, np.inf, depth)
        which = np.argmin(depth, axis=0)
        rows = np.arange(len(which))
        normals = np.stack([normal_lat, dir0, dir1])[which, rows]
        best = depth[which, rows]
        feet = points + np.where(np.isfinite(best), best, 0.0)[:, None] * normals
        return feet, normals
