"""
Time in integer nanoseconds, as every component counts it.

A step's time is ``t_k = k * dt_ns``; stamps are converted to seconds with :func:`ns_to_s` in
one place, so a run over DDS repeats the reference loop's arithmetic exactly.

Decimated streams (markers, per-obstacle odometry) are published by **stamp**, not by a
counter: a message of period P is due at stamp t when no message of that stream came before, or
when t falls in a later period than the previous one (``t // P > previous // P``). The
publishers and the recorder evaluate the same function, so the recorder knows which stamps carry
such a message without being told.

Many streams of one period (one Odometry per obstacle) are spread over it rather than sent in
one burst: stream i of n is shifted by ``i P / n`` (:func:`due_phased`).
"""

import numpy as np


def dt_to_ns(dt_s: float) -> int:
    """Return a step or period given in seconds as integer nanoseconds."""
    return int(round(dt_s * 1e9))


def ns_to_s(t_ns: int) -> float:
    """Nanoseconds to seconds, as every component converts stamps."""
    return t_ns / 1e9


def step_stamp(k: int, dt_ns: int) -> int:
    """Return the stamp of step ``k``."""
    return k * dt_ns


def due(t_ns: int, previous_ns, period_ns: int) -> bool:
    """
    Whether a stream of period ``period_ns`` publishes at stamp ``t_ns``.

    ``previous_ns`` is the stamp of its previous message (None if there was none);
    ``period_ns`` 0 means never. Periods are counted from stamp 0.
    """
    if period_ns <= 0:
        return False
    return previous_ns is None or t_ns // period_ns > previous_ns // period_ns


def due_phased(t_ns: int, previous_ns, period_ns: int, n: int) -> np.ndarray:
    """
    Which of ``n`` streams of period ``period_ns``, stream i shifted by ``i P / n``, are due.

    Returns a boolean array (n,). At the first update (``previous_ns`` None) every stream is
    due, so that a consumer of every stream at every update has them from the start.
    """
    if period_ns <= 0 or n <= 0:
        return np.zeros(max(n, 0), dtype=bool)
    if previous_ns is None:
        return np.ones(n, dtype=bool)
    phase = (np.arange(n, dtype=np.int64) * period_ns) // n
    return (t_ns - phase) // period_ns > (previous_ns - phase) // period_ns


def due_in_lockstep(t_ns: int, dt_ns: int, period_ns: int) -> bool:
    """:func:`due` for a stream updated at every step ``0, dt, 2 dt, ...`` of a lockstep run."""
    return due(t_ns, None if t_ns < dt_ns else t_ns - dt_ns, period_ns)


def due_phased_in_lockstep(t_ns: int, dt_ns: int, period_ns: int, n: int) -> np.ndarray:
    """:func:`due_phased` for streams updated at every step of a lockstep run."""
    return due_phased(t_ns, None if t_ns < dt_ns else t_ns - dt_ns, period_ns, n)
