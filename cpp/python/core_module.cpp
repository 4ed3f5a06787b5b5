// modemap.core: the C++ controller core for Python (the same code the real-time program runs).
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>

#include "modemap/condensing.hpp"
#include "modemap/controller.hpp"
#include "modemap/map_file.hpp"
#include "modemap/pwa_model.hpp"
#include "modemap/qp_solver.hpp"

namespace py = pybind11;
using namespace modemap;

namespace modemap {
void RegisterExactMiqp(py::module_& mod);  // cpp/python/exact_miqp_module.cpp
void RegisterHull(py::module_& mod);       // cpp/python/hull_module.cpp
}  // namespace modemap

namespace {

using MapPtr = std::shared_ptr<ModeSequenceMap>;
using DoubleArray = py::array_t<double, py::array::c_style | py::array::forcecast>;

// A state argument of the Controller API as a C-contiguous double array. Refuses a complex x
// (NumPy's cast to double would drop the imaginary part without a word) and, when `finite` is
// set, a NaN or Inf entry, and with n >= 0 anything but a 1-D array of n entries (candidates /
// ordered_candidates: "no candidate" would be a wrong answer; step: one rule for the library API,
// issue 25). As ValueError naming x (or `name`).
DoubleArray StateArgument(const py::object& x, const char* method, bool finite, int n,
                          const char* name = "x") {
  py::array a = py::module_::import("numpy").attr("asarray")(x);
  const std::string what = std::string("Controller.") + method + ": " + name;
  if (a.dtype().kind() == 'c')
    throw py::value_error(what + " is complex (dtype " + py::str(a.dtype()).cast<std::string>() +
                          "); a state is real (pass " + name +
                          ".real if the imaginary part is meant to be zero)");
  DoubleArray d = py::cast<DoubleArray>(a);
  if (n >= 0 && (d.ndim() != 1 || d.size() != n)) {
    std::string shape = "(";
    for (py::ssize_t i = 0; i < d.ndim(); ++i)
      shape += (i ? ", " : "") + std::to_string(d.shape(i));
    shape += d.ndim() == 1 ? ",)" : ")";
    throw py::value_error(what + " must be a 1-D state of n = " + std::to_string(n) +
                          " entries, got shape " + shape);
  }
  if (finite) {
    const double* v = d.data();
    for (py::ssize_t i = 0; i < d.size(); ++i)
      if (!std::isfinite(v[i]))
        throw py::value_error(
            what + " has a non-finite entry (" + name + "[" + std::to_string(i) + "] = " +
            (std::isnan(v[i]) ? "nan"
             : v[i] > 0       ? "inf"
                              : "-inf") +
            (std::string(name) == "x" ? "); a state must be finite" : "); it must be finite"));
  }
  return d;
}

Eigen::VectorXd ToVector(const DoubleArray& d) {
  return Eigen::Map<const Eigen::VectorXd>(d.data(), d.size());
}

py::object FallbackObject(Fallback f) {
  if (f == Fallback::kNone) return py::none();
  return py::str(FallbackName(f));
}

py::dict ResultDict(const StepResult& r) {
  py::dict d;
  py::list statuses;
  for (QpStatus s : r.qp_statuses) statuses.append(QpStatusMessage(s));
  d["utime"] = r.utime;
  d["u"] = Eigen::VectorXd(r.u);
  d["z"] =
      r.sequence.empty() ? py::object(py::none()) : py::object(py::tuple(py::cast(r.sequence)));
  d["cost"] = r.cost;
  d["n_candidates"] = r.candidates;
  d["candidates_complete"] = r.candidates_complete;
  d["qps_solved"] = r.qps_solved;
  d["qps_pruned"] = r.qps_pruned;
  d["qps_feasible"] = r.qps_feasible;
  d["chosen_index"] = r.chosen_index;
  d["shifted_chosen"] = r.shifted_chosen;
  d["state_refused"] = r.state_refused;
  d["uncovered"] = r.uncovered;
  d["theta_changed"] = r.theta_changed;
  d["fresh_start"] = r.fresh_start;
  d["fallback"] = FallbackObject(r.fallback);
  d["status"] = QpStatusMessage(r.status);
  d["total_time"] = r.total_time_s;
  d["membership_time"] = r.membership_time_s;
  d["report_time"] = r.report_time_s;
  d["qp_times"] = r.qp_times_s;
  d["qp_statuses"] = statuses;
  d["qp_costs"] = r.qp_costs;
  d["qp_indices"] = r.qp_indices;
  d["qp_bounds"] = r.qp_bounds;
  return d;
}

std::unique_ptr<Controller> MakeController(
    const MapPtr& mp, int max_qps, int threads, const std::string& backend, double time_budget,
    bool prepare_shifts, int shifted_cache_size, py::object safe_input, double osqp_eps,
    bool osqp_polish, double feasibility_tol, double osqp_eps_infeasible, int osqp_max_iter,
    const std::string& candidate_order, bool membership_prefilter, double worker_spin,
    double workspace_memory_mb, bool lazy_membership, bool bound_pruning, bool overlap_membership,
    bool report_after_command) {
  ControllerSettings s;
  s.max_qps = max_qps;
  s.threads = threads;
  s.backend = ParseQpBackend(backend);
  s.time_budget_s = time_budget;
  s.prepare_shifts = prepare_shifts;
  s.shifted_cache_size = shifted_cache_size;
  if (!safe_input.is_none()) s.safe_input = safe_input.cast<Eigen::VectorXd>();
  s.qp.osqp_eps = osqp_eps;
  s.qp.osqp_polish = osqp_polish;
  s.qp.feasibility_tol = feasibility_tol;
  s.qp.osqp_eps_infeasible = osqp_eps_infeasible;
  s.qp.osqp_max_iter = osqp_max_iter;
  s.candidate_order = ParseCandidateOrder(candidate_order);
  s.membership_prefilter = membership_prefilter;
  s.worker_spin_s = worker_spin;
  s.workspace_memory_mb = workspace_memory_mb;
  s.lazy_membership = lazy_membership;
  s.bound_pruning = bound_pruning;
  s.overlap_membership = overlap_membership;
  s.report_after_command = report_after_command;
  py::gil_scoped_release release;
  return std::make_unique<Controller>(mp, s);
}

py::dict StatisticsDict(const Controller& c) {
  ControllerStatistics s = c.Statistics();
  py::dict d;
  d["steps"] = s.steps;
  d["refused_states"] = s.refused_states;
  d["uncovered_states"] = s.uncovered_states;
  d["qps_solved"] = s.qps_solved;
  d["qps_pruned"] = s.qps_pruned;
  d["lazy_stops"] = s.lazy_stops;
  d["qp_failures"] = s.qp_failures;
  d["fallback_shifted_plan"] = s.fallback_shifted_plan;
  d["fallback_lqr"] = s.fallback_lqr;
  d["fallback_safe_default"] = s.fallback_safe_default;
  d["theta_changes"] = s.theta_changes;
  d["fresh_starts"] = s.fresh_starts;
  d["shifted_condensed_online"] = s.shifted_condensed_online;
  d["prepared_qps"] = s.prepared_qps;
  d["distinct_sequences"] = s.distinct_sequences;
  d["prewarms"] = s.prewarms;
  d["unboxed_regions"] = s.unboxed_regions;
  d["vertex_form_regions"] = s.vertex_form_regions;
  d["load_separators"] = s.load_separators;
  d["hull_queries"] = s.hull_queries;
  d["hull_separated"] = s.hull_separated;
  d["hull_corral_hits"] = s.hull_corral_hits;
  d["workspace_bytes"] = s.workspace_bytes;
  d["load_qp_solves"] = s.load_qp_solves;
  d["load_dual_cuts"] = s.load_dual_cuts;
  d["shifts_not_prepared"] = s.shifts_not_prepared;
  d["latency_p50"] = s.latency_p50_s;
  d["latency_p99"] = s.latency_p99_s;
  d["latency_max"] = s.latency_max_s;
  return d;
}

// The docstrings say what every argument is and its unit: states and inputs in the units of the
// user's system (the map stores its matrices), times in seconds, modes and stored entries
// 0-based (the command line and the plots number modes from 1). tests/test_core_docstrings.py
// checks that every public callable has one and that statistics() documents every key.
constexpr const char* kStatisticsDoc = R"(Counters since construction or reset(), as a dict:

steps                     step() and fallback() calls (a step() that raised is none)
refused_states            fallback() calls: periods with no usable state
uncovered_states          states in no stored region (reliability.md item 6)
qps_solved                QPs attempted (the shifted sequence's included)
qps_pruned                QPs skipped by bound pruning (their bound >= a finished QP's cost)
lazy_stops                steps whose lazy membership stopped before testing every region
qp_failures               attempted QPs not solved (infeasible, iteration limit, ...)
fallback_shifted_plan     steps answered by the shifted previous plan (no QP solved)
fallback_lqr              steps answered by the terminal LQR law u = K x (x in X_g)
fallback_safe_default     steps answered by the safe default input
theta_changes             parametric map: accepted steps whose theta differed from the last one
fresh_starts              of those: the shifted sequence infeasible at the new theta, plan dropped
shifted_condensed_online  shifted sequences condensed online: by a step (a cache miss,
                          allocating) or after the command (the next shift; step() finishes it)
prepared_qps              QP workspaces set up (stored sequences, shifts, cache)
distinct_sequences        distinct mode sequences among the stored entries
prewarms                  prewarm() calls
unboxed_regions           halfspace-form regions tested row by row at every step (box not certified)
vertex_form_regions       regions stored by their vertices (membership by a hull query)
load_separators           separating halfspaces of vertex-form regions found at load
hull_queries              hull membership queries run (vertex-form regions)
hull_separated            vertex-form regions proved outside without a query
hull_corral_hits          vertex-form regions proved inside by their last corral
workspace_bytes           bytes the load keeps: the QP workspaces with the solver's own arrays,
                          the dual cuts, the region index and cache, the vertex costs (float)
load_qp_solves            QPs solved at load (vertex costs and dual-cut anchors; linear in the
                          stored vertices: at most V + 1024 per region of V vertices)
load_dual_cuts            dual cuts kept at load (at most 1024 per region)
shifts_not_prepared       shifts left to on-demand condensing by workspace_memory_mb
latency_p50               median step time over the last min(steps, 4096) steps, seconds
latency_p99               99th percentile of the same window, seconds
latency_max               longest step of the same window, seconds)";

std::string MapRepr(const ModeSequenceMap& mp) {
  int vertex = 0;
  for (const auto& s : mp.sequences) vertex += s.vertex_form() ? 1 : 0;
  std::string r = "<modemap.core.Map n=" + std::to_string(mp.n) + " m=" + std::to_string(mp.m) +
                  " horizon=" + std::to_string(mp.horizon) +
                  " modes=" + std::to_string(mp.n_modes()) +
                  " sequences=" + std::to_string(mp.sequences.size()) + " (" +
                  std::to_string(vertex) + " in vertex form)";
  if (mp.sampling_period_s > 0) {
    std::ostringstream h;
    h << mp.sampling_period_s;
    r += " period=" + h.str() + " s";
  }
  return r + ">";
}

void RegisterMapFile(py::module_& mod) {
  static py::exception<MapFileError> map_error(mod, "MapFileError", PyExc_ValueError);
  map_error.attr("__doc__") =
      "A map file that cannot be read or breaks the format (a ValueError): the message names the "
      "problem; .offset is the byte offset of the error in the file (0 when it is not about the "
      "content), .reason the kind of error.";
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const MapFileError& e) {
      PyObject* inst = PyObject_CallFunction(map_error.ptr(), "s", e.what());
      if (!inst) return;
      PyObject_SetAttrString(inst, "offset", py::int_(e.offset()).ptr());
      PyObject_SetAttrString(inst, "reason", py::str(MapErrorMessage(e.error())).ptr());
      PyErr_SetObject(map_error.ptr(), inst);
      Py_DECREF(inst);
    }
  });

  py::class_<ModeSequenceMap, MapPtr>(
      mod, "Map",
      "A loaded, validated map file (load_map, parse_map; docs/map-format.md): the PWA system, "
      "the cost, the terminal set X_g and the stored mode sequences with their regions. "
      "Immutable; states and inputs are in the units of the system it was built from.")
      .def("__repr__", &MapRepr)
      .def_readonly("n", &ModeSequenceMap::n, "state dimension")
      .def_readonly("m", &ModeSequenceMap::m, "input dimension")
      .def_readonly("horizon", &ModeSequenceMap::horizon, "MPC horizon N (steps)")
      .def_property_readonly("n_modes", &ModeSequenceMap::n_modes,
                             "number of modes of the PWA system")
      .def_property_readonly(
          "n_sequences", [](const ModeSequenceMap& mp) { return mp.sequences.size(); },
          "number of stored entries (mode sequence + region); one sequence may have several")
      .def_readonly("metadata_json", &ModeSequenceMap::metadata_json,
                    "the metadata JSON text of the file (build settings, system name, state and "
                    "input names; docs/map-format.md)")
      .def_readonly("sampling_period_s", &ModeSequenceMap::sampling_period_s,
                    "sampling period of the discrete-time system in seconds (metadata "
                    "sampling_period_s), 0.0 if the map does not say")
      .def_readonly("n_theta", &ModeSequenceMap::n_theta,
                    "number of environment parameters (0: a fixed map); the stored state is "
                    "(x, theta), theta last (docs/parametric.md)")
      .def_readonly("parameter_names", &ModeSequenceMap::parameter_names,
                    "names of the parameters with their units (metadata \"parameters\")")
      .def_readonly("theta_lower", &ModeSequenceMap::theta_lower, "the box Theta's lower corner")
      .def_readonly("theta_upper", &ModeSequenceMap::theta_upper, "the box Theta's upper corner")
      .def_readonly("theta_nominal", &ModeSequenceMap::theta_nominal,
                    "the parameters' nominal value (used before any is known)")
      .def_property_readonly(
          "sequences",
          [](const ModeSequenceMap& mp) {
            py::list out;
            for (const auto& s : mp.sequences) out.append(py::tuple(py::cast(s.modes)));
            return out;
          },
          "list of the stored entries' mode sequences, each a tuple of N 0-based mode indices, "
          "in map order")
      .def(
          "region",
          [](const ModeSequenceMap& mp, int k) {
            const auto& s = mp.sequences.at(k);
            return py::make_tuple(s.region.A, s.region.b, s.vertices);
          },
          py::arg("k"),
          "region(k) -> (A, b, vertices) of stored entry k (0-based): the region is "
          "{x : A x <= b} with A rows x n, b rows, and vertices count x n its stored vertices; in "
          "vertex form A is 0 x n and b empty (the region is conv(vertices)). IndexError for k "
          "out of range.")
      .def(
          "vertex_form",
          [](const ModeSequenceMap& mp, int k) { return mp.sequences.at(k).vertex_form(); },
          py::arg("k"),
          "vertex_form(k) -> True when stored entry k (0-based) is stored by its vertices alone "
          "(format version 2), False for the halfspace form A x <= b.")
      .def(
          "contains",
          [](const ModeSequenceMap& mp, int k, const Eigen::VectorXd& x, double tol) {
            const auto& s = mp.sequences.at(k);
            if (x.size() != mp.n)
              throw std::invalid_argument("x must have size n = " + std::to_string(mp.n) +
                                          ", got " + std::to_string(x.size()));
            if (!std::isfinite(tol) || tol < 0)
              throw std::invalid_argument("tol must be finite and >= 0");
            return x.allFinite() && s.Contains(x, tol);
          },
          py::arg("k"), py::arg("x"), py::arg("tol") = 1e-9,
          "contains(k, x, tol=1e-9) -> whether state x (size n) lies in the region of stored entry "
          "k (0-based): A x <= b + tol row by row, or in vertex form the Euclidean distance from x "
          "to conv(vertices) <= tol (tol in the state's units). False for a non-finite x; "
          "ValueError for a wrong size or a negative tol.")
      .def(
          "mode",
          [](const ModeSequenceMap& mp, int i) {
            const auto& md = mp.modes.at(i);
            return py::dict(py::arg("name") = md.name, py::arg("A") = md.A, py::arg("B") = md.B,
                            py::arg("c") = md.c, py::arg("domain_A") = md.domain.A,
                            py::arg("domain_b") = md.domain.b);
          },
          py::arg("i"),
          "mode(i) -> dict of mode i (0-based; mode 1 of the paper is 0): name, the discrete-time "
          "dynamics x+ = A x + B u + c (A n x n, B n x m, c n), and its domain "
          "domain_A [x; u] <= domain_b over (x, u) (columns n + m). IndexError out of range.")
      .def_readonly("Q", &ModeSequenceMap::Q, "state stage cost weight, n x n (cost (2a))")
      .def_readonly("R", &ModeSequenceMap::R, "input stage cost weight, m x m (cost (2a))")
      .def_readonly("P", &ModeSequenceMap::P,
                    "terminal cost weight, n x n (the DARE solution of mode 0)")
      .def_readonly("K", &ModeSequenceMap::K,
                    "terminal LQR gain, m x n: u = K x in X_g (the controller's LQR fallback)")
      .def_property_readonly(
          "terminal_set",
          [](const ModeSequenceMap& mp) {
            return py::make_tuple(mp.terminal_set.A, mp.terminal_set.b);
          },
          "(A, b) of the terminal set X_g = {x : A x <= b}, A rows x n");

  mod.def(
      "load_map",
      [](const std::string& path) { return std::make_shared<ModeSequenceMap>(LoadMap(path)); },
      py::arg("path"),
      "load_map(path) -> Map: read and validate the map file at path (str). Raises MapFileError "
      "(a ValueError) naming the problem: a file that cannot be opened or is too large (offset "
      "0), or a format error with its byte offset.");
  mod.def(
      "parse_map",
      [](py::bytes data) {
        std::string s = data;
        return std::make_shared<ModeSequenceMap>(
            ParseMap(reinterpret_cast<const std::uint8_t*>(s.data()), s.size()));
      },
      py::arg("data"),
      "parse_map(data) -> Map: validate the bytes of a whole map file (as load_map does for a "
      "file); raises MapFileError (a ValueError).");
  mod.def(
      "crc32",
      [](py::bytes data) {
        std::string s = data;
        return Crc32(reinterpret_cast<const std::uint8_t*>(s.data()), s.size());
      },
      py::arg("data"),
      "crc32(data) -> int: the CRC-32 of bytes data, equal to zlib.crc32 (the map file's "
      "checksum).");
}

