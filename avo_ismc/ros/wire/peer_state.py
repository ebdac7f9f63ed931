"""
A vehicle's state for its peers, as one sensor_msgs/PointCloud2: layout, packing, unpacking.

Each guidance publishes ``peer_state`` (``/<id>/peer_state`` in a fleet) once per decision,
stamped with the time of the state: one point per vehicle, in frame ``world``, with all that a
peer's reciprocal AVO needs (:mod:`avo_ismc.core.reciprocal`). Its peers take that one message
instead of the vehicle's odometry and commands (``n - 1`` messages a step, not ``3 (n - 1)``).

===========================  ========  ======  ==============================================
field                        type      offset  meaning
===========================  ========  ======  ==============================================
x y z                        float64   0..16   position at the stamp [m]
vx vy vz                     float64   24..40  velocity at the stamp [m/s]
vbar_x vbar_y vbar_z         float64   48..64  the reference the vehicle follows from the stamp:
                                               its filter state (ismc), its velocity (avo)
vbar_dot_x .. vbar_dot_z     float64   72..88  the filter's last dvbar/dt [m/s^2] (0 for avo)
radius                       float64   96      the vehicle's radius [m]
reciprocity                  float64   104     its share of each pair's avoidance (0.5 each)
method                       uint8     112     its method, an index of ``METHOD_NAMES``
===========================  ========  ======  ==============================================

``point_step`` is 113 bytes, little-endian, ``height`` 1. In lockstep the reference of stamp
t_k is exactly the sender's filter state at t_k, so a peer takes it as it is; in realtime a
peer brings it to its own decision time
(:class:`avo_ismc.ros.inputs.peer_input.RealtimePeers`).
:func:`unpack` also reads float32 fields, in any order, and either byte order.

:class:`OwnMessage` writes and reads the CDR bytes of this very layout directly (the header's
frame fixed): a peer_state is written and read about 100 times a second per vehicle and peer,
and the general PointCloud2 path costs some hundreds of microseconds in Python. Every other
layout takes the general path (``test/test_cdr.py`` checks that both read the same).
"""

from dataclasses import dataclass
import functools
import struct

import numpy as np

from avo_ismc.core.method import METHOD_NAMES
from avo_ismc.ros.wire import cdr
from avo_ismc.ros.wire.obstacle_cloud import (check_sizes, fields_by_name, fields_dtype, FLOATS,
                                              FLOAT64, LayoutError, UINT8)

VECTORS = {'position': ('x', 'y', 'z'), 'velocity': ('vx', 'vy', 'vz'),
           'v_bar': ('vbar_x', 'vbar_y', 'vbar_z'),
           'v_bar_dot': ('vbar_dot_x', 'vbar_dot_y', 'vbar_dot_z')}
SCALARS = ('radius', 'reciprocity')
FLOAT_FIELDS = tuple(f for group in VECTORS.values() for f in group) + SCALARS
METHOD_FIELD = 'method'
#: (name, offset, datatype) of the layout that avo_ismc publishes
LAYOUT = tuple((name, 8 * i, FLOAT64) for i, name in enumerate(FLOAT_FIELDS)) + (
    (METHOD_FIELD, 8 * len(FLOAT_FIELDS), UINT8),)
POINT_STEP = 8 * len(FLOAT_FIELDS) + 1
cdr.register_fields(LAYOUT)        # read at once by cdr.read_point_cloud
DTYPE = np.dtype({'names': [n for n, _, _ in LAYOUT],
                  'formats': ['<f8'] * len(FLOAT_FIELDS) + ['u1'],
                  'offsets': [o for _, o, _ in LAYOUT], 'itemsize': POINT_STEP})


@dataclass(frozen=True)
class PeerState:
    """The vehicles of one ``peer_state`` message, one row each (see the module docstring)."""

    t_ns: int
    position: np.ndarray
    velocity: np.ndarray
    v_bar: np.ndarray
    v_bar_dot: np.ndarray
    radius: np.ndarray
    reciprocity: np.ndarray
    method: tuple

    def __len__(self):
        return len(self.radius)


def pack(position, velocity, v_bar, v_bar_dot, radius, reciprocity, method) -> bytes:
    """Return the ``data`` of V vehicles: (V, 3) vectors, (V,) radii and shares, V names."""
    rows = np.asarray(position, dtype=float).reshape(-1, 3)
    points = np.zeros(len(rows), DTYPE)
    for name, value in (('position', rows), ('velocity', velocity), ('v_bar', v_bar),
                        ('v_bar_dot', v_bar_dot)):
        value = np.asarray(value, dtype=float).reshape(-1, 3)
        for i, field in enumerate(VECTORS[name]):
            points[field] = value[:, i]
    points['radius'] = radius
    points['reciprocity'] = reciprocity
    points[METHOD_FIELD] = [METHOD_NAMES.index(m) for m in np.atleast_1d(method)]
    return points.tobytes()


