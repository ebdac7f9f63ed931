"""
``vehicle_process``: one vehicle's three nodes in one process, as ROS 2 composition does.

``python -m avo_ismc.ros.nodes.vehicle_process <id> --ros-args --params-file <file>`` runs that
vehicle's ``plant_simulator``, ``velocity_controller`` and ``guidance`` in namespace ``/<id>``
with one executor. They stay three nodes in the graph, with the topics, parameters and
behaviour they have in processes of their own; only the process (and its executor and DDS
participant) is shared. The orchestrator's ``--processes vehicle`` starts one per vehicle.
"""

import sys

from avo_ismc.core.scenario import VEHICLE_ID_PATTERN
from avo_ismc.ros.nodes.common import run_nodes
from avo_ismc.ros.nodes.guidance_node import GuidanceNode
from avo_ismc.ros.nodes.plant_simulator_node import PlantSimulatorNode
from avo_ismc.ros.nodes.velocity_controller_node import VelocityControllerNode

#: the vehicle's nodes, in the order they are created. The controller before the guidance: both
#: act on each odometry, and the executor runs their callbacks in this order, so the wrench does
#: not wait for a decision (the median latency from the odometry's stamp to the wrench of a
#: realtime fleet at 50 Hz fell from 4-6 ms to under 2 ms).
FACTORIES = (PlantSimulatorNode, VelocityControllerNode, GuidanceNode)


def main(argv=None):
    """Entry point: ``vehicle_process <id> [--ros-args ...]``."""
    argv = list(sys.argv if argv is None else argv)
    if len(argv) < 2 or not VEHICLE_ID_PATTERN.fullmatch(argv[1]):
        print('usage: vehicle_process <vehicle id> [--ros-args ...] (the id: letters, digits '
              'and _, not starting with a digit)', file=sys.stderr)
        return 2
    vehicle_id = argv.pop(1)
    return run_nodes(FACTORIES, argv, namespace=f'/{vehicle_id}', name=f'/{vehicle_id}')


if __name__ == '__main__':
    raise SystemExit(main())
