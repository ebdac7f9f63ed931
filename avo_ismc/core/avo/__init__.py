"""
The acceleration-velocity obstacle (AVO) of Section 3.2, in its parts.

* :mod:`.hulls`: the velocity-space hulls of the test (``ConeSet``), and sums in order;
* :mod:`.conservative`: the conservative test of the AVO (``ConservativeAvoTest``): segments,
  their inflation, pruning, and the clearance of the fallback;
* :mod:`.search`: the minimisers of (12), their samplers, and the least-penetration fallback;
* :mod:`.kernel`: the decision's stages in compiled code (numba), bit for bit with numpy;
* :mod:`.compiled`: the same decision through the compiled kernel;
* :mod:`.exact`: the exact AVO by dense rollouts and the brute-force optimum, for the tests and
  benchmarks.

:class:`avo_ismc.core.guidance.AvoGuidance` puts them together. This package imports nothing
at its top, so that each module imports only what it uses.
"""
