"""
The parameters of each node: which parameter sets it declares, under which names.

A node's parameters are groups of dataclass fields. The method's own sets come from
:mod:`avo_ismc.core.params`; what only a node needs (its mode, rates, timeouts, decimation) is
declared here, in the same way (:func:`~avo_ismc.core.params.parameter`). Each field's spec
(description, unit, range, choices, read-only) is the only definition of that parameter: the
declarations (:mod:`avo_ismc.ros.nodes.parameters`), the parameters files that the orchestrator
writes (:func:`ros_parameters`) and the run-time checks all come from it.

A group may take a subset of a dataclass's fields and prefix their names (the plant's
``disturbance_kind`` is :class:`~avo_ismc.core.params.DisturbanceParams` ``kind``). No rclpy here.
"""

import dataclasses
from dataclasses import dataclass, is_dataclass
import functools
from typing import Optional, Tuple

from avo_ismc.core.method import METHOD_NAMES
from avo_ismc.core.params import (check_value, ControllerParams, DisturbanceParams,
                                  GuidanceParams, parameter, schema, SimulationParams,
                                  TaskParams, validate_fields, VehicleParams, Vector3)
from avo_ismc.ros.wire.validation import DEFAULT_MAX_OBSTACLES

MODES = ('lockstep', 'realtime')
OBSTACLE_INPUTS = ('cloud', 'states', 'odometry')
#: what the realtime plant applies once its wrench is stale (PlantNodeConfig.command_loss)
COMMAND_LOSS = ('hover', 'zero')

PLANT = 'plant_simulator'
OBSTACLES = 'obstacle_publisher'
GUIDANCE = 'guidance'
CONTROLLER = 'velocity_controller'
RECORDER = 'avo_ismc_recorder'
STEPPER = 'lockstep_stepper'
PX4_BRIDGE = 'px4_bridge'
NODES = (PLANT, OBSTACLES, GUIDANCE, CONTROLLER)
#: the nodes of each vehicle of a fleet, in its namespace /<id>
VEHICLE_NODES = (PLANT, GUIDANCE, CONTROLLER)

#: parameters of earlier versions, with what replaced them (named in the unknown-key error)
RENAMED = {'law': "'method' (ismc or avo)",
           'markers_every_n': "'markers_period_s' (a period in seconds, by stamp)",
           'odometry_every_n': "'odometry_period_s' (a period in seconds, by stamp)",
           'fleet_member': 'gone: a lockstep plant always steps on /clock, which the '
                           'lockstep_stepper publishes for one vehicle as for several'}


def _mode():
    return parameter('realtime', 'realtime (on its own clock, next to a live vehicle) or '
                     'lockstep (one step per /clock stamp: what the orchestrator selects)',
                     choices=MODES, read_only=True)


def _world_frame():
    return parameter('world', 'the fixed frame (z up, REP-103) of every position and velocity; '
                     'an input stamped in another frame is rejected (no tf2 lookup)',
                     read_only=True)


def _base_frame():
    return parameter('base_link', "the vehicle's body frame: the child_frame_id of its "
                     'odometry, whose twist is given in it', read_only=True)


def _rate(what):
    return parameter(100.0, f'realtime: {what} rate', unit='Hz', low=0.1, high=1e4,
                     read_only=True)


@dataclass(frozen=True)
class PlantNodeConfig:
    """What the plant simulator needs besides the model and the task."""

    mode: str = _mode()
    world_frame: str = _world_frame()
    base_frame: str = _base_frame()
    autostart: bool = parameter(True, 'lockstep: start step 0 once odom and wrench are matched; '
                                'realtime: start at once (false: both on the ~/start service)')
    command_timeout_s: float = parameter(0.1, 'realtime: a wrench older than this is dropped',
                                         unit='s', low=0.0, high=1e3)
    rate_hz: float = parameter(0.0, 'realtime: the odometry rate; each update integrates every '
                               'step of dt_s up to now, with the wrench of its time (0: 1 / dt_s)',
                               unit='Hz', low=0.0, high=1e4, read_only=True)
    command_loss: str = parameter(
        'hover', 'realtime: the force of a step whose wrench is older than command_timeout_s: '
        'hover (m g upwards: the vehicle holds its altitude and coasts, as a flight '
        "controller's failsafe holds it) or zero (the motors stop: it falls)",
        choices=COMMAND_LOSS)

    def __post_init__(self):
        validate_fields(self, PLANT)


