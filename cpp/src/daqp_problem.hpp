// DAQP plumbing shared by the QP backend (qp_daqp.cpp) and the exact MIQP (exact_miqp.cpp): the
// problem struct over caller-owned arrays, and the release of a workspace made by
// allocate_daqp_settings + setup_daqp_main. Internal to the library.
#pragma once

#include <cstdlib>

extern "C" {
#include "api.h"
#include "auxiliary.h"
#include "utils.h"
}

namespace modemap {

// n variables, m constraints of which the first ms are simple bounds on the first ms variables;
// A (row-major, m - ms rows; nullptr when there are none) the general ones; no hierarchy.
inline DAQPProblem MakeDaqpProblem(int n, int m, int ms, c_float* H, c_float* f, c_float* A,
                                   c_float* bupper, c_float* blower, int* sense) {
  DAQPProblem qp{};
  qp.n = n;
  qp.m = m;
  qp.ms = ms;
  qp.H = H;
  qp.f = f;
  qp.A = A;
  qp.bupper = bupper;
  qp.blower = blower;
  qp.sense = sense;
  qp.break_points = nullptr;
  qp.nh = 0;
  qp.problem_type = 0;
  return qp;
}

// Frees a workspace that was calloc'ed, given settings and set up.
inline void FreeDaqpWorkspace(DAQPWorkspace* work) {
  free_daqp_workspace(work);
  free_daqp_ldp(work);
  std::free(work);
}

}  // namespace modemap
