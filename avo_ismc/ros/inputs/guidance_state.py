"""
The guidance's own state between decisions: its task, its counts, and what it says once.

No rclpy. ``guidance_node`` keeps one of each and only logs, publishes and answers services:

* :class:`Task`: the target (parameters, ``goal_pose``), the distance to it at the last
  decision, and the ``~/hold``;
* :class:`DecisionCounts`: the decisions, the safe stops on stale inputs, the holds and the
  fallbacks, for ``/diagnostics``;
* :class:`Notices`: which inputs went stale or fresh again and which peers stopped or started
  cooperating, said once per change, not at every decision;
* :func:`status_of`: a decision's (or a safe stop's) figures for ``guidance/status``.
"""

import math

import numpy as np

INFO, WARNING = 'info', 'warning'


class Task:
    """Where the vehicle flies (``target``), how close counts (``tolerance_m``), and the hold."""

    def __init__(self, target, tolerance_m):
        self.target = np.array(target, dtype=float)
        self.tolerance_m = float(tolerance_m)
        self.hold = False               # ~/hold: command the safe stop until released
        self.distance_m = math.nan      # to the target, at the last decision

    def set_target(self, position):
        """Take a new target; return whether it changed."""
        if np.array_equal(position, self.target):
            return False
        self.target = np.array(position, dtype=float)
        return True

    def set_hold(self, hold):
        """Hold (true) or release; return ``(changed, the answer's message)``."""
        changed = self.hold != bool(hold)
        self.hold = bool(hold)
        message = 'holding: safe stop until released' if self.hold else 'released'
        return changed, message + ('' if changed else ' (unchanged)')

    def observe(self, r):
        """Note the vehicle's position ``r`` at a decision."""
        self.distance_m = float(np.linalg.norm(np.asarray(r) - self.target))

    def values(self):
        """Return the status values: the target, the distance, reached, and the hold."""
        return {'target_position_m': ' '.join(f'{x:.6g}' for x in self.target),
                'target_distance_m': f'{self.distance_m:.4f}',
                'reached': str(bool(self.distance_m <= self.tolerance_m)).lower(),
                'hold': str(self.hold).lower()}


class DecisionCounts:
    """The guidance's totals since it started (``/diagnostics``: ``guidance: decision``)."""

    def __init__(self):
        self.decisions = 0
        self.safe_stops = 0             # stops for stale inputs
        self.held = 0                   # stops for ~/hold
        self.fallbacks = 0              # decisions without an admissible velocity

    def count(self, decision, stale):
        """Count one decision: ``decision`` None for a safe stop (stale ``stale``, or a hold)."""
        self.decisions += 1
        if decision is None:
            self.safe_stops += bool(stale)
            self.held += not stale
        elif not decision.admissible:
            self.fallbacks += 1


class Notices:
    """What changed since the last realtime decision, to say once: ``[(level, text)]``."""

    def __init__(self):
        self.stale = ()                 # the inputs stale at the last decision
        self.peers = ((), ())           # the peers stale and dropped, as last said

    def of_inputs(self, stale, timeout_s):
        """Return the notices of the inputs ``stale`` now (their names), against the last."""
        said = []
        if stale and stale != self.stale:
            said.append((WARNING, f'safe stop: no fresh {", ".join(stale)} within {timeout_s} '
                                  's; commanding zero velocity through the filter'))
        elif not stale and self.stale:
            said.append((INFO, 'inputs fresh again: guidance resumed'))
        self.stale = stale
        return said

    def of_peers(self, view):
        """Return the notices of a :class:`~avo_ismc.ros.inputs.peer_input.PeerView`."""
        state = (tuple(view.stale), tuple(view.dropped))
        said = []
        if state != self.peers:
            if any(state):
                said.append((WARNING, 'peers stale (avoided as moving obstacles): '
                                      f'{", ".join(state[0]) or "-"}; dropped: '
                                      f'{", ".join(state[1]) or "-"}'))
            elif any(self.peers):
                said.append((INFO, 'every peer cooperating again'))
            self.peers = state
        return said


def status_of(decision, stale, n_input):
    """
    Return a decision's ``guidance/status`` figures.

    They are: admissible, predicted clearance, candidates, obstacles and message (None: the
    level's own).

    ``decision`` None is a safe stop: for the ``stale`` inputs, or else for the hold; it had
    ``n_input`` obstacles before it.
    """
    if decision is None:
        why = 'stale ' + ', '.join(stale) if stale else 'hold (~/hold)'
        return False, math.nan, 0, n_input, 'safe stop: ' + why
    return (decision.admissible, decision.predicted_clearance_m, decision.n_candidates,
            decision.n_obstacles, None)
