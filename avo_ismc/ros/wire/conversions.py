"""
numpy -> message mapping for the nodes, and integer nanoseconds -> stamp.

The other direction, message -> numpy, goes through the checks of
:mod:`avo_ismc.ros.wire.validation`, which return the arrays of a message or reject it.

The per-step messages are built as CDR bytes (``odometry_cdr``, :mod:`avo_ismc.ros.wire.cdr`),
which the nodes publish: the bytes cost a tenth of a message object to build and none to
serialise. The tests build the same messages as rclpy objects (``test/messages.py``) and
compare.

The vehicle model is translational (3-DOF), so ``base_link`` keeps the identity orientation:
its axes are the ``world`` axes, and the Odometry twist (which ROS defines in the child frame)
is the world-frame velocity. Every float that goes into a message passes through ``float()``.
"""

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Transform, Twist, Vector3
import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import MultiDOFJointState
from visualization_msgs.msg import Marker, MarkerArray

from avo_ismc.core.method import METHOD_NAMES
from avo_ismc.ros.wire import cdr
from avo_ismc.ros.wire import obstacle_cloud as cloud_layout
from avo_ismc.ros.wire import peer_state as peer_layout

WORLD_FRAME = 'world'
BODY_FRAME = 'base_link'


def ns_to_stamp(t_ns: int) -> Time:
    """Convert integer nanoseconds to a builtin_interfaces/Time."""
    t_ns = int(t_ns)
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def vector3(v) -> Vector3:
    """Convert a 3-vector to geometry_msgs/Vector3."""
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def odometry_cdr(t_ns, r, v, frame_id=WORLD_FRAME, child_frame_id=BODY_FRAME) -> bytes:
    """Return position and velocity as nav_msgs/Odometry CDR bytes (identity orientation)."""
    return cdr.write_odometry(t_ns, frame_id, child_frame_id, r, v)


def twist_stamped_cdr(t_ns, v, frame_id=WORLD_FRAME) -> bytes:
    """Return a geometry_msgs/TwistStamped of a linear velocity, as CDR bytes."""
    return cdr.write_vector_pair(t_ns, frame_id, v)


def accel_stamped_cdr(t_ns, a, frame_id=WORLD_FRAME) -> bytes:
    """Return a geometry_msgs/AccelStamped of a linear acceleration, as CDR bytes."""
    return cdr.write_vector_pair(t_ns, frame_id, a)


def wrench_stamped_cdr(t_ns, force, frame_id=WORLD_FRAME) -> bytes:
    """Return a geometry_msgs/WrenchStamped of a force (zero torque), as CDR bytes."""
    return cdr.write_vector_pair(t_ns, frame_id, force)


def clock_cdr(t_ns) -> bytes:
    """Return a rosgraph_msgs/Clock as CDR bytes."""
    return cdr.write_clock(t_ns)


def obstacle_states(t_ns, ids, positions, velocities,
                    frame_id=WORLD_FRAME) -> MultiDOFJointState:
    """
    Build the states of many obstacles as one sensor_msgs/MultiDOFJointState.

    ``joint_names[i]`` is obstacle i's id, ``transforms[i].translation`` its position (identity
    rotation) and ``twist[i].linear`` its velocity, all in ``frame_id``; ``wrench`` is empty.
    """
    msg = _stamped(MultiDOFJointState(), t_ns, frame_id)
    msg.joint_names = [str(i) for i in ids]
    transforms, twists = [], []
    for p, v in zip(np.asarray(positions, dtype=float).reshape(-1, 3).tolist(),
                    np.asarray(velocities, dtype=float).reshape(-1, 3).tolist()):
        tf = Transform()
        tf.translation.x, tf.translation.y, tf.translation.z = p
        tf.rotation.w = 1.0
        tw = Twist()
        tw.linear.x, tw.linear.y, tw.linear.z = v
        transforms.append(tf)
        twists.append(tw)
    msg.transforms, msg.twist = transforms, twists
    return msg


def obstacle_cloud_cdr(t_ns, ids, positions, velocities, radii, frame_id=WORLD_FRAME) -> bytes:
    """
    Return the obstacles of one update as PointCloud2 CDR bytes (:mod:`.obstacle_cloud`).

    One point per obstacle: x y z vx vy vz radius (float64) and id (uint32). Packed with
    numpy, whatever the number of obstacles.
    """
    return cdr.write_point_cloud(t_ns, frame_id, cloud_layout.LAYOUT, cloud_layout.POINT_STEP,
                                 cloud_layout.pack(ids, positions, velocities, radii))


