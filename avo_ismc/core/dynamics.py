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
    """
    Advance eqs. (1)-(2) by one explicit Euler step under the force u + d.

    Parameters
    ----------
    state : PlantState
        The state at the step's start.
    u, d : numpy.ndarray, (3,) or (V, 3)
        The control force and the disturbance [N] (one row per vehicle for several).
    dt : float
        The step [s].
    vehicle : VehicleParams
        Mass and gravity.

    Returns
    -------
    PlantState
        The state ``dt`` later.

    """
    accel = -vehicle.gravity_mps2 * E3 + (np.asarray(u) + np.asarray(d)) / vehicle.mass_kg
    return PlantState(t=state.t + dt, r=state.r + dt * state.v, v=state.v + dt * accel)


def hover_force(vehicle: VehicleParams) -> np.ndarray:
    """
    Return the force that holds the vehicle against gravity, ``m g e3``.

    Parameters
    ----------
    vehicle : VehicleParams
        Mass and gravity.

    Returns
    -------
    numpy.ndarray, (3,)
        The force [N].

    """
    return vehicle.mass_kg * vehicle.gravity_mps2 * E3


def steps_with_held_force(state: PlantState, force: np.ndarray, force_stamp_s: float,
                          step_s: np.ndarray, timeout_s: float, disturbance, dt: float,
                          vehicle: VehicleParams, stale_force=None):
    """
    Integrate consecutive steps under a held force, as an actuator does.

    The force applies to each step that starts at most ``timeout_s`` after its stamp, and
    ``stale_force`` (zero by default) to the later ones (the reaction to a stale command): the
    age is judged at each step's own time, so a catch-up over several steps at once gives the
    same state as those steps taken one by one.

    Parameters
    ----------
    force : numpy.ndarray, (3,)
        The force [N].
    force_stamp_s : float
        Its stamp [s].
    state, step_s, timeout_s, disturbance, dt, vehicle, stale_force
        As :func:`steps_with_forces` takes them.

    Returns
    -------
    state : PlantState
        The state after the last step.
    fresh : numpy.ndarray of bool, (J,)
        Which steps had the force.

    """
    state, fresh, _ = steps_with_forces(state, [force_stamp_s], [force], step_s, timeout_s,
                                        disturbance, dt, vehicle, stale_force)
    return state, fresh


def steps_with_forces(state: PlantState, stamps_s, forces, step_s, timeout_s: float,
                      disturbance, dt: float, vehicle: VehicleParams, stale_force=None):
    """
    Integrate consecutive steps under the forces that were commanded for them.

    Each command applies from its stamp until the next one's, as an actuator that takes each
    command in turn would apply it. Step j starts with the newest force stamped at or before its
    start (the first one for a step before every stamp), or ``stale_force`` when that force is
    more than ``timeout_s`` old at the step's start: a catch-up after a stall gives every step
    the command of its own time, not the newest one for all. A command stamped within a step
    applies from its stamp on: the step takes the mean force over its span, so its velocity
    change is that of the piecewise-constant force exactly (a command a few milliseconds after a
    step's start is not held back to the next step, which would lengthen every hold of a
    realtime controller by up to ``dt``). A step without a stamp inside it is the plain Euler
    step of its force.

    Parameters
    ----------
    state : PlantState
        The state at the first step's start.
    stamps_s : array_like, (W,)
        The commands' stamps [s], increasing, oldest first.
    forces : array_like, (W, 3)
        The commanded forces [N].
    step_s : array_like, (J,)
        The start of each step [s].
    timeout_s : float
        The age beyond which a force is stale [s].
    disturbance : callable
        d(t) [N] at a step's start.
    dt : float
        The step [s].
    vehicle : VehicleParams
        Mass and gravity.
    stale_force : array_like, (3,), optional
        The force of a step whose command is stale [N]: zero (the motors stop) by default;
        :func:`hover_force` for a failsafe that holds the vehicle against gravity.

    Returns
    -------
    state : PlantState
        The state after the last step.
    fresh : numpy.ndarray of bool, (J,)
        Which steps had a fresh force.
    index : numpy.ndarray of int, (J,)
        The force of each step.

    """
    step_s = np.asarray(step_s, dtype=float)
    stamps = np.asarray(stamps_s, dtype=float).reshape(-1)
    forces = np.asarray(forces, dtype=float).reshape(-1, 3)
    if len(stamps) == 0 or len(stamps) != len(forces) or np.any(np.diff(stamps) < 0):
        raise ValueError('stamps_s must be increasing, one per force, and not empty')
    index = np.maximum(np.searchsorted(stamps, step_s, side='right') - 1, 0)
    fresh = step_s - stamps[index] <= timeout_s
    stale = np.zeros(3) if stale_force is None else np.asarray(stale_force, dtype=float)
    # the commands stamped inside each step: index[j] + 1 .. last[j]
    last = np.searchsorted(stamps, step_s + dt, side='left') - 1
    for t, i, has_force, j in zip(step_s, index, fresh, last):
        force = forces[i] if has_force else stale
        if j > i:
            # the force at the step's start until the next stamp, then each command stamped
            # inside the step until the next stamp or the step's end
            spans = np.diff(np.concatenate(([t], stamps[i + 1:j + 1], [t + dt])))
            force = (spans[0] * force + spans[1:] @ forces[i + 1:j + 1]) / dt
        state = plant_step(state, force, disturbance(t), dt, vehicle)
    return state, fresh, index


