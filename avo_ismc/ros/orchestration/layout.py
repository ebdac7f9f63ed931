"""
How a run lays out its nodes in processes (and hosts): :class:`Layout`.

One vehicle is a fleet of one. Each vehicle's plant, guidance and controller run in its
namespace (:func:`~avo_ismc.ros.wire.interface.vehicle_namespaces`: the root for one vehicle,
``/<id>`` for each of several) with the parameters of
:func:`~avo_ismc.ros.orchestration.run_config.node_parameters`; one obstacle publisher serves
them all, and in lockstep the lockstep stepper is the run's ``/clock`` and end. In realtime
each plant runs on its own timer from its own ``~/start``. The layout supplies the commands of
the processes and what the recorder expects (the graph to match, the topics of a step, who
starts and who ends the run); the run, the recording and the read-back
(:func:`avo_ismc.bag.reader.read_run`) do not depend on it.

``processes`` (several vehicles): ``node``, every node its own process (3 V + 2, the only
layout of one vehicle); ``vehicle``, one process per vehicle with its three nodes in one
executor (:mod:`avo_ismc.ros.nodes.vehicle_process`), V + 2; ``packed`` (lockstep), the vehicles
in as many such processes as there are cores, in order (:meth:`Layout.packs`), ``/pack0``,
``/pack1``, ..., the stepper in the first of them and the obstacle publisher in the last
(``vehicle_process --with``); ``host``, as ``vehicle``, each vehicle's process on a host of its
own (:mod:`avo_ismc.ros.orchestration.hosts`).
"""

import sys

from avo_ismc.ros.orchestration.hosts import Hosts, SameHost
from avo_ismc.ros.orchestration.recorder import Recorder, StepProgress
from avo_ismc.ros.orchestration.run_config import node_parameters, params_file, RunConfig
from avo_ismc.ros.wire import interface
from avo_ismc.ros.wire.node_config import OBSTACLES, STEPPER, VEHICLE_NODES

NODE_MODULES = {interface.PLANT: 'avo_ismc.ros.nodes.plant_simulator_node',
                interface.OBSTACLES: 'avo_ismc.ros.nodes.obstacle_publisher_node',
                interface.GUIDANCE: 'avo_ismc.ros.nodes.guidance_node',
                interface.CONTROLLER: 'avo_ismc.ros.nodes.velocity_controller_node',
                STEPPER: 'avo_ismc.ros.nodes.lockstep_stepper_node'}
VEHICLE_MODULE = 'avo_ismc.ros.nodes.vehicle_process'


