"""
Layer 2: the parameter schema and the interface table as the nodes see them (rclpy in process).

Every ROS parameter comes from one field spec: its descriptor, its range, the parameters file
the orchestrator writes, and the checks of run-time updates.
"""

import dataclasses

import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

from avo_ismc.core.params import schema
from avo_ismc.core.scenario import load_scenario
from avo_ismc.ros.nodes.parameters import ConfigError, ParameterSet
from avo_ismc.ros.orchestration.run_config import node_parameters, RunConfig
from avo_ismc.ros.wire import interface
from avo_ismc.ros.wire.node_config import NODES, SCHEMAS, STEPPER
from ros_helpers import IsolatedDomain


@pytest.fixture(scope='module')
def context():
    domain = IsolatedDomain()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain.domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)
    domain.release()


def _node(context, name, **overrides):
    params = [Parameter(k, value=v) for k, v in overrides.items()]
    return Node(name, context=context, parameter_overrides=params)


@pytest.mark.parametrize('name', NODES)
def test_every_parameter_is_declared_from_its_spec(context, name):
    """
    What a client meets: each parameter's default and description, and a node that refuses
    what its spec forbids. First by the descriptors alone, as rclpy applies them (read-only,
    the float and integer ranges), then with the node's own validation of updates (the
    choices, and the ranges again).
    """
    node = _node(context, name)
    try:
        declared = ParameterSet(node, name)
        entries = [(ros_name, kind, default, spec,
                    spec.read_only if group.read_only is None else group.read_only)
                   for group in SCHEMAS[name]
                   for ros_name, _field, kind, default, spec in group.entries()]

        def refuses(ros_name, bad):
            value = node.get_parameter(ros_name).value
            result = node.set_parameters([Parameter(ros_name, value=bad)])[0]
            return not result.successful and node.get_parameter(ros_name).value == value

        for ros_name, kind, default, spec, read_only in entries:
            value = node.get_parameter(ros_name).value
            assert (list(value) if kind == 'vector3' else value) == (
                list(default) if kind == 'vector3' else default), ros_name
            assert node.describe_parameter(ros_name).description, ros_name
            same = node.set_parameters([Parameter(ros_name, value=value)])[0]
            assert same.successful is not read_only, (ros_name, same.reason)
            if read_only:
                continue
            if kind == 'float' and spec.high is not None:
                assert refuses(ros_name, float(spec.high) + abs(float(spec.high)) + 1.0), ros_name
            if kind == 'int' and spec.low is not None:
                assert refuses(ros_name, int(spec.low) - 1), ros_name
        declared.on_update()            # run-time updates are validated, as every node does
        for ros_name, kind, _default, spec, read_only in entries:
            if spec.choices and not read_only:
                assert refuses(ros_name, 'not_one_of_the_choices'), ros_name
        # what the node declares is exactly the schema's names, besides rclpy's own
        schema = {ros_name for group in SCHEMAS[name] for ros_name, *_ in group.entries()}
        on_node = set(node.get_parameters_by_prefix('')) - {'use_sim_time',
                                                            'start_type_description_service'}
        assert set(declared.names()) == schema
        assert {n for n in on_node if not n.startswith('qos_overrides.')} == schema
    finally:
        node.destroy_node()


def test_the_orchestrators_parameters_are_exactly_what_each_node_declares(context):
    config = RunConfig(method='avo', scenario=load_scenario())
    parameters = node_parameters(config, '/some/scenario.yaml')
    # one vehicle in the root namespace, the obstacle publisher and the lockstep stepper
    assert set(parameters) == {'/' + name for name in NODES + (STEPPER,)}
    for name in NODES + (STEPPER,):
        values = parameters['/' + name]
        assert values.pop('use_sim_time') is True
        node = _node(context, name, **values)
        try:
            declared = ParameterSet(node, name)
            assert set(values) == set(declared.names()), name
            declared.reject_unknown()
            for key, value in values.items():
                assert node.get_parameter(key).value == value, (name, key)
        finally:
            node.destroy_node()
    assert parameters['/velocity_controller']['method'] == 'avo'


def test_a_whole_group_is_its_dataclass_with_its_cross_field_rules(context):
    node = _node(context, 'guidance', chord_step_s=0.5)
    try:
        with pytest.raises(ConfigError, match='chord_step_s must be <= guidance.delta_s'):
            ParameterSet(node, 'guidance')
    finally:
        node.destroy_node()


