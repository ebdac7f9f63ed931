"""
Read an avo_ismc run back from its rosbag2 MCAP bag into aligned numpy time series.

No rclpy: messages are decoded with ``mcap_ros2`` from the schemas stored in the file. What
describes the run (the scenario, with the target, v_max, rho_A and the obstacles' radii; the
method; the nodes' parameters) comes from the bag's run metadata record
(:data:`avo_ismc.recording.RUN_METADATA`), never from visualisation topics. Rows are aligned on
the ``odom`` stamps, by sample and hold: row k holds the latest message of each topic stamped at
or before t_k (in lockstep, the one stamped t_k), and NaN before the first one.
"""

from dataclasses import dataclass
import glob
import os
from typing import List

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import yaml

from avo_ismc.core.scenario import Scenario, scenario_from_dict
from avo_ismc.recording import recover_metadata, RUN_METADATA
from avo_ismc.ros.interface import TOPICS


class BagError(ValueError):
    """A bag that cannot be read as an avo_ismc run; the message says why."""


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
    ``obstacle_position`` and ``obstacle_velocity`` (K+1, M, 3) in the order of ``obstacle_ids``
    (the scenario's); ``obstacle_radius`` (M,); ``admissible`` (K+1,) 1.0/0.0 per guidance
    decision (NaN without one); ``info``: method, v_max_mps, vehicle_radius_m and
    target_position_m of the run; ``scenario``: the run's scenario; ``run``: the whole run
    metadata record; ``counts``: messages per topic; ``metadata``: rosbag2's metadata.yaml.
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
    scenario: Scenario
    run: dict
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


def read_run_metadata(bag_dir) -> dict:
    """Return the run metadata record of a bag (raises :class:`BagError` without one)."""
    files, _ = mcap_files(bag_dir)
    for path in files:
        try:
            with open(path, 'rb') as f:
                for record in make_reader(f).iter_metadata():
                    if record.name == RUN_METADATA:
                        return dict(record.metadata)
        except Exception:       # noqa: S110 (no summary: a killed recorder; read it as a stream)
            pass
        found = recover_metadata(path).get(RUN_METADATA)
        if found is not None:
            return found
    raise BagError(f'{bag_dir}: no {RUN_METADATA!r} metadata record: not a bag recorded by '
                   'the avo_ismc orchestrator')


def topic_keys(names):
    """Map recorded topic names (namespaced or not) to the keys of the interface table."""
    by_length = sorted(TOPICS, key=lambda t: -len(t.name))
    out = {}
    for name in names:
        for t in by_length:
            if name == t.name or name.endswith('/' + t.name.lstrip('/')):
                out[name] = t.key
                break
    return out


class _Series:
    """What read_run collects, per topic key (the dispatch table of :func:`read_run`)."""

    VECTORS = {'cmd_vel': lambda m: _vec(m.twist.linear),
               'target_vel': lambda m: _vec(m.twist.linear),
               'cmd_accel': lambda m: _vec(m.accel.linear),
               'wrench': lambda m: _vec(m.wrench.force),
               'disturbance': lambda m: _vec(m.wrench.force)}

    def __init__(self):
        self.odom, self.obstacles, self.status = {}, {}, {}
        self.vectors = {k: {} for k in self.VECTORS}

    def take(self, key, msg):
        if key in self.VECTORS:
            self.vectors[key][stamp_ns(msg.header.stamp)] = self.VECTORS[key](msg)
        elif key == 'odom':
            p = msg.pose.pose.position
            self.odom[stamp_ns(msg.header.stamp)] = ((p.x, p.y, p.z),
                                                     _vec(msg.twist.twist.linear))
        elif key == 'obstacle_states':
            self.obstacles[stamp_ns(msg.header.stamp)] = {
                name: (_vec(tf.translation), _vec(tw.linear))
                for name, tf, tw in zip(msg.joint_names, msg.transforms, msg.twist)}
        elif key == 'obstacle_odom':
            p = msg.pose.pose.position
            self.obstacles.setdefault(stamp_ns(msg.header.stamp), {})[msg.child_frame_id] = (
                (p.x, p.y, p.z), _vec(msg.twist.twist.linear))
        elif key == 'guidance_status':
            values = {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}
            self.status[stamp_ns(msg.header.stamp)] = (values.get('admissible') == 'true',)


def _rows(t_ns, table, width=3):
    """Sample and hold: row k gets the latest value stamped at or before t_k."""
    out = np.full((len(t_ns), width), np.nan)
    if table:
        stamps = np.array(sorted(table), dtype=np.int64)
        values = np.array([table[s] for s in stamps], dtype=float).reshape(len(stamps), width)
        idx = np.searchsorted(stamps, t_ns, side='right') - 1
        out[idx >= 0] = values[idx[idx >= 0]]
    return out


def read_run(bag_dir) -> RecordedRun:
    """Load a run's bag into a :class:`RecordedRun`."""
    run = read_run_metadata(bag_dir)
    try:
        scenario = scenario_from_dict(yaml.safe_load(run['scenario']), source=f'{bag_dir} '
                                      'run metadata')
    except (KeyError, yaml.YAMLError) as exc:
        raise BagError(f'{bag_dir}: the run metadata has no readable scenario: {exc}') from None
    series, counts, keys = _Series(), {}, {}
    for topic, _log_ns, msg in iter_messages(bag_dir):
        counts[topic] = counts.get(topic, 0) + 1
        if topic not in keys:
            keys.update(topic_keys([topic]))
        if topic in keys:
            series.take(keys[topic], msg)
    t_ns = np.array(sorted(series.odom), dtype=np.int64)
    ids = [o.id for o in scenario.obstacles]
    pos = np.full((len(t_ns), len(ids), 3), np.nan)
    vel = np.full_like(pos, np.nan)
    for j, ident in enumerate(ids):
        pos[:, j] = _rows(t_ns, {s: st[ident][0] for s, st in series.obstacles.items()
                                 if ident in st})
        vel[:, j] = _rows(t_ns, {s: st[ident][1] for s, st in series.obstacles.items()
                                 if ident in st})
    _, meta = mcap_files(bag_dir)
    p = scenario.params
    info = dict(method=run.get('method'), v_max_mps=p.guidance.v_max_mps,
                vehicle_radius_m=p.vehicle.radius_m, target_position_m=scenario.target_position_m)
    vectors = series.vectors
    return RecordedRun(
        t_ns=t_ns, t=t_ns / 1e9,
        r=np.array([series.odom[s][0] for s in t_ns], dtype=float).reshape(-1, 3),
        v=np.array([series.odom[s][1] for s in t_ns], dtype=float).reshape(-1, 3),
        v_bar=_rows(t_ns, vectors['cmd_vel']), v_bar_dot=_rows(t_ns, vectors['cmd_accel']),
        v_check=_rows(t_ns, vectors['target_vel']), u=_rows(t_ns, vectors['wrench']),
        d=_rows(t_ns, vectors['disturbance']), obstacle_ids=ids,
        obstacle_radius=np.array([o.radius_m for o in scenario.obstacles], dtype=float),
        obstacle_position=pos, obstacle_velocity=vel,
        admissible=_rows(t_ns, {s: (1.0 if a else 0.0,) for s, (a,) in series.status.items()},
                         1)[:, 0],
        info=info, scenario=scenario, run=run, counts=counts, metadata=meta)