def peer_state_cdr(t_ns, position, velocity, v_bar, v_bar_dot, radius, reciprocity, method,
                   frame_id=WORLD_FRAME) -> bytes:
    """Return a vehicle's ``peer_state`` (:mod:`.peer_state`): PointCloud2 CDR bytes."""
    if np.size(radius) == 1:        # one vehicle: its own message, filled in directly
        values = np.concatenate([np.ravel(position), np.ravel(velocity), np.ravel(v_bar),
                                 np.ravel(v_bar_dot), np.ravel(radius), np.ravel(reciprocity)])
        code = METHOD_NAMES.index(np.atleast_1d(method)[0])
        return peer_layout.own_message(frame_id).write(t_ns, values.tolist(), code)
    return cdr.write_point_cloud(t_ns, frame_id, peer_layout.LAYOUT, peer_layout.POINT_STEP,
                                 peer_layout.pack(position, velocity, v_bar, v_bar_dot, radius,
                                                  reciprocity, method))


def obstacle_names(t_ns, names) -> DiagnosticArray:
    """
    Build the latched map from a cloud's obstacle ids to their names (DiagnosticArray).

    One status ``avo_ismc/obstacles`` whose values map ``str(id)`` to the name; id i is the
    i-th of ``names``.
    """
    return _status_array(t_ns, (OK, 'avo_ismc/obstacles', f'{len(names)} obstacles',
                                'obstacle_publisher',
                                [(str(i), str(name)) for i, name in enumerate(names)]))


def _stamped(msg, t_ns, frame_id):
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    return msg


def clock(t_ns) -> Clock:
    """Build a rosgraph_msgs/Clock."""
    return Clock(clock=ns_to_stamp(t_ns))


def sphere_marker(t_ns, ident, index, position, radius, ns='obstacles', rgba=(0.9, 0.3, 0.2, 0.6),
                  frame_id=WORLD_FRAME) -> Marker:
    """Build a sphere marker of diameter 2 radius; ``text`` carries the obstacle's id."""
    m = Marker()
    m.header.stamp = ns_to_stamp(t_ns)
    m.header.frame_id = frame_id
    m.ns = ns
    m.id = int(index)
    m.type = Marker.SPHERE
    m.action = Marker.ADD
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(c) for c in position)
    m.pose.orientation.w = 1.0
    d = float(2.0 * radius)
    m.scale.x = m.scale.y = m.scale.z = d
    m.color.r, m.color.g, m.color.b, m.color.a = (float(c) for c in rgba)
    m.text = str(ident)
    return m


def delete_all_marker(t_ns, ns='obstacles', frame_id=WORLD_FRAME) -> Marker:
    """Build a DELETEALL marker (clears the namespace in RViz and Foxglove)."""
    m = Marker()
    m.header.stamp = ns_to_stamp(t_ns)
    m.header.frame_id = frame_id
    m.ns = ns
    m.action = Marker.DELETEALL
    return m


OK, WARN = 0, 1     # diagnostic_msgs/DiagnosticStatus levels


def _status_array(t_ns, status) -> DiagnosticArray:
    level, name, message, hardware_id, values = status
    msg = DiagnosticArray()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.status = [DiagnosticStatus(level=bytes([level]), name=name, message=message,
                                   hardware_id=hardware_id,
                                   values=[KeyValue(key=k, value=v) for k, v in values])]
    return msg


def _status_array_cdr(t_ns, status) -> bytes:
    return cdr.write_diagnostic_array(t_ns, WORLD_FRAME, [status])


def _decision_status(admissible, predicted_clearance_m, n_candidates, n_obstacles, method,
                     v_max_mps, vehicle_radius_m, extra=None, message=None):
    values = dict(admissible=str(bool(admissible)).lower(),
                  predicted_clearance_m=repr(float(predicted_clearance_m)),
                  n_candidates=str(int(n_candidates)), n_obstacles=str(int(n_obstacles)),
                  method=str(method), v_max_mps=repr(float(v_max_mps)),
                  vehicle_radius_m=repr(float(vehicle_radius_m)))
    values.update({str(k): str(v) for k, v in (extra or {}).items()})
    return (OK if admissible else WARN, 'avo_ismc/guidance',
            message or ('admissible' if admissible else 'empty admissible set'), 'guidance',
            list(values.items()))