@pytest.mark.parametrize('name, key, value, needle', [
    ('plant_simulator', 'mass_kg', -1.0, 'mass_kg'),
    ('plant_simulator', 'mass_kg', 0.0, "'mass_kg' must be a finite number in (0"),
    ('guidance', 'minimizer', 'best', "'minimizer' must be one of"),
    ('velocity_controller', 'k_gain_n', [1.0, 0.0, 1.0], 'each in (0'),
    ('velocity_controller', 'd_max_n', [1.0, 1.0], 'got 2 elements'),
])
def test_invalid_values_name_the_parameter_and_the_range(context, name, key, value, needle):
    node = _node(context, name, **{key: value})
    try:
        with pytest.raises(ConfigError) as err:
            ParameterSet(node, name)
        assert needle in str(err.value) and key in str(err.value)
    finally:
        node.destroy_node()


def test_an_unknown_or_renamed_parameter_is_refused_with_a_hint(context):
    node = _node(context, 'velocity_controller', law='proportional')
    try:
        declared = ParameterSet(node, 'velocity_controller')
        with pytest.raises(ConfigError, match=r"'law' is now 'method'"):
            declared.reject_unknown()
    finally:
        node.destroy_node()


def test_run_time_updates_go_through_the_same_checks(context):
    node = _node(context, 'guidance')
    applied = []
    try:
        declared = ParameterSet(node, 'guidance')
        declared.on_update(lambda values, changed: applied.append((values, changed)))
        bad = node.set_parameters([Parameter('v_max_mps', value=-1.0)])[0]
        assert not bad.successful and 'v_max_mps' in bad.reason and applied == []
        combo = node.set_parameters([Parameter('chord_step_s', value=0.5)])[0]
        assert not combo.successful and 'chord_step_s' in combo.reason
        good = node.set_parameters([Parameter('v_max_mps', value=1.2)])[0]
        assert good.successful
        values, changed = applied[-1]
        assert changed == {'v_max_mps'} and values.guidance.v_max_mps == 1.2
        assert declared.values.guidance.v_max_mps == 1.2
        assert values.guidance.tau_s == 15.0                  # the rest unchanged
        ro = node.set_parameters([Parameter('delta_s', value=0.3)])[0]
        assert not ro.successful and 'read-only' in ro.reason.lower()
    finally:
        node.destroy_node()


def test_every_field_of_the_core_sets_has_a_spec():
    from avo_ismc.core import params
    for cls in (params.VehicleParams, params.DisturbanceParams, params.ControllerParams,
                params.GuidanceParams, params.SimulationParams, params.TaskParams):
        assert [f.name for f in dataclasses.fields(cls)] == [n for n, *_ in schema(cls)]


def test_the_recorders_progress_moves_once_a_step_is_whole_whatever_the_order():
    """
    StepProgress (the recorder's lockstep window) advances to step k only once every message of
    steps 0..k is in: messages of later steps that come first are counted and wait, and one
    message completing several steps at once moves it over all of them.
    """
    from avo_ismc.ros.orchestration.recorder import StepProgress
    periods = {'obstacle_odom': 0.1, 'obstacle_markers': 0.1, 'vehicle_markers': 0.05,
               'obstacle_states': 0.0}
    progress = StepProgress(0.01, periods, 3, n_vehicles=2)
    dt = 10_000_000
    need = [progress.expected(k * dt) for k in range(4)]
    assert all(n > 0 for n in need)
    moves = []
    # step 1 and 2 complete before step 0 does; step 3 one message short
    for k in (1, 2):
        moves += [progress.record(k * dt) for _ in range(need[k])]
    moves += [progress.record(3 * dt) for _ in range(need[3] - 1)]
    assert set(moves) == {None} and progress.progress_ns == -dt
    moves = [progress.record(0) for _ in range(need[0])]
    assert moves[:-1] == [None] * (need[0] - 1) and moves[-1] == 2 * dt
    assert progress.record(3 * dt) == 3 * dt and progress.progress_ns == 3 * dt


