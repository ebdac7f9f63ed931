"""
Bags: rosbag2 MCAP recording and recovery, the reader, and why a run touched an obstacle.

No rclpy. :mod:`.recording` writes (and recovers) a bag, :mod:`.reader` reads a run back into
a :class:`~avo_ismc.core.simulation.RunResult`, :mod:`.contacts` explains each contact.
"""
