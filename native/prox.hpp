// qpsafe._native: ProxSuite's dense QP (its headers) in a translation unit of its own (prox.cpp).
#pragma once
#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>

namespace qpsafe_native {

// qpsafe.laws.qp.ProxQP without the polish: one dense ProxSuite QP made once, init on the first
// solve, then update + a start from the previous result (ProxQP's INITIAL_GUESS); a false
// "infeasible" retried cold in the same tick; a failed solve (or an exception) makes a new object
// for the next tick. No heap allocation per solve: the answer is read in place (x(), z()).
class ProxSolver {
 public:
  ProxSolver(int n, int n_in, double eps_abs, int max_iter, int max_iter_in);
  ~ProxSolver();
  // one of ProxSuite's settings by its name (qpsafe.laws.qp.PROX_SETTINGS, which the Python tick's
  // ProxQP applies too), for this object and every one made after a failure: initial_guess (by
  // InitialGuessStatus name), nb_iterative_refinement, frequence_infeasibility_check,
  // preconditioner_max_iter, compute_preconditioner, default_rho, default_mu_eq, default_mu_in;
  // std::invalid_argument for another name or value
  void set(const std::string& name, const std::string& value);
  // one solve; returns whether ProxSuite reports it solved. x(), z(), status(), iterations() then
  // describe it until the next call (x() is NaN after an exception).
  bool solve(const Eigen::MatrixXd& H, const Eigen::VectorXd& g, const Eigen::MatrixXd& C, const Eigen::VectorXd& l,
             const Eigen::VectorXd& u, const Eigen::VectorXd& lb, const Eigen::VectorXd& ub);
  const Eigen::VectorXd& x() const;
  const Eigen::VectorXd& z() const;
  const std::string& status() const;  // ProxSuite's status name (QPSolverOutput), or "exception: ..."
  int iterations() const;
  // a measurement only (the stage profile, docs/bench.md): ns of the last call's update (or init)
  // and of its solve(s); set only while profiling is on
  bool profile = false;
  std::int64_t update_ns = 0, solve_ns = 0;

 private:
  struct Impl;
  std::unique_ptr<Impl> p_;
};

}  // namespace qpsafe_native
