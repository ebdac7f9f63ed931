"""
How a run lays out its nodes: :func:`layout_for` picks one for the orchestrator.

A layout supplies what differs between one vehicle and several, and nothing else: every
node's parameters and their ``--params-file``, the commands of the processes, and what the
recorder expects (the graph to match, the topics of a step, who starts the run). The run, the
recording and the read-back (:func:`avo_ismc.bag.reader.read_run`) are the same for both.

* :class:`OneVehicle`: the four nodes in the root namespace, one process each; the plant owns
  ``/clock`` and the run (lockstep or realtime).
* :class:`Fleet`: each vehicle's plant, guidance and controller under ``/<id>`` with the
  parameters of :func:`~avo_ismc.ros.orchestration.run_config.fleet_node_parameters`; one
  obstacle publisher serves them all, and in lockstep the lockstep stepper (the run's
  ``/clock`` and end). In realtime each plant runs on its own timer from its own ``~/start``.
  ``processes``: ``node``, every node its own process (3 V + 2); ``vehicle``, one process per
  vehicle with its three nodes in one executor (:mod:`avo_ismc.ros.nodes.vehicle_process`), V + 2;
  ``packed`` (lockstep), the vehicles in as many such processes as there are cores, in order
  (:meth:`Fleet.packs`), ``/pack0``, ``/pack1``, ..., the stepper in the first of them and the
  obstacle publisher in the last (``vehicle_process --with``); ``host``, as ``vehicle``, each
  vehicle's process on a host of its own (:mod:`avo_ismc.ros.orchestration.hosts`).
"""

import sys

from avo_ismc.ros.orchestration.hosts import Hosts, SameHost
from avo_ismc.ros.orchestration.recorder import Recorder, StepProgress
from avo_ismc.ros.orchestration.run_config import (fleet_node_parameters, fleet_params_file,
                                                   node_parameters, params_file, RunConfig)
from avo_ismc.ros.wire import interface
from avo_ismc.ros.wire.node_config import NODES, OBSTACLES, STEPPER, VEHICLE_NODES

NODE_MODULES = {interface.PLANT: 'avo_ismc.ros.nodes.plant_simulator_node',
                interface.OBSTACLES: 'avo_ismc.ros.nodes.obstacle_publisher_node',
                interface.GUIDANCE: 'avo_ismc.ros.nodes.guidance_node',
                interface.CONTROLLER: 'avo_ismc.ros.nodes.velocity_controller_node',
                STEPPER: 'avo_ismc.ros.nodes.lockstep_stepper_node'}
VEHICLE_MODULE = 'avo_ismc.ros.nodes.vehicle_process'


class OneVehicle:
    """The four nodes of one vehicle in the root namespace (module docstring)."""

    def __init__(self, config: RunConfig):
        self.config = config
        #: the vehicles' network hosts (:mod:`~avo_ismc.ros.orchestration.hosts`): this one's
        self.hosts = SameHost()

    def vehicle_of(self, child_name):
        """Return the vehicle of a child process whose loss the run survives (None: none)."""
        return None

    def enter(self, child_name):
        """Return what a child calls to enter its host before it runs (None: stay here)."""
        return None

    def describe(self) -> str:
        """Name the vehicles, for the run's first line."""
        return 'one vehicle'

    def parameters(self, scenario_copy) -> dict:
        """Return every node's parameters, ``{node: {parameter: value}}``."""
        return node_parameters(self.config, scenario_copy)

    def params_file(self, parameters) -> dict:
        """Return the ``--params-file`` content of :meth:`parameters`."""
        return params_file(parameters)

    def recorder(self, writer, parameters) -> Recorder:
        """Return the recorder, with the graph it waits for and the topics of a step."""
        sc = self.config.scenario
        progress = None if self.config.realtime else StepProgress(
            sc.params.simulation.dt_s, interface.topic_periods(parameters, len(sc.obstacles)),
            len(sc.obstacles), lookahead_steps=parameters[OBSTACLES]['lookahead_steps'])
        return Recorder(writer, self.config.realtime, progress)

    def commands(self, params_path) -> dict:
        """``{child name: command}`` of the processes to start."""
        return {name: [sys.executable, '-m', NODE_MODULES[name], '--ros-args',
                       '--params-file', params_path] for name in NODES}


