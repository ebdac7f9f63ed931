"""
``analyze --redecide``: the guidance in process on a recorded flight, open loop. No rclpy.

The recorded odometry, obstacles and peer states are given, at their stamps, to the same
guidance the nodes run (:class:`~avo_ismc.core.method.Commander`, with the node's obstacle
inputs and, in realtime, its :class:`~avo_ismc.ros.inputs.realtime_view.RealtimeView`), with the
bag's own parameters or those of ``--params``. What it would have commanded is set beside what
was commanded. The vehicle does not answer (open loop): each decision is made from the state
the vehicle was really in. This is how a parameter change is checked against a real flight
before it is flown.

* **lockstep** (a guidance with ``mode: lockstep``, as the orchestrator runs it): one decision
  per odometry stamp, once the obstacles and every peer's state of that stamp are in (the
  node's ExactTime join), the filter stepping ``dt_s``. With the run's own parameters this
  repeats the node's arithmetic: every recorded ``cmd_vel`` comes out again, bit for bit;
* **realtime** (the default of a node started on its own): one decision at each recorded
  ``cmd_vel`` stamp (the node's own decision times; each odometry stamp where none is
  recorded), from the newest odometry, obstacles and peer states stamped at or before it,
  brought to it with the node's margins; the command delay those margins cover is the p99 of
  the recorded decisions' ``latency_ms``. A realtime node decided from what had arrived by then,
  which its bag does not say exactly: expect small differences even with its own parameters.

The filter starts from the recorded command at the first decision (from the odometry's velocity
where none is recorded, as the node does). Goals (``goal_pose``) apply from the first decision
at or after their stamp; a recorded ``hold`` is a safe stop again; parameters set during the
flight (``/parameter_events``) apply from their stamp, unless ``--params`` gives them.

:func:`redecide` returns the decisions; :func:`write_outputs` writes ``redecide.csv`` (one row
per decision, recorded and re-decided side by side), ``redecide.png`` and ``redecide.json``
(``decisions``, ``differ``: decisions whose command differs from the recorded one by more than
1e-9 m/s, ``max_difference_mps``, the empty admissible sets of both, the safe stops, the
largest re-decided speed, where the parameters came from).
"""

import bisect
from collections import deque
import csv
from dataclasses import dataclass, field, replace
import json
import math
import os
import sys
from typing import Dict, List

import numpy as np

from avo_ismc.bag import run_parameters as rp
from avo_ismc.bag.flight import setup
from avo_ismc.bag.flight_streams import number, parameter_event, Rejections, VECTOR_CHECKS
from avo_ismc.bag.storage import BagError, open_bag
from avo_ismc.core.method import get_method
from avo_ismc.core.timebase import dt_to_ns, ns_to_s
from avo_ismc.ros.inputs.deadlines import DeadlineMonitor
from avo_ismc.ros.inputs.obstacle_input import (CloudSource, ObstacleSet, SOURCE_OF_TOPIC,
                                                SourceInput, SourceLimits)
from avo_ismc.ros.inputs.peer_input import RealtimePeers
from avo_ismc.ros.inputs.realtime_view import decide, RealtimeView
from avo_ismc.ros.inputs.stamp_join import LockstepInputs
from avo_ismc.ros.wire import cdr, interface
from avo_ismc.ros.wire.node_config import build_groups, entries, GUIDANCE
from avo_ismc.ros.wire.validation import (check_goal_pose, check_odometry, check_peer_state,
                                          Rejected)

#: a decision is made once its vehicle's odometry has reached this far past it [s]: the
#: messages of its stamp (the obstacles, the peers, the recorded command) are in by then
WINDOW_S = 1.0
#: commands that differ by more than this [m/s] count as different
DIFFERENCE_MPS = 1e-9
ANY_COUNT = 10_000_000
NAN3 = (math.nan,) * 3


