"""The reciprocal AVO: mirrored hulls, the pairwise guarantee against exact rollouts, symmetry."""

import dataclasses

import numpy as np
import pytest

from avo_ismc.core.avo.conservative import ConservativeAvoTest
from avo_ismc.core.avo.decision import Obstacles
from avo_ismc.core.avo.search import uniform_ball
from avo_ismc.core.dynamics import gamma
from avo_ismc.core.generators import fleet_params
from avo_ismc.core.metrics import run_metrics
from avo_ismc.core.params import GuidanceParams
from avo_ismc.core.reciprocal import pair_constraints, relative_hulls
from avo_ismc.core.scenario import Scenario, VehicleSpec
from avo_ismc.core.simulation import run_reference

G = GuidanceParams()
RHO = 1.0 + 2 * 1e-3
TEST = ConservativeAvoTest(G.delta_s, G.tau_s, G.chord_step_s)
# exact rollouts of the filter model: dense near s = 0, where the curve bends
S = np.unique(np.concatenate([np.linspace(0.0, 2.0, 20001), np.linspace(2.0, G.tau_s, 13001)]))
GAIN = S + gamma(S, G.delta_s)


def _min_distance(r_ab, u, dw):
    """min over s of |p(s)|, p(s) = r_AB + s u + (s + gamma(s)) dw (exact filter model)."""
    p = r_ab[None] + S[:, None] * u[None] + GAIN[:, None] * dw[None]
    return float(np.linalg.norm(p, axis=1).min())


def _constraints(r_ab, vbar_a, vbar_b, alpha):
    bound = 2 * G.v_max_mps + (np.linalg.norm(vbar_a) + np.linalg.norm(vbar_b))
    return pair_constraints(TEST, r_ab[None], (vbar_a - vbar_b)[None], np.array([RHO]),
                            np.array([bound]), vbar_a, alpha, G.v_max_mps)


def _pick(rng, excluded, n=400):
    cands = uniform_ball(rng, n, G.v_max_mps)
    ok = ~excluded.inside(cands)
    return cands[np.flatnonzero(ok)[0]] if ok.any() else None


def _random_pair(rng):
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    r_ab = direction * (RHO + rng.uniform(0.05, 8.0))
    # reference velocities that close in on each other more often than not
    vbar_a = uniform_ball(rng, 1, G.v_max_mps)[0] - 0.6 * direction
    vbar_b = uniform_ball(rng, 1, G.v_max_mps)[0] + 0.6 * direction
    scale = lambda v: v * min(1.0, G.v_max_mps / max(np.linalg.norm(v), 1e-12))  # noqa: E731
    return r_ab, scale(vbar_a), scale(vbar_b)


def _trials(alpha_a, alpha_b, n_trials, seed):
    """Both vehicles pick commands admissible for their own constraints; return min |p| - rho."""
    rng = np.random.default_rng(seed)
    gaps = []
    while len(gaps) < n_trials:
        r_ab, vbar_a, vbar_b = _random_pair(rng)
        a = _constraints(r_ab, vbar_a, vbar_b, alpha_a)
        b = _constraints(-r_ab, vbar_b, vbar_a, alpha_b)
        if a.contains_all or b.contains_all:
            continue
        v_a, v_b = _pick(rng, a), _pick(rng, b)
        if v_a is None or v_b is None:
            continue
        dw = (v_a - vbar_a) - (v_b - vbar_b)
        gaps.append(_min_distance(r_ab, vbar_a - vbar_b, dw) - RHO)
    return np.array(gaps)


def test_the_two_vehicles_hulls_mirror_each_other_exactly():
    rng = np.random.default_rng(3)
    r_ab = rng.uniform(-4, 4, (6, 3))
    u = rng.uniform(-2, 2, (6, 3))
    bound = rng.uniform(3, 6, 6)
    rho = np.full(6, RHO)
    a = relative_hulls(TEST, r_ab, u, rho, bound)
    b = relative_hulls(TEST, -r_ab, -u, rho, bound)
    assert len(a) == len(b) > 0
    assert np.array_equal(a.c0, -b.c0) and np.array_equal(a.c1, -b.c1)
    assert np.array_equal(a.r0, b.r0) and np.array_equal(a.r1, b.r1)


