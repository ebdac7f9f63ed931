"""
Hosts for a fleet on one Linux machine: a network namespace per vehicle, on one bridge. No rclpy.

``orchestrator --processes host`` rehearses a fleet whose vehicles each have a computer of their
own. :class:`Hosts` makes, for a run:

* a ``ground`` namespace with a Linux bridge ``br0`` at 198.18.0.1/24; the orchestrator (its
  recorder) and the obstacle publisher run in it;
* one namespace per vehicle, its ``eth0`` (a veth pair, the other end ``v<i>`` on the bridge)
  at 198.18.0.<10 + i>/24, where the vehicle's ``vehicle_process`` runs.

The addresses are in 198.18.0.0/15, the range reserved for benchmarks (RFC 2544). The bridge
lives in the ground namespace, not the machine's own: no interface of the run is in the root
namespace, nothing has a default route, and traffic never leaves the namespaces. The only routes
are the subnet's own and multicast (224.0.0.0/4) on the link, for DDS discovery. Each
namespace has its loopback up. Every process of the run uses the Fast DDS profile
``config/fastdds_vehicle.xml`` (:func:`environment`): UDPv4 only (shared memory would join the
"hosts" behind the network's back, and a cut link would cut nothing), with ``non_blocking_send``
(a send that would block is dropped: without it a cut link blocks every publish of the vehicle,
its own control loop's included, until the link is back). Discovery is
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``.

Names carry the orchestrator's pid (``avo_ismc-<pid>-ground``, ``avo_ismc-<pid>-<id>``), so two
runs never meet, and the leftovers of a run killed by SIGKILL (whose pid is gone) are removed by
the next run (:func:`remove_stale`). :meth:`Hosts.remove` runs on every other way out.

:class:`SameHost` is the layout of every other run: all on this machine's network, where each
of those steps does nothing.

Making namespaces needs root (CAP_SYS_ADMIN and CAP_NET_ADMIN) and iproute2's ``ip``;
:func:`require_root` says so clearly. On real vehicles none of this is needed: each computer runs
``vehicle_process <id>`` (see the README).
"""

import ctypes
import os
import re
import shutil
import subprocess

from avo_ismc.ros.orchestration.supervisor import RunError

PREFIX = 'avo_ismc'
GROUND = 'ground'
BRIDGE = 'br0'
SUBNET_PREFIX = '198.18.0.'
PREFIX_LENGTH = 24
GROUND_ADDRESS = SUBNET_PREFIX + '1'
FIRST_VEHICLE_HOST = 10             # vehicle i (from 0) is 198.18.0.<10 + i>
MAX_VEHICLES = 240
MULTICAST = '224.0.0.0/4'
CLONE_NEWNET = 0x40000000
NETNS_DIR = '/run/netns'
#: the Fast DDS profile of every process of a host run (and of a vehicle on its own network)
PROFILE_FILE = 'fastdds_vehicle.xml'
_NAME = re.compile(rf'^{PREFIX}-(\d+)-')


class HostError(RunError):
    """The hosts could not be made (the message says why and what to do)."""


def require_root():
    """Raise :class:`HostError` unless this process can make network namespaces."""
    if os.geteuid() != 0:
        raise HostError('--processes host makes a network namespace per vehicle and needs root '
                        '(CAP_SYS_ADMIN, CAP_NET_ADMIN): run it as root, or use --processes '
                        'vehicle for every vehicle on this host')
    if shutil.which('ip') is None:
        raise HostError("--processes host needs iproute2's ip command (apt install iproute2)")


def profile_path():
    """Return the installed (or source) ``config/fastdds_vehicle.xml``."""
    from avo_ismc.core.scenario import config_dirs, config_file
    path = config_file(PROFILE_FILE)
    if path is None:
        raise HostError(f'{PROFILE_FILE} not found in any of {config_dirs()}')
    return path


def environment():
    """Return the environment of every process of a host run (module docstring)."""
    path = profile_path()
    return {'FASTRTPS_DEFAULT_PROFILES_FILE': path, 'FASTDDS_DEFAULT_PROFILES_FILE': path,
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}


def _ip(*args, check=True):
    result = subprocess.run(['ip', *args], capture_output=True, text=True)
    if check and result.returncode != 0:
        raise HostError(f'ip {" ".join(args)}: {result.stderr.strip() or result.returncode}')
    return result


