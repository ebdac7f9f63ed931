"""
PX4's uXRCE-DDS topics and the package's, converted both ways. No rclpy, no px4_msgs.

What ``px4_bridge_node`` does to each message, as pure functions on numbers, from PX4's own
definitions (PX4/px4_msgs at a4a9864, ``msg/*.msg``; PX4-Autopilot
``src/modules/uxrce_dds_client/``):

* **Frames.** PX4's world frames are NED (``POSE_FRAME_NED``, aligned with north) or FRD
  (``POSE_FRAME_FRD``: forward-right-down with an arbitrary, constant heading); its body frame
  is FRD. The package's are REP-103's: a z-up world frame and a forward-left-up body frame
  (FLU, ``base_link``). NED becomes ENU (x east = y NED, y north = x NED, z up = -z NED); an
  FRD world frame becomes its FLU mirror (x, -y, -z), a z-up frame whose x axis is the FRD
  frame's forward (not east: its heading is PX4's own). One vehicle's frame is locked at its
  first odometry; a message in another pose frame is refused.
* **Orientation.** ``q`` is float32 ``w, x, y, z``, the rotation from body FRD to the pose
  frame; ROS wants ``x, y, z, w`` from body FLU to the world frame:
  ``R_world_flu = W R(q) B`` with ``W`` the pose frame's change to the world frame and
  ``B = diag(1, -1, -1)`` (FLU to FRD).
* **Velocity.** ``velocity_frame`` NED, FRD or body FRD; whichever it is, the velocity is first
  brought to the world frame, then given in the child frame (``base_link``) as
  nav_msgs/Odometry defines its twist: ``v_child = R_world_flu^T v_world``. A body velocity
  needs ``q``; a world velocity with no valid ``q`` goes out with the identity orientation
  (then the child frame's axes are the world's).
* **Stamps.** ``timestamp`` and ``timestamp_sample`` are microseconds of PX4's clock (its boot),
  unless the bridge already shifts them to the agent's clock (PX4 v1.14 and later with
  ``UXRCE_DDS_SYNCT``). :class:`ClockOffset` gives the offset from PX4's clock to the node's:
  ``reception`` (the least ``reception - timestamp`` of a sliding window: the offset plus the
  least transport delay, whichever of the two clocks the bridge used), ``timesync`` (PX4's
  ``timesync_status.estimated_offset``), or ``none``. The odometry's stamp is then
  ``timestamp_sample`` through that offset.
* **NaN.** PX4 marks an unknown position, velocity or attitude with NaN: such an odometry is
  refused (as any input with a NaN), except an unknown attitude beside a world-frame velocity.
* **Commands.** ``cmd_vel`` and ``cmd_accel`` (the world frame) become a TrajectorySetpoint in
  the pose frame: ``position`` NaN (velocity control), ``velocity``, ``acceleration`` as the
  feed-forward, ``jerk`` NaN, ``yaw`` held (or given), ``yawspeed`` NaN.
"""

from collections import deque
import math

import numpy as np

from avo_ismc.ros.wire.validation import (_bounded, _finite, POSITION_LIMIT_M,
                                          QUATERNION_TOLERANCE, Rejected, VELOCITY_LIMIT_MPS)

# px4_msgs/VehicleOdometry's enums
POSE_FRAME_UNKNOWN, POSE_FRAME_NED, POSE_FRAME_FRD = 0, 1, 2
VELOCITY_FRAME_UNKNOWN, VELOCITY_FRAME_NED, VELOCITY_FRAME_FRD, VELOCITY_FRAME_BODY_FRD = range(4)
POSE_FRAMES = {POSE_FRAME_NED: 'NED', POSE_FRAME_FRD: 'FRD'}
# px4_msgs/VehicleStatus and VehicleCommand
ARMING_STATE_ARMED = 2
NAVIGATION_STATE_OFFBOARD = 14
NAVIGATION_STATES = {0: 'MANUAL', 1: 'ALTCTL', 2: 'POSCTL', 3: 'AUTO_MISSION', 4: 'AUTO_LOITER',
                     5: 'AUTO_RTL', 10: 'ACRO', 12: 'DESCEND', 13: 'TERMINATION',
                     14: 'OFFBOARD', 15: 'STAB', 17: 'AUTO_TAKEOFF', 18: 'AUTO_LAND'}
