// qpsafe._native: the arm's kinematics through Pinocchio (header-only), in a translation unit of its
// own (kinematics.cpp) so that the tick's logic recompiles without Pinocchio's templates.
#pragma once
#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

namespace qpsafe_native {

class Kinematics {
 public:
  Kinematics();
  ~Kinematics();
  // a joint as the Python model has it: kind RX, RY, RZ, PX, PY, PZ, RevoluteUnaligned,
  // PrismaticUnaligned; R row-major (3×3), t (3); returns its Pinocchio index
  int add_joint(int parent, const std::string& kind, const double* axis, const double* R, const double* t);
  // a frame the barriers read: its parent joint and placement; returns its row (0, 1, ...)
  int add_frame(int parent_joint, const double* R, const double* t);
  void finish();
  int nq() const;
  int frames() const;
  // qpsafe.arm.Arm.kinematics: computeJointJacobians, per frame its placement and the top three
  // rows of its LOCAL_WORLD_ALIGNED Jacobian
  void full(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::MatrixX3d& P, std::vector<Eigen::MatrixXd>& J);
  // the same for row i alone (paper mode reads the endpoint only): the other rows are left as they were
  void one(const Eigen::Ref<const Eigen::VectorXd>& q, int i, Eigen::MatrixX3d& P, std::vector<Eigen::MatrixXd>& J);
  // qpsafe.qpmode.QPMode.positions: forwardKinematics with the monitor's own data
  void positions(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::MatrixX3d& P);
  // the same for row i alone (the fuzz plant's measured endpoint): the other rows are left as they were
  void position_one(const Eigen::Ref<const Eigen::VectorXd>& q, int i, Eigen::MatrixX3d& P);

 private:
  struct Impl;
  std::unique_ptr<Impl> p_;
  void frame_at(size_t i, Eigen::MatrixX3d& P, std::vector<Eigen::MatrixXd>& J);  // after computeJointJacobians
};

}  // namespace qpsafe_native
