"""Helpers of the multi-process ROS tests: isolated domains and steady-clock deadlines."""

import os
import subprocess
import sys
import time

from avo_ismc.ros.supervisor import acquire_domain_id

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


def start_node(module, domain, *ros_args, log=None):
    """Start ``python -m <module> --ros-args ...`` in its own process."""
    cmd = [sys.executable, '-m', module]
    if ros_args:
        cmd += ['--ros-args', *ros_args]
    return subprocess.Popen(cmd, env=domain.env(), stdout=log or subprocess.PIPE,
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


def start_orchestrator(out_dir, *args):
    """Start an orchestrated ``ismc`` run writing under ``out_dir`` (stdout/stderr piped)."""
    return subprocess.Popen([sys.executable, '-m', 'avo_ismc.ros.orchestrator', '--method',
                             'ismc', '--output', str(out_dir), *args], env=repo_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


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
    pids = {}
    for pid in os.listdir('/proc'):
        if not pid.isdigit():
            continue
        try:
            with open(f'/proc/{pid}/cmdline', 'rb') as f:
                cmd = f.read().split(b'\0')
        except OSError:
            continue
        if any(str(out_dir).encode() in part for part in cmd):
            for part in cmd:
                if part.startswith(b'avo_ismc.ros.') and part.endswith(b'_node'):
                    pids[part.decode().rsplit('.', 1)[-1]] = int(pid)
    return pids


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
