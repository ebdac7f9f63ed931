"""
A message serialised once, whose stamps and positions are then written in place. No rclpy.

Serialising a MarkerArray of 1,000 spheres with rclpy costs about 100 ms, once per
``markers_period_s``: at 100 Hz that is ten periods of the obstacle publisher missed every
second. Everything in it but the stamps and the positions is the same from one update to the
next, so :class:`CdrTemplate` takes the CDR bytes of one instance whose stamps and positions are
sentinel values, finds where each sentinel lies, and then fills in a copy of the bytes with numpy
(tens of microseconds). ``test/test_cdr.py`` checks that rclpy reads back the very message.
"""

import numpy as np

#: sentinels: a stamp (sec, nanosec) and three doubles per item, unique in the bytes
_SEC0 = 1_900_000_000
_NANOSEC = 987_654_321
_COORD0 = 3.0e15


def sentinel_stamp(i):
    """Return the sentinel ``(sec, nanosec)`` of item ``i``."""
    return _SEC0 + i, _NANOSEC


def sentinel_position(i):
    """Return the sentinel ``(x, y, z)`` of item ``i``: doubles no real position takes."""
    return tuple(_COORD0 + 3.0 * i + k for k in range(3))


class CdrTemplate:
    """
    The CDR bytes of a message with ``n`` stamps and ``n`` positions to fill in.

    ``data`` must be the little-endian serialisation of a message whose item ``i`` has the stamp
    :func:`sentinel_stamp` ``(i)`` and the position :func:`sentinel_position` ``(i)``.
    :meth:`fill` returns the bytes with real values; raises ValueError if a sentinel is missing.
    """

    def __init__(self, data, n):
        data = bytes(data)
        if data[:4] != b'\x00\x01\x00\x00':
            raise ValueError('a little-endian XCDR1 message is needed')
        stamps, positions, pos = [], [], 4
        for i in range(n):
            stamp = np.array([sentinel_stamp(i)], dtype='<i4, <u4').tobytes()
            at = data.find(stamp, pos)
            point = np.array(sentinel_position(i), dtype='<f8').tobytes()
            where = data.find(point, max(at, pos))
            if at < 0 or where < 0:
                raise ValueError(f'item {i}: its sentinel stamp or position is not in the bytes')
            stamps.append(at)
            positions.append(where)
            pos = where + len(point)
        self.data, self.n = data, n
        self._stamp_index = np.asarray(stamps)[:, None] + np.arange(8)
        self._position_index = np.asarray(positions)[:, None] + np.arange(24)

    def fill(self, t_ns, positions) -> bytes:
        """Return the bytes with every stamp ``t_ns`` and the positions (n, 3) in place."""
        out = np.frombuffer(self.data, dtype=np.uint8).copy()
        if self.n:
            stamp = np.array([divmod(int(t_ns), 1_000_000_000)], dtype='<i4, <u4')
            out[self._stamp_index] = stamp.view(np.uint8)
            xyz = np.ascontiguousarray(positions, dtype='<f8').reshape(self.n, 3)
            out[self._position_index] = xyz.view(np.uint8).reshape(self.n, 24)
        return out.tobytes()
