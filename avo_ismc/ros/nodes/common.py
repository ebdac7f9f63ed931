"""
What the four nodes share: the input guard, the node base class, main().

The QoS of each topic comes from its role in the interface table and the node's mode
(:mod:`avo_ismc.ros.wire.qos`). :class:`AvoNode` declares the node's parameters from its schema
(:mod:`avo_ismc.ros.nodes.parameters`), creates its publishers and guarded subscriptions by topic
key (each with QoS overriding options and incompatible-QoS events), publishes its
``diagnostic_updater``-style statuses (:mod:`avo_ismc.ros.nodes.diagnostics`), and is what
:func:`run_node` spins.
"""

from collections import Counter
import gc
import math
import os
import signal
import sys
import threading
import time

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future

from avo_ismc.ros.nodes import diagnostics

from avo_ismc.ros.nodes.parameters import ConfigError, ParameterSet, shared_keys
from avo_ismc.ros.wire import interface
from avo_ismc.ros.wire.qos import (overriding_options, qos_profile, QosEvents,
                                   subscription_profile)
from avo_ismc.ros.wire.validation import Rejected, StampOrder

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


def message_class(type_name):
    """Return the Python class of a ``pkg/msg/Type`` interface."""
    import importlib
    package, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


class InputGuard:
    """
    The gate of a node's inputs: checks, rejection counts, throttled warnings, diagnostics.

    :meth:`callback` wraps a subscription callback: the message goes through a ``check_*``
    function of :mod:`avo_ismc.ros.wire.validation` and the stamp-order check, and reaches the
    handler only if both pass. A rejected message is counted per (topic, kind) and logged as a
    warning that names the topic and the field, at most once per second per topic. Once per
    second (steady clock) the node's statuses go out on ``/diagnostics``
    (:func:`avo_ismc.ros.nodes.diagnostics.status_array`): ``<node>: inputs`` with these counts and
    the incompatible-QoS events, and the node's own tasks. The counts are logged when the node
    stops.
    """

    WARN_PERIOD_S = 1.0
    #: the subscriptions whose topics' publishers :meth:`check_types` looks at, per period
    TYPE_CHECKS = 16

    def __init__(self, node, tasks=None):
        self.node = node
        self.counts = Counter()
        self.order = StampOrder()
        self.qos_events = QosEvents(node.get_logger())
        self._tasks = tasks or (lambda: [])
        self.required = []              # (topic, subscription) of the inputs the node needs
        self._other_types = set()       # (topic, gid) of publishers of another type, counted
        self._type_turn = 0             # the next subscription check_types looks at
        self._window = diagnostics.Window()
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType
        spec = interface.topic('diagnostics')
        self._pub = node.create_publisher(DiagnosticArray, spec.name, qos_profile(spec.qos),
                                          qos_overriding_options=overriding_options())
        self._timer = node.create_timer(diagnostics.PERIOD_S, self.publish_diagnostics,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def total(self):
        """Return the number of rejected messages so far."""
        return sum(self.counts.values())

    def reject(self, topic, exc: Rejected):
        """Count a rejected message and warn (throttled per topic)."""
        self.counts[(topic, exc.kind)] += 1
        on_topic = sum(n for (t, _), n in self.counts.items() if t == topic)
        self.node.warn_every(('rejected', topic),
                             f'{topic}: rejected a message ({exc.kind}): {exc.field}: '
                             f'{exc.reason}; {on_topic} rejected on {topic} so far',
                             self.WARN_PERIOD_S)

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

    def check_types(self):
        """
        Count the publishers of another message type on the node's input topics, once each.

        DDS matches no endpoints of different types, so their messages never arrive to be
        rejected, and Fast DDS (Jazzy) raises no incompatible-type event: the graph is asked
        instead, once per diagnostics period, for :data:`TYPE_CHECKS` of the subscriptions in
        turn (a guidance in a fleet of hundreds has a subscription per peer).
        """
        node = self.node
        subs = list(node.subscriptions)
        if not subs:
            return
        first = self._type_turn % len(subs)
        turn = (subs + subs)[first:first + min(self.TYPE_CHECKS, len(subs))]
        self._type_turn = first + len(turn)
        for sub in turn:
            cls = sub.msg_type
            ours = f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'
            for info in node.get_publishers_info_by_topic(sub.topic_name):
                key = (sub.topic_name, tuple(info.endpoint_gid))
                if info.topic_type != ours and key not in self._other_types:
                    self._other_types.add(key)
                    self.qos_events.other_type(sub.topic_name, 'subscription', info.topic_type,
                                               info.node_name)

    def inputs_task(self):
        """Return the ``inputs`` task of the last period (:func:`diagnostics.inputs_task`)."""
        self.check_types()
        stale_total, stale_what = self.node.stale_outputs()
        return diagnostics.inputs_task(self.counts, self.qos_events, self._window, stale_total,
                                       stale_what, self.unmatched())

    def unmatched(self):
        """Return the node's required inputs that no publisher is matched to yet."""
        return [topic for topic, sub in self.required if sub.get_publisher_count() < 1]

    def publish_diagnostics(self):
        """Publish the node's statuses on ``/diagnostics``."""
        node = self.node
        tasks = [self.inputs_task()] + list(self._tasks(self._window))
        self._pub.publish(diagnostics.status_array(
            node.get_clock().now().nanoseconds, node.get_name(), node.get_namespace(), tasks))

    def summary(self):
        """Return a one-line account of the rejections, for the log at shutdown."""
        if not self.counts:
            return 'no input message rejected'
        return 'rejected input messages: ' + ', '.join(
            f'{topic} {kind} {n}' for (topic, kind), n in sorted(self.counts.items()))


class AvoNode(Node):
    """
    A node of the system: parameters from its schema, topics by key, every input guarded.

    Subclasses set ``NODE_NAME`` and may override :meth:`diagnostic_tasks`. ``mode`` is the
    node's ``mode`` parameter (lockstep for a node without one); it selects the QoS of the
    subscriptions (:func:`avo_ismc.ros.wire.qos.subscription_profile`).
    """

    NODE_NAME = ''

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.parameter_set = ParameterSet(self, self.NODE_NAME)
        self.mode = getattr(self.values.node, 'mode', 'lockstep')
        self._warned = {}               # warn_every: key -> when it last warned
        self.guard = InputGuard(self, tasks=self.diagnostic_tasks)

    def say(self, level, text):
        """Log ``text`` at ``level`` ('info' or 'warning'), as a pure object's notice asks."""
        # rclpy holds each call site to one severity: a call of its own for each
        if level == 'warning':
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def warn_every(self, key, text, period_s=1.0):
        """
        Log ``text`` as a warning at most once per ``period_s`` (steady clock) for ``key``.

        rclpy's ``throttle_duration_sec`` finds the caller's frame before it throttles, about
        50 us a call: too much for a warning that may come at every period of a loaded host.
        """
        now = time.monotonic()
        if now - self._warned.get(key, -math.inf) >= period_s:
            self._warned[key] = now
            self.get_logger().warning(text)

    @property
    def values(self):
        """The node's parameter groups (see :class:`~.parameters.ParameterSet`)."""
        return self.parameter_set.values

    def diagnostic_tasks(self, window):
        """
        Return the node's own tasks for ``/diagnostics`` besides ``inputs``.

        Each is a :class:`~avo_ismc.ros.nodes.diagnostics.Task`; ``window`` gives the counts of the
        last period (:class:`~avo_ismc.ros.nodes.diagnostics.Window`).
        """
        return []

    #: steady seconds without a lockstep step after which a node says what it waits for
    LOCKSTEP_WAIT_S = 5.0

    def watch_lockstep(self, progress, waiting_for):
        """
        Say once, when no lockstep step came for :data:`LOCKSTEP_WAIT_S`, what is awaited.

        ``progress()`` returns a count that grows with every step. A bare node started in
        lockstep next to a live vehicle would otherwise publish nothing and give no reason.
        """
        from rclpy.clock import Clock, ClockType
        state = {'count': progress(), 'since': time.monotonic(), 'said': False}

        def check():
            count = progress()
            if count != state['count']:
                if state['said']:
                    self.get_logger().info('lockstep: stepping again')
                state.update(count=count, since=time.monotonic(), said=False)
            elif not state['said'] and time.monotonic() - state['since'] > self.LOCKSTEP_WAIT_S:
                state['said'] = True
                self.get_logger().warning(
                    f'lockstep: no step for {self.LOCKSTEP_WAIT_S:g} s; waiting for '
                    f'{waiting_for}. Next to a live vehicle, run with -p mode:=realtime')
        self._lockstep_watch = self.create_timer(1.0, check,
                                                 clock=Clock(clock_type=ClockType.STEADY_TIME))

    #: a realtime node's watchdog acts after this many periods without an output
    SILENT_PERIODS = 1.5

    def create_watchdog(self, act):
        """
        Return a timer that calls ``act`` once no output came for 1.5 periods, and on after.

        The periods and the outputs are the node's ``deadlines`` monitor's. Each output resets
        the timer (``timer.reset()``): a node whose inputs keep coming is never woken by it. A
        timer at the node's rate cost 1.7 % of a core per node on the 2-core host that flies
        four vehicles (``benchmarks/host_costs.py``), and each vehicle had two.
        """
        deadlines = self.deadlines

        def check():
            if deadlines.silent(self.get_clock().now().nanoseconds, periods=1.0):
                act()
        return self.create_timer(self.SILENT_PERIODS * deadlines.period_ns * 1e-9, check)

    def stale_outputs(self):
        """Return ``(outputs made from stale inputs so far, which inputs)``, for ``inputs``."""
        deadlines = getattr(self, 'deadlines', None)
        return (deadlines.stale, '') if deadlines is not None else (0, '')

    def deadline_tasks(self, window):
        """Return ``[deadlines task]`` of a realtime node (its ``deadlines`` monitor), or []."""
        deadlines = getattr(self, 'deadlines', None)
        return [diagnostics.deadlines_task(deadlines, window)] if deadlines is not None else []

    def publisher(self, key):
        """Create the publisher of topic ``key`` of the interface table."""
        spec = interface.topic(key)
        return self.create_publisher(
            message_class(spec.type_name), spec.name, qos_profile(spec.qos),
            event_callbacks=self.guard.qos_events.publisher(self.resolve_topic_name(spec.name)),
            qos_overriding_options=overriding_options())

    def subscribe(self, key, check, handler, stream=None, raw=True, vehicle=None, qos=None,
                  entity_id=None, gate=None, required=True):
        """
        Subscribe to topic ``key`` through the input guard (see :meth:`InputGuard.callback`).

        With ``raw`` (the default) the check gets the message's CDR bytes, which
        :mod:`avo_ismc.ros.wire.validation` reads far faster than rclpy deserialises them.
        ``vehicle``: that vehicle's topic, ``/<vehicle>/<name>``, instead of this node's own.
        ``qos``: another profile than the mode's; ``entity_id`` tells a second subscription
        to the same topic apart in its ``qos_overrides`` parameters; ``gate()``, when given,
        drops every message for which it is false before it is checked or counted.
        ``required``: an input the node needs (``inputs`` on ``/diagnostics`` names it in
        ``unmatched_inputs`` while no publisher is matched to it); goals are not.
        """
        spec = interface.topic(key)
        name = spec.name if vehicle is None else interface.vehicle_topic_name(key, vehicle)
        callback = self.guard.callback(name, check, handler, stream)
        if gate is not None:
            guarded = callback
            callback = lambda msg: guarded(msg) if gate() else None      # noqa: E731
        full = self.resolve_topic_name(name)
        sub = self.create_subscription(
            message_class(spec.type_name), name, callback,
            qos or subscription_profile(spec, self.mode), raw=raw,
            event_callbacks=self.guard.qos_events.subscription(full),
            qos_overriding_options=overriding_options(entity_id))
        if required and all(topic != full for topic, _ in self.guard.required):
            self.guard.required.append((full, sub))
        return sub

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


def run_nodes(factories, args=None, namespaces=(None,), name='nodes', shared=()):
    """
    Run several nodes in one process and one executor, as ROS 2 composition does.

    Each stays a node of its own in the graph: one of each factory in each of ``namespaces``
    (None: the one given by the arguments), created in that order, after one of each of
    ``shared`` in the namespace the arguments give. The process ends, as
    :func:`run_node`'s, on Ctrl-C, on shutdown or on an invalid parameter.

    A factory's ``prepare()``, if it has one, runs first, before ROS takes over the signals:
    the guidance loads (on a new install, compiles) its kernel there, and numba, which runs
    callbacks of its own while it compiles, could swallow a Ctrl-C that came then.
    """
    try:
        for factory in (*shared, *factories):
            getattr(factory, 'prepare', lambda: None)()
    except KeyboardInterrupt:       # a Ctrl-C while starting: a clean end
        return 0
    rclpy.init(args=args)
    # an executor of our own, shut down below: a global one created after an early Ctrl-C
    # would be collected at exit, after the context, and could crash there
    executor = make_executor()
    nodes = []
    code = 0
    factory = None
    keys = shared_keys(sys.argv if args is None else args)
    plan = [(factory, None) for factory in shared] + [
        (factory, namespace) for namespace in namespaces for factory in factories]
    try:
        for factory, namespace in plan:
            node = factory(**({} if namespace is None else {'namespace': namespace}))
            nodes.append(node)
            node.parameter_set.reject_unknown(keys)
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
        # a Ctrl-C in the middle of the start-up shuts the context down, and a parameter being
        # declared then fails as if it were invalid: that too is the clean end
        if rclpy.ok():
            where = factory.NODE_NAME if factory is not None else name
            print(f'{where}: invalid configuration: {exc}', file=sys.stderr, flush=True)
            code = 2
    except Exception:
        # a Ctrl-C shuts the context down at once, and whatever was using it then (a
        # callback publishing, a node being created) fails with it: that is the clean end
        if rclpy.ok():
            raise
    finally:
        # a Ctrl-C whose context shutdown made a call fail (caught above) may still raise its
        # KeyboardInterrupt here, in the middle of the clean-up: ignore SIGINT until it is done
        previous = _ignore_sigint()
        # the executor goes first: the events executor holds callbacks on the node's
        # subscriptions, which DDS may still call while the node is destroyed
        try:
            executor.shutdown(timeout_sec=0)
        except Exception:       # the context may already be gone
            pass
        for node in nodes:
            node.shutdown_summary()
            node.destroy_node()
        try:
            rclpy.try_shutdown()
        except Exception:
            # rclpy's signal handler shuts the context down from a thread of its own: when it
            # does so between try_shutdown's check and its call, rcl says "already called"
            if rclpy.ok():
                raise
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return code


def _ignore_sigint():
    """Ignore SIGINT (main thread only); return the handler it had, or None."""
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return previous
