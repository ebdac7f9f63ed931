"""
The method's parameters of a recorded flight, and where each came from. No rclpy.

Each vehicle's guidance and controller parameters are taken, each parameter from the first of:

1. ``--params FILE``: a node parameters file, as the nodes take it (``--ros-args
   --params-file``): the sections whose node name matches the node (``/**``, ``guidance``,
   ``/**/guidance``, ``/uav1/guidance``, with rcl's wildcards ``*`` and ``**``), in file order;
2. the bag's run record (a bag that the orchestrator recorded: every node's parameters);
3. ``/parameter_events``, when the bag has it: the values each node declared or set
   (``ros2 bag record`` started before the nodes, or a parameter set during the flight);
4. the guidance's first ``guidance/status``: ``method``, ``v_max_mps``, ``vehicle_radius_m``
   and ``target_position_m``;
5. the documented defaults (docs/interface.md), which are the paper's.

:func:`describe` says which applied, in one line per source.
"""

from dataclasses import dataclass, field, replace
import math
import re
from typing import Dict, List, Optional, Tuple

import yaml

from avo_ismc.bag.storage import BagError
from avo_ismc.core.params import ControllerParams, DisturbanceParams, GuidanceParams
from avo_ismc.core.params import MethodParams, SimulationParams, VehicleParams
from avo_ismc.core.scenario import read_yaml
from avo_ismc.ros.wire import interface
from avo_ismc.ros.wire.node_config import (build_groups, CONTROLLER, entries, flatten, GUIDANCE,
                                           GuidanceNodeConfig)

FILE, RECORD, EVENTS, STATUS, DEFAULT = ('--params', 'the run record', '/parameter_events',
                                         'guidance/status', 'defaults')
SOURCES = (FILE, RECORD, EVENTS, STATUS, DEFAULT)
#: the guidance/status values that name a parameter of the guidance
STATUS_PARAMETERS = {'method': 'method', 'v_max_mps': 'v_max_mps',
                     'vehicle_radius_m': 'vehicle_radius_m',
                     'target_position_m': 'target_position_m'}


def _node_pattern(key):
    """Return a regex for a parameters file's node key (rcl's ``*`` and ``**`` wildcards)."""
    regex = ''
    for token in str(key).strip('/').split('/'):
        if token == '**':
            regex += '(?:/[^/]+)*'
        else:
            regex += '/' + '[^/]*'.join(re.escape(part) for part in token.split('*'))
    return re.compile(regex + r'\Z')


def file_parameters(content, node_fqn):
    """
    Return ``{parameter: value}`` that a parameters file gives the node ``node_fqn``.

    ``content``: the parsed file. The sections whose key matches the node's full name, in the
    file's order, later ones overriding earlier ones.
    """
    out = {}
    if not isinstance(content, dict):
        return out
    for key, section in content.items():
        if not isinstance(section, dict) or not _node_pattern(str(key)).match(node_fqn):
            continue
        out.update(flatten(section.get('ros__parameters') or {}))
    return out


def load_parameters_file(path):
    """Read a node parameters file; :class:`BagError` (an input error) when it is not one."""
    content = read_yaml(path, BagError, f'--params {path}')
    if not isinstance(content, dict) or not any(
            isinstance(v, dict) and 'ros__parameters' in v for v in content.values()):
        raise BagError(f'--params {path}: not a node parameters file (no section with '
                       'ros__parameters, as `--ros-args --params-file` takes)')
    return content


def status_parameters(values):
    """Return the guidance parameters that one ``guidance/status``'s values name."""
    out = {}
    for key, name in STATUS_PARAMETERS.items():
        text = values.get(key)
        if text is None or text == '':
            continue
        try:
            if key == 'method':
                out[name] = text
            elif key == 'target_position_m':
                vec = [float(x) for x in text.split()]
                if len(vec) == 3 and all(math.isfinite(x) for x in vec):
                    out[name] = vec
            else:
                number = float(text)
                if math.isfinite(number):
                    out[name] = number
        except ValueError:
            continue
    return out