@dataclass
class Redecision:
    """
    What :func:`redecide` found: one row per decision, and how it was made.

    ``rows``: dicts of :data:`COLUMNS`; ``mode``: lockstep or realtime; ``kernel``: who
    decided; ``parameters``: per vehicle, where its parameters came from; ``v_max_mps``: per
    vehicle, the bound the re-decision used; ``notes``: what else to know.
    """

    rows: List[dict]
    mode: str
    kernel: str
    parameters: Dict[str, str]
    v_max_mps: Dict[str, float]
    notes: List[str] = field(default_factory=list)

    def summary(self):
        """Return the figures of ``redecide.json`` (module docstring)."""
        rows = self.rows
        diff = np.array([r['difference_mps'] for r in rows], dtype=float)
        compared = np.isfinite(diff)
        speed = np.array([np.linalg.norm([r['new_vbar_x'], r['new_vbar_y'], r['new_vbar_z']])
                          for r in rows], dtype=float)
        return {
            'decisions': len(rows), 'compared': int(compared.sum()),
            'differ': int(np.count_nonzero(diff[compared] > DIFFERENCE_MPS)),
            'max_difference_mps': float(diff[compared].max()) if compared.any() else math.nan,
            'empty_admissible_recorded': sum(1 for r in rows if r['recorded_admissible'] == 0.0),
            'empty_admissible_redecided': sum(1 for r in rows if r['new_admissible'] == 0.0),
            'safe_stops_redecided': sum(1 for r in rows if r['new_safe_stop']),
            'max_speed_redecided_mps': float(speed.max()) if len(speed) else math.nan,
            'v_max_mps': self.v_max_mps, 'mode': self.mode, 'kernel': self.kernel,
            'parameters': self.parameters, 'notes': self.notes}


#: the columns of redecide.csv
COLUMNS = ('t_s', 'stamp_ns', 'vehicle', 'recorded_vbar_x', 'recorded_vbar_y', 'recorded_vbar_z',
           'new_vbar_x', 'new_vbar_y', 'new_vbar_z', 'difference_mps', 'recorded_vcheck_x',
           'recorded_vcheck_y', 'recorded_vcheck_z', 'new_vcheck_x', 'new_vcheck_y',
           'new_vcheck_z', 'recorded_admissible', 'new_admissible',
           'recorded_predicted_clearance_m', 'new_predicted_clearance_m', 'new_safe_stop',
           'new_obstacles')


