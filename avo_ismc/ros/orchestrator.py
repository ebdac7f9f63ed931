"""
``orchestrator``: start the four nodes as separate processes, record the run, summarise it.

::

    orchestrator --method {ismc,avo} [--scenario FILE] [--seed N] [--output DIR]
                 [--time-limit S] [--realtime] [--domain-id N]

* Unless ``--domain-id`` is given, it picks a ``ROS_DOMAIN_ID`` that no other orchestrator holds
  (a lock file per domain) and whose discovery port is free, and it always sets
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; the children inherit both.
* It writes the nodes' parameters, derived from the scenario, to ``run_params.yaml`` in the bag
  directory (with a copy of the scenario), and starts ``plant_simulator_node``,
  ``obstacle_publisher_node``, ``guidance_node`` and ``velocity_controller_node`` with
  ``--ros-args --params-file`` it. Their output goes to ``logs/<node>.log`` in the bag directory.
* It waits until every publisher/subscriber pair of the interface is in the graph and its own
  recorder is matched to every topic, then starts step 0 through the plant's ``~/start`` service.
* It records every topic raw (CDR as received) with log time = the message's stamp, and stops
  when the target is reached within the tolerance or at the time limit.
* It stops the children with SIGINT, then SIGTERM, then SIGKILL after timeouts; the children also
  die with it (PR_SET_PDEATHSIG), so none is left behind.
* It prints the run summary and, last, ``bag: <bag directory>``. The exit code is 0 for a
  complete run, 1 if a node died or the run failed (naming the node, with its last log lines),
  2 for bad arguments.
"""

import argparse
import ctypes
import datetime
import fcntl
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time

import yaml

from avo_ismc.core.metrics import format_summary, summarize_series
from avo_ismc.core.scenario import ScenarioError, load_scenario, save_scenario
from avo_ismc.core.simulation import METHOD_LABELS, METHODS, dt_to_ns
from avo_ismc.recording import BagWriter
from avo_ismc.ros.interface import CONTROLLER, GUIDANCE, NODES, OBSTACLES, PLANT, TOPICS

NODE_MODULES = {PLANT: 'avo_ismc.ros.plant_simulator_node',
                OBSTACLES: 'avo_ismc.ros.obstacle_publisher_node',
                GUIDANCE: 'avo_ismc.ros.guidance_node',
                CONTROLLER: 'avo_ismc.ros.velocity_controller_node'}
DOMAIN_RANGE = range(1, 102)      # the ids whose Fast DDS ports are valid on Linux
MATCH_TIMEOUT_S = 60.0
STALL_TIMEOUT_S = 60.0
STOP_TIMEOUTS_S = (5.0, 3.0)      # after SIGINT, after SIGTERM; then SIGKILL
FINAL_TIMEOUT_S = 10.0
RECORDER_WINDOW_STEPS = 5         # the plant never runs further ahead of the recorder
MARKER_DECIMATION = 10            # markers and obstacles/odom: every 10th step


def message_class(type_name):
    """Return the Python class of a ``pkg/msg/Type`` interface."""
    import importlib
    package, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


class RunError(RuntimeError):
    """A run that could not be completed; the message says why."""


# ----------------------------------------------------------------------------- domain ids

def _discovery_port_free(domain_id):
    # participant 0's unicast metatraffic port: 7400 + 250 domain + 10 (RTPS default mapping)
    port = 7400 + 250 * domain_id + 10
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(('127.0.0.1', port))
        except OSError:
            return False
    return True


