"""
Shared set-up of the multi-process tests: an isolated domain, an observer, nodes with logs.

Each fixture cleans up on every way out, a failed assertion included: the nodes are stopped
(SIGINT, then SIGKILL), their logs closed, and their exit codes checked at teardown.
"""

import io
import os

import pytest
from ros_helpers import IsolatedDomain, LineReader, Observer, start_node, stop


@pytest.fixture
def domain():
    """Hold a ROS_DOMAIN_ID of the test's own, with localhost-only discovery."""
    held = IsolatedDomain()
    yield held
    held.release()


@pytest.fixture
def observer(domain):
    """Give an rclpy node of the test's own on ``domain``: a foreign client of the package."""
    obs = Observer(domain)
    yield obs
    obs.close()


class Nodes:
    """Start nodes in processes of their own, each with its log read line by line."""

    def __init__(self, domain, log_dir):
        self.domain, self.log_dir = domain, log_dir
        self.procs = {}
        self.lines = {}

    def start(self, name, module, *ros_args, env=None):
        """Start ``python -m avo_ismc.ros.nodes.<module> --ros-args ...``; return its log."""
        proc = start_node(f'avo_ismc.ros.nodes.{module}', self.domain, *ros_args, env=env)
        self.procs[name] = proc
        self.lines[name] = LineReader(io.TextIOWrapper(proc.stdout, encoding='utf-8',
                                                       errors='replace'))
        return self.lines[name]

    def stop_all(self):
        """Stop every node; return ``{name: exit code}``, and write each log to the log dir."""
        codes = {name: stop(proc) for name, proc in self.procs.items()}
        for name, reader in self.lines.items():
            with open(os.path.join(self.log_dir, f'{name}.log'), 'w', encoding='utf-8') as f:
                f.write(reader.text(5.0))
        return codes


@pytest.fixture
def nodes(domain, tmp_path):
    """Give a factory of node processes on ``domain``; each must exit 0 on SIGINT at teardown."""
    factory = Nodes(domain, tmp_path)
    try:
        yield factory
    finally:
        codes = factory.stop_all()
    assert all(code == 0 for code in codes.values()), f'exit codes {codes}; logs in {tmp_path}'
