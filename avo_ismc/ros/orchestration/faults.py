"""
Faults a realtime fleet run rehearses: a vehicle's link cut, its process stopped, or killed.

No rclpy. A fault is written ``KIND:VEHICLE@AT[+FOR]`` (``orchestrator --fault``), with ``AT``
and ``FOR`` in seconds of the run (wall time from the start):

* ``cut:uav2@3+1``: vehicle uav2's network link is down from 3 s to 4 s (``--processes host``
  only: its host's veth on the bridge is set down, then up again);
* ``stop:uav2@3+0.5``: its process(es) get SIGSTOP at 3 s and SIGCONT at 3.5 s;
* ``kill:uav3@4``: its process(es) get SIGKILL at 4 s; the run goes on with the others, and
  reports the vehicle as lost and not arrived.

:class:`FaultPlan` applies them as the run goes (:meth:`FaultPlan.poll`), logs what it did with
the times, and undoes what is still applied on every way out (:meth:`FaultPlan.restore`). A fault
applied late (the orchestrator is a process of the same loaded host) lasts ``FOR`` from when it
was applied; the times printed and stored are those at which each action was taken.
"""

from dataclasses import dataclass
import math
import re
import signal
from typing import Callable, List, Tuple

KINDS = ('cut', 'stop', 'kill')
_PATTERN = re.compile(r'^(?P<kind>[a-z]+):(?P<vehicle>[A-Za-z_][A-Za-z0-9_]*)@(?P<at>[^+]+)'
                      r'(?:\+(?P<for>.+))?$')


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` of ``vehicle`` at ``at_s`` for ``for_s`` (0 for a kill)."""

    kind: str
    vehicle: str
    at_s: float
    for_s: float = 0.0

    def __str__(self):
        return f'{self.kind}:{self.vehicle}@{self.at_s:g}' + (
            f'+{self.for_s:g}' if self.kind != 'kill' else '')


def parse_fault(text) -> Fault:
    """Parse ``KIND:VEHICLE@AT[+FOR]``; ValueError says what is wrong."""
    match = _PATTERN.match(text.strip())
    if not match:
        raise ValueError(f'--fault {text!r}: expected KIND:VEHICLE@AT[+FOR], e.g. '
                         'cut:uav2@3+1, stop:uav2@3+0.5 or kill:uav3@4')
    kind = match['kind']
    if kind not in KINDS:
        raise ValueError(f'--fault {text!r}: the kind must be one of {", ".join(KINDS)}')
    try:
        at_s = float(match['at'])
        for_s = float(match['for']) if match['for'] is not None else 0.0
    except ValueError:
        raise ValueError(f'--fault {text!r}: AT and FOR must be numbers of seconds') from None
    if not (math.isfinite(at_s) and at_s >= 0 and math.isfinite(for_s) and for_s >= 0):
        raise ValueError(f'--fault {text!r}: AT and FOR must be finite and >= 0')
    if kind == 'kill' and match['for'] is not None:
        raise ValueError(f'--fault {text!r}: a kill lasts; it takes no +FOR')
    if kind != 'kill' and for_s <= 0:
        raise ValueError(f'--fault {text!r}: a {kind} needs +FOR seconds > 0')
    return Fault(kind, match['vehicle'], at_s, for_s)


def _when(action):
    """Order pending actions ``(time, order, fault, begin?)`` by time, then as given."""
    return action[0], action[1], action[3]


class FaultPlan:
    """
    Apply faults as a run goes.

    ``signal_vehicle(vehicle, signal)`` signals every process of a vehicle; ``set_link(vehicle,
    up)`` sets its link up or down (None when the layout has no links).
    """

    def __init__(self, faults, signal_vehicle: Callable, set_link: Callable = None):
        self.signal_vehicle, self.set_link = signal_vehicle, set_link
        # (time, order, fault, begin?), in time order: the begins; each end is scheduled when
        # its begin is applied, FOR after it, so that a begin applied late (the orchestrator is
        # a process of a loaded host too) still lasts as long as asked
        self._pending = sorted(((fault.at_s, i, fault, True) for i, fault in enumerate(faults)),
                               key=_when)
        self._applied = []
        #: what was done: (seconds of the run, text)
        self.events: List[Tuple[float, str]] = []

    def poll(self, elapsed_s):
        """Apply every action due at ``elapsed_s``; return the new events."""
        new = []
        while self._pending and self._pending[0][0] <= elapsed_s:
            _t, i, fault, begin = self._pending.pop(0)
            text = self._apply(fault, begin)
            self.events.append((elapsed_s, text))
            new.append((elapsed_s, text))
            if begin and fault.kind != 'kill':
                self._pending.append((elapsed_s + fault.for_s, i, fault, False))
                self._pending.sort(key=_when)
        return new

    def _apply(self, fault, begin):
        v = fault.vehicle
        if fault.kind == 'kill':
            self.signal_vehicle(v, signal.SIGKILL)
            return f'{v}: killed (SIGKILL)'
        if fault.kind == 'stop':
            self.signal_vehicle(v, signal.SIGSTOP if begin else signal.SIGCONT)
        else:
            self.set_link(v, not begin)
        if begin:
            self._applied.append(fault)
        else:
            self._applied.remove(fault)
        verb = {('stop', True): 'stopped (SIGSTOP)', ('stop', False): 'continued (SIGCONT)',
                ('cut', True): 'link cut', ('cut', False): 'link restored'}[fault.kind, begin]
        return f'{v}: {verb}'

    def restore(self):
        """Undo what is still applied (a stopped process continues, a cut link comes up)."""
        for fault in list(self._applied):
            try:
                self._apply(fault, False)
            except Exception:       # noqa: S110 (on the way out: the rest must still be undone)
                pass
        self._pending = []


def check_faults(faults, vehicle_ids, realtime, processes):
    """Raise ValueError if ``faults`` do not fit the run (see the module docstring)."""
    if faults and not (realtime and vehicle_ids):
        raise ValueError('--fault rehearses a realtime run of several vehicles (a scenario '
                         'with vehicles, and --realtime)')
    for fault in faults:
        if fault.vehicle not in vehicle_ids:
            raise ValueError(f'--fault {fault}: no vehicle {fault.vehicle!r} in the scenario '
                             f'(its vehicles: {", ".join(vehicle_ids)})')
        if fault.kind == 'cut' and processes != 'host':
            raise ValueError(f'--fault {fault}: a link cut needs --processes host (every '
                             'vehicle on a network host of its own)')
