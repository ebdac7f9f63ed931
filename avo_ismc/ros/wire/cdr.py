"""
CDR (XCDR1, as Fast DDS carries ROS 2 messages) for the hot topics, read and written by hand.

No rclpy. rclpy's typed messages cost tens of microseconds each to build, serialise and
deserialise (an Odometry: about 25 us to build and serialise, 38 us to deserialise, with its
two 36-element covariances); the nodes instead publish and take the bytes of the per-step
messages directly (``raw=True`` subscriptions, ``publish(bytes)``): an Odometry is then read
and checked in about 2 us. ``test/test_cdr.py`` checks every writer here byte for byte against
``rclpy.serialization.serialize_message`` and every reader against messages serialised by
rclpy.

The layout: a 4-byte encapsulation header (``00 01 00 00`` little-endian, ``00 00 00 00``
big-endian), then the fields in order, each primitive aligned to its own size counted from the
end of the encapsulation header; a string is a uint32 length (with the terminating NUL) and
its bytes; a sequence a uint32 count and its elements; a fixed array its elements only.
"""

import struct

import numpy as np

_LE, _BE = b'\x00\x01\x00\x00', b'\x00\x00\x00\x00'
_U32 = struct.Struct('<I').pack


class CdrError(ValueError):
    """Bytes that are not a CDR message of the expected type; says where it went wrong."""


class Reader:
    """Sequential reads from the bytes of one message."""

    __slots__ = ('buf', 'pos', 'order')

    def __init__(self, data):
        buf = memoryview(data).cast('B') if not isinstance(data, (bytes, bytearray)) else data
        if len(buf) < 4 or bytes(buf[:4]) not in (_LE, _BE):
            raise CdrError(f'not an XCDR1 message (encapsulation {bytes(buf[:4]).hex()})')
        self.buf, self.pos = buf, 4
        self.order = '<' if bytes(buf[:4]) == _LE else '>'

    def _align(self, size):
        self.pos += (-(self.pos - 4)) % size

    def _unpack(self, fmt, size):
        self._align(size)
        try:
            value = struct.unpack_from(self.order + fmt, self.buf, self.pos)
        except struct.error:
            raise CdrError(f'message ends at byte {len(self.buf)}, before byte '
                           f'{self.pos + size}') from None
        self.pos += size * len(fmt)
        return value

    def u32(self):
        """Read a uint32."""
        return self._unpack('I', 4)[0]

    def i32(self):
        """Read an int32."""
        return self._unpack('i', 4)[0]

    def u8(self):
        """Read a uint8 (or a bool)."""
        return self._unpack('B', 1)[0]

    def string(self):
        """Read a string."""
        n = self.u32()
        if n == 0 or self.pos + n > len(self.buf):
            raise CdrError(f'string of {n} bytes at byte {self.pos} does not fit')
        text = bytes(self.buf[self.pos:self.pos + n - 1]).decode('utf-8', errors='replace')
        self.pos += n
        return text

    def f64(self, n):
        """Read ``n`` float64 as an array (a copy)."""
        self._align(8)
        end = self.pos + 8 * n
        if end > len(self.buf):
            raise CdrError(f'{n} doubles at byte {self.pos} do not fit in {len(self.buf)}')
        out = np.frombuffer(self.buf, dtype=self.order + 'f8', count=n, offset=self.pos).copy()
        self.pos = end
        return out

    def octets(self):
        """Read a sequence<uint8> (without a copy)."""
        n = self.u32()
        if self.pos + n > len(self.buf):
            raise CdrError(f'sequence of {n} bytes at byte {self.pos} does not fit')
        out = self.buf[self.pos:self.pos + n]
        self.pos += n
        return out

    def stamp(self):
        """Read a builtin_interfaces/Time as ``(sec, nanosec)``."""
        return self.i32(), self.u32()

    def header(self):
        """Read a std_msgs/Header as ``(sec, nanosec, frame_id)``."""
        sec, nanosec = self.stamp()
        return sec, nanosec, self.string()


class Writer:
    """Sequential writes of one little-endian message."""

    __slots__ = ('parts', 'size', 'pad')

    def __init__(self, pad=b'\x00'):
        """``pad``: the byte written into alignment padding (any: readers skip it)."""
        self.parts, self.size, self.pad = [_LE], 0, pad

    def _align(self, size):
        pad = (-self.size) % size
        if pad:
            self.parts.append(self.pad * pad)
            self.size += pad

    def pack(self, fmt, size, *values):
        """Write values of one struct format whose items all have ``size`` bytes."""
        self._align(size)
        data = struct.pack('<' + fmt, *values)
        self.parts.append(data)
        self.size += len(data)

    def string(self, text):
        """Write a string."""
        data = text.encode() + b'\x00'
        self.pack('I', 4, len(data))
        self.parts.append(data)
        self.size += len(data)

    def strings(self, texts):
        """Write strings one after another, as :meth:`string` does each, in one pass."""
        parts, size, pad = self.parts, self.size, self.pad
        for text in texts:
            data = text.encode()
            align = (-size) % 4
            parts.append(pad * align + _U32(len(data) + 1) + data + b'\x00')
            size += align + len(data) + 5
        self.size = size

    def octets(self, data):
        """Write a sequence<uint8>."""
        self.pack('I', 4, len(data))
        self.parts.append(bytes(data))
        self.size += len(data)

    def header(self, t_ns, frame_id):
        """Write a std_msgs/Header stamped ``t_ns``."""
        self.pack('iI', 4, *divmod(int(t_ns), 1_000_000_000))
        self.string(frame_id)

    def bytes(self):
        """Return the message."""
        return b''.join(self.parts)


