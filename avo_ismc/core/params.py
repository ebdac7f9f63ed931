"""
Frozen parameter sets of the method, with SI units in every name.

Defaults are the numbers of Section 4 of Ricardo Jr and Santos (see the table in
``shared/paper/NOTES.md``). Every dataclass validates itself on construction and raises
``ValueError`` with the name of the offending field and the allowed range.
"""

from dataclasses import dataclass, field
import math
from typing import Tuple

import numpy as np

Vector3 = Tuple[float, float, float]

DISTURBANCE_KINDS = ('sinusoid', 'constant', 'none')
MINIMIZERS = ('uniform', 'refined')


def _check_positive(owner, name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f'{owner}.{name} must be a finite number > 0, got {value!r}')


def _check_nonnegative(owner, name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ValueError(f'{owner}.{name} must be a finite number >= 0, got {value!r}')


def _vector3(owner, name, value) -> Vector3:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f'{owner}.{name} must be 3 numbers, got {value!r}') from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f'{owner}.{name} must be 3 finite numbers, got {value!r}')
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class VehicleParams:
    """The fully actuated multirotor, a sphere of radius ``radius_m`` (rho_A)."""

    mass_kg: float = 1.0
    gravity_mps2: float = 9.81
    radius_m: float = 0.5

    def __post_init__(self):
        for name in ('mass_kg', 'gravity_mps2', 'radius_m'):
            _check_positive('vehicle', name, getattr(self, name))


@dataclass(frozen=True)
class DisturbanceParams:
    """
    Disturbance force d(t) in newtons, world frame.

    ``sinusoid``: ``amplitude_n * sin(angular_frequency_radps * t + phase_rad)`` (the paper's
    default). ``constant``: ``amplitude_n``. ``none``: zero.
    """

    kind: str = 'sinusoid'
    amplitude_n: Vector3 = (0.6, -0.6, 0.6)
    angular_frequency_radps: float = 0.2
    phase_rad: float = 0.0

    def __post_init__(self):
        if self.kind not in DISTURBANCE_KINDS:
            raise ValueError(f'disturbance.kind must be one of {DISTURBANCE_KINDS}, '
                             f'got {self.kind!r}')
        object.__setattr__(self, 'amplitude_n',
                           _vector3('disturbance', 'amplitude_n', self.amplitude_n))
        _check_nonnegative('disturbance', 'angular_frequency_radps',
                           self.angular_frequency_radps)
        if not math.isfinite(self.phase_rad):
            raise ValueError(f'disturbance.phase_rad must be finite, got {self.phase_rad!r}')

    @property
    def d_max_n(self) -> np.ndarray:
        """Componentwise bound |d(t)| <= d_max of Assumption 1, in newtons."""
        if self.kind == 'none':
            return np.zeros(3)
        return np.abs(np.asarray(self.amplitude_n, dtype=float))


@dataclass(frozen=True)
class ControllerParams:
    """Integral sliding mode gain K = diag(k_gain_n), in newtons."""

    k_gain_n: Vector3 = (1.0, 1.0, 1.0)

    def __post_init__(self):
        k = _vector3('controller', 'k_gain_n', self.k_gain_n)
        if min(k) <= 0:
            raise ValueError(f'controller.k_gain_n must be > 0 componentwise, got {k}')
        object.__setattr__(self, 'k_gain_n', k)