def namespaces():
    """Return the names of the network namespaces of this machine (``ip netns list``)."""
    out = _ip('netns', 'list', check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale():
    """Remove the namespaces of runs whose orchestrator is gone; return their names."""
    removed = []
    for name in namespaces():
        match = _NAME.match(name)
        if match and not _alive(int(match.group(1))):
            _ip('netns', 'del', name, check=False)
            removed.append(name)
    return removed


def _setns(path):
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(path, os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f'setns {path}: {os.strerror(err)}')
    finally:
        os.close(fd)


class SameHost:
    """Every process on this machine's own network: the host steps of a run do nothing."""

    separate = False            # whether the vehicles have hosts of their own
    set_link = None             # no links to cut

    def environment(self):
        """Return the environment of the run's processes: nothing to add."""
        return {}

    def create(self):
        """Make nothing."""
        return self

    def remove(self):
        """Remove nothing."""

    def enter_ground(self):
        """Stay where this process is."""

    def leave_ground(self):
        """Stay where this process is."""

    def preexec(self, _vid):
        """Return no ``preexec_fn``: a child stays on this host."""
        return None

    def watch_command(self, env):
        """Return how another terminal watches the run: the environment ``env`` exported."""
        return f'export {env}'


class Hosts(SameHost):
    """The namespaces, bridge and links of one run (module docstring)."""

    separate = True

    def __init__(self, vehicle_ids, pid=None):
        if len(vehicle_ids) > MAX_VEHICLES:
            raise HostError(f'at most {MAX_VEHICLES} vehicles get a host of their own')
        self.ids = list(vehicle_ids)
        pid = os.getpid() if pid is None else pid
        self.ground = f'{PREFIX}-{pid}-{GROUND}'
        self.names = {vid: f'{PREFIX}-{pid}-{vid}' for vid in self.ids}
        self.made = []
        self._home = None

    def environment(self):
        """Return the environment of every process of the run (:func:`environment`)."""
        return environment()

    def watch_command(self, env):
        """Return how to watch the run: from the ground station's host, with its profile."""
        return (f'sudo ip netns exec {self.ground} env {env} '
                f'FASTRTPS_DEFAULT_PROFILES_FILE={profile_path()} ros2 topic list')

    def address(self, vid):
        """Return vehicle ``vid``'s address."""
        return SUBNET_PREFIX + str(FIRST_VEHICLE_HOST + self.ids.index(vid))

    def port(self, vid):
        """Return the name of vehicle ``vid``'s port on the bridge (in the ground namespace)."""
        return f'v{self.ids.index(vid)}'

    def create(self):
        """Make the namespaces, the bridge and the links (removing stale ones first)."""
        require_root()
        remove_stale()
        try:
            self._add(self.ground)
            g = self.ground
            _ip('-n', g, 'link', 'add', BRIDGE, 'type', 'bridge', 'mcast_snooping', '0')
            _ip('-n', g, 'addr', 'add', f'{GROUND_ADDRESS}/{PREFIX_LENGTH}', 'dev', BRIDGE)
            _ip('-n', g, 'link', 'set', BRIDGE, 'up')
            _ip('-n', g, 'route', 'add', MULTICAST, 'dev', BRIDGE)
            for vid in self.ids:
                ns, port = self.names[vid], self.port(vid)
                self._add(ns)
                _ip('-n', g, 'link', 'add', port, 'type', 'veth', 'peer', 'name', 'eth0',
                    'netns', ns)
                _ip('-n', g, 'link', 'set', port, 'master', BRIDGE)
                _ip('-n', g, 'link', 'set', port, 'up')
                _ip('-n', ns, 'addr', 'add', f'{self.address(vid)}/{PREFIX_LENGTH}', 'dev',
                    'eth0')
                _ip('-n', ns, 'link', 'set', 'eth0', 'up')
                _ip('-n', ns, 'route', 'add', MULTICAST, 'dev', 'eth0')
        except BaseException:
            self.remove()
            raise
        return self

    def _add(self, name):
        _ip('netns', 'add', name)
        self.made.append(name)
        _ip('-n', name, 'link', 'set', 'lo', 'up')

    def enter_ground(self):
        """Move this thread (the orchestrator's main thread) into the ground namespace."""
        self._home = os.open(f'/proc/{os.getpid()}/task/{os.getpid()}/ns/net', os.O_RDONLY)
        _setns(os.path.join(NETNS_DIR, self.ground))

    def leave_ground(self):
        """Move this thread back to the namespace it was in before :meth:`enter_ground`."""
        if self._home is None:
            return
        libc = ctypes.CDLL(None, use_errno=True)
        libc.setns(self._home, CLONE_NEWNET)
        os.close(self._home)
        self._home = None

    def preexec(self, vid):
        """Return a ``preexec_fn`` that moves a child process into vehicle ``vid``'s host."""
        path = os.path.join(NETNS_DIR, self.names[vid])
        return lambda: _setns(path)

    def set_link(self, vid, up):
        """Set vehicle ``vid``'s link up or down (its port on the bridge)."""
        _ip('-n', self.ground, 'link', 'set', self.port(vid), 'up' if up else 'down')

    def remove(self):
        """Remove every namespace of the run (their links and the bridge go with them)."""
        self.leave_ground()
        for name in reversed(self.made):
            _ip('netns', 'del', name, check=False)
        self.made = []
