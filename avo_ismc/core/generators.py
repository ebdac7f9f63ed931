"""
The seeded scenario generators: the paper's corridor, the antipodal swap and crossing flows.

**The paper's corridor**, one vehicle. The paper (Section 4) gives 45 spherical obstacles of
radius 0.5 m, 5 of them static, but not their positions or motions. :func:`generate_scenario`
supplies them from a seed:

* The corridor is the segment from the start (0, 0, 5) m to the target (22, 0, 5) m.
* **Static** obstacles sit on or near it: x uniform in [x_lo + 2, x_hi - 2] m
  (x_lo = 2, x_hi = 20 along the corridor), at a distance uniform in [0, 1] m from the corridor
  line in a uniformly random direction.
* **Moving** obstacles each cross the corridor: a crossing point at x uniform in [x_lo, x_hi],
  within 0.5 m of the line; a crossing time ``x / v_max + U(-2, 6)`` s (at least 1 s), i.e.
  around when the vehicle flying at v_max would be there; a speed uniform in [0.3, 1.0] m/s and a
  uniformly random direction with |cos| to the corridor axis at most 0.6. The initial position
  follows back from the crossing.
* A random ``n_switching`` of the moving obstacles **change velocity** once, ``U(0.5, 4)`` s
  after their crossing, to a new random velocity drawn the same way.
* Draws are rejected and redrawn until, at t = 0, no obstacle is within rho_AB + 0.5 m of the
  vehicle, none within 0.5 m plus the sum of radii of another one, and no static one within
  rho_AB + 0.5 m of the target.

Unless ``params`` are given, the scenario takes the paper's constants with
``guidance.safety_margin_m`` set to :meth:`MethodParams.discretization_margin_m` (1.03 mm), the
bound on the one-step deviation of the discrete loop from the AVO's continuous prediction.

All randomness comes from ``numpy.random.default_rng(seed)``; the same seed gives the same
scenario. ``config/paper_scenario.yaml`` is ``generate_scenario(seed=2023)``.

**Several vehicles**: :func:`antipodal` (a swap on a Fibonacci sphere) and :func:`crossing`
(flows that cross). Both list their vehicles and, optionally, the paper's obstacles
(``with_obstacles``): :func:`generate_scenario`'s 45 obstacles of ``obstacle_seed``, moved so
that the middle of its corridor, (11, 0, 5) m, lies at the scene's centre. An obstacle that
would start within rho + 0.5 m of a vehicle's start, or (static) of its target, is left out, so
that no run starts in contact; the names of the others are kept. Their constants are the
paper's, with ``guidance.safety_margin_m`` its discretisation margin, as for one vehicle;
``reciprocity`` sets ``guidance.reciprocity`` for every vehicle.

``python -m avo_ismc.core.generators paper config/paper_scenario.yaml`` writes the paper's
scenario; ``antipodal N FILE`` and ``crossing N FILE`` those of several vehicles.
"""

from dataclasses import replace
import math
import sys
from typing import List

import numpy as np

from .params import MethodParams
from .scenario import DEFAULT_SEED, Obstacle, one_vehicle, save_scenario, Scenario, VehicleSpec


def _direction(rng, axis_cos_max):
    while True:
        u = rng.standard_normal(3)
        u /= np.linalg.norm(u)
        if abs(u[0]) <= axis_cos_max:
            return u


