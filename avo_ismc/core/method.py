"""
The paper's two methods, each one object: what the guidance commands and which law tracks it.

* ``ismc`` (proposed): the AVO decision (12) is taken from the filter state vbar(t0); the
  filter (8) turns vcheck into the command vbar and its derivative; the integral sliding mode
  law (6) tracks it.
* ``avo`` (baseline, the original AVO): the decision is taken from the measured v(t0); the
  command is vcheck itself with derivative 0; the proportional law tracks it.

:class:`Commander` is the guidance side (decide, filter) and :class:`Controller` the control
side (law, actuator bound). The reference loop and the nodes both use them, so the method
branches in one place, here. Both also guard their outputs: a non-finite command becomes zero
velocity (and the filter restarts from rest), a non-finite force becomes the hover thrust.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .dynamics import (command_after, E3, IntegralSlidingModeController, ProportionalController,
                       VelocityFilter)
from .guidance import AvoGuidance, Decision
from .params import ControllerParams, GuidanceParams, VehicleParams
from .avo.stall import Stall


@dataclass(frozen=True)
class Method:
    """One method: its name, what it is, and whether the reference filter (8) is in the loop."""

    name: str
    label: str
    filtered: bool

    def commander(self, params: GuidanceParams, vehicle_radius_m: float) -> 'Commander':
        """Return the guidance side of this method."""
        return Commander(self, params, vehicle_radius_m)

    def controller(self, vehicle: VehicleParams, gains: ControllerParams, d_max_n,
                   delta_s: float, force_limit_n=(0.0, 0.0, 0.0)) -> 'Controller':
        """Return the control side of this method (raises ValueError for K*1 <= d_max)."""
        return Controller(self, vehicle, gains, d_max_n, delta_s, force_limit_n)


ISMC = Method('ismc', 'AVO + filter + integral sliding mode (proposed)', filtered=True)
AVO = Method('avo', 'original AVO + proportional law (baseline)', filtered=False)
METHODS = {m.name: m for m in (ISMC, AVO)}
METHOD_NAMES = tuple(METHODS)


def get_method(name: str) -> Method:
    """Return the method called ``name``; ValueError names the choices."""
    if name not in METHODS:
        raise ValueError(f'method must be one of {METHOD_NAMES}, got {name!r}')
    return METHODS[name]


def latency_margin_m(v_max_mps, delta_s, latency_s):
    """
    Return the margin on rho_AB that a command delay of ``latency_s`` calls for [m].

    A decision made at t0 reaches the vehicle ``L`` later; until then the controller follows
    the previous command (brought forward along the filter). The new decision changes the
    command's derivative by at most ``2 v_max / delta``, so the vehicle's path departs from the
    one the decision predicted by at most ``1/2 (2 v_max / delta) L^2 = v_max L^2 / delta``
    before the next decision plans again from the measured state: 6.75 mm at L = 30 ms with
    the paper's numbers. Lockstep has no delay (L = 0).
    """
    return float(v_max_mps * latency_s * latency_s / delta_s)


def obstacle_change_margin_m(velocity_change_mps, age_s, delay_s, period_s):
    """
    Return the margin on each obstacle's radius that its input's age calls for [m].

    The guidance brings an obstacle to the decision time at constant velocity from its stamp,
    ``age_s`` earlier. If its velocity changed by at most ``velocity_change_mps`` (the obstacle
    model's bound) after that stamp, its true position departs from the one predicted by at most
    ``dv (age + s)`` at a time ``s`` after the decision. The decision governs the vehicle until
    the next one, made ``period_s`` later, reaches it ``delay_s`` after that (the command delay
    of :func:`latency_margin_m`); the next one plans again from newer obstacle states. Over that
    window the error stays below ``dv (age + period + delay)``, which is the margin: 46 mm at
    ``dv`` = 2 m/s and 8 + 10 + 5 ms. ``age_s`` may be an array (one age per obstacle).
    Lockstep has no age and no delay, and its decision of step k is replaced at step k + 1 by
    one from the exact states: no margin there.
    """
    age = np.maximum(np.asarray(age_s, dtype=float), 0.0)
    return float(velocity_change_mps) * (age + float(period_s) + float(delay_s))


@dataclass(frozen=True)
class Command:
    """
    What the guidance sends for one decision.

    ``v_check`` the target velocity, ``v_bar`` the command and ``v_bar_dot`` its derivative
    [m/s, m/s^2]; ``decision`` the AVO decision (None for a safe stop); ``finite`` False when
    the computed command was not finite and zero velocity was sent instead.
    """

    v_check: np.ndarray
    v_bar: np.ndarray
    v_bar_dot: np.ndarray
    decision: Optional[Decision]
    finite: bool = True


class Commander:
    """The guidance side of a method: the AVO decision, then (``ismc``) the filter."""

    def __init__(self, method: Method, params: GuidanceParams, vehicle_radius_m: float):
        self.method = method
        self.avo = AvoGuidance(params, vehicle_radius_m)
        self.filter = None
        #: the stall watch and tie-break of this vehicle (:mod:`avo_ismc.core.avo.stall`)
        self.stall = Stall(params)

    @property
    def params(self) -> GuidanceParams:
        """The guidance parameters in use."""
        return self.avo.params

    @property
    def started(self) -> bool:
        """Whether the filter has its initial state."""
        return self.filter is not None

    def start(self, v0):
        """Start the filter at vbar(0) = v(0) (Assumption 2)."""
        self.filter = VelocityFilter(self.params.delta_s, v0)

    def with_params(self, params: GuidanceParams):
        """Take new guidance parameters into use; the filter and the warm start carry over."""
        self.avo = self.avo.with_params(params)
        self.stall = Stall(params)

    def reference_velocity(self, v) -> np.ndarray:
        """vbar(t0) for ismc, the measured v(t0) for the baseline: where the AVO starts from."""
        return self.filter.v_bar if self.method.filtered else np.asarray(v, dtype=float)

    def reference_state(self, v):
        """
        Return ``(vbar, dvbar/dt)`` as this vehicle's peers take them now.

        For ismc the filter's state and its last derivative (before the first decision v and
        0: the filter starts at the velocity, Assumption 2); for the baseline the measured
        ``v`` and 0. In lockstep the state after the decision of t_(k-1) is vbar(t_k), the
        previous command advanced by one step.
        """
        if self.method.filtered and self.filter is not None:
            return self.filter.v_bar.copy(), self.filter.v_bar_dot.copy()
        return np.array(v, dtype=float), np.zeros(3)

    def resync(self, v, age_s, tolerance_mps):
        """
        Restart the filter at the measured velocity when the vehicle no longer tracks vbar.

        The ismc decision plans from vbar: the vehicle follows the filter's path within the
        sliding band, and the margins cover the rest. When it does not (a stall of its process:
        the plant holds a wrench whose feed-forward was meant for one period; a disturbance
        beyond d_max), the sliding mode brings ``s = v - vbar`` back only at ``(K - d_max) / m``
        per axis (0.4 m/s^2 with the paper's numbers): an s of 1 m/s leaves the vehicle up to
        ``s^2 / (2 (K - d_max) / m)`` = 1.25 m off every path the decisions plan, for 2.5 s.
        Restarting vbar at the measured velocity (Assumption 2 again) makes the next decision
        plan from where the vehicle goes; the controller then tracks from s = 0.

        Parameters
        ----------
        v : array_like, (3,)
            The measured velocity [m/s], ``age_s`` old.
        age_s : float
            The measurement's age at the decision [s]; vbar is compared at its time.
        tolerance_mps : float
            The largest ``abs(s_i)`` kept [m/s]; 0 never restarts.

        Returns
        -------
        error : float
            ``max_i abs(s_i)`` before any restart [m/s] (0 for the baseline, or before the start).
        restarted : bool
            Whether the filter restarted at ``v``.

        """
        if not self.method.filtered or self.filter is None:
            return 0.0, False
        v = np.asarray(v, dtype=float)
        then = self.filter.v_bar - max(float(age_s), 0.0) * self.filter.v_bar_dot
        error = float(np.max(np.abs(v - then)))
        if tolerance_mps > 0.0 and not error <= tolerance_mps:
            self.start(v)
            return error, True
        return error, False

    def command(self, r, v, target, obstacles, dt, peers=None) -> Command:
        """
        Decide (12) from the state (r, v), the obstacles and the peer vehicles, if any.

        Towards ``target``, or, while the vehicle is stalled, the tie-break's turned target
        (:attr:`stall`). Then advance the filter by dt. ``obstacles``: an
        :class:`~avo_ismc.core.avo.decision.Obstacles` (or anything with its three fields);
        ``peers``: :class:`~avo_ismc.core.reciprocal.Peers`.
        """
        if self.filter is None:
            self.start(v)
        aim = self.stall.aim(r, target)[0]
        dec = self.avo.decide(r, self.reference_velocity(v), aim, obstacles, peers)
        self.stall.observe(r, target, [dec.admissible], dt)
        return self._send(dec.v_check, dt, dec)

    def send(self, decision: Decision, dt) -> Command:
        """
        Send a decision taken for this vehicle elsewhere, then advance the filter by dt.

        What :meth:`command` does after its decision, for one that
        :func:`~avo_ismc.core.guidance.decide_fleet` took with the fleet's others.
        """
        return self._send(decision.v_check, dt, decision)

    def safe_stop(self, v, dt) -> Command:
        """Command vcheck = 0 (through the filter for ismc) without a decision."""
        if self.filter is None:
            self.start(v)
        self.stall.restart()
        return self._send(np.zeros(3), dt, None)

    def _send(self, v_check, dt, dec) -> Command:
        v_bar, v_bar_dot, v_check, finite = send_all([self], np.reshape(v_check, (1, 3)), dt)
        return Command(v_check[0], v_bar[0], v_bar_dot[0], dec, finite=bool(finite[0]))


def send_all(commanders, v_check, dt):
    """
    Send each commander its target velocity, then advance its filter by dt: a fleet's step.

    What :meth:`Commander.command` does after its decision, over the vehicle axis: the filter
    (8) of every ``ismc`` commander, the command itself for the baseline, and the guard (a row
    that is not finite sends zero velocity and restarts that filter from rest). One vehicle is
    a fleet of one: :meth:`Commander.send` calls this with one row.

    Parameters
    ----------
    commanders : sequence of Commander
        Of one method and one filter constant, started.
    v_check : array_like, (V, 3)
        Each one's target velocity [m/s].
    dt : float
        The step [s].

    Returns
    -------
    v_bar, v_bar_dot, v_check : numpy.ndarray, (V, 3)
        What each one sends: the command, its derivative and the target velocity.
    finite : numpy.ndarray of bool, (V,)
        False where the computed command was not finite (zero was sent).

    """
    v_check = np.array(v_check, dtype=float).reshape(-1, 3)
    method = commanders[0].method
    if method.filtered:
        # the filters of the fleet as one VelocityFilter over the vehicle axis, then back
        fleet = VelocityFilter(commanders[0].filter.delta_s,
                               np.array([c.filter.v_bar for c in commanders]).reshape(-1, 3))
        v_bar, v_bar_dot = fleet.output(v_check)
        fleet.advance(dt)
        for c, now, rate in zip(commanders, fleet.v_bar, fleet.v_bar_dot):
            c.filter.v_bar, c.filter.v_bar_dot = now, rate.copy()
    else:
        v_bar, v_bar_dot = v_check.copy(), np.zeros_like(v_check)
    finite = (np.isfinite(v_bar).all(axis=1) & np.isfinite(v_bar_dot).all(axis=1)
              & np.isfinite(v_check).all(axis=1))
    for i in np.flatnonzero(~finite):
        # never send a non-finite command: stop, and restart the filter from rest
        commanders[i].start(np.zeros(3))
        v_bar[i] = v_bar_dot[i] = v_check[i] = 0.0
    return v_bar, v_bar_dot, v_check, finite


@dataclass(frozen=True)
class Force:
    """A force to apply [N], whether the actuator bound clipped it, and whether it was finite."""

    u: np.ndarray
    saturated: bool = False
    finite: bool = True


class Controller:
    """
    The control side of a method: its law, the per-axis actuator bound, the output guard.

    ``force_limit_n`` bounds each |u_i| (0: no bound on that axis); the z bound must exceed the
    hover thrust m g.
    """

    def __init__(self, method: Method, vehicle: VehicleParams, gains: ControllerParams,
                 d_max_n, delta_s: float, force_limit_n=(0.0, 0.0, 0.0)):
        self.method = method
        self.delta_s = float(delta_s)
        self.hover_n = vehicle.mass_kg * vehicle.gravity_mps2 * E3
        if method.filtered:
            self.law = IntegralSlidingModeController(vehicle, gains, d_max_n)
        else:
            self.law = ProportionalController(vehicle, delta_s)
        self.force_limit_n = self.check_limit(force_limit_n)

    def check_limit(self, force_limit_n) -> np.ndarray:
        """Return the bound as an array, or raise ValueError if it cannot hold the vehicle."""
        limit = np.asarray(force_limit_n, dtype=float).reshape(3)
        if 0.0 < limit[2] <= self.hover_n[2]:
            raise ValueError(f'force_limit_n: the z bound {limit[2]} N must exceed the hover '
                             f'thrust m g = {self.hover_n[2]:.3f} N (or be 0)')
        return limit

    def force(self, v, v_bar, v_bar_dot, command_age_s=0.0) -> Force:
        """
        Return the law's force for v and the command (v_bar, v_bar_dot), bounded, guarded.

        A command ``command_age_s`` old is first brought to now along the filter (8)
        (:func:`~avo_ismc.core.dynamics.command_after`), for ismc: the vehicle then tracks
        the command of now, not a late one. The baseline's command has no dynamics.
        """
        if command_age_s > 0.0 and self.method.filtered:
            v_bar, v_bar_dot = command_after(v_bar, v_bar_dot, self.delta_s, command_age_s)
        u, saturated, finite = self.bounded(np.reshape(self.law.force(v, v_bar, v_bar_dot),
                                                       (1, 3)))
        return Force(u[0], bool(saturated[0]), bool(finite[0]))

    def forces(self, v, v_bar, v_bar_dot):
        """
        Return the law's force for every vehicle of a fleet that this controller's law flies.

        :meth:`force` over the vehicle axis, for commands of now (a fleet's step in process):
        ``v``, ``v_bar``, ``v_bar_dot`` (V, 3). Returns ``(u, saturated, finite)``, (V, 3),
        (V,), (V,), as :class:`Force`'s fields.
        """
        return self.bounded(self.law.force(np.asarray(v, dtype=float).reshape(-1, 3),
                                           np.asarray(v_bar, dtype=float).reshape(-1, 3),
                                           np.asarray(v_bar_dot, dtype=float).reshape(-1, 3)))

    def hover(self) -> Force:
        """Return the hover thrust m g e3 alone (no feedback)."""
        u, saturated, finite = self.bounded(self.hover_n.reshape(1, 3).copy())
        return Force(u[0], bool(saturated[0]), bool(finite[0]))

    def bounded(self, u):
        """
        Bound each row of ``u`` (V, 3) per axis, and guard it: ``(u, saturated, finite)``.

        A row that is not finite becomes the hover thrust (``finite`` False there).
        """
        u = np.array(u, dtype=float).reshape(-1, 3)
        saturated = np.zeros(len(u), dtype=bool)
        bounded = self.force_limit_n > 0.0
        if bounded.any():
            clipped = np.where(bounded, np.clip(u, -self.force_limit_n, self.force_limit_n), u)
            saturated = np.any(clipped != u, axis=1)
            u = clipped
        finite = np.isfinite(u).all(axis=1)
        u[~finite] = self.hover_n
        return u, saturated, finite
