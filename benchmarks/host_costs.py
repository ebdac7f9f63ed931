"""
What a wake-up, a timer, a message taken and a message published cost on this host.

Usage (from the repository, in the workspace environment)::

    bash scripts/env.sh python benchmarks/host_costs.py [--quick] [--profile vehicle|default]

These are the floor under every realtime figure of the nodes: a vehicle process of a fleet
takes n - 1 ``peer_state`` messages, the obstacle cloud and its own loop's messages, and runs
three timers, in each 10 ms step. Each measurement is CPU time (``time.process_time`` of the
process that pays it, every thread included), on an isolated ROS domain on localhost, with
the executor the nodes use (rclpy's events executor):

* ``sleep_wake_us``: a bare ``time.sleep(0.01)``, per wake-up (no ROS);
* ``thread_wake_us``: a condition variable notified from another thread every 10 ms, per
  wake-up, both threads counted (no ROS);
* ``timers_pct``: an executor spinning 0, 1 and 3 timers at 100 Hz, in % of a core;
* ``take_us``: per message taken by one process from k publishers (other processes, one topic
  each, 100 Hz, PointCloud2 of 160 bytes like ``peer_state``), k = 1, 3, 7;
* ``publish_us``: per ``publish`` of that message to k readers in other processes (the
  publisher's CPU with the same loop idle subtracted), k = 0, 1, 3, 7.

``--profile vehicle`` (the default) uses ``config/fastdds_vehicle.xml``, the host layout's
transport (UDPv4 only); ``default``, Fast DDS's own (shared memory and UDPv4). The last line is
one JSON object of the figures.
"""

import argparse
import json
import os
import subprocess
import sys
import threading
import time

REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
sys.path.insert(0, REPO)
PROFILE = os.path.join(REPO, 'config', 'fastdds_vehicle.xml')
PERIOD_S = 0.01
PAYLOAD_BYTES = 160
MATCH_TIMEOUT_S = 30.0  # how long a publisher waits for its reader (a loaded host starts late)
SETTLE_S = 0.5          # and then for the reader's side of the match


def sleep_wake_us(n):
    """Return the CPU of one ``time.sleep(PERIOD_S)`` wake-up [us]."""
    t = time.process_time()
    for _ in range(n):
        time.sleep(PERIOD_S)
    return (time.process_time() - t) / n * 1e6


def thread_wake_us(n):
    """Return the CPU of one cross-thread condition-variable wake-up, both threads [us]."""
    cv, count = threading.Condition(), [0]

    def waker():
        for _ in range(n):
            time.sleep(PERIOD_S)
            with cv:
                count[0] += 1
                cv.notify()
    thread = threading.Thread(target=waker)
    t = time.process_time()
    thread.start()
    seen = 0
    while seen < n:
        with cv:
            while count[0] == seen:
                cv.wait()
            seen = count[0]
    thread.join()
    sleep_part = sleep_wake_us(max(10, n // 10))    # the waker's own sleeps are not the wake
    return (time.process_time() - t) / n * 1e6 - sleep_part


def _message():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import PointCloud2
    msg = PointCloud2()
    msg.data = bytes(PAYLOAD_BYTES)
    return serialize_message(msg)


def _qos(reliable):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1 if not reliable else 10, reliability=ReliabilityPolicy.RELIABLE
                      if reliable else ReliabilityPolicy.BEST_EFFORT)


def _spin(executor, seconds):
    from avo_ismc.ros.nodes.common import spin_for
    spin_for(executor, seconds)


def timers_pct(k, seconds):
    """Return the CPU of an executor with ``k`` timers at 100 Hz, in % of a core."""
    import rclpy
    from avo_ismc.ros.nodes.common import make_executor
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('timers', context=context)
    for _ in range(k):
        time.sleep(PERIOD_S / 3)        # three phases, as nodes created one after another
        node.create_timer(PERIOD_S, lambda: None)
    executor = make_executor(context)
    executor.add_node(node)
    _spin(executor, 0.5)
    t = time.process_time()
    _spin(executor, seconds)
    pct = (time.process_time() - t) / seconds * 100.0
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)
    return pct


def publisher_role(topic, n):
    """Publish ``n`` messages on ``topic`` at 100 Hz after the discovery wait (a child)."""
    import rclpy
    from sensor_msgs.msg import PointCloud2
    rclpy.init()
    node = rclpy.create_node(f'pub_{os.getpid()}')
    pub = node.create_publisher(PointCloud2, topic, _qos(True))
    raw = _message()
    # the taker's process may start late on a loaded host: wait until it is matched
    deadline = time.monotonic() + MATCH_TIMEOUT_S
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(SETTLE_S)
    t = time.monotonic()
    for _ in range(n):
        pub.publish(raw)
        t += PERIOD_S
        time.sleep(max(0.0, t - time.monotonic()))
    time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown()


def subscriber_role(topic, seconds):
    """Take ``topic`` for ``seconds`` (a child: a reader for the publish measurement)."""
    import rclpy
    from sensor_msgs.msg import PointCloud2
    from avo_ismc.ros.nodes.common import make_executor
    rclpy.init()
    node = rclpy.create_node(f'sub_{os.getpid()}')
    node.create_subscription(PointCloud2, topic, lambda m: None, _qos(False), raw=True)
    executor = make_executor()
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        _spin(executor, 0.5)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()


