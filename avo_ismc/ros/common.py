"""
What the four nodes share: QoS by role, the input guard, the node base class, main().

The QoS of each topic comes from its role in the interface table (:mod:`avo_ismc.ros.interface`,
which documents the roles). :class:`AvoNode` declares the node's parameters from its schema
(:mod:`avo_ismc.ros.parameters`), creates its publishers and guarded subscriptions by topic key,
and is what :func:`run_node` spins.
"""

from collections import Counter
import gc
import math
import os
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from avo_ismc.ros import interface
from avo_ismc.ros.parameters import ConfigError, ParameterSet
from avo_ismc.ros.validation import Rejected, StampOrder

__all__ = ['AvoNode', 'ConfigError', 'InputGuard', 'make_executor', 'qos_profile', 'run_node',
           'spin_for']

EXECUTORS = ('events', 'single')


def make_executor(context=None):
    """
    Return the executor the nodes and the recorder spin in.

    rclpy's ``EventsExecutor`` by default: it dispatches a message for about a tenth of the CPU
    of the ``SingleThreadedExecutor`` (``benchmarks/lockstep.py`` measures both). It is
    experimental in rclpy 7.1.6, and its ``spin()`` and ``spin_once()`` without a timeout
    never dispatch anything here (they busy-loop at 100 % CPU and ignore SIGINT), so it is only
    ever spun with a finite timeout (:func:`spin_for`). ``AVO_ISMC_EXECUTOR=single`` selects
    the ``SingleThreadedExecutor`` instead.
    """
    kind = os.environ.get('AVO_ISMC_EXECUTOR', 'events')
    if kind not in EXECUTORS:
        raise ValueError(f'AVO_ISMC_EXECUTOR must be one of {EXECUTORS}, got {kind!r}')
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_for(executor, seconds):
    """Run ready callbacks for ``seconds`` (never without a timeout: see make_executor)."""
    executor.spin_until_future_complete(Future(), timeout_sec=seconds)


def qos_profile(role) -> QoSProfile:
    """Return the QoS profile of a role of the interface table."""
    spec = interface.QOS_ROLES[role]
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=spec.depth,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                                  else DurabilityPolicy.VOLATILE))


def message_class(type_name):
    """Return the Python class of a ``pkg/msg/Type`` interface."""
    import importlib
    package, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


class InputGuard:
    """
    The gate of a node's inputs: checks, rejection counts, throttled warnings, diagnostics.

    :meth:`callback` wraps a subscription callback: the message goes through a ``check_*``
    function of :mod:`avo_ismc.ros.validation` and the stamp-order check, and reaches the
    handler only if both pass. A rejected message is counted per (topic, kind) and logged as a
    warning that names the topic and the field, at most once per second per topic. The counts
    are published once per second (steady clock) on ``/diagnostics`` as a DiagnosticArray with
    one status named after the node, and logged when the node stops.
    """

    WARN_PERIOD_S = 1.0

    def __init__(self, node, extra=None):
        self.node = node
        self.counts = Counter()
        self.order = StampOrder()
        self._last_warn = {}
        self._extra = extra or (lambda: {})
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType
        spec = interface.topic('diagnostics')
        self._pub = node.create_publisher(DiagnosticArray, spec.name, qos_profile(spec.qos))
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
        return on_message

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


