"""
Scenarios: the vehicles' tasks, every constant, and moving spherical obstacles; YAML I/O.

One vehicle is a fleet of one: a scenario lists its vehicles (``vehicles``, one at least). A
file of one vehicle may give its task in top-level start/target keys instead, as files always
could: it loads as the vehicle :data:`SINGLE_VEHICLE_ID`, and is written back so. The seeded
generators that draw scenarios are in :mod:`avo_ismc.core.generators`.

An obstacle's velocity is piecewise constant (``velocity_schedule``); its position is the exact
integral, evaluated by :class:`ObstacleField` for many obstacles at once.
"""

from dataclasses import asdict, dataclass, field, fields, replace
import math
import os
import re
from typing import Optional, Tuple

import numpy as np
import yaml

from .method import METHOD_NAMES
from .params import (ControllerParams, DisturbanceParams, GuidanceParams, MethodParams,
                     SimulationParams, TaskParams, VehicleParams)

FORMAT_VERSION = 1
DEFAULT_SEED = 2023
DEFAULT_SCENARIO_FILE = 'paper_scenario.yaml'


class ScenarioError(ValueError):
    """A scenario file or dictionary that does not describe a valid scenario."""


@dataclass(frozen=True)
class Obstacle:
    """
    A sphere of ``radius_m`` at ``position_m`` at t = 0 with a piecewise-constant velocity.

    ``velocity_schedule`` is a tuple of ``(t_start_s, (vx, vy, vz))`` with t_start increasing
    from 0; each velocity holds from its start until the next one.
    """

    id: str
    radius_m: float
    position_m: Tuple[float, float, float]
    velocity_schedule: Tuple[Tuple[float, Tuple[float, float, float]], ...]

    @property
    def is_static(self) -> bool:
        """Whether the obstacle never moves."""
        return all(not any(v) for _, v in self.velocity_schedule)


@dataclass(frozen=True)
class VehicleSpec:
    """
    One vehicle of a fleet: its task, its size and (optionally) its method.

    ``id`` names its namespace (``/<id>/odom`` ...): letters, digits and ``_``, not starting
    with a digit. ``method`` None takes the run's method.
    """

    id: str
    start_position_m: Tuple[float, float, float]
    start_velocity_mps: Tuple[float, float, float]
    target_position_m: Tuple[float, float, float]
    radius_m: float
    method: Optional[str] = None

    @property
    def task(self) -> TaskParams:
        """Its start and target as :class:`~avo_ismc.core.params.TaskParams`."""
        return TaskParams(self.start_position_m, self.start_velocity_mps, self.target_position_m)


#: The id of the vehicle of a file with the single-vehicle keys (its namespace is the root).
SINGLE_VEHICLE_ID = 'vehicle'


def one_vehicle(params: MethodParams, start_position_m, target_position_m,
                start_velocity_mps=(0.0, 0.0, 0.0)) -> VehicleSpec:
    """Return the one vehicle of a single-vehicle task: :data:`SINGLE_VEHICLE_ID`, its radius."""
    return VehicleSpec(SINGLE_VEHICLE_ID, tuple(float(c) for c in start_position_m),
                       tuple(float(c) for c in start_velocity_mps),
                       tuple(float(c) for c in target_position_m), params.vehicle.radius_m)


@dataclass(frozen=True)
class Scenario:
    """
    A complete, reproducible run description: constants, vehicles and obstacles.

    ``vehicles`` has every vehicle, one at least (module docstring).
    """

    name: str
    params: MethodParams
    vehicles: Tuple[VehicleSpec, ...]
    obstacles: Tuple[Obstacle, ...]
    generator: dict = field(default_factory=dict)

    def __post_init__(self):
        if not self.vehicles:
            raise ScenarioError(f'{self.name}: a scenario has one vehicle at least')

    def obstacle_field(self) -> 'ObstacleField':
        """Return the obstacles as a vectorised :class:`ObstacleField`."""
        return ObstacleField(self.obstacles)

    def with_target(self, target_position_m) -> 'Scenario':
        """Return the scenario of one vehicle with another target (the last of its waypoints)."""
        if len(self.vehicles) != 1:
            raise ValueError('one target for one vehicle: this scenario has '
                             f'{len(self.vehicles)}')
        spec = replace(self.vehicles[0],
                       target_position_m=tuple(float(c) for c in target_position_m))
        return replace(self, vehicles=(spec,))

    def with_step(self, dt_s: float) -> 'Scenario':
        """Return the same scenario at another step ``dt_s`` [s] (a realtime run at 1/dt_s)."""
        p = self.params
        return replace(self, params=replace(p, simulation=replace(p.simulation, dt_s=dt_s)))


