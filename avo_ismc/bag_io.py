"""
Read an avo_ismc run back from its rosbag2 MCAP bag into aligned numpy time series.

No rclpy: messages are decoded with ``mcap_ros2`` from the schemas stored in the file. Rows are
aligned on the ``odom`` stamps, by sample and hold: row k holds the latest message of each topic
stamped at or before t_k (in lockstep, the one stamped t_k), and NaN before the first one.
"""

from dataclasses import dataclass
import glob
import os
from typing import List

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import yaml


def stamp_ns(stamp) -> int:
    """Convert a decoded builtin_interfaces/Time to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _vec(v):
    return (v.x, v.y, v.z)


@dataclass
class RecordedRun:
    """
    Time series of a recorded run, one row per ``odom`` message (t_0 .. t_K).

    ``t`` [s], ``r`` [m], ``v``, ``v_bar`` (cmd_vel), ``v_check`` (target_vel) [m/s],
    ``v_bar_dot`` (cmd_accel) [m/s^2], ``u`` (wrench force) and ``d`` (disturbance) [N];
    ``obstacle_position`` and ``obstacle_velocity`` (K+1, M, 3) in the order of ``obstacle_ids``;
    ``obstacle_radius`` (M,) from the markers; ``admissible`` (K+1,) 1.0/0.0 per guidance
    decision (NaN without one); ``info``: the guidance's method, v_max_mps and
    vehicle_radius_m, and the target position from the vehicle markers; ``counts``: messages
    per topic.
    """

    t_ns: np.ndarray
    t: np.ndarray
    r: np.ndarray
    v: np.ndarray
    v_bar: np.ndarray
    v_bar_dot: np.ndarray
    v_check: np.ndarray
    u: np.ndarray
    d: np.ndarray
    obstacle_ids: List[str]
    obstacle_radius: np.ndarray
    obstacle_position: np.ndarray
    obstacle_velocity: np.ndarray
    admissible: np.ndarray
    info: dict
    counts: dict
    metadata: dict


def mcap_files(bag_dir):
    """Return the .mcap files of a bag directory (from metadata.yaml when present)."""
    meta = os.path.join(bag_dir, 'metadata.yaml')
    if os.path.isfile(meta):
        with open(meta, encoding='utf-8') as f:
            info = yaml.safe_load(f)['rosbag2_bagfile_information']
        return [os.path.join(bag_dir, p) for p in info['relative_file_paths']], info
    return sorted(glob.glob(os.path.join(bag_dir, '*.mcap'))), {}


def iter_messages(bag_dir):
    """Yield ``(topic, log_time_ns, decoded message)`` of every message, in log-time order."""
    files, _ = mcap_files(bag_dir)
    for path in files:
        with open(path, 'rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _schema, channel, message, decoded in reader.iter_decoded_messages(
                    log_time_order=True):
                yield channel.topic, message.log_time, decoded


def read_run(bag_dir) -> RecordedRun:
    """Load a run's bag into a :class:`RecordedRun`."""
    odom, per_step = {}, {k: {} for k in ('cmd_vel', 'cmd_accel', 'target_vel', 'wrench',
                                          'disturbance')}
    obstacles, markers, status = {}, {}, {}
    info = {}
    counts = {}
    for topic, _log_ns, msg in iter_messages(bag_dir):
        counts[topic] = counts.get(topic, 0) + 1
        if topic == 'odom' or topic.endswith('/odom') and not topic.endswith('obstacles/odom'):
            p = msg.pose.pose.position
            odom[stamp_ns(msg.header.stamp)] = ((p.x, p.y, p.z), _vec(msg.twist.twist.linear))
        elif topic.endswith('obstacles/states'):
            stamp = stamp_ns(msg.header.stamp)
            obstacles[stamp] = {name: ((tf.translation.x, tf.translation.y, tf.translation.z),
                                       _vec(tw.linear))
                                for name, tf, tw in zip(msg.joint_names, msg.transforms,
                                                        msg.twist)}
        elif topic.endswith('obstacles/odom'):
            p = msg.pose.pose.position
            obstacles.setdefault(stamp_ns(msg.header.stamp), {})[msg.child_frame_id] = (
                (p.x, p.y, p.z), _vec(msg.twist.twist.linear))
        elif topic.endswith('guidance/status'):
            values = {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}
            status[stamp_ns(msg.header.stamp)] = (values.get('admissible') == 'true',)
            if not info and values:
                info = dict(method=values.get('method'),
                            v_max_mps=float(values.get('v_max_mps', 'nan')),
                            vehicle_radius_m=float(values.get('vehicle_radius_m', 'nan')))
        elif topic.endswith('vehicle/markers'):
            goal = [m for m in msg.markers if m.ns == 'target']
            if goal:
                p = goal[0].pose.position
                info['target_position_m'] = (p.x, p.y, p.z)
        elif topic.endswith('obstacles/markers'):
            if msg.markers:
                markers[stamp_ns(msg.markers[0].header.stamp)] = [
                    (m.text, 0.5 * m.scale.x) for m in msg.markers
                    if m.action == 0 and m.type == 2]      # added spheres, not DELETEALL
        else:
            key = topic.rsplit('/', 1)[-1]
            if key in per_step:
                stamp = stamp_ns(msg.header.stamp)
                if key in ('cmd_vel', 'target_vel'):
                    per_step[key][stamp] = _vec(msg.twist.linear)
                elif key == 'cmd_accel':
                    per_step[key][stamp] = _vec(msg.accel.linear)
                else:
                    per_step[key][stamp] = _vec(msg.wrench.force)
    t_ns = np.array(sorted(odom), dtype=np.int64)
    first_markers = markers[min(markers)] if markers else []
    ids = [i for i, _ in first_markers]
    radius = np.array([r for _, r in first_markers], dtype=float)

    def rows(table, width=3):
        # sample and hold: row k gets the latest message stamped at or before t_k
        out = np.full((len(t_ns), width), np.nan)
        if table:
            stamps = np.array(sorted(table), dtype=np.int64)
            values = np.array([table[s] for s in stamps], dtype=float)
            idx = np.searchsorted(stamps, t_ns, side='right') - 1
            out[idx >= 0] = values[idx[idx >= 0]]
        return out

    pos = np.full((len(t_ns), len(ids), 3), np.nan)
    vel = np.full_like(pos, np.nan)
    for j, ident in enumerate(ids):
        pos[:, j] = rows({s: st[ident][0] for s, st in obstacles.items() if ident in st})
        vel[:, j] = rows({s: st[ident][1] for s, st in obstacles.items() if ident in st})
    _, meta = mcap_files(bag_dir)
    return RecordedRun(
        t_ns=t_ns, t=t_ns / 1e9,
        r=np.array([odom[s][0] for s in t_ns], dtype=float).reshape(-1, 3),
        v=np.array([odom[s][1] for s in t_ns], dtype=float).reshape(-1, 3),
        v_bar=rows(per_step['cmd_vel']), v_bar_dot=rows(per_step['cmd_accel']),
        v_check=rows(per_step['target_vel']), u=rows(per_step['wrench']),
        d=rows(per_step['disturbance']), obstacle_ids=ids, obstacle_radius=radius,
        obstacle_position=pos, obstacle_velocity=vel,
        admissible=rows({s: (1.0 if a else 0.0,) for s, (a,) in status.items()}, 1)[:, 0],
        info=info, counts=counts, metadata=meta)
