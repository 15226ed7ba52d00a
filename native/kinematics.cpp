// qpsafe._native: Pinocchio's kinematics, header-only (no link to the wheel's libpinocchio).
#include "kinematics.hpp"

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/multibody.hpp>

#include <stdexcept>

namespace pin = pinocchio;

namespace qpsafe_native {

struct Kinematics::Impl {
  pin::Model model;
  std::unique_ptr<pin::Data> data, mdata;
  std::vector<pin::FrameIndex> fid;
  Eigen::MatrixXd J6;
};

Kinematics::Kinematics() : p_(new Impl) {}
Kinematics::~Kinematics() = default;

static pin::SE3 placement(const double* R, const double* t) {
  return pin::SE3(Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R),
                  Eigen::Map<const Eigen::Vector3d>(t));
}

int Kinematics::add_joint(int parent, const std::string& kind, const double* axis, const double* R, const double* t) {
  auto& m = p_->model;
  pin::SE3 M = placement(R, t);
  Eigen::Vector3d ax = Eigen::Map<const Eigen::Vector3d>(axis);
  std::string name = "joint" + std::to_string(m.njoints);
  pin::JointIndex id;
  if (kind == "RX") id = m.addJoint(parent, pin::JointModelRX(), M, name);
  else if (kind == "RY") id = m.addJoint(parent, pin::JointModelRY(), M, name);
  else if (kind == "RZ") id = m.addJoint(parent, pin::JointModelRZ(), M, name);
  else if (kind == "PX") id = m.addJoint(parent, pin::JointModelPX(), M, name);
  else if (kind == "PY") id = m.addJoint(parent, pin::JointModelPY(), M, name);
  else if (kind == "PZ") id = m.addJoint(parent, pin::JointModelPZ(), M, name);
  else if (kind == "RevoluteUnaligned") id = m.addJoint(parent, pin::JointModelRevoluteUnaligned(ax), M, name);
  else if (kind == "PrismaticUnaligned") id = m.addJoint(parent, pin::JointModelPrismaticUnaligned(ax), M, name);
  else throw std::invalid_argument("qpsafe._native: joint kind " + kind + " is not supported");
  return int(id);
}

int Kinematics::add_frame(int parent_joint, const double* R, const double* t) {
  std::string name = "f" + std::to_string(p_->fid.size());
  p_->fid.push_back(p_->model.addFrame(pin::Frame(name, pin::JointIndex(parent_joint), placement(R, t), pin::OP_FRAME)));
  return int(p_->fid.size()) - 1;
}

void Kinematics::finish() {
  p_->data = std::make_unique<pin::Data>(p_->model);
  p_->mdata = std::make_unique<pin::Data>(p_->model);
  p_->J6 = Eigen::MatrixXd::Zero(6, p_->model.nv);
}

int Kinematics::nq() const { return p_->model.nq == p_->model.nv ? p_->model.nq : -1; }
int Kinematics::frames() const { return int(p_->fid.size()); }

void Kinematics::frame_at(size_t i, Eigen::MatrixX3d& P, std::vector<Eigen::MatrixXd>& J) {
  auto& m = p_->model;
  auto& d = *p_->data;
  const pin::SE3& M = pin::updateFramePlacement(m, d, p_->fid[i]);
  P.row(i) = M.translation().transpose();
  p_->J6.setZero();
  pin::getFrameJacobian(m, d, p_->fid[i], pin::LOCAL_WORLD_ALIGNED, p_->J6);
  J[i] = p_->J6.topRows(3);
}

void Kinematics::full(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::MatrixX3d& P, std::vector<Eigen::MatrixXd>& J) {
  pin::computeJointJacobians(p_->model, *p_->data, q);
  for (size_t i = 0; i < p_->fid.size(); ++i) frame_at(i, P, J);
}

void Kinematics::one(const Eigen::Ref<const Eigen::VectorXd>& q, int i, Eigen::MatrixX3d& P,
                     std::vector<Eigen::MatrixXd>& J) {
  pin::computeJointJacobians(p_->model, *p_->data, q);
  frame_at(size_t(i), P, J);
}

void Kinematics::positions(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::MatrixX3d& P) {
  auto& m = p_->model;
  auto& d = *p_->mdata;
  pin::forwardKinematics(m, d, q);
  for (size_t i = 0; i < p_->fid.size(); ++i) P.row(i) = pin::updateFramePlacement(m, d, p_->fid[i]).translation().transpose();
}

void Kinematics::position_one(const Eigen::Ref<const Eigen::VectorXd>& q, int i, Eigen::MatrixX3d& P) {
  auto& m = p_->model;
  auto& d = *p_->mdata;
  pin::forwardKinematics(m, d, q);
  P.row(i) = pin::updateFramePlacement(m, d, p_->fid[size_t(i)]).translation().transpose();
}

}  // namespace qpsafe_native
