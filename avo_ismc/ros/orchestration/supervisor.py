"""
Process supervision for the orchestrator: domain ids, child processes, signals. No rclpy.

* :func:`acquire_domain_id` holds a lock file per ``ROS_DOMAIN_ID`` and checks that the domain's
  discovery port is free, so two runs at once never share a domain.
* :class:`Child` is one node process with its log file; it dies with the orchestrator
  (``PR_SET_PDEATHSIG``).
* :func:`stop_children` stops them with SIGINT, then SIGTERM, then SIGKILL after timeouts.
* :class:`Interrupts` counts SIGINT and SIGTERM. Its handler only counts: the run looks at the
  count at safe points (never in the middle of writing the bag). A second one means "stop now":
  :func:`stop_children` then kills at once.
"""

import ctypes
import fcntl
import os
import signal
import socket
import subprocess
import tempfile
import time

DOMAIN_RANGE = range(1, 102)      # the ids a run picks by itself (0 is left to the user)
#: the ids a user may ask for: every id whose Fast DDS ports are valid on Linux
REQUESTABLE_DOMAINS = range(0, 102)
STOP_TIMEOUTS_S = (5.0, 3.0)      # after SIGINT, after SIGTERM; then SIGKILL
POLL_S = 0.02


class RunError(RuntimeError):
    """A run that could not be completed; the message says why."""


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


class Interrupts:
    """Count SIGINT and SIGTERM while installed; the handler does nothing else."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.count = 0
        self._previous = {}

    def _handler(self, _signum, _frame):
        self.count += 1

    def install(self):
        """Take over SIGINT and SIGTERM (from the main thread)."""
        for sig in self.SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def release(self):
        """Give the signals back: Ctrl-C raises KeyboardInterrupt again."""
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous = {}

    @property
    def stop(self):
        """Whether a stop was asked for."""
        return self.count >= 1

    @property
    def kill(self):
        """Whether a second signal asked to stop at once."""
        return self.count >= 2


_CLOCK_TICK_S = 1.0 / os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid='self'):
    """User + system CPU time of a process so far [s] (from /proc/<pid>/stat), or NaN."""
    try:
        with open(f'/proc/{pid}/stat', 'rb') as f:
            fields = f.read().rsplit(b')', 1)[1].split()
    except OSError:
        return float('nan')
    # after the command name: state(0) ... utime(11) stime(12)
    return (int(fields[11]) + int(fields[12])) * _CLOCK_TICK_S


def _die_with_parent():
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG


class Child:
    """One node process, its log file and its name."""

    def __init__(self, name, cmd, env, log_path, enter=None):
        """``enter``: a function the child calls before it executes ``cmd`` (its host)."""
        self.name = name
        self.log_path = log_path
        self._log = open(log_path, 'wb')
        #: the last signal :func:`stop_children` sent it (None: never signalled)
        self.stopped_by = None
        self.proc = subprocess.Popen(cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     preexec_fn=_die_with_parent if enter is None
                                     else lambda: (_die_with_parent(), enter()))

    def alive(self):
        """Whether the process still runs."""
        return self.proc.poll() is None

    def cpu_seconds(self):
        """CPU time the process has used so far [s] (NaN once it is gone)."""
        return cpu_seconds(self.proc.pid)

    def signal(self, sig):
        """Send ``sig`` if the process still runs (also used by the faults)."""
        try:
            self.proc.send_signal(sig)
        except ProcessLookupError:
            pass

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


def check_children(children):
    """Raise :class:`RunError` naming the first child that has exited, with its last output."""
    for c in children:
        if not c.alive():
            raise RunError(f'node {c.name} died (exit code {c.proc.returncode}); its last '
                           f'output:\n{c.tail()}')


def stop_children(children, timeouts=STOP_TIMEOUTS_S, interrupts=None):
    """
    SIGINT, then SIGTERM, then SIGKILL, each after a timeout; wait for every child.

    With ``interrupts``, a second signal during the wait kills the rest at once. Return the
    children that SIGINT did not stop, as ``[(name, the signal that did)]``.
    """
    for sig, timeout in ((signal.SIGINT, timeouts[0]), (signal.SIGTERM, timeouts[1]),
                         (signal.SIGKILL, 5.0)):
        if interrupts is not None and interrupts.kill:
            sig = signal.SIGKILL
        running = [c for c in children if c.alive()]
        if not running:
            break
        for c in running:
            c.signal(sig)
            c.stopped_by = sig
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and any(c.alive() for c in running):
            if sig != signal.SIGKILL and interrupts is not None and interrupts.kill:
                break
            time.sleep(POLL_S)
    for c in children:
        try:
            c.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            pass
        c.close()
    return [(c.name, signal.Signals(c.stopped_by).name) for c in children
            if c.stopped_by not in (None, signal.SIGINT)]
