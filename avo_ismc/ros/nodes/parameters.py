"""
ROS parameters declared from the schema of :mod:`avo_ismc.ros.wire.node_config`.

:class:`ParameterSet` declares every parameter of a node with a descriptor built from its field
spec (description with unit, a floating-point or integer range, the choices, read-only), checks
the values, and builds the node's typed values (one dataclass per node, from the schema): a
whole group becomes its dataclass (so the cross-field rules run), a part the dataclass of its
fields. Invalid values raise
:class:`ConfigError`, whose message names the parameter and what it allows.

:meth:`ParameterSet.on_update` validates run-time updates the same way and hands the new groups
to the node; a rejected update changes nothing and reports the reason.
"""

import sys

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)

from avo_ismc.ros.wire.node_config import build_groups, flatten, RENAMED, SCHEMAS

_INT64 = (-(2 ** 63), 2 ** 63 - 1)


class ConfigError(ValueError):
    """An invalid parameter value; the message names the parameter and the allowed range."""


def descriptor(ros_name, kind, spec, read_only) -> ParameterDescriptor:
    """Build the ParameterDescriptor of one parameter from its spec."""
    desc = ParameterDescriptor(name=ros_name, description=spec.text(), read_only=read_only)
    low = 0.0 if spec.positive and spec.low is None else spec.low
    bounded = low is not None or spec.high is not None
    if kind == 'float' and bounded:
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(-sys.float_info.max if low is None else low),
            to_value=float(sys.float_info.max if spec.high is None else spec.high), step=0.0)]
    elif kind == 'int' and bounded:
        desc.integer_range = [IntegerRange(
            from_value=int(_INT64[0] if low is None else low),
            to_value=int(_INT64[1] if spec.high is None else spec.high), step=1)]
    elif kind == 'vector3' and bounded:
        desc.additional_constraints = (f'3 elements, each in [{low}, {spec.high}]'
                                       + (' and > 0' if spec.positive else ''))
    if spec.positive and kind in ('float', 'int'):
        desc.additional_constraints = '> 0'
    if spec.choices:
        desc.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    return desc


class ParameterSet:
    """
    The declared parameters of one node, grouped as in :data:`node_config.SCHEMAS`.

    ``values`` is the node's typed values (:func:`~avo_ismc.ros.wire.node_config.values_class`):
    ``values.<group key>`` the group's dataclass instance, or the dataclass of its part.
    """

    def __init__(self, node, schema_name=None):
        self.node = node
        self.schema_name = schema_name or node.get_name()
        self.groups = SCHEMAS[self.schema_name]
        self.entries = {}           # ROS name -> (group, field, kind, spec)
        raw = {}
        for group in self.groups:
            for ros_name, name, kind, default, spec in group.entries():
                read_only = spec.read_only if group.read_only is None else group.read_only
                self.entries[ros_name] = (group, name, kind, spec)
                try:
                    value = node.declare_parameter(
                        ros_name, _to_ros_default(default),
                        descriptor(ros_name, kind, spec, read_only)).value
                except Exception as exc:    # rclpy raises several exception types here
                    raise ConfigError(f'parameter {ros_name!r}: {exc}') from None
                raw[ros_name] = value
        self.values = self._build(raw)

    def _build(self, raw, base=None):
        try:
            return build_groups(self.schema_name, raw, base)
        except ValueError as exc:       # a range, a choice, or a cross-field rule
            raise ConfigError(str(exc)) from None

    def names(self):
        """Return the names of every declared parameter."""
        return sorted(self.entries)

    def reject_unknown(self, shared=()):
        """
        Raise :class:`ConfigError` for a parameter given to the node that it does not declare.

        rclpy silently ignores such values, so a typo in a parameters file would go unnoticed.
        The values given (``--params-file``, ``-p``) are the node's parameter overrides; rclpy
        (Jazzy) offers no public accessor for them, so this reads ``_parameter_overrides``, and
        checks nothing if that attribute is ever gone. The ``qos_overrides.*`` parameters that
        rclpy declares for each publisher and subscription count as declared. ``shared``: the
        keys of the ``/**:`` sections of the parameters files (:func:`shared_keys`), which are
        meant for every node of a system, so a node ignores those it does not declare.
        """
        overrides = getattr(self.node, '_parameter_overrides', None) or {}
        unknown = sorted(k for k in overrides
                         if not self.node.has_parameter(k) and k not in shared)
        if unknown:
            hints = [f'{k!r} is now {RENAMED[k]}' for k in unknown if k in RENAMED]
            raise ConfigError(
                f'unknown parameter(s) {", ".join(map(repr, unknown))} for node '
                f'{self.node.get_name()!r}' + (f' ({"; ".join(hints)})' if hints else '')
                + f'; it declares: {", ".join(self.names())}')

    def on_update(self, apply=None):
        """
        Validate run-time updates; then ``apply(new values, changed names)`` takes them in.

        ``apply`` may raise ValueError or ConfigError to refuse the combination. A refused
        update changes nothing, is logged as a warning and returns its reason to the caller.
        """
        def on_set(parameters):
            raw = {p.name: p.value for p in parameters if p.name in self.entries}
            if not raw:
                return SetParametersResult(successful=True)
            try:
                values = self._build(raw, base=self.values)
                if apply is not None:
                    apply(values, set(raw))
            except (ConfigError, ValueError, TypeError) as exc:
                self.node.get_logger().warning(f'parameter update rejected: {exc}')
                return SetParametersResult(successful=False, reason=str(exc))
            self.values = values
            return SetParametersResult(successful=True)

        self.node.add_on_set_parameters_callback(on_set)


def params_files(args):
    """Return the ``--params-file`` paths of a command line's ``--ros-args`` sections."""
    out, ros = [], False
    args = list(args or [])
    for i, arg in enumerate(args):
        if arg == '--ros-args':
            ros = True
        elif arg == '--':
            ros = False
        elif ros and arg == '--params-file' and i + 1 < len(args):
            out.append(args[i + 1])
    return out


def shared_keys(args):
    """
    Return the parameter names of the ``/**:`` sections of the command line's parameters files.

    A file that cannot be read gives none here; rclpy reports it when the node starts.
    """
    import yaml
    keys = set()
    for path in params_files(args):
        try:
            with open(path, encoding='utf-8') as f:
                content = yaml.safe_load(f) or {}
        except (OSError, yaml.YAMLError):
            continue
        section = content.get('/**', {}) if isinstance(content, dict) else {}
        values = section.get('ros__parameters', {}) if isinstance(section, dict) else {}
        keys |= set(flatten(values))
    return keys


def _to_ros_default(default):
    return [float(x) for x in default] if isinstance(default, tuple) else default
