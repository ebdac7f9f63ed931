"""Helpers of the multi-process ROS tests: isolated domains and steady-clock deadlines."""

import os
import subprocess
import sys
import time

from avo_ismc.ros.orchestrator import acquire_domain_id

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class IsolatedDomain:
    """A ROS_DOMAIN_ID held for the test (lock file), with localhost-only discovery."""

    def __init__(self):
        self.domain_id, self._lock = acquire_domain_id()

    def env(self, **extra):
        """Return the environment for a child process on this domain."""
        env = dict(os.environ)
        env['ROS_DOMAIN_ID'] = str(self.domain_id)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env['PYTHONPATH'] = os.pathsep.join([REPO] + [p for p in env.get('PYTHONPATH', '')
                                                      .split(os.pathsep) if p])
        env['PYTHONUNBUFFERED'] = '1'
        env.update(extra)
        return env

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