class _Vehicle:
    """One vehicle's re-decision: the node's inputs and decision, fed from the bag."""

    def __init__(self, vid, params, peer_ids, lockstep, source, kernel, events, file_given):
        self.id = vid
        self.params = params
        self.method = get_method(params.method)
        guidance = params.params
        if kernel is not None:
            guidance = replace(guidance, kernel=kernel)
        try:
            self.commander = self.method.commander(guidance, params.radius_m)
        except ValueError as exc:
            raise BagError(f'vehicle {vid}: {exc}') from None
        self.target = np.array(params.target, dtype=float)
        self.dt = ns_to_s(dt_to_ns(params.guidance.simulation.dt_s))
        self.lockstep = lockstep
        self.peer_ids = tuple(peer_ids)
        self.obstacles = SOURCE_OF_TOPIC.get(source, CloudSource)()
        self.recorded = {'cmd_vel': {}, 'target_vel': {}}
        self.status = {}                       # stamp -> (admissible, predicted, hold, latency)
        self.goals = []                        # (stamp, position), in stamp order
        self.events = sorted(events, key=lambda e: e[0])    # (stamp, {name: value})
        self.file_given = set(file_given)
        self.queue = deque()                   # (stamp, inputs) ready to decide, in order
        self.newest_odom_ns = None
        self.rows = []
        if lockstep:
            streams = ('odom', 'obstacles') + tuple(f'peer:{p}' for p in self.peer_ids)
            self.inputs = LockstepInputs(streams, lambda t, values: self.queue.append(
                (t, values)))
        else:
            self.odoms = deque()               # (stamp, r, v) of the last WINDOW
            self.sets = deque()                # complete obstacle sets, by stamp
            self.peer_states = {p: deque() for p in self.peer_ids}
            self.deadlines = DeadlineMonitor(1.0 / params.node.rate_hz)
            self.view = RealtimeView(params.node, RealtimePeers(self.peer_ids, guidance.delta_s),
                                     self.deadlines, self.dt)
            RealtimeView.configure(self.commander)
            self.decision_times = []           # recorded cmd_vel stamps, in order
            self._next_decision = 0

    # ---------------------------------------------------------------- inputs
    def on_odom(self, t_ns, r, v):
        newest = self.newest_odom_ns
        self.newest_odom_ns = t_ns if newest is None else max(t_ns, newest)
        if self.lockstep:
            self.inputs.put('odom', t_ns, (r, v))
        else:
            self.odoms.append((t_ns, r, v))

    def on_sets(self, sets):
        for s in sets:
            if self.lockstep:
                self.inputs.put('obstacles', s.t_ns, s)
            else:
                self.sets.append(s)

    def on_peer(self, peer, t_ns, state):
        if self.lockstep:
            self.inputs.put(f'peer:{peer}', t_ns, state)
        else:
            self.peer_states[peer].append((t_ns, state))

    def on_recorded(self, key, t_ns, vec):
        self.recorded[key][t_ns] = vec
        if key == 'cmd_vel' and not self.lockstep:
            bisect.insort(self.decision_times, t_ns)

    # ---------------------------------------------------------------- decisions
    def ready(self, final=False):
        """Decide every decision whose inputs are all in (``final``: the bag has ended)."""
        horizon = (math.inf if final or self.newest_odom_ns is None
                   else self.newest_odom_ns - WINDOW_S * 1e9)
        if self.lockstep:
            while self.queue and self.queue[0][0] <= horizon:
                t_ns, values = self.queue.popleft()
                r, v = values['odom']
                self.obstacles.discard_through(t_ns)
                peers = None
                if self.peer_ids:
                    from avo_ismc.core.reciprocal import Peers
                    states = [values[f'peer:{p}'] for p in self.peer_ids]
                    peers = Peers(*(np.concatenate([getattr(s, n) for s in states])
                                    for n in ('position', 'v_bar', 'radius')))
                self._decide(t_ns, r, v, values['obstacles'], self.dt, (), peers)
            return
        times = self.decision_times
        if not times and final:            # no command recorded: the node decides per odom
            times = self.decision_times = [t for t, _r, _v in self.odoms]
        while self._next_decision < len(times) and times[self._next_decision] <= horizon:
            self._realtime(times[self._next_decision])
            self._next_decision += 1

    def _realtime(self, now_ns):
        odom = None
        while self.odoms and self.odoms[0][0] <= now_ns:
            odom = self.odoms.popleft()
        if odom is not None:
            self._last_odom = odom
        odom = getattr(self, '_last_odom', None)
        if odom is None:
            return                              # no state to act on yet
        snapshot = None
        while self.sets and self.sets[0].t_ns <= now_ns:
            snapshot = self.sets.popleft()
        if snapshot is not None:
            self._last_set = snapshot
        snapshot = getattr(self, '_last_set', None)
        for i, peer in enumerate(self.peer_ids):
            states = self.peer_states[peer]
            while states and states[0][0] <= now_ns:
                t_ns, state = states.popleft()
                self.view.peers.take(i, t_ns, state)
        self._apply_events(now_ns)
        view = self.view.prepare(now_ns, odom, snapshot, self.obstacles.markers_seen,
                                 self.commander)
        self._decide(now_ns, view.r, view.v, view.obstacles, view.dt, view.stale, view.peers)
        latency = self.status.get(now_ns, (None, None, None, math.nan))[3]
        published = view.odom_ns + int(latency * 1e6) if math.isfinite(latency) else now_ns
        self.deadlines.output(published, view.odom_ns, not view.stale)

    def _apply_events(self, now_ns):
        while self.events and self.events[0][0] <= now_ns:
            _t, changes = self.events.pop(0)
            changes = {k: v for k, v in changes.items() if k not in self.file_given}
            if not changes:
                continue
            try:
                groups = build_groups(GUIDANCE, changes, self.params.guidance)
            except ValueError:
                continue                        # the node refused it too
            if groups.guidance != self.params.guidance.guidance:
                self.commander.with_params(groups.guidance)
            if 'target_position_m' in changes:
                self.target = np.array(groups.task.target_position_m, dtype=float)
            self.params = replace(self.params, guidance=groups)
            if not self.lockstep:
                self.view.node = groups.node

    def _decide(self, t_ns, r, v, obstacles, dt, stale, peers):
        if not self.commander.started:
            start = self._recorded_at_or_before('cmd_vel', t_ns)
            self.commander.start(v if start is None else start)
        while self.goals and self.goals[0][0] <= t_ns:
            self.target = np.array(self.goals.pop(0)[1], dtype=float)
        if self.lockstep:
            self._apply_events(t_ns)
        if not np.isfinite(self.target).all():
            raise BagError(f'vehicle {self.id}: no target to decide for at {ns_to_s(t_ns):.3f} s '
                           '(no goal_pose before it, and neither the bag nor --params gives '
                           'target_position_m)')
        recorded = self.status.get(t_ns)
        hold = recorded is not None and recorded[2]
        cmd = decide(self.commander, self.target, r, v, obstacles, dt, peers,
                     stop=bool(stale) or bool(hold))
        rec = self.recorded['cmd_vel'].pop(t_ns, None)
        rec_check = self.recorded['target_vel'].pop(t_ns, None)
        dec = cmd.decision
        row = dict(t_s=math.nan, stamp_ns=int(t_ns), vehicle=self.id)
        row.update(zip(('recorded_vbar_x', 'recorded_vbar_y', 'recorded_vbar_z'),
                       NAN3 if rec is None else map(float, rec)))
        row.update(zip(('new_vbar_x', 'new_vbar_y', 'new_vbar_z'), map(float, cmd.v_bar)))
        row['difference_mps'] = (math.nan if rec is None else
                                 float(np.max(np.abs(np.asarray(rec) - cmd.v_bar))))
        row.update(zip(('recorded_vcheck_x', 'recorded_vcheck_y', 'recorded_vcheck_z'),
                       NAN3 if rec_check is None else map(float, rec_check)))
        row.update(zip(('new_vcheck_x', 'new_vcheck_y', 'new_vcheck_z'), map(float, cmd.v_check)))
        row['recorded_admissible'] = (math.nan if recorded is None or recorded[0] is None
                                      else float(recorded[0]))
        row['new_admissible'] = math.nan if dec is None else float(dec.admissible)
        row['recorded_predicted_clearance_m'] = (math.nan if recorded is None
                                                 else recorded[1])
        row['new_predicted_clearance_m'] = (math.nan if dec is None
                                            else float(dec.predicted_clearance_m))
        row['new_safe_stop'] = bool(stale or hold)
        row['new_obstacles'] = int(len(obstacles.radius))
        self.rows.append(row)

    def _recorded_at_or_before(self, key, t_ns):
        table = self.recorded[key]
        if t_ns in table:
            return table[t_ns]
        earlier = [t for t in table if t <= t_ns]
        return table[max(earlier)] if earlier else None