def generate_scenario(seed: int = DEFAULT_SEED, n_obstacles: int = 45, n_static: int = 5,
                      n_switching: int = 12, params: MethodParams = None,
                      start=(0.0, 0.0, 5.0), target=(22.0, 0.0, 5.0),
                      obstacle_radius_m: float = 0.5, name: str = None) -> Scenario:
    """Draw a scenario of the paper's kind from ``seed``; see the module docstring."""
    if not (0 <= n_static <= n_obstacles and 0 <= n_switching <= n_obstacles - n_static):
        raise ValueError('need 0 <= n_static <= n_obstacles and '
                         '0 <= n_switching <= n_obstacles - n_static')
    if params is None:
        params = MethodParams()
        guidance = replace(params.guidance, safety_margin_m=params.discretization_margin_m())
        params = replace(params, guidance=guidance)
    rng = np.random.default_rng(seed)
    start = np.asarray(start, dtype=float)
    target = np.asarray(target, dtype=float)
    length = float(np.linalg.norm(target - start))
    axis = (target - start) / length
    # an orthonormal frame around the corridor
    ref = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    frame = np.stack([axis, e1, e2])   # rows: corridor axis, two normals
    x_lo, x_hi = 2.0 / 22.0 * length, 20.0 / 22.0 * length
    v_max = params.guidance.v_max_mps
    rho_ab = params.vehicle.radius_m + obstacle_radius_m
    clearance = 0.5

    def lateral(max_offset):
        ang = rng.uniform(0.0, 2.0 * math.pi)
        rad = rng.uniform(0.0, max_offset)
        return rad * (math.cos(ang) * e1 + math.sin(ang) * e2)

    def velocity():
        return rng.uniform(0.3, 1.0) * (_direction(rng, 0.6) @ frame)

    switching = set(rng.choice(np.arange(n_static, n_obstacles), size=n_switching,
                               replace=False).tolist())
    obstacles: List[Obstacle] = []
    placed = []
    for i in range(n_obstacles):
        for _attempt in range(10_000):
            if i < n_static:
                x = rng.uniform(x_lo + 2.0, x_hi - 2.0)
                p0 = start + x * axis + lateral(1.0)
                schedule = ((0.0, (0.0, 0.0, 0.0)),)
            else:
                x = rng.uniform(x_lo, x_hi)
                crossing = start + x * axis + lateral(0.5)
                t_cross = max(1.0, x / v_max + rng.uniform(-2.0, 6.0))
                v = velocity()
                p0 = crossing - t_cross * v
                schedule = ((0.0, tuple(float(c) for c in v)),)
                if i in switching:
                    t_switch = round(t_cross + rng.uniform(0.5, 4.0), 2)
                    schedule += ((t_switch, tuple(float(c) for c in velocity())),)
            ok = np.linalg.norm(p0 - start) >= rho_ab + clearance
            if i < n_static:
                ok = ok and np.linalg.norm(p0 - target) >= rho_ab + clearance
            ok = ok and all(np.linalg.norm(p0 - q) >= 2 * obstacle_radius_m + clearance
                            for q in placed)
            if ok:
                break
        else:
            raise RuntimeError(f'could not place obstacle {i} without overlap')
        placed.append(p0)
        obstacles.append(Obstacle(id=f'obs_{i:02d}' if n_obstacles <= 100 else f'obs_{i:04d}',
                                  radius_m=float(obstacle_radius_m),
                                  position_m=tuple(float(c) for c in p0),
                                  velocity_schedule=schedule))
    generator = dict(function='avo_ismc.core.generators.generate_scenario', seed=int(seed),
                     n_obstacles=n_obstacles, n_static=n_static, n_switching=n_switching,
                     obstacle_radius_m=float(obstacle_radius_m))
    return Scenario(name=name or f'generated-seed-{seed}', params=params,
                    vehicles=(one_vehicle(params, start, target),),
                    obstacles=tuple(obstacles), generator=generator)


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
    generator = dict(function=f'avo_ismc.core.generators.{function}', **arguments,
                     centre=[float(c) for c in centre], vehicle_radius_m=float(vehicle_radius_m),
                     reciprocity=float(reciprocity))
    obstacles = ()
    if with_obstacles:
        name += '-obstacles'
        obstacles = paper_obstacles_among(vehicles, centre, params, obstacle_seed)
        generator = dict(generator, obstacle_seed=int(obstacle_seed))
    return Scenario(name=name, params=params, vehicles=vehicles, obstacles=obstacles,
                    generator=generator)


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


