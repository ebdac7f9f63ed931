"""
What the four nodes share: QoS, parameters, the input guard, and the main() runner.

QoS of every topic: reliable, keep-last with a depth of ``STREAM_DEPTH`` (2000) samples, and
transient-local durability. The largest burst is one ``obstacles/odom`` message per obstacle
(every 10th update by default), so the depth holds the bursts of 1,000 obstacles: a burst is
never dropped by the history. Transient-local means a subscriber that matches late still gets
the samples that were published before it matched. A ``ros2 topic echo`` with default QoS
(reliable, volatile) is compatible with these publishers.
"""

from collections import Counter
import math
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from avo_ismc.ros.validation import Rejected, StampOrder

STREAM_DEPTH = 2000
STREAM_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=STREAM_DEPTH, durability=DurabilityPolicy.TRANSIENT_LOCAL)
MODES = ('lockstep', 'realtime')
BIG = 1e9


class ConfigError(ValueError):
    """An invalid parameter value; the message names the parameter and the allowed range."""


def declare(node, name, default, description, low=None, high=None, read_only=False,
            choices=None):
    """
    Declare a parameter with a descriptor (and range) and return its value.

    ``low``/``high`` become a FloatingPointRange or IntegerRange for scalars and are checked
    per element for arrays; ``choices`` restricts strings. Raises :class:`ConfigError`.
    """
    desc = ParameterDescriptor(name=name, description=description, read_only=read_only)
    is_array = isinstance(default, (list, tuple))
    scalar = default[0] if is_array else default
    if low is not None or high is not None:
        lo = -BIG if low is None else low
        hi = BIG if high is None else high
        if is_array:
            desc.additional_constraints = f'each element in [{lo}, {hi}]'
        elif isinstance(scalar, bool):
            pass
        elif isinstance(scalar, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                            to_value=float(hi), step=0.0)]
    if choices:
        desc.additional_constraints = 'one of: ' + ', '.join(choices)
    try:
        value = node.declare_parameter(name, default, desc).value
    except Exception as exc:   # rclpy raises several exception types here
        raise ConfigError(f'parameter {name!r}: {exc}') from None
    check(name, value, default, low, high, choices)
    if not hasattr(node, '_avo_specs'):
        node._avo_specs = {}
    node._avo_specs[name] = (default, low, high, choices)
    return list(value) if is_array else value


def reject_unknown_parameters(node):
    """
    Raise :class:`ConfigError` for a parameter given to the node that it does not declare.

    rclpy silently ignores such values (a typo in a parameters file would otherwise go
    unnoticed); the overrides are those of ``--params-file`` and ``-p``.
    """
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    unknown = sorted(k for k in overrides if not node.has_parameter(k))
    if unknown:
        known = ', '.join(sorted(getattr(node, '_avo_specs', {})))
        raise ConfigError(f'unknown parameter(s) {", ".join(map(repr, unknown))} for node '
                          f'{node.get_name()!r}; it declares: {known}')


def validate_updates(node, apply=None, attributes=()):
    """
    Validate parameter updates at run time (a set-parameters callback).

    Each new value is checked as at start-up (type, finiteness, range, choices); then
    ``apply(values)`` with the dict of the new values may check the combination (raising
    ``ValueError``/``ConfigError``) and take it into use. Last, each parameter named in
    ``attributes`` that changed is set on the node as the attribute of the same name. A
    rejected update is reported to the caller with the reason, and changes nothing.
    """
    from rcl_interfaces.msg import SetParametersResult
    specs = getattr(node, '_avo_specs', {})

    def on_set(parameters):
        values = {}
        try:
            for prm in parameters:
                # rclpy itself refuses a change of type and writes to read-only parameters
                if prm.name in specs:
                    default, low, high, choices = specs[prm.name]
                    check(prm.name, prm.value, default, low, high, choices)
                    values[prm.name] = (list(prm.value) if isinstance(default, (list, tuple))
                                        else prm.value)
            if apply is not None and values:
                apply(values)
        except (ConfigError, ValueError, TypeError) as exc:
            node.get_logger().warning(f'parameter update rejected: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        for name in attributes:
            if name in values:
                setattr(node, name, values[name])
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


def declare_mode(node):
    """Declare the read-only ``mode`` parameter (lockstep or realtime) and return it."""
    return declare(node, 'mode', 'lockstep', 'lockstep or realtime', choices=MODES,
                   read_only=True)


def check(name, value, default, low=None, high=None, choices=None):
    """Validate one value as :func:`declare` does; raise :class:`ConfigError`."""
    if isinstance(default, (list, tuple)):
        values = list(value)
        if len(values) != len(default):
            raise ConfigError(f'parameter {name!r} must have {len(default)} elements, '
                              f'got {len(values)}')
    else:
        values = [value]
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f'parameter {name!r} must be finite, got {v}')
        if low is not None and v < low or high is not None and v > high:
            raise ConfigError(f'parameter {name!r} = {value} is outside the allowed range '
                              f'[{low}, {high}]')
    if choices and value not in choices:
        raise ConfigError(f'parameter {name!r} must be one of {list(choices)}, got {value!r}')