def acquire_domain_id(requested=None):
    """
    Return ``(domain_id, lock_file)``; hold the file open to keep the domain for this run.

    A requested id is used as given (still locked, so two runs on one id are refused).
    """
    lock_dir = os.path.join(tempfile.gettempdir(), 'avo_ismc_domains')
    os.makedirs(lock_dir, exist_ok=True)
    candidates = [requested] if requested is not None else list(DOMAIN_RANGE)
    if requested is None:
        start = os.getpid() % len(candidates)
        candidates = candidates[start:] + candidates[:start]
    for domain_id in candidates:
        f = open(os.path.join(lock_dir, f'{domain_id}.lock'), 'w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        if requested is None and not _discovery_port_free(domain_id):
            f.close()
            continue
        return domain_id, f
    raise RunError(f'no free ROS_DOMAIN_ID in {candidates[0]}..{candidates[-1]}'
                   if requested is None else f'ROS_DOMAIN_ID {requested} is in use by another '
                   'orchestrator')


# ----------------------------------------------------------------------------- parameters

def node_parameters(scenario, method, realtime, scenario_path, time_limit_s):
    """Return the ``--params-file`` content of the four nodes for one run."""
    p = scenario.params
    g = p.guidance
    common = {'mode': 'realtime' if realtime else 'lockstep', 'use_sim_time': not realtime}
    plant = dict(common, mass_kg=p.vehicle.mass_kg, gravity_mps2=p.vehicle.gravity_mps2,
                 dt_s=p.simulation.dt_s, disturbance_kind=p.disturbance.kind,
                 disturbance_amplitude_n=list(p.disturbance.amplitude_n),
                 disturbance_angular_frequency_radps=p.disturbance.angular_frequency_radps,
                 disturbance_phase_rad=p.disturbance.phase_rad,
                 start_position_m=list(scenario.start_position_m),
                 start_velocity_mps=list(scenario.start_velocity_mps),
                 target_position_m=list(scenario.target_position_m),
                 target_tolerance_m=p.simulation.target_tolerance_m,
                 t_final_s=time_limit_s, autostart=False,
                 recorder_window_steps=0 if realtime else RECORDER_WINDOW_STEPS)
    obstacles = dict(common, scenario_file=scenario_path, markers_every_n=MARKER_DECIMATION,
                     odometry_every_n=MARKER_DECIMATION)
    guidance = dict(common, method=method, vehicle_radius_m=p.vehicle.radius_m,
                    markers_every_n=MARKER_DECIMATION,
                    target_position_m=list(scenario.target_position_m), dt_s=p.simulation.dt_s,
                    v_max_mps=g.v_max_mps, delta_s=g.delta_s, tau_s=g.tau_s,
                    minimizer=g.minimizer, n_samples=g.n_samples,
                    refine_rounds=g.refine_rounds, refine_samples=g.refine_samples,
                    slowdown_radius_m=g.slowdown_radius_m, safety_margin_m=g.safety_margin_m,
                    chord_step_s=g.chord_step_s, seed=g.seed)
    controller = dict(common, law='ismc' if method == 'ismc' else 'proportional',
                      mass_kg=p.vehicle.mass_kg, gravity_mps2=p.vehicle.gravity_mps2,
                      k_gain_n=list(p.controller.k_gain_n),
                      d_max_n=[float(x) for x in p.disturbance.d_max_n], delta_s=g.delta_s)
    floats = ('disturbance_amplitude_n', 'start_position_m', 'start_velocity_mps',
              'target_position_m', 'k_gain_n', 'd_max_n')
    out = {}
    for name, values in ((PLANT, plant), (OBSTACLES, obstacles), (GUIDANCE, guidance),
                         (CONTROLLER, controller)):
        # ROS double arrays must be written as floats
        fixed = {k: ([float(x) for x in v] if k in floats else v) for k, v in values.items()}
        out[name] = {'ros__parameters': fixed}
    return out


# ----------------------------------------------------------------------------- processes

def _die_with_parent():
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG


class Child:
    """One node process, its log file and its name."""

    def __init__(self, name, cmd, env, log_path):
        self.name = name
        self.log_path = log_path
        self._log = open(log_path, 'wb')
        self.proc = subprocess.Popen(cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     preexec_fn=_die_with_parent)

    def alive(self):
        """Whether the process still runs."""
        return self.proc.poll() is None

    def tail(self, n=15):
        """Return the last ``n`` lines of its output."""
        self._log.flush()
        try:
            with open(self.log_path, 'rb') as f:
                lines = f.read().decode(errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join(lines[-n:])

    def close(self):
        """Close the log file."""
        self._log.close()


def stop_children(children, timeouts=STOP_TIMEOUTS_S):
    """SIGINT, then SIGTERM, then SIGKILL, each after a timeout; wait for every child."""
    for sig, timeout in ((signal.SIGINT, timeouts[0]), (signal.SIGTERM, timeouts[1]),
                         (signal.SIGKILL, 5.0)):
        running = [c for c in children if c.alive()]
        if not running:
            break
        for c in running:
            try:
                c.proc.send_signal(sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and any(c.alive() for c in running):
            time.sleep(0.02)
    for c in children:
        try:
            c.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            pass
        c.close()


# ----------------------------------------------------------------------------- recorder

def stamp_from_cdr(data, is_marker_array=False):
    """Return the stamp (ns) of a CDR message starting with a Header or Time, or None."""
    if len(data) < 12:
        return None
    endian = '<' if data[1] == 1 else '>'
    if is_marker_array:
        (count,) = struct.unpack_from(endian + 'I', data, 4)
        if count == 0 or len(data) < 16:
            return None
        sec, nsec = struct.unpack_from(endian + 'iI', data, 8)
    else:
        sec, nsec = struct.unpack_from(endian + 'iI', data, 4)
    return sec * 1_000_000_000 + nsec


def _qos_yaml(qos):
    return yaml.safe_dump([{
        'history': int(qos.history), 'depth': int(qos.depth),
        'reliability': int(qos.reliability), 'durability': int(qos.durability),
        'deadline': {'sec': 0, 'nsec': 0}, 'lifespan': {'sec': 0, 'nsec': 0},
        'liveliness': 1, 'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
        'avoid_ros_namespace_conventions': False}])


class Run:
    """One orchestrated run; see the module docstring. Call :meth:`execute`."""

    def __init__(self, args, scenario, scenario_path):
        self.args = args
        self.scenario = scenario
        self.scenario_path = scenario_path
        self.method = args.method
        self.stop_requested = 0
        self.children = []
        self.writer = None
        self.final_stamp = None
        self.last_stamp = None
        self.last_progress = time.monotonic()
        self.dt_ns = dt_to_ns(scenario.params.simulation.dt_s)
        self.per_stamp = {}
        self.progress_ns = -self.dt_ns
        self.n_obstacles = len(scenario.obstacles)
        time_limit = args.time_limit or scenario.params.simulation.t_final_s
        self.limit_ns = int(round(time_limit / (self.dt_ns / 1e9))) * self.dt_ns
        self.wall_started = self.wall_ended = time.monotonic()

    # -- signals
    def _on_signal(self, signum, _frame):
        self.stop_requested += 1
        if self.stop_requested > 1:    # a second Ctrl-C: kill everything now
            for c in self.children:
                try:
                    c.proc.kill()
                except ProcessLookupError:
                    pass
            if self.writer is not None:
                try:
                    self.writer.close()
                except Exception:
                    pass
            os._exit(130)

    def execute(self):
        """Run and return the exit code."""
        args = self.args
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        domain_id, self._domain_lock = acquire_domain_id(args.domain_id)
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        stamp = datetime.datetime.now().strftime('%Y%m%d_%H%M%S')
        name = f'{self.method}_{stamp}_d{domain_id}'
        self.bag_dir = os.path.abspath(os.path.join(args.output, name))
        os.makedirs(args.output, exist_ok=True)
        self.writer = BagWriter(self.bag_dir)
        scenario_copy = os.path.join(self.bag_dir, 'scenario.yaml')
        save_scenario(self.scenario, scenario_copy, note=f'copy of {self.scenario_path}')
        time_limit = args.time_limit or self.scenario.params.simulation.t_final_s
        params = node_parameters(self.scenario, self.method, args.realtime, scenario_copy,
                                 time_limit)
        if args.force_limit:
            params[CONTROLLER]['ros__parameters']['force_limit_n'] = [
                float(x) for x in args.force_limit]
        params_path = os.path.join(self.bag_dir, 'run_params.yaml')
        with open(params_path, 'w', encoding='utf-8') as f:
            yaml.safe_dump(params, f, sort_keys=False)
        print(f'run: {METHOD_LABELS[self.method]}, {len(self.scenario.obstacles)} obstacles, '
              f'{"realtime" if args.realtime else "lockstep"}, ROS_DOMAIN_ID={domain_id}',
              flush=True)
        code = 1
        failure = None
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        rclpy.init(domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            node = self._make_recorder(rclpy)
            self._start_children(params_path)
            failure = self._loop(rclpy, node, time_limit)
        except RunError as exc:
            failure = str(exc)
        finally:
            self.wall_ended = time.monotonic()
            stop_children(self.children)
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
            self.writer.close()
        if self.stop_requested and failure is None:
            failure = 'interrupted'
        summary = self._summary(time_limit)
        if summary is not None:
            print(format_summary(summary, METHOD_LABELS[self.method]))
        counts = self.writer.counts()
        print(f'recorded {self.writer.message_count} messages: '
              + ', '.join(f'{k} {v}' for k, v in counts.items()))
        if failure:
            print(f'run failed: {failure}', file=sys.stderr)
        else:
            code = 0
        print(f'bag: {self.bag_dir}', flush=True)
        return code

    def _make_recorder(self, rclpy):
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from avo_ismc.ros.common import STREAM_DEPTH
        node = Node('avo_ismc_recorder', parameter_overrides=[])
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         depth=STREAM_DEPTH, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.subscriptions = {}
        for topic in TOPICS:
            full = node.resolve_topic_name(topic.name)
            self.writer.add_topic(full, topic.type_name, _qos_yaml(qos))
            marker = topic.type_name.endswith('MarkerArray')
            self.subscriptions[full] = node.create_subscription(
                message_class(topic.type_name), topic.name,
                lambda data, full=full, marker=marker, topic=topic: self._record(
                    full, topic, data, marker), qos, raw=True)
        from std_srvs.srv import Trigger
        from rosgraph_msgs.msg import Clock
        from avo_ismc.ros.common import STREAM_QOS
        self.start_client = node.create_client(Trigger, f'/{PLANT}/start')
        from nav_msgs.msg import Odometry
        from rclpy.serialization import deserialize_message
        from avo_ismc.ros import conversions
        self.progress_pub = node.create_publisher(Clock, 'recorder/progress', STREAM_QOS)
        self._clock = conversions.clock
        self._odometry = lambda data: deserialize_message(data, Odometry)
        return node

    def _record(self, full, topic, data, is_marker_array):
        t_ns = stamp_from_cdr(data, is_marker_array)
        if t_ns is None:
            t_ns = self.last_stamp or 0
        self.writer.write(full, data, t_ns)
        self.last_progress = time.monotonic()
        if topic.name == 'odom':
            self.last_stamp = t_ns
            self._check_done(t_ns, self._odometry(data))
        if not self.args.realtime:
            self._count_for_progress(t_ns)

    def _count_for_progress(self, t_ns):
        # A step is completely recorded once every message stamped with it is (_expected).
        # Report the newest step up to which all steps are complete.
        self.per_stamp[t_ns] = self.per_stamp.get(t_ns, 0) + 1
        advanced = False
        while (self.per_stamp.get(self.progress_ns + self.dt_ns, 0)
               >= self._expected(self.progress_ns + self.dt_ns)):
            self.progress_ns += self.dt_ns
            del self.per_stamp[self.progress_ns]
            advanced = True
        if advanced:
            self.progress_pub.publish(self._clock(self.progress_ns))

    def _recorded_through_final(self):
        # every step before the final one is complete, and the final state has all its
        # messages but the disturbance (the plant does not step from it)
        final = self.final_stamp
        return (self.progress_ns >= final - self.dt_ns
                and self.per_stamp.get(final, 0) >= self._expected(final) - 1)

    def _expected(self, t_ns):
        # one message per topic, but the two MarkerArrays (one each) and obstacles/odom (one
        # per obstacle) only every MARKER_DECIMATION-th step
        decimated = (t_ns // self.dt_ns) % MARKER_DECIMATION == 0
        return len(TOPICS) - 3 + (2 + self.n_obstacles if decimated else 0)

    def _check_done(self, t_ns, msg):
        # the plant's own stopping rule: the target within tolerance, or the last step
        sim = self.scenario.params.simulation
        p = msg.pose.pose.position
        dist = math.dist((p.x, p.y, p.z), self.scenario.target_position_m)
        reached_limit = not self.args.realtime and t_ns >= self.limit_ns
        if dist <= sim.target_tolerance_m or reached_limit:
            self.final_stamp = t_ns

    def _start_children(self, params_path):
        log_dir = os.path.join(self.bag_dir, 'logs')
        os.makedirs(log_dir, exist_ok=True)
        env = dict(os.environ)
        for name in NODES:
            cmd = [sys.executable, '-m', NODE_MODULES[name], '--ros-args', '--params-file',
                   params_path]
            self.children.append(Child(name, cmd, env, os.path.join(log_dir, f'{name}.log')))

    def _check_children(self):
        for c in self.children:
            if not c.alive():
                raise RunError(f'node {c.name} died (exit code {c.proc.returncode}); its last '
                               f'output:\n{c.tail()}')

    def _missing_endpoints(self, node):
        missing = []
        for topic in TOPICS:
            if self.args.realtime and topic.name == '/clock':
                continue        # no simulated time in realtime mode
            full = node.resolve_topic_name(topic.name)
            pubs = {i.node_name for i in node.get_publishers_info_by_topic(full)}
            subs = {i.node_name for i in node.get_subscriptions_info_by_topic(full)}
            if topic.publisher not in pubs:
                missing.append(f'{topic.publisher} -> {full}')
            missing += [f'{full} -> {s}' for s in topic.subscribers if s not in subs]
            if self.subscriptions[full].get_publisher_count() < 1:
                missing.append(f'{full} -> recorder')
        return missing

    def _loop(self, rclpy, node, time_limit):
        from rclpy.executors import SingleThreadedExecutor
        from std_srvs.srv import Trigger
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        deadline = time.monotonic() + MATCH_TIMEOUT_S
        missing = ['(not checked yet)']
        while missing:
            if self.stop_requested:
                return 'interrupted before the start'
            self._check_children()
            executor.spin_once(timeout_sec=0.05)
            missing = self._missing_endpoints(node)
            if missing and time.monotonic() > deadline:
                raise RunError('endpoints not matched within '
                               f'{MATCH_TIMEOUT_S:.0f} s: ' + ', '.join(missing))
        if not self.args.realtime:
            while not self.start_client.service_is_ready():
                self._check_children()
                executor.spin_once(timeout_sec=0.05)
                if time.monotonic() > deadline:
                    raise RunError('plant start service not available')
            future = self.start_client.call_async(Trigger.Request())
            while not future.done():
                self._check_children()
                executor.spin_once(timeout_sec=0.05)
            if not future.result().success:
                raise RunError(f'plant refused to start: {future.result().message}')
        started = time.monotonic()
        self.wall_started = started
        self.last_progress = started
        done_at = None
        while True:
            executor.spin_once(timeout_sec=0.02)
            if self.stop_requested:
                return None
            self._check_children()
            now = time.monotonic()
            if self.args.realtime and now - started >= time_limit:
                return None
            if self.final_stamp is not None:
                done_at = done_at or now
                if self.args.realtime or self._recorded_through_final():
                    return None
                if now - done_at > FINAL_TIMEOUT_S:
                    return (f'the final step was not completely recorded within '
                            f'{FINAL_TIMEOUT_S:.0f} s')
            if now - self.last_progress > STALL_TIMEOUT_S:
                raise RunError(f'no message for {STALL_TIMEOUT_S:.0f} s: the run stalled')

    def _summary(self, time_limit):
        from avo_ismc.bag_io import read_run
        try:
            rec = read_run(self.bag_dir)
        except Exception as exc:       # an unreadable bag is itself the failure to report
            print(f'could not read back the bag: {exc}', file=sys.stderr)
            return None
        if len(rec.t) == 0:
            return None
        sc = self.scenario
        return summarize_series(
            method=self.method, t=rec.t, r=rec.r, v=rec.v, v_bar=rec.v_bar,
            obstacle_position=rec.obstacle_position, obstacle_radius=rec.obstacle_radius,
            obstacle_ids=rec.obstacle_ids, vehicle_radius_m=sc.params.vehicle.radius_m,
            v_max_mps=sc.params.guidance.v_max_mps, target=sc.target_position_m,
            tolerance_m=sc.params.simulation.target_tolerance_m, admissible=rec.admissible,
            wall_time_s=self.wall_ended - self.wall_started)


def build_parser():
    """Build the command-line interface."""
    p = argparse.ArgumentParser(prog='orchestrator', description=(
        'Start the guidance, controller, plant and obstacle nodes as separate processes on an '
        'isolated ROS domain, record the run to a rosbag2 MCAP bag and print its summary.'))
    p.add_argument('--method', choices=METHODS, required=True,
                   help='ismc: proposed (filter + sliding mode); avo: original AVO baseline')
    p.add_argument('--scenario', metavar='FILE', help='scenario YAML (default: the paper\'s)')
    p.add_argument('--seed', type=int, metavar='N', help='seed of the guidance sampler')
    p.add_argument('--output', metavar='DIR', default='runs',
                   help='directory for the bag directories (default: ./runs)')
    p.add_argument('--time-limit', type=float, metavar='S',
                   help="simulated seconds (realtime: wall seconds); default: the scenario's")
    p.add_argument('--realtime', action='store_true',
                   help='wall-clock mode at 100 Hz instead of lockstep simulated time')
    p.add_argument('--domain-id', type=int, metavar='N', help='ROS_DOMAIN_ID to use')
    p.add_argument('--force-limit', type=float, nargs=3, metavar=('FX', 'FY', 'FZ'),
                   help="the controller's per-axis actuator bound [N] (0: none on that axis)")
    return p


def write_default_params(path):
    """Write the nodes' parameters of the paper's scenario (``config/node_params.yaml``)."""
    from avo_ismc.core.scenario import default_scenario_path
    scenario = load_scenario(default_scenario_path())
    params = node_parameters(scenario, 'ismc', False, '', scenario.params.simulation.t_final_s)
    params[PLANT]['ros__parameters']['autostart'] = True
    params[PLANT]['ros__parameters']['recorder_window_steps'] = 0
    with open(path, 'w', encoding='utf-8') as f:
        f.write('# Parameters of the four nodes for the paper\'s scenario (lockstep, proposed '
                'method).\n# For the baseline set guidance.method: avo and '
                'velocity_controller.law: proportional.\n# Generated by: python -m '
                'avo_ismc.ros.orchestrator --write-default-params config/node_params.yaml\n')
        yaml.safe_dump(params, f, sort_keys=False)


def main(argv=None):
    """Entry point of the ``orchestrator`` executable."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--write-default-params'] and len(argv) == 2:
        write_default_params(argv[1])
        return 0
    args = build_parser().parse_args(argv)
    if args.time_limit is not None and not (math.isfinite(args.time_limit)
                                            and args.time_limit > 0):
        print(f'orchestrator: --time-limit must be > 0, got {args.time_limit}', file=sys.stderr)
        return 2
    if args.force_limit and not all(math.isfinite(x) and x >= 0 for x in args.force_limit):
        print(f'orchestrator: --force-limit values must be finite and >= 0, got '
              f'{args.force_limit}', file=sys.stderr)
        return 2
    if args.domain_id is not None and args.domain_id not in DOMAIN_RANGE:
        print(f'orchestrator: --domain-id must be in {DOMAIN_RANGE.start}..'
              f'{DOMAIN_RANGE.stop - 1}', file=sys.stderr)
        return 2
    if args.seed is not None and args.seed < 0:
        print('orchestrator: --seed must be >= 0', file=sys.stderr)
        return 2
    try:
        path = args.scenario
        scenario = load_scenario(path)
        path = path or 'paper scenario'
    except ScenarioError as exc:
        print(f'orchestrator: {exc}', file=sys.stderr)
        return 2
    if args.seed is not None:
        import dataclasses
        guidance = dataclasses.replace(scenario.params.guidance, seed=args.seed)
        scenario = dataclasses.replace(
            scenario, params=dataclasses.replace(scenario.params, guidance=guidance))
    try:
        return Run(args, scenario, path).execute()
    except RunError as exc:
        print(f'orchestrator: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
