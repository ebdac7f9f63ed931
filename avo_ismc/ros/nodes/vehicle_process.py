"""
``vehicle_process``: one vehicle's three nodes in one process, as ROS 2 composition does.

``python -m avo_ismc.ros.nodes.vehicle_process <id> --ros-args --params-file <file>`` runs that
vehicle's ``plant_simulator``, ``velocity_controller`` and ``guidance`` in namespace ``/<id>``
with one executor. They stay three nodes in the graph, with the topics, parameters and
behaviour they have in processes of their own; only the process (and its executor and DDS
participant) is shared. The orchestrator's ``--processes vehicle`` starts one per vehicle.

``vehicle_process <id> <id> ...`` runs several vehicles so, each under its namespace, in one
executor: for lockstep simulation, where one participant for several vehicles takes a sixth to
a quarter less CPU than a process each (``--processes packed``, one per core). A vehicle that
flies in real time wants a process of its own: in one executor, one vehicle's decision delays
the others' control.

``--with NODE`` (``lockstep_stepper``, ``obstacle_publisher``; repeatable) adds one of the
run's shared nodes to the process, in the namespace the arguments give: the packed layout hosts
the stepper in its first process and the obstacle publisher in its last, so that their
messages to and from the vehicles of that process do not cross processes.
"""

import sys

from avo_ismc.core.scenario import VEHICLE_ID_PATTERN
from avo_ismc.ros.nodes.common import run_nodes
from avo_ismc.ros.nodes.guidance_node import GuidanceNode
from avo_ismc.ros.nodes.lockstep_stepper_node import LockstepStepperNode
from avo_ismc.ros.nodes.obstacle_publisher_node import ObstaclePublisherNode
from avo_ismc.ros.nodes.plant_simulator_node import PlantSimulatorNode
from avo_ismc.ros.nodes.velocity_controller_node import VelocityControllerNode

#: the vehicle's nodes, in the order they are created. The controller before the guidance: both
#: act on each odometry, and the executor runs their callbacks in this order, so the wrench does
#: not wait for a decision (docs/benchmarks.md, "A fleet in real time").
FACTORIES = (PlantSimulatorNode, VelocityControllerNode, GuidanceNode)
#: the shared nodes that ``--with`` may add
SHARED = {f.NODE_NAME: f for f in (LockstepStepperNode, ObstaclePublisherNode)}
USAGE = ('usage: vehicle_process <vehicle id> [<vehicle id> ...] [--with {' + ','.join(SHARED)
         + '} ...] [--ros-args ...] (each id once: letters, digits and _, not starting with a '
         'digit)')


def main(argv=None):
    """Entry point: ``vehicle_process <id> [<id> ...] [--with NODE ...] [--ros-args ...]``."""
    argv = list(sys.argv if argv is None else argv)
    ids, shared = [], []
    while len(argv) > 1 and not argv[1].startswith('-'):
        ids.append(argv.pop(1))
    while len(argv) > 2 and argv[1] == '--with':
        shared.append(argv.pop(2))
        argv.pop(1)
    if (not ids or not all(VEHICLE_ID_PATTERN.fullmatch(v) for v in ids)
            or len(set(ids)) < len(ids) or not set(shared) <= set(SHARED)
            or len(set(shared)) < len(shared) or argv[1:2] not in ([], ['--ros-args'])):
        print(USAGE, file=sys.stderr)
        return 2
    return run_nodes(FACTORIES, argv, namespaces=[f'/{v}' for v in ids],
                     name=' '.join(f'/{v}' for v in ids),
                     shared=[SHARED[s] for s in shared])


if __name__ == '__main__':
    raise SystemExit(main())
