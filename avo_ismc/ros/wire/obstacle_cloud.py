"""
The obstacles as one sensor_msgs/PointCloud2: the point layout, packing and unpacking. No rclpy.

One point per obstacle, in frame ``world``, one message per update (``obstacles/cloud``):

========  ========  ======  =================================================
field     type      offset  meaning
========  ========  ======  =================================================
x y z     float64   0 8 16  position [m]
vx vy vz  float64   24..40  velocity [m/s]
radius    float64   48      radius [m], what the guidance uses for rho_B
id        uint32    56      the obstacle's id, the same from update to update
========  ========  ======  =================================================

``point_step`` is 60 bytes, little-endian, ``height`` 1, ``is_dense`` true. The latched
``obstacles/names`` maps each id to the obstacle's name. Packing and unpacking are numpy
operations on the whole array: their cost in Python does not grow with the obstacle count.

:func:`unpack` reads the clouds of trackers too: any PointCloud2 with float32 or float64
fields, in any order, with other fields or padding beside them, in either byte order:

* ``x y z`` are required;
* ``radius``, or else the caller's default radius (the guidance's ``default_obstacle_radius_m``);
* ``vx vy vz``, all three or none: without them the obstacles are static;
* ``id`` (any integer type), absent meaning the point's index.
"""

import functools

import numpy as np

from avo_ismc.ros.wire import cdr

# sensor_msgs/PointField datatypes
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_NUMPY = {INT8: 'i1', UINT8: 'u1', INT16: 'i2', UINT16: 'u2', INT32: 'i4', UINT32: 'u4',
          FLOAT32: 'f4', FLOAT64: 'f8'}
FLOAT_FIELDS = ('x', 'y', 'z', 'vx', 'vy', 'vz', 'radius')
ID_FIELD = 'id'
POSITION_FIELDS = ('x', 'y', 'z')
VELOCITY_FIELDS = ('vx', 'vy', 'vz')
_INTEGERS = (UINT8, UINT16, UINT32, INT8, INT16, INT32)
#: (name, offset, datatype) of the layout that avo_ismc publishes
LAYOUT = tuple((name, 8 * i, FLOAT64) for i, name in enumerate(FLOAT_FIELDS)) + (
    (ID_FIELD, 56, UINT32),)
POINT_STEP = 60
cdr.register_fields(LAYOUT)        # read at once by cdr.read_point_cloud
DTYPE = np.dtype({'names': [n for n, _, _ in LAYOUT],
                  'formats': ['<' + _NUMPY[d] for _, _, d in LAYOUT],
                  'offsets': [o for _, o, _ in LAYOUT], 'itemsize': POINT_STEP})


class LayoutError(ValueError):
    """A cloud whose fields, sizes or data do not describe obstacles; names the field."""

    def __init__(self, field, reason):
        super().__init__(f'{field}: {reason}')
        self.field, self.reason = field, reason


def pack(ids, position, velocity, radius) -> bytes:
    """Return the ``data`` of a cloud of N obstacles (ids (N,), (N, 3), (N, 3), (N,))."""
    position = np.asarray(position, dtype=float).reshape(-1, 3)
    points = np.empty(len(position), DTYPE)
    points['x'], points['y'], points['z'] = position.T
    vel = np.asarray(velocity, dtype=float).reshape(-1, 3)
    points['vx'], points['vy'], points['vz'] = vel.T
    points['radius'] = radius
    points['id'] = ids
    return points.tobytes()


#: the PointField datatypes a float field may have, and an integer field
FLOATS = {FLOAT32: 'f4', FLOAT64: 'f8'}
INTEGERS = {d: _NUMPY[d] for d in _INTEGERS}


def fields_by_name(fields):
    """Return ``{name: (offset, datatype, count)}``; LayoutError when a name repeats."""
    by_name = {}
    for name, offset, datatype, count in fields:
        if name in by_name:
            raise LayoutError('fields', f'field {name!r} appears twice')
        by_name[name] = (offset, datatype, count)
    return by_name


