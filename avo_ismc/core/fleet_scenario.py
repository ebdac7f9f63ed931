"""
Multi-vehicle scenarios: the antipodal swap on a Fibonacci sphere and crossing flows.

Both return a :class:`~avo_ismc.core.scenario.Scenario` with ``vehicles`` and, optionally,
the paper's obstacles (``with_obstacles``): :func:`~avo_ismc.core.scenario.generate_scenario`'s
45 obstacles of ``obstacle_seed``, moved so that the middle of its corridor, (11, 0, 5) m,
lies at the scene's centre. An obstacle that would start within rho + 0.5 m of a vehicle's
start, or (static) of its target, is left out, so that no run starts in contact; the names of
the others are kept.

The constants are the paper's, with ``guidance.safety_margin_m`` its discretisation margin,
as for one vehicle; ``reciprocity`` sets ``guidance.reciprocity`` for every vehicle.
"""

from dataclasses import replace
import math
import sys

import numpy as np

from .params import MethodParams
from .scenario import generate_scenario, save_scenario, Scenario, VehicleSpec

#: The middle of the paper's corridor, from (0, 0, 5) to (22, 0, 5) [m].
PAPER_CORRIDOR_MIDDLE = (11.0, 0.0, 5.0)
_START_CLEARANCE_M = 0.5


def fleet_params(reciprocity: float = 0.5, params: MethodParams = None) -> MethodParams:
    """Return the paper's constants with its discretisation margin and ``reciprocity``."""
    params = params or MethodParams()
    guidance = replace(params.guidance, safety_margin_m=params.discretization_margin_m(),
                       reciprocity=float(reciprocity))
    return replace(params, guidance=guidance)


def fibonacci_sphere(n: int, radius_m: float, centre=(0.0, 0.0, 5.0)) -> np.ndarray:
    """
    ``n`` points on a sphere, as the RVO2-3D anchor places its agents, (n, 3) [m].

    ``z_i = 1 - 2 (i + 1/2) / n``, azimuth ``i pi (3 - sqrt 5)``.
    """
    i = np.arange(n)
    z = 1.0 - 2.0 * (i + 0.5) / n
    ring = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    theta = math.pi * (3.0 - math.sqrt(5.0)) * i
    unit = np.stack([ring * np.cos(theta), ring * np.sin(theta), z], axis=1)
    return np.asarray(centre, dtype=float) + radius_m * unit


def _vehicles(starts, targets, radius_m, prefix='v'):
    width = max(2, len(str(len(starts) - 1)))
    return tuple(VehicleSpec(f'{prefix}{i:0{width}d}', tuple(float(c) for c in s),
                             (0.0, 0.0, 0.0), tuple(float(c) for c in t), float(radius_m))
                 for i, (s, t) in enumerate(zip(starts, targets)))


def paper_obstacles_among(vehicles, centre, params, obstacle_seed):
    """Return the paper's obstacles of ``obstacle_seed`` around ``centre``, off the vehicles."""
    base = generate_scenario(seed=obstacle_seed, params=params)
    shift = np.asarray(centre, dtype=float) - np.asarray(PAPER_CORRIDOR_MIDDLE)
    starts = np.array([v.start_position_m for v in vehicles])
    targets = np.array([v.target_position_m for v in vehicles])
    radii = np.array([v.radius_m for v in vehicles])
    kept = []
    for o in base.obstacles:
        p0 = np.asarray(o.position_m) + shift
        gap = np.linalg.norm(starts - p0, axis=1) - radii - o.radius_m
        if gap.min() < _START_CLEARANCE_M:
            continue
        if o.is_static and (np.linalg.norm(targets - p0, axis=1) - radii - o.radius_m
                            ).min() < _START_CLEARANCE_M:
            continue
        kept.append(replace(o, position_m=tuple(float(c) for c in p0)))
    return tuple(kept)


def _scenario(name, function, arguments, starts, targets, centre, vehicle_radius_m,
              reciprocity, with_obstacles, obstacle_seed, params):
    """Build a generator's scenario: its vehicles, constants, record and obstacles."""
    vehicles = _vehicles(starts, targets, vehicle_radius_m)
    params = fleet_params(reciprocity, params)
    generator = dict(function=f'avo_ismc.core.fleet_scenario.{function}', **arguments,
                     centre=[float(c) for c in centre], vehicle_radius_m=float(vehicle_radius_m),
                     reciprocity=float(reciprocity))
    obstacles = ()
    if with_obstacles:
        name += '-obstacles'
        obstacles = paper_obstacles_among(vehicles, centre, params, obstacle_seed)
        generator = dict(generator, obstacle_seed=int(obstacle_seed))
    first = vehicles[0]
    return Scenario(name=name, params=params, start_position_m=first.start_position_m,
                    start_velocity_mps=first.start_velocity_mps,
                    target_position_m=first.target_position_m, obstacles=obstacles,
                    generator=generator, vehicles=vehicles)


