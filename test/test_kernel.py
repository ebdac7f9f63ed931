"""
Layer 1: the compiled decision kernel against the numpy reference.

The same inputs go to both kernels, each in a guidance seeded alike: open loop on the states of
closed-loop runs (the paper's scenario and generated scenes of 200 and 1,000 obstacles), on
random scenes with peers and trapped vehicles (hypothesis), and closed loop over the paper's
run with both methods. Decisions that differ by more than 1e-9 m/s must be rare (at most 0.1 %)
and, where they occur, both admissible under the exact AVO. Without numba the compiled kernel
falls back to numpy and says why.
"""

import dataclasses
import math
import os
import subprocess
import sys

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest

from avo_ismc.core.avo import kernel
from avo_ismc.core.avo.decision import Obstacles
from avo_ismc.core.avo.exact import ExactAvo
from avo_ismc.core.generators import generate_scenario
from avo_ismc.core.guidance import AvoGuidance
from avo_ismc.core.params import GuidanceParams
from avo_ismc.core.reciprocal import Peers
from avo_ismc.core.scenario import default_scenario_path, load_scenario
from avo_ismc.core.simulation import ClosedLoop, run_reference

REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


def pair(params, radius, seed):
    """A numpy and a compiled guidance with the same parameters and seed."""
    numpy_params = dataclasses.replace(params, kernel='numpy', seed=seed)
    compiled_params = dataclasses.replace(params, kernel='compiled', seed=seed)
    return AvoGuidance(numpy_params, radius), AvoGuidance(compiled_params, radius)


def same(a, b):
    """Whether two decisions agree: v_check to 1e-9 m/s, and every reported figure."""
    return (np.abs(a.v_check - b.v_check).max() <= 1e-9
            and np.abs(a.v_pref - b.v_pref).max() <= 1e-12
            and a.admissible == b.admissible and a.n_candidates == b.n_candidates
            and a.n_obstacles == b.n_obstacles
            and (a.predicted_clearance_m == b.predicted_clearance_m
                 or abs(a.predicted_clearance_m - b.predicted_clearance_m) <= 1e-9))


def run_states(scenario, t_first_s, t_final_s, every):
    """Guidance inputs of the ismc loop, every ``every`` steps from ``t_first_s``."""
    loop = ClosedLoop(scenario, 'ismc')
    states, previous = [], None
    for k in range(int(round(t_final_s / loop.dt))):
        if k * loop.dt >= t_first_s and k % every == 0:
            pos, vel = loop.obstacles.state(k * loop.dt)
            states.append((loop.state.r[0].copy(), loop.commanders[0].filter.v_bar.copy(),
                           loop.target[0].copy(), pos, vel, loop.obstacles.radius.copy(),
                           previous))
        previous = loop.step(k)['v_check'][0].copy()
        if np.linalg.norm(loop.state.r - loop.target) <= 0.1:
            break
    return states


def compare_on(scenario, states, minimizer='refined'):
    """Decide at every state with both kernels; return (differing indices, decisions)."""
    p = scenario.params
    params = dataclasses.replace(p.guidance, minimizer=minimizer)
    differ, out = [], []
    for i, (r, v_ref0, target, pos, vel, radius, previous) in enumerate(states):
        a, b = pair(params, p.vehicle.radius_m, i)
        a.warm_start(previous)
        b.warm_start(previous)
        assert b.kernel == 'compiled'
        da = a.decide(r, v_ref0, target, Obstacles(pos, vel, radius))
        db = b.decide(r, v_ref0, target, Obstacles(pos, vel, radius))
        out.append((da, db))
        if not same(da, db):
            differ.append(i)
    return differ, out


def check_differences(scenario, states, differ, decisions):
    """At most 0.1 % differ, and there both picks are admissible under the exact AVO."""
    assert len(differ) <= 0.001 * len(states), differ
    p = scenario.params
    for i in differ:
        r, v_ref0, _, pos, vel, radius, _ = states[i]
        exact = ExactAvo(r, v_ref0, Obstacles(pos, vel, radius), p.guidance, p.vehicle.radius_m)
        for dec in decisions[i]:
            assert dec.admissible and exact.precise_clearance(dec.v_check) >= 0.0