def fields_dtype(by_name, kinds, point_step, bigendian=False):
    """
    Return the numpy dtype of the fields ``kinds`` names, from :func:`fields_by_name`.

    ``kinds``: ``{name: (allowed datatypes, what they are)}``, each a field the cloud has.
    Raises :class:`LayoutError` when one is of another type or count, or does not fit in
    ``point_step``.
    """
    order = '>' if bigendian else '<'
    names, formats, offsets = [], [], []
    for name, (allowed, what) in kinds.items():
        offset, datatype, count = by_name[name]
        if datatype not in allowed or count != 1:
            raise LayoutError(f'fields[{name}]', f'datatype {datatype} count {count}: needs '
                              f'{what} with count 1')
        size = np.dtype(allowed[datatype]).itemsize
        if offset < 0 or offset + size > point_step:
            raise LayoutError(f'fields[{name}]', f'offset {offset} + {size} bytes does not fit '
                              f'in point_step {point_step}')
        names.append(name)
        formats.append(order + allowed[datatype])
        offsets.append(offset)
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                     'itemsize': point_step})


def check_sizes(height, width, point_step, row_step, data):
    """Raise :class:`LayoutError` unless the sizes describe ``data``."""
    if point_step <= 0:
        raise LayoutError('point_step', f'point_step {point_step} must be > 0')
    if row_step != width * point_step:
        raise LayoutError('row_step', f'row_step {row_step} != width {width} x point_step '
                          f'{point_step}')
    if len(data) != height * row_step:
        raise LayoutError('data', f'{len(data)} bytes, but height {height} x row_step '
                          f'{row_step} = {height * row_step}')


def dtype_of(fields, point_step, bigendian=False):
    """
    Return the numpy dtype of a cloud's points (:func:`_dtype_of`), kept per layout.

    A layout is checked once: every cloud of a publisher has the same, and building the dtype
    costs about 60 us in Python.
    """
    return _dtype_of(tuple(tuple(f) for f in fields), point_step, bool(bigendian))


@functools.lru_cache(maxsize=64)
def _dtype_of(fields, point_step, bigendian):
    """
    Return the numpy dtype of a cloud's points from its ``(name, offset, datatype, count)``.

    Only the fields this module reads are in it (of ``x y z vx vy vz radius id``, those the
    cloud has). Raises :class:`LayoutError` when ``x y z`` are missing, a velocity component
    is missing beside the others, a field is repeated, of an unsupported type or count, or does
    not fit in ``point_step``.
    """
    by_name = fields_by_name(fields)
    for group, what in ((POSITION_FIELDS, 'required'), (VELOCITY_FIELDS, 'all three or none')):
        have = [n for n in group if n in by_name]
        if (what == 'required' or have) and len(have) != len(group):
            missing = [n for n in group if n not in by_name]
            raise LayoutError('fields', f'no field {missing[0]!r} ({" ".join(group)}: {what})')
    return fields_dtype(by_name, {name: (FLOATS, 'a float32 or float64') if name != ID_FIELD
                                  else (INTEGERS, 'an integer')
                                  for name in FLOAT_FIELDS + (ID_FIELD,) if name in by_name},
                        point_step, bigendian)


def unpack(fields, height, width, point_step, row_step, data, bigendian=False,
           default_radius=None):
    """
    Return ``(ids (N,) int64, position (N, 3), velocity (N, 3), radius (N,))`` of a cloud.

    A cloud without ``radius`` takes ``default_radius`` (None: a LayoutError), one without
    velocities is static, one without ``id`` is numbered by index. A cloud of no points and no
    data has no obstacles, whatever its fields. Raises :class:`LayoutError`
    when the sizes do not match the data.
    """
    if height * width == 0 and not len(data):
        # no obstacles: nothing to misread, whatever the fields say (an empty message is one)
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    check_sizes(height, width, point_step, row_step, data)
    dtype = dtype_of(fields, point_step, bigendian)
    if 'radius' not in dtype.names and default_radius is None:
        raise LayoutError('fields', "no field 'radius', and no default radius "
                          '(the parameter default_obstacle_radius_m)')
    points = np.frombuffer(data, dtype=dtype)
    n = len(points)
    position = np.stack([points[c] for c in POSITION_FIELDS], axis=1).astype(float)
    velocity = (np.stack([points[c] for c in VELOCITY_FIELDS], axis=1).astype(float)
                if 'vx' in dtype.names else np.zeros((n, 3)))
    radius = (points['radius'].astype(float) if 'radius' in dtype.names
              else np.full(n, float(default_radius)))
    ids = points[ID_FIELD].astype(np.int64) if ID_FIELD in dtype.names else np.arange(n)
    return ids, position, velocity, radius
