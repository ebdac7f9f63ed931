"""
Frozen parameter sets of the method, with SI units in every name, and their schema.

Defaults are the numbers of Section 4 of Ricardo Jr and Santos (listed in ``docs/method.md``).

**The schema lives in the fields.** Every field is declared with :func:`parameter`, which puts
its description, unit, allowed range, choices and whether it may change at run time into the
field's metadata (:class:`Spec`). Construction checks every field against its spec
(:func:`validate_fields`) and raises ``ValueError`` naming the field and the allowed range; the
cross-field rules (``chord_step_s <= delta_s``) follow. The ROS parameter declarations, the
parameters files the orchestrator writes, and the run-time update checks are all derived from
these specs (:mod:`avo_ismc.ros.nodes.parameters`): no other list of ranges exists.
"""

from dataclasses import dataclass, field, fields
import math
from typing import Optional, Tuple

import numpy as np

Vector3 = Tuple[float, float, float]

DISTURBANCE_KINDS = ('sinusoid', 'constant', 'none')
MINIMIZERS = ('uniform', 'refined')
KERNELS = ('compiled', 'numpy')
SPEC = 'avo_ismc.spec'


@dataclass(frozen=True)
class Spec:
    """
    What a parameter means and which values it takes.

    ``low``/``high`` are inclusive bounds (per element for a 3-vector); ``positive`` is the
    exclusive lower bound 0; ``choices`` the allowed strings; ``read_only`` whether the value
    is fixed once a node has started.
    """

    description: str
    unit: str = ''
    low: Optional[float] = None
    high: Optional[float] = None
    positive: bool = False
    choices: Optional[Tuple[str, ...]] = None
    read_only: bool = False

    def text(self) -> str:
        """Return the description with its unit, as a parameter descriptor shows it."""
        return f'{self.description} [{self.unit}]' if self.unit else self.description


def parameter(default, description, **spec):
    """Declare a dataclass field with its :class:`Spec` (see the module docstring)."""
    return field(default=default, metadata={SPEC: Spec(description, **spec)})


def kind_of(annotation) -> str:
    """Return the value kind of a field annotation: float, int, bool, str or vector3."""
    if annotation is Vector3:
        return 'vector3'
    kinds = {float: 'float', int: 'int', bool: 'bool', str: 'str'}
    if annotation not in kinds:
        raise TypeError(f'no parameter kind for {annotation!r}')
    return kinds[annotation]


def schema(cls):
    """Return ``[(name, kind, default, Spec)]`` of the fields of ``cls`` that have a spec."""
    return [(f.name, kind_of(f.type), f.default, f.metadata[SPEC]) for f in fields(cls)
            if SPEC in f.metadata]


def _range_text(spec):
    lo = '0' if spec.positive and spec.low is None else spec.low
    if lo is None and spec.high is None:
        return ''
    left = '(' if spec.positive and spec.low is None else '['
    if spec.high is None:
        return f' {">" if left == "(" else ">="} {lo}'
    return f' in {left}{"-inf" if lo is None else lo}, {spec.high}]'


def _in_range(x, spec):
    if spec.positive and not x > 0:
        return False
    if spec.low is not None and x < spec.low:
        return False
    return spec.high is None or x <= spec.high


def check_value(where, kind, spec, value):
    """
    Check one value against its spec and return it normalised (floats, tuples).

    Raises ``ValueError`` naming ``where`` (``owner.field``) and what was expected.
    """
    if kind == 'bool':
        if not isinstance(value, bool):
            raise ValueError(f'{where} must be true or false, got {value!r}')
        return value
    if kind == 'str':
        if not isinstance(value, str):
            raise ValueError(f'{where} must be a string, got {value!r}')
        if spec.choices is not None and value not in spec.choices:
            raise ValueError(f'{where} must be one of {spec.choices}, got {value!r}')
        return value
    if kind == 'int':
        if not isinstance(value, int) or isinstance(value, bool) or not _in_range(value, spec):
            raise ValueError(f'{where} must be an integer{_range_text(spec)}, got {value!r}')
        return value
    if kind == 'float':
        if (not isinstance(value, (int, float)) or isinstance(value, bool)
                or not math.isfinite(value) or not _in_range(value, spec)):
            raise ValueError(f'{where} must be a finite number{_range_text(spec)}, got {value!r}')
        return float(value)
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f'{where} must be 3 numbers, got {value!r}') from None
    if arr.shape != (3,):
        raise ValueError(f'{where} must be 3 finite numbers, got {arr.size} elements: {value!r}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{where} must be 3 finite numbers, got {value!r}')
    if not all(_in_range(x, spec) for x in arr):
        raise ValueError(f'{where} must be 3 finite numbers, each{_range_text(spec)}, '
                         f'got {value!r}')
    return tuple(float(x) for x in arr)


