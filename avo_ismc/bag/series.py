"""
Stamped series of a recording and their alignment to one row per instant. No rclpy.

A :class:`Stream` collects one topic's values by stamp in compact arrays (a ten-minute flight
has 60,000 stamps a topic); a later message of the same stamp replaces an earlier one. The
rows of a run are the odometry stamps of the vehicle heard longest (:func:`row_stamps`); each
vehicle's odometry is interpolated to them (:func:`odom_rows`), every other series is aligned
by sample and hold (:func:`held_rows`): row k holds the latest value stamped at or before t_k,
NaN before the first.
"""

from array import array
from typing import NamedTuple

import numpy as np

#: the longest gap between two odometries across which a vehicle's rows are interpolated [s]
INTERPOLATION_GAP_S = 1.0


class Table(NamedTuple):
    """A stream's values by stamp: ``stamps`` (N,) increasing, ``values`` (N, width)."""

    stamps: np.ndarray
    values: np.ndarray

    def __len__(self):
        return len(self.stamps)


class Stream:
    """One topic's stamped values of a fixed width, appended message by message."""

    __slots__ = ('width', '_stamps', '_values')

    def __init__(self, width):
        self.width = int(width)
        self._stamps = array('q')
        self._values = array('d')

    def __len__(self):
        return len(self._stamps)

    def put(self, t_ns, values):
        """Append the values of stamp ``t_ns`` (``width`` numbers)."""
        self._stamps.append(int(t_ns))
        self._values.extend(values)

    def table(self) -> Table:
        """Return the values by increasing stamp, the last message of each stamp."""
        stamps = np.frombuffer(self._stamps, dtype=np.int64) if len(self._stamps) \
            else np.zeros(0, dtype=np.int64)
        values = (np.frombuffer(self._values, dtype=float).reshape(-1, self.width)
                  if len(self._values) else np.zeros((0, self.width)))
        order = np.argsort(stamps, kind='stable')
        s = stamps[order]
        last = np.ones(len(s), dtype=bool)
        last[:-1] = s[1:] != s[:-1]
        keep = order[last]
        return Table(stamps[keep].copy(), values[keep].copy())


def table_of(mapping, width=None) -> Table:
    """Return a :class:`Table` of ``{stamp: values}`` (for tests and small series)."""
    stamps = np.array(sorted(mapping), dtype=np.int64)
    values = np.array([np.ravel(mapping[t]) for t in stamps], dtype=float)
    if width is not None:
        values = values.reshape(len(stamps), width)
    return Table(stamps, values)


def held_rows(t_ns, table: Table, width=3):
    """Sample and hold: row k gets the latest value stamped at or before t_k (NaN before)."""
    out = np.full((len(t_ns), width), np.nan)
    if len(table):
        idx = np.searchsorted(table.stamps, t_ns, side='right') - 1
        out[idx >= 0] = table.values[idx[idx >= 0]].reshape(-1, width)
    return out


def row_stamps(odoms):
    """
    Return the rows' stamps: the odometry stamps of the vehicle heard longest.

    ``odoms``: each vehicle's odometry :class:`Table`. Of the vehicle whose last odometry is
    the latest (the first listed on ties), from the first stamp at which every vehicle has
    odometry. In lockstep, and for one vehicle, these are every vehicle's stamps; in a realtime
    fleet the plants run on timers of their own.
    """
    if not odoms or not all(len(t) for t in odoms):
        return np.zeros(0, dtype=np.int64)
    longest = max(range(len(odoms)), key=lambda i: (int(odoms[i].stamps[-1]), -i))
    first = max(int(t.stamps[0]) for t in odoms)
    stamps = odoms[longest].stamps
    return stamps[stamps >= first].copy()


def odom_rows(t_ns, odom: Table, dt_ns):
    """
    Rows (K+1, 3) of position and velocity of one vehicle at the stamps ``t_ns``.

    ``odom``: its odometry, values ``(x, y, z, vx, vy, vz)``. At its own stamps, a row is the
    odometry itself. Between two of its odometries at most :data:`INTERPOLATION_GAP_S` apart,
    a row is interpolated linearly between them (a plant on a timer of its own, as in a
    realtime fleet, stamps other times than the rows', and one that catches up after a stall
    publishes only the last of the steps it took). After its last odometry, a row is moved on
    at that velocity for at most two periods, and held after that (a vehicle no longer heard).
    """
    stamps = odom.stamps
    table = odom.values.reshape(len(stamps), 2, 3)
    idx = np.searchsorted(stamps, t_ns, side='right') - 1
    pos, vel = table[idx, 0].copy(), table[idx, 1].copy()
    ahead = t_ns - stamps[idx]
    nxt = np.minimum(idx + 1, len(stamps) - 1)
    gap = stamps[nxt] - stamps[idx]
    between = (ahead > 0) & (nxt > idx) & (gap <= INTERPOLATION_GAP_S * 1e9)
    w = (ahead[between] / np.maximum(gap[between], 1))[:, None]
    pos[between] += w * (table[nxt[between], 0] - pos[between])
    vel[between] += w * (table[nxt[between], 1] - vel[between])
    moving = (ahead > 0) & (nxt == idx) & (ahead <= 2 * dt_ns)
    pos[moving] += vel[moving] * (ahead[moving] * 1e-9)[:, None]
    return pos, vel