@dataclass(frozen=True)
class ObstacleNodeConfig:
    """The obstacle publisher's source, rate and decimation."""

    mode: str = _mode()
    world_frame: str = _world_frame()
    scenario_file: str = parameter('', 'scenario YAML with the obstacles ("": the installed '
                                   "paper scenario)", read_only=True)
    rate_hz: float = _rate('update')
    markers_period_s: float = parameter(1.0, 'publish obstacles/markers once per period, by '
                                        'stamp (0: never)', unit='s', low=0.0, high=1e6)
    odometry_period_s: float = parameter(1.0, "publish each obstacle's obstacles/odom once per "
                                         'period, by stamp, spread over it (0: never)',
                                         unit='s', low=0.0, high=1e6)
    odometry_max_rate_hz: float = parameter(100.0, 'obstacles/odom messages per second in all, '
                                            'at most: with many obstacles the period grows',
                                            unit='Hz', low=1.0, high=1e6)
    states_period_s: float = parameter(0.0, 'publish obstacles/states once per period, by stamp '
                                       '(0: never; at most the update period: every update)',
                                       unit='s', low=0.0, high=1e6)
    start_with_plant: bool = parameter(False, 'realtime: scenario time 0 is the start that the '
                                       "plant announces on plant/status (until then the "
                                       'obstacles hold their initial state); false: the first '
                                       'update', read_only=True)
    lookahead_steps: int = parameter(0, 'lockstep: also publish the next steps (dt_s apart) '
                                     'ahead of /clock; the obstacles do not depend on the '
                                     'vehicle, so the guidance then has them before the odometry',
                                     low=0, high=100, read_only=True)

    def __post_init__(self):
        validate_fields(self, OBSTACLES)


@dataclass(frozen=True)
class GuidanceNodeConfig:
    """The guidance node's method, inputs, rate and timeouts."""

    mode: str = _mode()
    world_frame: str = _world_frame()
    method: str = parameter('ismc', 'ismc (filter, for the sliding mode controller) or avo '
                            '(baseline)', choices=METHOD_NAMES, read_only=True)
    obstacle_input: str = parameter(
        'cloud', 'cloud: obstacles/cloud (PointCloud2, radii included); states: '
        'obstacles/states; odometry: obstacles/odom (one per obstacle); the last two take the '
        'radii from obstacles/markers', choices=OBSTACLE_INPUTS, read_only=True)
    markers_period_s: float = parameter(1.0, 'publish vehicle/markers once per period, by stamp '
                                        '(0: never)', unit='s', low=0.0, high=1e6)
    input_timeout_s: float = parameter(0.5, 'realtime: odom or obstacle data older than this '
                                       'commands a safe stop', unit='s', low=1e-3, high=1e3)
    obstacle_velocity_change_mps: float = parameter(
        2.0, "realtime: the obstacle model's bound on how much an obstacle's velocity may change "
        "after its latest stamp (2: a reversal at the scenarios' 1 m/s); with each obstacle's "
        'age and the command delay it inflates the radii (0: no such margin)', unit='m/s',
        low=0.0, high=1e3)
    tracking_tolerance_mps: float = parameter(
        0.0, 'realtime, ismc: when the measured velocity departs from vbar by more than this on '
        'an axis (a stall of the process, a disturbance beyond d_max), the filter restarts at '
        'the measured velocity, and the decision plans from where the vehicle goes. For a '
        'vehicle that tracks vbar within the sliding band (the orchestrator sets 3 bands); 0: '
        'never (a vehicle whose own loop lags vbar)', unit='m/s', low=0.0, high=1e3)
    max_obstacles: int = parameter(DEFAULT_MAX_OBSTACLES, 'reject obstacle messages with more '
                                   'obstacles', low=1, high=10_000_000)
    default_obstacle_radius_m: float = parameter(
        0.0, "obstacles/cloud: the radius of a cloud's points when it has no radius field (0: "
        'such a cloud is rejected)', unit='m', low=0.0, high=1e6)
    rate_hz: float = _rate('decision')
    fleet_file: str = parameter('', 'a scenario YAML with vehicles; the others of its vehicles '
                                'are this one\'s peers, taken from /<id>/peer_state ("": no '
                                'peers)', read_only=True)
    vehicle_id: str = parameter('', "this vehicle's id in fleet_file (\"\": the last part of "
                                "the node's namespace)", read_only=True)
    peer_timeout_s: float = parameter(
        0.2, 'realtime: a peer whose peer_state is older than this no longer counts as '
        'cooperating; it is avoided as a moving obstacle, with the whole share', unit='s',
        low=1e-3, high=1e3)
    peer_drop_s: float = parameter(
        5.0, 'realtime: a peer silent for longer than this is dropped (named in '
        'guidance/status)', unit='s', low=1e-3, high=1e6)

    def __post_init__(self):
        validate_fields(self, GUIDANCE)


