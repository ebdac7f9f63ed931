"""
An orchestrated run as an API: :func:`run` starts the nodes, records the run, summarises.

The ``orchestrator`` command is a thin layer over it
(:mod:`avo_ismc.ros.orchestration.orchestrator`). One vehicle is a fleet of one: the run's layout
(:mod:`avo_ismc.ros.orchestration.layout`) gives the nodes' parameters, the commands, the
recorder's expectations and the hosts (:class:`~avo_ismc.ros.orchestration.hosts.Hosts`, or
this machine's :class:`~avo_ismc.ros.orchestration.hosts.SameHost`, whose steps do nothing). A
run goes through named phases (``_bag_phase``, ``_children_phase``, ``_graph_phase``,
``_run_phase``, ``_end_phase``); its children come from an injectable ``spawn``, so that a unit
test drives the phases without processes or DDS (``test/test_run_phases.py``). It:

1. takes a ``ROS_DOMAIN_ID`` of its own
   (:func:`~avo_ismc.ros.orchestration.supervisor.acquire_domain_id`) and localhost-only discovery,
   which the children inherit;
2. lays out the bag directory: the bag, ``scenario.yaml``, ``run_params.yaml`` (every
   parameter of every node, :func:`~avo_ismc.ros.orchestration.run_config.node_parameters`) and
   ``logs/``; the scenario, the parameters, the method and the package version also go into the bag
   as an MCAP metadata record, which :func:`avo_ismc.bag.reader.read_run` reads;
3. starts the recorder and the nodes, waits until every publisher/subscriber pair of the
   interface is in the graph, and starts step 0 through the ``~/start`` of the lockstep stepper
   (realtime: the clock, through every plant's);
4. records until the stepper (realtime: every plant) reports the end of the run (and, in
   lockstep, the final step is completely recorded), the time limit (realtime), a signal, a
   dead node, or a stall;
5. stops the children, closes the bag, and summarises the run from the bag as read back
   (:func:`avo_ismc.bag.reader.read_run`, :func:`avo_ismc.core.metrics.summarize`).
"""

import contextlib
from dataclasses import dataclass
import datetime
import os
import sys
import time
from typing import Optional

import yaml

from avo_ismc import __version__
from avo_ismc.bag.recording import BagWriter, FAULTS_METADATA, RUN_METADATA
from avo_ismc.core.method import get_method
from avo_ismc.core.metrics import format_summary, RunSummary, summarize
from avo_ismc.core.scenario import save_scenario, scenario_to_dict
from avo_ismc.ros.nodes.common import make_executor, spin_for
from avo_ismc.ros.orchestration import report
from avo_ismc.ros.orchestration.faults import FaultPlan
from avo_ismc.ros.orchestration.layout import Layout
from avo_ismc.ros.orchestration.run_config import run_directory, RunConfig
from avo_ismc.ros.orchestration.supervisor import (acquire_domain_id, check_children, Child,
                                                   cpu_seconds, Interrupts, RunError,
                                                   stop_children, STOP_TIMEOUTS_S)

__all__ = ['run', 'Run', 'RunOutcome']
MATCH_TIMEOUT_S = 60.0
STALL_TIMEOUT_S = 60.0
FINAL_TIMEOUT_S = 10.0
SPIN_S = 0.02
KILLED = 'killed by a second signal'
_HOSTS_USED = False         # whether this process ran a host run (see Run.execute)


@dataclass
class RunOutcome:
    """The result of a run: exit code, bag directory, the failure if any, the summary."""

    code: int
    bag_dir: Optional[str]
    failure: Optional[str]
    summary: Optional[RunSummary]
    cpu_s: Optional[dict] = None        # CPU seconds of each process while the run stepped