def test_the_compiled_kernel_loads_here_and_is_the_default():
    # requirements.txt pins numba: here the compiled kernel must load, or this suite would
    # compare numpy with itself
    assert kernel.load() is None, kernel.load()
    guide = AvoGuidance(GuidanceParams(), 0.5)
    assert (guide.kernel, guide.kernel_note) == ('compiled', None)
    assert AvoGuidance(GuidanceParams(kernel='numpy'), 0.5).kernel == 'numpy'


@pytest.mark.slow
@pytest.mark.parametrize('minimizer', ['refined', 'uniform'])
def test_same_decisions_at_the_states_of_the_paper_run(minimizer):
    scenario = load_scenario(default_scenario_path())
    states = run_states(scenario, 0.0, 20.0, 8 if minimizer == 'refined' else 24)
    assert len(states) > 70
    differ, decisions = compare_on(scenario, states, minimizer)
    check_differences(scenario, states, differ, decisions)
    # the run passes close to obstacles: the states exercise the geometric search
    assert sum(not da.v_check.tolist() == da.v_pref.tolist() for da, _ in decisions) > 20


@pytest.mark.slow
@pytest.mark.parametrize('n_obstacles, t_first_s', [(200, 8.0), (1000, 30.0)])
def test_same_decisions_among_many_obstacles(n_obstacles, t_first_s):
    length = 22.0 * n_obstacles / 45.0
    scenario = generate_scenario(seed=2023, n_obstacles=n_obstacles,
                                 n_static=round(5 * n_obstacles / 45),
                                 n_switching=round(12 * n_obstacles / 45),
                                 target=(length, 0.0, 5.0))
    states = run_states(scenario, t_first_s, t_first_s + 4.0, 10)
    differ, decisions = compare_on(scenario, states)
    check_differences(scenario, states, differ, decisions)
    assert max(da.n_obstacles for da, _ in decisions) > 100


finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite).map(np.array)


@st.composite
def crowded_scenes(draw):
    """Obstacles and peers around the vehicle, from open space to overlap (every v inside)."""
    n = draw(st.integers(0, 14))
    pos = np.array([draw(vec) for _ in range(n)]).reshape(-1, 3) * draw(st.sampled_from(
        [1.5, 3.0, 8.0]))
    vel = np.array([draw(vec) for _ in range(n)]).reshape(-1, 3) * 1.2
    radius = np.array([draw(st.floats(0.1, 1.0)) for _ in range(n)])
    n_peers = draw(st.integers(0, 4))
    peers = Peers(np.array([draw(vec) for _ in range(n_peers)]).reshape(-1, 3) * 4.0,
                  np.array([draw(vec) for _ in range(n_peers)]).reshape(-1, 3),
                  np.full(n_peers, 0.5))
    params = GuidanceParams(tau_s=draw(st.sampled_from([3.0, 15.0])),
                            minimizer=draw(st.sampled_from(['refined', 'uniform'])),
                            n_samples=draw(st.sampled_from([50, 600])),
                            reciprocity=draw(st.sampled_from([0.5, 1.0])),
                            safety_margin_m=draw(st.sampled_from([0.0, 0.05])))
    previous = draw(st.one_of(st.none(), vec.map(lambda v: v * 1.5)))
    return (draw(vec), draw(vec) * 0.8, draw(vec) * 20.0, pos, vel, radius, peers, params,
            previous)


@SETTINGS
@given(crowded_scenes())
def test_same_decisions_on_random_scenes_with_peers_and_trapped_vehicles(scene):
    r, v_ref0, target, pos, vel, radius, peers, params, previous = scene
    a, b = pair(params, 0.5, 7)
    for _ in range(2):
        # the second decision warm-starts from the first, and continues the sampler's stream
        a.warm_start(previous)
        b.warm_start(previous)
        da = a.decide(r, v_ref0, target, Obstacles(pos, vel, radius), peers=peers)
        db = b.decide(r, v_ref0, target, Obstacles(pos, vel, radius), peers=peers)
        assert same(da, db), (da, db)
        previous = da.v_check
    # the generators' streams are where they would be: the next draws agree
    assert a.rng.random() == b.rng.random()


