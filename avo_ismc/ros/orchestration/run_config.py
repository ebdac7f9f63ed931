"""
What one orchestrated run is, and the parameters it gives each node. No rclpy.

:class:`RunConfig` holds the method, the scenario, the mode and the limits of a run.
:func:`node_parameters` derives every parameter of every node of the run from it (each vehicle's
plant, guidance and controller, the obstacle publisher and in lockstep the stepper), through the
schema of :mod:`avo_ismc.ros.wire.node_config`: the scenario's constants, the tasks, and the
orchestrator's choices (the recorder handshake, an explicit start of step 0).
"""

from dataclasses import dataclass, replace
import datetime
import math
import os
from typing import Optional, Tuple

import yaml

from avo_ismc.core.method import get_method
from avo_ismc.core.params import TaskParams
from avo_ismc.core.scenario import Scenario
from avo_ismc.ros.orchestration.faults import check_faults, Fault
from avo_ismc.ros.wire import interface
from avo_ismc.ros.wire.node_config import (CONTROLLER, ControllerNodeConfig, GUIDANCE,
                                           GuidanceNodeConfig, OBSTACLES,
                                           ObstacleNodeConfig, PLANT, PlantNodeConfig,
                                           ros_parameters, STEPPER, StepperNodeConfig)

RECORDER_WINDOW_STEPS = 5         # the plant never runs further ahead of the recorder
#: the --discovery-range choices, as ROS_AUTOMATIC_DISCOVERY_RANGE values
DISCOVERY_RANGES = ('localhost', 'subnet')
#: how the nodes of a run of several vehicles are laid out in processes (and hosts)
PROCESS_LAYOUTS = ('node', 'vehicle', 'packed', 'host')


