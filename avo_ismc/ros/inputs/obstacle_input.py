r"""
The guidance's obstacle input: complete obstacle sets, with radii, from whatever carries them.

No rclpy. The obstacles come as one PointCloud2 per update
(``obstacles/cloud``, the default), which carries the radii, and is a complete set at once; or
as one MultiDOFJointState per update (``obstacles/states``) or one Odometry per obstacle
(``obstacles/odom``), whose radii come with the obstacle markers, by id.
:class:`ObstacleAssembler` turns them into :class:`ObstacleSet`\\ s:

* **by stamp** (lockstep): a set is complete when the whole-set message of its stamp has come
  (``cloud``, ``states``), or an Odometry of that stamp for every obstacle with a radius
  (``odometry``), and every obstacle in it has a radius;
* **newest** (realtime, :meth:`ObstacleAssembler.snapshot`): the newest whole-set message, or
  the newest state of each obstacle, with each obstacle's own stamp.

A state naming an obstacle that no marker has given a radius is rejected as an unknown id once
markers have come; states that arrive before the first markers wait for them.

**Sources** (as nav2's collision monitor has one per kind): :func:`obstacle_source` picks, once,
the :class:`CloudSource`, :class:`StatesSource` or :class:`OdometrySource` of an
``obstacle_input``. Each names its inputs (:class:`SourceInput`: the topic, the check, raw CDR
or a message) and takes what they carry (:meth:`ObstacleSource.take`), so that the guidance
node and ``analyze --redecide`` subscribe and read the same way, with no branch on the kind.
"""

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from avo_ismc.ros.wire.validation import (check_obstacle_cloud, check_obstacle_markers,
                                          check_obstacle_states, check_odometry, Rejected)


@dataclass(frozen=True)
class ObstacleSet:
    """Obstacles at stamp ``t_ns``: ids, positions (M, 3), velocities (M, 3), radii (M,)."""

    t_ns: int
    ids: Sequence
    position: np.ndarray
    velocity: np.ndarray
    radius: np.ndarray
    stamps_ns: np.ndarray       # each obstacle's own stamp (M,)

    @staticmethod
    def empty(t_ns=0):
        """Return a set with no obstacle."""
        z = np.zeros((0, 3))
        return ObstacleSet(t_ns, (), z, z, np.zeros(0), np.zeros(0, dtype=np.int64))

    def at(self, t_ns):
        """
        Return the set moved to time ``t_ns`` at constant velocity, each from its own stamp.

        What remains of the error, for an obstacle whose stamp is ``a`` seconds old, is
        ``|dv| a`` if its velocity changed by dv within those ``a`` seconds (nothing otherwise).
        """
        age_s = (t_ns - self.stamps_ns) * 1e-9
        return ObstacleSet(t_ns, self.ids, self.position + self.velocity * age_s[:, None],
                           self.velocity, self.radius, np.full(len(self.ids), t_ns))

    def with_rows(self, position, velocity, radius):
        """Return the set with more obstacles, stamped ``t_ns`` (ids: None)."""
        if not len(radius):
            return self
        n = len(radius)
        return ObstacleSet(self.t_ns, tuple(self.ids) + (None,) * n,
                           np.concatenate([self.position, position]),
                           np.concatenate([self.velocity, velocity]),
                           np.concatenate([self.radius, radius]),
                           np.concatenate([self.stamps_ns, np.full(n, self.t_ns)]))

    def age_s(self, t_ns):
        """Seconds from the oldest obstacle's stamp to ``t_ns`` (0 without obstacles)."""
        return float((t_ns - self.stamps_ns.min()) * 1e-9) if len(self.stamps_ns) else 0.0

    @staticmethod
    def of_cloud(t_ns, ids, position, velocity, radius):
        """Return the whole set of one cloud: every obstacle has the cloud's stamp."""
        return ObstacleSet(t_ns, ids, position, velocity, radius,
                           np.full(len(ids), t_ns, dtype=np.int64))