void RegisterCondensing(py::module_& mod) {
  mod.def(
      "condense",
      [](const MapPtr& mp, const std::vector<int>& z) {
        CondensedQp q = Condense(*mp, z);
        py::dict d;
        d["z"] = py::tuple(py::cast(q.z));
        d["H"] = q.H;
        d["F"] = q.F;
        d["f"] = q.f;
        d["Y"] = q.Y;
        d["y"] = q.y;
        d["y0"] = q.y0;
        d["G"] = q.G;
        d["w"] = q.w;
        d["E"] = q.E;
        return d;
      },
      py::arg("map"), py::arg("z"),
      "condense(map, z) -> dict: the condensed QP (4) of the mode sequence z (N 0-based mode "
      "indices) of map, as numpy arrays: cost q_z(u, x) = u'H u + 2 u'(F x + f) + x'Y x + 2 y'x "
      "+ y0 (H Nm x Nm, F Nm x n, f Nm, Y n x n, y n, y0 float) subject to G u <= w + E x (G "
      "rows x Nm, w rows, E rows x n: the domain rows of each step, then X_g), u the stacked N "
      "inputs; also z. ValueError for a wrong length or mode index.");

  mod.def(
      "solve_qp",
      [](const MapPtr& mp, const std::vector<int>& z, const Eigen::VectorXd& x,
         const std::string& backend, bool polish, double eps, double eps_infeasible, int max_iter) {
        QpSettings s;
        s.osqp_polish = polish;
        s.osqp_eps = eps;
        s.osqp_eps_infeasible = eps_infeasible;
        s.osqp_max_iter = max_iter;
        auto ws = MakeQpWorkspace(ParseQpBackend(backend),
                                  std::make_shared<CondensedQp>(Condense(*mp, z)), s);
        if (x.size() != mp->n || !x.allFinite())
          throw std::invalid_argument("x must be finite of size n");
        QpStatus st = ws->Solve(x);
        py::dict d;
        d["status"] = QpStatusMessage(st);
        d["u"] = st == QpStatus::kSolved ? py::object(py::cast(Eigen::VectorXd(ws->u())))
                                         : py::object(py::none());
        d["cost"] = st == QpStatus::kSolved ? ws->cost() : std::numeric_limits<double>::infinity();
        d["iterations"] = ws->iterations();
        d["violation"] = ws->violation();
        return d;
      },
      py::arg("map"), py::arg("z"), py::arg("x"), py::arg("backend") = "daqp",
      py::arg("polish") = QpSettings::kDefaultOsqpPolish,
      py::arg("eps") = QpSettings::kDefaultOsqpEps,
      py::arg("eps_infeasible") = QpSettings::kDefaultOsqpEpsInfeasible,
      py::arg("max_iter") = QpSettings::kDefaultOsqpMaxIter,
      "solve_qp(map, z, x, backend='daqp', ...) -> dict: one condensed QP of sequence z (N "
      "0-based modes) at state x (size n) solved from scratch (a testing helper). backend "
      "'daqp' or 'osqp'; polish, eps (absolute = relative tolerance), eps_infeasible and "
      "max_iter are OSQP's. Keys: status ('solved', 'infeasible', ...), u (the N m stacked "
      "inputs, None unless solved), cost (q_z(u, x), inf unless solved), iterations, violation "
      "(max of G u - w - E x). ValueError for a non-finite or wrong-size x.");
}

