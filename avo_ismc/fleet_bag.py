"""
Read a run of several vehicles back from its bag: the vehicle is an array axis.

One bag holds the whole run: each vehicle's topics under ``/<id>`` and the shared ones (the
obstacles, ``/clock``, the run's ``/plant/status``) at the root. Rows are the stamps at which
every vehicle has its ``odom`` (in lockstep, every step); each vehicle's commands are aligned
on them by sample and hold, as :func:`avo_ismc.bag_io.read_run` does for one vehicle. No rclpy.
"""

from dataclasses import dataclass
from typing import List

import numpy as np

from avo_ismc.bag_io import (_cloud_rows, _named_rows, _rows, _Series, BagError, iter_messages,
                             mcap_files, read_run_scenario, topic_keys)
from avo_ismc.core.scenario import Scenario


@dataclass
class RecordedFleet:
    """
    Time series of a recorded run of several vehicles, one row per step (t_0 .. t_K).

    ``t`` [s]; ``r``, ``v``, ``v_bar``, ``v_check``, ``u`` (K+1, V, 3) in the order of ``ids``;
    ``admissible`` (K+1, V) 1.0/0.0 per decision (NaN without one); ``obstacle_position``
    (K+1, M, 3); ``radius`` (V,) and ``target`` (V, 3) from the scenario; ``counts`` messages
    per topic; ``run`` the run metadata record.
    """

    ids: List[str]
    t_ns: np.ndarray
    t: np.ndarray
    r: np.ndarray
    v: np.ndarray
    v_bar: np.ndarray
    v_check: np.ndarray
    u: np.ndarray
    admissible: np.ndarray
    obstacle_ids: List[str]
    obstacle_radius: np.ndarray
    obstacle_position: np.ndarray
    radius: np.ndarray
    target: np.ndarray
    scenario: Scenario
    run: dict
    counts: dict
    metadata: dict


def read_fleet_run(bag_dir) -> RecordedFleet:
    """Load the bag of a run of several vehicles into a :class:`RecordedFleet`."""
    run, scenario = read_run_scenario(bag_dir)
    if not scenario.is_fleet:
        raise BagError(f'{bag_dir}: a single-vehicle run; read it with avo_ismc.bag_io.read_run')
    fleet = scenario.fleet()
    ids = [v.id for v in fleet]
    per = {vid: _Series() for vid in ids}
    shared = _Series()
    counts, route = {}, {}
    for topic, _log_ns, msg in iter_messages(bag_dir):
        counts[topic] = counts.get(topic, 0) + 1
        if topic not in route:
            head = topic.split('/')[1] if topic.count('/') >= 2 else ''
            key = topic_keys([topic]).get(topic)
            route[topic] = (per.get(head, shared), key)
        series, key = route[topic]
        if key is not None:
            series.take(key, msg)
    common = set.intersection(*(set(per[vid].odom) for vid in ids)) if ids else set()
    t_ns = np.array(sorted(common), dtype=np.int64)

    def stack(fn):
        return np.stack([fn(per[vid]) for vid in ids], axis=1) if len(t_ns) else \
            np.zeros((0, len(ids), 3))

    obstacle_ids = [o.id for o in scenario.obstacles]
    if shared.clouds:
        pos, _ = _cloud_rows(t_ns, shared.clouds, shared.names, obstacle_ids)
    else:
        pos, _ = _named_rows(t_ns, shared.obstacles, obstacle_ids)
    admissible = np.stack([
        _rows(t_ns, {s: (1.0 if a else 0.0,) for s, (a,) in per[vid].status.items()}, 1)[:, 0]
        for vid in ids], axis=1) if len(t_ns) else np.zeros((0, len(ids)))
    _, meta = mcap_files(bag_dir)
    return RecordedFleet(
        ids=ids, t_ns=t_ns, t=(t_ns - (t_ns[0] if len(t_ns) else 0)) / 1e9,
        r=stack(lambda s: np.array([s.odom[k][0] for k in t_ns], dtype=float)),
        v=stack(lambda s: np.array([s.odom[k][1] for k in t_ns], dtype=float)),
        v_bar=stack(lambda s: _rows(t_ns, s.vectors['cmd_vel'])),
        v_check=stack(lambda s: _rows(t_ns, s.vectors['target_vel'])),
        u=stack(lambda s: _rows(t_ns, s.vectors['wrench'])), admissible=admissible,
        obstacle_ids=obstacle_ids,
        obstacle_radius=np.array([o.radius_m for o in scenario.obstacles], dtype=float),
        obstacle_position=pos.reshape(len(t_ns), len(obstacle_ids), 3),
        radius=np.array([v.radius_m for v in fleet]),
        target=np.array([v.target_position_m for v in fleet], dtype=float),
        scenario=scenario, run=run, counts=counts, metadata=meta)