@dataclass(frozen=True)
class GuidanceParams:
    """
    The 3-D AVO guidance and the velocity reference filter.

    Attributes
    ----------
    v_max_mps: speed bound of the admissible set V = {v : |v| <= v_max}.
    delta_s: time constant of the velocity reference filter (8), and of the baseline law.
    tau_s: AVO time horizon.
    minimizer: ``'uniform'`` (the paper: uniform samples inside V_AV) or ``'refined'``
        (warm start, projections onto the AVO's boundary, then local refinement; uniform
        samples only when those fail; see :mod:`avo_ismc.core.guidance`).
    n_samples: uniform samples of V per decision (``'refined'``: only when its geometric
        candidates are all inadmissible).
    refine_rounds: local refinement rounds of ``'refined'``.
    refine_samples: samples per refinement round.
    slowdown_radius_m: v^p has magnitude v_max * min(1, distance to target / slowdown_radius_m).
    safety_margin_m: added to rho_AB in the AVO test (0 reproduces the paper).
    chord_step_s: first chord length of the conservative AVO test; it sets the inflation bound.
    seed: seed of the sampler's ``numpy.random.Generator``.

    """

    v_max_mps: float = 1.5
    delta_s: float = 0.2
    tau_s: float = 15.0
    minimizer: str = 'refined'
    n_samples: int = 600
    refine_rounds: int = 2
    refine_samples: int = 32
    slowdown_radius_m: float = 2.0
    safety_margin_m: float = 0.0
    chord_step_s: float = 0.02
    seed: int = 0

    def __post_init__(self):
        for name in ('v_max_mps', 'delta_s', 'tau_s', 'slowdown_radius_m', 'chord_step_s'):
            _check_positive('guidance', name, getattr(self, name))
        _check_nonnegative('guidance', 'safety_margin_m', self.safety_margin_m)
        if self.minimizer not in MINIMIZERS:
            raise ValueError(f'guidance.minimizer must be one of {MINIMIZERS}, '
                             f'got {self.minimizer!r}')
        for name, low in (('n_samples', 1), ('refine_rounds', 0), ('refine_samples', 1)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f'guidance.{name} must be an integer >= {low}, got {value!r}')
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f'guidance.seed must be an integer >= 0, got {self.seed!r}')
        if self.chord_step_s > self.delta_s:
            raise ValueError('guidance.chord_step_s must be <= guidance.delta_s '
                             f'({self.delta_s}), got {self.chord_step_s}')


@dataclass(frozen=True)
class SimulationParams:
    """Fixed-step simulation: explicit Euler at ``dt_s``, stop at the target or ``t_final_s``."""

    dt_s: float = 0.01
    t_final_s: float = 60.0
    target_tolerance_m: float = 0.1

    def __post_init__(self):
        for name in ('dt_s', 't_final_s', 'target_tolerance_m'):
            _check_positive('simulation', name, getattr(self, name))
        if self.dt_s > self.t_final_s:
            raise ValueError('simulation.dt_s must be <= simulation.t_final_s')


@dataclass(frozen=True)
class MethodParams:
    """Everything a closed loop needs apart from the obstacles."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    simulation: SimulationParams = field(default_factory=SimulationParams)

    def discretization_margin_m(self) -> float:
        """
        Bound the one-step deviation of the discrete closed loop from the AVO's prediction.

        The AVO predicts the continuous trajectory (9). Over one explicit Euler step of the
        integral sliding mode loop the real position moves ``dt v_k = dt (vbar_k + s_k)``
        where (9) moves ``dt vbar_k + dt^2/2 dvbar_k + O(dt^3)``, so they differ by at most
        ``dt |s|_max + dt^2/2 |dvbar|_max`` with the sliding band
        ``|s_i| <= dt (K_ii + d_max,i) / m`` and ``|dvbar| <= 2 v_max / delta``:

            margin = dt |dt (K 1 + d_max) / m| + dt^2 v_max / delta

        1.03 mm with the paper's numbers. Added to rho_AB, it keeps the re-planned vehicle
        clear of the grazing that the boundary-seeking minimiser otherwise leaves.
        """
        dt = self.simulation.dt_s
        band = dt * (np.asarray(self.controller.k_gain_n) + self.disturbance.d_max_n) \
            / self.vehicle.mass_kg
        g = self.guidance
        return float(dt * np.linalg.norm(band) + dt * dt * g.v_max_mps / g.delta_s)