class ObstacleField:
    """Vectorised positions and velocities of many obstacles at a time t."""

    def __init__(self, obstacles):
        self.ids = [o.id for o in obstacles]
        self.radius = np.array([o.radius_m for o in obstacles], dtype=float)
        m = len(obstacles)
        k = max((len(o.velocity_schedule) for o in obstacles), default=1)
        self.p0 = np.array([o.position_m for o in obstacles], dtype=float).reshape(m, 3)
        self.t_start = np.full((m, k), np.inf)
        self.vel = np.zeros((m, k, 3))
        for i, o in enumerate(obstacles):
            for j, (t0, v) in enumerate(o.velocity_schedule):
                self.t_start[i, j] = t0
                self.vel[i, j] = v
        self.t_end = np.concatenate([self.t_start[:, 1:], np.full((m, 1), np.inf)], axis=1)

    def __len__(self):
        return len(self.ids)

    def state(self, t: float):
        """Positions (M, 3) [m] and velocities (M, 3) [m/s] at time ``t`` [s]."""
        dur = np.clip(np.minimum(t, self.t_end) - self.t_start, 0.0, None)
        dur = np.where(np.isfinite(self.t_start), dur, 0.0)
        pos = self.p0 + np.einsum('mk,mkd->md', dur, self.vel)
        current = (self.t_start <= t) & (t < self.t_end)
        vel = np.einsum('mk,mkd->md', current.astype(float), self.vel)
        return pos, vel


# ----------------------------------------------------------------------------- YAML

_SECTIONS = (('vehicle', VehicleParams), ('disturbance', DisturbanceParams),
             ('controller', ControllerParams), ('guidance', GuidanceParams),
             ('simulation', SimulationParams))
_TASK_KEYS = {'start_position_m', 'start_velocity_mps', 'target_position_m'}
_TOP_KEYS = ({'format_version', 'name', 'generator', 'obstacles', 'vehicles'} | _TASK_KEYS
             | {s for s, _ in _SECTIONS})
_REQUIRED_TOP = {'format_version', 'start_position_m', 'target_position_m', 'obstacles'}
_REQUIRED_FLEET_TOP = {'format_version', 'obstacles', 'vehicles'}
_VEHICLE_KEYS = ('id', 'start_position_m', 'start_velocity_mps', 'target_position_m',
                 'radius_m', 'method')
_VEHICLE_REQUIRED = ('id', 'start_position_m', 'target_position_m', 'radius_m')
VEHICLE_ID_PATTERN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


def _vehicles_from(source, raw_vehicles):
    if not isinstance(raw_vehicles, list) or not raw_vehicles:
        raise _err(source, 'vehicles', 'a non-empty list')
    out, seen = [], set()
    for i, raw in enumerate(raw_vehicles):
        where = f'vehicles[{i}]'
        if not isinstance(raw, dict):
            raise _err(source, where, 'a mapping')
        extra = sorted(set(raw) - set(_VEHICLE_KEYS))
        if extra:
            raise _err(source, f'{where}.{extra[0]}',
                       f'one of {", ".join(_VEHICLE_KEYS)} (unknown key)')
        for key in _VEHICLE_REQUIRED:
            if key not in raw:
                raise _err(source, f'{where}.{key}', 'a value (missing key)')
        vid = raw['id']
        if not isinstance(vid, str) or not VEHICLE_ID_PATTERN.fullmatch(vid) or vid in seen:
            raise _err(source, f'{where}.id', 'a unique name of letters, digits and _ that '
                       'does not start with a digit (it becomes a ROS namespace)', vid)
        if vid == SINGLE_VEHICLE_ID:
            raise _err(source, f'{where}.id', f'another name than {SINGLE_VEHICLE_ID!r}, the '
                       "id of a scenario's single vehicle (at the root namespace)", vid)
        seen.add(vid)
        radius = _number(source, f'{where}.radius_m', raw['radius_m'])
        if radius <= 0:
            raise _err(source, f'{where}.radius_m', 'a number > 0', radius)
        method = raw.get('method')
        if method is not None and method not in METHOD_NAMES:
            raise _err(source, f'{where}.method', f'one of {METHOD_NAMES}', method)
        out.append(VehicleSpec(
            vid, _vec(source, f'{where}.start_position_m', raw['start_position_m']),
            _vec(source, f'{where}.start_velocity_mps',
                 raw.get('start_velocity_mps', [0.0, 0.0, 0.0])),
            _vec(source, f'{where}.target_position_m', raw['target_position_m']),
            radius, method))
    return tuple(out)


