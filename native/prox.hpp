// qpsafe._native: ProxSuite's dense QP (its headers) in a translation unit of its own (prox.cpp).
#pragma once
#include <Eigen/Core>
#include <memory>
#include <string>

namespace qpsafe_native {

// qpsafe.laws.qp.ProxQP without the polish: one dense ProxSuite QP made once, init on the first
// solve, then update + warm start; a false "infeasible" retried cold in the same tick; a failed
// solve (or an exception) makes a new object for the next tick.
class ProxSolver {
 public:
  ProxSolver(int n, int n_in, double eps_abs, int max_iter, int max_iter_in);
  ~ProxSolver();
  struct Result {
    Eigen::VectorXd x, z;
    bool ok;
    std::string status;  // ProxSuite's status name (QPSolverOutput), or "exception: ..."
    int iterations;
  };
  Result solve(const Eigen::MatrixXd& H, const Eigen::VectorXd& g, const Eigen::MatrixXd& C, const Eigen::VectorXd& l,
               const Eigen::VectorXd& u, const Eigen::VectorXd& lb, const Eigen::VectorXd& ub);

 private:
  struct Impl;
  std::unique_ptr<Impl> p_;
};

}  // namespace qpsafe_native
