"""
Joining input streams by stamp, and the two ways a node is driven by its inputs. No rclpy.

:class:`ExactTimeJoin` is message_filters' ExactTime policy for named streams: a set is complete
once every stream has a message with the same stamp. The nodes are driven in one of two ways
over the same node logic (a ``step(t_ns, values, ...)`` function):

* :class:`LockstepInputs`: each complete set is one step, at once;
* :class:`RealtimeInputs`: the newest message of each stream is kept; the node's timer asks for
  them with their **age**, which is judged from the message's stamp against the node's clock
  (never from when it arrived), so an old message replayed to a restarted node is stale.
"""

from dataclasses import dataclass
from typing import Any, Dict, Optional


@dataclass(frozen=True)
class JoinedSet:
    """The messages of every stream with stamp ``t_ns``: ``values[stream]``."""

    t_ns: int
    values: Dict[str, Any]


class ExactTimeJoin:
    """
    Sets of messages of the same stamp from several named streams.

    :meth:`add` files a message. When every stream has a message of stamp t, that set is
    returned, and every incomplete set older than t is dropped (counted in ``dropped``): in a
    lockstep run stamps complete in order, so an older incomplete set can never complete. A
    message stamped at or before the last completed stamp is late; it is ignored and counted in
    ``late``. A second message of a stream for a pending stamp replaces the first. At most
    ``max_pending`` stamps wait; beyond that the oldest is dropped.
    """

    def __init__(self, streams, max_pending=1000):
        self.streams = tuple(streams)
        if not self.streams:
            raise ValueError('a join needs at least one stream')
        self.max_pending = int(max_pending)
        self._pending = {}          # t_ns -> {stream: value}
        self.last_ns = None         # the newest completed stamp
        self.late = 0
        self.dropped = 0

    def add(self, stream, t_ns, value) -> Optional[JoinedSet]:
        """File ``value`` of ``stream`` at ``t_ns``; return the set it completes, if any."""
        if stream not in self.streams:
            raise KeyError(f'unknown stream {stream!r}; the join has {self.streams}')
        if self.last_ns is not None and t_ns <= self.last_ns:
            self.late += 1
            return None
        entry = self._pending.setdefault(t_ns, {})
        entry[stream] = value
        if len(entry) < len(self.streams):
            while len(self._pending) > self.max_pending:
                del self._pending[min(self._pending)]
                self.dropped += 1
            return None
        older = [t for t in self._pending if t < t_ns]
        for t in older:
            del self._pending[t]
        self.dropped += len(older)
        del self._pending[t_ns]
        self.last_ns = t_ns
        return JoinedSet(t_ns, {s: entry[s] for s in self.streams})

    def pending(self):
        """Return the stamps that wait for a stream, oldest first."""
        return sorted(self._pending)


class LockstepInputs:
    """Drive a node in lockstep: ``on_step(t_ns, values)`` for each complete set, in order."""

    def __init__(self, streams, on_step):
        self.join = ExactTimeJoin(streams)
        self.on_step = on_step

    def put(self, stream, t_ns, value):
        """Take a message; step if it completes the set of its stamp."""
        done = self.join.add(stream, t_ns, value)
        if done is not None:
            self.on_step(done.t_ns, done.values)


@dataclass(frozen=True)
class Sample:
    """The newest message of a stream and its stamp."""

    t_ns: int
    value: Any


class RealtimeInputs:
    """
    Drive a node in realtime: keep the newest message of each stream.

    A message older than the newest one of its stream (by stamp) does not replace it.
    """

    def __init__(self, streams):
        self.streams = tuple(streams)
        self.latest: Dict[str, Sample] = {}

    def put(self, stream, t_ns, value):
        """Take a message: keep it if it is the newest of its stream."""
        if stream not in self.streams:
            raise KeyError(f'unknown stream {stream!r}; the inputs are {self.streams}')
        held = self.latest.get(stream)
        if held is None or t_ns >= held.t_ns:
            self.latest[stream] = Sample(t_ns, value)

    def age_s(self, stream, now_ns) -> float:
        """Seconds from the stamp of the newest message of ``stream`` to ``now_ns`` (inf: none)."""
        held = self.latest.get(stream)
        return float('inf') if held is None else (now_ns - held.t_ns) * 1e-9

    def stale(self, now_ns, timeouts_s):
        """Return the streams of ``timeouts_s`` whose newest message is older than its timeout."""
        return tuple(s for s, timeout in timeouts_s.items() if self.age_s(s, now_ns) > timeout)

    def value(self, stream, default=None):
        """Return the newest value of ``stream``, or ``default``."""
        held = self.latest.get(stream)
        return default if held is None else held.value
