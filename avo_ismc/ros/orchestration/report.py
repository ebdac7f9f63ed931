"""
The lines of a run's summary beyond the method's figures: CPU per process, and deadlines.

No rclpy. A realtime run is **degraded** when a node missed more than
:data:`DEGRADED_MISS_PCT` of its periods (:mod:`avo_ismc.ros.inputs.deadlines`); the summary then
says which node and why (late periods, or outputs made from stale inputs).
"""

import math

DEGRADED_MISS_PCT = 1.0
#: the nodes in the order of the chain
NODE_ORDER = ('plant_simulator', 'obstacle_publisher', 'guidance', 'velocity_controller')


def cpu_line(cpu_s, realtime, steps, wall_s):
    """Return the CPU per step (lockstep) or the share of a core (realtime) of each process."""
    if not cpu_s:
        return '  cpu                   : not measured'
    if realtime:
        return '  cpu [% of a core]     : ' + ', '.join(
            f'{name} {100 * s / max(wall_s, 1e-9):.0f}' for name, s in cpu_s.items())
    return '  cpu per step [ms]     : ' + ', '.join(
        f'{name} {1e3 * s / max(steps, 1):.2f}' for name, s in cpu_s.items())


def _latency(figures):
    p99 = figures['latency_ms_p99']
    return '' if math.isnan(p99) else f', p99 latency {p99:.2f} ms'


def deadline_lines(deadlines):
    """Return each node's rate, missed periods and p99 latency, then the verdict."""
    def order(name):        # a fleet's are '<id>/<node>': by vehicle, then along the chain
        vehicle, _, node = name.rpartition('/')
        return (vehicle, NODE_ORDER.index(node) if node in NODE_ORDER else len(NODE_ORDER))

    nodes = sorted(deadlines, key=order)
    lines = [f'  {name:<22}: {f["rate_hz"]:.1f} Hz, {f["missed"]} of {f["outputs"] + f["late"]} '
             f'periods missed ({f["miss_pct"]:.1f} %: {f["late"]} late, {f["stale"]} from '
             f'stale inputs){_latency(f)}' for name, f in ((n, deadlines[n]) for n in nodes)]
    degraded = [(n, deadlines[n]) for n in nodes
                if deadlines[n]['miss_pct'] > DEGRADED_MISS_PCT]
    if degraded:
        lines.append(f'  DEGRADED: more than {DEGRADED_MISS_PCT:g} % of the periods missed by '
                     + '; '.join(f'{n} ({f["miss_pct"]:.1f} %, '
                                 + ('late outputs' if f['late'] >= f['stale']
                                    else 'stale inputs') + ')' for n, f in degraded))
    return lines