def antipodal(n: int, radius_m: float = 8.0, centre=(0.0, 0.0, 5.0), vehicle_radius_m=0.5,
              reciprocity: float = 0.5, with_obstacles: bool = False, obstacle_seed: int = 2023,
              params: MethodParams = None) -> Scenario:
    """``n`` vehicles on a Fibonacci sphere, each to its antipode; n = 2 is a head-on swap."""
    if n < 1:
        raise ValueError(f'antipodal: n must be >= 1, got {n}')
    centre = np.asarray(centre, dtype=float)
    starts = fibonacci_sphere(n, radius_m, centre)
    return _scenario(f'antipodal-{n}', 'antipodal', dict(n=int(n), radius_m=float(radius_m)),
                     starts, 2.0 * centre - starts, centre, vehicle_radius_m, reciprocity,
                     with_obstacles, obstacle_seed, params)


def crossing(n_per_flow: int = 4, flows: int = 2, length_m: float = 16.0,
             spacing_m: float = 2.0, centre=(0.0, 0.0, 5.0), vehicle_radius_m=0.5,
             reciprocity: float = 0.5, with_obstacles: bool = False,
             obstacle_seed: int = 2023, params: MethodParams = None) -> Scenario:
    """
    ``flows`` flows of ``n_per_flow`` vehicles that cross at ``centre``.

    Flow f flies in the horizontal direction at azimuth ``f pi / flows``; its vehicles start
    side by side, ``spacing_m`` apart across the flow, ``length_m / 2`` before the centre, and
    fly ``length_m`` straight through it. Flow f sits at height ``(f - (flows-1)/2) 0.1 m``
    about the centre's, so that the flows do not meet exactly at one point.
    """
    if n_per_flow < 1 or flows < 1:
        raise ValueError('crossing: n_per_flow and flows must be >= 1')
    centre = np.asarray(centre, dtype=float)
    starts, targets = [], []
    for f in range(flows):
        azimuth = math.pi * f / flows
        along = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
        across = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])
        lift = np.array([0.0, 0.0, 0.1 * (f - (flows - 1) / 2.0)])
        for i in range(n_per_flow):
            offset = (i - (n_per_flow - 1) / 2.0) * spacing_m * across + lift
            starts.append(centre + offset - 0.5 * length_m * along)
            targets.append(centre + offset + 0.5 * length_m * along)
    arguments = dict(n_per_flow=int(n_per_flow), flows=int(flows), length_m=float(length_m),
                     spacing_m=float(spacing_m))
    return _scenario(f'crossing-{flows}x{n_per_flow}', 'crossing', arguments, starts, targets,
                     centre, vehicle_radius_m, reciprocity, with_obstacles, obstacle_seed,
                     params)


def main(argv=None):
    """Write a multi-vehicle scenario to a YAML file."""
    import argparse
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument('kind', choices=('antipodal', 'crossing'))
    parser.add_argument('n', type=int, help='vehicles (antipodal) or vehicles per flow')
    parser.add_argument('output')
    parser.add_argument('--radius', type=float, default=8.0, help='antipodal: sphere radius [m]')
    parser.add_argument('--flows', type=int, default=2, help='crossing: flows')
    parser.add_argument('--reciprocity', type=float, default=0.5)
    parser.add_argument('--obstacles', action='store_true', help="among the paper's obstacles")
    parser.add_argument('--obstacle-seed', type=int, default=2023)
    args = parser.parse_args(argv)
    common = dict(reciprocity=args.reciprocity, with_obstacles=args.obstacles,
                  obstacle_seed=args.obstacle_seed)
    scenario = (antipodal(args.n, args.radius, **common) if args.kind == 'antipodal'
                else crossing(args.n, args.flows, **common))
    command = ' '.join(['python -m avo_ismc.core.fleet_scenario']
                       + (sys.argv[1:] if argv is None else list(argv)))
    save_scenario(scenario, args.output, note=f'Generated by: {command}')


if __name__ == '__main__':
    main()
