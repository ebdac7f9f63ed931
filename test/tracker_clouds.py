"""
PointCloud2 messages in the layouts that obstacle trackers publish (for the tests).

Each layout is ``([(field, offset, 'f4'|'f8'|'u2'|...)], point_step)``: the fields in any
order, float32 or float64, padded, with an id of any integer type or none, velocities or none,
a radius or none. The package reads them all as its own layout
(:mod:`avo_ismc.ros.wire.obstacle_cloud`).
"""

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

LAYOUTS = {
    'float32, reordered, padded': ([('id', 0, 'u2'), ('radius', 4, 'f4'), ('z', 8, 'f4'),
                                    ('y', 12, 'f4'), ('x', 16, 'f4'), ('intensity', 20, 'f4'),
                                    ('vz', 24, 'f4'), ('vy', 28, 'f4'), ('vx', 32, 'f4')], 48),
    'float64 and int32 id, padded': ([('x', 0, 'f8'), ('y', 8, 'f8'), ('z', 16, 'f8'),
                                      ('vx', 32, 'f8'), ('vy', 40, 'f8'), ('vz', 48, 'f8'),
                                      ('radius', 56, 'f8'), ('id', 64, 'i4')], 72),
    'mixed float32 and float64': ([('x', 0, 'f4'), ('y', 4, 'f4'), ('z', 8, 'f4'),
                                   ('radius', 16, 'f8'), ('vx', 24, 'f8'), ('vy', 32, 'f8'),
                                   ('vz', 40, 'f8'), ('id', 48, 'u1')], 52),
}
#: no radius field: the guidance's default_obstacle_radius_m applies
NO_RADIUS = ([('x', 0, 'f4'), ('y', 4, 'f4'), ('z', 8, 'f4'), ('vx', 12, 'f4'),
              ('vy', 16, 'f4'), ('vz', 20, 'f4'), ('id', 24, 'u4')], 28)
#: no velocities and no ids: static obstacles, numbered by index
STATIC = ([('x', 0, 'f8'), ('y', 8, 'f8'), ('z', 16, 'f8'), ('radius', 24, 'f8')], 32)
KINDS = {'i1': 1, 'u1': 2, 'i2': 3, 'u2': 4, 'i4': 5, 'u4': 6, 'f4': 7, 'f8': 8}


def cloud(layout, point_step, pos, vel, ids, radius, bigendian=False, frame='world'):
    """
    Return a PointCloud2 of the obstacles ``pos`` (M, 3), ... in ``layout``.

    ``vel`` (M, 3), ``ids`` and ``radius`` (M,) are read only where the layout has their fields
    (None otherwise).
    """
    order = '>' if bigendian else '<'
    dtype = np.dtype({'names': [n for n, _, _ in layout],
                      'formats': [order + f for _, _, f in layout],
                      'offsets': [o for _, o, _ in layout], 'itemsize': point_step})
    pos = np.asarray(pos, dtype=float).reshape(-1, 3)
    points = np.zeros(len(pos), dtype)
    columns = {'x': lambda: pos[:, 0], 'y': lambda: pos[:, 1], 'z': lambda: pos[:, 2],
               'vx': lambda: np.asarray(vel, float)[:, 0],
               'vy': lambda: np.asarray(vel, float)[:, 1],
               'vz': lambda: np.asarray(vel, float)[:, 2], 'radius': lambda: radius,
               'id': lambda: ids, 'intensity': lambda: np.full(len(pos), 7.0)}
    for name in dtype.names:
        points[name] = columns[name]()
    msg = PointCloud2()
    msg.header.frame_id = frame
    msg.height, msg.width = 1, len(pos)
    msg.fields = [PointField(name=n, offset=o, datatype=KINDS[f], count=1)
                  for n, o, f in layout]
    msg.is_bigendian, msg.point_step = bigendian, point_step
    msg.row_step, msg.is_dense = point_step * len(pos), True
    msg.data = points.tobytes()
    return msg