@dataclass(frozen=True)
class StepperNodeConfig:
    """The lockstep stepper of several vehicles: its fleet, its start, the recorder window."""

    scenario_file: str = parameter('', 'scenario YAML with the vehicles to hold in step',
                                   read_only=True)
    autostart: bool = parameter(True, 'start step 0 once every vehicle\'s odom 0 is in and '
                                '/clock has a subscriber (false: on the ~/start service)')
    recorder_window_steps: int = parameter(
        0, 'wait for the recorder to be within this many steps (0: do not wait)',
        low=0, high=100_000, read_only=True)

    def __post_init__(self):
        validate_fields(self, STEPPER)


@dataclass(frozen=True)
class ControllerNodeConfig:
    """The controller node's method, the bound it assumes, its actuator limit and timeouts."""

    mode: str = _mode()
    world_frame: str = _world_frame()
    method: str = parameter('ismc', 'ismc (integral sliding mode law) or avo (proportional '
                            'law)', choices=METHOD_NAMES, read_only=True)
    d_max_n: Vector3 = parameter((0.6, 0.6, 0.6), 'disturbance bound assumed by the law',
                                 unit='N', low=0.0, high=1e6, read_only=True)
    force_limit_n: Vector3 = parameter((0.0, 0.0, 0.0), 'per-axis bound on |u_i| (0: no bound '
                                       'on that axis; z must exceed m g)', unit='N', low=0.0,
                                       high=1e6)
    command_timeout_s: float = parameter(0.1, 'realtime: a command older than this is '
                                         'replaced by zero velocity', unit='s', low=0.0,
                                         high=1e3)
    rate_hz: float = _rate('control')

    def __post_init__(self):
        validate_fields(self, CONTROLLER)


@dataclass(frozen=True)
class Px4BridgeNodeConfig:
    """The PX4 bridge's topics, clocks, rates and command settings (px4_bridge_node)."""

    world_frame: str = _world_frame()
    base_frame: str = _base_frame()
    px4_namespace: str = parameter('', "the PX4 client's namespace (UXRCE_DDS_NS): '' for "
                                   "/fmu/..., 'px4_1' for /px4_1/fmu/...", read_only=True)
    versioned_topics: bool = parameter(
        True, 'name the topics of versioned messages with their MESSAGE_VERSION '
        '(vehicle_status_v4), as a PX4 with message versioning does; false for an older PX4',
        read_only=True)
    stamp_source: str = parameter(
        'reception', "how PX4's microsecond timestamps reach the node's clock: reception (the "
        "least reception - timestamp over offset_window_s, whichever clock the bridge uses), "
        'timesync (timesync_status.estimated_offset) or none (the bridge stamps in the '
        "node's clock already)", choices=('reception', 'timesync', 'none'), read_only=True)
    offset_window_s: float = parameter(2.0, 'reception: the window of the offset estimate',
                                       unit='s', low=0.01, high=3600.0, read_only=True)
    offboard_rate_hz: float = parameter(
        20.0, 'OffboardControlMode (and, without a fresh command, a hold setpoint) streams at '
        'this rate from the start: PX4 enters and keeps offboard only while it comes at more '
        'than 2 Hz', unit='Hz', low=2.5, high=1000.0, read_only=True)
    command_timeout_s: float = parameter(0.1, "a guidance command older than this by its stamp "
                                         'is replaced by zero velocity (a hold)', unit='s',
                                         low=1e-3, high=1e3)
    yaw_mode: str = parameter('hold', 'hold: the heading at engagement; fixed: yaw_deg',
                              choices=('hold', 'fixed'))
    yaw_deg: float = parameter(0.0, 'yaw_mode fixed: the heading, in the pose frame (NED: 0 '
                               'north, 90 east)', unit='deg', low=-360.0, high=360.0)
    target_system: int = parameter(1, "VehicleCommand's target_system (PX4's MAV_SYS_ID)",
                                   low=0, high=255)
    target_component: int = parameter(1, "VehicleCommand's target_component", low=0, high=255)

    def __post_init__(self):
        validate_fields(self, PX4_BRIDGE)