def filter_derivative(v_check: np.ndarray, v_bar: np.ndarray, delta_s: float) -> np.ndarray:
    """
    Return the derivative of the velocity command by eq. (8).

    Parameters
    ----------
    v_check, v_bar : array_like, (3,)
        The target velocity and the command [m/s].
    delta_s : float
        The filter's time constant [s].

    Returns
    -------
    numpy.ndarray, (3,)
        ``(vcheck - vbar) / delta`` [m/s²].

    """
    return (np.asarray(v_check) - np.asarray(v_bar)) / delta_s


def realtime_filter_step_s(elapsed_s: float, delta_s: float) -> float:
    """
    Return the step of the filter (8) in realtime: the time since the last decision, <= delta/2.

    The explicit Euler step of (8) moves vbar by ``dt / delta`` of the way to vcheck: past the
    target for ``dt > delta``, and unstable for ``dt > 2 delta``. A realtime decision advances the
    filter by the time since the previous one, and after a stall of its process (1.5 s was seen)
    that step would throw vbar, and the feed-forward dvbar/dt with it, several times past the
    target velocity. Capped at half of delta, vbar moves at most half way to vcheck in one step
    and never past it; the filter does not pretend to have run while its process did not. A
    NaN or negative elapsed time gives 0. Lockstep steps (dt_s, 0.01 s) are far below the cap.

    Parameters
    ----------
    elapsed_s : float
        The time since the previous decision [s].
    delta_s : float
        The filter's time constant [s].

    Returns
    -------
    float
        The step to advance the filter by [s].

    """
    if not elapsed_s > 0.0:
        return 0.0
    return min(float(elapsed_s), 0.5 * float(delta_s))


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
        """
        Return the command and its derivative for the target velocity at this step.

        Parameters
        ----------
        v_check : array_like, (3,)
            The target velocity [m/s].

        Returns
        -------
        v_bar, v_bar_dot : numpy.ndarray, (3,)
            vbar [m/s] and dvbar/dt [m/s²]; :meth:`advance` integrates with that derivative.

        """
        self.v_bar_dot = filter_derivative(v_check, self.v_bar, self.delta_s)
        return self.v_bar.copy(), self.v_bar_dot.copy()

    def advance(self, dt: float):
        """
        Integrate the command over one step with the last derivative.

        Parameters
        ----------
        dt : float
            The step [s].

        """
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
        """
        Return the control force of eq. (6).

        Parameters
        ----------
        v : array_like, (3,)
            The measured velocity [m/s].
        v_bar, v_bar_dot : array_like, (3,)
            The command [m/s] and its derivative [m/s²].

        Returns
        -------
        numpy.ndarray, (3,)
            ``m (g e3 + dvbar/dt) - K sign(v - vbar)`` [N].

        """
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
        Return the baseline's control force, ``m g e3 + m (vcheck - v) / delta``.

        Parameters
        ----------
        v : array_like, (3,)
            The measured velocity [m/s].
        v_check : array_like, (3,)
            The target velocity [m/s].
        v_check_dot : array_like, optional
            Accepted, and ignored, so that both laws are called alike: the baseline has no
            feed-forward.

        Returns
        -------
        numpy.ndarray, (3,)
            The force [N].

        """
        m, g = self.vehicle.mass_kg, self.vehicle.gravity_mps2
        return m * g * E3 + m * (np.asarray(v_check) - np.asarray(v)) / self.delta_s


def command_after(v_bar, v_bar_dot, delta_s, age_s):
    """
    Return the command of the filter (8) some time after (vbar, dvbar/dt), its target held.

    With vcheck = vbar + delta dvbar/dt fixed, (8) gives ``vbar + delta dvbar/dt (1 - e)`` and
    ``dvbar/dt e``, ``e = exp(-age/delta)``: what a controller that gets a command ``age_s`` late
    should track now.

    Parameters
    ----------
    v_bar, v_bar_dot : array_like, (3,)
        The command [m/s] and its derivative [m/s²] at its stamp.
    delta_s : float
        The filter's time constant [s].
    age_s : float
        The command's age [s] (negative counts as 0).

    Returns
    -------
    v_bar, v_bar_dot : numpy.ndarray, (3,)
        The command and its derivative now.

    """
    decay = np.exp(-max(0.0, float(age_s)) / delta_s)
    v_bar_dot = np.asarray(v_bar_dot, dtype=float)
    return np.asarray(v_bar, dtype=float) + delta_s * v_bar_dot * (1.0 - decay), \
        v_bar_dot * decay


def gamma(s, delta_s):
    """
    Return the paper's g(t) of eq. (10), ``delta (exp(-s/delta) - 1)``.

    Parameters
    ----------
    s : array_like
        Times since the decision, ``t - t0 >= 0`` [s].
    delta_s : float
        The filter's time constant [s].

    Returns
    -------
    numpy.ndarray
        g at each s [s], in (-delta, 0].

    """
    return delta_s * (np.exp(-np.asarray(s, dtype=float) / delta_s) - 1.0)


def filtered_position(t: np.ndarray, r0: np.ndarray, v_check: np.ndarray,
                      v_bar0: np.ndarray, delta_s: float) -> np.ndarray:
    """
    Return the position under exact tracking of the filter, eq. (9).

    Parameters
    ----------
    t : array_like, (T,)
        Times since the decision [s].
    r0 : array_like, (3,)
        The position at the decision [m].
    v_check : array_like, (3,)
        The target velocity [m/s].
    v_bar0 : array_like, (3,)
        The filter state at the decision [m/s].
    delta_s : float
        The filter's time constant [s].

    Returns
    -------
    numpy.ndarray, (T, 3)
        ``r0 + t vcheck + g(t) (vcheck - vbar0)`` [m].

    """
    t = np.asarray(t, dtype=float)[:, None]
    return r0 + t * v_check + gamma(t, delta_s) * (v_check - v_bar0)