def test_reciprocal_halves_keep_every_pair_apart_under_exact_tracking():
    """The guarantee: shares summing to 1, each command admissible -> no contact within tau."""
    gaps = _trials(0.5, 0.5, 150, seed=11)
    assert len(gaps) == 150
    assert gaps.min() >= -1e-9, gaps.min()
    uneven = _trials(0.3, 0.7, 60, seed=12)
    assert uneven.min() >= -1e-9, uneven.min()


def test_shares_that_do_not_sum_to_one_lose_the_guarantee():
    """The same rollouts find contacts when both take the whole share: the check can fail."""
    gaps = _trials(1.0, 1.0, 150, seed=11)
    assert (gaps < -1e-3).any()


def test_the_announced_reference_is_the_last_command_advanced_by_one_step():
    """What a peer gets in lockstep: exactly vbar + dt dvbar of the command of t_(k-1)."""
    from avo_ismc.core.method import get_method
    params = GuidanceParams()
    commander = get_method('ismc').commander(params, 0.5)
    v0 = np.array([0.3, -0.1, 0.2])
    # before the first decision: the velocity and no derivative (Assumption 2)
    v_bar, v_bar_dot = commander.reference_state(v0)
    assert v_bar.tolist() == v0.tolist() and v_bar_dot.tolist() == [0.0, 0.0, 0.0]
    cmd = commander.command(np.array([0.0, 0.0, 5.0]), v0, np.array([22.0, 0.0, 5.0]),
                            Obstacles(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)), 0.01)
    v_bar, v_bar_dot = commander.reference_state(v0)
    assert np.array_equal(v_bar, cmd.v_bar + 0.01 * cmd.v_bar_dot)
    assert np.array_equal(v_bar_dot, cmd.v_bar_dot)
    # the baseline's reference is its measured velocity
    baseline = get_method('avo').commander(params, 0.5)
    baseline.command(np.array([0.0, 0.0, 5.0]), v0, np.array([22.0, 0.0, 5.0]),
                     Obstacles(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)), 0.01)
    assert baseline.reference_state(v0)[0].tolist() == v0.tolist()


def _ball(rng, n, v_max):
    """``n`` velocities in the ball of radius ``v_max``, many on its surface."""
    v = uniform_ball(rng, n, v_max)
    edge = rng.random(n) < 0.5
    v[edge] *= v_max / np.linalg.norm(v[edge], axis=1)[:, None]
    return v


def test_a_peer_brought_along_its_filter_is_within_the_age_margin_of_every_rollout():
    """
    A peer's state of its stamp (vbar, and dvbar of the command it held then), brought to a
    decision ``age`` later and held from there for ``period + delay``: against 4000 rollouts of
    the filter under commands that switch at random (reversals included), at 1 ms, the true
    position is never further from the predicted one than peer_change_margin_m.
    """
    from avo_ismc.core.reciprocal import along_filter, peer_change_margin_m
    rng = np.random.default_rng(7)
    v_max, delta, dt = 1.5, 0.2, 1e-3
    n = 4000
    v_bar0 = _ball(rng, n, v_max)
    v_check_old = _ball(rng, n, v_max)
    v_bar_dot0 = (v_check_old - v_bar0) / delta
    age = rng.choice([0.0, 0.01, 0.05, 0.1, 0.3, 1.0], n)
    period, delay = 0.01, 0.02
    horizon = age + period + delay
    # the true peer: a new command at random instants, each a point of the ball (or the
    # reverse of the current reference, the worst turn)
    steps = int(np.ceil(horizon.max() / dt))
    v_bar, r = v_bar0.copy(), np.zeros((n, 3))
    command = v_check_old.copy()
    errors = np.zeros(n)
    predicted_path = np.zeros((n, 3))
    pos_a, ref_a = along_filter(np.zeros((n, 3)), v_bar0, v_bar_dot0, delta, age)
    for k in range(steps):
        t = (k + 1) * dt
        switch = rng.random(n) < 0.02
        reverse = rng.random(n) < 0.5
        command[switch] = np.where(reverse[switch][:, None],
                                   -v_max * v_bar[switch] / np.maximum(
                                       np.linalg.norm(v_bar[switch], axis=1), 1e-9)[:, None],
                                   _ball(rng, int(switch.sum()), v_max))
        # exact step of the filter with the command held over dt
        v_next = command + (v_bar - command) * np.exp(-dt / delta)
        r = r + command * dt + (v_bar - command) * delta * (1 - np.exp(-dt / delta))
        v_bar = v_next
        # the prediction: along the old command up to the age, then held at ref_a
        before = t <= age
        p_before, _ = along_filter(np.zeros((n, 3)), v_bar0, v_bar_dot0, delta,
                                   np.minimum(t, age))
        predicted_path = np.where(before[:, None], p_before,
                                  pos_a + ref_a * (t - age)[:, None])
        inside = t <= horizon
        errors = np.where(inside, np.maximum(errors, np.linalg.norm(r - predicted_path,
                                                                    axis=1)), errors)
    margin = peer_change_margin_m(v_max, delta, age, delay, period)
    assert (errors <= margin + 1e-9).all(), float((errors - margin).max())
    # and the bound is not loose by orders of magnitude: the worst rollout comes within 3x
    for a in (0.0, 0.05, 0.3):
        sel = age == a
        assert errors[sel].max() >= margin[sel][0] / 3.0, a