def redecide(path, params_file=None, kernel=None, odom=(), obstacles=None, commands=(),
             world_frame=None) -> Redecision:
    """
    Re-decide the flight recorded at ``path`` (module docstring).

    Parameters
    ----------
    path : str
        The bag.
    params_file : str, optional
        A node parameters file: the parameters to re-decide with (before the bag's own).
    kernel : str, optional
        ``compiled`` or ``numpy``: who decides (default: the parameters' ``kernel``).
    odom, obstacles, commands, world_frame
        As for :func:`avo_ismc.bag.flight.read_flight`.

    Returns
    -------
    Redecision
        The decisions, recorded and re-decided.

    """
    with open_bag(path) as bag:
        found = setup(bag, odom, obstacles, commands, world_frame, params_file)
        return _run(bag, found, kernel)


def _first_statuses_and_events(bag, topics):
    """Return the first guidance/status of each vehicle, and every parameter event by node."""
    first = [None] * len(topics.vehicles)
    status_topics = {v.topics['guidance_status']: i for i, v in enumerate(topics.vehicles)
                     if 'guidance_status' in v.topics}
    for topic, _log, data in bag.messages(list(status_topics)):
        i = status_topics[topic]
        if first[i] is None:
            try:
                statuses = cdr.read_diagnostic_array(data)[3]
            except cdr.CdrError:
                continue
            first[i] = dict(statuses[0][4]) if statuses else {}
        if all(f is not None for f in first):
            break
    events = {}
    name = topics.shared.get('parameter_events')
    if name:
        for _topic, _log, data in bag.messages([name]):
            try:
                event = parameter_event(data)
            except cdr.CdrError:
                continue
            if event is not None:
                events.setdefault(event[0], []).append(event[1:])
    return first, events