class Fleet(OneVehicle):
    """Several vehicles under their namespaces (module docstring)."""

    def __init__(self, config: RunConfig):
        super().__init__(config)
        if config.processes == 'host':
            self.hosts = Hosts(self.ids())

    def enter(self, child_name):
        """Return the ``preexec_fn`` that moves a vehicle's process onto its host (or None)."""
        vid = self.vehicle_of(child_name)
        return None if vid is None else self.hosts.preexec(vid)

    def describe(self):
        """Name the vehicles and the process layout."""
        return f'{len(self.config.scenario.vehicles)} vehicles ({self.config.processes} processes)'

    def parameters(self, scenario_copy):
        """Return every node's parameters, ``{full node name: {parameter: value}}``."""
        return fleet_node_parameters(self.config, scenario_copy)

    def params_file(self, parameters):
        """Return the ``--params-file`` content of :meth:`parameters` (full names)."""
        return fleet_params_file(parameters)

    def ids(self):
        """Return the vehicles' ids."""
        return [v.id for v in self.config.scenario.vehicles]

    def recorder(self, writer, parameters):
        """
        Return the recorder of the fleet's graph.

        Lockstep: a step holds every vehicle's topics; the stepper starts and ends the run.
        Realtime: every plant starts on its ``~/start``, and the run ends once every plant has
        reached its target (or the time limit).
        """
        sc, ids = self.config.scenario, self.ids()
        graph = interface.fleet_graph(ids, self.config.realtime)
        if self.config.realtime:
            return Recorder(writer, True, None, graph=graph,
                            starters=[(interface.ROOT + vid, interface.PLANT) for vid in ids],
                            finishers=[self.status_topic(vid) for vid in ids])
        # the periods of the periodic topics, from one vehicle's nodes and the shared ones
        by_node = {name: parameters[f'/{ids[0]}/{name}'] for name in VEHICLE_NODES}
        by_node[OBSTACLES] = parameters[f'/{OBSTACLES}']
        progress = StepProgress(sc.params.simulation.dt_s,
                                interface.topic_periods(by_node, len(sc.obstacles)),
                                len(sc.obstacles), n_vehicles=len(sc.vehicles),
                                lookahead_steps=by_node[OBSTACLES]['lookahead_steps'])
        return Recorder(writer, False, progress, graph=graph,
                        starters=[(interface.ROOT, STEPPER)])

    @staticmethod
    def status_topic(vid):
        """Return the full name of vehicle ``vid``'s ``plant/status``."""
        return interface.vehicle_topic_name('plant_status', vid)

    def packs(self):
        """
        ``packed``: the vehicles of each process, in order, as many processes as cores.

        The sizes differ by one at most: 8 vehicles on 2 cores are v00-v03 and v04-v07.
        """
        ids = self.ids()
        n = min(len(ids), self.config.core_count)
        return [ids[k * len(ids) // n:(k + 1) * len(ids) // n] for k in range(n)]

    def vehicle_of(self, child_name):
        """Return the vehicle id of a child process (None: a shared node, or a pack)."""
        head = child_name.strip('/').split('/')[0]
        return head if head in self.ids() else None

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
        out = {f'/{name}': [sys.executable, '-m', NODE_MODULES[name]] + tail
               for name in shared_nodes}
        if self.config.realtime:        # the obstacles start with the first vehicle
            out[f'/{OBSTACLES}'] += ['-r', f'{interface.topic("plant_status").name}:='
                                     f'{self.status_topic(self.ids()[0])}']
        for vid in self.ids():
            if self.config.processes == 'node':
                for name in VEHICLE_NODES:
                    out[f'/{vid}/{name}'] = ([sys.executable, '-m', NODE_MODULES[name]] + tail
                                             + ['-r', f'__ns:=/{vid}'] + shared)
            else:
                out[f'/{vid}'] = [sys.executable, '-m', VEHICLE_MODULE, vid] + tail + shared
        return out


def layout_for(config: RunConfig) -> OneVehicle:
    """Return the layout of ``config``'s scenario: :class:`Fleet` if it lists its vehicles."""
    return Fleet(config) if config.scenario.vehicles else OneVehicle(config)
