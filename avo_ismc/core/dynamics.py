"""
Plant, disturbance, velocity reference filter and the two velocity controllers.

All vectors are numpy arrays of shape (3,), world frame, z up, SI units.

* Plant, eqs. (1)-(2): ``r' = v``, ``v' = -g e3 + (u + d) / m``, explicit Euler at ``dt``.
* Filter, eq. (8) as corrected in docs/method.md: ``dvbar/dt = (vcheck - vbar) / delta``,
  ``vbar(0) = v(0)``.
* Integral sliding mode law, eq. (6) as corrected: ``u = m (g e3 + dvbar/dt) - K sign(s)``,
  ``s = v - vbar``.
* Baseline of Section 4: ``u = m g e3 + m (vcheck - v) / delta``.
"""

from dataclasses import dataclass

import numpy as np

from .params import ControllerParams, DisturbanceParams, VehicleParams

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PlantState:
    """Time ``t`` [s], position ``r`` [m] and velocity ``v`` [m/s] of the vehicle."""

    t: float
    r: np.ndarray
    v: np.ndarray


class Disturbance:
    """The disturbance force d(t) [N] of a :class:`DisturbanceParams`."""

    def __init__(self, params: DisturbanceParams):
        self.params = params
        self._amplitude = np.asarray(params.amplitude_n, dtype=float)

    def __call__(self, t: float) -> np.ndarray:
        """Return d(t) in newtons."""
        p = self.params
        if p.kind == 'none':
            return np.zeros(3)
        if p.kind == 'constant':
            return self._amplitude.copy()
        return self._amplitude * np.sin(p.angular_frequency_radps * t + p.phase_rad)


def plant_step(state: PlantState, u: np.ndarray, d: np.ndarray, dt: float,
               vehicle: VehicleParams) -> PlantState:
    """Advance eqs. (1)-(2) by one explicit Euler step of ``dt`` seconds under force u + d."""
    accel = -vehicle.gravity_mps2 * E3 + (np.asarray(u) + np.asarray(d)) / vehicle.mass_kg
    return PlantState(t=state.t + dt, r=state.r + dt * state.v, v=state.v + dt * accel)


def steps_with_held_force(state: PlantState, force: np.ndarray, force_stamp_s: float,
                          step_s: np.ndarray, timeout_s: float, disturbance, dt: float,
                          vehicle: VehicleParams):
    """
    Integrate consecutive steps that start at ``step_s`` under a held force, as an actuator does.

    The force applies to each step that starts at most ``timeout_s`` after its stamp
    ``force_stamp_s``, and zero force to the later ones (the reaction to a stale command): the
    age is judged at each step's own time, so a catch-up over several steps at once gives the
    same state as those steps taken one by one. ``disturbance(t)`` is d at the step's start.
    Returns the new state and a boolean array: which steps had the force.
    """
    state, fresh, _ = steps_with_forces(state, [force_stamp_s], [force], step_s, timeout_s,
                                        disturbance, dt, vehicle)
    return state, fresh


def steps_with_forces(state: PlantState, stamps_s, forces, step_s, timeout_s: float,
                      disturbance, dt: float, vehicle: VehicleParams):
    """
    Integrate consecutive steps under the forces that were commanded for them.

    ``stamps_s`` (W,), increasing, and ``forces`` (W, 3) are the commands received, oldest
    first: each applies from its stamp until the next one's, as an actuator that takes each
    command in turn would apply it. Step j, starting at ``step_s[j]``, takes the newest force
    stamped at or before it (the first one for a step before every stamp), or zero force when
    that force is more than ``timeout_s`` old at the step's start. A catch-up after a stall
    therefore gives every step the command of its own time, not the newest one for all.
    Returns the new state, which steps had a fresh force, and the index of the force of each.
    """
    step_s = np.asarray(step_s, dtype=float)
    stamps = np.asarray(stamps_s, dtype=float).reshape(-1)
    forces = np.asarray(forces, dtype=float).reshape(-1, 3)
    if len(stamps) == 0 or len(stamps) != len(forces) or np.any(np.diff(stamps) < 0):
        raise ValueError('stamps_s must be increasing, one per force, and not empty')
    index = np.maximum(np.searchsorted(stamps, step_s, side='right') - 1, 0)
    fresh = step_s - stamps[index] <= timeout_s
    zero = np.zeros(3)
    for t, i, has_force in zip(step_s, index, fresh):
        state = plant_step(state, forces[i] if has_force else zero, disturbance(t), dt, vehicle)
    return state, fresh, index


def filter_derivative(v_check: np.ndarray, v_bar: np.ndarray, delta_s: float) -> np.ndarray:
    """Eq. (8): the derivative of the velocity command, (vcheck - vbar) / delta."""
    return (np.asarray(v_check) - np.asarray(v_bar)) / delta_s