def run_metadata(config: RunConfig, parameters) -> dict:
    """Return the MCAP metadata record of a run (string keys and values)."""
    return {'package_version': __version__, 'method': config.method, 'mode': config.mode,
            'scenario_source': config.scenario_source,
            'scenario': yaml.safe_dump(scenario_to_dict(config.scenario), sort_keys=False),
            'node_parameters': yaml.safe_dump(parameters, sort_keys=False),
            'recorded_at': datetime.datetime.now(datetime.timezone.utc).isoformat()}


#: the Fast DDS profiles' environment variables (Fast DDS 2.x, 3.x)
DDS_PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
RECORDER_PROFILE_FILE = 'fastdds_recorder.xml'


@contextlib.contextmanager
def recorder_profile():
    """
    Give the recorder's participant ``config/fastdds_recorder.xml``, and not the children.

    Only where no profile is set (the host layout's, or the user's), and while the recorder's
    participant is made: its announcements then cover the nodes' start (the file says why).
    """
    from avo_ismc.core.scenario import config_file
    path = config_file(RECORDER_PROFILE_FILE)
    if path is None or any(os.environ.get(key) for key in DDS_PROFILE_VARIABLES):
        yield
        return
    try:
        os.environ.update({key: path for key in DDS_PROFILE_VARIABLES})
        yield
    finally:
        for key in DDS_PROFILE_VARIABLES:
            os.environ.pop(key, None)