def validate_fields(obj, owner):
    """Check every spec'd field of a frozen dataclass instance; normalise it in place."""
    for name, kind, _default, spec in schema(type(obj)):
        value = check_value(f'{owner}.{name}', kind, spec, getattr(obj, name))
        object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class VehicleParams:
    """The fully actuated multirotor, a sphere of radius ``radius_m`` (rho_A)."""

    mass_kg: float = parameter(1.0, 'vehicle mass', unit='kg', positive=True, high=1e6,
                               read_only=True)
    gravity_mps2: float = parameter(9.81, 'gravity', unit='m/s^2', positive=True, high=100.0,
                                    read_only=True)
    radius_m: float = parameter(0.5, 'vehicle radius rho_A', unit='m', positive=True,
                                high=1e3, read_only=True)

    def __post_init__(self):
        validate_fields(self, 'vehicle')


@dataclass(frozen=True)
class DisturbanceParams:
    """
    Disturbance force d(t) in newtons, world frame.

    ``sinusoid``: ``amplitude_n * sin(angular_frequency_radps * t + phase_rad)`` (the paper's
    default). ``constant``: ``amplitude_n``. ``none``: zero.
    """

    kind: str = parameter('sinusoid', 'disturbance model: sinusoid, constant or none',
                          choices=DISTURBANCE_KINDS, read_only=True)
    amplitude_n: Vector3 = parameter((0.6, -0.6, 0.6), 'disturbance amplitude', unit='N',
                                     low=-1e4, high=1e4, read_only=True)
    angular_frequency_radps: float = parameter(0.2, 'disturbance angular frequency',
                                               unit='rad/s', low=0.0, high=1e4, read_only=True)
    phase_rad: float = parameter(0.0, 'disturbance phase', unit='rad', low=-1e4, high=1e4,
                                 read_only=True)

    def __post_init__(self):
        validate_fields(self, 'disturbance')

    @property
    def d_max_n(self) -> np.ndarray:
        """Componentwise bound |d(t)| <= d_max of Assumption 1, in newtons."""
        if self.kind == 'none':
            return np.zeros(3)
        return np.abs(np.asarray(self.amplitude_n, dtype=float))


