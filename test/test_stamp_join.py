"""Layer 1: the stamp join, the two drivers, and the guidance's obstacle input (no ROS)."""

import numpy as np
import pytest

from avo_ismc.ros.inputs.obstacle_input import (ObstacleAssembler, obstacle_source,
                                                SOURCE_OF_TOPIC, SourceLimits)
from avo_ismc.ros.inputs.stamp_join import ExactTimeJoin, LockstepInputs, RealtimeInputs
from avo_ismc.ros.wire.validation import Rejected

MS = 1_000_000


def test_a_set_completes_when_every_stream_has_its_stamp_in_any_order():
    join = ExactTimeJoin(('odom', 'cmd_vel', 'cmd_accel'))
    assert join.add('cmd_accel', 10, 'a10') is None
    assert join.add('odom', 10, 'o10') is None
    assert join.add('odom', 20, 'o20') is None          # the next stamp may start early
    done = join.add('cmd_vel', 10, 'v10')
    assert done.t_ns == 10 and done.values == {'odom': 'o10', 'cmd_vel': 'v10',
                                               'cmd_accel': 'a10'}
    assert join.pending() == [20]
    assert join.add('cmd_vel', 20, 'v20') is None
    assert join.add('cmd_accel', 20, 'a20').values['odom'] == 'o20'
    assert join.pending() == [] and join.late == 0 and join.dropped == 0


def test_late_messages_are_ignored_and_older_incomplete_sets_dropped():
    join = ExactTimeJoin(('a', 'b'))
    join.add('a', 10, 1)                                # never completed
    join.add('a', 20, 2)
    assert join.add('b', 20, 3).t_ns == 20
    assert join.dropped == 1 and join.pending() == []
    assert join.add('b', 10, 4) is None and join.add('a', 20, 5) is None
    assert join.late == 2 and join.pending() == []
    assert join.add('a', 30, 6) is None and join.pending() == [30]


def test_a_second_message_of_a_stamp_replaces_the_first():
    join = ExactTimeJoin(('a', 'b'))
    join.add('a', 10, 'first')
    join.add('a', 10, 'second')
    assert join.add('b', 10, 'x').values['a'] == 'second'


def test_pending_sets_are_bounded_and_unknown_streams_refused():
    join = ExactTimeJoin(('a', 'b'), max_pending=3)
    for t in range(10):
        join.add('a', t, t)
    assert join.pending() == [7, 8, 9] and join.dropped == 7
    with pytest.raises(KeyError, match='unknown stream'):
        join.add('c', 11, 0)
    with pytest.raises(ValueError):
        ExactTimeJoin(())


def test_lockstep_inputs_step_once_per_complete_stamp_in_order():
    steps = []
    inputs = LockstepInputs(('odom', 'obstacles'), lambda t, v: steps.append((t, v)))
    for t in (0, 10, 20):
        inputs.put('obstacles', t, f'obs{t}')
    for t in (0, 10, 20):
        inputs.put('odom', t, f'odom{t}')
    assert steps == [(t, {'odom': f'odom{t}', 'obstacles': f'obs{t}'}) for t in (0, 10, 20)]


def test_realtime_inputs_judge_freshness_by_stamp_not_by_arrival():
    inputs = RealtimeInputs(('cmd_vel', 'odom'))
    now = 10_000 * MS
    assert inputs.age_s('cmd_vel', now) == float('inf')
    # a replayed old command arrives now: its stamp is 2 s old, so it is stale
    inputs.put('cmd_vel', now - 2000 * MS, 'old')
    inputs.put('odom', now - 5 * MS, 'fresh')
    assert inputs.age_s('cmd_vel', now) == pytest.approx(2.0)
    assert inputs.stale(now, {'cmd_vel': 0.1, 'odom': 0.1}) == ('cmd_vel',)
    # an older message does not replace a newer one
    inputs.put('odom', now - 50 * MS, 'older')
    assert inputs.value('odom') == 'fresh'
    assert inputs.value('cmd_vel') == 'old'
    assert RealtimeInputs(('a',)).value('a', 'default') == 'default'
    with pytest.raises(KeyError):
        inputs.put('wrench', now, 'x')


def _states(n=3, offset=0.0):
    ids = [f'obs_{i}' for i in range(n)]
    pos = np.arange(3 * n, dtype=float).reshape(n, 3) + offset
    return ids, pos, -pos


def test_states_wait_for_their_radii_then_complete():
    asm = ObstacleAssembler()
    ids, pos, vel = _states()
    assert asm.on_states(10, ids, pos, vel) == []        # no radii yet: it waits
    done, rejected = asm.on_markers({i: 0.5 for i in ids}, clear=False)
    assert rejected == [] and len(done) == 1
    s = done[0]
    assert s.t_ns == 10 and s.ids == tuple(ids)
    np.testing.assert_array_equal(s.position, pos)
    np.testing.assert_array_equal(s.radius, [0.5, 0.5, 0.5])
    np.testing.assert_array_equal(s.stamps_ns, [10, 10, 10])
    assert len(asm.on_states(20, ids, pos, vel)) == 1     # radii known: at once