def test_read_only_and_strided_inputs_compile_nothing_new():
    # a message's buffer is read-only, a column is strided: numba would compile anew for them
    # (seconds, mid-run); the guidance hands the kernel plain arrays instead
    guide = AvoGuidance(GuidanceParams(), 0.5)
    guide.decide(np.zeros(3), np.zeros(3), [20.0, 0, 0],
                 Obstacles([[2.0, 0, 0]], [[0, 0, 0]], [0.5]))
    before = {name: len(getattr(kernel, name).signatures)
              for name in ('start', 'search_samples', 'search_refine')}
    buffer = np.frombuffer(np.array([[2.0, 0.3, 0.0, 9.0], [4.0, -0.5, 0.2, 9.0]]).tobytes())
    pos = buffer.reshape(2, 4)[:, :3]
    assert not pos.flags.writeable and not pos.flags.c_contiguous
    r = np.frombuffer(np.zeros(3).tobytes())
    v_ref0 = np.array([[0.1, 0.0, 0.0, 7.0]])[0, :3]
    guide.warm_start(np.frombuffer(np.array([1.0, 0.5, 0.0]).tobytes()))
    for velocity in (np.zeros((2, 3)), pos[::-1]):
        guide.decide(r, v_ref0, [20.0, 0, 0], Obstacles(pos, velocity, np.frombuffer(b'\0' * 16)))
    after = {name: len(getattr(kernel, name).signatures) for name in before}
    assert after == before


def test_a_trapped_vehicle_gets_the_same_fallback_from_both_kernels():
    # a shell of obstacles closing in: no admissible velocity, the least-penetration fallback
    directions = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                           [1, 1, 1], [-1, -1, 1], [1, -1, -1], [-1, 1, -1]], dtype=float)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    pos, vel = 1.6 * directions, -1.0 * directions
    a, b = pair(GuidanceParams(), 0.5, 3)
    da = a.decide(np.zeros(3), np.zeros(3), [20.0, 0, 0], Obstacles(pos, vel, np.full(10, 0.5)))
    db = b.decide(np.zeros(3), np.zeros(3), [20.0, 0, 0], Obstacles(pos, vel, np.full(10, 0.5)))
    assert not da.admissible and math.isfinite(da.predicted_clearance_m)
    assert same(da, db)


@pytest.mark.slow
def test_the_paper_run_is_the_same_closed_loop_with_both_kernels():
    scenario = load_scenario(default_scenario_path())
    for method in ('ismc', 'avo'):
        runs = {}
        for name in ('numpy', 'compiled'):
            guidance = dataclasses.replace(scenario.params.guidance, kernel=name)
            runs[name] = run_reference(dataclasses.replace(
                scenario, params=dataclasses.replace(scenario.params, guidance=guidance)),
                method)
        a, b = runs['numpy'], runs['compiled']
        assert len(a.t) == len(b.t) > 1000
        # bit for bit: the sliding mode's sign() would turn any last bit into another run
        for field in ('r', 'v', 'u', 'v_bar', 'v_check'):
            assert np.array_equal(getattr(b, field), getattr(a, field), equal_nan=True), \
                f'{method}: {field}'


def test_without_numba_the_compiled_kernel_falls_back_to_numpy_and_says_why():
    code = ('import sys; sys.modules["numba"] = None\n'
            'from avo_ismc.core.guidance import AvoGuidance, Obstacles\n'
            'from avo_ismc.core.params import GuidanceParams\n'
            'g = AvoGuidance(GuidanceParams(), 0.5)\n'
            'd = g.decide([0, 0, 5], [0, 0, 0], [22, 0, 5], Obstacles([[3, 0, 5]], [[0, 0, 0]],'
            ' [0.5]))\n'
            'print(g.kernel, d.admissible, abs(d.v_check[1]) + abs(d.v_check[2]) > 0)\n'
            'print(g.kernel_note)\n')
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    first, note = proc.stdout.splitlines()
    assert first == 'numpy True True'
    assert 'numba could not be imported' in note and 'numpy decides' in note


def test_the_kernels_constants_are_the_references():
    # literals in the kernel (numba's cache is keyed by its own file): they must not drift
    from avo_ismc.core import reciprocal
    from avo_ismc.core.avo import conservative, search
    assert (kernel._PUSH_MPS, kernel._SAMPLE_CHUNK, kernel._MAX_PAIRS) == (
        search.PUSH_MPS, search.SAMPLE_CHUNK, search.MAX_PAIRS)
    assert kernel._H_MIN_S == conservative.H_MIN_S
    assert kernel.HALFSPACE_BALL_MPS == reciprocal.HALFSPACE_BALL_MPS
