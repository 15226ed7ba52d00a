// qpsafe._native: qpsafe.laws.qp.ProxQP.solve on ProxSuite's dense QP, from its headers.
#include "prox.hpp"

#include <proxsuite/proxqp/dense/dense.hpp>

#include <chrono>
#include <limits>

namespace pqp = proxsuite::proxqp;

namespace qpsafe_native {

struct ProxSolver::Impl {
  int n, n_in, max_iter, max_iter_in;
  double eps_abs;
  // ProxSuite's defaults unless set (ProxSolver::set, from qpsafe.laws.qp.PROX_SETTINGS)
  pqp::InitialGuessStatus guess = pqp::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
  int refinement = -1, infeasibility_check = -1, prec_iter = -1, prec = -1;
  double rho = -1, mu_eq = -1, mu_in = -1;
  std::unique_ptr<pqp::dense::QP<double>> qp;
  bool ready = false;
  Eigen::VectorXd x_keep, z_keep;  // the answer of a failed solve, kept past the object's remake
  bool kept = false;
  int iters = 0;
  std::string status;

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
    s.initial_guess = guess;
    if (refinement >= 0) s.nb_iterative_refinement = refinement;
    if (infeasibility_check >= 0) s.frequence_infeasibility_check = infeasibility_check;
    if (prec_iter >= 0) s.preconditioner_max_iter = prec_iter;
    if (prec >= 0) s.compute_preconditioner = prec != 0;
    if (rho >= 0) s.default_rho = rho;
    if (mu_eq >= 0) s.default_mu_eq = mu_eq;
    if (mu_in >= 0) s.default_mu_in = mu_in;
    ready = false;
  }
  void cold_solve() {  // ProxQP._cold_solve
    qp->settings.initial_guess = pqp::InitialGuessStatus::NO_INITIAL_GUESS;
    try {
      qp->solve();
    } catch (...) {
      qp->settings.initial_guess = guess;
      throw;
    }
    qp->settings.initial_guess = guess;
  }
};

static const char* status_name(pqp::QPSolverOutput s) {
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
  p_->x_keep = Eigen::VectorXd::Zero(n);
  p_->z_keep = Eigen::VectorXd::Zero(n_in + n);
  p_->status.reserve(64);
  p_->make();
}
ProxSolver::~ProxSolver() = default;

void ProxSolver::set(const std::string& name, const std::string& value) {
  auto& P = *p_;
  auto whole = [&](int lo) {
    std::size_t end = 0;
    long v = std::stol(value, &end);
    if (end != value.size() || v < lo) throw std::invalid_argument("ProxSuite setting " + name + " = " + value);
    return int(v);
  };
  auto positive = [&]() {
    std::size_t end = 0;
    double v = std::stod(value, &end);
    if (end != value.size() || !(v > 0)) throw std::invalid_argument("ProxSuite setting " + name + " = " + value);
    return v;
  };
  if (name == "initial_guess") {
    if (value == "WARM_START_WITH_PREVIOUS_RESULT") P.guess = pqp::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
    else if (value == "COLD_START_WITH_PREVIOUS_RESULT") P.guess = pqp::InitialGuessStatus::COLD_START_WITH_PREVIOUS_RESULT;
    else if (value == "NO_INITIAL_GUESS") P.guess = pqp::InitialGuessStatus::NO_INITIAL_GUESS;
    else if (value == "EQUALITY_CONSTRAINED_INITIAL_GUESS") P.guess = pqp::InitialGuessStatus::EQUALITY_CONSTRAINED_INITIAL_GUESS;
    else throw std::invalid_argument("ProxSuite setting initial_guess = " + value);
  } else if (name == "nb_iterative_refinement") P.refinement = whole(1);
  else if (name == "frequence_infeasibility_check") P.infeasibility_check = whole(1);
  else if (name == "preconditioner_max_iter") P.prec_iter = whole(0);
  else if (name == "compute_preconditioner") {
    if (value != "True" && value != "False") throw std::invalid_argument("ProxSuite setting " + name + " = " + value);
    P.prec = value == "True";
  } else if (name == "default_rho") P.rho = positive();
  else if (name == "default_mu_eq") P.mu_eq = positive();
  else if (name == "default_mu_in") P.mu_in = positive();
  else throw std::invalid_argument("ProxSuite setting " + name + " is not supported by the native tick");
  P.make();
}

const Eigen::VectorXd& ProxSolver::x() const { return p_->kept ? p_->x_keep : p_->qp->results.x; }
const Eigen::VectorXd& ProxSolver::z() const { return p_->kept ? p_->z_keep : p_->qp->results.z; }
const std::string& ProxSolver::status() const { return p_->status; }
int ProxSolver::iterations() const { return p_->iters; }

bool ProxSolver::solve(const Eigen::MatrixXd& H, const Eigen::VectorXd& g, const Eigen::MatrixXd& C,
                       const Eigen::VectorXd& l, const Eigen::VectorXd& u, const Eigen::VectorXd& lb,
                       const Eigen::VectorXd& ub) {
  using clk = std::chrono::steady_clock;
  auto& P = *p_;
  P.kept = false;
  P.iters = 0;
  using proxsuite::nullopt;
  clk::time_point t0, t1;
  if (profile) t0 = clk::now();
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
    if (profile) t1 = clk::now();
    if (fresh) P.cold_solve();
    else P.qp->solve();
    P.iters = int(P.qp->results.info.iter);
    auto st = P.qp->results.info.status;
    if (st == pqp::QPSolverOutput::PROXQP_PRIMAL_INFEASIBLE || st == pqp::QPSolverOutput::PROXQP_DUAL_INFEASIBLE) {
      P.cold_solve();
      P.iters += int(P.qp->results.info.iter);
    }
  } catch (const std::exception& exc) {
    P.make();
    P.x_keep.setConstant(std::numeric_limits<double>::quiet_NaN());
    P.z_keep.setZero();
    P.kept = true;
    P.status = std::string("exception: ") + exc.what();
    P.iters = 0;
    if (profile) update_ns = solve_ns = 0;
    return false;
  }
  if (profile) {
    auto t2 = clk::now();
    update_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(t1 - t0).count();
    solve_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(t2 - t1).count();
  }
  auto st = P.qp->results.info.status;
  P.status = status_name(st);
  bool ok = st == pqp::QPSolverOutput::PROXQP_SOLVED;
  if (!ok) {  // the next tick starts from a new object (ProxQP._make); this answer outlives it
    P.x_keep = P.qp->results.x;
    P.z_keep = P.qp->results.z;
    P.kept = true;
    P.make();
  }
  return ok;
}

}  // namespace qpsafe_native