@dataclass(frozen=True)
class Group:
    """Fields ``only`` (all by default) of dataclass ``cls``, named ``prefix + field``."""

    key: str
    cls: type
    prefix: str = ''
    only: Optional[Tuple[str, ...]] = None
    read_only: Optional[bool] = None    # overrides the fields' own read-only flags

    def entries(self):
        """Return ``[(ROS name, field, kind, default, Spec)]`` of the group."""
        return [(self.prefix + name, name, kind, default, spec)
                for name, kind, default, spec in schema(self.cls)
                if self.only is None or name in self.only]

    @property
    def whole(self) -> bool:
        """Whether the group takes every field (then it is built as the dataclass itself)."""
        return self.only is None


_VEHICLE_MODEL = Group('vehicle', VehicleParams, only=('mass_kg', 'gravity_mps2'))

SCHEMAS = {
    PLANT: (Group('node', PlantNodeConfig), _VEHICLE_MODEL, Group('simulation', SimulationParams),
            Group('disturbance', DisturbanceParams, prefix='disturbance_'),
            Group('task', TaskParams, read_only=True)),
    OBSTACLES: (Group('node', ObstacleNodeConfig),
                Group('simulation', SimulationParams, only=('dt_s',))),
    GUIDANCE: (Group('node', GuidanceNodeConfig),
               Group('vehicle', VehicleParams, prefix='vehicle_', only=('radius_m',)),
               Group('task', TaskParams, only=('target_position_m',)),
               Group('simulation', SimulationParams, only=('dt_s', 'target_tolerance_m')),
               Group('guidance', GuidanceParams)),
    STEPPER: (Group('node', StepperNodeConfig),
              Group('simulation', SimulationParams)),
    CONTROLLER: (Group('node', ControllerNodeConfig), _VEHICLE_MODEL,
                 Group('controller', ControllerParams),
                 Group('guidance', GuidanceParams, only=('delta_s',))),
    PX4_BRIDGE: (Group('node', Px4BridgeNodeConfig),),
}


def per_obstacle_period_s(period_s, max_rate_hz, n_obstacles):
    """Return each obstacle's Odometry period: the larger of period_s and n / max rate."""
    if period_s <= 0:
        return 0.0
    return max(period_s, n_obstacles / max_rate_hz)


def ros_value(value):
    """Return a field value as a ROS parameter value: tuples become lists of floats."""
    if isinstance(value, tuple):
        return [float(x) for x in value]
    return value


def ros_parameters(node_name, values):
    """
    Return ``{ROS name: value}`` of a node from its groups' values.

    ``values`` maps a group key to a dataclass instance of that group (a whole instance for
    subset groups too: only the group's fields are taken).
    """
    out = {}
    for group in SCHEMAS[node_name]:
        source = values[group.key]
        if not is_dataclass(source) or type(source) is not group.cls:
            raise TypeError(f'{node_name}: group {group.key!r} needs a {group.cls.__name__}')
        for ros_name, name, _kind, _default, _spec in group.entries():
            out[ros_name] = ros_value(getattr(source, name))
    return out


