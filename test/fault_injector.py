"""
Publish bad messages into a running lockstep run, from a separate process (issue: robustness).

Usage: python fault_injector.py SECONDS [VEHICLE]; the domain comes from the environment. With
VEHICLE (a fleet's vehicle id) the vehicle's own topics are ``/<VEHICLE>/odom`` ..., and the
shared ones (the obstacles, ``/clock``, ``recorder/progress``) stay in the root namespace.
Waits until the run is past t = 2 s (so that every input stream has accepted stamps), then
publishes each fault of ``faults()`` once, stays until every reader has acknowledged every
message (reliable QoS), and prints one JSON object: ``{topic: {kind: count}}`` of what it sent.

The stamps of the faults never equal a step's stamp (they are offset by 1 ns), so the recorder's
per-step bookkeeping is not disturbed; the recorder still records them, as it records everything
on the wire.
"""

import json
import math
import sys
import time

import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from avo_ismc.bag.reader import stamp_ns
from avo_ismc.core.scenario import load_scenario
from geometry_msgs.msg import AccelStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2, PointField
import messages

QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                 depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL)
NAN, INF = math.nan, math.inf
# topic -> (type, subscribers to wait for, the recorder included where it records the topic)
TOPICS = {'odom': (Odometry, 4), 'obstacles/cloud': (PointCloud2, 2),
          'cmd_vel': (TwistStamped, 2),
          'cmd_accel': (AccelStamped, 2), 'wrench': (WrenchStamped, 2), '/clock': (Clock, 3),
          'recorder/progress': (Clock, 1)}


def faults(now_ns):
    """(topic, kind, message) of every fault, built around the run's current time."""
    past = 1                                   # older than anything accepted; not a step
    later = now_ns + 5_000_000_000 + 1         # in the future; not a step
    field = load_scenario().obstacle_field()
    radius = field.radius
    pos, vel = field.state(now_ns / 1e9)
    out = []

    def odom(r=(0.0, 0.0, 5.0), v=(0.0, 0.0, 0.0), t=past):
        return messages.odometry(t, r, v)

    out += [('odom', 'non-finite', odom(r=(NAN, 0, 5))),
            ('odom', 'non-finite', odom(v=(0, INF, 0)))]
    m = odom()
    m.pose.pose.orientation.z = NAN
    out.append(('odom', 'non-finite', m))
    m = odom()
    m.twist.covariance = np.full(36, NAN)
    out.append(('odom', 'non-finite', m))
    out += [('odom', 'absurd magnitude', odom(r=(2e6, 0, 0))),
            ('odom', 'absurd magnitude', odom(v=(0, 0, -5e3))),
            ('odom', 'out of order', odom(r=(0.0, 0.0, 5.0), t=past))]

    def cloud(p=pos, v=vel, r=radius, cloud_ids=None, t=past):
        cloud_ids = np.arange(len(p)) if cloud_ids is None else cloud_ids
        return messages.obstacle_cloud(t, cloud_ids, p, v, r)

    bad = pos.copy()
    bad[3, 1] = NAN
    out.append(('obstacles/cloud', 'non-finite', cloud(p=bad)))
    bad = vel.copy()
    bad[0, 2] = -INF
    out.append(('obstacles/cloud', 'non-finite', cloud(v=bad)))
    bad = pos.copy()
    bad[7] = (0.0, 5e6, 0.0)
    out.append(('obstacles/cloud', 'absurd magnitude', cloud(p=bad)))
    bad = vel.copy()
    bad[1] = (2e3, 0.0, 0.0)
    out.append(('obstacles/cloud', 'absurd magnitude', cloud(v=bad)))
    for value in (0.0, -0.5, NAN):
        r = radius.copy()
        r[2] = value
        out.append(('obstacles/cloud', 'bad radius', cloud(r=r)))
    duplicate = np.arange(len(pos))
    duplicate[5] = 4
    out.append(('obstacles/cloud', 'malformed', cloud(cloud_ids=duplicate, t=later)))
    out.append(('obstacles/cloud', 'out of order', cloud(t=past)))
    m = cloud()
    m.fields = [f for f in m.fields if f.name != 'radius']                # a field missing
    out.append(('obstacles/cloud', 'malformed', m))
    m = cloud()
    m.fields = [PointField(name=f.name, offset=f.offset, count=f.count,
                           datatype=(PointField.INT16 if f.name == 'x' else f.datatype))
                for f in m.fields]                                         # a wrong type
    out.append(('obstacles/cloud', 'malformed', m))
    m = cloud()
    m.point_step += 4                                                      # a wrong step
    out.append(('obstacles/cloud', 'malformed', m))
    m = cloud()
    m.data = bytes(m.data)[:-60]                                           # data too short
    out.append(('obstacles/cloud', 'malformed', m))
    n = 10_001
    out.append(('obstacles/cloud', 'oversized',
                messages.obstacle_cloud(past, np.arange(n), np.zeros((n, 3)),
                                        np.zeros((n, 3)), np.full(n, 0.5))))

    for topic, make, limit in (('cmd_vel', messages.twist_stamped, 2e3),
                               ('cmd_accel', messages.accel_stamped, 2e4),
                               ('wrench', messages.wrench_stamped, 2e6)):
        out += [(topic, 'non-finite', make(past, (NAN, 0.0, 0.0))),
                (topic, 'non-finite', make(past, (0.0, 0.0, -INF))),
                (topic, 'absurd magnitude', make(past, (0.0, limit, 0.0))),
                (topic, 'out of order', make(past, (0.0, 0.0, 0.0)))]
    clock = Clock()
    clock.clock.sec, clock.clock.nanosec = 0, 1
    out.append(('/clock', 'out of order', clock))
    bad_time = Clock()
    bad_time.clock.sec, bad_time.clock.nanosec = 3, 1_500_000_001
    out += [('/clock', 'malformed', bad_time), ('recorder/progress', 'malformed', bad_time)]
    return out