void RegisterPwaModel(py::module_& mod) {
  py::class_<PwaModel>(mod, "PwaModel",
                       "The PWA system stored in a map, for simulation: x+ = A_i x + B_i u + c_i "
                       "in the first mode i whose domain contains (x, u).")
      .def(py::init<MapPtr>(), py::arg("map"),
           "PwaModel(map): the dynamics of map (a Map, kept alive by the model).")
      .def(
          "active_mode",
          [](const PwaModel& p, const Eigen::VectorXd& x, const Eigen::VectorXd& u, double tol) {
            return p.ActiveMode(x, u, tol);
          },
          py::arg("x"), py::arg("u"), py::arg("tol") = PwaModel::kDefaultDomainTol,
          "active_mode(x, u, tol=1e-7) -> the 0-based index of the first mode whose domain "
          "contains (x, u) (state size n, input size m) within tol (a row violation, in the "
          "units of the domain's rows), or -1 if none.")
      .def(
          "step",
          [](const PwaModel& p, const Eigen::VectorXd& x, const Eigen::VectorXd& u, double tol) {
            int mode = -1;
            Eigen::VectorXd xn = p.Step(x, u, &mode, tol);
            return py::make_tuple(xn, mode);
          },
          py::arg("x"), py::arg("u"), py::arg("tol") = PwaModel::kDefaultDomainTol,
          "step(x, u, tol=1e-7) -> (x+, mode): one sampling period of (1) from state x (size n) "
          "under input u (size m) in the first active mode (0-based). Raises "
          "OutsideDomainsError (a ValueError) when (x, u) is in no domain, ValueError for wrong "
          "sizes or non-finite values.");
  static py::exception<std::domain_error> outside(mod, "OutsideDomainsError", PyExc_ValueError);
  outside.attr("__doc__") =
      "PwaModel.step at an (x, u) outside every mode's domain (a ValueError); the message names "
      "x and u.";
}