def _run(bag, found, kernel):
    topics = found.topics
    first, events = _first_statuses_and_events(bag, topics)
    source = topics.obstacles
    vehicles, params_lines, v_max, notes = [], {}, {}, []
    alone = len(topics.vehicles) == 1
    with_peers = [v.id for v in topics.vehicles if 'peer_state' in v.topics]
    for i, vt in enumerate(topics.vehicles):
        params = found.parameters(i, first[i], events)
        lockstep = params.node.mode == 'lockstep'
        if not lockstep and source == 'obstacle_odom':
            raise BagError(f'{bag.path}: --redecide of a realtime flight takes its obstacles from '
                           'a cloud or obstacles/states, not one obstacles/odom per obstacle')
        ns = vt.namespace if not alone else '/'
        g_fqn = interface.full_name(ns, GUIDANCE)
        if 'guidance_status' in vt.topics:
            status = vt.topics['guidance_status']
            head = status[:-len('/guidance/status')]
            g_fqn = interface.full_name(head or '/', GUIDANCE)
        file_given = (rp.file_parameters(found.content, g_fqn) if found.content is not None
                      else {})
        mine = [] if found.content is not None and set(file_given) >= set(
            entries(GUIDANCE)) else events.get(g_fqn, [])
        peer_ids = [p for p in with_peers if p != vt.id] if vt.id in with_peers else []
        vehicles.append(_Vehicle(vt.id, params, peer_ids, lockstep, source, kernel, mine,
                                 file_given))
        params_lines[vt.id] = rp.describe(params)
        v_max[vt.id] = params.params.v_max_mps
    modes = {'lockstep' if v.lockstep else 'realtime' for v in vehicles}
    if len(modes) > 1:
        raise BagError(f'{bag.path}: the vehicles\' guidances ran in both lockstep and realtime')
    if source is None:
        notes.append('no obstacles recorded: every decision without obstacles')
        for v in vehicles:
            v.on_sets = v.on_sets       # nothing will come; the lockstep join needs them
    _stream(bag, found, vehicles, source)
    kernel_used = vehicles[0].commander.avo.kernel
    t0 = min((row['stamp_ns'] for v in vehicles for row in v.rows), default=0)
    rows = sorted((row for v in vehicles for row in v.rows),
                  key=lambda row: (row['stamp_ns'], row['vehicle']))
    for row in rows:
        row['t_s'] = (row['stamp_ns'] - t0) * 1e-9
    if not rows:
        raise BagError(f'{bag.path}: no decision could be made (no odometry with '
                       + ('obstacles and peers of the same stamp)' if modes == {'lockstep'}
                          else 'a decision time)'))
    return Redecision(rows, modes.pop(), kernel_used, params_lines, v_max, notes)