def _listify(value):
    if isinstance(value, (tuple, list)):
        return [_listify(v) for v in value]
    return value


def _written_as_single(scenario: Scenario) -> bool:
    """Whether a scenario's file has the single-vehicle keys: it is what they load as."""
    (spec, *others) = scenario.vehicles
    return not others and spec == one_vehicle(scenario.params, spec.start_position_m,
                                              spec.target_position_m, spec.start_velocity_mps)


def scenario_to_dict(scenario: Scenario) -> dict:
    """Return a plain dictionary of ``scenario``, as written to YAML."""
    out = {'format_version': FORMAT_VERSION, 'name': scenario.name,
           'generator': dict(scenario.generator)}
    for section, _cls in _SECTIONS:
        values = asdict(getattr(scenario.params, section))
        out[section] = {k: _listify(v) for k, v in values.items()}
    if _written_as_single(scenario):
        spec = scenario.vehicles[0]
        out['start_position_m'] = list(spec.start_position_m)
        out['start_velocity_mps'] = list(spec.start_velocity_mps)
        out['target_position_m'] = list(spec.target_position_m)
    else:
        out['vehicles'] = [
            {k: _listify(v) for k, v in asdict(spec).items() if v is not None}
            for spec in scenario.vehicles]
    out['obstacles'] = [
        {'id': o.id, 'radius_m': o.radius_m, 'position_m': list(o.position_m),
         'velocity_schedule': [{'t_s': t, 'velocity_mps': list(v)}
                               for t, v in o.velocity_schedule]}
        for o in scenario.obstacles]
    return out


def _err(source, key, expected, got=None):
    tail = '' if got is None else f', got {got!r}'
    return ScenarioError(f'{source}: {key}: expected {expected}{tail}')


def _vec(source, key, value):
    if (not isinstance(value, (list, tuple)) or len(value) != 3
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                       and math.isfinite(x) for x in value)):
        raise _err(source, key, 'a list of 3 finite numbers', value)
    return tuple(float(x) for x in value)


def _number(source, key, value):
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise _err(source, key, 'a finite number', value)
    return float(value)


def _section(source, name, cls, data):
    if data is None:
        return cls()
    if not isinstance(data, dict):
        raise _err(source, name, 'a mapping')
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise _err(source, f'{name}.{unknown[0]}', f'one of {sorted(known)} (unknown key)')
    try:
        return cls(**data)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f'{source}: {exc}') from None


