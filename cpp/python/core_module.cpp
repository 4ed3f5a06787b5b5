// modemap.core: the C++ controller core for Python (the same code the real-time program runs).
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <fstream>
#include <limits>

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
// set, a NaN or Inf entry (candidates / ordered_candidates: "no candidate" would be a wrong
// answer; step() instead refuses such a state itself and runs its fallback chain, as the real-time
// loop does). Both as ValueError naming the problem.
DoubleArray StateArgument(const py::object& x, const char* method, bool finite) {
  py::array a = py::module_::import("numpy").attr("asarray")(x);
  if (a.dtype().kind() == 'c')
    throw py::value_error(std::string("Controller.") + method + ": x is complex (dtype " +
                          py::str(a.dtype()).cast<std::string>() +
                          "); a state is real (pass x.real if the imaginary part is meant to "
                          "be zero)");
  DoubleArray d = py::cast<DoubleArray>(a);
  if (finite) {
    const double* v = d.data();
    for (py::ssize_t i = 0; i < d.size(); ++i)
      if (!std::isfinite(v[i]))
        throw py::value_error(std::string("Controller.") + method +
                              ": x has a non-finite entry (x[" + std::to_string(i) + "] = " +
                              (std::isnan(v[i]) ? "nan"
                               : v[i] > 0       ? "inf"
                                                : "-inf") +
                              "); a state must be finite");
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

void RegisterMapFile(py::module_& mod) {
  static py::exception<MapFileError> map_error(mod, "MapFileError", PyExc_ValueError);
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

  py::class_<ModeSequenceMap, MapPtr>(mod, "Map", "A loaded, validated map file")
      .def_readonly("n", &ModeSequenceMap::n)
      .def_readonly("m", &ModeSequenceMap::m)
      .def_readonly("horizon", &ModeSequenceMap::horizon)
      .def_property_readonly("n_modes", &ModeSequenceMap::n_modes)
      .def_property_readonly("n_sequences",
                             [](const ModeSequenceMap& mp) { return mp.sequences.size(); })
      .def_readonly("metadata_json", &ModeSequenceMap::metadata_json)
      .def_readonly("sampling_period_s", &ModeSequenceMap::sampling_period_s)
      .def_property_readonly("sequences",
                             [](const ModeSequenceMap& mp) {
                               py::list out;
                               for (const auto& s : mp.sequences)
                                 out.append(py::tuple(py::cast(s.modes)));
                               return out;
                             })
      .def(
          "region",
          [](const ModeSequenceMap& mp, int k) {
            const auto& s = mp.sequences.at(k);
            return py::make_tuple(s.region.A, s.region.b, s.vertices);
          },
          py::arg("k"),
          "(A, b, vertices) of stored entry k; in vertex form A is 0 x n and b empty (the region "
          "is conv(vertices)).")
      .def(
          "vertex_form",
          [](const ModeSequenceMap& mp, int k) { return mp.sequences.at(k).vertex_form(); },
          py::arg("k"), "True when entry k is stored by its vertices alone (format version 2).")
      .def(
          "contains",
          [](const ModeSequenceMap& mp, int k, const Eigen::VectorXd& x, double tol) {
            const auto& s = mp.sequences.at(k);
            if (x.size() != mp.n) throw std::invalid_argument("x must have size n");
            if (!std::isfinite(tol) || tol < 0)
              throw std::invalid_argument("tol must be finite and >= 0");
            return x.allFinite() && s.Contains(x, tol);
          },
          py::arg("k"), py::arg("x"), py::arg("tol") = 1e-9,
          "StoredSequence::Contains: A x <= b + tol, or dist(x, conv(vertices)) <= tol in "
          "vertex form.")
      .def("mode",
           [](const ModeSequenceMap& mp, int i) {
             const auto& md = mp.modes.at(i);
             return py::dict(py::arg("name") = md.name, py::arg("A") = md.A, py::arg("B") = md.B,
                             py::arg("c") = md.c, py::arg("domain_A") = md.domain.A,
                             py::arg("domain_b") = md.domain.b);
           })
      .def_readonly("Q", &ModeSequenceMap::Q)
      .def_readonly("R", &ModeSequenceMap::R)
      .def_readonly("P", &ModeSequenceMap::P)
      .def_readonly("K", &ModeSequenceMap::K)
      .def_property_readonly("terminal_set", [](const ModeSequenceMap& mp) {
        return py::make_tuple(mp.terminal_set.A, mp.terminal_set.b);
      });

  mod.def(
      "load_map",
      [](const std::string& path) { return std::make_shared<ModeSequenceMap>(LoadMap(path)); },
      py::arg("path"), "Read and validate a map file; raises MapFileError (a ValueError).");
  mod.def(
      "parse_map",
      [](py::bytes data) {
        std::string s = data;
        return std::make_shared<ModeSequenceMap>(
            ParseMap(reinterpret_cast<const std::uint8_t*>(s.data()), s.size()));
      },
      py::arg("data"));
  mod.def(
      "crc32",
      [](py::bytes data) {
        std::string s = data;
        return Crc32(reinterpret_cast<const std::uint8_t*>(s.data()), s.size());
      },
      py::arg("data"));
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
      "Condensed QP (4) of 0-based mode sequence z, as numpy arrays.");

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
      "One condensed QP solved from scratch (testing helper).");
}

