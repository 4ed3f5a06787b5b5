// modemap.core.CondensedMiqpModel: the per-state path of the exact oracle (cpp/src/exact_miqp.cpp)
// for python/modemap/condensed_miqp.py, which builds the model and hands it over as a dict.
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <memory>
#include <tuple>

#include "modemap/exact_miqp.hpp"

namespace py = pybind11;

namespace modemap {
namespace {

using Block = std::tuple<Eigen::MatrixXd, Eigen::VectorXd, Eigen::MatrixXd>;

RowBlock ToBlock(const Block& b) {
  return RowBlock{std::get<0>(b), std::get<1>(b), std::get<2>(b)};
}

template <class T>
T Get(const py::dict& d, const char* key) {
  if (!d.contains(key))
    throw std::invalid_argument(std::string("condensed MIQP model: missing ") + key);
  try {
    return d[key].cast<T>();
  } catch (const py::cast_error&) {
    throw std::invalid_argument(std::string("condensed MIQP model: bad type for ") + key);
  }
}

std::shared_ptr<CondensedMiqpModel> FromDict(const py::dict& d) {
  auto M = std::make_shared<CondensedMiqpModel>();
  M->n = Get<int>(d, "n");
  M->m = Get<int>(d, "m");
  M->N = Get<int>(d, "N");
  M->s = Get<int>(d, "s");
  M->r = Get<int>(d, "r");
  M->nz = Get<int>(d, "nz");
  M->box_lo = Get<Eigen::MatrixXd>(d, "box_lo");
  M->box_hi = Get<Eigen::MatrixXd>(d, "box_hi");
  M->dom_A = Get<std::vector<Eigen::MatrixXd>>(d, "dom_A");
  M->dom_b = Get<std::vector<Eigen::VectorXd>>(d, "dom_b");
  M->AB = Get<std::vector<Eigen::MatrixXd>>(d, "AB");
  M->c = Get<Eigen::MatrixXd>(d, "c");
  M->x_lo = Get<Eigen::VectorXd>(d, "x_lo");
  M->x_hi = Get<Eigen::VectorXd>(d, "x_hi");
  M->xg_lo = Get<Eigen::VectorXd>(d, "xg_lo");
  M->xg_hi = Get<Eigen::VectorXd>(d, "xg_hi");
  M->common_A = Get<Eigen::MatrixXd>(d, "common_A");
  M->common_b = Get<Eigen::VectorXd>(d, "common_b");
  M->spec_A = Get<std::vector<Eigen::MatrixXd>>(d, "spec_A");
  M->spec_b = Get<std::vector<Eigen::VectorXd>>(d, "spec_b");
  for (const Block& b : Get<std::vector<Block>>(d, "common_rows"))
    M->common_rows.push_back(ToBlock(b));
  for (const auto& row : Get<std::vector<std::vector<Block>>>(d, "spec_rows")) {
    M->spec_rows.emplace_back();
    for (const Block& b : row) M->spec_rows.back().push_back(ToBlock(b));
  }
  for (const auto& row : Get<std::vector<std::vector<Block>>>(d, "w_rows")) {
    M->w_rows.emplace_back();
    for (const Block& b : row) M->w_rows.back().push_back(ToBlock(b));
  }
  M->xg_rows = ToBlock(Get<Block>(d, "xg_rows"));
  M->Phi = Get<std::vector<Eigen::MatrixXd>>(d, "Phi");
  M->Hz = Get<Eigen::MatrixXd>(d, "Hz");
  M->Fz = Get<Eigen::MatrixXd>(d, "Fz");
  M->fz = Get<Eigen::VectorXd>(d, "fz");
  M->Y = Get<Eigen::MatrixXd>(d, "Y");
  M->y = Get<Eigen::VectorXd>(d, "y");
  M->y0 = Get<double>(d, "y0");
  M->eps = Get<double>(d, "eps");
  M->Ax = Get<std::vector<Eigen::MatrixXd>>(d, "Ax");
  M->Bz = Get<std::vector<Eigen::MatrixXd>>(d, "Bz");
  M->cx = Get<Eigen::MatrixXd>(d, "cx");
  M->Validate();
  return M;
}

}  // namespace

void RegisterExactMiqp(py::module_& mod) {
  py::class_<CondensedMiqpModel, std::shared_ptr<CondensedMiqpModel>>(
      mod, "CondensedMiqpModel",
      "The exact hybrid MPC oracle's model of problem (2) (the MIQP of docs/building-maps.md, "
      "solved by branch and bound on DAQP): built once per problem by modemap.condensed_miqp, "
      "then solve() per state.")
      .def(py::init(&FromDict), py::arg("model"),
           "CondensedMiqpModel(model): from the dict of arrays modemap.condensed_miqp builds "
           "(dimensions n, m, N, s, the condensed cost and the big-M rows; not a user format). "
           "ValueError naming a missing or ill-typed key or an inconsistent dimension.")
      .def(
          "solve",
          [](const CondensedMiqpModel& M, const Eigen::VectorXd& x0, double time_limit,
             const std::vector<std::vector<int>>& incumbents, bool tighten, bool heuristics) {
            ExactMiqpOptions opt;
            opt.time_limit_s = time_limit;
            opt.tighten = tighten;
            opt.heuristics = heuristics;
            ExactMiqpResult r;
            {
              py::gil_scoped_release release;
              r = SolveExactMiqp(M, x0, incumbents, opt);
            }
            py::dict d;
            d["status"] = MiqpStatusName(r.status);
            d["z"] = r.z.empty() ? py::object(py::none()) : py::object(py::tuple(py::cast(r.z)));
            d["cost"] = r.cost;
            d["bound"] = r.bound;
            d["nodes"] = r.nodes;
            d["solve_time_s"] = r.solve_time_s;
            d["message"] = r.message;
            d["n_binaries"] = r.n_binaries;
            d["n_rows"] = r.n_rows;
            return d;
          },
          py::arg("x0"), py::arg("time_limit") = 0.0,
          py::arg("incumbents") = std::vector<std::vector<int>>{}, py::arg("tighten") = true,
          py::arg("heuristics") = true,
          "solve(x0, time_limit=0, incumbents=[], tighten=True, heuristics=True) -> dict: the "
          "optimal mode sequence of problem (2) at state x0 (size n). time_limit in seconds (0: "
          "none); incumbents: candidate mode sequences (N 0-based modes each) tried first as "
          "upper bounds; tighten: the model tightened by the reachable boxes (False: plain big-M "
          "with domain boxes); heuristics: root relaxation roundings. Keys: status ('optimal', "
          "'infeasible', 'time_limit', 'error'), z (0-based tuple or None), cost (objective "
          "(2a), inf if none), bound (proven lower bound), nodes, solve_time_s (seconds), "
          "message (why, when not optimal), n_binaries, n_rows.")
      .def(
          "reach",
          [](const CondensedMiqpModel& M, const Eigen::VectorXd& x0, const std::vector<int>& prefix,
             int passes) {
            ReachableBoxes b = ComputeReachableBoxes(M, x0, prefix, passes);
            py::list alive, lo, hi;
            for (int t = 0; t < M.N; ++t) {
              py::list a, l, h;
              for (int i = 0; i < M.s; ++i) {
                const bool ok = b.feasible && b.alive[t][i];
                a.append(ok);
                l.append(ok ? py::object(py::cast(b.lo[t][i])) : py::object(py::none()));
                h.append(ok ? py::object(py::cast(b.hi[t][i])) : py::object(py::none()));
              }
              alive.append(a);
              lo.append(l);
              hi.append(h);
            }
            py::dict d;
            d["feasible"] = b.feasible;
            d["alive"] = alive;
            d["lo"] = lo;
            d["hi"] = hi;
            return d;
          },
          py::arg("x0"), py::arg("prefix") = std::vector<int>{}, py::arg("passes") = 8,
          "reach(x0, prefix=[], passes=8) -> dict: the oracle's reachable boxes from state x0 "
          "(size n) over solutions whose first modes are prefix (0-based), after at most passes "
          "forward passes alternating with backward ones (1: forward only); for tests and "
          "diagnostics. Keys: feasible (False proves no solution exists), alive[t][i] (mode i "
          "possible at step t), lo[t][i] / hi[t][i] (box on (x_t, u_t), None where not alive).");
}

}  // namespace modemap
