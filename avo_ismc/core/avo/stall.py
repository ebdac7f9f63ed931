r"""
Deadlocks: a vehicle that stops closing on its target while it could, and the tie-break.

Reciprocal methods stall in symmetric scenes: two vehicles, or a ring of them, whose
admissible sets are not empty but whose nearest admissible velocities to v^p cancel out, so that
none comes closer. Users of RVO2 and ORCA meet it again and again. :class:`Stall` watches every
vehicle of a fleet (one vehicle is a fleet of one, in its guidance node):

* **Detection.** A vehicle is *stalled* when, for ``guidance.stall_time_s`` (5 s; 0 switches
  this off), its distance to its target has not fallen by :data:`PROGRESS` of what full speed
  would have closed in that time (``0.1 v_max stall_time_s``, 0.75 m at 1.5 m/s), while every
  one of its decisions in that time had an admissible velocity and it was farther than
  ``slowdown_radius_m`` from its target (where v^p slows down by design). A decision without an
  admissible velocity (the fallback), a safe stop, or progress, starts the clock again.
* **Tie-break.** A stalled vehicle aims its v^p ``guidance.stall_offset_rad`` (0.5 rad, 29°) to
  the right of its target, REP-103's right: the heading ``e`` turned towards ``e x e3``
  (``e x e_x`` for a vertical heading): the decision takes the target
  ``r + cos(a) e + sin(a) |e| e_right``, at the same distance. Every vehicle of a symmetric
  stall turns the same way about its own heading, so that their paths rotate about one another
  (the rule of the road), deterministically. It lasts until the vehicle has made the progress,
  then the clock starts again.

``stalls`` counts the stalls detected per vehicle and ``steps_breaking`` the decisions taken
with the tie-break; the guidance status carries both (``stalls``, ``stalled``).
"""

import numpy as np

#: the share of full-speed progress over ``stall_time_s`` below which a vehicle is stalled
PROGRESS = 0.1


class Stall:
    """The stall watch and tie-break of ``n`` vehicles with guidance ``params`` (module doc)."""

    def __init__(self, params, n=1):
        self.time_s = float(params.stall_time_s)
        self.offset_rad = float(params.stall_offset_rad)
        self.progress_m = PROGRESS * float(params.v_max_mps) * self.time_s
        self.slowdown_m = float(params.slowdown_radius_m)
        self.mark_m = np.full(n, np.inf)            # the distance the clock runs from
        self.clock_s = np.zeros(n)                  # how long since the mark
        self.stalled = np.zeros(n, dtype=bool)
        self.stalls = np.zeros(n, dtype=np.int64)
        self.steps_breaking = np.zeros(n, dtype=np.int64)

    def aim(self, r, target):
        """
        Return the targets to decide towards: ``target``, turned where a vehicle is stalled.

        Parameters
        ----------
        r, target : array_like, (V, 3)
            The vehicles' positions and targets [m].

        Returns
        -------
        numpy.ndarray, (V, 3)
            ``target`` where not stalled; the turned target (module docstring) where stalled.

        """
        target = np.array(target, dtype=float).reshape(-1, 3)
        if not self.stalled.any():
            return target
        r = np.asarray(r, dtype=float).reshape(-1, 3)
        rows = np.flatnonzero(self.stalled)
        e = target[rows] - r[rows]
        right = np.cross(e, [0.0, 0.0, 1.0])
        side = np.linalg.norm(right, axis=1)
        vertical = side <= 1e-9 * np.linalg.norm(e, axis=1)
        right[vertical] = np.cross(e[vertical], [1.0, 0.0, 0.0])
        side[vertical] = np.linalg.norm(right[vertical], axis=1)
        unit = right / np.maximum(side, 1e-300)[:, None]
        length = np.linalg.norm(e, axis=1)[:, None]
        a = self.offset_rad
        target[rows] = r[rows] + np.cos(a) * e + np.sin(a) * length * unit
        self.steps_breaking[rows] += 1
        return target

    def observe(self, r, target, admissible, dt):
        """
        Note one decision of every vehicle, and which are stalled from now on.

        Parameters
        ----------
        r, target : array_like, (V, 3)
            The positions the decisions were taken at, and the true targets [m].
        admissible : array_like of bool, (V,)
            Whether each decision had an admissible velocity (False: a fallback or a stop).
        dt : float
            The time since the previous decision [s].

        """
        if not self.time_s > 0.0:
            return
        d = np.linalg.norm(np.asarray(target, dtype=float).reshape(-1, 3)
                           - np.asarray(r, dtype=float).reshape(-1, 3), axis=1)
        admissible = np.asarray(admissible, dtype=bool).reshape(-1)
        moved = d <= self.mark_m - self.progress_m
        restart = moved | ~admissible | (d <= self.slowdown_m) | ~np.isfinite(self.mark_m)
        self.clock_s = np.where(restart, 0.0, self.clock_s + float(dt))
        self.mark_m = np.where(restart, d, self.mark_m)
        self.stalled &= ~restart
        now = (self.clock_s >= self.time_s - 1e-9) & ~self.stalled     # sums of dt
        self.stalls += now
        self.stalled |= now

    def restart(self):
        """Start every clock again (a safe stop: no decision was taken)."""
        self.clock_s[:] = 0.0
        self.mark_m[:] = np.inf
        self.stalled[:] = False

    def values(self, i=0):
        """Return vehicle ``i``'s status values: ``stalled`` and ``stalls`` so far."""
        return {'stalled': str(bool(self.stalled[i])).lower(),
                'stalls': str(int(self.stalls[i]))}
