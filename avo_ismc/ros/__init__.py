"""
The ROS 2 side of avo_ismc, by role; dependencies run one way, down this list.

* :mod:`.wire`: the interface as it is on the wire: the topic table, QoS, message conversions
  and the CDR fast paths, message validation, and the nodes' parameter groups.
* :mod:`.inputs` (no rclpy): what the nodes make of their inputs: stamp joins, the newest
  obstacle snapshot, the peers, and deadlines.
* :mod:`.nodes`: the nodes (guidance, controller, plant, obstacles, lockstep stepper) and the
  vehicle process that runs three of them in one executor.
* :mod:`.orchestration`: the ``orchestrator``: a run's layout, its processes, the recorder
  and the summary.
"""