def _stream(bag, found, vehicles, source):
    """Feed every recorded input to the vehicles, in log-time order, deciding as they fill."""
    topics, world = found.topics, found.world
    rejections = Rejections()
    by_id = {v.id: v for v in vehicles}
    handlers = {}
    for i, (vt, vehicle) in enumerate(zip(topics.vehicles, vehicles)):
        handlers[vt.topics['odom']] = ('odom', vehicle)
        for key in ('cmd_vel', 'target_vel', 'guidance_status', 'goal_pose', 'peer_state'):
            if key in vt.topics:
                handlers[vt.topics[key]] = (key, vehicle)
    for given in SOURCE_OF_TOPIC[source].inputs if source is not None else ():
        if given.key in topics.shared:
            handlers[topics.shared[given.key]] = (given, None)
    limits = SourceLimits(ANY_COUNT, vehicles[0].params.node.default_obstacle_radius_m or None)
    decoders = {}
    no_obstacles = source is None

    def decode(topic, data):
        if topic not in decoders:
            decoders[topic] = bag.decoder(bag.type_of(topic))
        return decoders[topic](data)

    for topic, _log, data in bag.messages(list(handlers)):
        key, vehicle = handlers[topic]
        try:
            if isinstance(key, SourceInput):        # the obstacles, of whichever source
                values = key.check(data if key.raw else decode(topic, data), world, limits)
                for n, v in enumerate(vehicles):
                    sets, rejected = v.obstacles.take(key.key, values)
                    for rejection in rejected if n == 0 else ():
                        rejections.add(topics.shared[source], rejection.kind)
                    v.on_sets(sets)
            elif key == 'odom':
                t_ns, r, v, _child = check_odometry(data, world)
                rejections.order.check(topic, t_ns)
                rejections.order.accept(topic, t_ns)
                vehicle.on_odom(t_ns, r, v)
                if no_obstacles:
                    vehicle.on_sets([ObstacleSet.empty(t_ns)])
                vehicle.ready()
            elif key in ('cmd_vel', 'target_vel'):
                t_ns, vec = VECTOR_CHECKS[key](data, world)
                vehicle.on_recorded(key, t_ns, vec)
            elif key == 'guidance_status':
                sec, nanosec, _f, statuses = cdr.read_diagnostic_array(data)
                values = dict(statuses[0][4]) if statuses else {}
                admissible = values.get('admissible')
                vehicle.status[sec * 1_000_000_000 + nanosec] = (
                    None if admissible is None else admissible == 'true',
                    number(values.get('predicted_clearance_m')),
                    values.get('hold') == 'true', number(values.get('latency_ms')))
            elif key == 'goal_pose':
                t_ns, position = check_goal_pose(decode(topic, data), world)
                vehicle.goals.append((t_ns, position))
                vehicle.goals.sort(key=lambda g: g[0])
            elif key == 'peer_state':
                t_ns, state = check_peer_state(data, world)
                for other in vehicles:
                    if vehicle.id in other.peer_ids:
                        other.on_peer(vehicle.id, t_ns, state)
        except (Rejected, cdr.CdrError) as exc:
            rejections.add(topic, getattr(exc, 'kind', 'malformed'))
    for v in by_id.values():
        v.ready(final=True)


def write_outputs(result: Redecision, out_dir):
    """Write ``redecide.csv``, ``redecide.json`` and ``redecide.png`` into ``out_dir``."""
    from avo_ismc.analysis import write_json
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, 'redecide.csv'), 'w', newline='', encoding='utf-8') as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for row in result.rows:
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    summary = result.summary()
    write_json(summary, os.path.join(out_dir, 'redecide.json'))
    figure(result, os.path.join(out_dir, 'redecide.png'))
    return summary