class Run:
    """One orchestrated run; see the module docstring. Call :meth:`execute`."""

    def __init__(self, config: RunConfig, interrupts: Interrupts, out=sys.stdout,
                 err=sys.stderr, spawn=Child):
        self.config, self.interrupts, self.out, self.err = config, interrupts, out, err
        #: starts a child: ``spawn(name, command, env, log path, preexec) -> Child``
        self.spawn = spawn
        self.layout = Layout(config)
        self.children = []
        self.wall_started = self.wall_ended = time.monotonic()
        self.cpu_s = None
        self.hosts = self.layout.hosts       # the vehicles' network hosts (or this one)
        self.faults = None                   # the FaultPlan of a run that rehearses faults
        self.lost = {}                       # vehicle id -> why it was lost
        self._gone = set()                   # the children whose exit is accounted for
        self.counts = {}                     # messages recorded per topic

    def _print(self, text, err=False):
        print(text, file=self.err if err else self.out, flush=True)

    def execute(self) -> RunOutcome:
        """Run to the end; return the outcome (see :class:`RunOutcome`)."""
        global _HOSTS_USED
        config = self.config
        if _HOSTS_USED:
            raise RunError('this process already ran a --processes host run: Fast DDS keeps '
                           "the ground namespace's interfaces for the life of a process, so "
                           'another run here would not be found; start it in a new process')
        _HOSTS_USED = self.hosts.separate
        domain_id, _lock = acquire_domain_id(config.domain_id)
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        discovery = config.discovery_range.upper()
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery
        # the host layout's DDS settings, for this run only (a later run in this process
        # must not inherit UDPv4 only)
        host_env = self.hosts.environment()
        before = {key: os.environ.get(key) for key in host_env}
        if host_env:
            os.environ.update(host_env)
            discovery = os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']
        bag_dir = run_directory(config, domain_id)
        os.makedirs(config.output_dir, exist_ok=True)
        try:
            self.hosts.create()
            failure = self._bag_phase(bag_dir, domain_id, discovery)
        finally:
            self.hosts.remove()
            for key, value in before.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value
        self.interrupts.release()       # the bag is closed: Ctrl-C may interrupt from here on
        if self.interrupts.kill:
            failure = KILLED
        if failure == KILLED:
            self._print(f'run failed: {failure}', err=True)
            self._print(f'bag: {bag_dir}')
            return RunOutcome(130, bag_dir, failure, None)
        if self.interrupts.stop and failure is None:
            failure = 'interrupted'
        if self.lost and failure is None:
            failure = 'lost ' + '; '.join(f'{v} ({why})' for v, why in self.lost.items())
        summary = self._report(bag_dir)
        counts = self.counts
        self._print(f'recorded {sum(counts.values())} messages: '
                    + ', '.join(f'{k} {v}' for k, v in counts.items()))
        if failure:
            self._print(f'run failed: {failure}', err=True)
        self._print(f'bag: {bag_dir}')
        return RunOutcome(1 if failure else 0, bag_dir, failure, summary, self.cpu_s)

    # ------------------------------------------------------------------ the phases
    # bag: the directory, the scenario copy, the parameters and the run record; then, in one
    # ROS context, children: the nodes' processes; graph: every endpoint matched, every input
    # ready, the start; run: record until the end; end: stop the children, close the context
    def _bag_phase(self, bag_dir, domain_id, discovery):
        """Record the run into its bag directory; return the failure (None: complete)."""
        config = self.config
        with BagWriter(bag_dir) as writer:
            scenario_copy = os.path.join(bag_dir, 'scenario.yaml')
            save_scenario(config.scenario, scenario_copy,
                          note=f'copy of {config.scenario_source}')
            parameters = self.layout.parameters(scenario_copy)
            params_path = os.path.join(bag_dir, 'run_params.yaml')
            with open(params_path, 'w', encoding='utf-8') as f:
                yaml.safe_dump(self.layout.params_file(parameters), f, sort_keys=False)
            writer.add_metadata(RUN_METADATA, run_metadata(config, parameters))
            self._print(f'run: {get_method(config.method).label}, {self.layout.describe()}, '
                        f'{len(config.scenario.obstacles)} obstacles, '
                        f'{config.rate_description()}, ROS_DOMAIN_ID={domain_id}')
            watch = self.hosts.watch_command(
                f'ROS_DOMAIN_ID={domain_id} ROS_AUTOMATIC_DISCOVERY_RANGE={discovery}')
            self._print(f'watch it from another terminal: {watch}'
                        + ('' if config.realtime else '; its clock is /clock (use_sim_time)'))
            failure = self._ros_phases(writer, bag_dir, parameters, params_path, domain_id)
            if self.faults is not None and self.faults.events:
                writer.add_metadata(FAULTS_METADATA, {
                    'events': yaml.safe_dump([[round(t, 3), text]
                                              for t, text in self.faults.events]),
                    'lost': yaml.safe_dump(self.lost)})
            self.counts = writer.counts()
        return failure

    def _report(self, bag_dir):
        """Print the summary read back from the bag; return it (None if unreadable)."""
        config = self.config
        summary, rec = self._summary(bag_dir)
        if summary is not None:
            self._print(format_summary(summary, get_method(config.method).label))
            wall = self.wall_ended - self.wall_started
            if not config.realtime:
                simulated = summary.steps * config.scenario.params.simulation.dt_s
                self._print(f'  speed                 : {summary.steps} steps in {wall:.1f} s '
                            f'wall ({simulated / max(wall, 1e-9):.2f}x real time)')
            self._print(report.cpu_line(self.cpu_s, config.realtime, summary.steps, wall))
            for line in report.deadline_lines(rec.recording.deadlines):
                self._print(line)
        for t, text in self.faults.events if self.faults is not None else ():
            self._print(f'  fault at {t:6.2f} s     : {text}')
        for vid, why in self.lost.items():
            self._print(f'  lost                  : {vid}: {why}')
        return summary

    def _ros_phases(self, writer, bag_dir, parameters, params_path, domain_id):
        """Run the children, graph, run and end phases, in the run's ROS context."""
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        self.hosts.enter_ground()       # the recorder is on the ground station's host
        recorder = executor = None
        try:
            with recorder_profile():
                rclpy.init(domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
                recorder = self.layout.recorder(writer, parameters)
            if self.config.waypoints:
                from avo_ismc.ros.orchestration.waypoints import WaypointFeeder
                feeder = WaypointFeeder(recorder.node, self.config.waypoints,
                                        self.config.scenario.params.simulation.target_tolerance_m)
                recorder.on_odom = feeder.on_odom
            executor = make_executor()
            executor.add_node(recorder.node)
            self._children_phase(bag_dir, params_path)
            return self._graph_phase(executor, recorder) or self._run_phase(executor, recorder)
        except RunError as exc:
            return str(exc)
        finally:
            self._end_phase(executor, recorder)

    def _end_phase(self, executor, recorder):
        """Stop the children (SIGINT, then harder), the executor and the recorder."""
        import rclpy
        self.wall_ended = time.monotonic()
        if self.faults is not None:
            self.faults.restore()   # a stopped vehicle continues, to stop on SIGINT
        if self.interrupts.stop and not self.interrupts.kill:
            self._print(f'interrupted: stopping the nodes (SIGINT, SIGTERM after '
                        f'{STOP_TIMEOUTS_S[0]:.0f} s); a second Ctrl-C kills them at once',
                        err=True)
        for name, sig in stop_children(self.children, interrupts=self.interrupts):
            self._print(f'{name} did not stop on SIGINT within {STOP_TIMEOUTS_S[0]:.0f} s:'
                        f' stopped by {sig}', err=True)
        # the executor goes before the node it spins: the events executor holds callbacks
        # on the node's subscriptions, which DDS may still call as the peers go away
        if executor is not None:
            executor.shutdown(timeout_sec=0)
        if recorder is not None:
            recorder.destroy()
        rclpy.try_shutdown()
        self.hosts.leave_ground()

    def _children_phase(self, bag_dir, params_path):
        """Start the layout's processes, each logging to ``logs/<name>.log``."""
        log_dir = os.path.join(bag_dir, 'logs')
        os.makedirs(log_dir, exist_ok=True)
        env = dict(os.environ)
        for name, cmd in self.layout.commands(params_path).items():
            log = os.path.join(log_dir, name.strip('/').replace('/', '.') + '.log')
            self.children.append(self.spawn(name, cmd, env, log, self.layout.enter(name)))
        if self.config.faults:
            self.faults = FaultPlan(self.config.faults, self._signal_vehicle,
                                    self.hosts.set_link)

    def _signal_vehicle(self, vid, sig):
        """Send ``sig`` to every process of vehicle ``vid``."""
        for c in self.children:
            if self.layout.vehicle_of(c.name) == vid:
                c.signal(sig)

    def _check_children(self, recorder=None):
        """
        Raise :class:`RunError` naming a child that has exited.

        In a realtime fleet (with ``recorder``) a vehicle's dead process loses that vehicle
        instead: the others fly on, and the run no longer waits for it.
        """
        for c in self.children:
            if c.alive() or c.name in self._gone:
                continue
            vid = self.layout.vehicle_of(c.name) if recorder is not None else None
            if vid is None or not self.config.realtime:
                check_children([c])
            self._gone.add(c.name)
            if vid not in self.lost:
                self.lost[vid] = f'node {c.name} died (exit code {c.proc.returncode})'
                self._print(f'vehicle {vid} lost: {self.lost[vid]}; the others fly on',
                            err=True)
                recorder.lose(self.layout.status_topic(vid))
        if recorder is not None and self.lost and len(self.lost) == len(self.layout.ids):
            raise RunError('every vehicle is lost: ' + '; '.join(self.lost.values()))

    def _spin_until(self, executor, ready, timeout_s, what):
        deadline = time.monotonic() + timeout_s
        while not ready():
            if self.interrupts.stop:
                return False
            check_children(self.children)
            spin_for(executor, SPIN_S)
            if time.monotonic() > deadline:
                raise RunError(f'{what() if callable(what) else what} within {timeout_s:.0f} s')
        return True

    def _spin_until_none(self, executor, pending, what):
        """Spin until ``pending()`` returns an empty list; the error names what is left."""
        left = ['(not checked yet)']

        def done():
            left[:] = pending()
            return not left
        return self._spin_until(executor, done, MATCH_TIMEOUT_S,
                                lambda: f'{what}: ' + ', '.join(left))

    def _graph_phase(self, executor, recorder):
        """
        Wait until the graph is matched and the inputs ready, then start the run.

        Return None once started, or why not (an interrupt); raise RunError on a timeout.
        """
        from std_srvs.srv import Trigger
        if not self._spin_until_none(executor, recorder.missing_endpoints,
                                     'endpoints not matched'):
            return 'interrupted before the start'
        # realtime has no stepper to wait for late inputs: every node must have each one
        if self.config.realtime and not self._spin_until_none(
                executor, recorder.unready_inputs, 'inputs without a publisher'):
            return 'interrupted before the start'
        # both modes start on the ~/start of the starters (every plant of a realtime fleet,
        # called together) once everything is matched
        clients = recorder.start_clients
        names = [f'{ns.rstrip("/")}/{name}' for ns, name in recorder.starters]
        waiting = lambda: 'start service not available: ' + ', '.join(  # noqa: E731
            n for n, c in zip(names, clients) if not c.service_is_ready())
        if not self._spin_until(executor, lambda: all(c.service_is_ready() for c in clients),
                                MATCH_TIMEOUT_S, waiting):
            return 'interrupted before the start'
        futures = [c.call_async(Trigger.Request()) for c in clients]
        if not self._spin_until(executor, lambda: all(f.done() for f in futures),
                                MATCH_TIMEOUT_S, 'no answer of a start service'):
            return 'interrupted before the start'
        for name, future in zip(names, futures):
            if not future.result().success:
                raise RunError(f'{name} refused to start: {future.result().message}')
        return None

    def _run_phase(self, executor, recorder):
        """Record until the run ends; return the failure (None: complete)."""
        self.wall_started = started = time.monotonic()
        recorder.last_message_s = started
        before = self._cpu()
        try:
            return self._step(executor, recorder, started)
        finally:
            after = self._cpu()
            self.cpu_s = {name: after[name] - before[name] for name in before}

    def _cpu(self):
        """CPU seconds so far of each child and of the orchestrator (the recorder)."""
        out = {c.name: c.cpu_seconds() for c in self.children}
        out['recorder'] = cpu_seconds()
        return out

    def _step(self, executor, recorder, started):
        done_at = None
        while True:
            spin_for(executor, SPIN_S)
            if self.interrupts.stop:
                return None
            now = time.monotonic()
            if self.faults is not None:
                for t, text in self.faults.poll(now - started):
                    self._print(f'fault at {t:.2f} s: {text}')
            self._check_children(recorder)
            if self.config.realtime and now - started >= self.config.time_limit:
                return None
            if recorder.final_ns is not None:
                done_at = done_at or now
                if recorder.done():
                    return None
                if now - done_at > FINAL_TIMEOUT_S:
                    return (f'the final step was not completely recorded within '
                            f'{FINAL_TIMEOUT_S:.0f} s')
            if recorder.seconds_since_message() > STALL_TIMEOUT_S:
                raise RunError(f'no message for {STALL_TIMEOUT_S:.0f} s: the run stalled')

    def _summary(self, bag_dir):
        from avo_ismc.bag.reader import read_run
        try:
            rec = read_run(bag_dir)
        except Exception as exc:       # an unreadable bag is itself the failure to report
            self._print(f'could not read back the bag: {exc}', err=True)
            return None, None
        if len(rec.t) == 0:
            return None, rec
        rec.wall_time_s = self.wall_ended - self.wall_started
        return summarize(rec), rec


def run(config: RunConfig, interrupts: Interrupts = None, out=sys.stdout,
        err=sys.stderr) -> RunOutcome:
    """
    Run ``config`` to the end (module docstring); return its outcome.

    ``interrupts`` counts the signals that stop the run; by default SIGINT and SIGTERM are
    taken over for the duration of the run (which must then be in the main thread).
    """
    interrupts = interrupts or Interrupts().install()
    try:
        return Run(config, interrupts, out, err).execute()
    finally:
        interrupts.release()