def run_node(factory, args=None):
    """
    Run a node as ``demo_nodes_py`` does: init, spin until Ctrl-C or shutdown, clean up.

    The node spins in an executor of its own, which is shut down before the context.

    An invalid parameter ends the process at once with exit code 2 and a one-line message.
    """
    rclpy.init(args=args)
    # an executor of our own, shut down below: a global one created after an early Ctrl-C
    # would be collected at exit, after the context, and could crash there
    executor = SingleThreadedExecutor()
    node = None
    code = 0
    try:
        node = factory()
        reject_unknown_parameters(node)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        name = getattr(factory, 'NODE_NAME', factory.__name__)
        print(f'{name}: invalid configuration: {exc}', file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            guard = getattr(node, 'guard', None)
            if guard is not None:
                if rclpy.ok():
                    node.get_logger().info(guard.summary())
                else:       # after Ctrl-C the context is gone, and with it /rosout
                    print(f'[{node.get_name()}]: {guard.summary()}', file=sys.stderr,
                          flush=True)
            node.destroy_node()
        try:
            executor.shutdown(timeout_sec=0)
        except Exception:       # the context may already be gone
            pass
        rclpy.try_shutdown()
    return code


class InputGuard:
    """
    The gate of a node's inputs: checks, rejection counts, throttled warnings, diagnostics.

    :meth:`callback` wraps a subscription callback: the message goes through a ``check_*``
    function of :mod:`avo_ismc.ros.validation` and the stamp-order check, and reaches the
    handler only if both pass, and the node-clock time of the latest accepted message of each
    topic is kept (:meth:`stale`). A rejected message is counted per (topic, kind) and logged as a
    warning that names the topic and the field, at most once per second per topic. The counts
    are published once per second (steady clock) on ``/diagnostics`` as a DiagnosticArray with
    one status named after the node, and logged when the node stops.
    """

    WARN_PERIOD_S = 1.0

    def __init__(self, node, extra=None):
        self.node = node
        self.counts = Counter()
        self.order = StampOrder()
        self.heard_ns = {}      # topic -> node-clock ns of its latest accepted message
        self._last_warn = {}
        self._extra = extra or (lambda: {})
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._timer = node.create_timer(1.0, self.publish_diagnostics,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def total(self):
        """Return the number of rejected messages so far."""
        return sum(self.counts.values())

    def reject(self, topic, exc: Rejected):
        """Count a rejected message and warn (throttled per topic)."""
        self.counts[(topic, exc.kind)] += 1
        now = time.monotonic()
        if now - self._last_warn.get(topic, -math.inf) >= self.WARN_PERIOD_S:
            self._last_warn[topic] = now
            on_topic = sum(n for (t, _), n in self.counts.items() if t == topic)
            self.node.get_logger().warning(
                f'{topic}: rejected a message ({exc.kind}): {exc.field}: {exc.reason}; '
                f'{on_topic} rejected on {topic} so far')

    def callback(self, topic, check, handler, stream=None):
        """
        Return a subscription callback that checks a message, then calls ``handler``.

        ``check(msg)`` returns a tuple whose first item is the stamp in ns; ``stream(values)``
        (default: one stream per topic) names the stream whose stamps must not go back. The
        handler may raise :class:`Rejected` as well; only a message it takes counts as the
        last accepted stamp.
        """
        def on_message(msg):
            try:
                values = check(msg)
                key = (topic, stream(values) if stream else None)
                self.order.check(key, values[0])
                handler(*values)        # may reject the message too (an unknown id)
            except Rejected as exc:
                self.reject(topic, exc)
                return
            self.order.accept(key, values[0])
            self.heard_ns[topic] = self.node.get_clock().now().nanoseconds
        return on_message

    def stale(self, topic, now_ns, timeout_s):
        """Whether ``topic`` has had no accepted message for more than ``timeout_s``."""
        return now_ns - self.heard_ns.get(topic, -math.inf) > timeout_s * 1e9

    def diagnostics(self):
        """Return the status values: rejections per topic and kind, then the node's extras."""
        values = {'rejected_total': str(self.total)}
        for (topic, kind), n in sorted(self.counts.items()):
            values[f'rejected {topic} {kind}'] = str(n)
        values.update({k: str(v) for k, v in self._extra().items()})
        return values

    def publish_diagnostics(self):
        """Publish the counts on ``/diagnostics``."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        status = DiagnosticStatus(name=self.node.get_fully_qualified_name(),
                                  hardware_id='avo_ismc')
        status.level = DiagnosticStatus.WARN if self.total else DiagnosticStatus.OK
        status.message = f'{self.total} input messages rejected'
        status.values = [KeyValue(key=k, value=v) for k, v in self.diagnostics().items()]
        msg.status = [status]
        self._pub.publish(msg)

    def summary(self):
        """Return a one-line account of the rejections, for the log at shutdown."""
        if not self.counts:
            return 'no input message rejected'
        return 'rejected input messages: ' + ', '.join(
            f'{topic} {kind} {n}' for (topic, kind), n in sorted(self.counts.items()))
