"""
QoS of every publisher and subscription: by role and mode, overridable, mismatches reported.

The roles are those of the interface table (:data:`avo_ismc.ros.wire.interface.QOS_ROLES`). The
design, whose table ``docs/interface.md`` gives:

* **Publishers** are reliable, keep-last, and transient-local where the role says so. A
  transient-local reliable publisher matches every subscriber (reliable or best effort,
  volatile or transient-local), so ``ros2 topic echo``, RViz, Foxglove and ``ros2 bag record``
  all receive from it with their defaults.
* **Subscriptions to inputs that may come from outside** (``Topic.external``: odometry,
  obstacles, goals, commands, wrenches, ``/clock``):

  - **realtime**: best effort, volatile, keep-last 1 for states and commands. They match a
    default-QoS publisher (reliable, volatile: ``ros2 topic pub``, most nodes) and a
    sensor-data one (best effort: drivers, PX4's uXRCE-DDS bridge) alike. Realtime acts on the
    newest sample, so a lost one costs one sample's age, which the guidance measures and
    reports, and a node that falls behind takes the newest state, not a backlog of old ones;
  - **lockstep**: the role's own profile, reliable and transient-local. Lockstep exists among
    the package's own nodes, whose publishers offer exactly that: no step is ever lost, and a
    subscriber that matches late still gets the samples it missed. The obstacle publisher's
    ``/clock`` also has a second, best-effort volatile subscription, so that it steps with
    ``ros2 bag play --clock`` or a simulator's clock too; it takes ``/clock`` only while no
    publisher matches the first, so that no message is handled or counted twice.
* **Internal topics** (the plant's start announcement, the recorder's progress) keep their role's
  profile in both modes.

Every publisher and subscription takes :class:`rclpy.qos_overriding_options.QoSOverridingOptions`
for history, depth, reliability and durability, so that a user sets them per topic with the
parameters ``qos_overrides.<topic>.<publisher|subscription>.<policy>`` (read-only, at start).

A subscription or publisher whose peer offers or requests an incompatible QoS gets one warning per
(topic, policy) naming both, and the count goes to ``/diagnostics`` (:class:`QosEvents`); so does
a publisher of another message type on an input's topic, which the graph shows (one warning per
topic).
"""

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSPolicyKind, QoSProfile,
                       ReliabilityPolicy)
from rclpy.qos_overriding_options import QoSOverridingOptions

from avo_ismc.ros.wire import interface

#: the policies a user may override per topic
OVERRIDABLE = (QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH, QoSPolicyKind.RELIABILITY,
               QoSPolicyKind.DURABILITY)


def qos_profile(role) -> QoSProfile:
    """Return the publishers' QoS profile of a role of the interface table."""
    spec = interface.QOS_ROLES[role]
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=spec.depth,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                                  else DurabilityPolicy.VOLATILE))


#: realtime keeps only the newest sample of these roles: a node that falls behind acts on the
#: newest state, never on a backlog of old ones (which would add their age to its latency)
NEWEST_ONLY = ('state', 'command')


def open_profile(role) -> QoSProfile:
    """
    Return the subscription profile that matches any publisher: best effort, volatile.

    Keep-last 1 for states and commands (:data:`NEWEST_ONLY`), the role's depth for the rest.
    """
    depth = 1 if role in NEWEST_ONLY else interface.QOS_ROLES[role].depth
    return QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                      depth=depth, durability=DurabilityPolicy.VOLATILE)


def subscription_profile(topic, mode) -> QoSProfile:
    """Return the QoS of a subscription to ``topic`` (an interface row) in ``mode``."""
    if topic.external and mode == 'realtime':
        return open_profile(topic.qos)
    return qos_profile(topic.qos)


def overriding_options(entity_id=None) -> QoSOverridingOptions:
    """Return the overriding options of every endpoint: history, depth, reliability, durability."""
    return QoSOverridingOptions(OVERRIDABLE, entity_id=entity_id)


def policy_name(kind) -> str:
    """Return the name of a QoS policy kind as rclpy logs it (``DURABILITY``)."""
    try:
        return QoSPolicyKind(kind).name
    except ValueError:
        return str(kind)


class QosEvents:
    """
    The incompatible-QoS events of one node's endpoints: one warning per (topic, policy), counts.

    ``subscription(topic)`` and ``publisher(topic)`` return the event callbacks to pass to
    ``create_subscription`` and ``create_publisher``.
    """

    def __init__(self, logger):
        self.logger = logger
        self.counts = {}                # (topic, 'offered'|'requested', policy) -> events
        self.types = {}                 # (topic, 'publisher'|'subscription') -> events
        self.new = 0                    # events since the last take_new()

    def other_type(self, topic, side, their_type, their_node):
        """
        Count an endpoint of another message type on ``topic`` (one warning per topic, side).

        ``side``: this node's (``subscription``: a publisher of ``their_type`` on an input).
        The middleware matches nothing between them, so no message arrives to be rejected:
        only the graph shows it (:meth:`~avo_ismc.ros.nodes.common.InputGuard.check_types`).
        """
        key = (topic, side)
        first = key not in self.types
        self.types[key] = self.types.get(key, 0) + 1
        self.new += 1
        if first:
            other = 'publisher' if side == 'subscription' else 'subscription'
            self.logger.warning(
                f'{topic}: a {other} of another message type is on this topic ({their_type}, '
                f'node {their_node!r}); no messages pass between them. Check its type against '
                'docs/interface.md, or remap one of them')

    def _on_event(self, topic, side, info):
        policy = policy_name(info.last_policy_kind)
        key = (topic, side, policy)
        first = key not in self.counts
        self.counts[key] = self.counts.get(key, 0) + max(1, int(info.total_count_change))
        self.new += 1
        if first:
            who = ('a publisher offers' if side == 'requested' else 'a subscription requests')
            self.logger.warning(
                f'{topic}: {who} an incompatible QoS (policy {policy}); no messages pass '
                'between them. Set the other side\'s QoS, or this one\'s with the parameter '
                f'qos_overrides.{topic}.{"subscription" if side == "requested" else "publisher"}'
                f'.{policy.lower()}')

    def subscription(self, topic) -> SubscriptionEventCallbacks:
        """Return the event callbacks of a subscription to ``topic``."""
        return SubscriptionEventCallbacks(
            incompatible_qos=lambda info: self._on_event(topic, 'requested', info))

    def publisher(self, topic) -> PublisherEventCallbacks:
        """Return the event callbacks of a publisher of ``topic``."""
        return PublisherEventCallbacks(
            incompatible_qos=lambda info: self._on_event(topic, 'offered', info))

    @property
    def total(self):
        """Incompatible-QoS events so far."""
        return sum(self.counts.values())

    @property
    def type_total(self):
        """Events of an endpoint of another message type on a topic of the node's, so far."""
        return sum(self.types.values())

    def take_new(self):
        """Return the events since the last call, and start counting anew."""
        new, self.new = self.new, 0
        return new

    def values(self):
        """Return the counts as status values."""
        out = {'incompatible_qos_total': str(self.total),
               'incompatible_type_total': str(self.type_total)}
        for (topic, side, policy), n in sorted(self.counts.items()):
            out[f'incompatible_qos {topic} {side} {policy}'] = str(n)
        for (topic, side), n in sorted(self.types.items()):
            out[f'incompatible_type {topic} {side}'] = str(n)
        return out