def test_expected_messages_per_stamp_follow_the_rates_of_the_table():
    periods = {'obstacle_odom': 0.1, 'obstacle_markers': 0.1, 'vehicle_markers': 0.05,
               'obstacle_states': 0.0}
    step_topics = [t for t in interface.recorded_topics() if t.rate == 'step']
    n = len(step_topics)
    # at step 0 everything, each obstacle's odometry included
    assert interface.expected_messages(0, 0.01, periods, 45) == n + 1 + 1 + 45
    # then obstacle i's odometry at i P / 45 past each multiple of P = 0.1 s: 4 or 5 a step,
    # every obstacle once a period; the markers every 0.1 and 0.05 s
    odometry = []
    for k in range(1, 21):
        t = k * 10_000_000
        markers = (t % 100_000_000 == 0) + (t % 50_000_000 == 0)
        odometry.append(interface.expected_messages(t, 0.01, periods, 45) - n - markers)
        due = [i for i in range(45) if (t - 100_000_000 * i // 45) % 100_000_000 < 10_000_000]
        assert odometry[-1] == len(due), t
    assert sum(odometry[:10]) == sum(odometry[10:]) == 45
    assert set(odometry) == {4, 5}
    # the final state: without the obstacles' lookahead only the odometry and the peer state;
    # with it everything but the disturbance and /clock (no step follows); per vehicle
    assert interface.expected_messages(20_000_000, 0.01, periods, 45, final=True) == 2
    assert interface.expected_messages(20_000_000, 0.01, periods, 45, final=True,
                                       n_vehicles=3) == 6
    assert interface.expected_messages(20_000_000, 0.01, periods, 45, final=True,
                                       lookahead_steps=1) == n - 2 + odometry[1]
    vehicle_steps = [t for t in step_topics if interface.is_vehicle_topic(t)]
    assert interface.expected_messages(20_000_000, 0.01, periods, 45, final=True, n_vehicles=3,
                                       lookahead_steps=1) == (
        n - 2 + 2 * (len(vehicle_steps) - 1) + odometry[1])
    nodes = {'obstacle_publisher': {'odometry_period_s': 1.0, 'markers_period_s': 0.5,
                                    'states_period_s': 0.0, 'odometry_max_rate_hz': 100.0},
             'guidance': {'markers_period_s': 0.2}}
    assert interface.topic_periods(nodes, 45) == {
        'obstacle_states': 0.0, 'obstacle_odom': 1.0, 'obstacle_markers': 0.5,
        'vehicle_markers': 0.2}
    # 1,000 obstacles at no more than 100 odometry messages a second: each one every 10 s
    assert interface.topic_periods(nodes, 1000)['obstacle_odom'] == pytest.approx(10.0)


def test_recorded_topic_names_map_to_the_table_with_or_without_a_namespace():
    from avo_ismc.bag.reader import topic_keys
    keys = topic_keys(['/odom', '/uav1/odom', '/uav1/obstacles/odom', '/clock',
                       '/obstacles/states', '/uav1/guidance/status', '/unrelated'])
    assert keys == {'/odom': 'odom', '/uav1/odom': 'odom', '/uav1/obstacles/odom': 'obstacle_odom',
                    '/clock': 'clock', '/obstacles/states': 'obstacle_states',
                    '/uav1/guidance/status': 'guidance_status'}


def test_each_node_has_typed_values_built_from_its_schema():
    """One frozen dataclass per node: a field per group, typed with its dataclass or part."""
    import dataclasses
    import pickle
    from avo_ismc.core.params import GuidanceParams
    from avo_ismc.ros.wire import node_config
    for name, groups in node_config.SCHEMAS.items():
        cls = node_config.values_class(name)
        assert [f.name for f in dataclasses.fields(cls)] == [g.key for g in groups]
        values = node_config.build_groups(name, {})
        for group in groups:
            part = getattr(values, group.key)
            if group.whole:
                assert isinstance(part, group.cls)
            else:
                assert [f.name for f in dataclasses.fields(part)] == list(group.only)
        with pytest.raises(dataclasses.FrozenInstanceError):
            values.node = None
    values = node_config.build_groups(node_config.GUIDANCE, {'v_max_mps': 1.2,
                                                             'vehicle_radius_m': 0.3})
    assert isinstance(values.guidance, GuidanceParams) and values.guidance.v_max_mps == 1.2
    assert type(values.vehicle).__name__ == 'GuidanceVehicle' and values.vehicle.radius_m == 0.3
    again = node_config.build_groups(node_config.GUIDANCE, {'tau_s': 12.0}, base=values)
    assert (again.guidance.tau_s, again.guidance.v_max_mps, again.vehicle.radius_m) == (
        12.0, 1.2, 0.3)
    assert pickle.loads(pickle.dumps(again)) == again       # a campaign's workers take them
