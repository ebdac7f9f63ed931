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


class _Ros:
    """
    A context, a node and (from its first :meth:`spin`) the nodes' executor; torn down on exit.

    The executor is made on the first spin, once the node's entities exist.
    """

    def __init__(self, name):
        import rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = None

    def spin(self, seconds):
        """Run the node's callbacks for ``seconds``."""
        from avo_ismc.ros.nodes.common import make_executor, spin_for
        if self.executor is None:
            self.executor = make_executor(self.context)
            self.executor.add_node(self.node)
        spin_for(self.executor, seconds)

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        import rclpy
        if self.executor is not None:
            self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _paced(n, action):
    """Call ``action()`` ``n`` times at 100 Hz (on a monotonic schedule)."""
    t = time.monotonic()
    for _ in range(n):
        action()
        t += PERIOD_S
        time.sleep(max(0.0, t - time.monotonic()))


def _await_readers(pub, k, wait):
    """Call ``wait()`` until ``pub`` has ``k`` readers (at most MATCH_TIMEOUT_S), then settle."""
    deadline = time.monotonic() + MATCH_TIMEOUT_S
    while pub.get_subscription_count() < k and time.monotonic() < deadline:
        wait()
    time.sleep(SETTLE_S)


def timers_pct(k, seconds):
    """Return the CPU of an executor with ``k`` timers at 100 Hz, in % of a core."""
    with _Ros('timers') as ros:
        for _ in range(k):
            time.sleep(PERIOD_S / 3)        # three phases, as nodes created one after another
            ros.node.create_timer(PERIOD_S, lambda: None)
        ros.spin(0.5)
        t = time.process_time()
        ros.spin(seconds)
        return (time.process_time() - t) / seconds * 100.0


def publisher_role(topic, n):
    """Publish ``n`` messages on ``topic`` at 100 Hz once it has a reader (a child)."""
    from sensor_msgs.msg import PointCloud2
    with _Ros(f'pub_{os.getpid()}') as ros:
        pub = ros.node.create_publisher(PointCloud2, topic, _qos(True))
        raw = _message()
        # the taker's process may start late on a loaded host: wait until it is matched
        _await_readers(pub, 1, lambda: time.sleep(0.05))
        _paced(n, lambda: pub.publish(raw))
        time.sleep(1.0)


def subscriber_role(topic, seconds):
    """Take ``topic`` for ``seconds`` (a child: a reader for the publish measurement)."""
    from sensor_msgs.msg import PointCloud2
    with _Ros(f'sub_{os.getpid()}') as ros:
        ros.node.create_subscription(PointCloud2, topic, lambda m: None, _qos(False), raw=True)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ros.spin(0.5)


def _child(*args):
    return subprocess.Popen([sys.executable, os.path.abspath(__file__), '--role', *args])


def take_us(k, n):
    """Return the CPU per message taken from ``k`` publisher processes at 100 Hz [us]."""
    from sensor_msgs.msg import PointCloud2
    children = [_child('publisher', f'/costs_take_{i}', str(n)) for i in range(k)]
    state = {'count': 0, 'from': None, 'to': None}
    skip, window = n // 4 * k, n // 2 * k    # a quarter to settle, then half of the messages

    def on_message(_msg):
        state['count'] += 1
        if state['count'] == skip:
            state['from'] = time.process_time()
        elif state['count'] == skip + window:
            state['to'] = time.process_time()
    with _Ros('taker') as ros:
        for i in range(k):
            ros.node.create_subscription(PointCloud2, f'/costs_take_{i}', on_message,
                                         _qos(False), raw=True)
        deadline = time.monotonic() + MATCH_TIMEOUT_S + SETTLE_S + n * PERIOD_S + 10.0
        while state['to'] is None and time.monotonic() < deadline:
            ros.spin(0.5)
        for child in children:
            child.wait()
    if state['to'] is None:
        raise RuntimeError(f'take_us({k}): {state["count"]} of {skip + window} messages came')
    return (state['to'] - state['from']) / window * 1e6


def publish_us(k, n):
    """Return the publisher's CPU per publish to ``k`` reader processes, idle subtracted [us]."""
    from sensor_msgs.msg import PointCloud2
    seconds = MATCH_TIMEOUT_S + 2 * n * PERIOD_S + 5.0
    children = [_child('subscriber', '/costs_publish', str(seconds)) for _ in range(k)]
    with _Ros('publisher') as ros:
        pub = ros.node.create_publisher(PointCloud2, '/costs_publish', _qos(True))
        _await_readers(pub, k, lambda: ros.spin(0.1))
        raw = _message()

        def cpu_of(action):
            t0 = time.process_time()
            _paced(n, action)
            return time.process_time() - t0
        busy = cpu_of(lambda: pub.publish(raw))
        idle = cpu_of(lambda: None)
        for child in children:      # readers only: they end when told
            child.terminate()
            child.wait(timeout=30)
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