@dataclass
class FlightParameters:
    """
    One vehicle's parameters, as a flight's analysis and its re-decision use them.

    ``guidance``: its node's groups (``node``, ``vehicle``, ``task``, ``simulation``,
    ``guidance``: :func:`~avo_ismc.ros.wire.node_config.build_groups`); ``controller``: the
    controller node's; ``sources``: ``{parameter: source}`` of every guidance parameter given
    (the rest are defaults); ``target_known``: whether a source gave the target.
    """

    guidance: object             # GuidanceValues (node_config.values_class)
    controller: object           # VelocityControllerValues
    sources: Dict[str, str] = field(default_factory=dict)
    target_known: bool = True

    @property
    def node(self) -> GuidanceNodeConfig:
        """The guidance node's own settings."""
        return self.guidance.node

    @property
    def method(self) -> str:
        """``ismc`` or ``avo``."""
        return self.node.method

    @property
    def params(self) -> GuidanceParams:
        """The decision's parameters."""
        return self.guidance.guidance

    @property
    def radius_m(self) -> float:
        """rho_A."""
        return float(self.guidance.vehicle.radius_m)

    @property
    def target(self) -> Tuple[float, float, float]:
        """The target at the start (NaN when no source gave one)."""
        if not self.target_known:
            return (math.nan,) * 3
        return tuple(self.guidance.task.target_position_m)

    def method_params(self, dt_s) -> MethodParams:
        """Return the :class:`MethodParams` of these settings, stepping at ``dt_s``."""
        c = self.controller
        d_max = tuple(float(x) for x in c.node.d_max_n)
        sim = self.guidance.simulation
        return MethodParams(
            vehicle=VehicleParams(mass_kg=c.vehicle.mass_kg,
                                  gravity_mps2=c.vehicle.gravity_mps2, radius_m=self.radius_m),
            disturbance=DisturbanceParams(kind='constant', amplitude_n=d_max),
            controller=ControllerParams(k_gain_n=tuple(c.controller.k_gain_n)),
            guidance=self.params,
            simulation=SimulationParams(dt_s=dt_s, t_final_s=max(dt_s, 1e7),
                                        target_tolerance_m=sim.target_tolerance_m))

    def with_file(self, content, fqn_guidance, fqn_controller):
        """Return these settings with a parameters file's values over them."""
        return _resolve({FILE: file_parameters(content, fqn_guidance)},
                        {FILE: file_parameters(content, fqn_controller)}, self)


def _merge(flat_by_source, node_name):
    """Return ``(values, sources)``: each parameter from the first source that has it."""
    table = entries(node_name)
    values, sources = {}, {}
    for source in SOURCES:
        for name, value in (flat_by_source.get(source) or {}).items():
            if name in table and name not in values:
                values[name] = value
                sources[name] = source
    return values, sources


def _resolve(guidance_by_source, controller_by_source, base=None):
    g_values, g_sources = _merge(guidance_by_source, GUIDANCE)
    c_values, _ = _merge(controller_by_source, CONTROLLER)
    # the controller's method and filter constant follow the guidance's unless given
    for name in ('method', 'delta_s'):
        if name in g_values and name not in c_values:
            c_values[name] = g_values[name]
    try:
        guidance = build_groups(GUIDANCE, g_values, base.guidance if base else None)
        controller = build_groups(CONTROLLER, c_values, base.controller if base else None)
    except ValueError as exc:
        where = ', '.join(sorted({s for s in g_sources.values()})) or 'defaults'
        raise BagError(f'the parameters ({where}): {exc}') from None
    sources = dict(base.sources) if base else {}
    sources.update(g_sources)
    known = 'target_position_m' in g_values or bool(base and base.target_known)
    return FlightParameters(guidance, controller, sources, known)


def resolve(file_guidance=None, file_controller=None, record_guidance=None,
            record_controller=None, events_guidance=None, events_controller=None,
            status=None) -> FlightParameters:
    """
    Return one vehicle's :class:`FlightParameters` from every source (module docstring).

    Each argument is a ``{parameter: value}`` of one source for one node (None: none).
    """
    return _resolve({FILE: file_guidance, RECORD: record_guidance, EVENTS: events_guidance,
                     STATUS: status},
                    {FILE: file_controller, RECORD: record_controller, EVENTS: events_controller})


def describe(params: FlightParameters) -> str:
    """Return one line: which source gave which guidance parameters, the rest defaults."""
    by_source: Dict[str, List[str]] = {}
    for name, source in params.sources.items():
        by_source.setdefault(source, []).append(name)
    parts = []
    for source in SOURCES:
        names = sorted(by_source.get(source, []))
        if not names:
            continue
        if source in (FILE, RECORD) or len(names) > 6:
            parts.append(f'{source} ({len(names)} parameters)')
        else:
            parts.append(f'{source} ({", ".join(names)})')
    if not params.target_known:
        parts.append('no target (no goal_pose, no status, no parameter gave one)')
    if not parts:
        return 'defaults (docs/interface.md)'
    return '; '.join(parts + ['defaults for the rest'])


def with_guidance(params: FlightParameters, **changes) -> FlightParameters:
    """Return ``params`` with some :class:`GuidanceParams` fields changed."""
    return replace(params, guidance=replace(
        params.guidance, guidance=replace(params.guidance.guidance, **changes)))


def record_sections(record) -> Optional[dict]:
    """Return ``{node name: {parameter: value}}`` of a run record (None without one)."""
    if not record:
        return None
    try:
        return yaml.safe_load(record.get('node_parameters', '') or '{}') or {}
    except yaml.YAMLError:
        return None


def record_node(sections, namespace, node):
    """Return the run record's values of ``node`` in ``namespace`` (None without them)."""
    if sections is None:
        return None
    for key in (interface.full_name(namespace, node), node if namespace == '/' else None):
        if key is not None and key in sections:
            return flatten(sections[key])
    return None