# ----------------------------------------------------------------------------- readers

def read_odometry(data):
    """
    Read a nav_msgs/Odometry.

    Returns ``(sec, nanosec, frame_id, child_frame_id, doubles)``, with the 85 doubles of
    position (3), orientation (4), pose covariance (36), linear and angular velocity (6) and
    twist covariance (36) in that order.
    """
    r = Reader(data)
    sec, nanosec, frame = r.header()
    child = r.string()
    return sec, nanosec, frame, child, r.f64(85)


def read_vector_pair(data):
    """Read a TwistStamped, AccelStamped or WrenchStamped: ``(sec, nanosec, frame, 6 doubles)``."""
    r = Reader(data)
    sec, nanosec, frame = r.header()
    return sec, nanosec, frame, r.f64(6)


def read_clock(data):
    """Read a rosgraph_msgs/Clock: ``(sec, nanosec)``."""
    return Reader(data).stamp()


def read_diagnostic_array(data):
    """
    Read a diagnostic_msgs/DiagnosticArray.

    Returns ``(sec, nanosec, frame_id, statuses)``, each status ``(level, name, message,
    hardware_id, [(key, value), ...])``, as :func:`write_diagnostic_array` takes them.
    """
    r = Reader(data)
    sec, nanosec, frame = r.header()
    statuses = []
    for _ in range(r.u32()):
        level = r.u8()
        name, message, hardware_id = r.string(), r.string(), r.string()
        n = r.u32()
        if n > len(r.buf):
            raise CdrError(f'{n} key-values at byte {r.pos} do not fit in {len(r.buf)}')
        values = [(r.string(), r.string()) for _ in range(n)]
        statuses.append((level, name, message, hardware_id, values))
    return sec, nanosec, frame, statuses


def _parameter_value(r):
    """Read an rcl_interfaces/ParameterValue: ``(type, value)`` of its type (None: not set)."""
    kind = r.u8()
    flag = r.u8()
    integer = r._unpack('q', 8)[0]
    double = r._unpack('d', 8)[0]
    text = r.string()
    arrays = []
    for fmt, size in (('B', 1), ('B', 1), ('q', 8), ('d', 8)):
        n = r.u32()
        if n * size > len(r.buf):
            raise CdrError(f'{n} array elements at byte {r.pos} do not fit')
        arrays.append(list(r._unpack(fmt * n, size)) if n else [])
    n = r.u32()
    if n > len(r.buf):
        raise CdrError(f'{n} strings at byte {r.pos} do not fit')
    strings = [r.string() for _ in range(n)]
    values = {1: bool(flag), 2: integer, 3: double, 4: text, 5: bytes(arrays[0]),
              6: [bool(x) for x in arrays[1]], 7: arrays[2], 8: arrays[3], 9: strings}
    return kind, values.get(kind)


def read_parameter_event(data):
    """
    Read an rcl_interfaces/ParameterEvent (what ``/parameter_events`` carries).

    Returns ``(sec, nanosec, node, new, changed, deleted)``, each of the last three a list of
    ``(name, type, value)``; ``value`` is a Python value of the parameter's type (None for
    ``PARAMETER_NOT_SET``). Bytes after the message (rmw implementations pad it) are ignored.
    """
    r = Reader(data)
    sec, nanosec = r.stamp()
    node = r.string()
    lists = []
    for _ in range(3):
        n = r.u32()
        if n > len(r.buf):
            raise CdrError(f'{n} parameters at byte {r.pos} do not fit')
        items = []
        for _ in range(n):
            name = r.string()
            kind, value = _parameter_value(r)
            items.append((name, kind, value))
        lists.append(items)
    return (sec, nanosec, node) + tuple(lists)


def padding_mask(write):
    """
    Return ``(bytes, mask)`` of what ``write(pad)`` writes, and which of its bytes are not padding.

    ``write`` serialises one message with ``pad`` in its alignment padding; the mask has 0xff
    where the bytes do not depend on it, 0 in the padding (which a serialiser may leave as it
    finds it: rclpy's does). Comparing under the mask recognises the same message from anyone.
    """
    plain, padded = write(b'\x00'), write(b'\xff')
    return plain, bytearray(0xff if x == y else 0 for x, y in zip(plain, padded))


