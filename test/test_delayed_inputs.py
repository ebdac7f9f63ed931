"""
Realtime with late obstacle clouds: a relay holds ``obstacles/cloud`` back, the nodes fly.

The four nodes run in realtime in processes of their own; the obstacle publisher's cloud goes to
``obstacles/cloud_live``, and the test's relay (a foreign rclpy node) republishes each cloud on
``obstacles/cloud`` a chosen age later (100 ms), or in bursts. The one obstacle starts across the
vehicle's path inside the delay window (``test_delay_margin``'s scene). Within the documented
bound (a change of at most ``obstacle_velocity_change_mps``, inputs younger than
``input_timeout_s``) the vehicle passes without contact; beyond it (a delay over the timeout) the
guidance stops safely and says so, on ``guidance/status`` and as an ERROR on ``/diagnostics``.
"""

import collections
import os
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile
from sensor_msgs.msg import PointCloud2

from avo_ismc.core.scenario import save_scenario
from test_delay_margin import _switching_obstacle

#: realtime nodes judged on their inputs' ages: each test runs alone (conftest.py)
pytestmark = pytest.mark.realtime

NODE_PARAMS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                           'config', 'node_params.yaml')
TARGET = '[12.0, 0.0, 5.0]'
RHO = 1.0                                   # vehicle 0.5 m and obstacle 0.5 m


def _fly(nodes, observer, tmp_path, hold, release_every_s=0.0, seconds=14.0):
    """Run the nodes with the relay holding each cloud ``hold`` s; return what was seen."""
    scenario = _switching_obstacle(3.75)
    path = tmp_path / 'switch.yaml'
    save_scenario(scenario, str(path))
    realtime = ('--params-file', NODE_PARAMS, '-p', 'mode:=realtime', '-p',
                'use_sim_time:=false')
    obs = observer
    live = collections.deque()
    cloud = obs.node.create_publisher(PointCloud2, '/obstacles/cloud', QoSProfile(depth=50))
    obs.node.create_subscription(PointCloud2, '/obstacles/cloud_live',
                                 lambda m: live.append((time.monotonic(), m)),
                                 qos_profile_sensor_data)
    last_release = [time.monotonic()]

    def relay():
        now = time.monotonic()
        if release_every_s and now - last_release[0] < release_every_s:
            return              # a burst: everything held goes out at once, then nothing
        last_release[0] = now
        while live and now - live[0][0] >= hold:
            cloud.publish(live.popleft()[1])
    obs.every(0.002, relay)
    odom, status, diagnostics = [], [], []
    obs.node.create_subscription(Odometry, '/odom', odom.append, qos_profile_sensor_data)
    obs.node.create_subscription(DiagnosticArray, '/guidance/status',
                                 lambda m: status.append(m.status[0]), QoSProfile(depth=100))
    obs.node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diagnostics.extend(
        s for s in m.status if s.name == 'guidance: inputs'), QoSProfile(depth=100))
    plant_status = []
    # latched, as a /tf_static listener takes it: the start may come before the match
    obs.node.create_subscription(DiagnosticArray, '/plant/status', plant_status.append,
                                 QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    nodes.start('obstacles', 'obstacle_publisher_node', *realtime, '-p',
                f'scenario_file:={path}', '-p', 'start_with_plant:=true', '-r',
                'obstacles/cloud:=obstacles/cloud_live')
    nodes.start('guidance', 'guidance_node', *realtime, '-p', f'target_position_m:={TARGET}')
    nodes.start('controller', 'velocity_controller_node', *realtime)
    obs.wait_for(lambda: obs.node.count_subscribers('/obstacles/cloud') > 0
                 and obs.node.count_publishers('/obstacles/cloud_live') > 0
                 and obs.node.count_publishers('/wrench') > 0, 60, 'the three nodes')
    nodes.start('plant', 'plant_simulator_node', *realtime, '-p',
                f'target_position_m:={TARGET}', '-p', 't_final_s:=1000.0')
    obs.wait_for(lambda: plant_status, 60, 'the plant to start')
    end = time.monotonic() + seconds
    obs.wait_for(lambda: time.monotonic() > end or (
        odom and odom[-1].pose.pose.position.x > 9.0), seconds + 5, 'the flight')
    t0 = plant_status[0].header.stamp.sec * 10**9 + plant_status[0].header.stamp.nanosec
    field = scenario.obstacle_field()
    clearance = []
    for m in odom:
        t_ns = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        p, _ = field.state((t_ns - t0) * 1e-9)
        r = np.array([m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z])
        clearance.append(float(np.linalg.norm(p[0] - r)) - RHO)
    return np.array(clearance), odom, status, diagnostics


@pytest.mark.slow
# 20 ms: test_delay_margin's rollouts (in process); here the longest delay, and bursts
@pytest.mark.parametrize('hold,burst', [(0.1, 0.0), (0.05, 0.1)],
                         ids=['100ms', 'bursts of 100ms'])
def test_late_clouds_within_the_bound_give_no_contact(nodes, observer, tmp_path, hold, burst):
    clearance, odom, status, _ = _fly(nodes, observer, tmp_path, hold, burst)
    assert odom[-1].pose.pose.position.x > 9.0, 'the vehicle did not get past the obstacle'
    assert clearance.min() > 0.0, f'contact: min clearance {clearance.min():.4f} m'
    ages = [float({kv.key: kv.value for kv in s.values}['obstacles_age_ms']) for s in status
            if s.message == 'admissible']
    assert np.median(ages) >= 1e3 * hold          # the clouds were late, as the relay held them
    margins = [float({kv.key: kv.value for kv in s.values}['obstacle_change_margin_mm'])
               for s in status if s.message == 'admissible']
    assert np.median(margins) >= 2.0 * 1e3 * hold  # and the margin grew with their age


@pytest.mark.slow
def test_a_delay_beyond_the_timeout_is_a_reported_safe_stop(nodes, observer, tmp_path):
    clearance, odom, status, diagnostics = _fly(nodes, observer, tmp_path, 0.7, seconds=5.0)
    stops = [s for s in status if s.message.startswith('safe stop: stale obstacles')]
    assert len(stops) > 0.5 * len(status), 'the guidance did not say why it stopped'
    assert any(s.level == DiagnosticStatus.ERROR and 'stale inputs' in s.message
               for s in diagnostics), 'no ERROR on /diagnostics'
    assert clearance.min() > 0.0