class Layout:
    """The vehicles of a run in their namespaces, and their processes (module docstring)."""

    def __init__(self, config: RunConfig):
        self.config = config
        self.ids = [v.id for v in config.scenario.vehicles]
        self.namespaces = interface.vehicle_namespaces(self.ids)
        #: the vehicles' network hosts (:mod:`~avo_ismc.ros.orchestration.hosts`)
        self.hosts = Hosts(self.ids) if config.processes == 'host' else SameHost()

    def enter(self, child_name):
        """Return the ``preexec_fn`` that moves a vehicle's process onto its host (or None)."""
        vid = self.vehicle_of(child_name)
        return None if vid is None else self.hosts.preexec(vid)

    def describe(self):
        """Name the vehicles and the process layout."""
        n = len(self.ids)
        return f'{n} vehicle{"s" if n > 1 else ""} ({self.config.processes} processes)'

    def parameters(self, scenario_copy):
        """Return every node's parameters, ``{full node name: {parameter: value}}``."""
        return node_parameters(self.config, scenario_copy)

    def params_file(self, parameters):
        """Return the ``--params-file`` content of :meth:`parameters` (full names)."""
        return params_file(parameters)

    def recorder(self, writer, parameters):
        """
        Return the recorder of the run's graph.

        Lockstep: a step holds every vehicle's topics; the stepper starts and ends the run.
        Realtime: every plant starts on its ``~/start``, and the run ends once every plant has
        reached its target (or the time limit).
        """
        sc, ids = self.config.scenario, self.ids
        graph = interface.run_graph(ids, self.config.realtime)
        if self.config.realtime:
            return Recorder(writer, True, None, graph=graph,
                            starters=[(ns, interface.PLANT) for ns in self.namespaces],
                            finishers=[self.status_topic(vid) for vid in ids])
        # the periods of the periodic topics, from one vehicle's nodes and the shared ones
        by_node = {name: parameters[interface.full_name(self.namespaces[0], name)]
                   for name in VEHICLE_NODES}
        by_node[OBSTACLES] = parameters[interface.full_name(interface.ROOT, OBSTACLES)]
        progress = StepProgress(sc.params.simulation.dt_s,
                                interface.topic_periods(by_node, len(sc.obstacles)),
                                len(sc.obstacles), n_vehicles=len(ids),
                                lookahead_steps=by_node[OBSTACLES]['lookahead_steps'])
        return Recorder(writer, False, progress, graph=graph,
                        starters=[(interface.ROOT, STEPPER)])

    def status_topic(self, vid):
        """Return the full name of vehicle ``vid``'s ``plant/status``."""
        return interface.namespaced('plant_status', self.namespaces[self.ids.index(vid)])

    def packs(self):
        """
        ``packed``: the vehicles of each process, in order, as many processes as cores.

        The sizes differ by one at most: 8 vehicles on 2 cores are v00-v03 and v04-v07.
        """
        ids = self.ids
        n = min(len(ids), self.config.core_count)
        return [ids[k * len(ids) // n:(k + 1) * len(ids) // n] for k in range(n)]

    def vehicle_of(self, child_name):
        """
        Return the vehicle of a child process whose loss the run survives (None: none).

        A vehicle of several, by its namespace; not a shared node, a pack or a fleet of one.
        """
        head = child_name.strip('/').split('/')[0]
        return head if interface.full_name(interface.ROOT, head) in self.namespaces else None

    def commands(self, params_path):
        """
        Return the commands of the shared nodes, then each vehicle's process or nodes.

        ``packed`` (lockstep only): the packs' commands alone, the stepper hosted by the first
        and the obstacle publisher by the last.
        """
        tail = ['--ros-args', '--params-file', params_path]
        # the vehicles' nodes take the shared obstacle topics from the root namespace
        shared = [arg for t in interface.TOPICS if t.publisher == OBSTACLES
                  for arg in ('-r', f'{t.name}:=/{t.name}')]
        if self.config.processes == 'packed':
            packs = self.packs()
            hosted = [[] for _ in packs]
            hosted[0].append(STEPPER)
            hosted[-1].append(OBSTACLES)
            return {f'/pack{k}': ([sys.executable, '-m', VEHICLE_MODULE, *pack]
                                  + [a for name in hosted[k] for a in ('--with', name)]
                                  + tail + shared)
                    for k, pack in enumerate(packs)}
        shared_nodes = (OBSTACLES,) if self.config.realtime else (OBSTACLES, STEPPER)
        out = {interface.full_name(interface.ROOT, name):
               [sys.executable, '-m', NODE_MODULES[name]] + tail for name in shared_nodes}
        if self.config.realtime:        # the obstacles start with the first vehicle
            out[interface.full_name(interface.ROOT, OBSTACLES)] += [
                '-r', f'{interface.topic("plant_status").name}:='
                f'{interface.namespaced("plant_status", self.namespaces[0])}']
        for vid, ns in zip(self.ids, self.namespaces):
            moved = [] if ns == interface.ROOT else ['-r', f'__ns:={ns}']
            if self.config.processes == 'node':
                for name in VEHICLE_NODES:
                    out[interface.full_name(ns, name)] = (
                        [sys.executable, '-m', NODE_MODULES[name]] + tail + moved + shared)
            else:
                out[ns] = [sys.executable, '-m', VEHICLE_MODULE, vid] + tail + shared
        return out