void RegisterController(py::module_& mod) {
  py::class_<Controller>(
      mod, "Controller",
      "Algorithm 1 on a map, the C++ core modemap-controller runs: per step the stored "
      "regions containing the state give candidate mode sequences, their condensed QPs are "
      "solved (the shifted previous plan's first) and the cheapest input is applied; fallbacks "
      "when none solves. docs/cpp-core.md has the rules; cpp/include/modemap/controller.hpp "
      "the C++ API.")
      .def(py::init(&MakeController), py::arg("map"), py::arg("max_qps") = 0,
           py::arg("threads") = ControllerSettings::kDefaultThreads, py::arg("backend") = "daqp",
           py::arg("time_budget") = ControllerSettings::kDefaultTimeBudgetS,
           py::arg("prepare_shifts") = ControllerSettings::kDefaultPrepareShifts,
           py::arg("shifted_cache_size") = ControllerSettings::kDefaultShiftedCacheSize,
           py::arg("safe_input") = py::none(), py::arg("osqp_eps") = QpSettings::kDefaultOsqpEps,
           py::arg("osqp_polish") = QpSettings::kDefaultOsqpPolish,
           py::arg("feasibility_tol") = QpSettings::kDefaultFeasibilityTol,
           py::arg("osqp_eps_infeasible") = QpSettings::kDefaultOsqpEpsInfeasible,
           py::arg("osqp_max_iter") = QpSettings::kDefaultOsqpMaxIter,
           py::arg("candidate_order") =
               CandidateOrderName(ControllerSettings::kDefaultCandidateOrder),
           py::arg("membership_prefilter") = ControllerSettings::kDefaultMembershipPrefilter,
           py::arg("worker_spin") = ControllerSettings::kDefaultWorkerSpinS,
           py::arg("workspace_memory_mb") = ControllerSettings::kDefaultWorkspaceMemoryMb,
           py::arg("lazy_membership") = ControllerSettings::kDefaultLazyMembership,
           py::arg("bound_pruning") = ControllerSettings::kDefaultBoundPruning,
           py::arg("overlap_membership") = ControllerSettings::kDefaultOverlapMembership,
           py::arg("report_after_command") = ControllerSettings::kDefaultReportAfterCommand,
           R"(Controller(map, max_qps=0, threads=1, backend='daqp', ...): condenses and sets up
the QP of every stored sequence (and of their shifts), starts threads - 1 workers.

map                  a Map (load_map)
max_qps              QPs per step, the shifted previous sequence's included; 0 = every candidate
threads              threads solving QPs, the calling one included (>= 1)
backend              QP solver: 'daqp' or 'osqp'
time_budget          seconds for the QP phase of a step, no QP starts after it; 0 = none
prepare_shifts       condense the shifts of every sequence at construction (no online condensing)
shifted_cache_size   on-demand shifted sequences kept beyond the prepared ones
safe_input           the input (size m) of the last fallback; None = zero
osqp_eps             OSQP absolute = relative tolerance
osqp_polish          OSQP's polish step
feasibility_tol      a returned u violating G u <= w + E x by more is refused
osqp_eps_infeasible  OSQP's infeasibility tolerance
osqp_max_iter        OSQP's iteration limit
candidate_order      'cost' (by the lower bound J_z(x)), 'interval' or 'map'
membership_prefilter exact box and hyperplane tests before a region's rows or hull query
worker_spin          seconds a worker polls for work before it sleeps
workspace_memory_mb  MB of QP workspaces prepared at construction (shifts beyond: on demand)
lazy_membership      test membership only until the task list is full (the same QPs)
bound_pruning        skip a QP whose lower bound cannot beat a finished one (the same plan)
overlap_membership   with threads > 1: solve while the membership scan goes on
report_after_command leave report-only membership work for after the command

ValueError naming the first invalid setting; RuntimeError if a solver setup fails.)")
      .def(
          "step",
          [](Controller& c, const py::object& x_in, std::int64_t utime, const py::object& th) {
            const ModeSequenceMap& m = c.map();
            const StepResult* r;
            if (!th.is_none()) {  // a parametric map: x is the physical state, theta apart
              // (Controller::Step(x, theta) checks theta: a fixed map, its size, its box)
              const Eigen::VectorXd xv =
                  ToVector(StateArgument(x_in, "step", true, m.n - m.n_theta));
              const Eigen::VectorXd theta = ToVector(StateArgument(th, "step", true, -1, "theta"));
              {
                py::gil_scoped_release release;
                r = &c.Step(xv, theta, utime);
                c.FinishReport();
              }
              return ResultDict(*r);
            }
            DoubleArray x = StateArgument(x_in, "step", true, m.n);
            {
              py::gil_scoped_release release;
              r = &c.Step(x.data(), static_cast<int>(x.size()), utime);
              c.FinishReport();  // (report_after_command: after the command, as a loop would)
            }
            return ResultDict(*r);
          },
          py::arg("x"), py::arg("utime") = 0, py::arg("theta") = py::none(),
          R"(step(x, utime=0, theta=None) -> dict: one step of Algorithm 1 at state x (n numbers, the
system's units); utime is an opaque time stamp (microseconds by convention) copied into the
result. theta: for a parametric map (n_theta > 0, docs/parametric.md) the environment
parameters, with x then the physical state alone (n - n_theta numbers); a theta of the wrong
size, non-finite or outside the map's box raises ValueError naming the parameter; None: x is the
stored state (x, theta). Keys:

u                   applied input (size m), always finite
z                   applied mode sequence (0-based tuple), None after the LQR/default fallback
cost                its QP cost q_z(u, x); inf after a fallback
n_candidates        mode sequences whose regions contain x (all if candidates_complete, else
                    those lazy membership found before it stopped)
candidates_complete whether n_candidates counts all of them
qps_solved, qps_pruned, qps_feasible   QPs attempted, skipped by bound pruning, solved
chosen_index        stored index of the applied sequence; -1 = shifted previous or fallback
shifted_chosen      the shifted previous sequence won
state_refused       False (True only in fallback()'s result: no usable state)
uncovered           x lies in no stored region
theta_changed       parametric map: theta differs from the previous accepted step's
fresh_start         theta changed and the shifted sequence's QP was infeasible at the new
                    theta: the old plan was dropped (a tau = 0 step; no fallback uses it)
fallback            None, 'shifted_plan', 'lqr' or 'safe_default'
status              the applied QP's status ('solved', ...; after a fallback the last failure's)
total_time, membership_time, report_time   seconds: the step, its membership scan, the report
                    finished after the command (report_after_command)
qp_times, qp_statuses, qp_costs, qp_indices, qp_bounds   per QP attempted, in order (the
                    shifted sequence first, index -1): seconds, status, cost, stored index,
                    lower bound J_z(x)

One rule for the library API (docs/reliability.md item 25): an x of the wrong size or shape,
with a NaN/Inf entry or complex raises ValueError naming x (and the entry), and nothing changes
(no step is counted, the plan stays). A loop with no usable state in a period calls fallback().)")
      .def(
          "fallback",
          [](Controller& c, std::int64_t utime) {
            const StepResult* r;
            {
              py::gil_scoped_release release;
              r = &c.Fallback(utime);
              c.FinishReport();
            }
            return ResultDict(*r);
          },
          py::arg("utime") = 0,
          R"(fallback(utime=0) -> dict: no usable state this period (none arrived, or the caller
refused the one that did): the fallback chain without a state, as modemap-controller answers
such a period: the shifted previous plan while it lasts, else the safe default input (the
terminal LQR law needs a state). The keys of step(), with state_refused = True, n_candidates = 0
and no QP; counted in statistics() as a step and in refused_states. Never raises.)")
      .def("reset", &Controller::Reset,
           "reset(): forget the previous plan (the next step is a tau = 0 step) and the "
           "statistics.")
      .def(
          "prewarm",
          [](Controller& c, double budget_s) {
            py::gil_scoped_release release;
            c.Prewarm(budget_s);
          },
          py::arg("budget_s") = ControllerSettings::kDefaultPrewarmBudgetS,
          "prewarm(budget_s=2e-4): before an expected state in a paced loop, wake the workers "
          "and warm the caches by the step's work at the state the plan predicts, for at most "
          "budget_s seconds of wall clock (<= 0: only wake the workers). Changes no plan.")
      .def(
          "ordered_candidates",
          [](Controller& c, const py::object& x) {
            return c.OrderedCandidates(
                ToVector(StateArgument(x, "ordered_candidates", true, c.map().n)));
          },
          py::arg("x"),
          "ordered_candidates(x) -> [(stored index, bound J_z(x))]: the distinct candidates of a "
          "tau = 0 step at state x (size n), in the QP order of candidate_order, with their "
          "lower bounds (cost units). ValueError naming x for a wrong size, a complex or a "
          "non-finite x.")
      .def_property_readonly(
          "candidate_order",
          [](const Controller& c) { return CandidateOrderName(c.settings().candidate_order); },
          "the candidate order setting: 'cost', 'interval' or 'map'")
      .def("set_force_solver_failure", &Controller::SetForceSolverFailure, py::arg("on"),
           "set_force_solver_failure(on): testing hook; with on = True every QP solve fails "
           "(status 'forced_failure'), so the fallbacks answer; False restores the solver.")
      .def(
          "candidates",
          [](const Controller& c, const py::object& x) {
            return c.Candidates(ToVector(StateArgument(x, "candidates", true, c.map().n)));
          },
          py::arg("x"),
          "candidates(x) -> [stored index]: every stored entry whose region contains state x "
          "(size n), in map order, by the plain test of each region (no prefilter, duplicates "
          "of a sequence included). ValueError naming x for a wrong size, a complex or a "
          "non-finite x.")
      .def_property_readonly(
          "backend", [](const Controller& c) { return QpBackendName(c.settings().backend); },
          "the QP solver: 'daqp' or 'osqp'")
      .def_property_readonly(
          "max_qps", [](const Controller& c) { return c.settings().max_qps; },
          "QPs per step (0: every candidate)")
      .def_property_readonly(
          "threads", [](const Controller& c) { return c.settings().threads; },
          "threads solving QPs, the calling one included")
      .def_property_readonly(
          "lazy_membership", [](const Controller& c) { return c.settings().lazy_membership; },
          "whether membership stops once the task list is full")
      .def_property_readonly(
          "overlap_membership", [](const Controller& c) { return c.settings().overlap_membership; },
          "whether workers solve while the membership scan goes on")
      .def_property_readonly(
          "report_after_command",
          [](const Controller& c) { return c.settings().report_after_command; },
          "whether report-only membership work is left for after the command")
      .def_property_readonly(
          "bound_pruning", [](const Controller& c) { return c.settings().bound_pruning; },
          "whether QPs that cannot beat a finished one are skipped")
      .def("statistics", &StatisticsDict, kStatisticsDoc);
}

}  // namespace

PYBIND11_MODULE(core, mod) {
  mod.doc() =
      "modemap C++ core: map loader, condensing, QP workspaces and the Algorithm 1 controller";
  RegisterMapFile(mod);
  modemap::RegisterExactMiqp(mod);
  modemap::RegisterHull(mod);
  RegisterCondensing(mod);
  RegisterPwaModel(mod);
  RegisterController(mod);
}