def decision_status_cdr(t_ns, *args, **kwargs) -> bytes:
    """
    Return the guidance's per-decision status as DiagnosticArray CDR bytes.

    Arguments: ``admissible, predicted_clearance_m, n_candidates, n_obstacles, method,
    v_max_mps, vehicle_radius_m, extra=None, message=None``. One DiagnosticStatus named
    ``avo_ismc/guidance``: level OK with message "admissible", or WARN with "empty admissible
    set" when the least-penetration fallback was used (or with ``message``, as for a safe stop).
    Its values: ``admissible``, ``predicted_clearance_m``, ``n_candidates``, ``n_obstacles``,
    ``method``, ``v_max_mps`` and ``vehicle_radius_m``, then the items of ``extra``.
    """
    return _status_array_cdr(t_ns, _decision_status(*args, **kwargs))


def _controller_status(saturated, saturation_count, rejected, command_stale, odom_stale=False,
                       extra=None):
    reasons = [text for flag, text in ((saturated, 'force saturated'),
                                       (command_stale, 'stale command: holding position'),
                                       (odom_stale, 'stale odometry: hover thrust'))
               if flag]
    values = dict(saturated=str(bool(saturated)).lower(),
                  saturation_count=str(int(saturation_count)),
                  rejected_messages=str(int(rejected)),
                  command_stale=str(bool(command_stale)).lower(),
                  odom_stale=str(bool(odom_stale)).lower())
    values.update({str(k): str(v) for k, v in (extra or {}).items()})
    return (WARN if reasons else OK, 'avo_ismc/controller', '; '.join(reasons) or 'ok',
            'velocity_controller', list(values.items()))


def controller_status_cdr(t_ns, *args, **kwargs) -> bytes:
    """
    Return the controller's per-wrench status (DiagnosticArray CDR bytes).

    Arguments: ``saturated, saturation_count, rejected, command_stale, odom_stale=False,
    extra=None``. Level WARN with the reason when the force was saturated or a command or the
    odometry was stale; values ``saturated``, ``saturation_count``, ``rejected_messages``,
    ``command_stale``, ``odom_stale``, then the items of ``extra``.
    """
    return _status_array_cdr(t_ns, _controller_status(*args, **kwargs))


def plant_status(t_ns, finished, message, step) -> DiagnosticArray:
    """
    Build the plant's run status (DiagnosticArray, status ``avo_ismc/plant``).

    Stamped with the state it refers to: level OK and ``finished`` false while it steps; once
    the run is complete, ``finished`` true with the reason as message and the final ``step``.
    """
    return _status_array(t_ns, (OK, 'avo_ismc/plant', message, 'plant_simulator',
                                [('finished', str(bool(finished)).lower()),
                                 ('step', str(int(step)))]))


def _arrow(t_ns, ns, ident, start, vector, rgba, frame_id=WORLD_FRAME) -> Marker:
    m = Marker()
    m.header.stamp = ns_to_stamp(t_ns)
    m.header.frame_id = frame_id
    m.ns, m.id, m.type, m.action = ns, int(ident), Marker.ARROW, Marker.ADD
    m.pose.orientation.w = 1.0
    tail = vector3(start)
    head = vector3(np.asarray(start, dtype=float) + np.asarray(vector, dtype=float))
    m.points = [tail, head]
    m.scale.x, m.scale.y, m.scale.z = 0.05, 0.1, 0.15     # shaft, head diameters, head length
    m.color.r, m.color.g, m.color.b, m.color.a = (float(c) for c in rgba)
    return m


def vehicle_markers(t_ns, r, v, v_check, target, radius, frame_id=WORLD_FRAME) -> MarkerArray:
    """
    Build the vehicle's visualisation markers, in ``frame_id``.

    A sphere of radius rho_A at r (ns ``vehicle``), arrows for v (``velocity``) and vcheck
    (``target_velocity``), 1 m per m/s from r, and the target as a small sphere (``target``).
    """
    body = sphere_marker(t_ns, 'vehicle', 0, r, radius, ns='vehicle', rgba=(0.2, 0.5, 0.9, 0.8),
                         frame_id=frame_id)
    goal = sphere_marker(t_ns, 'target', 0, target, 0.15, ns='target', rgba=(0.1, 0.8, 0.2, 0.9),
                         frame_id=frame_id)
    return MarkerArray(markers=[
        body,
        _arrow(t_ns, 'velocity', 0, r, v, (0.1, 0.1, 0.9, 1.0), frame_id),
        _arrow(t_ns, 'target_velocity', 0, r, v_check, (0.9, 0.6, 0.0, 1.0), frame_id),
        goal])