def sphere_rings(radius_m: float = 100.0, spacing_m: float = 2.5, ring_step_rad: float = 0.1,
                 centre=(0.0, 0.0, 0.0), vehicle_radius_m: float = 1.0, v_max_mps: float = 2.0,
                 reciprocity: float = 0.5, params: MethodParams = None) -> Scenario:
    """
    RVO2-3D's ``examples/Sphere.cc``: vehicles on rings of a sphere, each to its antipode.

    Ring j lies at the polar angle ``j ring_step_rad`` for every ``j ring_step_rad < pi``,
    with radius ``rho_j = radius_m sin(j ring_step_rad)``. It holds Sphere.cc's number of
    vehicles, ``ceil(rho_j / spacing_m)`` (812 with its 100 m and 2.5 m), spread evenly around
    it: about ``2 pi spacing_m`` (15.7 m) apart, and never less than 5.9 m. Sphere.cc's own angle
    step, ``2 pi spacing_m / rho_j``, leaves the last vehicle of a ring within 0.29 m of the first
    (ring 24). The speed bound is Sphere.cc's 2 m/s (``v_max_mps``) and a vehicle has arrived
    within two radii of its target, as there. Sphere.cc's agents have a radius of 1.5 m; the
    default here is 1.0 m.
    """
    centre = np.asarray(centre, dtype=float)
    starts = []
    ring = 1                                  # ring 0, the pole, has a radius of 0: no vehicle
    while ring * ring_step_rad < math.pi:
        polar = ring * ring_step_rad
        z, rho = radius_m * math.cos(polar), radius_m * math.sin(polar)
        count = int(math.ceil(rho / spacing_m))
        a = 2.0 * math.pi * np.arange(count) / count
        starts.append(centre + np.stack([rho * np.cos(a), rho * np.sin(a),
                                         np.full(count, z)], axis=1))
        ring += 1
    starts = np.concatenate(starts)
    params = params or MethodParams()
    params = replace(params, guidance=replace(params.guidance, v_max_mps=float(v_max_mps)),
                     simulation=replace(params.simulation,
                                        target_tolerance_m=2.0 * float(vehicle_radius_m)))
    arguments = dict(radius_m=float(radius_m), spacing_m=float(spacing_m),
                     ring_step_rad=float(ring_step_rad), v_max_mps=float(v_max_mps))
    return _scenario(f'sphere-rings-{len(starts)}', 'sphere_rings', arguments, starts,
                     2.0 * centre - starts, centre, vehicle_radius_m, reciprocity, False, 0,
                     params)


def circle(n: int = 10, radius_m: float = 10.0, centre=(0.0, 0.0, 5.0), vehicle_radius_m=0.5,
           seed: int = None, jitter_m: float = 0.1, reciprocity: float = 0.5,
           params: MethodParams = None) -> Scenario:
    """
    ``n`` vehicles evenly on a horizontal circle, each to its antipode (RMADER's scene).

    With a ``seed``, each start moves by a random vector of length up to ``jitter_m``
    (uniform in the ball, from ``numpy.random.default_rng(seed)``); the targets stay the
    antipodes of the unmoved starts.
    """
    if n < 1:
        raise ValueError(f'circle: n must be >= 1, got {n}')
    centre = np.asarray(centre, dtype=float)
    a = 2.0 * math.pi * np.arange(n) / n
    ring = radius_m * np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=1)
    starts = centre + ring
    arguments = dict(n=int(n), radius_m=float(radius_m))
    if seed is not None:
        rng = np.random.default_rng(seed)
        direction = rng.standard_normal((n, 3))
        direction /= np.linalg.norm(direction, axis=1)[:, None]
        starts = starts + jitter_m * np.cbrt(rng.random(n))[:, None] * direction
        arguments = dict(arguments, seed=int(seed), jitter_m=float(jitter_m))
    return _scenario(f'circle-{n}', 'circle', arguments, starts, centre - ring, centre,
                     vehicle_radius_m, reciprocity, False, 0, params)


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
    """Write a generated scenario to a YAML file."""
    import argparse
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument('kind', choices=('paper', 'antipodal', 'crossing'))
    parser.add_argument('n', type=int, nargs='?', default=0,
                        help='vehicles (antipodal) or vehicles per flow (crossing)')
    parser.add_argument('output')
    parser.add_argument('--seed', type=int, default=DEFAULT_SEED,
                        help="paper: the obstacles' seed")
    parser.add_argument('--radius', type=float, default=8.0, help='antipodal: sphere radius [m]')
    parser.add_argument('--flows', type=int, default=2, help='crossing: flows')
    parser.add_argument('--reciprocity', type=float, default=0.5)
    parser.add_argument('--obstacles', action='store_true', help="among the paper's obstacles")
    parser.add_argument('--obstacle-seed', type=int, default=2023)
    args = parser.parse_args(argv)
    if args.kind != 'paper' and args.n < 1:
        parser.error(f'{args.kind}: give the number of vehicles, n >= 1')
    common = dict(reciprocity=args.reciprocity, with_obstacles=args.obstacles,
                  obstacle_seed=args.obstacle_seed)
    if args.kind == 'paper':
        scenario = generate_scenario(seed=args.seed,
                                     name='paper' if args.seed == DEFAULT_SEED else None)
    elif args.kind == 'antipodal':
        scenario = antipodal(args.n, args.radius, **common)
    else:
        scenario = crossing(args.n, args.flows, **common)
    command = ' '.join(['python -m avo_ismc.core.generators']
                       + (sys.argv[1:] if argv is None else list(argv)))
    save_scenario(scenario, args.output, note=f'Generated by: {command}')


if __name__ == '__main__':
    main()
