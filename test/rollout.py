"""Brute-force references for the tests: explicit rollouts of the filtered trajectory."""

import numpy as np


def rollout_min_distance(v_check, r_ab0, v_b, v_ref0, delta_s, tau_s, dt=1e-4):
    """
    Min over (0, tau] of |r_A - r_B| by integrating the filter (8) and r' = vbar.

    Vectorised over cases: ``v_check``, ``r_ab0``, ``v_b``, ``v_ref0`` are (N, 3) (or (3,),
    broadcast). Uses the exact per-step solution of the linear filter between steps and the
    trapezoidal rule for the position, so the result does not rely on eq. (9); its error is
    O(dt^2) per unit time. Returns (N,) minimum distances and (N,) times of the minimum.
    """
    v_check, r_ab0, v_b, v_ref0 = np.broadcast_arrays(
        *[np.atleast_2d(np.asarray(x, dtype=float)) for x in (v_check, r_ab0, v_b, v_ref0)])
    decay = np.exp(-dt / delta_s)
    p = r_ab0.copy()
    vbar = v_ref0.copy()
    best = np.full(len(p), np.inf)
    when = np.zeros(len(p))
    n = int(round(tau_s / dt))
    for k in range(1, n + 1):
        vbar_next = v_check + (vbar - v_check) * decay
        p = p + 0.5 * dt * ((vbar - v_b) + (vbar_next - v_b))
        vbar = vbar_next
        d = np.linalg.norm(p, axis=1)
        closer = d < best
        best = np.where(closer, d, best)
        when = np.where(closer, k * dt, when)
    return best, when