def test_an_unknown_id_is_rejected_once_markers_have_come():
    asm = ObstacleAssembler()
    ids, pos, vel = _states()
    asm.on_states(10, ids[:2] + ['intruder'], pos, vel)     # waits: no markers yet
    done, rejected = asm.on_markers({i: 0.5 for i in ids}, clear=False)
    assert done == [] and [r.kind for r in rejected] == ['unknown id']
    with pytest.raises(Rejected, match='intruder'):
        asm.on_states(20, ids[:2] + ['intruder'], pos, vel)


def test_per_obstacle_odometry_completes_when_every_known_obstacle_has_its_stamp():
    asm = ObstacleAssembler(per_obstacle=True)
    ids, pos, vel = _states()
    asm.on_markers({i: 0.25 for i in ids}, clear=False)
    assert asm.on_odometry(10, ids[2], pos[2], vel[2]) == []
    assert asm.on_odometry(10, ids[0], pos[0], vel[0]) == []
    s, = asm.on_odometry(10, ids[1], pos[1], vel[1])
    assert s.ids == tuple(ids)                              # the markers' order
    np.testing.assert_array_equal(s.position, pos)
    assert asm.on_odometry(20, ids[0], pos[0], vel[0]) == []
    asm.discard_through(20)
    assert asm.on_odometry(20, ids[1], pos[1], vel[1]) == []   # the rest of 20 was forgotten


def test_snapshot_holds_the_newest_state_of_each_obstacle_with_its_stamp():
    asm = ObstacleAssembler(per_obstacle=True)
    ids, pos, vel = _states()
    assert asm.snapshot() is None
    asm.on_markers({i: 0.5 for i in ids[:2]}, clear=False)
    asm.on_odometry(10, ids[0], pos[0], vel[0])
    asm.on_odometry(30, ids[1], pos[1], vel[1])
    asm.on_odometry(20, ids[0], pos[0] + 1, vel[0])
    snap = asm.snapshot()
    assert snap.t_ns == 30 and snap.ids == (ids[0], ids[1])
    np.testing.assert_array_equal(snap.stamps_ns, [20, 30])
    np.testing.assert_array_equal(snap.position[0], pos[0] + 1)


def test_a_whole_set_message_replaces_the_snapshot_so_a_removed_obstacle_is_gone():
    asm = ObstacleAssembler()
    ids, pos, vel = _states()
    asm.on_markers({i: 0.5 for i in ids}, clear=False)
    asm.on_states(10, ids, pos, vel)
    asm.on_states(20, ids[:1], pos[:1], vel[:1])
    assert asm.snapshot().ids == (ids[0],)
    asm.on_states(15, ids, pos, vel)                        # older: the snapshot stays
    assert asm.snapshot().ids == (ids[0],)


@pytest.mark.parametrize('kind', ['cloud', 'states', 'odometry'])
def test_each_obstacle_source_reads_its_own_messages_into_the_same_set(kind):
    """
    The three sources of ``obstacle_input``, each fed what its publisher sends (the cloud; the
    states or one odometry per obstacle, then the markers with the radii): the same obstacles.
    """
    from visualization_msgs.msg import MarkerArray
    from avo_ismc.ros.wire import conversions
    names, pos, vel = _states()
    radii = np.array([0.25, 0.5, 0.75])
    t = 1_000_000_000
    source = obstacle_source(kind)
    assert source.kind == kind and isinstance(source, SOURCE_OF_TOPIC[source.key])
    messages = {
        'obstacle_cloud': [conversions.obstacle_cloud_cdr(t, [7, 8, 9], pos, vel, radii)],
        'obstacle_states': [conversions.obstacle_states(t, names, pos, vel)],
        'obstacle_odom': [conversions.odometry_cdr(t, p, v, child_frame_id=name)
                          for name, p, v in zip(names, pos, vel)],
        'obstacle_markers': [MarkerArray(markers=[
            conversions.sphere_marker(t, name, i, p, r)
            for i, (name, p, r) in enumerate(zip(names, pos, radii))])]}
    done = []
    limits = SourceLimits(max_obstacles=3)
    for given in source.inputs:             # the states before the markers, as may happen
        for message in messages[given.key]:
            sets, rejected = source.take(given.key, given.check(message, 'world', limits))
            assert list(rejected) == []
            done += sets
    assert [s.t_ns for s in done] == [t]
    np.testing.assert_array_equal(done[0].position, pos)
    np.testing.assert_array_equal(done[0].velocity, vel)
    np.testing.assert_array_equal(done[0].radius, radii)
    # the limits are the source's checks': one obstacle too many is refused
    first = source.inputs[0]
    if first.key != 'obstacle_odom':
        with pytest.raises(Rejected, match='obstacles'):
            first.check(messages[first.key][0], 'world', SourceLimits(max_obstacles=2))
