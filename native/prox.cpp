// qpsafe._native: qpsafe.laws.qp.ProxQP.solve on ProxSuite's dense QP, from its headers.
#include "prox.hpp"

#include <proxsuite/proxqp/dense/dense.hpp>

#include <limits>

namespace pqp = proxsuite::proxqp;

namespace qpsafe_native {

struct ProxSolver::Impl {
  int n, n_in, max_iter, max_iter_in;
  double eps_abs;
  std::unique_ptr<pqp::dense::QP<double>> qp;
  bool ready = false;

  void make() {  // ProxQP._make
    qp = std::make_unique<pqp::dense::QP<double>>(n, 0, n_in, true, pqp::HessianType::Dense,
                                                    pqp::DenseBackend::PrimalDualLDLT);
    auto& s = qp->settings;
    s.eps_abs = eps_abs;
    s.eps_rel = 0.0;
    s.max_iter = max_iter;
    s.max_iter_in = max_iter_in;
    s.verbose = false;
    s.compute_timings = false;
    s.initial_guess = pqp::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
    ready = false;
  }
  void cold_solve() {  // ProxQP._cold_solve
    qp->settings.initial_guess = pqp::InitialGuessStatus::NO_INITIAL_GUESS;
    try {
      qp->solve();
    } catch (...) {
      qp->settings.initial_guess = pqp::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
      throw;
    }
    qp->settings.initial_guess = pqp::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
  }
};

static std::string status_name(pqp::QPSolverOutput s) {
  switch (s) {
    case pqp::QPSolverOutput::PROXQP_SOLVED: return "PROXQP_SOLVED";
    case pqp::QPSolverOutput::PROXQP_MAX_ITER_REACHED: return "PROXQP_MAX_ITER_REACHED";
    case pqp::QPSolverOutput::PROXQP_PRIMAL_INFEASIBLE: return "PROXQP_PRIMAL_INFEASIBLE";
    case pqp::QPSolverOutput::PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: return "PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE";
    case pqp::QPSolverOutput::PROXQP_DUAL_INFEASIBLE: return "PROXQP_DUAL_INFEASIBLE";
    case pqp::QPSolverOutput::PROXQP_NOT_RUN: return "PROXQP_NOT_RUN";
  }
  return "unknown";
}

ProxSolver::ProxSolver(int n, int n_in, double eps_abs, int max_iter, int max_iter_in) : p_(new Impl) {
  p_->n = n;
  p_->n_in = n_in;
  p_->eps_abs = eps_abs;
  p_->max_iter = max_iter;
  p_->max_iter_in = max_iter_in;
  p_->make();
}
ProxSolver::~ProxSolver() = default;

ProxSolver::Result ProxSolver::solve(const Eigen::MatrixXd& H, const Eigen::VectorXd& g, const Eigen::MatrixXd& C,
                                     const Eigen::VectorXd& l, const Eigen::VectorXd& u, const Eigen::VectorXd& lb,
                                     const Eigen::VectorXd& ub) {
  auto& P = *p_;
  int iters = 0;
  using proxsuite::nullopt;
  try {
    bool fresh = !P.ready;
    if (fresh) {
      if (P.n_in) P.qp->init(H, g, nullopt, nullopt, C, l, u, lb, ub);
      else P.qp->init(H, g, nullopt, nullopt, nullopt, nullopt, nullopt, lb, ub);
      P.ready = true;
    } else if (P.n_in) {
      P.qp->update(H, g, nullopt, nullopt, C, nullopt, u, lb, ub);
    } else {
      P.qp->update(H, g, nullopt, nullopt, nullopt, nullopt, nullopt, lb, ub);
    }
    if (fresh) P.cold_solve();
    else P.qp->solve();
    iters = int(P.qp->results.info.iter);
    auto st = P.qp->results.info.status;
    if (st == pqp::QPSolverOutput::PROXQP_PRIMAL_INFEASIBLE || st == pqp::QPSolverOutput::PROXQP_DUAL_INFEASIBLE) {
      P.cold_solve();
      iters += int(P.qp->results.info.iter);
    }
  } catch (const std::exception& exc) {
    P.make();
    double nan = std::numeric_limits<double>::quiet_NaN();
    return {Eigen::VectorXd::Constant(P.n, nan), Eigen::VectorXd::Zero(P.n_in + P.n), false,
            std::string("exception: ") + exc.what(), 0};
  }
  auto st = P.qp->results.info.status;
  Result r{P.qp->results.x, P.qp->results.z, st == pqp::QPSolverOutput::PROXQP_SOLVED, status_name(st), iters};
  if (!r.ok) P.make();  // the next tick starts from a new object (ProxQP._make)
  return r;
}

}  // namespace qpsafe_native
