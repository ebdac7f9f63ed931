"""
What one AVO decision is made of: its obstacles, its preferred velocity, its named result.

Both deciders return a :class:`Decision`: the numpy reference
(:meth:`avo_ismc.core.guidance.AvoGuidance.decide`) and the compiled kernel
(:func:`avo_ismc.core.avo.compiled.decide`), which takes what it needs of its guidance as a
:class:`Setting`.
"""

from dataclasses import dataclass
from typing import Any, NamedTuple, Optional

import numpy as np

from .hulls import norm3


class Obstacles(NamedTuple):
    """
    The obstacles one decision avoids, at its time, each a row.

    ``position`` (M, 3) [m], ``velocity`` (M, 3) [m/s], ``radius`` (M,), or (1,) for one radius
    of all [m]; array_like, taken as given (the deciders convert them). Anything with these
    three attributes decides alike (:meth:`of`).
    """

    position: Any
    velocity: Any
    radius: Any

    @classmethod
    def of(cls, obstacles) -> 'Obstacles':
        """Return ``obstacles`` (an Obstacles, or anything with its three attributes) as one."""
        if isinstance(obstacles, cls):
            return obstacles
        return cls(obstacles.position, obstacles.velocity, obstacles.radius)


def preferred_velocity(r, target, v_max_mps, slowdown_radius_m):
    """
    Return v^p: v_max towards the target, ramped down linearly inside ``slowdown_radius_m``.

    Parameters
    ----------
    r, target : array_like, (3,)
        The vehicle's position and its target [m].
    v_max_mps : float
        The speed bound [m/s].
    slowdown_radius_m : float
        The distance within which the speed ramps down to zero [m].

    Returns
    -------
    numpy.ndarray, (3,)
        v^p [m/s]; zero at the target.

    """
    e = np.asarray(target, dtype=float) - np.asarray(r, dtype=float)
    dist = norm3(e)
    if dist < 1e-12:
        return np.zeros(3)
    return e / dist * (v_max_mps * min(1.0, dist / slowdown_radius_m))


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
class Setting:
    """
    What the compiled kernel takes of a guidance for one decision, by name.

    ``params``: its :class:`~avo_ismc.core.params.GuidanceParams`; ``test``: its
    :class:`~avo_ismc.core.avo.conservative.ConservativeAvoTest`; ``table``: the test's segment
    table; ``vehicle_radius_m``; ``previous``: the warm start (None: none); ``rng``: the
    sampler; ``prune_fallback``: evaluate only the fallback candidates that can win.
    """

    params: Any
    test: Any
    table: np.ndarray
    vehicle_radius_m: float
    previous: Optional[np.ndarray]
    rng: np.random.Generator
    prune_fallback: bool
