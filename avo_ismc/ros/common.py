"""
What the four nodes share: QoS, parameter declaration with descriptors, and the main() runner.

QoS of every topic: reliable, keep-last with a depth of ``STREAM_DEPTH`` (2000) samples, and
transient-local durability. A lockstep step publishes one ``obstacles/odom`` message per
obstacle, so the depth holds the bursts of dozens of steps of a 1,000-obstacle scene: a burst is
never dropped by the history. Transient-local means a subscriber that matches late still gets
the samples that were published before it matched. A ``ros2 topic echo`` with default QoS
(reliable, volatile) is compatible with these publishers.
"""

import math
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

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
    return list(value) if is_array else value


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

    An invalid parameter ends the process at once with exit code 2 and a one-line message.
    """
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        name = getattr(factory, 'NODE_NAME', factory.__name__)
        print(f'{name}: invalid configuration: {exc}', file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