def unpack(t_ns, fields, height, width, point_step, row_step, data, bigendian=False):
    """
    Return the :class:`PeerState` of a message's points.

    Raises :class:`~avo_ismc.ros.wire.obstacle_cloud.LayoutError` naming the field when one of
    the layout's fields is missing, repeated or of another type, when the sizes do not match
    the data, or when a method index names no method.
    """
    by_name = fields_by_name(fields)
    for name in FLOAT_FIELDS + (METHOD_FIELD,):
        if name not in by_name:
            raise LayoutError('fields', f'no field {name!r} (a peer_state has every field of '
                              'avo_ismc.ros.wire.peer_state.LAYOUT)')
    dtype = fields_dtype(by_name, {name: (FLOATS, 'a float32 or float64') for name in
                                   FLOAT_FIELDS} | {METHOD_FIELD: ({UINT8: 'u1'}, 'a uint8')},
                         point_step, bigendian)
    check_sizes(height, width, point_step, row_step, data)
    points = np.frombuffer(data, dtype=dtype)
    codes = points[METHOD_FIELD].astype(int)
    bad = codes >= len(METHOD_NAMES)
    if bad.any():
        raise LayoutError(f'data[{int(np.argmax(bad))}].method',
                          f'method {int(codes[bad][0])} is none of 0..{len(METHOD_NAMES) - 1} '
                          f'({", ".join(METHOD_NAMES)})')
    vectors = {name: np.stack([points[f] for f in group], axis=1).astype(float)
               for name, group in VECTORS.items()}
    return PeerState(t_ns, radius=points['radius'].astype(float),
                     reciprocity=points['reciprocity'].astype(float),
                     method=tuple(METHOD_NAMES[c] for c in codes), **vectors)


_VALUES = struct.Struct('<' + 'd' * len(FLOAT_FIELDS) + 'B')
_STAMP = struct.Struct('<iI')
_STAMP_AT = 4            # after the encapsulation header


class OwnMessage:
    """
    The CDR bytes of one vehicle's ``peer_state`` in :data:`LAYOUT`, frame ``frame_id``.

    Everything but the stamp and the point is the same in every such message: :meth:`write`
    fills them into the bytes, :meth:`read` recognises them and reads the point (None for any
    other message, which then takes the general path).
    """

    def __init__(self, frame_id):
        probe, mask = cdr.padding_mask(lambda pad: cdr.write_point_cloud(
            0, frame_id, LAYOUT, POINT_STEP, bytes(POINT_STEP), pad))
        self.data_at = len(probe) - 1 - POINT_STEP          # the point, then is_dense
        assert probe[self.data_at - 4:self.data_at] == struct.pack('<I', POINT_STEP)
        self.prefix = probe[:_STAMP_AT]
        self.middle = probe[_STAMP_AT + _STAMP.size:self.data_at]
        self.suffix = probe[self.data_at + POINT_STEP:]
        self.size = len(probe)
        # what must be as in the probe: all but the stamp, the point and the padding
        mask[_STAMP_AT:_STAMP_AT + _STAMP.size] = bytes(_STAMP.size)
        mask[self.data_at:self.data_at + POINT_STEP] = bytes(POINT_STEP)
        self._mask = int.from_bytes(mask, 'little')
        self._expected = int.from_bytes(probe, 'little') & self._mask

    def write(self, t_ns, values, method_code) -> bytes:
        """Return the message of stamp ``t_ns``: ``values`` the floats of FLOAT_FIELDS."""
        sec, nanosec = divmod(int(t_ns), 1_000_000_000)
        return b''.join((self.prefix, _STAMP.pack(sec, nanosec), self.middle,
                         _VALUES.pack(*values, method_code), self.suffix))

    def read(self, data):
        """Return ``(sec, nanosec, floats, method code)`` of a message in this form, or None."""
        if len(data) != self.size:      # DDS may pad the payload to a multiple of 4 bytes
            if len(data) != self.size + (-self.size) % 4:
                return None
            data = data[:self.size]
        if int.from_bytes(data, 'little') & self._mask != self._expected:
            return None
        sec, nanosec = _STAMP.unpack_from(data, _STAMP_AT)
        *values, code = _VALUES.unpack_from(data, self.data_at)
        return sec, nanosec, values, code


@functools.lru_cache(maxsize=8)
def own_message(frame_id) -> OwnMessage:
    """Return the :class:`OwnMessage` of ``frame_id`` (one per frame, for writers and readers)."""
    return OwnMessage(frame_id)


def from_values(t_ns, values, code) -> PeerState:
    """Return the :class:`PeerState` of one vehicle from the floats of FLOAT_FIELDS."""
    if code >= len(METHOD_NAMES):
        raise LayoutError('data[0].method', f'method {code} is none of 0..'
                          f'{len(METHOD_NAMES) - 1} ({", ".join(METHOD_NAMES)})')
    block = np.array(values, dtype=float)
    return PeerState(t_ns, position=block[0:3].reshape(1, 3), velocity=block[3:6].reshape(1, 3),
                     v_bar=block[6:9].reshape(1, 3), v_bar_dot=block[9:12].reshape(1, 3),
                     radius=block[12:13], reciprocity=block[13:14], method=(METHOD_NAMES[code],))
