"""
Pure-numpy core of avo_ismc: no ROS import anywhere below this package.

* :mod:`.params`: frozen parameter dataclasses (units in the names).
* :mod:`.dynamics`: plant, disturbance, velocity filter, integral sliding mode and baseline laws.
* :mod:`.guidance`: the conservative 3-D AVO test and the minimisers of eq. (12).
* :mod:`.scenario`: scenarios (one vehicle or a fleet) and their YAML files.
* :mod:`.generators`: the seeded scenarios: the paper's corridor, antipodal swaps, crossings.
* :mod:`.simulation`: the in-process closed loop; one vehicle is a fleet of one.
* :mod:`.metrics`: run metrics and summaries, vectorised over the vehicles.
"""