def entries(node_name):
    """Return ``{ROS name: (group, field, kind, spec)}`` of every parameter of a node."""
    return {ros_name: (group, name, kind, spec) for group in SCHEMAS[node_name]
            for ros_name, name, kind, _default, spec in group.entries()}


def flatten(values, prefix=''):
    """Return ``{dotted name: value}`` of a nested ``ros__parameters`` mapping."""
    out = {}
    for key, value in (values or {}).items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def _camel(name):
    return ''.join(part.capitalize() for part in name.split('_'))


def _named(cls):
    """Make a generated class this module's (its instances pickle, for campaigns)."""
    cls.__module__ = __name__
    globals()[cls.__name__] = cls
    return cls


def _part_class(node_name, group):
    """Return the frozen dataclass of the fields a part ``group`` takes (their types)."""
    types_of = {f.name: f.type for f in dataclasses.fields(group.cls)}
    only = [name for _r, name, _k, _d, _s in group.entries()]
    return _named(dataclasses.make_dataclass(
        f'{_camel(node_name)}{_camel(group.key)}', [(name, types_of[name]) for name in only],
        frozen=True, namespace={'__doc__': f'The fields {", ".join(only)} of '
                                           f'{group.cls.__name__}, as {node_name} takes them.'}))


@functools.lru_cache(maxsize=None)
def values_class(node_name):
    """
    Return the typed parameter values of node ``node_name``: one frozen dataclass per node.

    Built from :data:`SCHEMAS`: a field per group, typed with the group's dataclass (a whole
    group) or a dataclass of the fields it takes (a part), e.g. ``GuidanceValues.node`` a
    :class:`GuidanceNodeConfig` and ``GuidanceValues.vehicle`` a ``GuidanceVehicle`` with
    ``radius_m``.
    """
    fields = [(g.key, g.cls if g.whole else _part_class(node_name, g))
              for g in SCHEMAS[node_name]]
    return _named(dataclasses.make_dataclass(
        f'{_camel(node_name)}Values', fields, frozen=True,
        namespace={'__doc__': f'The parameter values of {node_name}, by group.'}))


for _node_name in SCHEMAS:         # made at import: a process that unpickles finds them
    values_class(_node_name)


def build_groups(node_name, raw, base=None):
    """
    Return a node's parameter values (:func:`values_class`) from ROS parameter values.

    ``raw`` maps ROS names to values (lists for vectors); names the node does not declare
    are ignored. A whole group is its dataclass (so its cross-field rules run), a part the
    dataclass of its fields; a group without a value in ``raw`` is ``base``'s, or its
    defaults. Raises ValueError naming the parameter and what it allows. What the nodes build
    their parameters with (:mod:`avo_ismc.ros.nodes.parameters`), and what ``analyze`` reads a
    parameters file or a bag's parameters with.
    """
    table = entries(node_name)
    checked = {}
    for ros_name, value in raw.items():
        if ros_name in table:
            _group, _name, kind, spec = table[ros_name]
            checked[ros_name] = check_value(f'parameter {ros_name!r}', kind, spec,
                                            tuple(value) if kind == 'vector3' else value)
    out = {} if base is None else {f.name: getattr(base, f.name)
                                   for f in dataclasses.fields(base)}
    values = values_class(node_name)
    kinds = {f.name: f.type for f in dataclasses.fields(values)}
    for group in SCHEMAS[node_name]:
        mine = {name: checked[ros_name] for ros_name, (g, name, _k, _s) in table.items()
                if g is group and ros_name in checked}
        if not mine and group.key in out:
            continue
        if group.whole:
            current = out.get(group.key)
            out[group.key] = (dataclasses.replace(current, **mine) if current is not None
                              else group.cls(**mine))
        else:
            previous = vars(out[group.key]) if group.key in out else {
                name: default for _r, name, _k, default, _s in group.entries()}
            out[group.key] = kinds[group.key](**{**previous, **mine})
    return values(**out)
