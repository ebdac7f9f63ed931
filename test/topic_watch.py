"""
Print what a few topics carry, one JSON line per message, with the system's monotonic time.

Usage: python topic_watch.py SECONDS [--start] [--until-finished]. Topics: ``cmd_vel`` and
``odom`` (the norm of the linear velocity), ``guidance/status`` and ``controller/status`` (the
message and values).
The times are ``time.monotonic()``, which is the same clock in every process, so a test can line
them up with the moments it stopped a node.

Its subscriptions are a foreign client's: rclpy's QoS defaults (reliable, volatile), never the
package's profiles. With ``--start`` (a lockstep stepper with ``autostart: false``) it waits
until every topic it watches has a publisher, and a second more for the publishers to match it,
then starts step 0 through the stepper's ``~/start`` service, so that nothing is published
before it listens. It prints
``{"started": true}`` then, or exits 1 if that does not happen within 60 s.

With ``--until-finished`` it ends once the stepper has said on ``plant/status`` that the run is
finished and nothing more came for a second (the last decisions are in), or at ``SECONDS``.
"""

import json
import math
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry


def main():
    seconds = float(sys.argv[1])
    rclpy.init()
    node = Node('topic_watch')

    finished, last = [False], [time.monotonic()]

    def emit(topic, **fields):
        last[0] = time.monotonic()
        print(json.dumps(dict(t=last[0], topic=topic, **fields)), flush=True)

    def speed(v):
        return math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)

    # a foreign client's QoS: rclpy's defaults (reliable, volatile), deep enough for a
    # lockstep run's bursts; not the package's own profiles
    qos = QoSProfile(depth=1000)
    node.create_subscription(TwistStamped, 'cmd_vel',
                             lambda m: emit('cmd_vel', speed=speed(m.twist.linear)), qos)
    node.create_subscription(Odometry, 'odom',
                             lambda m: emit('odom', speed=speed(m.twist.twist.linear)),
                             qos)
    for topic in ('guidance/status', 'controller/status'):
        node.create_subscription(
            DiagnosticArray, topic,
            lambda m, topic=topic: emit(topic, message=m.status[0].message,
                                        values={kv.key: kv.value for kv in m.status[0].values}),
            qos)
    if '--until-finished' in sys.argv[2:]:
        def on_plant(m):
            finished[0] = finished[0] or any(kv.key == 'finished' and kv.value == 'true'
                                             for kv in m.status[0].values)
        node.create_subscription(DiagnosticArray, 'plant/status', on_plant, qos)
    if '--start' in sys.argv[2:] and not _start_when_matched(node):
        print(json.dumps({'started': False}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
        return 1
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end and not (finished[0] and time.monotonic() - last[0] > 1.0):
            rclpy.spin_once(node, timeout_sec=0.05)
    except KeyboardInterrupt:       # how the test stops it
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _start_when_matched(node, timeout_s=60.0):
    from std_srvs.srv import Trigger
    deadline = time.monotonic() + timeout_s
    subscriptions = list(node.subscriptions)
    client = node.create_client(Trigger, '/lockstep_stepper/start')
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if all(s.get_publisher_count() > 0 for s in subscriptions) and client.service_is_ready():
            # a reader sees a writer before that writer has matched the reader, and a volatile
            # reader gets nothing sent before the match: a second for both sides
            settle = time.monotonic() + 1.0
            while time.monotonic() < settle:
                rclpy.spin_once(node, timeout_sec=0.05)
            future = client.call_async(Trigger.Request())
            while not future.done() and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
            ok = future.done() and future.result().success
            print(json.dumps({'started': bool(ok)}), flush=True)
            return ok
    return False


if __name__ == '__main__':
    sys.exit(main())