def figure(result: Redecision, path):
    """Draw the recorded and re-decided commands per vehicle, their difference, empty sets."""
    from avo_ismc.analysis import _plt, envelope
    plt = _plt()
    ids = list(dict.fromkeys(r['vehicle'] for r in result.rows))
    fig, axes = plt.subplots(len(ids), 2, figsize=(13, 3.6 * len(ids)), squeeze=False,
                             constrained_layout=True)
    for (left, right), vid in zip(axes, ids):
        rows = [r for r in result.rows if r['vehicle'] == vid]
        t = np.array([r['t_s'] for r in rows])
        for c, colour in zip('xyz', ('tab:blue', 'tab:orange', 'tab:green')):
            left.plot(*envelope(t, [r[f'recorded_vbar_{c}'] for r in rows]), color=colour, lw=1.0,
                      label=f'recorded vbar_{c}')
            left.plot(*envelope(t, [r[f'new_vbar_{c}'] for r in rows]), '--', color=colour, lw=1.0,
                      label=f're-decided vbar_{c}')
        for key, marker, label in (('recorded_admissible', 'v', 'empty set (recorded)'),
                                   ('new_admissible', '^', 'empty set (re-decided)')):
            empty = [r['t_s'] for r in rows if r[key] == 0.0]
            if empty:
                left.plot(empty, np.zeros(len(empty)), marker, ms=4, ls='none', label=label)
        left.set(title=f'{vid}: cmd_vel, recorded and re-decided ({result.mode}, '
                 f'{result.kernel})', xlabel='t [s]', ylabel='[m/s]')
        left.legend(ncol=2, fontsize=7)
        diff = np.array([r['difference_mps'] for r in rows], dtype=float)
        shown = np.where(diff > 0, diff, np.nan)
        if np.isfinite(shown).any():
            right.semilogy(*envelope(t, shown), lw=0.8, label='max |new - recorded| per axis')
        right.axhline(DIFFERENCE_MPS, color='k', lw=0.8, ls=':', label='1e-9 m/s')
        same = int(np.count_nonzero(diff <= DIFFERENCE_MPS))
        right.set(title=f'{vid}: difference ({same} of {len(rows)} decisions within 1e-9 m/s)',
                  xlabel='t [s]', ylabel='[m/s]')
        right.legend(fontsize=7)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main_redecide(args):
    """``analyze --redecide BAG``: the command (:mod:`avo_ismc.cli.analyze`)."""
    bag = args.bags[0]
    try:
        result = redecide(bag, args.params, args.kernel, tuple(args.odom), args.obstacles,
                          tuple(args.command), args.world_frame)
    except (BagError, OSError, ValueError, KeyError) as exc:
        print(f'analyze: {bag}: cannot re-decide: {exc}', file=sys.stderr)
        return 2
    name = os.path.splitext(os.path.basename(os.path.normpath(bag)))[0]
    out = os.path.join(args.out, name)
    summary = write_outputs(result, out)
    print(f'{bag}: re-decided {summary["decisions"]} decisions ({result.mode}, kernel '
          f'{result.kernel}): {summary["differ"]} of {summary["compared"]} recorded commands '
          f'differ by more than 1e-9 m/s, the largest by {summary["max_difference_mps"]:.6g} '
          'm/s')
    for vid, line in result.parameters.items():
        print(f'  {vid}: parameters: {line}; v_max {result.v_max_mps[vid]} m/s')
    print(f'  empty admissible sets: {summary["empty_admissible_recorded"]} recorded, '
          f'{summary["empty_admissible_redecided"]} re-decided; safe stops re-decided: '
          f'{summary["safe_stops_redecided"]}; max |vbar| re-decided '
          f'{summary["max_speed_redecided_mps"]:.4f} m/s')
    for note in result.notes:
        print(f'  note: {note}')
    print(f'  {out}/redecide.csv, {out}/redecide.json, {out}/redecide.png')
    print(json.dumps({k: summary[k] for k in ('decisions', 'differ', 'max_difference_mps')},
                     default=float))
    return 0