def scenario_from_dict(data: dict, source: str = '<dict>') -> Scenario:
    """Build and validate a :class:`Scenario`; errors name ``source`` and the key."""
    if not isinstance(data, dict):
        raise ScenarioError(f'{source}: expected a mapping at the top level')
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise _err(source, unknown[0], f'one of {sorted(_TOP_KEYS)} (unknown key)')
    fleet = 'vehicles' in data
    if fleet:
        both = sorted(_TASK_KEYS & set(data))
        if both:
            raise _err(source, both[0], 'no top-level start or target in a file with '
                       'vehicles (each vehicle has its own)')
    missing = sorted((_REQUIRED_FLEET_TOP if fleet else _REQUIRED_TOP) - set(data))
    if missing:
        raise _err(source, missing[0], 'a value (missing key)')
    if data['format_version'] != FORMAT_VERSION:
        raise _err(source, 'format_version', FORMAT_VERSION, data['format_version'])
    sections = {name: _section(source, name, cls, data.get(name)) for name, cls in _SECTIONS}
    params = MethodParams(**sections)
    obstacles = []
    raw_obstacles = data['obstacles']
    if not isinstance(raw_obstacles, list):
        raise _err(source, 'obstacles', 'a list')
    seen = set()
    for i, raw in enumerate(raw_obstacles):
        where = f'obstacles[{i}]'
        if not isinstance(raw, dict):
            raise _err(source, where, 'a mapping')
        extra = sorted(set(raw) - {'id', 'radius_m', 'position_m', 'velocity_schedule'})
        if extra:
            raise _err(source, f'{where}.{extra[0]}',
                       'one of id, radius_m, position_m, velocity_schedule (unknown key)')
        for key in ('id', 'radius_m', 'position_m'):
            if key not in raw:
                raise _err(source, f'{where}.{key}', 'a value (missing key)')
        oid = raw['id']
        if not isinstance(oid, str) or not oid or oid in seen:
            raise _err(source, f'{where}.id', 'a unique non-empty string', oid)
        seen.add(oid)
        radius = _number(source, f'{where}.radius_m', raw['radius_m'])
        if radius <= 0:
            raise _err(source, f'{where}.radius_m', 'a number > 0', radius)
        sched_raw = raw.get('velocity_schedule') or [{'t_s': 0.0, 'velocity_mps': [0, 0, 0]}]
        schedule = []
        for j, entry in enumerate(sched_raw):
            key = f'{where}.velocity_schedule[{j}]'
            if not isinstance(entry, dict) or set(entry) != {'t_s', 'velocity_mps'}:
                raise _err(source, key, 'a mapping with exactly t_s and velocity_mps', entry)
            t0 = _number(source, key + '.t_s', entry['t_s'])
            if (j == 0 and t0 != 0.0) or (j > 0 and t0 <= schedule[-1][0]):
                raise _err(source, key + '.t_s', 'times starting at 0 and increasing', t0)
            schedule.append((t0, _vec(source, key + '.velocity_mps', entry['velocity_mps'])))
        position = _vec(source, f'{where}.position_m', raw['position_m'])
        obstacles.append(Obstacle(oid, radius, position, tuple(schedule)))
    generator = data.get('generator') or {}
    if not isinstance(generator, dict):
        raise _err(source, 'generator', 'a mapping')
    name = str(data.get('name', os.path.basename(source)))
    if fleet:
        vehicles = _vehicles_from(source, data['vehicles'])
    else:
        vehicles = (one_vehicle(
            params, _vec(source, 'start_position_m', data['start_position_m']),
            _vec(source, 'target_position_m', data['target_position_m']),
            _vec(source, 'start_velocity_mps', data.get('start_velocity_mps', [0.0, 0.0, 0.0]))),)
    return Scenario(name=name, params=params, vehicles=vehicles, obstacles=tuple(obstacles),
                    generator=generator)


HEADER = """\
# avo_ismc scenario (format {version}). Units are SI and in the key names.
# Obstacles: piecewise-constant velocities; position at t is the exact integral.
# {note}
"""


def save_scenario(scenario: Scenario, path: str, note: str = '') -> None:
    """Write ``scenario`` to YAML at ``path``; floats round-trip exactly."""
    text = yaml.safe_dump(scenario_to_dict(scenario), sort_keys=False, default_flow_style=None,
                          width=100)
    with open(path, 'w', encoding='utf-8') as f:
        f.write(HEADER.format(version=FORMAT_VERSION, note=note or scenario.name))
        f.write(text)


def read_yaml(path, error=ValueError, what=None):
    """Return a YAML file's content; ``error`` (naming ``what``, default the path) if it cannot."""
    what = what or path
    try:
        with open(path, encoding='utf-8') as f:
            return yaml.safe_load(f)
    except OSError as exc:
        raise error(f'{what}: cannot read: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise error(f'{what}: not valid YAML: {exc}') from None


def load_scenario(path: str = None) -> Scenario:
    """Load a scenario from YAML; ``None`` loads the installed default (the paper's)."""
    path = path or default_scenario_path()
    return scenario_from_dict(read_yaml(path, ScenarioError), source=path)


def config_dirs():
    """Directories searched for config files, most specific first."""
    here = os.path.dirname(os.path.abspath(__file__))
    dirs = [os.path.normpath(os.path.join(here, '..', '..', 'config'))]   # source checkout
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(os.path.join(get_package_share_directory('avo_ismc'), 'config'))
    except Exception:   # no ament index (plain pip install) or package not on it
        pass
    # installed layout: <prefix>/lib/pythonX.Y/site-packages/avo_ismc/core
    prefix = os.path.normpath(os.path.join(here, *(['..'] * 5)))
    dirs.append(os.path.join(prefix, 'share', 'avo_ismc', 'config'))
    return dirs


def config_file(name) -> Optional[str]:
    """Return the path of the package's config file ``name`` (:func:`config_dirs`), or None."""
    return next((path for path in (os.path.join(d, name) for d in config_dirs())
                 if os.path.isfile(path)), None)


def default_scenario_path() -> str:
    """Path of the paper's scenario file, from the source tree or the installed share."""
    path = config_file(DEFAULT_SCENARIO_FILE)
    if path is None:
        raise ScenarioError(f'{DEFAULT_SCENARIO_FILE} not found in any of {config_dirs()}')
    return path
