"""
Lockstep DDS run: real-time factor and step time, against a bare rclpy ping-pong round trip.

Usage (from the repository, in the workspace environment)::

    bash scripts/env.sh python benchmarks/lockstep.py [--method ismc] [--time-limit S]
                                                      [--round-trips 1000]

1. A bare two-process rclpy ping-pong (TwistStamped, the nodes' QoS) on an isolated domain:
   the median round trip.
2. One orchestrated lockstep run of the paper's scenario: wall time of the stepping phase, per
   step, and the real-time factor (simulated seconds per wall second).
3. The reference loop in process, for the pure compute time per step.

The last line is a JSON object of the figures.
"""

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
sys.path.insert(0, REPO)
PONG_TIMEOUT_S = 10.0


def pong():
    """Echo every ``ping`` on ``pong`` until interrupted (raw, in the nodes' executor)."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.executors import ExternalShutdownException
    from avo_ismc.ros.nodes.common import make_executor, qos_profile, spin_for
    rclpy.init()
    node = rclpy.create_node('pong')
    pub = node.create_publisher(TwistStamped, 'pong', qos_profile('command'))
    node.create_subscription(TwistStamped, 'ping', pub.publish, qos_profile('command'),
                             raw=True)
    executor = make_executor()
    executor.add_node(node)
    try:
        while rclpy.ok():
            spin_for(executor, 1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=0)
        node.destroy_node()
        rclpy.try_shutdown()


def ping(round_trips):
    """
    Median and mean round trip [s] of ``round_trips`` ping-pongs with a pong process.

    Both ends take raw messages in the executor the nodes use (the events executor), so that
    the round trip is the floor of one message each way on this stack.
    """
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.serialization import serialize_message
    from avo_ismc.ros.nodes.common import make_executor, qos_profile
    from avo_ismc.ros.orchestration.supervisor import acquire_domain_id
    domain, lock = acquire_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    child = subprocess.Popen([sys.executable, os.path.abspath(__file__), '--pong'], env=env)
    rclpy.init(domain_id=domain)
    node = rclpy.create_node('ping')
    executor = make_executor()
    got = []
    qos = qos_profile('command')
    pub = node.create_publisher(TwistStamped, 'ping', qos)
    sub = node.create_subscription(TwistStamped, 'pong', lambda m: got.append(m), qos,
                                   raw=True)
    executor.add_node(node)
    deadline = time.monotonic() + 30
    while (pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1) \
            and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    times = []
    data = serialize_message(TwistStamped())
    for i in range(round_trips + 20):
        got.clear()
        start = time.perf_counter()
        pub.publish(data)
        while not got:
            executor.spin_once(timeout_sec=1.0)
            if time.perf_counter() - start > PONG_TIMEOUT_S:
                child.kill()
                raise SystemExit(f'ping-pong: no answer to round trip {i} within '
                                 f'{PONG_TIMEOUT_S:.0f} s (pong exit code {child.poll()})')
        if i >= 20:                      # warm-up
            times.append(time.perf_counter() - start)
    executor.shutdown(timeout_sec=0)
    node.destroy_node()
    rclpy.try_shutdown()
    child.send_signal(2)
    child.wait(timeout=10)
    lock.close()
    return statistics.median(times), statistics.fmean(times)


def orchestrated(method, time_limit):
    """Run the orchestrator; return (steps, stepping wall time [s])."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([REPO, os.environ.get('PYTHONPATH', '')]))
    with tempfile.TemporaryDirectory(prefix='avo_ismc_bench_') as out:
        cmd = [sys.executable, '-m', 'avo_ismc.ros.orchestration.orchestrator', '--method', method,
               '--output', out]
        if time_limit:
            cmd += ['--time-limit', str(time_limit)]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3600)
    if proc.returncode != 0:
        raise SystemExit(proc.stdout + proc.stderr)
    steps = int(re.search(r'steps in collision\s*: \d+ of (\d+)', proc.stdout).group(1)) - 1
    wall = float(re.search(r'wall time\s*: ([\d.]+) s', proc.stdout).group(1))
    return steps, wall


def reference(method, time_limit):
    """Per-step wall time [s] of the in-process reference loop."""
    from avo_ismc.core.scenario import load_scenario
    from avo_ismc.core.simulation import run_reference
    res = run_reference(load_scenario(os.path.join(REPO, 'config', 'paper_scenario.yaml')),
                        method, t_final_s=time_limit)
    return res.wall_time_s / res.steps


def main():
    if '--pong' in sys.argv:
        return pong()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--method', default='ismc', choices=('ismc', 'avo'))
    parser.add_argument('--time-limit', type=float, default=None,
                        help='simulated seconds (default: the whole run)')
    parser.add_argument('--round-trips', type=int, default=1000)
    args = parser.parse_args()
    rtt_median, rtt_mean = ping(args.round_trips)
    print(f'ping-pong round trip: median {rtt_median * 1e3:.3f} ms, mean {rtt_mean * 1e3:.3f} ms '
          f'({args.round_trips} round trips)', flush=True)
    steps, wall = orchestrated(args.method, args.time_limit)
    per_step = wall / steps
    rtf = steps * 0.01 / wall
    print(f'lockstep run ({args.method}): {steps} steps in {wall:.2f} s: {per_step * 1e3:.2f} ms '
          f'per step, real-time factor {rtf:.2f}', flush=True)
    ref = reference(args.method, args.time_limit)
    print(f'reference loop in process: {ref * 1e3:.2f} ms per step (guidance, controller, '
          f'plant; no DDS)', flush=True)
    print(json.dumps({'rtf_lockstep': round(rtf, 3), 'step_ms': round(per_step * 1e3, 3),
                      'pingpong_rtt_ms': round(rtt_median * 1e3, 4),
                      'step_over_pingpong': round(per_step / rtt_median, 2),
                      'reference_step_ms': round(ref * 1e3, 3)}))


if __name__ == '__main__':
    main()
