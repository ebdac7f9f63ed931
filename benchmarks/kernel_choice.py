"""
The choice of the compiled kernel's tool: numba against C++ (pybind11), side by side.

Usage (from the repository, in the workspace environment; needs g++ and ``pybind11``)::

    bash scripts/env.sh python benchmarks/kernel_choice.py [--quick]

The decision's inner loop, the membership of candidates in the union of the hulls
(:func:`avo_ismc.core.avo.kernel.inside_any`, the loop that every stage of the search calls), is
written a second time in C++ with the same hull rows, the same arithmetic and the same early
exits, and built here with ``g++ -O3`` as a pybind11 extension. Both run on the hulls of the
states of the paper's run (:func:`avo_ismc.core.avo.kernel.build_cones`) against 600 uniform
samples of V each, and on the 38 candidates of one refinement round (the common call).

Printed, for each tool: the time per candidate test over many candidates (the arithmetic), the
time of a call with 38 candidates (arithmetic and the crossing from Python), the first call's
warm-up (numba compiles or loads its cache; g++ builds the extension), the installed size, and
whether the two give the same answers. The last line is one JSON object.
"""

import argparse
import json
import os
import subprocess
import sys
import sysconfig
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, '..'))
sys.path.insert(0, HERE)

from avo_ismc.core.avo import kernel  # noqa: E402

CPP = r'''
#include <cmath>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
namespace py = pybind11;
// the columns of avo_ismc.core.avo.kernel's hull rows
enum { R0 = 3, R1 = 7, AX = 8, LEN = 11, SIN = 12, COS = 13, LAT = 15,
       Y_OFF = 16, C0_SQ = 17, R0_SQ = 18, R1_SQ = 19, L_SQ = 20, OUT_SQ = 21, NCOL = 22 };

static bool inside(const double *c, double vx, double vy, double vz) {
  double q2 = (vx * vx + vy * vy + vz * vz) - 2.0 * (vx * c[0] + vy * c[1] + vz * c[2])
              + c[C0_SQ];
  if (q2 >= c[OUT_SQ]) return false;
  if (q2 < c[R0_SQ]) return true;
  double y = (vx * c[AX] + vy * c[AX + 1] + vz * c[AX + 2]) - c[Y_OFF];
  if (q2 - 2.0 * c[LEN] * y + c[L_SQ] < c[R1_SQ]) return true;
  double x = std::sqrt(std::fmax(q2 - y * y, 0.0));
  double w = y * c[COS] - x * c[SIN];
  return w >= 0.0 && w <= c[LAT] && y * c[SIN] + x * c[COS] < c[R0];
}

py::array_t<bool> inside_any(py::array_t<double, py::array::c_style> cones,
                             py::array_t<long, py::array::c_style> near,
                             py::array_t<double, py::array::c_style> v) {
  auto c = cones.unchecked<2>();
  auto k = near.unchecked<1>();
  auto p = v.unchecked<2>();
  py::array_t<bool> out(p.shape(0));
  auto o = out.mutable_unchecked<1>();
  for (py::ssize_t n = 0; n < p.shape(0); ++n) {
    bool hit = false;
    for (py::ssize_t j = 0; j < k.shape(0) && !hit; ++j)
      hit = inside(c.data(k(j), 0), p(n, 0), p(n, 1), p(n, 2));
    o(n) = hit;
  }
  return out;
}

PYBIND11_MODULE(hulls_cpp, m) { m.def("inside_any", &inside_any); }
'''


def build_cpp(directory):
    """Build the extension with g++ -O3; return (module, seconds)."""
    import importlib.util
    import pybind11
    source = os.path.join(directory, 'hulls_cpp.cpp')
    with open(source, 'w') as f:
        f.write(CPP)
    target = os.path.join(directory, 'hulls_cpp' + sysconfig.get_config_var('EXT_SUFFIX'))
    start = time.perf_counter()
    subprocess.run(['g++', '-O3', '-shared', '-fPIC', '-std=c++17', '-I',
                    pybind11.get_include(), '-I', sysconfig.get_paths()['include'], source,
                    '-o', target], check=True)
    seconds = time.perf_counter() - start
    spec = importlib.util.spec_from_file_location('hulls_cpp', target)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, seconds


def numba_warm_up():
    """Seconds for a fresh process to import the kernel (cache) and to compile it (none)."""
    code = 'import avo_ismc.core.avo.kernel as k; assert k.load() is None'
    env = dict(os.environ, PYTHONPATH=os.path.join(HERE, '..'))
    start = time.perf_counter()
    subprocess.run([sys.executable, '-c', code], check=True, env=env)
    cached = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as cache:
        start = time.perf_counter()
        subprocess.run([sys.executable, '-c', code], check=True,
                       env=dict(env, NUMBA_CACHE_DIR=cache))
        fresh = time.perf_counter() - start
    return cached, fresh


