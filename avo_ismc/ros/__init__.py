"""ROS 2 glue: thin nodes over :mod:`avo_ismc.core`, the recorder and the orchestrator."""
