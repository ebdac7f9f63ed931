"""
The acceleration-velocity obstacle (AVO) of Section 3.2, in its parts.

* :mod:`.hulls`: the velocity-space hulls of the test (``ConeSet``), and sums in order;
* :mod:`.conservative`: the conservative test of the AVO (``ConservativeAvoTest``): segments,
  their inflation, pruning, and the clearance of the fallback;
* :mod:`.search`: the minimisers of (12), their samplers, and the least-penetration fallback;
* :mod:`.compiled`: the same decision through the compiled kernel (:mod:`avo_ismc.core.kernel`).

:class:`avo_ismc.core.guidance.AvoGuidance` puts them together. This package imports nothing
at its top, so that each module imports only what it uses.
"""