VEHICLE_CMD_DO_SET_MODE = 176
VEHICLE_CMD_COMPONENT_ARM_DISARM = 400
#: DO_SET_MODE's param1 (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and param2 for offboard (PX4's
#: custom main mode 6)
CUSTOM_MODE_ENABLED, PX4_CUSTOM_MAIN_MODE_OFFBOARD = 1.0, 6.0

#: a change of frame, NED to ENU (its own inverse)
NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: FRD to FLU (its own inverse), for a body frame or an FRD world frame
FRD_FLU = np.diag([1.0, -1.0, -1.0])
#: each pose frame's change to the package's z-up world frame
WORLD_OF = {POSE_FRAME_NED: NED_ENU, POSE_FRAME_FRD: FRD_FLU}
STAMP_SOURCES = ('reception', 'timesync', 'none')


def matrix_of(q_wxyz):
    """Return the rotation matrix of a unit quaternion ``w, x, y, z``."""
    w, x, y, z = (float(c) for c in q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quaternion_of(m):
    """Return the unit quaternion ``x, y, z, w`` (ROS's order, w >= 0) of a rotation matrix."""
    m = np.asarray(m, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        v = [0.0, 0.0, 0.0]
        v[i], v[j], v[k] = s / 4, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
        q = (v[0], v[1], v[2], (m[k, j] - m[j, k]) / s)
    q = np.array(q) / np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def yaw_of(q_wxyz):
    """Return PX4's heading [rad] of an attitude ``w, x, y, z`` (body FRD to NED): 0 north."""
    w, x, y, z = (float(c) for c in q_wxyz)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def odometry(pose_frame, position, q_wxyz, velocity_frame, velocity, locked_frame=None):
    """
    Return ``(r_world, q_xyzw, v_child)`` of a VehicleOdometry, or raise Rejected.

    Parameters
    ----------
    pose_frame, velocity_frame : int
        The message's frames (``POSE_FRAME_*``, ``VELOCITY_FRAME_*``).
    position, velocity : array_like, (3,)
        In those frames [m, m/s].
    q_wxyz : array_like, (4,)
        The attitude, body FRD to the pose frame (NaN: unknown).
    locked_frame : int, optional
        The pose frame of this vehicle's first odometry: another one is refused.

    Returns
    -------
    r_world : numpy.ndarray, (3,)
        The position in the z-up world frame [m].
    q_xyzw : numpy.ndarray, (4,)
        The orientation of ``base_link`` (FLU) in the world frame.
    v_child : numpy.ndarray, (3,)
        The velocity in ``base_link``, as nav_msgs/Odometry's twist [m/s].

    """
    pose_frame, velocity_frame = int(pose_frame), int(velocity_frame)
    if pose_frame not in WORLD_OF:
        raise Rejected('wrong frame', 'pose_frame', f'pose frame {pose_frame} is neither NED '
                       '(1) nor FRD (2): the position cannot be placed in the world frame')
    if locked_frame is not None and pose_frame != locked_frame:
        raise Rejected('wrong frame', 'pose_frame',
                       f'pose frame {POSE_FRAMES[pose_frame]}, after the first odometry came '
                       f'in {POSE_FRAMES[locked_frame]}: the world frame would jump')
    world = WORLD_OF[pose_frame]
    r = _bounded('position', world @ _finite('position', position).reshape(3),
                 POSITION_LIMIT_M, 'm')
    v = _finite('velocity', velocity).reshape(3)
    q = np.asarray(q_wxyz, dtype=float).reshape(4)
    attitude = bool(np.all(np.isfinite(q)))
    if attitude:
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise Rejected('malformed', 'q', f'not a unit quaternion (norm {norm:.4g})')
        r_pose_frd = matrix_of(q / norm)
        r_world_flu = world @ r_pose_frd @ FRD_FLU
    if velocity_frame == VELOCITY_FRAME_BODY_FRD:
        if not attitude:
            raise Rejected('non-finite', 'q', 'a body-frame velocity without a known attitude '
                           'cannot be placed in the world frame')
        v_world = world @ r_pose_frd @ v
    elif velocity_frame == VELOCITY_FRAME_NED and pose_frame == POSE_FRAME_NED:
        v_world = NED_ENU @ v
    elif velocity_frame == VELOCITY_FRAME_FRD and pose_frame == POSE_FRAME_FRD:
        v_world = FRD_FLU @ v
    else:
        raise Rejected('wrong frame', 'velocity_frame',
                       f'velocity frame {velocity_frame} beside pose frame '
                       f'{POSE_FRAMES[pose_frame]}: neither the pose frame, nor the body frame')
    _bounded('velocity', v_world, VELOCITY_LIMIT_MPS, 'm/s')
    if not attitude:            # the child frame's axes are the world frame's
        return r, np.array([0.0, 0.0, 0.0, 1.0]), v_world
    return r, quaternion_of(r_world_flu), r_world_flu.T @ v_world


def setpoint(pose_frame, v_world, a_world, yaw):
    """
    Return the TrajectorySetpoint fields of a velocity command in the world frame.

    ``position`` and ``jerk`` NaN (velocity control, feed-forward by ``acceleration``),
    ``velocity`` and ``acceleration`` in the pose frame, ``yaw`` [rad] (NaN: PX4 keeps its
    own), ``yawspeed`` NaN. The result: a dict of float lists and floats.
    """
    change = WORLD_OF[int(pose_frame)]
    nan3 = [math.nan] * 3
    return {'position': nan3, 'velocity': list(change @ np.asarray(v_world, dtype=float)),
            'acceleration': list(change @ np.asarray(a_world, dtype=float)), 'jerk': nan3,
            'yaw': float(yaw), 'yawspeed': math.nan}


def topic_name(base, direction, namespace='', version=0, versioned=True):
    """
    Return a PX4 topic's name: ``/[<namespace>/]fmu/<in|out>/<base>[_v<version>]``.

    The version suffix is the message's ``MESSAGE_VERSION`` when it is above 0 (PX4 names its
    versioned messages so); ``versioned`` False leaves it out, for a PX4 from before that.
    """
    head = f'/{namespace.strip("/")}' if namespace.strip('/') else ''
    suffix = f'_v{int(version)}' if versioned and int(version) > 0 else ''
    return f'{head}/fmu/{direction}/{base}{suffix}'


class ClockOffset:
    """
    The offset [ns] from PX4's clock to the node's: ``node_ns = px4_us * 1000 + offset``.

    ``source`` ``reception``: each message's ``reception - timestamp`` is an upper bound of the
    offset (it adds the transport delay, never less than 0); the least of the last
    ``window_s`` seconds is the estimate, which follows a clock's drift and a bridge that
    restarts. ``timesync``: PX4's ``timesync_status.estimated_offset`` (agent minus PX4, µs).
    ``none``: the bridge's stamps are the node's clock already (0).
    """

    def __init__(self, source='reception', window_s=2.0):
        if source not in STAMP_SOURCES:
            raise ValueError(f'stamp source must be one of {STAMP_SOURCES}, got {source!r}')
        self.source = source
        self.window_ns = int(window_s * 1e9)
        self._samples = deque()         # (reception ns, offset ns), increasing reception
        self._timesync = None

    def observe(self, reception_ns, timestamp_us):
        """Take one message's reception time and its PX4 ``timestamp``."""
        if self.source != 'reception':
            return
        offset = int(reception_ns) - int(timestamp_us) * 1000
        samples = self._samples
        # a monotonic deque of minima: the front is the least of the window
        while samples and samples[-1][1] >= offset:
            samples.pop()
        samples.append((int(reception_ns), offset))
        while samples[0][0] < reception_ns - self.window_ns:
            samples.popleft()

    def timesync(self, estimated_offset_us):
        """Take PX4's ``timesync_status.estimated_offset`` [µs]."""
        self._timesync = int(estimated_offset_us) * 1000

    @property
    def known(self):
        """Return whether the offset is known; with ``none`` it always is."""
        if self.source == 'none':
            return True
        return bool(self._samples) if self.source == 'reception' else self._timesync is not None

    @property
    def offset_ns(self):
        """The offset [ns] (0 while unknown)."""
        if self.source == 'reception':
            return self._samples[0][1] if self._samples else 0
        if self.source == 'timesync':
            return self._timesync or 0
        return 0

    def to_node_ns(self, px4_us):
        """Return a PX4 time [µs] on the node's clock [ns]."""
        return int(px4_us) * 1000 + self.offset_ns

    def to_px4_us(self, node_ns):
        """Return a time of the node's clock [ns] on PX4's [µs] (what ``/fmu/in`` takes)."""
        return max(0, (int(node_ns) - self.offset_ns) // 1000)