void RegisterPwaModel(py::module_& mod) {
  py::class_<PwaModel>(mod, "PwaModel", "The PWA system of a map, for simulation")
      .def(py::init<MapPtr>(), py::arg("map"))
      .def(
          "active_mode",
          [](const PwaModel& p, const Eigen::VectorXd& x, const Eigen::VectorXd& u, double tol) {
            return p.ActiveMode(x, u, tol);
          },
          py::arg("x"), py::arg("u"), py::arg("tol") = PwaModel::kDefaultDomainTol)
      .def(
          "step",
          [](const PwaModel& p, const Eigen::VectorXd& x, const Eigen::VectorXd& u, double tol) {
            int mode = -1;
            Eigen::VectorXd xn = p.Step(x, u, &mode, tol);
            return py::make_tuple(xn, mode);
          },
          py::arg("x"), py::arg("u"), py::arg("tol") = PwaModel::kDefaultDomainTol,
          "(x+, mode) of (1); raises ValueError outside every domain.");
  py::register_exception<std::domain_error>(mod, "OutsideDomainsError", PyExc_ValueError);
}

void RegisterController(py::module_& mod) {
  py::class_<Controller>(mod, "Controller",
                         "Algorithm 1 on a map (see cpp/include/modemap/controller.hpp)")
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
           py::arg("report_after_command") = ControllerSettings::kDefaultReportAfterCommand)
      .def(
          "step",
          [](Controller& c, const py::object& x_in, std::int64_t utime) {
            DoubleArray x = StateArgument(x_in, "step", false);
            auto buf = x.request();
            const double* data = static_cast<const double*>(buf.ptr);
            int size = static_cast<int>(buf.size);
            const StepResult* r;
            {
              py::gil_scoped_release release;
              r = &c.Step(data, size, utime);
              c.FinishReport();  // (report_after_command: after the command, as a loop would)
            }
            return ResultDict(*r);
          },
          py::arg("x"), py::arg("utime") = 0,
          "One step of Algorithm 1: dict with u, z, cost, n_candidates (all of them if "
          "candidates_complete, else those lazy membership found), qps_solved, qps_pruned, "
          "fallback, status, times (total_time: the step; with report_after_command the report "
          "is finished after it, report_time). A state of the wrong size or with NaN/Inf is "
          "refused by the step itself (state_refused = True) and answered by the fallback chain "
          "(shifted plan, terminal LQR, safe default), as in the real-time loop; a complex x "
          "raises ValueError.")
      .def("reset", &Controller::Reset)
      .def(
          "prewarm",
          [](Controller& c, double budget_s) {
            py::gil_scoped_release release;
            c.Prewarm(budget_s);
          },
          py::arg("budget_s") = ControllerSettings::kDefaultPrewarmBudgetS,
          "Before an expected state in a paced loop: wake the workers, warm the caches by the "
          "step's work at the predicted state, for at most budget_s seconds "
          "(Controller::Prewarm).")
      .def(
          "ordered_candidates",
          [](Controller& c, const py::object& x) {
            return c.OrderedCandidates(ToVector(StateArgument(x, "ordered_candidates", true)));
          },
          py::arg("x"),
          "[(stored index, bound J_z(x))] of a tau = 0 step at x, in the QP order. ValueError "
          "for a complex or non-finite x.")
      .def_property_readonly(
          "candidate_order",
          [](const Controller& c) { return CandidateOrderName(c.settings().candidate_order); })
      .def("set_force_solver_failure", &Controller::SetForceSolverFailure, py::arg("on"))
      .def(
          "candidates",
          [](const Controller& c, const py::object& x) {
            return c.Candidates(ToVector(StateArgument(x, "candidates", true)));
          },
          py::arg("x"),
          "Stored indices whose region contains x. ValueError for a complex or non-finite x.")
      .def_property_readonly(
          "backend", [](const Controller& c) { return QpBackendName(c.settings().backend); })
      .def_property_readonly("max_qps", [](const Controller& c) { return c.settings().max_qps; })
      .def_property_readonly("threads", [](const Controller& c) { return c.settings().threads; })
      .def_property_readonly("lazy_membership",
                             [](const Controller& c) { return c.settings().lazy_membership; })
      .def_property_readonly("overlap_membership",
                             [](const Controller& c) { return c.settings().overlap_membership; })
      .def_property_readonly("report_after_command",
                             [](const Controller& c) { return c.settings().report_after_command; })
      .def_property_readonly("bound_pruning",
                             [](const Controller& c) { return c.settings().bound_pruning; })
      .def("statistics", &StatisticsDict);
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