#: the topics of one vehicle; the rest are shared by a fleet's vehicles
VEHICLE_TOPICS = ('odom', 'cmd_vel', 'cmd_accel', 'wrench')


def full_name(topic, vehicle=None):
    """Return the name the faults of ``topic`` go to: in ``/<vehicle>`` for its own topics."""
    if vehicle is not None and topic in VEHICLE_TOPICS:
        return f'/{vehicle}/{topic}'
    return topic if topic.startswith('/') or vehicle is None else '/' + topic


def main():
    seconds = float(sys.argv[1])
    vehicle = sys.argv[2] if len(sys.argv) > 2 else None
    rclpy.init()
    node = Node('fault_injector')
    latest = [0]
    node.create_subscription(Odometry, full_name('odom', vehicle), lambda m: latest.__setitem__(
        0, max(latest[0], stamp_ns(m.header.stamp))), 10)
    pubs = {t: node.create_publisher(cls, full_name(t, vehicle), QOS)
            for t, (cls, _) in TOPICS.items()}
    end = time.monotonic() + seconds

    def spin_until(cond):
        while not cond() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.02)
        return cond()

    ok = spin_until(lambda: latest[0] >= 2_000_000_000 and all(
        pubs[t].get_subscription_count() >= n for t, (_, n) in TOPICS.items()))
    if not ok:
        print(json.dumps({'error': 'the run did not get under way'}), flush=True)
        return 1
    # a writer sees a reader matched before that reader has matched the writer; give discovery
    # a second on both sides, then publish at a moderate pace
    settle = time.monotonic() + 1.0
    while time.monotonic() < settle:
        rclpy.spin_once(node, timeout_sec=0.05)
    sent = {}
    for topic, kind, msg in faults(latest[0]):
        pubs[topic].publish(msg)
        sent.setdefault(topic, {}).setdefault(kind, 0)
        sent[topic][kind] += 1
        pause = time.monotonic() + 0.01
        while time.monotonic() < pause:
            rclpy.spin_once(node, timeout_sec=0.005)
    # stay until every reliable reader has acknowledged, or give up after 10 s
    linger = time.monotonic() + 10.0
    while time.monotonic() < linger and not all(
            p.wait_for_all_acked(Duration(seconds=0.1)) for p in pubs.values()):
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(sent), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
