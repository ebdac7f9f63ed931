"""
Print what a few topics carry, one JSON line per message, with the system's monotonic time.

Usage: python topic_watch.py SECONDS. Topics: ``cmd_vel`` and ``odom`` (the norm of the linear
velocity), ``guidance/status`` and ``controller/status`` (the message and values). The times
are ``time.monotonic()``, which is the same clock in every process, so a test can line them up
with the moments it stopped a node.
"""

import json
import math
import sys
import time

import rclpy
from rclpy.node import Node

from avo_ismc.ros.common import STREAM_QOS
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry


def main():
    seconds = float(sys.argv[1])
    rclpy.init()
    node = Node('topic_watch')

    def emit(topic, **fields):
        print(json.dumps(dict(t=time.monotonic(), topic=topic, **fields)), flush=True)

    def speed(v):
        return math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)

    node.create_subscription(TwistStamped, 'cmd_vel',
                             lambda m: emit('cmd_vel', speed=speed(m.twist.linear)), STREAM_QOS)
    node.create_subscription(Odometry, 'odom',
                             lambda m: emit('odom', speed=speed(m.twist.twist.linear)),
                             STREAM_QOS)
    for topic in ('guidance/status', 'controller/status'):
        node.create_subscription(
            DiagnosticArray, topic,
            lambda m, topic=topic: emit(topic, message=m.status[0].message,
                                        values={kv.key: kv.value for kv in m.status[0].values}),
            STREAM_QOS)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    except KeyboardInterrupt:       # how the test stops it
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