def hull_sets(n_states):
    """Return the hull rows at states of the paper's run, and candidates there."""
    import guidance as bench
    from avo_ismc.core.avo.search import uniform_ball
    from avo_ismc.core.guidance import AvoGuidance, preferred_velocity
    scenario = bench.scaled_scenario(45)
    p = scenario.params
    states = bench.collect_states(scenario, n_states, 18.0)
    g = AvoGuidance(p.guidance, p.vehicle.radius_m)
    table = kernel.segment_table(g.avo_test)
    rng = np.random.default_rng(5)
    out = []
    for st in states:
        v_pref = preferred_velocity(st.r, st.target, 1.5, p.guidance.slowdown_radius_m)
        cones = kernel.start(st.r, st.target, 1.5, p.guidance.slowdown_radius_m, st.v_ref0,
                             st.obs_pos, st.obs_vel, st.obs_radius, p.vehicle.radius_m,
                             p.guidance.safety_margin_m, np.zeros(3), False,
                             g.avo_test.tau_s, g.avo_test.c_max, table, kernel.NO_ROWS,
                             False, np.zeros((0, 1, 3)), np.zeros((0, 1)))[-1]
        if len(cones):
            out.append((cones, uniform_ball(rng, 600, 1.5), uniform_ball(rng, 38, 0.3, v_pref)))
    return out


def per_test_ns(function, sets, which, repeats):
    """Median over sets of the time per candidate [ns], and the answers."""
    times, answers = [], []
    for cones, many, few in sets:
        cands = many if which == 'many' else few
        near = np.arange(len(cones))
        best = np.inf
        for _ in range(repeats):
            start = time.perf_counter()
            got = function(cones, near, cands)
            best = min(best, time.perf_counter() - start)
        times.append(best / len(cands) * 1e9)
        answers.append(np.asarray(got, dtype=bool))
    return float(np.median(times)), answers


def site_size_mib(*names):
    """Installed size of packages of the environment [MiB]."""
    import importlib.util
    total = 0
    for name in names:
        root = os.path.dirname(importlib.util.find_spec(name).origin)
        for folder, _, files in os.walk(root):
            total += sum(os.path.getsize(os.path.join(folder, f)) for f in files)
    return total / 2 ** 20


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='few states and repeats')
    args = parser.parse_args(argv)
    sets = hull_sets(10 if args.quick else 60)
    repeats = 3 if args.quick else 20
    with tempfile.TemporaryDirectory(prefix='avo_ismc_cpp_') as directory:
        cpp, build_s = build_cpp(directory)
        figures = {'states': len(sets), 'cpp_build_s': round(build_s, 2)}
        same = True
        for which in ('many', 'few'):
            nb, nb_answers = per_test_ns(kernel.inside_any, sets, which, repeats)
            cc, cc_answers = per_test_ns(cpp.inside_any, sets, which, repeats)
            same &= all(np.array_equal(a, b) for a, b in zip(nb_answers, cc_answers))
            figures[f'numba_ns_per_candidate_{which}'] = round(nb, 1)
            figures[f'cpp_ns_per_candidate_{which}'] = round(cc, 1)
            print(f'{which} candidates per call ({600 if which == "many" else 38}): numba '
                  f'{nb:.1f} ns per candidate, C++ (pybind11) {cc:.1f} ns; numba / C++ '
                  f'{nb / cc:.2f}', flush=True)
    cached, fresh = numba_warm_up()
    figures.update(same_answers=bool(same), numba_import_cached_s=round(cached, 2),
                   numba_compile_fresh_s=round(fresh, 2),
                   numba_install_mib=round(site_size_mib('numba', 'llvmlite'), 1),
                   pybind11_install_mib=round(site_size_mib('pybind11'), 1))
    print(f'the same answers: {same}; warm-up: numba {cached:.1f} s with its cache, '
          f'{fresh:.1f} s compiling every kernel afresh, C++ build {build_s:.1f} s (g++ at '
          f'install time); installed: numba + llvmlite {figures["numba_install_mib"]:.0f} MiB, '
          f'pybind11 {figures["pybind11_install_mib"]:.1f} MiB plus a compiler', flush=True)
    print(json.dumps(figures))
    return figures


if __name__ == '__main__':
    main()
