"""
An orchestrated lockstep run of several vehicles: :class:`FleetRun`, a :class:`~.run.Run`.

What changes from one vehicle:

* each vehicle's plant, guidance and controller run under ``/<id>`` with the parameters of
  :func:`~avo_ismc.ros.run_config.fleet_node_parameters`; one obstacle publisher and the
  lockstep stepper (the run's ``/clock`` and end) serve them all;
* ``processes``: ``node``, every node its own process (3 V + 2 processes); ``vehicle``, one
  process per vehicle with its three nodes in one executor
  (:mod:`avo_ismc.ros.vehicle_process`), V + 2 processes;
* the recorder records the fleet's graph (:func:`~avo_ismc.ros.interface.fleet_graph`) into
  one bag and counts each step with every vehicle's topics;
* the summary is read back from the bag (:func:`avo_ismc.fleet_bag.read_fleet_run`) and
  printed per vehicle, with the pairwise clearance.
"""

import sys

from avo_ismc.core.method import get_method
from avo_ismc.fleet_analysis import fleet_metrics_of, format_fleet_summary
from avo_ismc.ros import interface, report
from avo_ismc.ros.node_config import OBSTACLES, STEPPER, VEHICLE_NODES
from avo_ismc.ros.recorder import Recorder, StepProgress
from avo_ismc.ros.run_config import fleet_node_parameters, fleet_params_file
from avo_ismc.ros.single_run import NODE_MODULES, Run

STEPPER_MODULE = 'avo_ismc.ros.lockstep_stepper_node'
VEHICLE_MODULE = 'avo_ismc.ros.vehicle_process'


class FleetRun(Run):
    """One orchestrated run of several vehicles; see the module docstring."""

    def _what(self):
        fleet = self.config.scenario.fleet()
        return f'{len(fleet)} vehicles ({self.config.processes} processes)'

    def _parameters(self, scenario_copy):
        return fleet_node_parameters(self.config, scenario_copy)

    def _params_file(self, parameters):
        return fleet_params_file(parameters)

    def _vehicles(self):
        return [(v.id, get_method(v.method or self.config.method).filtered)
                for v in self.config.scenario.fleet()]

    def _recorder(self, writer, parameters):
        sc = self.config.scenario
        first = sc.fleet()[0].id
        # the periods of the periodic topics, from one vehicle's nodes and the shared ones
        by_node = {name: parameters[f'/{first}/{name}'] for name in VEHICLE_NODES}
        by_node[OBSTACLES] = parameters[f'/{OBSTACLES}']
        progress = StepProgress(sc.params.simulation.dt_s,
                                interface.topic_periods(by_node, len(sc.obstacles)),
                                len(sc.obstacles), n_vehicles=len(sc.fleet()))
        return Recorder(writer, False, progress, graph=interface.fleet_graph(self._vehicles()),
                        starter=(interface.ROOT, STEPPER))

    def _commands(self, params_path):
        tail = ['--ros-args', '--params-file', params_path]
        # the vehicles' nodes take the shared obstacle topics from the root namespace
        shared = [arg for t in interface.TOPICS if t.publisher == OBSTACLES
                  for arg in ('-r', f'{t.name}:=/{t.name}')]
        out = {f'/{OBSTACLES}': [sys.executable, '-m', NODE_MODULES[OBSTACLES]] + tail,
               f'/{STEPPER}': [sys.executable, '-m', STEPPER_MODULE] + tail}
        for vid, _ in self._vehicles():
            if self.config.processes == 'vehicle':
                out[f'/{vid}'] = [sys.executable, '-m', VEHICLE_MODULE, vid] + tail + shared
            else:
                for name in VEHICLE_NODES:
                    out[f'/{vid}/{name}'] = ([sys.executable, '-m', NODE_MODULES[name]] + tail
                                             + ['-r', f'__ns:=/{vid}'] + shared)
        return out

    def _report(self, bag_dir):
        from avo_ismc.fleet_bag import read_fleet_run
        try:
            rec = read_fleet_run(bag_dir)
        except Exception as exc:        # an unreadable bag is itself the failure to report
            self._print(f'could not read back the bag: {exc}', err=True)
            return None
        if len(rec.t) == 0:
            return None
        m = fleet_metrics_of(rec)
        self._print(format_fleet_summary(m, get_method(self.config.method).label))
        cpu = self.cpu_s or {}
        steps = max(m['steps'], 1)
        wall = self.wall_ended - self.wall_started
        self._print(f'speed: {m["steps"]} steps in {wall:.1f} s wall '
                    f'({m["steps"] * rec.scenario.params.simulation.dt_s / max(wall, 1e-9):.2f}'
                    f'x real time); CPU per step {1e3 * sum(cpu.values()) / steps:.2f} ms in '
                    f'{len(cpu)} processes')
        self._print(report.cpu_line(cpu, False, steps, wall))
        return m