def test_realtime_peers_are_brought_to_the_decision_and_named_by_age():
    from avo_ismc.core.reciprocal import along_filter
    from avo_ismc.ros.inputs.peer_input import RealtimePeers
    from avo_ismc.ros.wire.peer_state import PeerState
    peers = RealtimePeers(('v01', 'v02', 'v03', 'v04'), 0.2)

    def state(x):
        return PeerState(0, np.array([[x, 0.0, 5.0]]), np.array([[0.5, 0.0, 0.0]]),
                         np.array([[0.5, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]),
                         np.array([0.5]), np.array([0.5]), ('ismc',))
    now = 10 * 10**9
    for i, age_s in ((0, 0.05), (1, 0.5), (2, 9.0)):           # v04 never heard
        peers.take(i, now - int(age_s * 1e9), state(float(i)))
    view = peers.at(now, timeout_s=0.2, drop_s=5.0, margin=lambda age: 0.01 + age)
    assert (view.stale, view.dropped, view.unheard) == (('v02',), ('v03',), ('v04',))
    np.testing.assert_allclose(view.ages_s[:3], [0.05, 0.5, 9.0])
    assert np.isnan(view.ages_s[3])
    pos, ref = along_filter(np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0]]),
                            np.array([[0.5, 0.0, 0.0]] * 2), np.array([[0.0, 1.0, 0.0]] * 2),
                            0.2, np.array([0.05, 0.5]))
    # the cooperating peer, brought 50 ms forward; the stale one as an obstacle row
    np.testing.assert_array_equal(view.peers.position, pos[:1])
    np.testing.assert_array_equal(view.peers.reference_velocity, ref[:1])
    np.testing.assert_allclose(view.peers.radius, [0.5 + 0.01 + 0.05])
    o_pos, o_vel, o_radius = view.obstacles
    np.testing.assert_array_equal(o_pos, pos[1:])
    np.testing.assert_array_equal(o_vel, ref[1:])
    np.testing.assert_allclose(o_radius, [0.5 + 0.01 + 0.5])
    # its reference moved towards vcheck = vbar + delta dvbar = (0.5, 0.2, 0), never past it
    assert 0.0 < ref[1, 1] < 0.2
    values = view.values()
    assert values['peer_ages_ms'] == 'v01=50.0 v02=500.0 v03=9000.0'
    assert (values['peers_cooperating'], values['peers_as_obstacles']) == ('1', '1')


def _head_on(reciprocity):
    params = fleet_params(reciprocity)
    vehicles = (VehicleSpec('a', (-6.0, 0.0, 5.0), (0.0, 0.0, 0.0), (6.0, 0.0, 5.0), 0.5),
                VehicleSpec('b', (6.0, 0.0, 5.0), (0.0, 0.0, 0.0), (-6.0, 0.0, 5.0), 0.5))
    return Scenario('head-on', params, vehicles, ())