@dataclass(frozen=True)
class RunConfig:
    """One orchestrated run: see the ``orchestrator`` command for each field's meaning."""

    method: str
    scenario: Scenario
    scenario_source: str = 'paper scenario'
    realtime: bool = False
    time_limit_s: Optional[float] = None
    force_limit_n: Optional[Tuple[float, float, float]] = None
    domain_id: Optional[int] = None
    output_dir: str = 'runs'
    processes: str = 'node'
    discovery_range: str = 'localhost'
    waypoints: Tuple[Tuple[float, float, float], ...] = ()
    faults: Tuple[Fault, ...] = ()
    rate_hz: Optional[float] = None
    cores: Optional[int] = None

    def __post_init__(self):
        get_method(self.method)         # raises ValueError naming the choices
        if self.rate_hz is not None:
            if not self.realtime:
                raise ValueError('--rate sets the realtime nodes\' rate: lockstep steps at dt_s')
            if not (math.isfinite(self.rate_hz) and 0 < self.rate_hz <= self.step_hz + 1e-9):
                raise ValueError(f'--rate must be > 0 and at most the scenario\'s 1 / dt_s = '
                                 f'{self.step_hz:g} Hz, got {self.rate_hz}')
        check_faults(self.faults, [v.id for v in self.scenario.vehicles], self.realtime,
                     self.processes)
        if self.processes not in PROCESS_LAYOUTS:
            raise ValueError(f'processes must be one of {PROCESS_LAYOUTS}, got '
                             f'{self.processes!r}')
        if self.discovery_range not in DISCOVERY_RANGES:
            raise ValueError(f'discovery_range must be one of {DISCOVERY_RANGES}, got '
                             f'{self.discovery_range!r}')
        vehicles = self.scenario.vehicles
        if self.waypoints and len(vehicles) > 1:
            raise ValueError('--waypoints flies one vehicle; a scenario with vehicles has '
                             'their targets')
        if self.waypoints and tuple(vehicles[0].target_position_m) != self.waypoints[-1]:
            raise ValueError("the scenario's target must be the last waypoint (the run ends "
                             'there)')
        if self.processes != 'node' and len(vehicles) == 1:
            raise ValueError(f"processes {self.processes!r} lays out several vehicles: one "
                             'vehicle flies in the root namespace, its nodes in processes of '
                             'their own')
        if self.processes == 'packed' and self.realtime:
            raise ValueError("processes 'packed' is for lockstep: in real time one vehicle's "
                             "decision would delay the others' control; use vehicle or host")

    @property
    def mode(self) -> str:
        """``realtime`` or ``lockstep``."""
        return 'realtime' if self.realtime else 'lockstep'

    @property
    def step_hz(self) -> float:
        """1 / dt_s: the plant's steps per second."""
        return 1.0 / self.scenario.params.simulation.dt_s

    @property
    def core_count(self) -> int:
        """
        The cores a fleet on this machine shares: ``cores``, or those this process may run on.

        A realtime fleet's rate is shared out among them; ``packed`` runs one process on each.
        """
        return self.cores or available_cores()

    @property
    def realtime_rate_hz(self) -> float:
        """
        The rate of every realtime node: ``rate_hz``, or 1 / dt_s divided to fit the cores.

        A realtime fleet on one machine (any ``processes`` layout, the host rehearsal included)
        shares its cores; at 1 / dt_s a few vehicles saturate two (docs/benchmarks.md, "The
        realtime fleet's load model"). Unless ``rate_hz`` is given, a fleet runs at
        1 / (k dt_s) with the smallest k whose load (:func:`fleet_load`) stays within
        :data:`CORE_BUDGET` of the cores: on 2 cores, 2 vehicles at 100 Hz, 3-4 at 50, 5 at 33,
        6 at 25, 7 at 20 and 8 at 16.7 Hz. It is the
        nodes' rate, not the plant's step: the plant integrates at dt_s whatever the rate
        (:mod:`~avo_ismc.ros.nodes.plant_simulator_node`). On a vehicle's own computer
        ``vehicle_process`` runs at the rate its parameters say.
        """
        step_hz = self.step_hz
        if not self.realtime:
            return step_hz
        if self.rate_hz is not None:
            return float(self.rate_hz)
        n, budget = len(self.scenario.vehicles), CORE_BUDGET * self.core_count
        k = 1
        while k < MAX_RATE_DIVISOR and fleet_load(n, step_hz / k) > budget:
            k += 1
        return step_hz / k

    def rate_description(self) -> str:
        """
        Return how the run keeps time, for its start line: the mode, and in realtime the rate.

        A rate shared out among the cores says so; a fleet whose load exceeds the cores' budget
        at its rate (``--rate``, or past the slowest shared rate) is warned about.
        """
        if not self.realtime:
            return self.mode
        rate = self.realtime_rate_hz
        text = f'{self.mode} at {rate:.4g} Hz'
        n, cores = len(self.scenario.vehicles), self.core_count
        if self.rate_hz is None and rate < self.step_hz:
            text += (f' (1 / dt_s = {self.step_hz:g} Hz shared among {n} vehicles on {cores} '
                     'cores; --rate to choose)')
        load = fleet_load(n, rate)
        if load > CORE_BUDGET * cores:
            text += (f'; WARNING: {n} vehicles at {rate:.4g} Hz need about {load:.1f} cores, '
                     'more than this machine has to spare: expect stalls')
        return text

    @property
    def time_limit(self) -> float:
        """Simulated seconds (realtime: wall seconds) after which the run stops."""
        return self.time_limit_s or self.scenario.params.simulation.t_final_s

    def bag_name(self, domain_id, now=None) -> str:
        """``<method>_<date>_<time>_d<domain>``."""
        now = now or datetime.datetime.now()
        return f'{self.method}_{now.strftime("%Y%m%d_%H%M%S")}_d{domain_id}'


#: the CPU of a vehicle process per update [s] (a base, and one more per peer) and the
#: recorder's per vehicle update, as measured (docs/benchmarks.md, "The realtime fleet's
#: load model")
VEHICLE_UPDATE_CPU_S = (3.0e-3, 0.75e-3)
RECORDER_UPDATE_CPU_S = 1.2e-3
#: the share of the cores a realtime fleet's nodes may load (the same section)
CORE_BUDGET = 0.7
#: the slowest a fleet is slowed: 1 / (20 dt_s), 5 Hz at the paper's step
MAX_RATE_DIVISOR = 20


def fleet_load(n, rate_hz):
    """Return the cores ``n`` vehicle processes and their recorder take at ``rate_hz``."""
    base, per_peer = VEHICLE_UPDATE_CPU_S
    return n * rate_hz * (base + per_peer * (n - 1) + RECORDER_UPDATE_CPU_S)


