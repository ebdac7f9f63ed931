"""
Pure-numpy core of avo_ismc: no ROS import anywhere below this package.

* :mod:`.params`: frozen parameter dataclasses (units in the names).
* :mod:`.dynamics`: plant, disturbance, velocity filter, integral sliding mode and baseline laws.
* :mod:`.guidance`: the conservative 3-D AVO test and the minimisers of eq. (12).
* :mod:`.scenario`: the seeded obstacle generator and scenario YAML files.
* :mod:`.simulation`: the in-process reference closed loop.
* :mod:`.metrics`: run summaries.
"""