@pytest.mark.parametrize('reciprocity', [0.5, 1.0])
def test_an_exact_head_on_does_not_deadlock_and_stays_symmetric(reciprocity):
    res = run_reference(_head_on(reciprocity), 'ismc', t_final_s=30.0)
    m = run_metrics(res)
    assert res.reached and m['fleet']['pair_contact_steps'] == 0
    assert m['time_to_target_s'] < 1.25 * 12.0 / G.v_max_mps + 2.0
    # the tie-break is mirrored: where they meet, each has sidestepped to its own side
    meet = int(np.argmin(np.abs(res.r[:, 0, 0] - res.r[:, 1, 0])))
    side_a, side_b = res.r[meet, 0, 1:] - [0.0, 5.0], res.r[meet, 1, 1:] - [0.0, 5.0]
    assert side_a @ side_b < 0.0
    assert np.linalg.norm(side_a - side_b) >= 1.0
    again = run_reference(_head_on(reciprocity), 'ismc', t_final_s=30.0)
    assert np.array_equal(res.r, again.r)


#: a realtime decision of the 4-vehicle swap (v00 at 2.38 s, 50 Hz): the peers' states about
#: 20 ms old, brought to the decision and their radii grown by the margins of that age
SLIVER = dict(
    r=np.array([3.468801423994102, 0.02364563968678391, 8.89213352881226]),
    v_ref0=np.array([-0.9944084773582967, -0.00282126650784723, -1.1229489944319064]),
    target=np.array([-5.291502622129181, 0.0, -1.0]),
    previous=np.array([-0.9944549004275288, -0.00269325232119117, -1.122965804202251]),
    position=np.array([[-3.8346739675761627, 3.7772072794134406, 6.662051898919913],
                       [0.5849204218984333, -5.531606908592515, 3.1719308053629125],
                       [2.4249817131296556, 2.4720362427847027, 0.927118713808547]]),
    reference=np.array([[1.0371378521429593, -0.871669652404082, -0.24470256429186693],
                        [-0.08569977357911289, 1.3957556399393107, 0.09698236207966268],
                        [-0.47418130345469617, -0.8870208011142325, 1.0402463294899995]]),
    radius=np.array([0.5786797075241845, 0.5872338513084918, 0.5834375690812358]))


@pytest.mark.parametrize('kernel', ['numpy', 'compiled'])
def test_an_empty_looking_decision_is_rescued_from_its_sliver(kernel):
    """
    Three peers' half-spaces and the speed bound leave a sliver by the previous decision: 600
    uniform samples miss it (the decision falls back, reversing), dense samples do not; with
    ``rescue_empty`` (the realtime guidance) the search finds a velocity in it, by the last one.
    """
    from avo_ismc.core.guidance import AvoGuidance
    from avo_ismc.core.reciprocal import Peers
    params = dataclasses.replace(GuidanceParams(safety_margin_m=0.0010271281292110203),
                                 kernel=kernel)
    peers = Peers(SLIVER['position'], SLIVER['reference'], SLIVER['radius'])
    none = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    decisions = {}
    for rescue in (False, True):
        guidance = AvoGuidance(params, 0.5)
        guidance.warm_start(SLIVER['previous'])
        guidance.rescue_empty = rescue
        decisions[rescue] = guidance.decide(SLIVER['r'], SLIVER['v_ref0'], SLIVER['target'],
                                            Obstacles(*none), peers)
    r_ab, v_b, rho, bound = guidance._peer_states(SLIVER['r'], SLIVER['v_ref0'], peers)
    cones = pair_constraints(guidance.avo_test, r_ab, SLIVER['v_ref0'] - v_b, rho, bound,
                             SLIVER['v_ref0'], params.reciprocity, params.v_max_mps)
    dense = uniform_ball(np.random.default_rng(0), 2_000_000, params.v_max_mps)
    assert (~cones.inside(dense)).sum() > 0                  # not empty: a sliver
    assert not decisions[False].admissible
    assert np.linalg.norm(decisions[False].v_check - SLIVER['previous']) > 1.0
    rescued = decisions[True]
    assert rescued.admissible
    assert not cones.inside(rescued.v_check[None])[0]
    assert np.linalg.norm(rescued.v_check) <= params.v_max_mps + 1e-12
    assert np.linalg.norm(rescued.v_check - SLIVER['previous']) < 0.05
