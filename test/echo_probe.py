"""
A separate rclpy process that subscribes as ``ros2 topic echo`` does (default QoS).

Usage: python echo_probe.py SECONDS TOPIC:TYPE [TOPIC:TYPE ...]; prints one line per topic,
``<topic> <count> <first stamp ns>``, once every topic has a message or the time is up.
"""

import importlib
import sys
import time

import rclpy
from rclpy.node import Node


def main():
    seconds = float(sys.argv[1])
    specs = [a.split(':') for a in sys.argv[2:]]
    rclpy.init()
    node = Node('echo_probe')
    counts = {t: 0 for t, _ in specs}
    stamps = {}

    def make_cb(topic):
        def cb(msg):
            counts[topic] += 1
            header = getattr(msg, 'header', None)
            if header is not None and topic not in stamps:
                stamps[topic] = header.stamp.sec * 10**9 + header.stamp.nanosec
        return cb

    for topic, type_name in specs:
        pkg, _, name = type_name.split('/')
        cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
        node.create_subscription(cls, topic, make_cb(topic), 10)   # default QoS, depth 10
    end = time.monotonic() + seconds
    while time.monotonic() < end and not all(counts[t] >= 5 for t in counts):
        rclpy.spin_once(node, timeout_sec=0.05)
    for topic in counts:
        print(topic, counts[topic], stamps.get(topic, -1), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