class CloudInput:
    """
    The ``obstacles/cloud`` input: each message is a complete set, radii included.

    ``on_cloud`` returns it at once; :meth:`snapshot` is the newest by stamp.
    """

    per_obstacle = False
    markers_seen = True         # the radii come with the points

    def __init__(self):
        self._newest = None

    def on_cloud(self, t_ns, ids, position, velocity, radius):
        """Take one cloud; return the completed set (a list of one)."""
        s = ObstacleSet.of_cloud(t_ns, ids, position, velocity, radius)
        if self._newest is None or t_ns >= self._newest.t_ns:
            self._newest = s
        return [s]

    def discard_through(self, t_ns):
        """Nothing waits: each cloud is complete."""

    def snapshot(self):
        """Return the newest cloud (None before any)."""
        return self._newest


class ObstacleAssembler:
    """See the module docstring; ``per_obstacle`` selects the Odometry input."""

    def __init__(self, per_obstacle=False):
        self.per_obstacle = per_obstacle
        self.radii = {}                 # id -> radius, from the latest markers
        self.markers_seen = False
        self._by_stamp = {}             # t_ns -> {id: (position, velocity)}, in message order
        self._newest = {}               # id -> (t_ns, position, velocity)
        self._newest_ns = None

    @property
    def field(self):
        """The message field that names obstacles, for rejections."""
        return 'child_frame_id' if self.per_obstacle else 'joint_names'

    def _unknown(self, ids):
        unknown = [i for i in ids if i not in self.radii]
        if unknown and self.markers_seen:
            return Rejected('unknown id', self.field,
                            f'no marker gives a radius for {", ".join(map(repr, unknown[:3]))}')
        return None

    def on_markers(self, radii, clear):
        """
        Take the radii of a MarkerArray; return ``(completed sets, rejections)``.

        Sets that waited for these radii complete now; those that name an obstacle without a
        radius are dropped, each with its :class:`Rejected`.
        """
        if clear:
            self.radii = {}
        self.radii.update(radii)
        self.markers_seen = True
        rejections = []
        for t_ns in sorted(self._by_stamp):
            unknown = self._unknown(self._by_stamp[t_ns])
            if unknown:
                rejections.append(unknown)
                del self._by_stamp[t_ns]
        done = [s for s in (self._complete(t) for t in sorted(self._by_stamp)) if s is not None]
        return done, rejections

    def on_states(self, t_ns, ids, position, velocity):
        """Take one whole-set message; return the completed sets (raises Rejected)."""
        unknown = self._unknown(ids)
        if unknown:
            raise unknown
        # one message is the whole update: a later one of the same stamp replaces it
        self._by_stamp[t_ns] = {i: (position[k], velocity[k]) for k, i in enumerate(ids)}
        if self._newest_ns is None or t_ns >= self._newest_ns:
            self._newest = {i: (t_ns, position[k], velocity[k]) for k, i in enumerate(ids)}
            self._newest_ns = t_ns
        return self._done(t_ns)

    def on_odometry(self, t_ns, ident, position, velocity):
        """Take one obstacle's Odometry; return the completed sets (raises Rejected)."""
        unknown = self._unknown([ident])
        if unknown:
            raise unknown
        self._by_stamp.setdefault(t_ns, {})[ident] = (position, velocity)
        held = self._newest.get(ident)
        if held is None or t_ns >= held[0]:
            self._newest[ident] = (t_ns, position, velocity)
        return self._done(t_ns)

    def _done(self, t_ns):
        done = self._complete(t_ns)
        return [] if done is None else [done]

    def _complete(self, t_ns):
        states = self._by_stamp.get(t_ns, {})
        if self.per_obstacle:
            if not self.markers_seen or any(i not in states for i in self.radii):
                return None
            ids = list(self.radii)
        else:
            if any(i not in self.radii for i in states):
                return None
            ids = list(states)
        del self._by_stamp[t_ns]
        return self._set(t_ns, ids, {i: (t_ns,) + tuple(states[i]) for i in ids})

    def _set(self, t_ns, ids, table):
        pos = np.array([table[i][1] for i in ids], dtype=float).reshape(-1, 3)
        vel = np.array([table[i][2] for i in ids], dtype=float).reshape(-1, 3)
        stamps = np.array([table[i][0] for i in ids], dtype=np.int64)
        return ObstacleSet(t_ns, tuple(ids), pos, vel,
                           np.array([self.radii[i] for i in ids], dtype=float), stamps)

    def discard_through(self, t_ns):
        """Forget the sets stamped at or before ``t_ns`` (decided, or too late)."""
        for t in [t for t in self._by_stamp if t <= t_ns]:
            del self._by_stamp[t]

    def snapshot(self):
        """Return the newest state of every obstacle with a radius (None before any)."""
        if not self._newest:
            return None
        ids = [i for i in self._newest if i in self.radii]
        t_ns = max(t for t, _, _ in self._newest.values())
        return self._set(t_ns, ids, self._newest)