class AvoNode(Node):
    """
    A node of the system: parameters from its schema, topics by key, every input guarded.

    Subclasses set ``NODE_NAME`` and may override :meth:`diagnostic_values`.
    """

    NODE_NAME = ''

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.parameter_set = ParameterSet(self, self.NODE_NAME)
        self.guard = InputGuard(self, extra=self.diagnostic_values)

    @property
    def values(self):
        """The node's parameter groups (see :class:`~avo_ismc.ros.parameters.ParameterSet`)."""
        return self.parameter_set.values

    def diagnostic_values(self):
        """Extra values of the node's ``/diagnostics`` status."""
        return {}

    def publisher(self, key):
        """Create the publisher of topic ``key`` of the interface table."""
        spec = interface.topic(key)
        return self.create_publisher(message_class(spec.type_name), spec.name,
                                     qos_profile(spec.qos))

    def subscribe(self, key, check, handler, stream=None, raw=True, vehicle=None):
        """
        Subscribe to topic ``key`` through the input guard (see :meth:`InputGuard.callback`).

        With ``raw`` (the default) the check gets the message's CDR bytes, which
        :mod:`avo_ismc.ros.validation` reads far faster than rclpy deserialises them.
        ``vehicle``: that vehicle's topic, ``/<vehicle>/<name>``, instead of this node's own.
        """
        spec = interface.topic(key)
        name = spec.name if vehicle is None else interface.vehicle_topic_name(key, vehicle)
        return self.create_subscription(
            message_class(spec.type_name), name,
            self.guard.callback(name, check, handler, stream), qos_profile(spec.qos), raw=raw)

    def shutdown_summary(self):
        """Log the rejections at shutdown (on stderr once the context is gone)."""
        if rclpy.ok():
            self.get_logger().info(self.guard.summary())
        else:       # after Ctrl-C the context is gone, and with it /rosout
            print(f'[{self.get_name()}]: {self.guard.summary()}', file=sys.stderr, flush=True)


def run_node(factory, args=None):
    """
    Run a node as ``demo_nodes_py`` does: init, spin until Ctrl-C or shutdown, clean up.

    The node spins in an executor of its own, which is shut down before the context.

    An invalid parameter ends the process at once with exit code 2 and a one-line message.
    With ``AVO_ISMC_PROFILE=<directory>`` in the environment the node runs under cProfile and
    writes ``<directory>/<node>.prof`` when it stops.
    """
    profile_dir = os.environ.get('AVO_ISMC_PROFILE')
    if profile_dir:
        import cProfile
        profiler = cProfile.Profile()
        try:
            return profiler.runcall(_run_node, factory, args)
        finally:
            os.makedirs(profile_dir, exist_ok=True)
            profiler.dump_stats(os.path.join(profile_dir, f'{factory.NODE_NAME}.prof'))
    return _run_node(factory, args)


def _run_node(factory, args):
    return run_nodes([factory], args)


def run_nodes(factories, args=None, namespace=None, name='nodes'):
    """
    Run several nodes in one process and one executor, as ROS 2 composition does.

    Each stays a node of its own in the graph (``namespace`` for all of them, if given); the
    process ends, as :func:`run_node`'s, on Ctrl-C, on shutdown or on an invalid parameter.
    """
    rclpy.init(args=args)
    # an executor of our own, shut down below: a global one created after an early Ctrl-C
    # would be collected at exit, after the context, and could crash there
    executor = make_executor()
    nodes = []
    code = 0
    factory = None
    kwargs = {} if namespace is None else {'namespace': namespace}
    try:
        for factory in factories:
            node = factory(**kwargs)
            nodes.append(node)
            node.parameter_set.reject_unknown()
            executor.add_node(node)
        # what start-up created lives as long as the node: keep it out of the collector's
        # walks, so that a collection pauses a realtime node for less
        gc.collect()
        gc.freeze()
        while rclpy.ok():
            spin_for(executor, 1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        where = factory.NODE_NAME if factory is not None else name
        print(f'{where}: invalid configuration: {exc}', file=sys.stderr, flush=True)
        code = 2
    except Exception:
        # a Ctrl-C shuts the context down at once, and whatever was using it then (a
        # callback publishing, a node being created) fails with it: that is the clean end
        if rclpy.ok():
            raise
    finally:
        # the executor goes first: the events executor holds callbacks on the node's
        # subscriptions, which DDS may still call while the node is destroyed
        try:
            executor.shutdown(timeout_sec=0)
        except Exception:       # the context may already be gone
            pass
        for node in nodes:
            node.shutdown_summary()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