class VelocityFilter:
    """
    First-order velocity reference filter (8), integrated by explicit Euler.

    ``output(v_check)`` gives the command ``vbar`` and its derivative at the current step;
    ``advance(dt)`` then moves to the next step with that same derivative, so the controller's
    feed-forward is exactly the derivative the command is integrated with.
    """

    def __init__(self, delta_s: float, v0: np.ndarray):
        if not delta_s > 0:
            raise ValueError(f'delta_s must be > 0, got {delta_s!r}')
        self.delta_s = float(delta_s)
        self.v_bar = np.array(v0, dtype=float)
        self.v_bar_dot = np.zeros(3)

    def output(self, v_check: np.ndarray):
        """Return (vbar, dvbar/dt) for the target velocity ``v_check`` at this step."""
        self.v_bar_dot = filter_derivative(v_check, self.v_bar, self.delta_s)
        return self.v_bar.copy(), self.v_bar_dot.copy()

    def advance(self, dt: float):
        """Integrate the command over one step with the last derivative."""
        self.v_bar = self.v_bar + dt * self.v_bar_dot


class IntegralSlidingModeController:
    """Eq. (6): ``u = m (g e3 + dvbar/dt) - K sign(v - vbar)`` with diagonal K > d_max."""

    def __init__(self, vehicle: VehicleParams, gains: ControllerParams, d_max_n):
        self.vehicle = vehicle
        self.k = np.asarray(gains.k_gain_n, dtype=float)
        d_max = np.asarray(d_max_n, dtype=float).reshape(3)
        if np.any(self.k <= d_max):
            bad = [f'K[{i}]={self.k[i]:g} <= d_max[{i}]={d_max[i]:g}'
                   for i in range(3) if self.k[i] <= d_max[i]]
            raise ValueError('integral sliding mode needs K*1 > d_max componentwise '
                             '(Lemma 1): ' + ', '.join(bad))
        self.d_max = d_max

    def force(self, v: np.ndarray, v_bar: np.ndarray, v_bar_dot: np.ndarray) -> np.ndarray:
        """Return the control force command in newtons."""
        s = np.asarray(v) - np.asarray(v_bar)
        m, g = self.vehicle.mass_kg, self.vehicle.gravity_mps2
        return m * (g * E3 + np.asarray(v_bar_dot)) - self.k * np.sign(s)


class ProportionalController:
    """The original AVO's law: ``u = m g e3 + m (vcheck - v) / delta``."""

    def __init__(self, vehicle: VehicleParams, delta_s: float):
        if not delta_s > 0:
            raise ValueError(f'delta_s must be > 0, got {delta_s!r}')
        self.vehicle = vehicle
        self.delta_s = float(delta_s)

    def force(self, v: np.ndarray, v_check: np.ndarray, v_check_dot=None) -> np.ndarray:
        """
        Return the control force command in newtons.

        ``v_check_dot`` is accepted, and ignored, so that both laws are called alike: the
        baseline has no feed-forward.
        """
        m, g = self.vehicle.mass_kg, self.vehicle.gravity_mps2
        return m * g * E3 + m * (np.asarray(v_check) - np.asarray(v)) / self.delta_s


def command_after(v_bar, v_bar_dot, delta_s, age_s):
    """
    Return the command of the filter (8) ``age_s`` after (vbar, dvbar/dt), its target held.

    With vcheck = vbar + delta dvbar/dt fixed, (8) gives ``vbar + delta dvbar/dt (1 - e)`` and
    ``dvbar/dt e``, ``e = exp(-age/delta)``: what a controller that gets a command ``age_s``
    late should track now. Returns ``(vbar, dvbar/dt)``.
    """
    decay = np.exp(-max(0.0, float(age_s)) / delta_s)
    v_bar_dot = np.asarray(v_bar_dot, dtype=float)
    return np.asarray(v_bar, dtype=float) + delta_s * v_bar_dot * (1.0 - decay), \
        v_bar_dot * decay


def gamma(s, delta_s):
    """Return the paper's g(t) of eq. (10): ``delta (exp(-s/delta) - 1)``, s = t - t0 >= 0."""
    return delta_s * (np.exp(-np.asarray(s, dtype=float) / delta_s) - 1.0)


def filtered_position(t: np.ndarray, r0: np.ndarray, v_check: np.ndarray,
                      v_bar0: np.ndarray, delta_s: float) -> np.ndarray:
    """
    Eq. (9): position at times ``t`` (s after t0) under exact tracking of the filter.

    Returns an array of shape (len(t), 3).
    """
    t = np.asarray(t, dtype=float)[:, None]
    return r0 + t * v_check + gamma(t, delta_s) * (v_check - v_bar0)
