// RVO2-3D's own large scene (the layout of its examples/Sphere.cc): agents on rings of a sphere of
// radius 100 m, 2.5 m apart along each ring, each flying to its antipode; max speed 2 m/s, neighbour
// distance 15 m, at most 10 neighbours, time horizon 10 s; preferred velocity of unit length towards
// the goal (shorter within 1 m). Done when every agent is within 2 radii of its goal.
// usage: sphere [RADIUS_M] [DT_S] [LAYOUT] [PREF_SPEED]: 1.5 m and 0.125 s are Sphere.cc's. LAYOUT "sphere_cc"
// (the default) places each ring's agents at Sphere.cc's angle step, which leaves the last of ring 24
// within 0.29 m of its first; "even" spreads the same number of agents evenly around each ring, as
// avo_ismc.core.generators.sphere_rings does. Prints the agents, the time until all arrive, the steps,
// us per step (doStep only), the minimum pairwise clearance (distance - 2 radii, every step) and the
// steps with an overlap. PREF_SPEED: the preferred speed, 1 m/s by default (Sphere.cc's unit
// vector), 2 m/s to prefer the speed bound as avo_ismc's v^p does.
// (../shared/anchors/rvo3d_sphere.cc with the LAYOUT argument; benchmarks/anchors.py builds it.)
#include <RVO.h>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>
int main(int argc, char** argv) {
  const float rad = argc > 1 ? atof(argv[1]) : 1.5f, dt = argc > 2 ? atof(argv[2]) : 0.125f;
  const bool even = argc > 3 && std::strcmp(argv[3], "even") == 0;
  const float pref = argc > 4 ? atof(argv[4]) : 1.0f;
  RVO::RVOSimulator sim; sim.setTimeStep(dt);
  sim.setAgentDefaults(15.0f, 10, 10.0f, rad, 2.0f);  // neighborDist, maxNeighbors, timeHorizon, radius, maxSpeed
  std::vector<RVO::Vector3> goals;
  const float two_pi = 6.283185307f;
  for (int ring = 0; ring < 5.0f * two_pi; ++ring) {   // polar angle ring / 10 rad
    float z = 100.0f * std::cos(ring / 10.0f), r = 100.0f * std::sin(ring / 10.0f);
    const int count = static_cast<int>(std::ceil(r / 2.5f));
    for (int k = 0; k < r / 2.5f; ++k) {
      float a = even ? k * two_pi / count : k * two_pi / (r / 2.5f);
      RVO::Vector3 p(r * std::cos(a), r * std::sin(a), z);
      sim.addAgent(p); goals.push_back(-p);
    }
  }
  const int n = sim.getNumAgents();
  long steps = 0, over = 0; double minc = 1e9, busy = 0;
  for (bool done = false; !done && steps < 1000000;) {
    done = true;
    for (int i = 0; i < n; ++i) {
      RVO::Vector3 g = goals[i] - sim.getAgentPosition(i);
      if (RVO::absSq(g) > 4.0f * rad * rad) done = false;
      sim.setAgentPrefVelocity(i, RVO::absSq(g) > pref * pref ? pref * RVO::normalize(g) : g);
    }
    if (done) break;
    auto t0 = std::chrono::steady_clock::now();
    sim.doStep(); ++steps;
    busy += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    bool any = false;                                     // every pair: O(n^2), outside the timing
    for (int i = 0; i < n; ++i) for (int j = i + 1; j < n; ++j) {
      double c = RVO::abs(sim.getAgentPosition(i) - sim.getAgentPosition(j)) - 2.0 * rad;
      if (c < minc) minc = c; if (c < 0) any = true; }
    over += any;
  }
  printf("{\"layout\": \"%s\", \"agents\": %d, \"pref_speed_mps\": %.2f, \"radius_m\": %.2f, \"dt_s\": %.3f, \"arrival_s\": %.3f, \"steps\": %ld, "
         "\"us_per_step\": %.1f, \"min_clearance_mm\": %.1f, \"overlap_steps\": %ld}\n",
         even ? "even" : "sphere_cc", n, pref, rad, dt, sim.getGlobalTime(), steps, 1e6 * busy / steps, minc * 1e3, over);
}