@dataclass(frozen=True)
class SourceLimits:
    """What an obstacle message may hold: its count, and the radius of a cloud without one."""

    max_obstacles: int
    default_radius_m: Optional[float] = None      # None: a cloud without radii is rejected


@dataclass(frozen=True)
class SourceInput:
    """
    One input of an obstacle source.

    ``key``: its topic (:mod:`avo_ismc.ros.wire.interface`); ``check(message, world, limits)``
    returns the values it carries or raises Rejected; ``raw``: the check reads CDR bytes (else
    a deserialised message); ``stream``: which of the values names an independent stream (one
    obstacle's odometry), for the stamp-order check.
    """

    key: str
    check: Callable
    raw: bool = True
    stream: Optional[Callable] = None


def _markers(message, world, limits):
    return check_obstacle_markers(message, limits.max_obstacles, world)


MARKERS = SourceInput('obstacle_markers', _markers, raw=False)


class ObstacleSource:
    """
    The obstacles of one kind of input (see the module docstring).

    :meth:`take` returns ``(completed sets, rejections)``: the rejections are of earlier
    messages on ``key`` that a later one (markers without their radius) settles.
    """

    kind = ''
    key = ''                    # the topic of the obstacle states
    inputs = ()                 # its SourceInputs

    def take(self, key, values):
        """Take the checked ``values`` of input ``key``; return (sets, rejections)."""
        raise NotImplementedError


class CloudSource(CloudInput, ObstacleSource):
    """``obstacles/cloud``: PointCloud2, radii included (``obstacle_input: cloud``)."""

    kind, key = 'cloud', 'obstacle_cloud'
    inputs = (SourceInput('obstacle_cloud', lambda m, world, limits: check_obstacle_cloud(
        m, limits.max_obstacles, world, limits.default_radius_m)),)

    def take(self, key, values):
        """Take one cloud: a complete set."""
        return self.on_cloud(*values), ()


class _WithMarkers(ObstacleAssembler, ObstacleSource):
    def take(self, key, values):
        """Take states (completing sets whose radii are known) or markers (their radii)."""
        if key == 'obstacle_markers':
            _t_ns, radii, clear = values
            return self.on_markers(radii, clear)
        return self._take_states(*values), ()


class StatesSource(_WithMarkers):
    """``obstacles/states``: one MultiDOFJointState per update, radii from the markers."""

    kind, key = 'states', 'obstacle_states'
    inputs = (SourceInput('obstacle_states', lambda m, world, limits: check_obstacle_states(
        m, limits.max_obstacles, world), raw=False), MARKERS)

    def __init__(self):
        super().__init__(per_obstacle=False)

    def _take_states(self, t_ns, ids, position, velocity):
        return self.on_states(t_ns, ids, position, velocity)


class OdometrySource(_WithMarkers):
    """``obstacles/odom``: one Odometry per obstacle (``child_frame_id``: its id)."""

    kind, key = 'odometry', 'obstacle_odom'
    inputs = (SourceInput('obstacle_odom', lambda m, world, _limits: check_odometry(m, world),
                          stream=lambda values: values[3]), MARKERS)

    def __init__(self):
        super().__init__(per_obstacle=True)

    def _take_states(self, t_ns, r, v, ident):
        return self.on_odometry(t_ns, ident, r, v)


SOURCES = {source.kind: source for source in (CloudSource, StatesSource, OdometrySource)}
#: the source of each obstacle topic
SOURCE_OF_TOPIC = {source.key: source for source in SOURCES.values()}


def obstacle_source(kind) -> ObstacleSource:
    """Return a new source of ``obstacle_input`` ``kind`` (cloud, states or odometry)."""
    return SOURCES[kind]()