class _FieldsForm:
    """The CDR bytes of one list of PointField, padding aside (see :func:`register_fields`)."""

    def __init__(self, fields):
        def write(pad):
            w = Writer(pad)
            _write_fields(w, fields)
            return w.bytes()[4:]

        plain, mask = padding_mask(write)
        self.size, self.fields = len(plain), [(n, o, d, 1) for n, o, d in fields]
        self.mask = int.from_bytes(mask, 'little')
        self.expected = int.from_bytes(plain, 'little') & self.mask

    def matches(self, buf, pos):
        chunk = buf[pos:pos + self.size]
        return len(chunk) == self.size and (int.from_bytes(chunk, 'little') & self.mask
                                            == self.expected)


_FORMS = []


def register_fields(fields):
    """
    Let :func:`read_point_cloud` recognise a list of ``(name, offset, datatype)`` at once.

    Reading 15 PointFields one value at a time costs about 50 us in Python; a registered
    list (the obstacle cloud's, the peer state's) is recognised by one masked comparison
    (alignment padding may hold anything), and a little-endian message in it is read so.
    """
    _FORMS.append(_FieldsForm(fields))


def _known_fields(r):
    if r.order != '<' or (r.pos - 4) % 4:
        return None
    for form in _FORMS:
        if form.matches(r.buf, r.pos):
            r.pos += form.size
            return list(form.fields)
    return None


def read_point_cloud(data):
    """
    Read a sensor_msgs/PointCloud2.

    Returns ``(sec, nanosec, frame, height, width, fields, bigendian, point_step, row_step,
    data, dense)`` with ``fields`` a list of ``(name, offset, datatype, count)``.
    """
    r = Reader(data)
    sec, nanosec, frame = r.header()
    height, width = r.u32(), r.u32()
    fields = _known_fields(r)
    if fields is None:
        fields = []
        for _ in range(r.u32()):
            name = r.string()
            offset = r.u32()
            datatype = r.u8()
            fields.append((name, offset, datatype, r.u32()))
    bigendian = bool(r.u8())
    point_step, row_step = r.u32(), r.u32()
    cloud = r.octets()
    dense = bool(r.u8())
    return (sec, nanosec, frame, height, width, fields, bigendian, point_step, row_step, cloud,
            dense)


# ----------------------------------------------------------------------------- writers

def write_odometry(t_ns, frame_id, child_frame_id, position, velocity,
                   orientation=(0.0, 0.0, 0.0, 1.0)):
    """
    Write a nav_msgs/Odometry: zero covariances and angular rate.

    ``orientation`` ``x, y, z, w`` (default the identity); ``velocity`` is the twist, in
    ``child_frame_id`` as nav_msgs/Odometry defines it.
    """
    w = Writer()
    w.header(t_ns, frame_id)
    w.string(child_frame_id)
    w.pack('7d', 8, *map(float, position), *map(float, orientation))
    w.pack('36d', 8, *_ZEROS36)
    w.pack('6d', 8, *map(float, velocity), 0.0, 0.0, 0.0)
    w.pack('36d', 8, *_ZEROS36)
    return w.bytes()


_ZEROS36 = (0.0,) * 36


def write_vector_pair(t_ns, frame_id, first, second=(0.0, 0.0, 0.0)):
    """Write a TwistStamped, AccelStamped or WrenchStamped (linear/force first)."""
    w = Writer()
    w.header(t_ns, frame_id)
    w.pack('6d', 8, *map(float, first), *map(float, second))
    return w.bytes()


def write_clock(t_ns):
    """Write a rosgraph_msgs/Clock."""
    w = Writer()
    w.pack('iI', 4, *divmod(int(t_ns), 1_000_000_000))
    return w.bytes()


def write_point_cloud(t_ns, frame_id, fields, point_step, data, pad=b'\x00'):
    """Write a one-row, dense, little-endian sensor_msgs/PointCloud2 of ``data``."""
    w = Writer(pad)
    w.header(t_ns, frame_id)
    w.pack('II', 4, 1, len(data) // point_step)
    _write_fields(w, fields)
    w.pack('B', 1, 0)
    w.pack('II', 4, point_step, len(data))
    w.octets(data)
    w.pack('B', 1, 1)
    return w.bytes()


def _write_fields(w, fields):
    w.pack('I', 4, len(fields))
    for name, offset, datatype in fields:
        w.string(name)
        w.pack('I', 4, offset)
        w.pack('B', 1, datatype)
        w.pack('I', 4, 1)


def write_diagnostic_array(t_ns, frame_id, statuses):
    """
    Write a diagnostic_msgs/DiagnosticArray.

    ``statuses``: ``(level, name, message, hardware_id, [(key, value), ...])`` each.
    """
    w = Writer()
    w.header(t_ns, frame_id)
    w.pack('I', 4, len(statuses))
    for level, name, message, hardware_id, values in statuses:
        w.pack('B', 1, level)
        w.string(name)
        w.string(message)
        w.string(hardware_id)
        w.pack('I', 4, len(values))
        w.strings([text for pair in values for text in pair])
    return w.bytes()