def available_cores():
    """Return the cores this process may run on (its affinity; 1 at least)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:          # not Linux
        return max(1, os.cpu_count() or 1)


def _rate_hz(config: RunConfig):
    """
    Return the realtime rate of every node: :attr:`RunConfig.realtime_rate_hz`.

    The plant integrates at the scenario's ``dt_s`` and publishes at this rate; every node of
    a run keeps the same pace, so that a period missed is one of the run's updates.
    """
    return config.realtime_rate_hz


#: the realtime guidance's tracking tolerance, in sliding bands (see _tracking_tolerance_mps)
TRACKING_TOLERANCE_BANDS = 3.0


def _tracking_tolerance_mps(config: RunConfig):
    """
    Return the guidance's ``tracking_tolerance_mps`` of a realtime run: 3 sliding bands.

    The simulated vehicle tracks vbar within ``dt (K + d_max) / m`` per axis (16 mm/s with the
    paper's numbers) while its loop keeps time; a stall of its process leaves it up to 1.5 m/s
    off (0.1 s of a held wrench). Beyond 3 bands the guidance restarts its filter at the
    measured velocity (:meth:`avo_ismc.core.method.Commander.resync`). Lockstep never departs
    from the band: 0 there, and the run stays equal to the in-process reference.
    """
    if not config.realtime:
        return 0.0
    # the band of a controller that acts once per period of the run's rate
    band = config.scenario.params.sliding_band_mps(1.0 / _rate_hz(config)).max()
    return float(TRACKING_TOLERANCE_BANDS * band)


def _vehicle_groups(config: RunConfig, method, vehicle, task, plant, guidance, goal):
    """Return the parameter groups of one vehicle's plant, guidance and controller."""
    p = config.scenario.params
    simulation = replace(p.simulation, t_final_s=config.time_limit)
    return {PLANT: dict(node=plant, vehicle=vehicle, simulation=simulation,
                        disturbance=p.disturbance, task=task),
            GUIDANCE: dict(node=guidance, vehicle=vehicle, task=goal, simulation=simulation,
                           guidance=p.guidance),
            CONTROLLER: dict(node=ControllerNodeConfig(
                mode=config.mode, method=method, rate_hz=_rate_hz(config),
                d_max_n=tuple(float(x) for x in p.disturbance.d_max_n),
                force_limit_n=config.force_limit_n or (0.0, 0.0, 0.0)),
                vehicle=vehicle, controller=p.controller, guidance=p.guidance)}


def _node_values(name, groups, use_sim_time):
    """Return ``{parameter: value}`` of node ``name`` from its groups, and ``use_sim_time``."""
    return dict(use_sim_time=use_sim_time, **ros_parameters(name, groups))


def node_parameters(config: RunConfig, scenario_path: str, standalone=False):
    """
    Return ``{full node name: {parameter: value}}`` of every node of a run.

    Each vehicle's plant, guidance and controller in its namespace
    (:func:`~avo_ismc.ros.wire.interface.vehicle_namespaces`: the root for one vehicle,
    ``/<id>`` for each of several) with its own task, radius and method; the guidance takes its
    peers from the scenario copy. The obstacle publisher sits in the root namespace, and in
    lockstep the lockstep stepper: the run's ``/clock``, its start on ``~/start``, the recorder's
    window and its end. In realtime there is no stepper: each plant runs on its own timer from
    its own ``~/start``, and the obstacles start with the first vehicle's plant.

    In lockstep the obstacle publisher publishes one step ahead of ``/clock``
    (``lookahead_steps``), so that the obstacles are not on the critical path of a step.
    ``standalone``: the nodes run by hand, without the orchestrator (``config/node_params.yaml``):
    the stepper starts by itself and waits for no recorder, and the obstacles keep to the
    clock.
    """
    sc = config.scenario
    p = sc.params
    mode, lockstep = config.mode, not config.realtime
    simulation = replace(p.simulation, t_final_s=config.time_limit)
    fleet = sc.vehicles
    out = {}
    for spec, ns in zip(fleet, interface.vehicle_namespaces([v.id for v in fleet])):
        method = spec.method or config.method
        task = TaskParams(spec.start_position_m, spec.start_velocity_mps, spec.target_position_m)
        # the guidance starts towards the first waypoint; goal_pose gives it the others
        goal = replace(task, target_position_m=tuple(config.waypoints[0])) \
            if config.waypoints else task
        groups = _vehicle_groups(
            config, method, replace(p.vehicle, radius_m=spec.radius_m), task,
            PlantNodeConfig(mode=mode, autostart=lockstep or standalone,
                            rate_hz=0.0 if lockstep else _rate_hz(config)),
            GuidanceNodeConfig(mode=mode, method=method, fleet_file=scenario_path,
                               vehicle_id=spec.id if scenario_path else '',
                               rate_hz=_rate_hz(config),
                               tracking_tolerance_mps=_tracking_tolerance_mps(config)), goal)
        for name, values in groups.items():
            out[interface.full_name(ns, name)] = _node_values(name, values, lockstep)
    out[interface.full_name(interface.ROOT, OBSTACLES)] = _node_values(OBSTACLES, dict(
        node=ObstacleNodeConfig(mode=mode, scenario_file=scenario_path,
                                lookahead_steps=1 if lockstep and not standalone else 0,
                                start_with_plant=not lockstep, rate_hz=_rate_hz(config)),
        simulation=simulation), lockstep)
    if lockstep:
        out[interface.full_name(interface.ROOT, STEPPER)] = _node_values(STEPPER, dict(
            node=StepperNodeConfig(scenario_file=scenario_path, autostart=standalone,
                                   recorder_window_steps=0 if standalone
                                   else RECORDER_WINDOW_STEPS),
            simulation=simulation), True)
    return out


def params_file(parameters, any_namespace=False):
    """
    Return the ``--params-file`` content of :func:`node_parameters`, keyed by full node names.

    ``any_namespace``: keyed ``/**/<node>`` instead, so that the values apply to a node in any
    namespace (a plain ``/<node>`` key matches only the root namespace, and a node under
    ``__ns:=/uav1`` would run on defaults): the nodes of one vehicle run by hand.
    """
    if any_namespace:
        parameters = {'/**/' + name.rsplit('/', 1)[-1]: values
                      for name, values in parameters.items()}
    return {name: {'ros__parameters': values} for name, values in parameters.items()}


def write_default_params(path):
    """Write the nodes' parameters of the paper's scenario (``config/node_params.yaml``)."""
    from avo_ismc.core.scenario import default_scenario_path, load_scenario
    config = RunConfig(method='ismc', scenario=load_scenario(default_scenario_path()))
    parameters = node_parameters(config, '', standalone=True)
    with open(path, 'w', encoding='utf-8') as f:
        f.write("# Parameters of the nodes for the paper's scenario (lockstep, proposed method): "
                'the vehicle\'s\n# plant, guidance and controller, the obstacle publisher and '
                'the lockstep stepper.\n# For the baseline set method: avo for both the '
                'guidance and the velocity_controller.\n# Generated by: python -m '
                'avo_ismc.ros.orchestration.orchestrator --write-default-params '
                'config/node_params.yaml\n')
        yaml.safe_dump(params_file(parameters, any_namespace=True), f, sort_keys=False)


def load_waypoints(path):
    """
    Return the goals of a waypoints file: a YAML list of ``[x, y, z]`` (or ``waypoints:`` one).

    ValueError names what is wrong.
    """
    import math
    try:
        with open(path, encoding='utf-8') as f:
            content = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f'--waypoints {path}: {exc}') from None
    if isinstance(content, dict):
        content = content.get('waypoints')
    if not isinstance(content, list) or not content:
        raise ValueError(f'--waypoints {path}: needs a non-empty list of [x, y, z]')
    out = []
    for i, point in enumerate(content):
        if (not isinstance(point, (list, tuple)) or len(point) != 3
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           and math.isfinite(x) for x in point)):
            raise ValueError(f'--waypoints {path}: waypoint {i} is {point!r}, not [x, y, z] of '
                             'finite numbers')
        out.append(tuple(float(x) for x in point))
    return tuple(out)


def run_directory(config: RunConfig, domain_id) -> str:
    """Return the absolute bag directory of a run on ``domain_id``."""
    return os.path.abspath(os.path.join(config.output_dir, config.bag_name(domain_id)))