@dataclass(frozen=True)
class ControllerParams:
    """Integral sliding mode gain K = diag(k_gain_n), in newtons."""

    k_gain_n: Vector3 = parameter((1.0, 1.0, 1.0), 'integral sliding mode gain diag(K)',
                                  unit='N', positive=True, high=1e6, read_only=True)

    def __post_init__(self):
        validate_fields(self, 'controller')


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
    reciprocity: the share of the avoidance of a peer vehicle that this vehicle takes (0.5,
        as in reciprocal velocity obstacles, gives the pairwise guarantee when the peer takes
        the other half); 1.0 treats peers as moving obstacles. See
        :mod:`avo_ismc.core.reciprocal`. Obstacles are never reciprocal.
    max_peers: the peers a decision takes: its k nearest and every peer that counts it among
        its own k nearest (:mod:`avo_ismc.core.avo.neighbours`; RVO2-3D's ``maxNeighbors``); 0
        (the default) takes every peer, which the pairwise guarantee needs over the horizon.
    stall_time_s: a vehicle that, with admissible decisions, has not closed 10 % of what full
        speed would on its target for this long is stalled and takes the tie-break
        (:mod:`avo_ismc.core.avo.stall`); 0 never.
    stall_offset_rad: the tie-break turns a stalled vehicle's v^p this far to the right.
    kernel: ``'compiled'`` (:mod:`avo_ismc.core.avo.kernel`, numba) or ``'numpy'`` (the readable
        reference in :mod:`avo_ismc.core.guidance`). Both give the same decisions to rounding;
        ``'compiled'`` falls back to numpy, and says why, where numba cannot load.

    """

    v_max_mps: float = parameter(1.5, 'speed bound', unit='m/s', positive=True, high=1e3)
    delta_s: float = parameter(0.2, 'time constant of the reference filter (8) and of the '
                               'baseline law', unit='s', positive=True, high=1e3, read_only=True)
    tau_s: float = parameter(15.0, 'AVO time horizon', unit='s', positive=True, high=1e4)
    minimizer: str = parameter('refined', 'minimiser of (12): uniform (paper) or refined',
                               choices=MINIMIZERS)
    n_samples: int = parameter(600, 'uniform samples per decision', low=1, high=1_000_000)
    refine_rounds: int = parameter(2, 'refinement rounds (refined)', low=0, high=100)
    refine_samples: int = parameter(32, 'samples per refinement round', low=1, high=100_000)
    slowdown_radius_m: float = parameter(2.0, 'v^p ramps down within this distance', unit='m',
                                         positive=True, high=1e6)
    safety_margin_m: float = parameter(0.0, 'added to rho_AB', unit='m', low=0.0, high=1e3)
    chord_step_s: float = parameter(0.02, 'chord length of the AVO test', unit='s',
                                    positive=True, high=1e3)
    seed: int = parameter(0, 'seed of the sampler', low=0, high=2 ** 62)
    reciprocity: float = parameter(0.5, 'share of the avoidance of a peer vehicle taken by '
                                   'this one; 1.0: peers are moving obstacles', positive=True,
                                   high=1.0)
    max_peers: int = parameter(0, 'peers per decision: the k nearest, and those that count '
                               'this vehicle among theirs (0: every peer)', low=0, high=100_000)
    stall_time_s: float = parameter(5.0, 'time without progress that makes a stall (0: never)',
                                    unit='s', low=0.0, high=1e4)
    stall_offset_rad: float = parameter(0.5, 'the tie-break turns v^p this far to the right',
                                        unit='rad', low=0.0, high=1.5)
    kernel: str = parameter('compiled', 'decision kernel: compiled (numba; numpy if it cannot '
                            'load) or numpy (the reference)', choices=KERNELS)

    def __post_init__(self):
        validate_fields(self, 'guidance')
        if self.chord_step_s > self.delta_s:
            raise ValueError('guidance.chord_step_s must be <= guidance.delta_s '
                             f'({self.delta_s}), got {self.chord_step_s}')


@dataclass(frozen=True)
class SimulationParams:
    """Fixed-step simulation: explicit Euler at ``dt_s``, stop at the target or ``t_final_s``."""

    dt_s: float = parameter(0.01, 'integration step', unit='s', positive=True, high=1.0,
                            read_only=True)
    t_final_s: float = parameter(60.0, 'stop stepping at this time', unit='s', positive=True,
                                 high=1e7, read_only=True)
    target_tolerance_m: float = parameter(0.1, 'the target counts as reached within this',
                                          unit='m', positive=True, high=1e6, read_only=True)

    def __post_init__(self):
        validate_fields(self, 'simulation')
        if self.dt_s > self.t_final_s:
            raise ValueError('simulation.dt_s must be <= simulation.t_final_s')


@dataclass(frozen=True)
class TaskParams:
    """A vehicle's task: where it starts, how fast, and where it goes."""

    start_position_m: Vector3 = parameter((0.0, 0.0, 5.0), 'initial position', unit='m',
                                          low=-1e6, high=1e6, read_only=True)
    start_velocity_mps: Vector3 = parameter((0.0, 0.0, 0.0), 'initial velocity', unit='m/s',
                                            low=-1e3, high=1e3, read_only=True)
    target_position_m: Vector3 = parameter((22.0, 0.0, 5.0), 'target position', unit='m',
                                           low=-1e6, high=1e6)

    def __post_init__(self):
        validate_fields(self, 'task')


@dataclass(frozen=True)
class MethodParams:
    """Everything a closed loop needs apart from the obstacles."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    simulation: SimulationParams = field(default_factory=SimulationParams)

    def sliding_band_mps(self, period_s=None) -> np.ndarray:
        """
        Return the per-axis bound ``T (K_ii + d_max,i) / m`` of the discrete sliding variable.

        Parameters
        ----------
        period_s : float, optional
            T, the period the controller acts at [s] (default: the step dt_s).

        Returns
        -------
        numpy.ndarray, (3,)
            The band [m/s].

        """
        period = self.simulation.dt_s if period_s is None else float(period_s)
        return period * (np.asarray(self.controller.k_gain_n)
                         + self.disturbance.d_max_n) / self.vehicle.mass_kg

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
        guidance = self.guidance
        return float(dt * np.linalg.norm(self.sliding_band_mps())
                     + dt * dt * guidance.v_max_mps / guidance.delta_s)
