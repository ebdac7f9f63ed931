"""Helpers of the multi-process ROS tests: isolated domains and steady-clock deadlines."""

import os
import pathlib
import queue
import subprocess
import sys
import threading
import time

from avo_ismc.ros.orchestration.supervisor import acquire_domain_id

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def repo_env(**extra):
    """Return this environment with the repository first on PYTHONPATH, unbuffered output."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([REPO] + [p for p in env.get('PYTHONPATH', '')
                                                  .split(os.pathsep) if p])
    env['PYTHONUNBUFFERED'] = '1'
    env.update(extra)
    return env


class IsolatedDomain:
    """A ROS_DOMAIN_ID held for the test (lock file), with localhost-only discovery."""

    def __init__(self):
        self.domain_id, self._lock = acquire_domain_id()

    def env(self, **extra):
        """Return the environment for a child process on this domain."""
        return repo_env(ROS_DOMAIN_ID=str(self.domain_id),
                        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', **extra)

    def release(self):
        """Give the domain back."""
        self._lock.close()


def start_node(module, domain, *ros_args, log=None, env=None):
    """Start ``python -m <module> --ros-args ...`` in its own process (``env``: extra vars)."""
    cmd = [sys.executable, '-m', module]
    if ros_args:
        cmd += ['--ros-args', *ros_args]
    return subprocess.Popen(cmd, env=domain.env(**(env or {})), stdout=log or subprocess.PIPE,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)


def stop(proc, timeout=10.0):
    """SIGINT, then kill after ``timeout``; return the exit code."""
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    return proc.returncode


class Deadline:
    """A steady-clock deadline."""

    def __init__(self, seconds):
        self.end = time.monotonic() + seconds

    def left(self):
        """Seconds left, at least 0."""
        return max(0.0, self.end - time.monotonic())

    def passed(self):
        """Whether the deadline has passed."""
        return time.monotonic() >= self.end


class LineReader:
    """
    Read a pipe line by line in a thread, so that a test can wait for a line with a deadline.

    ``readline()`` on a pipe blocks for as long as the child stays silent; this never does.
    """

    def __init__(self, stream):
        self.lines = []
        self._queue = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream):
        for line in iter(stream.readline, ''):
            self._queue.put(line)
        self._queue.put(None)

    def wait_for(self, needle, timeout_s):
        """Return the first line containing ``needle``; AssertionError after ``timeout_s``."""
        deadline = Deadline(timeout_s)
        for line in self.lines:
            if needle in line:
                return line
        while not deadline.passed():
            try:
                line = self._queue.get(timeout=deadline.left())
            except queue.Empty:
                break
            if line is None:
                break
            self.lines.append(line)
            if needle in line:
                return line
        raise AssertionError(f'no line with {needle!r} within {timeout_s:.0f} s; got:\n'
                             + ''.join(self.lines))

    def _drain(self):
        """Take every line read so far, without waiting."""
        while True:
            try:
                line = self._queue.get_nowait()
            except queue.Empty:
                return
            if line is not None:
                self.lines.append(line)

    def has(self, needle):
        """Whether a line so far contains ``needle`` (never blocks: to poll while spinning)."""
        self._drain()
        return any(needle in line for line in self.lines)

    def text(self, timeout_s=30.0):
        """Everything, once the stream has closed (the child exited)."""
        self._thread.join(timeout_s)
        self._drain()
        return ''.join(self.lines)


def wait_until_recording(out_dir, proc, deadline, min_bytes=200_000):
    """Return the bag directory once its .mcap holds ``min_bytes``: steps are being recorded."""
    while not deadline.passed() and proc.poll() is None:
        for bag in (d for d in out_dir.iterdir() if d.is_dir()):
            for f in bag.iterdir():
                if f.suffix == '.mcap' and f.stat().st_size > min_bytes:
                    return bag
        time.sleep(0.1)
    raise AssertionError('the run did not get under way')


def node_pids(out_dir):
    """{node module (``guidance_node``, ...): pid} of node processes of a run in ``out_dir``."""
    return {part.rsplit('.', 1)[-1]: pid for pid, cmd in processes_mentioning(out_dir).items()
            for part in cmd if part.startswith('avo_ismc.ros.') and part.endswith('_node')}


def config_errors(module, *ros_args):
    """
    Run node ``module`` with ``--ros-args ros_args`` on an isolated domain, to its exit.

    Returns ``(exit code, the stderr lines that report an invalid configuration, stderr)``.
    """
    domain = IsolatedDomain()
    try:
        proc = subprocess.run([sys.executable, '-m', module, '--ros-args', *ros_args],
                              env=domain.env(), capture_output=True, text=True, timeout=60)
    finally:
        domain.release()
    errors = [line for line in proc.stderr.splitlines() if 'invalid configuration' in line]
    return proc.returncode, errors, proc.stderr


class Observer:
    """
    An rclpy node of the test's own, on an isolated domain: publishes and listens, and waits.

    Every message it takes is kept as ``(time.monotonic(), message)`` per topic, so a test can
    line it up with what it did and when. :meth:`wait_for` spins until a condition holds, and
    fails with a message saying what it waited for once the deadline passes.
    """

    def __init__(self, domain, name='observer', events=False):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain.domain_id)
        self.node = Node(name, context=self.context)
        if events:                  # the nodes' executor: a tenth of the CPU per message
            from avo_ismc.ros.nodes.common import make_executor
            self.executor = make_executor(context=self.context)
        else:
            self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.log = {}
        self._timers = []

    def statuses(self):
        """
        Keep the newest status of each name on /diagnostics; return that dict, kept current.

        The subscription has rclpy's default QoS, as ``ros2 topic echo /diagnostics`` would.
        """
        from diagnostic_msgs.msg import DiagnosticArray
        latest = {}

        def keep(msg):
            for status in msg.status:
                latest[status.name] = status
        self.node.create_subscription(DiagnosticArray, '/diagnostics', keep, 10)
        return latest

    def listen(self, topic, cls, qos):
        """Keep every message of ``topic``."""
        self.log.setdefault(topic, [])
        self.node.create_subscription(cls, topic, lambda m, t=topic: self.log[t].append(
            (time.monotonic(), m)), qos)

    def every(self, period_s, callback):
        """Call ``callback()`` every ``period_s`` while spinning; return the timer."""
        timer = self.node.create_timer(period_s, callback)
        self._timers.append(timer)
        return timer

    def now_ns(self):
        """Return the node's clock (system time) in ns, for stamps."""
        return self.node.get_clock().now().nanoseconds

    def spin(self, seconds):
        """Spin for ``seconds`` (taking every message as it comes)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.005, max(0.0, end - time.monotonic())))

    def wait_for(self, condition, timeout_s, what):
        """Spin until ``condition()``; AssertionError naming ``what`` after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > end:
                raise AssertionError(f'waited {timeout_s:.0f} s for {what}')
            self.executor.spin_once(timeout_sec=0.005)

    def since(self, topic, t0):
        """Messages of ``topic`` taken at or after monotonic time ``t0``."""
        return [m for t, m in self.log.get(topic, []) if t >= t0]

    def close(self):
        """Destroy the node and shut the context down."""
        import rclpy
        self.executor.shutdown(timeout_sec=0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def processes_mentioning(path):
    """
    ``{pid: command line arguments}`` of the processes (not this one) that name ``path``.

    An argument names it if it is ``path`` or holds ``path/``. A zombie has no command line,
    so only processes still running are found.
    """
    out, needle = {}, str(path)
    for pid in os.listdir('/proc'):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open(f'/proc/{pid}/cmdline', 'rb') as f:
                cmd = f.read().decode(errors='replace').split('\0')
        except OSError:
            continue
        if any(part == needle or needle + '/' in part for part in cmd):
            out[int(pid)] = cmd
    return out


def read_bag(bag, topics=None):
    """
    {topic: [(log time ns, message)]} of a bag through rosbags, an independent reader.

    ``topics``: only those (default: every topic).
    """
    import pathlib

    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    out = {}
    with AnyReader([pathlib.Path(bag)],
                   default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, log_time, raw in reader.messages(connections=connections):
            out.setdefault(conn.topic, []).append((log_time,
                                                   reader.deserialize(raw, conn.msgtype)))
    return out


def analyze(bag, out_dir, *args, code=0):
    """
    Run ``analyze BAG --out OUT_DIR ARGS``; return ``(its process, the bag's metrics.json)``.

    ``code``: the exit status it must have (then with no metrics unless it is 0).
    """
    import json
    proc = subprocess.run([sys.executable, '-m', 'avo_ismc.cli.analyze', str(bag), '--out',
                           str(out_dir), *args], env=repo_env(), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == code, proc.stdout + proc.stderr
    if code:
        return proc, None
    name = os.path.splitext(os.path.basename(os.path.normpath(str(bag))))[0]
    with open(os.path.join(str(out_dir), name, 'redecide.json' if '--redecide' in args
                           else 'metrics.json'), encoding='utf-8') as f:
        return proc, json.load(f)


def messages_in_complete_chunks(mcap_file):
    """
    Return ``(messages, chunks)``: the messages in the chunks that lie whole in the file.

    It walks MCAP's records by hand (opcode, length, content; chunks zstd-compressed): an
    oracle apart from the mcap library that the package reads and reindexes with.
    """
    import struct

    import zstandard
    data = pathlib.Path(mcap_file).read_bytes()
    assert data[:8] == b'\x89MCAP0\r\n'
    pos, count, chunks = 8, 0, 0
    while pos + 9 <= len(data):
        opcode, length = data[pos], struct.unpack_from('<Q', data, pos + 1)[0]
        start, end = pos + 9, pos + 9 + length
        if end > len(data):
            break                                   # the record the kill cut short
        if opcode == 0x06:                          # Chunk
            size = struct.unpack_from('<Q', data, start + 16)[0]
            n = struct.unpack_from('<I', data, start + 28)[0]
            compression = data[start + 32:start + 32 + n].decode()
            body_len = struct.unpack_from('<Q', data, start + 32 + n)[0]
            body = data[start + 40 + n:start + 40 + n + body_len]
            assert compression == 'zstd'
            records = zstandard.ZstdDecompressor().decompress(body, max_output_size=size)
            inner = 0
            while inner < len(records):
                op, ln = records[inner], struct.unpack_from('<Q', records, inner + 1)[0]
                count += op == 0x05                 # Message
                inner += 9 + ln
            chunks += 1
        elif opcode == 0x05:
            count += 1
        pos = end
    return count, chunks


def require_root(reason):
    """
    Skip the calling test without root, saying ``reason``.

    Where ``AVO_ISMC_REQUIRE_ROOT=1`` (CI, which runs as root) it fails instead, so that no
    root test vanishes.
    """
    import pytest
    if os.geteuid() == 0:
        return
    if os.environ.get('AVO_ISMC_REQUIRE_ROOT') == '1':
        pytest.fail(f'{reason}, and AVO_ISMC_REQUIRE_ROOT=1 requires it')
    pytest.skip(reason)