def _child(*args):
    return subprocess.Popen([sys.executable, os.path.abspath(__file__), '--role', *args])


def take_us(k, n):
    """Return the CPU per message taken from ``k`` publisher processes at 100 Hz [us]."""
    import rclpy
    from sensor_msgs.msg import PointCloud2
    from avo_ismc.ros.nodes.common import make_executor
    children = [_child('publisher', f'/costs_take_{i}', str(n)) for i in range(k)]
    rclpy.init()
    node = rclpy.create_node('taker')
    state = {'count': 0, 'from': None, 'to': None}
    skip, window = n // 4 * k, n // 2 * k    # a quarter to settle, then half of the messages

    def on_message(_msg):
        state['count'] += 1
        if state['count'] == skip:
            state['from'] = time.process_time()
        elif state['count'] == skip + window:
            state['to'] = time.process_time()
    for i in range(k):
        node.create_subscription(PointCloud2, f'/costs_take_{i}', on_message, _qos(False),
                                 raw=True)
    executor = make_executor()
    executor.add_node(node)
    deadline = time.monotonic() + MATCH_TIMEOUT_S + SETTLE_S + n * PERIOD_S + 10.0
    while state['to'] is None and time.monotonic() < deadline:
        _spin(executor, 0.5)
    for child in children:
        child.wait()
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    if state['to'] is None:
        raise RuntimeError(f'take_us({k}): {state["count"]} of {skip + window} messages came')
    return (state['to'] - state['from']) / window * 1e6


def publish_us(k, n):
    """Return the publisher's CPU per publish to ``k`` reader processes, idle subtracted [us]."""
    import rclpy
    from sensor_msgs.msg import PointCloud2
    from avo_ismc.ros.nodes.common import make_executor
    seconds = MATCH_TIMEOUT_S + 2 * n * PERIOD_S + 5.0
    children = [_child('subscriber', '/costs_publish', str(seconds)) for _ in range(k)]
    rclpy.init()
    node = rclpy.create_node('publisher')
    pub = node.create_publisher(PointCloud2, '/costs_publish', _qos(True))
    executor = make_executor()
    executor.add_node(node)
    deadline = time.monotonic() + MATCH_TIMEOUT_S
    while pub.get_subscription_count() < k and time.monotonic() < deadline:
        _spin(executor, 0.1)
    _spin(executor, SETTLE_S)
    raw = _message()

    def loop(send):
        t0, t = time.process_time(), time.monotonic()
        for _ in range(n):
            if send:
                pub.publish(raw)
            t += PERIOD_S
            time.sleep(max(0.0, t - time.monotonic()))
        return time.process_time() - t0
    busy = loop(True)
    idle = loop(False)
    for child in children:      # readers only: they end when told
        child.terminate()
        child.wait(timeout=30)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    return (busy - idle) / n * 1e6


def main(argv=None):
    """Run the measurements; print them, and the JSON object last."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true',
                        help='fewer samples, and k = 3 only for take (a smoke run)')
    parser.add_argument('--profile', choices=('vehicle', 'default'), default='vehicle',
                        help='the Fast DDS transport: the host layout\'s, or Fast DDS\'s own')
    parser.add_argument('--role', nargs='+', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role:
        role, topic, value = args.role
        if role == 'publisher':
            publisher_role(topic, int(value))
        else:
            subscriber_role(topic, float(value))
        return 0
    from avo_ismc.ros.orchestration.supervisor import acquire_domain_id
    domain, _lock = acquire_domain_id()
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    for key in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        if args.profile == 'vehicle':
            os.environ[key] = PROFILE
        else:
            os.environ.pop(key, None)
    n = 60 if args.quick else 400
    figures = {'profile': args.profile, 'ros_domain_id': domain,
               'sleep_wake_us': sleep_wake_us(n), 'thread_wake_us': thread_wake_us(n)}
    print(f'sleep(10 ms) wake-up: {figures["sleep_wake_us"]:.1f} us of CPU; cross-thread '
          f'wake-up: {figures["thread_wake_us"]:.1f} us', flush=True)
    seconds = 0.5 if args.quick else 4.0
    for k in (0, 1, 3):
        figures[f'timers_pct_{k}'] = timers_pct(k, seconds)
        print(f'{k} timers at 100 Hz: {figures[f"timers_pct_{k}"]:.2f} % of a core', flush=True)
    for k in ((3,) if args.quick else (1, 3, 7)):
        figures[f'take_us_{k}'] = take_us(k, n)
        print(f'take from {k} publishers at 100 Hz: {figures[f"take_us_{k}"]:.1f} us of CPU a '
              'message', flush=True)
    for k in ((0, 3) if args.quick else (0, 1, 3, 7)):
        figures[f'publish_us_{k}'] = publish_us(k, n)
        print(f'publish to {k} readers: {figures[f"publish_us_{k}"]:.1f} us of CPU a message',
              flush=True)
    print(json.dumps(figures))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
