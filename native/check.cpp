// qpsafe._native: the fuzz checker's compiled helpers (qpsafe/fuzz/invariants.py, docs/fuzzing.md).
//
// Not the tick's code: the checker is the oracle the tick is tested against, so these are ports of
// the checker's own functions, not of qpsafe.barriers — its forward kinematics of many poses at once
// (Checker.check_many's screen: Pinocchio's forwardKinematics, each pose in turn) and
// segment_minimum (invariants.segment_minimum: dense samples along a capsule's axis, their Lipschitz
// bound, the zoom on the convex minimum). The same operations in the same order as the numpy, with
// -ffp-contract=off: tests/test_fuzz_rollout.py compares them bit for bit with the Python, which
// stays the reference and the path when the extension is absent.

#include "kinematics.hpp"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <vector>

namespace nb = nanobind;
using qpsafe_native::Kinematics;

namespace {

using Arr1 = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Arr2 = nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Arr3 = nb::ndarray<double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;
using In1 = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;   // read-only inputs
using In2 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

// the checker's frames: the arm's joints (as qpsafe.native adds them) and the frames it reads
class Frames {
 public:
  int add_joint(int parent, const std::string& kind, Arr1 axis, Arr2 R, Arr1 t) {
    return kin_.add_joint(parent, kind, axis.data(), R.data(), t.data());
  }
  int add_frame(int parent_joint, Arr2 R, Arr1 t) { return kin_.add_frame(parent_joint, R.data(), t.data()); }
  void finish() {
    kin_.finish();
    P_.resize(kin_.frames(), 3);
    ready_ = true;
  }
  // X[i, j] = the position of frame j at Q[i] (forwardKinematics, then updateFramePlacement per frame)
  void positions_many(In2 Q, Arr3 X) {
    int n = kin_.nq(), F = kin_.frames();
    if (!ready_) throw std::logic_error("Frames: positions_many before finish");
    size_t T = Q.shape(0);
    if (int(Q.shape(1)) != n || X.shape(0) != T || int(X.shape(1)) != F || X.shape(2) != 3)
      throw std::invalid_argument("Frames.positions_many: Q (T, nq) and X (T, frames, 3)");
    for (size_t i = 0; i < T; ++i) {
      kin_.positions(Eigen::Map<const Eigen::VectorXd>(Q.data() + i * n, n), P_);
      double* x = X.data() + i * F * 3;
      for (int j = 0; j < F; ++j)
        for (int c = 0; c < 3; ++c) x[3 * j + c] = P_(j, c);
    }
  }

 private:
  Kinematics kin_;
  Eigen::MatrixX3d P_;
  bool ready_ = false;
};

// invariants.box_sd at a + x·u: e_c = |p_c − (lo_c + hi_c)·0.5| − (hi_c − lo_c)·0.5, then
// sqrt(Σ max(e_c, 0)²) (numpy's sum over 3: in order) + min(max_c e_c, 0)
double box_sd(const double* a, double x, const double* u, const double* lo, const double* hi) {
  double e[3];
  for (int c = 0; c < 3; ++c) {
    double p = a[c] + x * u[c];
    e[c] = std::abs(p - (lo[c] + hi[c]) * 0.5) - (hi[c] - lo[c]) * 0.5;
  }
  double m0 = std::max(e[0], 0.0), m1 = std::max(e[1], 0.0), m2 = std::max(e[2], 0.0);
  double s = 0.0;
  s += m0 * m0;
  s += m1 * m1;
  s += m2 * m2;
  double mx = std::max(std::max(e[0], e[1]), e[2]);
  return std::sqrt(s) + std::min(mx, 0.0);
}

// invariants.segment_minimum for P segments a→b and boxes: lower and upper (P,); t the samples'
// parameters (np.linspace(0, 1, N)), ``zoom`` the zoom levels
void segment_minimum(In2 A, In2 B, In2 LO, In2 HI, In1 refine, In1 t, int zoom, Arr1 lower, Arr1 upper) {
  size_t P = A.shape(0);
  int N = int(t.shape(0));
  if (N < 2 || B.shape(0) != P || LO.shape(0) != P || HI.shape(0) != P || refine.shape(0) != P ||
      lower.shape(0) != P || upper.shape(0) != P || A.shape(1) != 3 || B.shape(1) != 3 || LO.shape(1) != 3 ||
      HI.shape(1) != 3)
    throw std::invalid_argument("segment_minimum: a, b, lo, hi (P, 3); refine, lower, upper (P,); t (N >= 2,)");
  const double* tt = t.data();
  std::vector<double> s(N), x(N);
  for (size_t i = 0; i < P; ++i) {
    const double* a = A.data() + 3 * i;
    const double* b = B.data() + 3 * i;
    const double* lo = LO.data() + 3 * i;
    const double* hi = HI.data() + 3 * i;
    double u[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
    double L = std::sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
    for (int k = 0; k < N; ++k) s[k] = box_sd(a, tt[k], u, lo, hi);
    double low = (s[0] + s[1]) * 0.5;
    for (int k = 1; k + 1 < N; ++k) low = std::min(low, (s[k] + s[k + 1]) * 0.5);
    low = low - L / double(2 * (N - 1));
    int km = int(std::min_element(s.begin(), s.end()) - s.begin());     // argmin: the first least
    double up = s[km];
    if (low < refine.data()[i]) {
      double left = tt[std::max(km - 1, 0)];
      double width = tt[std::min(km + 1, N - 1)] - tt[std::max(km - 1, 0)];
      double best = up;
      for (int level = 0; level < zoom; ++level) {
        for (int k = 0; k < N; ++k) {
          x[k] = left + width * tt[k];
          s[k] = box_sd(a, x[k], u, lo, hi);
        }
        int kk = int(std::min_element(s.begin(), s.end()) - s.begin());
        best = std::min(best, s[kk]);
        int l = std::max(kk - 1, 0), h = std::min(kk + 1, N - 1);
        left = x[l];
        width = x[h] - x[l];
      }
      up = best;
      low = std::max(low, best - L * width);
    }
    lower.data()[i] = low;
    upper.data()[i] = up;
  }
}

}  // namespace

void bind_check(nb::module_& m) {
  nb::class_<Frames>(m, "Frames")
      .def(nb::init<>())
      .def("add_joint", &Frames::add_joint)
      .def("add_frame", &Frames::add_frame)
      .def("finish", &Frames::finish)
      .def("positions_many", &Frames::positions_many);
  m.def("segment_minimum", &segment_minimum, "qpsafe.fuzz.invariants.segment_minimum in C++ (the same operations)");
}
