// qpsafe._native: QP mode's tick in C++ (docs/native.md).
//
// A port of qpsafe.qpmode.QPMode.tick — kinematics (Pinocchio, header-only), the
// barriers' rows (qpsafe/barriers), the eq. 9 shortcut, ProxSuite's dense QP with qpsafe.laws.qp's
// settings and polish, the monitor's row check in row_holds' operation order, the path check
// (QPMode._clear, proofs/Sampling.v paired_samples_clear), the fallback (QPMode._largest_scale) and
// recovery (QPMode._recovery: the barrier QP's answer under the proven rows, the proven-row retreat,
// the recovery rows and their candidates, the stop). Every ported function names its Python home;
// the Python tick is the reference: the differential test (qpsafe.native.diff, tests/test_native.py)
// compares rows and verdicts bit for bit. A dt above the monitor's range, and an unsafe state with
// dt below its dt_min or a distance clamped up (recovery's refusals), are the stop (REFUSED below,
// worded by qpsafe.qpmode.refusal). Paper mode hands a non-finite command back (DELEGATE).
//
// Built with -O3 -ffp-contract=off and no fast-math: every product and sum is one correctly rounded
// binary64 operation in the order written (the row check's order is what proofs/ bind).

#include "kinematics.hpp"
#include "prox.hpp"

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/SVD>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdint>
#include <charconv>
#include <cmath>
#include <limits>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace nb = nanobind;
using qpsafe_native::Kinematics;
using qpsafe_native::ProxSolver;

using Vec = Eigen::VectorXd;
using Mat = Eigen::MatrixXd;
using RMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Arr1 = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Arr2 = nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Arr3 = nb::ndarray<double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;
using Bool1 = nb::ndarray<bool, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

static constexpr double NaN = std::numeric_limits<double>::quiet_NaN();
static constexpr double Inf = std::numeric_limits<double>::infinity();

// tick paths (qpsafe/native.py maps them to QPOutcome.path)
// REFUSED: the stop of a tick the monitor cannot certify (why: "dt_max", "dt_min" or "deep", which
// qpsafe.qpmode.refusal words, with the tick's dt)
enum Path : int { QP = 0, FALLBACK = 1, DELEGATE = 2, RECOVERY = 3, STOP = 4, REFUSED = 5 };

// qpsafe.qpmode constants
static constexpr int BISECTIONS = 10;
static constexpr int PATH_PIECES = 64;
static constexpr int HALVINGS = 60;
static constexpr double TIGHTEN = 1e-9;   // qpsafe.laws.qp.TIGHTEN
static constexpr double QP_INF = 1e20;    // qpsafe.laws.qp.INF
static constexpr int INNER_ITERATIONS = 10;
static constexpr double ROUNDING = 1e-12; // qpsafe.barriers.segment_box.ROUNDING
static constexpr double END_T = 1e-9;     // qpsafe.barriers.capsule.END_T
static constexpr double TOUCH = 1e-9;     // qpsafe.barriers.segment_box.TOUCH

static const std::string UNCONSTRAINED = "unconstrained optimum (eq. 9), solver not called";
static constexpr double POLISH_DUAL_TOL = 1e-10;  // qpsafe.laws.qp.POLISH_DUAL_TOL
// qpsafe.laws.qp.LAST_ACTIVE_SET: a solve answered from the last certified solve's active set
static const std::string LAST_ACTIVE_SET =
    "optimum reached from the last solve's active set (KKT conditions checked), solver not called";
static constexpr int SET_CHANGES = 32;  // qpsafe.laws.qp.SET_CHANGES
static constexpr double PRIMAL_TOL = 1e-13;  // qpsafe.laws.qp.PRIMAL_TOL
// the KKT systems' buffers hold at most 2·KKT_MAX_JOINTS rows (n + k, k ≤ n): fixed capacity, no
// allocation per solve (qpsafe.native.unsupported refuses an arm with more joints)
static constexpr int KKT_MAX_JOINTS = 16;
using KMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 2 * KKT_MAX_JOINTS, 2 * KKT_MAX_JOINTS>;
using KVec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 2 * KKT_MAX_JOINTS, 1>;

// The stage profile (docs/bench.md "where the microseconds go"): wall ns per stage summed over the
// ticks since it was turned on. A measurement only, off unless Tick.profile(True): no decision of
// the tick reads a clock. Nested stages ("of which") are also inside their parent's time.
enum Stage : int {
  ST_TICK, ST_KIN, ST_ROWS, ST_EVAL, ST_COST, ST_SHORTCUT, ST_LAST_SET, ST_PROX, ST_PROX_UPDATE, ST_PROX_SOLVE, ST_POLISH,
  ST_ACCEPT, ST_CLEAR, ST_FALLBACK, ST_RECOVERY, ST_N
};
static const char* STAGE_NAMES[ST_N] = {
  "tick (C++, all)", "kinematics (FK, J of every frame)", "barrier rows", "distances, h, range check",
  "cost and bounds", "eq. 9 shortcut (Cholesky, row check)", "from the last active set (dual steps, KKT check)", "ProxSuite (prox.cpp)", "of which update",
  "of which solve", "polish", "monitor: row check", "monitor: path check", "fallback: largest safe scale",
  "recovery (true clearances, proven rows, candidates)"};
using Clock = std::chrono::steady_clock;

struct Constants {  // qpsafe.monitor.MonitorConstants (proofs/constants.toml)
  double eps, g_abs_max, qdot_abs_max, dt_min, dt_max, d_abs_max, m_min, m_max, gamma_min, gamma_max;
  int max_terms;
};

// numpy semantics the Python code relies on -------------------------------------------------------
// np.argmax / np.argmin: the first extreme, the first NaN if any
template <class F>
static int arg_first(const double* v, int n, F better) {
  int best = 0;
  if (std::isnan(v[0])) return 0;
  for (int i = 1; i < n; ++i) {
    if (std::isnan(v[i])) return i;
    if (better(v[i], v[best])) best = i;
  }
  return best;
}
static int argmax(const double* v, int n) { return arg_first(v, n, [](double a, double b) { return a > b; }); }
static int argmin(const double* v, int n) { return arg_first(v, n, [](double a, double b) { return a < b; }); }
// np.maximum / np.minimum propagate NaN
static double npmax(double a, double b) { return (a >= b || std::isnan(a)) ? a : b; }
static double npmin(double a, double b) { return (a <= b || std::isnan(a)) ? a : b; }
// np.sort of 8 values: ascending, NaN last (insertion sort: 8 values, no call into std::sort)
static void sort8(double* v) {
  for (int i = 1; i < 8; ++i) {
    double x = v[i];
    int j = i - 1;
    while (j >= 0 && (x < v[j] || (std::isnan(v[j]) && !std::isnan(x)))) {
      v[j + 1] = v[j];
      --j;
    }
    v[j + 1] = x;
  }
}
// np.min / np.max of an array: NaN if any
static double vmin(const double* v, int n) {
  double m = Inf;
  for (int i = 0; i < n; ++i) {
    if (std::isnan(v[i])) return NaN;
    if (v[i] < m) m = v[i];
  }
  return m;
}
static double vmaxv(const double* v, int n) {
  double m = -Inf;
  for (int i = 0; i < n; ++i) {
    if (std::isnan(v[i])) return NaN;
    if (v[i] > m) m = v[i];
  }
  return m;
}

// qpsafe.monitor.row_holds, the proven row check (proofs/Monitor.v monitor_row_sound_constants):
// accept iff fl((Σ g_i q̇_i) dt) ≤ fl(γ (d − m)) − eps, the sum from 0.0 left to right. Every row
// check of this file is this function or its per-row twin Tick::lhs (the same operations, in order).
static bool row_holds(const double* g, const double* qdot, int n, double dt, double d, double m, double gamma,
                      double eps) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) s = s + g[i] * qdot[i];
  double lhs = s * dt;
  double rhs = gamma * (d - m);
  return lhs <= rhs - eps;
}

// qpsafe.barriers.segment_box.segment_box, one pair --------------------------------------------------
struct SegBox {
  double distance, t;
  double w[3], normal[3];
};

static void face_gaps(const double* p, const double* lo, const double* hi, double* out) {
  for (int c = 0; c < 3; ++c) {
    out[2 * c] = p[c] - hi[c];
    out[2 * c + 1] = lo[c] - p[c];
  }
}

static SegBox segment_box(const double* a, const double* b, const double* lo, const double* hi) {
  SegBox r;
  double u[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
  double t;
  bool finite = true;
  for (int c = 0; c < 3; ++c)
    if (!std::isfinite(a[c]) || !std::isfinite(lo[c]) || !std::isfinite(hi[c])) finite = false;
  double w[3], cw[3], d2 = 0.0;
  auto at = [&](double tt) {        // the witness a + tt·u, its offset from the box and its squared length
    for (int c = 0; c < 3; ++c) {
      w[c] = a[c] + tt * u[c];
      cw[c] = w[c] - npmin(npmax(w[c], lo[c]), hi[c]);
    }
    d2 = (cw[0] * cw[0] + cw[2] * cw[2]) + cw[1] * cw[1];   // np.einsum's order on 3 terms
  };
  if (finite && u[0] == 0.0 && u[1] == 0.0 && u[2] == 0.0) {
    // a point (a capsule's own-normal end rows): every s(t) below is ±0, so the search takes its first
    // candidate, t = +0.0 — the same t without the search
    t = 0.0;
    at(t);
  } else {
  double ts[8] = {0, 0, 0, 0, 0, 0, 0, 1.0};
  for (int c = 0; c < 3; ++c) {
    if (u[c] != 0.0) {
      ts[1 + c] = (lo[c] - a[c]) / u[c];
      ts[4 + c] = (hi[c] - a[c]) / u[c];
    }
  }
  for (double& v : ts) v = npmin(npmax(v, 0.0), 1.0);
  sort8(ts);
  double s[8], dk[8];
  for (int k = 0; k < 8; ++k) {
    double off[3];
    for (int c = 0; c < 3; ++c) {
      double pt = a[c] + ts[k] * u[c];
      off[c] = pt - npmin(npmax(pt, lo[c]), hi[c]);
    }
    s[k] = (off[0] * u[0] + off[2] * u[2]) + off[1] * u[1];  // np.einsum's order on 3 terms
    dk[k] = (off[0] * off[0] + off[2] * off[2]) + off[1] * off[1];
  }
  int k = 7;
  if (s[7] >= 0.0)
    for (int j = 0; j < 8; ++j)
      if (s[j] >= 0.0) { k = j; break; }
  int km = std::max(k - 1, 0);
  double s0 = s[km], s1 = s[k], t0 = ts[km], t1 = ts[k];
  t = t1;
  if (k > 0 && s1 > s0) t = t0 - (s0 * (t1 - t0)) / (s1 - s0);
  t = npmin(npmax(t, t0), t1);
  at(t);
  // the first breakpoint strictly nearer the box than a + t·u wins (segment_box.py)
  int kb = argmin(dk, 8);
  if (dk[kb] < d2) {
    t = ts[kb];
    at(t);
  }
  }
  double distance = std::sqrt(d2);
  bool apart = distance > TOUCH;
  if (!apart) {  // _meets: the 1-D linear programme over the 17 candidates
    double alpha[6], beta[6] = {u[0], -u[0], u[1], -u[1], u[2], -u[2]};
    face_gaps(a, lo, hi, alpha);
    double cand[17] = {0.0, 1.0};
    int i = 2;
    for (int j = 0; j < 6; ++j)
      for (int kk = j + 1; kk < 6; ++kk, ++i) {
        double den = beta[kk] - beta[j];
        cand[i] = den != 0.0 ? (alpha[j] - alpha[kk]) / den : 0.0;
      }
    double gval[17];
    for (int c = 0; c < 17; ++c) {
      cand[c] = npmin(npmax(cand[c], 0.0), 1.0);
      double e[6];
      for (int f = 0; f < 6; ++f) e[f] = alpha[f] + beta[f] * cand[c];
      gval[c] = vmaxv(e, 6);
    }
    int best = argmin(gval, 17);
    distance = gval[best];
    t = cand[best];
    for (int c = 0; c < 3; ++c) w[c] = a[c] + t * u[c];
  }
  double g6[6];
  face_gaps(w, lo, hi, g6);
  int f = argmax(g6, 6);
  for (int c = 0; c < 3; ++c) r.normal[c] = 0.0;
  r.normal[f >> 1] = (f & 1) ? -1.0 : 1.0;
  if (apart)
    for (int c = 0; c < 3; ++c) r.normal[c] = cw[c] / distance;
  r.distance = distance;
  r.t = t;
  for (int c = 0; c < 3; ++c) r.w[c] = w[c];
  return r;
}

// the barriers (qpsafe/barriers): rows and true clearances -----------------------------------------
struct Barrier {
  enum Kind { WORKSPACE, KEEPOUT, CAPSULE } kind;
  int row0 = 0, rows = 0, pair0 = 0, pairs = 0;
  // WORKSPACE: pts (frame rows), lo/hi (3), radius per point
  // KEEPOUT:   pts, boxes lo/hi (K×3), radius per (point, box)
  // CAPSULE:   fa/fb per pair (frame rows), lo/hi per pair, radius per pair
  std::vector<int> pts, fa, fb;
  std::vector<double> lo, hi, radius;
  int K = 0;
};

class Tick {
 public:
  Tick(int n, Constants c) : n_(n), c_(c) {
    if (n < 1 || n > KKT_MAX_JOINTS)
      throw std::invalid_argument("qpsafe._native: an arm of 1 to " + std::to_string(KKT_MAX_JOINTS) + " joints");
  }

  // the stage profile (a measurement only): on/off, and per stage (name, calls, total ns)
  void set_profile(bool on) {
    prof_ = on;
    if (solver_) solver_->profile = on;
    prof_ns_.fill(0);
    prof_calls_.fill(0);
  }
  std::vector<std::tuple<std::string, long long, long long>> profile() const {
    std::vector<std::tuple<std::string, long long, long long>> out;
    for (int i = 0; i < ST_N; ++i) out.emplace_back(STAGE_NAMES[i], (long long)prof_calls_[i], (long long)prof_ns_[i]);
    return out;
  }

  // -- the model: Pinocchio joints and frames as the Python model has them ---------------------------
  int add_joint(int parent, const std::string& kind, Arr1 axis, Arr2 R, Arr1 t) {
    return kin_.add_joint(parent, kind, axis.data(), R.data(), t.data());
  }

  // a frame the barriers read (row i of P and J, in QPMode.frames order)
  int add_frame(int parent_joint, Arr2 R, Arr1 t) { return kin_.add_frame(parent_joint, R.data(), t.data()); }

  void add_workspace(std::vector<int> pts, Arr1 lo, Arr1 hi, std::vector<double> radius) {
    Barrier b;
    b.kind = Barrier::WORKSPACE;
    b.pts = pts;
    b.lo.assign(lo.data(), lo.data() + 3);
    b.hi.assign(hi.data(), hi.data() + 3);
    b.radius = radius;
    b.rows = 6 * int(pts.size());
    b.pairs = int(pts.size());
    push(b);
  }

  void add_keepout(std::vector<int> pts, Arr2 lo, Arr2 hi, std::vector<double> radius) {
    Barrier b;
    b.kind = Barrier::KEEPOUT;
    b.pts = pts;
    b.K = int(lo.shape(0));
    b.lo.assign(lo.data(), lo.data() + 3 * b.K);
    b.hi.assign(hi.data(), hi.data() + 3 * b.K);
    b.radius = radius;
    b.rows = b.pairs = int(pts.size()) * b.K;
    push(b);
  }

  void add_capsules(std::vector<int> fa, std::vector<int> fb, Arr2 lo, Arr2 hi, std::vector<double> radius) {
    Barrier b;
    b.kind = Barrier::CAPSULE;
    b.fa = fa;
    b.fb = fb;
    int P = int(fa.size());
    b.lo.assign(lo.data(), lo.data() + 3 * P);
    b.hi.assign(hi.data(), hi.data() + 3 * P);
    b.radius = radius;
    b.pairs = P;
    b.rows = 3 * P;
    push(b);
  }

  // QPMode's fixed data: every array as QPMode.__init__ made it
  void finish(Arr1 q_min, Arr1 q_max, Arr1 M, Arr1 radius, Arr1 reach_w, Arr1 vmax, Arr1 vbox, Arr1 vlim,
              double gamma, double damping, double joint_margin, bool m_ok, int end_row, double eps_abs,
              int max_iter, bool polish, double orientation_weight) {
    int n = n_;
    kin_.finish();
    if (kin_.nq() != n) throw std::invalid_argument("qpsafe._native: model nq != n");
    auto cp = [](Arr1 a) { return Vec(Eigen::Map<const Vec>(a.data(), a.shape(0))); };
    qmin_ = cp(q_min);
    qmax_ = cp(q_max);
    M_ = cp(M);
    radius_ = cp(radius);
    reach_w_ = cp(reach_w);
    vmax_ = cp(vmax);
    vbox_ = cp(vbox);
    vlim_ = cp(vlim);
    gamma_ = gamma;
    damping_ = damping;
    mj_ = joint_margin;
    m_ok_ = m_ok;
    end_ = end_row;
    eps_abs_ = eps_abs;
    max_iter_ = max_iter;
    polish_ = polish;
    orientation_weight_ = orientation_weight;
    R_ = R_sum_;
    int F = kin_.frames();
    if (M_.size() != R_ + 2 * n || radius_.size() != R_) throw std::invalid_argument("qpsafe._native: row sizes");
    P_.resize(F, 3);
    J_.assign(F, Mat::Zero(3, n));
    Pm_.resize(F, 3);
    G_ = RMat::Zero(R_, n);
    D_ = Vec::Zero(R_ + 2 * n);
    h_ = Vec::Zero(R_ + 2 * n);
    hm_ = Vec::Zero(R_ + 2 * n);
    L_ = Vec::Zero(R_ + 2 * n);
    H_ = Mat::Zero(n, n);
    g_ = Vec::Zero(n);
    u_ = Vec::Zero(R_);
    ub_ = Vec::Zero(n);
    lb_ = Vec::Zero(n);
    l_ = Vec::Constant(R_, -QP_INF);
    samples_ = Vec::Zero(Eigen::Index(PATH_PIECES + 1) * P_sum_);
    have_.assign(PATH_PIECES + 1, 0);
    c0_ = Vec::Zero(P_sum_);
    ok0_.assign(P_sum_, 0);
    qs_ = x_ = xs_ = xp_ = Vec::Zero(n);
    Cx_ = Vec::Zero(R_);
    Gc_ = Mat::Zero(R_, n);
    act_.reserve(R_);
    up_.reserve(n);
    lo_.reserve(n);
    llt_ = Eigen::LLT<Mat>(n);
    solver_ = std::make_unique<ProxSolver>(n, R_, eps_abs_, max_iter_, INNER_ITERATIONS);
    solver_->profile = prof_;
    ready_ = true;
  }

  int rows() const { return R_; }
  int pairs() const { return P_sum_; }

  // one of ProxSuite's settings by name (qpsafe.laws.qp.PROX_SETTINGS: ProxSolver::set), after finish
  void solver_setting(const std::string& name, const std::string& value) {
    if (!solver_) throw std::logic_error("qpsafe._native: solver_setting before finish");
    solver_->set(name, value);
  }

  // recovery's set-up (QPMode._recovery): K = curvature_bound(reach_w), the face rows' labels,
  // RECOVERY_HALVINGS, RETREAT_BISECTIONS and PUSH_ROOM (qpsafe.qpmode), after finish
  void set_recovery(double K, std::vector<std::string> labels, int recovery_halvings, int retreat_bisections,
                    double push_room) {
    if (!ready_) throw std::logic_error("qpsafe._native: set_recovery before finish");
    if (int(labels.size()) != R_) throw std::invalid_argument("qpsafe._native: one label per face row");
    if (recovery_halvings < 1 || retreat_bisections < 0) throw std::invalid_argument("qpsafe._native: recovery counts");
    int n = n_, NR = R_ + 2 * n;
    curvature_ = K;
    labels_ = std::move(labels);
    recovery_halvings_ = recovery_halvings;
    retreat_bisections_ = retreat_bisections;
    push_room_ = push_room;
    zero_ok_.assign(NR, 1);
    hmr_ = Vec::Zero(NR);
    Hr_ = Mat::Zero(n, n);          // the retreat's cost, constant (solve_with swaps it in and back)
    for (int i = 0; i < n; ++i) Hr_(i, i) = reach_w_[i] * reach_w_[i] + damping_ * damping_;
    u2_ = u3_ = Vec::Zero(R_);
    gr_ = ub2_ = lb2_ = xq_ = x2_ = push_ = rvs_ = Vec::Zero(n);
    A_ = Mat::Zero(NR, n);          // the push's rows, zero-padded to NR (no allocation per tick)
    pushb_ = Vec::Zero(NR);
    svd_ = Eigen::JacobiSVD<Mat>(NR, n, Eigen::ComputeThinU | Eigen::ComputeThinV);
    why_.reserve(256);
    for (Vec& v : cv_) v = Vec::Zero(n);
    recovery_ready_ = true;
  }

  // the record's planar-element distances d_e(p) = b_e − v̂_e·p (qpsafe.fixtures.Planes.distance),
  // appended to a tick's output. Every v̂_e of a box face is ± an axis unit vector, so v̂_e·p is
  // exact in any summation order and d_e one rounding: numpy's value, bit for bit (refused otherwise)
  void set_planes(Arr2 vhat, Arr1 b) {
    int F = int(b.shape(0));
    if (int(vhat.shape(0)) != F || vhat.shape(1) != 3) throw std::invalid_argument("set_planes: vhat (F, 3), b (F,)");
    plane_axis_.assign(F, 0);
    plane_sign_.assign(F, 0.0);
    plane_b_.assign(b.data(), b.data() + F);
    for (int e = 0; e < F; ++e) {
      int nz = 0;
      for (int c = 0; c < 3; ++c) {
        double v = vhat.data()[3 * e + c];
        if (v == 0.0) continue;
        if (v != 1.0 && v != -1.0) throw std::invalid_argument("set_planes: a face normal that is not an axis");
        plane_axis_[e] = c;
        plane_sign_[e] = v;
        ++nz;
      }
      if (nz != 1) throw std::invalid_argument("set_planes: a face normal that is not an axis");
    }
  }
  int out_size() const { return n_ + 9 + int(plane_b_.size()); }

  // -- paper mode: SafetyController's paper branch (qpsafe/controller.py) --------------------------
  // eq. 10-12 over the planar elements (qpsafe.laws.paper.paper_velocity), eq. 8 with eq. 9
  // (qpsafe.laws.resolved_rate.joint_velocity, λ > 0), the joint limits (qpsafe.limits). The same
  // operations in the same order as the Python; the 3×3 solve (LU with partial pivoting, LAPACK's
  // gesv in numpy) and the BLAS products may round differently: commands agree to ~1e-15, the
  // distances, α and the flags bit for bit (tests/test_native_paper.py). ``lo``/``hi``: each
  // element's footprint (Planes.lo, Planes.hi), after set_planes.
  void set_paper(Arr2 lo, Arr2 hi, double d_star, double d_c, double speed, double damping, Arr1 vmax) {
    int F = int(plane_b_.size());
    if (int(lo.shape(0)) != F || int(hi.shape(0)) != F || lo.shape(1) != 3 || hi.shape(1) != 3)
      throw std::invalid_argument("set_paper: footprints (F, 3) after set_planes");
    if (!(damping > 0.0)) throw std::invalid_argument("set_paper: λ > 0 (eq. 5's pseudo-inverse is the Python tick's)");
    if (int(vmax.shape(0)) != n_) throw std::invalid_argument("set_paper: vmax (n,)");
    foot_lo_.assign(lo.data(), lo.data() + 3 * F);
    foot_hi_.assign(hi.data(), hi.data() + 3 * F);
    d_star_ = d_star;
    d_c_ = d_c;
    push_speed_ = speed;
    paper_damping_ = damping;
    paper_vmax_ = Vec(Eigen::Map<const Vec>(vmax.data(), n_));
    gain_.assign(F, 0.0);
    paper_ready_ = true;
  }
  // ``out``: q̇ (n) | p (3) | J q̇ (3) | V_cmd of eq. 12 (3) | a copy of v (3) | d_e (F);
  // ``flags``: slowing (F) | pushing (F) | position-clamped (n). Returns (code, velocity scale):
  // code 0, or DELEGATE where the Python tick answers (a non-finite command: it stops there)
  std::tuple<int, double> paper(Arr1 q_in, Arr1 v_in, double dt, Arr1 out_a, Bool1 flags_a) {
    int n = n_, F = int(plane_b_.size());
    if (!paper_ready_ || !ready_) throw std::logic_error("qpsafe._native: paper before set_paper");
    if (int(out_a.shape(0)) != n + 12 + F || int(flags_a.shape(0)) != 2 * F + n)
      throw std::invalid_argument("qpsafe._native: paper output of the wrong size");
    return paper_body(q_in.data(), v_in.data(), dt, out_a.data(), flags_a.data());
  }

  // -- the fuzz plant's closed loop (qpsafe.fuzz.plant.Plant.tick; qpsafe/fuzz/rollout.py) ----------
  // Up to T ticks from the true pose Q[0], each from row k of ``draws`` (rng.random(2 + 2n), drawn
  // in Plant.tick's order): u = 2·draws[0] − 1, w = 2·draws[1] − 1, r = draws[2 : 2 + n],
  // e = 2·draws[2 + n :] − 1 (numpy's uniform(−1, 1) is −1 + 2·next_double), then, the same
  // operations in the same order as the Python,
  //   dt = (1 + jitter·u)/rate,  hold = dt·(1 + hold_error·w),  q̂ = q + noise·e,
  //   v = Segment.command(h(q̂)),  q̇ = this tick (QP: tick_body; paper: paper_body) at (q̂, v, dt),
  //   q ← q + (hold·(1 − tracking·r))·q̇.
  // ``seg``: rate, jitter, hold_error, tracking, noise, v (3), target (3), gain, cap, has_target.
  // ``lim``: the controller's joint range for its input check (SafetyController._q_lo, _q_hi:
  // n each) and its max_input_speed. Per tick: QM (q̂), V (v), DT, HOLD, Q[k + 1]; OUT the tick's
  // buffer (tick_out's, or paper's q̇ | p | J q̇ | V_cmd | v | d_e) and FL paper's flags; SC: the
  // fallback scale s (paper: the velocity scale), iterations, min slack, solve seconds, path code.
  // Returns (ticks done, why it stopped, solver statuses, whys): 0 all T done; 1 tick k is not run
  // here — the controller's input check would not pass it as is (a dt that is not finite and > 0,
  // a pose out of range, a non-finite command or one at or above its speed limit within 1e-12),
  // paper mode handed it back, or the tick threw (never expected): the caller runs it through
  // SafetyController.step, which answers as the controller does; 3 tick k ran and its q̇ is not
  // finite (the controller's stop), QM, V, DT and HOLD of tick k filled. (2, once the hand-back of
  // recovery to the Python tick, is no longer used: the QP tick answers every tick itself.)
  using Rolled = std::tuple<int, int, std::vector<std::string>, std::vector<std::string>>;
  Rolled rollout(bool paper_mode, Arr2 draws, Arr1 seg, Arr1 lim, Arr2 Q, Arr2 QM, Arr2 V, Arr1 DT, Arr1 HOLD,
                 Arr2 OUT, nb::ndarray<bool, nb::ndim<2>, nb::c_contig, nb::device::cpu> FL, Arr2 SC) {
    int n = n_, F = int(plane_b_.size());
    int T = int(draws.shape(0));
    if (!ready_ || (paper_mode && !paper_ready_)) throw std::logic_error("qpsafe._native: rollout before finish/set_paper");
    int W = std::max(out_size(), n + 12 + F);
    if (int(draws.shape(1)) != 2 + 2 * n || seg.shape(0) != 14 || int(lim.shape(0)) != 2 * n + 1 ||
        int(Q.shape(0)) != T + 1 || int(Q.shape(1)) != n || int(QM.shape(0)) != T || int(QM.shape(1)) != n ||
        int(V.shape(0)) != T || V.shape(1) != 3 || int(DT.shape(0)) != T || int(HOLD.shape(0)) != T ||
        int(OUT.shape(0)) != T || int(OUT.shape(1)) != W || int(FL.shape(0)) != T || int(FL.shape(1)) != 2 * F + n ||
        int(SC.shape(0)) != T || SC.shape(1) != 5)
      throw std::invalid_argument("qpsafe._native: rollout buffers of the wrong shape");
    const double* sg = seg.data();
    const double rate = sg[0], jitter = sg[1], hold_error = sg[2], tracking = sg[3], noise = sg[4];
    const double* v0 = sg + 5;
    const double* target = sg + 8;
    const double gain = sg[11], cap = sg[12];
    const bool has_target = sg[13] != 0.0;
    const double* q_lo = lim.data();
    const double* q_hi = lim.data() + n;
    const double v_in_max = lim.data()[2 * n];
    std::vector<std::string> statuses, whys;
    statuses.reserve(T);
    whys.reserve(T);
    for (int k = 0; k < T; ++k) {
      const double* dr = draws.data() + size_t(k) * (2 + 2 * n);
      const double* q = Q.data() + size_t(k) * n;
      double* qm = QM.data() + size_t(k) * n;
      double* v = V.data() + size_t(k) * 3;
      double u = -1.0 + 2.0 * dr[0], w = -1.0 + 2.0 * dr[1];
      double dt = (1.0 + jitter * u) / rate;
      double hold = dt * (1.0 + hold_error * w);
      DT.data()[k] = dt;
      HOLD.data()[k] = hold;
      bool ok = std::isfinite(dt) && dt > 0.0;                   // the controller refuses any other dt
      if (!ok) return {k, 1, statuses, whys};
      for (int j = 0; j < n; ++j) {
        qm[j] = q[j] + noise * (-1.0 + 2.0 * dr[2 + n + j]);
        ok = ok && q_lo[j] <= qm[j] && qm[j] <= q_hi[j];       // in range (and so finite)
      }
      if (!ok) return {k, 1, statuses, whys};
      Eigen::Map<const Vec> qmv(qm, n);
      kin_.position_one(qmv, end_, Pm_);                         // the plant's h(q̂): forwardKinematics
      double p[3] = {Pm_(end_, 0), Pm_(end_, 1), Pm_(end_, 2)};
      for (int c = 0; c < 3; ++c) v[c] = has_target ? v0[c] + gain * (target[c] - p[c]) : v0[c];
      if (cap > 0.0) {                                           // Segment.command's cap (np.linalg.norm)
        double nv = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        if (nv > cap)
          for (int c = 0; c < 3; ++c) v[c] = v[c] * (cap / nv);
      }
      bool vfin = std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]);
      double speed = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
      if (!vfin || !(speed < v_in_max * (1.0 - 1e-12))) return {k, 1, statuses, whys};   // (the controller decides)
      double* out = OUT.data() + size_t(k) * W;
      double* sc = SC.data() + size_t(k) * 5;
      try {   // (never expected) an exception: the Python plant reruns the tick, the controller answers it
      if (paper_mode) {
        auto [code, scale] = paper_body(qm, v, dt, out, FL.data() + size_t(k) * (2 * F + n));
        if (code != 0) return {k, 1, statuses, whys};
        sc[0] = scale;
        sc[1] = 0.0;
        sc[2] = NaN;
        sc[3] = 0.0;
        sc[4] = 0.0;
        statuses.emplace_back();
        whys.emplace_back();
      } else {
        Answer a = tick_out(qm, v, dt, nullptr, nullptr, nullptr, out);
        int code = std::get<0>(a);
        bool fin = true;
        for (int j = 0; j < n; ++j) fin = fin && std::isfinite(out[j]);
        if (!fin) return {k, 3, statuses, whys};
        sc[0] = std::get<1>(a);
        sc[1] = double(std::get<3>(a));
        sc[2] = std::get<4>(a);
        sc[3] = std::get<6>(a);
        sc[4] = double(code);
        statuses.push_back(std::get<2>(a));
        whys.push_back(std::get<5>(a));
      }
      } catch (const std::exception&) {
        return {k, 1, statuses, whys};
      }
      double* qn = Q.data() + size_t(k + 1) * n;
      for (int j = 0; j < n; ++j) qn[j] = q[j] + (hold * (1.0 - tracking * dr[2 + j])) * out[j];
    }
    return {T, 0, statuses, whys};
  }

 private:
  std::tuple<int, double> paper_body(const double* q, const double* v, double dt, double* out, bool* flags) {
    int n = n_, F = int(plane_b_.size());
    kin_.one(Eigen::Map<const Vec>(q, n), end_, P_, J_);     // Arm.kinematics(q, [endpoint])
    const Mat& J = J_[end_];
    double p[3] = {P_(end_, 0), P_(end_, 1), P_(end_, 2)};
    double* d = out + n + 12;
    double vcmd[3] = {0.0, 0.0, 0.0};                       // gain @ vhat, in element order
    for (int e = 0; e < F; ++e) {
      int ax = plane_axis_[e];
      double sg = plane_sign_[e];
      double de = plane_b_[e] - sg * p[ax];                  // Planes.distance
      d[e] = de;
      double ae = sg * v[ax];                                // α_e = v̂_e · V_des (exact: v̂_e = ± an axis)
      bool s = false, u = false;
      double g = 0.0;
      if (de >= 0.0 && (de < d_star_ || de < d_c_)) {
        const double* lo = &foot_lo_[3 * e];
        const double* hi = &foot_hi_[3 * e];
        if (lo[0] <= p[0] && p[0] <= hi[0] && lo[1] <= p[1] && p[1] <= hi[1] && lo[2] <= p[2] && p[2] <= hi[2]) {
          s = de < d_star_ && ae >= 0.0;
          u = de < d_c_;
          double gs = 0.0, gu = 0.0;
          if (s) gs = -ae * (1.0 - std::sqrt(std::max(de, 0.0) / d_star_));    // eq. 10 (slowdown_gain)
          if (u) {                                                             // eq. 11 (pushback_gain)
            double r = (d_c_ - de) / d_c_;
            gu = -push_speed_ * r * r;
          }
          g = gs + gu;
        }
      }
      gain_[e] = g;
      flags[e] = s;
      flags[F + e] = u;
    }
    for (int c = 0; c < 3; ++c) {
      double acc = 0.0;
      for (int e = 0; e < F; ++e) acc += gain_[e] * (plane_axis_[e] == c ? plane_sign_[e] : 0.0);
      vcmd[c] = v[c] + acc;                                  // eq. 12: V_des + Σ_e reductions
      out[n + 6 + c] = vcmd[c];
      out[n + 9 + c] = v[c];
      out[n + c] = p[c];
    }
    // eq. 9: q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ V
    Eigen::Matrix3d A;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) {
        double acc = 0.0;
        for (int j = 0; j < n; ++j) acc += J(r, j) * J(c, j);
        A(r, c) = acc;
      }
    for (int r = 0; r < 3; ++r) A(r, r) += paper_damping_ * paper_damping_;
    Eigen::Vector3d x = A.partialPivLu().solve(Eigen::Vector3d(vcmd[0], vcmd[1], vcmd[2]));
    double* qd = out;
    double peak = 0.0;                                       // scale_to_velocity_limits
    bool finite = std::isfinite(x[0]) && std::isfinite(x[1]) && std::isfinite(x[2]);
    for (int j = 0; j < n; ++j) {
      double acc = 0.0;
      for (int r = 0; r < 3; ++r) acc += J(r, j) * x[r];
      qd[j] = acc;
      finite = finite && std::isfinite(acc);
      double a = std::abs(acc) / paper_vmax_[j];
      if (j == 0 || std::isnan(a) || a > peak) peak = std::isnan(peak) ? peak : a;   // np.max: NaN wins
    }
    if (!finite || !std::isfinite(peak)) return {DELEGATE, 0.0};
    double scale = 1.0;
    if (!(peak <= 1.0)) {
      scale = 1.0 / peak;
      for (int j = 0; j < n; ++j) qd[j] = qd[j] * scale;
    }
    for (int j = 0; j < n; ++j) {                           // stop_at_position_limits
      double lo = std::min((qmin_[j] - q[j]) / dt, 0.0);
      double hi = std::max((qmax_[j] - q[j]) / dt, 0.0);
      double c = std::min(std::max(qd[j], lo), hi);
      flags[2 * F + j] = c != qd[j];
      qd[j] = c;
      if (!std::isfinite(c)) return {DELEGATE, 0.0};     // the controller's last check (its zero command)
    }
    for (int r = 0; r < 3; ++r) {                           // the record's v_cmd = J q̇
      double acc = 0.0;
      for (int j = 0; j < n; ++j) acc += J(r, j) * qd[j];
      out[n + 3 + r] = acc;
    }
    return {0, scale};
  }

 public:

  // -- one tick --------------------------------------------------------------------------------------
  // QPMode.tick, every path (module comment). ``out`` (out_size()) gets, in order: q̇ (n), the
  // endpoint p (3), J(q)·q̇ of the answer (3: the record's v_cmd), v (3: the record's own copy of
  // the intent) and d_e(p) for every planar element of set_planes.
  using Answer = std::tuple<int, double, std::string, int, double, std::string, double>;
  struct Solve {  // a solve's result (the answer itself is in x_)
    bool ok;
    const std::string* status;
    int iterations;
  };
  // the common tick: a hand velocity v (3)
  Answer tick(Arr1 q_in, Arr1 v_in, double dt, Arr1 out) {
    check_out(out);
    return tick_out(q_in.data(), v_in.data(), dt, nullptr, nullptr, nullptr, out.data());
  }
  // a joint-space intent (qdot_des, n) or a 6-DoF one (omega, 3 and its Jacobian J_w, 3 × n)
  Answer tick_intent(Arr1 q_in, Arr1 v_in, double dt, Arr1 qdot_des, bool joint, Arr1 omega_in, Arr2 Jw_in,
                     bool six, Arr1 out) {
    check_out(out);
    return tick_out(q_in.data(), v_in.data(), dt, joint ? qdot_des.data() : nullptr,
                    six ? omega_in.data() : nullptr, six ? Jw_in.data() : nullptr, out.data());
  }

 private:
  void check_out(const Arr1& out) const {
    if (int(out.shape(0)) != out_size()) throw std::invalid_argument("qpsafe._native: tick output of the wrong size");
  }
  Answer tick_out(const double* q, const double* v, double dt, const double* qdot_des, const double* omega,
                  const double* Jw, double* out) {
    int n = n_;
    auto res = tick_body(q, v, dt, qdot_des, omega, Jw, out, out + n);
    const Mat& J = J_[end_];
    for (int r = 0; r < 3; ++r) {
      double s = 0.0;
      for (int j = 0; j < n; ++j) s += J(r, j) * out[j];
      out[n + 3 + r] = s;
    }
    for (int c = 0; c < 3; ++c) out[n + 6 + c] = v[c];
    const double* p = out + n;
    double* d = out + n + 9;
    for (size_t e = 0; e < plane_b_.size(); ++e) d[e] = plane_b_[e] - plane_sign_[e] * p[plane_axis_[e]];
    return res;
  }

  Answer tick_body(const double* q_in, const double* v_in, double dt, const double* qdot_des, const double* omega_in,
                   const double* Jw_in, double* qdot_out, double* p_out) {
    Span all(*this, ST_TICK);
    int n = n_;
    Eigen::Map<const Vec> q(q_in, n);
    evaluate(q, dt);
    Eigen::Map<Vec> qd_out(qdot_out, n);
    for (int c = 0; c < 3; ++c) p_out[c] = P_(end_, c);
    if (!dtr_ok_) {   // dt above the monitor's range: no rows, the stop (QPMode.tick)
      qd_out.setZero();
      return {REFUSED, 0.0, "not solved", 0, NaN, "dt_max", 0.0};
    }
    {
      Span sp(*this, ST_COST);
      // the cost: eq. 9 (qpsafe.laws.qp.eq9_hessian) or the joint-space cost (joint_cost)
      if (qdot_des) {
        H_.setIdentity();
        g_ = -Eigen::Map<const Vec>(qdot_des, n);
      } else {
        const Mat& J = J_[end_];
        Eigen::Map<const Vec> v(v_in, 3);
        H_.noalias() = J.transpose() * J;
        H_.diagonal().array() += damping_ * damping_;
        g_.noalias() = -(J.transpose() * v);
        if (omega_in) {  // a 6-DoF intent's angular part (qpsafe.laws.qp.orientation_cost): cost only
          Eigen::Map<const RMat> Jw(Jw_in, 3, n);
          Eigen::Map<const Vec> w(omega_in, 3);
          double w2 = orientation_weight_ * orientation_weight_;
          H_ += w2 * (Jw.transpose() * Jw);
          g_ -= w2 * (Jw.transpose() * w);
        }
      }
      // bounds (QPMode.tick): B = (γ (d − m) − δ)/dt
      for (int r = 0; r < R_; ++r) u_[r] = (h_[r] - TIGHTEN) / dtr_;
      for (int i = 0; i < n; ++i) {
        double Bu = (h_[R_ + i] - TIGHTEN) / dtr_, Bd = (h_[R_ + n + i] - TIGHTEN) / dtr_;
        double ub = npmin(vbox_[i], Bu);
        double lb = npmax(-vbox_[i], -Bd);
        ub_[i] = npmax(ub, lb);
        lb_[i] = lb;
      }
    }
    auto t0 = Clock::now();
    Solve res = solve();  // the answer in x_
    double seconds = std::chrono::duration<double>(Clock::now() - t0).count();  // a measurement (the record)
    bool finite = x_.allFinite();
    if (safe_) {
      low_now_ = R_ ? vmin_minus(D_.data(), radius_.data(), R_) - ROUNDING : Inf;
      return safe_path(q, finite, res, seconds, qd_out);
    }
    return recovery(q, dt, finite, res, seconds, qd_out);
  }

  // -- recovery (QPMode._recovery) ------------------------------------------------------------------
  // An unsafe state (some row rejects q̇ = 0), dt within the monitor's range. In QPMode._recovery's
  // order (0: dt below the monitor's dt_min or a distance clamped up: REFUSED, the stop):
  //   1. the barrier QP's answer under the proven rows with the true d, the path check from the true
  //      clearances c0 → "qp" (inside a margin) or "recovery" (inside a region);
  //   2. the proven-row retreat (QPMode._proven_retreat): the QP with cost Σ (w_i² + λ²) q̇_i² under
  //      the same rows, blended toward the barrier QP's answer by a short bisection;
  //   3. the recovery rows (a violated row: g·q̇·dt ≤ −eps) over the candidates (the barrier QP's
  //      answer, the linearisation-ask QP, the push away, the move-away QP), each on its ask's ladder
  //      (ask_scale), the one of largest proven climb; else the best away-motion on the ladder from 1;
  //   4. none: the stop.
  // The candidates' solves go through the one ProxSuite object (prox()), as the Python tick's go
  // through its one ProxQP: the same warm-start history. Not bit for bit: the push away's least-norm
  // solve (Eigen's SVD, numpy's LAPACK gelsd: the same threshold ε·max(k, n)·σ_max) and what
  // ProxSuite's two builds round differently, as for the barrier QP (docs/native.md).
  Answer recovery(const Eigen::Ref<const Vec>& q, double dt_true, bool finite, const Solve& res, double seconds,
                  Eigen::Map<Vec>& qd_out) {
    Span sp(*this, ST_RECOVERY);
    if (!recovery_ready_) throw std::logic_error("qpsafe._native: set_recovery before the first tick");
    const int n = n_, R = R_, NR = R + 2 * n;
    const double dt = dtr_;
    status0_ = *res.status;                     // (the solver's own string changes with the next solve)
    const std::string& status0 = status0_;
    const int iters0 = res.iterations;
    if (dt_true < c_.dt_min || deep_) {         // recovery refused: the stop (qpsafe.qpmode.refusal)
      qd_out.setZero();
      return {REFUSED, 0.0, status0, 0, slack(qd_out), dt_true < c_.dt_min ? "dt_min" : "deep", seconds};
    }
    clearances(P_, c0_.data());                 // c0: the true clearances now
    bool inside = false;
    for (int p = 0; p < P_sum_; ++p)
      if (c0_[p] < 0.0) inside = true;
    for (int r = R; r < NR; ++r)
      if (D_[r] < 0.0) inside = true;
    int nbad = 0;
    for (int r = 0; r < NR; ++r) {
      zero_ok_[r] = hm_[r] >= 0.0;             // qpsafe.monitor.zero_accepted, per row
      nbad += !zero_ok_[r];
    }
    // 1: the proven rows with the true d
    if (finite && res.ok && accepts(x_) && clear(q, x_, dt, c0_.data())) {
      double sl = lhs_slack();
      qd_out = x_;
      if (inside) return {RECOVERY, 1.0, status0, iters0, sl, where(inside) + "; barrier QP (proven rows)", seconds};
      return {QP, 1.0, status0, iters0, sl, "", seconds};
    }
    const std::string& why = where(inside);
    xq_ = x_;   // the barrier QP's answer (x_ is each solve's own)
    // 2: the proven-row retreat (QPMode._proven_retreat)
    Solve rr = solve_with(&Hr_, &gr_, nullptr, nullptr, nullptr);
    if (x_.allFinite() && accepts(x_) && clear(q, x_, dt, c0_.data())) {
      cv_[0] = x_;                  // v₀, then the best blend
      double t = 0.0;
      if (finite) {
        double lo = 0.0, hi = 1.0;  // t = 1 (the answer itself) already failed
        for (int b = 0; b < retreat_bisections_; ++b) {
          double mid = 0.5 * (lo + hi);
          for (int i = 0; i < n; ++i) cv_[1][i] = x_[i] + mid * (xq_[i] - x_[i]);
          if (accepts(cv_[1]) && clear(q, cv_[1], dt, c0_.data())) {
            lo = mid;
            cv_[0] = cv_[1];
            t = mid;
          } else {
            hi = mid;
          }
        }
      }
      qd_out = cv_[0];
      double sl = slack(cv_[0]);
      char buf[32];   // Python's f"{t:.3g}": both correctly rounded, and to_chars knows no locale
      *std::to_chars(buf, buf + sizeof buf - 1, t, std::chars_format::general, 3).ptr = '\0';
      return {inside ? RECOVERY : QP, 1.0, *rr.status, rr.iterations, sl,
              why + "; proven-row retreat (t = " + buf + " of the barrier QP's answer)", seconds};
    }
    // 3: the recovery rows: a violated row checked with d = m (g·q̇·dt ≤ −eps)
    for (int r = 0; r < NR; ++r) hmr_[r] = zero_ok_[r] ? hm_[r] : -c_.eps;
    nc_ = 0;
    have_best_ = false;
    best_climb_ = -Inf;
    nshort_ = 0;
    bool done = false;
    if (finite && res.ok) done = candidate(q, "barrier QP", xq_, status0, iters0, true);
    if (!done) {
      // the QP that only asks every violated row to move away (rhs −δ/dt)
      u2_ = u_;
      ub2_ = ub_;
      lb2_ = lb_;
      for (int r = 0; r < R; ++r)
        if (!zero_ok_[r]) u2_[r] = -TIGHTEN / dt;
      for (int i = 0; i < n; ++i)
        if (!zero_ok_[R + i]) ub2_[i] = npmax(-TIGHTEN / dt, lb2_[i]);
      for (int i = 0; i < n; ++i)
        if (!zero_ok_[R + n + i]) lb2_[i] = npmin(TIGHTEN / dt, ub2_[i]);
      Solve r2 = solve_with(nullptr, nullptr, &u2_, &lb2_, &ub2_);
      const std::string status2 = *r2.status;
      const int iters2 = r2.iterations;
      x2_ = x_;
      bool fin2 = x2_.allFinite();
      bool usable2 = r2.ok || fin2;
      if (usable2 && fin2) {
        // the same QP asking every violated face row to move away by twice x₂'s linearisation bound
        double ask = 2.0 * linearisation_bound(x2_, dt);
        u3_ = u2_;
        for (int r = 0; r < R; ++r)
          if (!zero_ok_[r]) u3_[r] = -(TIGHTEN + ask) / dt;
        Solve r3 = solve_with(nullptr, nullptr, &u3_, &lb2_, &ub2_);
        if (r3.ok || x_.allFinite()) candidate(q, "linearisation-ask QP", x_, *r3.status, r3.iterations, false);
      }
      // the least-norm q̇ that moves every violated row away at the same rate (A q̇ = −1), scaled
      // to the velocity limit
      // (A zero-padded to NR rows, b likewise: the same singular values and least-norm solution,
      // the threshold numpy's for the k rows themselves)
      int k = nbad;
      if (k > 0) {
        A_.setZero();
        pushb_.setZero();
        int a = 0;
        for (int r = 0; r < R; ++r)
          if (!zero_ok_[r]) A_.row(a++) = G_.row(r);
        for (int i = 0; i < n; ++i)
          if (!zero_ok_[R + i]) A_(a++, i) = 1.0;
        for (int i = 0; i < n; ++i)
          if (!zero_ok_[R + n + i]) A_(a++, i) = -1.0;
        pushb_.head(k).setConstant(-1.0);
        svd_.compute(A_);
        svd_.setThreshold(std::numeric_limits<double>::epsilon() * double(std::max(k, n)));
        push_ = svd_.solve(pushb_);
        double peak = 0.0;
        bool nan = false;
        for (int i = 0; i < n; ++i) {
          double v = std::fabs(push_[i]) / vmax_[i];
          if (std::isnan(v)) nan = true;
          if (i == 0 || v > peak) peak = v;
        }
        if (!nan && peak > 0.0 && std::isfinite(peak)) {
          double f = (1.0 - push_room_) / peak;      // just inside the velocity limit (PUSH_ROOM)
          for (int i = 0; i < n; ++i) push_[i] = push_[i] * f;
          candidate(q, "push away", push_, status2, iters2, false);
        }
      }
      if (usable2) candidate(q, "move-away QP", x2_, status2, iters2, false);
      if (!have_best_) {
        // no candidate meets the ask: the best away-motion on the ladder from s = 1
        double best_away = -Inf;
        for (int j = 0; j < nshort_; ++j) {
          int c = short_[j];
          double s = largest(q, cv_[c], 1.0);
          if (!(s > 0.0)) continue;
          rvs_ = cv_[c] * s;
          lhs(rvs_, dt);
          double away = -bad_max();
          if (away > best_away) {
            best_away = away;
            set_best(c, s);
          }
        }
      }
    }
    if (have_best_) {
      int c = best_c_;
      qd_out = cv_[c] * best_s_;
      rvs_ = qd_out;
      const char* note = climb(rvs_) < 0.0 ? ", short of the linearisation ask" : "";
      double sl = slack(rvs_);
      return {RECOVERY, best_s_, cstatus_[c], citers_[c], sl, why + "; " + cname_[c] + note, seconds};
    }
    qd_out.setZero();
    double sl = slack(qd_out);
    return {STOP, 0.0, status0, 0, sl, why + "; no recovery command passed the monitor", seconds};
  }

  // recovery's why: where the state is, and the rows that reject q̇ = 0 (faces, then the joints'
  // upper and lower ends; at most 4 named), into why_
  const std::string& where(bool inside) {
    const int n = n_, R = R_, NR = R + 2 * n;
    why_.assign(inside ? "inside a region: " : "inside a margin: ");
    int named = 0;
    for (int r = 0; r < NR; ++r) {
      if (zero_ok_[r]) continue;
      if (named == 4) {
        why_ += " ...";
        break;
      }
      if (named++) why_ += ", ";
      if (r < R) {
        why_ += labels_[r];
      } else {
        why_ += "joint ";
        why_ += std::to_string((r - R) % n + 1);
        why_ += r < R + n ? " upper" : " lower";
      }
    }
    return why_;
  }

  // the max of L_ over the rows that reject q̇ = 0 (faces only: faces), numpy's max (NaN wins;
  // −inf when none)
  double bad_max(bool faces = false) const {
    double m = -Inf;
    int NR = faces ? R_ : R_ + 2 * n_;
    for (int r = 0; r < NR; ++r) {
      if (zero_ok_[r]) continue;
      if (std::isnan(L_[r])) return NaN;
      if (L_[r] > m) m = L_[r];
    }
    return m;
  }

  // qpsafe.qpmode.linearisation_bound(K, v, dt) = K·|v·dt|²/2, |v| summed left to right
  double linearisation_bound(const Eigen::Ref<const Vec>& v, double dt) const {
    double s = 0.0;
    for (int i = 0; i < n_; ++i) s += v[i] * v[i];
    double h = std::sqrt(s) * dt;
    return 0.5 * curvature_ * h * h;
  }

  // qpsafe.qpmode.ask_scale
  static double ask_scale(double away, double e) {
    if (!(away > 0.0)) return 0.0;
    if (!(e > 0.0)) return 1.0;
    double s = away / (2.0 * e);
    return s >= std::numeric_limits<double>::min() ? std::min(1.0, s) : 0.0;
  }

  // _recovery's largest(v, s): the largest of s, s/2, ... (recovery_halvings_ of them) whose
  // multiple of v passes the recovery rows and the path check from c0, else 0
  double largest(const Eigen::Ref<const Vec>& q, const Vec& v, double s) {
    for (int it = 0; it < recovery_halvings_; ++it) {
      rvs_ = v * s;
      if (accepts(rvs_, hmr_) && clear(q, rvs_, dtr_, c0_.data())) return s;
      s *= 0.5;
    }
    return 0.0;
  }

  // _recovery's climb(v): min over the rows that reject q̇ = 0 of away − its bound (a face row's
  // linearisation bound, a joint row's 0); numpy's min (NaN wins)
  double climb(const Vec& v) {
    lhs(v, dtr_);
    double e = linearisation_bound(v, dtr_);
    double m = Inf;
    for (int r = 0; r < R_ + 2 * n_; ++r) {
      if (zero_ok_[r]) continue;
      double a = -L_[r];
      if (r < R_) a -= e;
      if (std::isnan(a)) return NaN;
      if (a < m) m = a;
    }
    return m;
  }

  void set_best(int c, double s) {
    have_best_ = true;
    best_c_ = c;
    best_s_ = s;
  }

  // one of _recovery's candidates, in its loop's order: copied into cv_[nc_]; true when it is the
  // barrier QP's answer passing whole (the loop's break)
  bool candidate(const Eigen::Ref<const Vec>& q, const char* name, const Vec& v, const std::string& status,
                 int iters, bool barrier) {
    if (!v.allFinite()) return false;
    int c = nc_++;
    cv_[c] = v;
    cname_[c] = name;
    cstatus_[c] = status;
    citers_[c] = iters;
    lhs(cv_[c], dtr_);
    double slowest = -bad_max(true);             // +inf: no face row violated
    double s0 = ask_scale(slowest, linearisation_bound(cv_[c], dtr_));
    double s = s0 > 0.0 ? largest(q, cv_[c], s0) : 0.0;
    if (s0 < 1.0) short_[nshort_++] = c;
    if (!(s > 0.0)) return false;
    if (barrier && s == 1.0) {
      set_best(c, s);
      return true;
    }
    rvs_ = cv_[c] * s;
    double cl = climb(rvs_);
    if (cl > best_climb_) {
      best_climb_ = cl;
      set_best(c, s);
    }
    return false;
  }

  // ProxQP.solve (prox()) on this tick's rows with some of its data replaced: H, g (the retreat's
  // cost), u, lb, ub (the move-away QPs' right sides); the answer in x_. The tick's own are swapped
  // out and back (Eigen's swap: no copy, no allocation)
  Solve solve_with(Mat* H, Vec* g, Vec* u, Vec* lb, Vec* ub) {
    auto swap_all = [&] {
      if (H) H_.swap(*H);
      if (g) g_.swap(*g);
      if (u) u_.swap(*u);
      if (lb) lb_.swap(*lb);
      if (ub) ub_.swap(*ub);
    };
    swap_all();
    Solve r;
    try {
      r = prox();
    } catch (...) {
      swap_all();
      throw;
    }
    swap_all();
    return r;
  }


 public:
  // -- the pieces, exposed for the differential tests ------------------------------------------------
  // rows at q (QPMode.tick's first half): G (R, n), D (R + 2n), h, hm; returns (safe, static_ok, deep)
  std::tuple<bool, bool, bool, bool> rows_at(Arr1 q_in, double dt, Arr2 G, Arr1 D, Arr1 h, Arr1 hm, Arr2 P, Arr3 J) {
    Eigen::Map<const Vec> q(q_in.data(), n_);
    evaluate(q, dt);
    std::copy(G_.data(), G_.data() + G_.size(), G.data());
    std::copy(D_.data(), D_.data() + D_.size(), D.data());
    std::copy(h_.data(), h_.data() + h_.size(), h.data());
    std::copy(hm_.data(), hm_.data() + hm_.size(), hm.data());
    int F = kin_.frames();
    for (int i = 0; i < F; ++i)
      for (int c = 0; c < 3; ++c) {
        P.data()[3 * i + c] = P_(i, c);
        for (int j = 0; j < n_; ++j) J.data()[(i * 3 + c) * n_ + j] = J_[i](c, j);
      }
    return {safe_, static_ok_, deep_, dtr_ok_};
  }

  // RowCheck.holds on this tick's rows (after rows_at) for x: per row, faces then joints
  void holds(Arr1 x_in, Bool1 out) {
    Eigen::Map<const Vec> x(x_in.data(), n_);
    lhs(x, dtr_);
    for (int r = 0; r < R_ + 2 * n_; ++r) out.data()[r] = L_[r] <= hm_[r];
  }
  // QPMode._accepts and first_failing_row on this tick's rows (after rows_at)
  bool accepts_py(Arr1 x_in) { return accepts(Eigen::Map<const Vec>(x_in.data(), n_)); }
  std::string first_failing_py(Arr1 x_in) { return first_failing(Eigen::Map<const Vec>(x_in.data(), n_)); }
  // every pair's true clearance at q (QPMode.clearances(QPMode.positions(q)))
  void clearances_at(Arr1 q_in, Arr1 out) {
    Eigen::Map<const Vec> q(q_in.data(), n_);
    positions(q);
    clearances(Pm_, out.data());
  }
  // QPMode._largest_scale(q, x, h, hm, dt, None) on this tick (after rows_at, a safe state)
  double largest_scale_py(Arr1 q_in, Arr1 x_in) {
    low_now_ = R_ ? vmin_minus(D_.data(), radius_.data(), R_) - ROUNDING : Inf;
    x_ = Eigen::Map<const Vec>(x_in.data(), n_);
    return largest_scale(Eigen::Map<const Vec>(q_in.data(), n_), x_);
  }
  // QPMode._clear(q, x, dt, c0) with c0 = QPMode.clearances(P) of this tick's kinematics (after rows_at)
  bool clear_c0_py(Arr1 q_in, Arr1 x_in, double dt) {
    clearances(P_, c0_.data());
    return clear(Eigen::Map<const Vec>(q_in.data(), n_), Eigen::Map<const Vec>(x_in.data(), n_), dt, c0_.data());
  }
  // QPMode._clear(q, x, dt, None) on this tick (after rows_at; low_now from its rows)
  bool clear_py(Arr1 q_in, Arr1 x_in, double dt) {
    low_now_ = R_ ? vmin_minus(D_.data(), radius_.data(), R_) - ROUNDING : Inf;
    return clear(Eigen::Map<const Vec>(q_in.data(), n_), Eigen::Map<const Vec>(x_in.data(), n_), dt);
  }

 private:

  void push(Barrier& b) {
    b.row0 = R_sum_;
    b.pair0 = P_sum_;
    R_sum_ += b.rows;
    P_sum_ += b.pairs;
    bars_.push_back(std::move(b));
  }

  static double vmin_minus(const double* a, const double* b, int n) {
    double m = Inf;
    for (int i = 0; i < n; ++i) {
      double v = a[i] - b[i];
      if (std::isnan(v)) return NaN;
      if (v < m) m = v;
    }
    return m;
  }

  void kinematics(const Eigen::Ref<const Vec>& q) { kin_.full(q, P_, J_); }       // Arm.kinematics
  void positions(const Eigen::Ref<const Vec>& q) { kin_.positions(q, Pm_); }   // QPMode.positions

  // every barrier's rows (BarrierRows.build) into G_, D_[:R]
  void build_rows() {
    int n = n_;
    for (const Barrier& b : bars_) {
      if (b.kind == Barrier::WORKSPACE) {  // qpsafe.barriers.workspace.WorkspaceBox.rows
        for (size_t k = 0; k < b.pts.size(); ++k) {
          int f = b.pts[k];
          for (int a = 0; a < 3; ++a) {
            int r = b.row0 + 6 * int(k) + 2 * a;
            D_[r] = b.hi[a] - P_(f, a);
            D_[r + 1] = P_(f, a) - b.lo[a];
            for (int j = 0; j < n; ++j) {
              G_(r, j) = J_[f](a, j);
              G_(r + 1, j) = -J_[f](a, j);
            }
          }
        }
      } else if (b.kind == Barrier::KEEPOUT) {  // qpsafe.barriers.keepout.KeepOutBox.rows
        for (size_t k = 0; k < b.pts.size(); ++k) {
          int f = b.pts[k];
          for (int j = 0; j < b.K; ++j) {
            double E[6];
            for (int a = 0; a < 3; ++a) {
              E[2 * a] = P_(f, a) - b.hi[3 * j + a];
              E[2 * a + 1] = b.lo[3 * j + a] - P_(f, a);
            }
            int face = argmax(E, 6);
            int r = b.row0 + int(k) * b.K + j;
            D_[r] = E[face];
            double sgn = (face & 1) ? 1.0 : -1.0;
            for (int i = 0; i < n; ++i) G_(r, i) = J_[f](face >> 1, i) * sgn;
          }
        }
      } else {  // qpsafe.barriers.capsule.CapsuleKeepOut.rows: a rows, b rows, third rows
        int P = b.pairs;
        // capsule._along: n̂·v summed x, y, z in that order; a row's g is −n̂ᵀJ column by column
        auto along = [](const double* nn, auto&& v) { return (nn[0] * v(0) + nn[1] * v(1)) + nn[2] * v(2); };
        auto approach = [&](const double* nn, int r, auto&& jc) {
          for (int i = 0; i < n; ++i) G_(r, i) = -along(nn, [&](int c) { return jc(c, i); });
        };
        for (int p = 0; p < P; ++p) {
          const double *lo = &b.lo[3 * p], *hi = &b.hi[3 * p];
          double A[3], Bp[3];
          for (int c = 0; c < 3; ++c) {
            A[c] = P_(b.fa[p], c);
            Bp[c] = P_(b.fb[p], c);
          }
          const Mat &Ja = J_[b.fa[p]], &Jb = J_[b.fb[p]];
          SegBox sb = segment_box(A, Bp, lo, hi);
          const double* nn = sb.normal;
          int w = b.row0 + 2 * P + p;
          for (int i = 0; i < n; ++i) G_(w, i) = 0.0;
          D_[w] = c_.d_abs_max;  // capsule.FREE
          if (sb.distance > TOUCH) {  // apart: each end against the witness plane
            for (int e = 0; e < 2; ++e) {
              const double* x = e == 0 ? A : Bp;
              int r = b.row0 + e * P + p;
              D_[r] = sb.distance + along(nn, [&](int c) { return x[c] - sb.w[c]; });
              approach(nn, r, e == 0 ? Ja : Jb);
            }
          } else {  // touching or inside: each end at its own normal, and the witness
            for (int e = 0; e < 2; ++e) {
              const double* x = e == 0 ? A : Bp;
              SegBox own = segment_box(x, x, lo, hi);
              int r = b.row0 + e * P + p;
              D_[r] = own.distance;
              approach(own.normal, r, e == 0 ? Ja : Jb);
            }
            if (sb.t > END_T && sb.t < 1.0 - END_T) {
              double t = sb.t;
              approach(nn, w, [&](int c, int i) { return (1.0 - t) * Ja(c, i) + t * Jb(c, i); });
              D_[w] = sb.distance;
            }
          }
        }
      }
    }
  }

  // BarrierRows.clearances at the frame positions P: every pair, barrier order
  void clearances(const Eigen::MatrixX3d& P, double* out) const {
    for (const Barrier& b : bars_) {
      double* o = out + b.pair0;
      if (b.kind == Barrier::WORKSPACE) {
        for (size_t k = 0; k < b.pts.size(); ++k) {
          int f = b.pts[k];
          double g[6];
          for (int a = 0; a < 3; ++a) {
            g[2 * a] = b.hi[a] - P(f, a);
            g[2 * a + 1] = P(f, a) - b.lo[a];
          }
          o[k] = vmin(g, 6) - b.radius[k];
        }
      } else if (b.kind == Barrier::KEEPOUT) {  // fixtures.box_signed_distance − radius
        for (size_t k = 0; k < b.pts.size(); ++k) {
          int f = b.pts[k];
          for (int j = 0; j < b.K; ++j) {
            double qq[3], mx[3];
            for (int a = 0; a < 3; ++a) {
              double lo = b.lo[3 * j + a], hi = b.hi[3 * j + a];
              double centre = (lo + hi) / 2.0, half = (hi - lo) / 2.0;
              qq[a] = std::fabs(P(f, a) - centre) - half;
              mx[a] = npmax(qq[a], 0.0);
            }
            double outside = std::sqrt((mx[0] * mx[0] + mx[1] * mx[1]) + mx[2] * mx[2]);
            double inside = npmin(vmaxv(qq, 3), 0.0);
            int i = int(k) * b.K + j;
            o[i] = (outside + inside) - b.radius[i];
          }
        }
      } else {
        for (int p = 0; p < b.pairs; ++p) {
          double A[3], Bp[3];
          for (int c = 0; c < 3; ++c) {
            A[c] = P(b.fa[p], c);
            Bp[c] = P(b.fb[p], c);
          }
          o[p] = (segment_box(A, Bp, &b.lo[3 * p], &b.hi[3 * p]).distance - b.radius[p]) - ROUNDING;
        }
      }
    }
  }

  // QPMode.tick up to the solve: kinematics, rows, D (clamped), h, hm, safe, static_ok
  void evaluate(const Eigen::Ref<const Vec>& q, double dt) {
    int n = n_, R = R_;
    {
      Span sp(*this, ST_KIN);
      kinematics(q);
    }
    {
      Span sp(*this, ST_ROWS);
      build_rows();
    }
    Span sp(*this, ST_EVAL);
    for (int i = 0; i < n; ++i) {
      D_[R + i] = qmax_[i] - q[i];
      D_[R + n + i] = q[i] - qmin_[i];
    }
    dtr_ok_ = dt <= c_.dt_max;  // qpsafe.monitor.row_dt
    dtr_ = dtr_ok_ ? std::max(dt, c_.dt_min) : NaN;
    double dmax = c_.d_abs_max;
    int N = R + 2 * n;
    double d_lo = vmin(D_.data(), N), d_hi = vmaxv(D_.data(), N);
    deep_ = false;
    bool d_ok = true;
    if (!(d_lo >= -dmax && d_hi <= dmax)) {
      deep_ = !(d_lo >= -dmax);
      for (int r = 0; r < N; ++r) D_[r] = npmax(npmin(D_[r], dmax), -dmax);
      double a = -Inf;
      bool nan = false;
      for (int r = 0; r < N; ++r) {
        if (std::isnan(D_[r])) nan = true;
        a = std::max(a, std::fabs(D_[r]));
      }
      d_ok = !nan && a <= dmax;
    }
    bool all_ok = true;
    for (int r = 0; r < N; ++r) {
      h_[r] = (D_[r] - M_[r]) * gamma_;
      hm_[r] = h_[r] - c_.eps;
      if (!(hm_[r] >= 0.0)) all_ok = false;
    }
    safe_ = all_ok;
    // QPMode._tick_static_ok
    bool g_ok = true;
    for (int i = 0; i < G_.size(); ++i)
      if (!(std::fabs(G_.data()[i]) <= c_.g_abs_max)) { g_ok = false; break; }
    static_ok_ = m_ok_ && d_ok && g_ok && (c_.dt_min <= dtr_ && dtr_ <= c_.dt_max) &&
                 (c_.gamma_min <= gamma_ && gamma_ <= c_.gamma_max);
  }

  // RowCheck.lhs: fl((Σ g_i q̇_i)·dt) per row, the sum from 0.0 left to right (row_holds' order)
  void lhs(const Eigen::Ref<const Vec>& x, double dt) {
    int n = n_, R = R_;
    for (int r = 0; r < R; ++r) {
      double s = 0.0;
      for (int i = 0; i < n; ++i) s = s + G_(r, i) * x[i];
      L_[r] = s * dt;
    }
    for (int i = 0; i < n; ++i) {
      L_[R + i] = (x[i] + 0.0) * dt;
      L_[R + n + i] = (0.0 - x[i]) * dt;
    }
  }

  // QPMode._accepts: the range check, the velocity limits, every row (RowCheck)
  bool accepts(const Eigen::Ref<const Vec>& x) { return accepts(x, hm_); }
  // the same against other right sides hm (recovery's: a violated row's −eps)
  bool accepts(const Eigen::Ref<const Vec>& x, const Vec& hm) {
    Span sp(*this, ST_ACCEPT);
    if (!static_ok_) return false;
    for (int i = 0; i < n_; ++i)
      if (!(std::fabs(x[i]) <= vlim_[i])) return false;
    lhs(x, dtr_);
    for (int r = 0; r < R_ + 2 * n_; ++r)
      if (!(L_[r] <= hm[r])) return false;
    return true;
  }

  // qpsafe.monitor.first_failing_row on this tick's TickRows (its strings)
  std::string first_failing(const Eigen::Ref<const Vec>& x) const {
    int n = n_;
    // rows_in_range
    bool in = n <= c_.max_terms && (c_.dt_min <= dtr_ && dtr_ <= c_.dt_max) &&
              (c_.gamma_min <= gamma_ && gamma_ <= c_.gamma_max);
    for (int i = 0; in && i < n; ++i)
      if (!(std::fabs(x[i]) <= c_.qdot_abs_max)) in = false;
    if (in) in = static_ok_;
    if (!in) return "inputs outside the proven ranges";
    for (int i = 0; i < n; ++i)
      if (!(std::fabs(x[i]) <= vmax_[i])) return "joint " + std::to_string(i + 1) + " velocity limit";
    double dt = dtr_, eps = c_.eps;
    for (int r = 0; r < R_; ++r)
      if (!row_holds(G_.row(r).data(), x.data(), n, dt, D_[r], M_[r], gamma_, eps)) return "face row " + std::to_string(r);
    static const double plus = 1.0, minus = -1.0;
    for (int i = 0; i < n; ++i) {
      if (!row_holds(&plus, x.data() + i, 1, dt, D_[R_ + i], mj_, gamma_, eps))
        return "joint " + std::to_string(i + 1) + " upper limit row";
      if (!row_holds(&minus, x.data() + i, 1, dt, D_[R_ + n + i], mj_, gamma_, eps))
        return "joint " + std::to_string(i + 1) + " lower limit row";
    }
    return "";
  }

  // QPMode._clear(q, x, dt, c0=None): the safe state's path check (paired samples, PATH_PIECES)
  // c0 = nullptr: a safe state (every clearance ≥ the margin, the least of them low_now_); else the
  // true clearances now (recovery): a breached pair (c0 < 0) must not be worse at τ = 1
  bool clear(const Eigen::Ref<const Vec>& q, const Eigen::Ref<const Vec>& x, double dt, const double* c0 = nullptr) {
    Span sp(*this, ST_CLEAR);
    double w = 0.0;
    for (int i = 0; i < n_; ++i) w = w + reach_w_[i] * std::fabs(x[i]);  // monitor.path_bound: left to right (PathFloat.v D_fl)
    double D = dt * w;
    if (!c0 && low_now_ >= D) return true;
    if (!(D < Inf)) return false;
    int Pn = P_sum_;
    bool healthy = true;
    if (c0)
      for (int p = 0; p < Pn; ++p) {
        ok0_[p] = c0[p] >= 0.0;
        if (!ok0_[p]) healthy = false;
      }
    std::fill(have_.begin(), have_.end(), 0);   // samples_: row `key` is the sample at τ = key/PATH_PIECES
    for (int N = 1; N <= PATH_PIECES; N *= 2) {
      double piece = D / N;
      bool good = true;
      const double* prev = nullptr;
      for (int j = N; j > 0; --j) {
        int key = j * (PATH_PIECES / N);
        double* c = samples_.data() + size_t(key) * Pn;
        if (!have_[key]) {
          double tau = dt * j / N;
          for (int i = 0; i < n_; ++i) qs_[i] = q[i] + x[i] * tau;
          positions(qs_);
          clearances(Pm_, c);
          have_[key] = 1;
        }
        if (prev) {
          for (int p = 0; p < Pn; ++p)
            if ((healthy || ok0_[p]) && !(c[p] + prev[p] >= piece)) { good = false; break; }
          if (!good) break;
        }
        prev = c;
      }
      if (good) {
        bool ok = true;
        for (int p = 0; p < Pn; ++p)
          if ((healthy || ok0_[p]) && !((c0 ? c0[p] : low_now_) + prev[p] >= piece)) { ok = false; break; }
        if (ok) {
          if (healthy) return true;
          const double* end = samples_.data() + size_t(PATH_PIECES) * Pn;  // τ = 1
          for (int p = 0; p < Pn; ++p)
            if (!ok0_[p] && !(end[p] >= c0[p])) return false;
          return true;
        }
      }
    }
    return false;
  }

  // QPMode._safe_path, on the answer in x_
  std::tuple<int, double, std::string, int, double, std::string, double> safe_path(
      const Eigen::Ref<const Vec>& q, bool finite, const Solve& res, double seconds, Eigen::Map<Vec>& out) {
    std::string why;
    bool has_why = false;
    if (!res.ok) { why = "solver: " + *res.status; has_why = true; }
    if (!finite) {
      x_ = H_.partialPivLu().solve(-g_);
      why = (has_why ? why : std::string("solver")) + "; non-finite answer, eq. 9 command scaled instead";
      has_why = true;
    }
    if (!has_why) {
      if (accepts(x_)) {
        if (clear(q, x_, dtr_)) {
          out = x_;    // accepts(x_) left its left-hand sides in L_
          return {QP, 1.0, *res.status, res.iterations, lhs_slack(), "", seconds};
        }
        why = "nonlinear check: a fixture breached on the way to q + q̇·dt";
      } else {
        why = "linear check: " + first_failing(x_);
      }
    }
    double s;
    {
      Span sp(*this, ST_FALLBACK);
      s = largest_scale(q, x_);
    }
    if (s > 0) out = x_ * s;
    else out.setZero();
    return {FALLBACK, s, *res.status, res.iterations, slack(out), why, seconds};
  }

  double slack(const Eigen::Ref<const Vec>& x) {  // QPMode._slack
    lhs(x, dtr_);
    return lhs_slack();
  }

  // min over every row of h - L on the left-hand sides already in L_ (NaN if any is NaN)
  double lhs_slack() const {
    double s = Inf;
    for (int r = 0; r < R_ + 2 * n_; ++r) {
      double v = h_[r] - L_[r];
      if (std::isnan(v)) return NaN;
      s = std::min(s, v);
    }
    return s;
  }

  // QPMode._largest_scale (c0 = None); the scaled commands in xs_
  double largest_scale(const Eigen::Ref<const Vec>& q, const Eigen::Ref<const Vec>& x) {
    lhs(x, dtr_);
    double two_eps = 2 * c_.eps;
    double rows_min = Inf, vel_min = Inf;
    bool nan_r = false, nan_v = false;
    for (int r = 0; r < R_ + 2 * n_; ++r) {
      double a = L_[r];
      double v = a > 0 ? (h_[r] - two_eps) / a : Inf;
      if (std::isnan(v)) nan_r = true;
      else rows_min = std::min(rows_min, v);
    }
    for (int i = 0; i < n_; ++i) {
      double ax = std::fabs(x[i]);
      double v = ax > 0 ? vmax_[i] / ax : Inf;
      if (std::isnan(v)) nan_v = true;
      else vel_min = std::min(vel_min, v);
    }
    double s = 1.0;  // Python's min(1.0, a, b): a NaN never replaces the current value
    if (!nan_r && rows_min < s) s = rows_min;
    if (!nan_v && vel_min < s) s = vel_min;
    if (!(s > 0)) return 0.0;
    s *= 1.0 - 1e-12;
    for (int it = 0; it < HALVINGS; ++it) {
      xs_ = x * s;
      if (!clear(q, xs_, dtr_)) {
        double lo = 0.0, hi = s;
        for (int b = 0; b < BISECTIONS; ++b) {
          double mid = 0.5 * (lo + hi);
          xs_ = x * mid;
          if (clear(q, xs_, dtr_)) lo = mid;
          else hi = mid;
        }
        s = lo;
        if (s <= 0.0) return 0.0;
        xs_ = x * s;
      }
      if (accepts(xs_)) return s;
      s *= 0.5;
    }
    return 0.0;
  }

  // QPMode._solve: the eq. 9 shortcut, else ProxSuite (ProxQP.solve); the answer into x_
  Solve solve() {
    int n = n_, R = R_;
    bool fast;
    {
      Span sp(*this, ST_SHORTCUT);
      llt_.compute(H_);  // LAPACK dposv's Cholesky
      fast = llt_.info() == Eigen::Success;
      if (fast) {
        x_ = llt_.solve(g_);
        x_ = -x_;
        double vmx = -Inf;
        bool nan = false;
        for (int r = 0; r < R; ++r) {
          double s = 0.0;
          for (int i = 0; i < n; ++i) s = s + G_(r, i) * x_[i];
          double v = s - u_[r];
          if (std::isnan(v)) nan = true;
          vmx = std::max(vmx, v);
        }
        for (int i = 0; i < n; ++i) {
          double a = x_[i] - ub_[i], b = -x_[i] + lb_[i];
          if (std::isnan(a) || std::isnan(b)) nan = true;
          vmx = std::max(vmx, std::max(a, b));
        }
        fast = !nan && vmx <= 0.0;
      }
    }
    if (fast) return {true, &UNCONSTRAINED, 0};
    return prox();
  }

  // ProxQP.solve: from the last certified solve's active set first (continue_active_set), else
  // ProxSuite (prox.cpp), then the polish
  Solve prox() {
    if (last_ok_) {
      Span sp(*this, ST_LAST_SET);
      int changes = continue_set(SET_CHANGES);
      if (changes >= 0) {
        x_ = xp_;
        return {true, &LAST_ACTIVE_SET, changes};
      }
    }
    last_ok_ = false;
    bool ok;
    {
      Span sp(*this, ST_PROX);
      Gc_ = G_;  // column-major, as ProxSuite's dense model stores C (no allocation: the same size)
      ok = solver_->solve(H_, g_, Gc_, l_, u_, lb_, ub_);
      x_ = solver_->x();
    }
    if (prof_) {
      prof_ns_[ST_PROX_UPDATE] += solver_->update_ns;
      prof_ns_[ST_PROX_SOLVE] += solver_->solve_ns;
      ++prof_calls_[ST_PROX_UPDATE];
      ++prof_calls_[ST_PROX_SOLVE];
    }
    if (ok && polish_) {
      Span sp(*this, ST_POLISH);
      polish(solver_->z());
    }
    return {ok, &solver_->status(), solver_->iterations()};
  }

  // qpsafe.laws.qp.polish on x_: the active set read off ProxSuite's answer (active_set), then its
  // KKT point (kkt_optimum); x_ becomes that exact optimum when it certifies itself, else stays the
  // solver's answer. The set is kept for the next solve (prox) when it certified.
  void polish(const Vec& z, double tol = 1e-4) {
    int n = n_, m = R_;
    const Vec& x = x_;
    if (m) Cx_.noalias() = G_ * x;
    act_.clear();
    up_.clear();
    lo_.clear();
    for (int r = 0; r < m; ++r)
      if (z[r] > 1e-9 && u_[r] - Cx_[r] < tol) act_.push_back(r);
    for (int i = 0; i < n; ++i) {
      double zb = z[m + i];
      if (zb > 1e-9 && ub_[i] - x[i] < tol) up_.push_back(i);
      if (zb < -1e-9 && x[i] - lb_[i] < tol) lo_.push_back(i);
    }
    if (int(act_.size() + up_.size() + lo_.size()) > n) return;
    if (kkt(POLISH_DUAL_TOL)) {
      x_ = xp_;
      last_ok_ = true;
    }
  }

  // constraint j of the stacked rows a_j x ≤ b_j (qpsafe.laws.qp.continue_active_set's Ast, bst):
  // face rows j < m (G_, u_), then x_i ≤ ub_i, then −x_i ≤ −lb_i
  double a_dot(int j, const Vec& x) const {
    int n = n_, m = R_;
    if (j < m) {
      double s = 0.0;  // (numpy's C @ x, to rounding: only the steps' choices use it)
      for (int i = 0; i < n; ++i) s += G_(j, i) * x[i];
      return s;
    }
    return j < m + n ? x[j - m] : -x[j - m - n];
  }
  double b_of(int j) const {
    int n = n_, m = R_;
    return j < m ? u_[j] : (j < m + n ? ub_[j - m] : -lb_[j - m - n]);
  }

  // qpsafe.laws.qp.kkt_point on the face of the stacked constraints S: [[H, Mᵀ], [M, 0]] [x; ν] =
  // [−c; b_S] (with_b) or [−c; 0]; sol_ = [x; ν]. False when the system is singular.
  bool face_point(const std::vector<int>& S, const Vec& c, bool with_b) {
    int n = n_, m = R_, k = int(S.size());
    // (k = 0: K = H, numpy's solve(H, −c); fixed-capacity buffers: no allocation)
    K_.setZero(n + k, n + k);
    rhs_.resize(n + k);
    K_.topLeftCorner(n, n) = H_;
    for (int i = 0; i < n; ++i) rhs_[i] = -c[i];
    int row = n;
    for (int j : S) {
      if (j < m) {
        for (int i = 0; i < n; ++i) K_(row, i) = K_(i, row) = G_(j, i);
      } else if (j < m + n) {
        K_(row, j - m) = K_(j - m, row) = 1.0;
      } else {
        K_(row, j - m - n) = K_(j - m - n, row) = -1.0;
      }
      rhs_[row++] = with_b ? b_of(j) : 0.0;
    }
    lu_.compute(K_);
    // numpy.linalg.solve raises on an exactly singular system: then no point
    for (int i = 0; i < n + k; ++i)
      if (lu_.matrixLU()(i, i) == 0.0) return false;
    sol_ = lu_.solve(rhs_);
    return true;
  }

  // qpsafe.laws.qp._certified: ν ≥ −dual_tol and x primal feasible to PRIMAL_TOL (NaN fails)
  bool certified(const Vec& x, const double* nu, int k, double dual_tol) {
    int n = n_, m = R_;
    for (int i = 0; i < k; ++i)
      if (!(nu[i] >= -dual_tol)) return false;
    for (int i = 0; i < n; ++i)
      if (!(x[i] <= ub_[i] + PRIMAL_TOL) || !(x[i] >= lb_[i] - PRIMAL_TOL)) return false;
    if (m) {
      Cx_.noalias() = G_ * x;
      for (int r = 0; r < m; ++r)
        if (!(Cx_[r] <= u_[r] + PRIMAL_TOL)) return false;
    }
    return true;
  }

  // the stacked set of act_, up_, lo_ (ActiveSet's order) into S_, and back
  void stack_set() {
    int n = n_, m = R_;
    S_.clear();
    for (int r : act_) S_.push_back(r);
    for (int i : up_) S_.push_back(m + i);
    for (int i : lo_) S_.push_back(m + n + i);
  }
  void unstack_set() {
    int n = n_, m = R_;
    std::sort(S_.begin(), S_.end());
    act_.clear();
    up_.clear();
    lo_.clear();
    for (int j : S_) (j < m ? act_ : (j < m + n ? up_ : lo_)).push_back(j < m ? j : (j < m + n ? j - m : j - m - n));
  }

  // qpsafe.laws.qp.kkt_optimum on the active set act_, up_, lo_: xp_ and true when the KKT point of
  // that face is primal feasible (to 1e-13) with every multiplier ≥ −dual_tol (the QP's optimum)
  bool kkt(double dual_tol) {
    int n = n_;
    stack_set();
    int k = int(S_.size());
    if (k > n || !face_point(S_, g_, true)) return false;
    xp_ = sol_.head(n);
    return certified(xp_, sol_.data() + n, k, dual_tol);
  }

  // qpsafe.laws.qp.continue_active_set from the set act_, up_, lo_ (Goldfarb-Idnani dual steps):
  // the number of changes, with xp_ the certified optimum and act_, up_, lo_ its set; −1 when it
  // does not certify, is singular, infeasible, would hold more than n rows, or needs more than
  // max_changes changes
  int continue_set(int max_changes) {
    int n = n_;
    stack_set();
    int changes = 0;
    for (;;) {  // 1. dual feasible: the most negative multiplier dropped until every ν ≥ 0
      int k = int(S_.size());
      if (k > n) return -1;
      if (!face_point(S_, g_, true)) {
        if (k == 0) return -1;
        S_.clear();
        ++changes;
        continue;
      }
      int jmin = -1;  // numpy's argmin of ν, when its min is < 0 (a NaN: no drop)
      double lmin = 0.0;
      bool nan = false;
      for (int j = 0; j < k; ++j) {
        double l = sol_[n + j];
        if (std::isnan(l)) nan = true;
        else if (l < lmin) {
          lmin = l;
          jmin = j;
        }
      }
      if (nan) jmin = -1;
      xg_ = sol_.head(n);
      lam_.assign(sol_.data() + n, sol_.data() + n + k);
      if (jmin >= 0) {
        if (changes >= max_changes) return -1;
        S_.erase(S_.begin() + jmin);
        ++changes;
        continue;
      }
      break;
    }
    bool added = false;
    for (;;) {  // 2. the most violated constraint, added
      int total = R_ + 2 * n, p = 0;
      double vmax = -Inf;
      bool nan = false;
      for (int j = 0; j < total; ++j) {  // numpy's argmax (a NaN: none violated, the certificate decides)
        if (std::find(S_.begin(), S_.end(), j) != S_.end()) continue;  // (the set's own rows: −inf)
        double v = a_dot(j, xg_) - b_of(j);
        if (std::isnan(v)) {
          nan = true;
          break;
        }
        if (v > vmax) {
          vmax = v;
          p = j;
        }
      }
      if (nan) break;
      if (!(vmax > PRIMAL_TOL)) break;
      double t_p = 0.0;
      for (;;) {
        if (changes >= max_changes) return -1;
        ++changes;
        dir_.setZero(n);
        if (p < R_) for (int i = 0; i < n; ++i) dir_[i] = G_(p, i);
        else if (p < R_ + n) dir_[p - R_] = 1.0;
        else dir_[p - R_ - n] = -1.0;
        if (!face_point(S_, dir_, false)) return -1;
        int k = int(S_.size());
        double slope = 0.0;
        for (int i = 0; i < n; ++i) slope += dir_[i] * sol_[i];
        double t2 = slope < 0.0 && k < n ? (a_dot(p, xg_) - b_of(p)) / -slope : Inf;  // (k = n: a point)
        double t1 = Inf;
        int jb = -1;
        for (int j = 0; j < k; ++j) {
          double dl = sol_[n + j];
          if (dl < 0.0) {
            double t = -lam_[j] / dl;
            if (t < t1) {
              t1 = t;
              jb = j;
            }
          }
        }
        if (!(t1 < Inf || t2 < Inf)) return -1;
        if (t2 <= t1) {  // full step: p joins the set
          for (int i = 0; i < n; ++i) xg_[i] = xg_[i] + t2 * sol_[i];
          for (int j = 0; j < k; ++j) lam_[j] = lam_[j] + t2 * sol_[n + j];
          lam_.push_back(t_p + t2);
          S_.push_back(p);
          break;
        }
        for (int i = 0; i < n; ++i) xg_[i] = xg_[i] + t1 * sol_[i];
        for (int j = 0; j < k; ++j) lam_[j] = lam_[j] + t1 * sol_[n + j];
        t_p += t1;
        lam_.erase(lam_.begin() + jb);
        S_.erase(S_.begin() + jb);
      }
      added = true;
      if (int(S_.size()) > n) return -1;
    }
    unstack_set();  // 3. the set reached, certified
    if (!added) {   // step 1's point is this set's KKT point
      if (!certified(xg_, lam_.data(), int(lam_.size()), 0.0)) return -1;
      xp_ = xg_;
      return changes;
    }
    return kkt(0.0) ? changes : -1;
  }

  // the stage profile's scope: a stage's wall time, only while profiling
  struct Span {
    Tick& t;
    int s;
    Clock::time_point t0;
    Span(Tick& tick, int stage) : t(tick), s(stage) {
      if (t.prof_) t0 = Clock::now();
    }
    ~Span() {
      if (t.prof_) {
        t.prof_ns_[s] += std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0).count();
        ++t.prof_calls_[s];
      }
    }
  };

  int n_;
  Constants c_;
  std::vector<int> plane_axis_;      // set_planes: per element, its normal's axis, sign and b
  std::vector<double> plane_sign_, plane_b_;
  Kinematics kin_;
  std::vector<double> foot_lo_, foot_hi_, gain_;   // set_paper: footprints; per tick, eq. 10 + 11's gains
  double d_star_ = 0, d_c_ = 0, push_speed_ = 0, paper_damping_ = 0;
  Vec paper_vmax_;
  bool paper_ready_ = false;
  std::vector<Barrier> bars_;
  int R_sum_ = 0, P_sum_ = 0, R_ = 0, end_ = 0;
  Vec qmin_, qmax_, M_, radius_, reach_w_, vmax_, vbox_, vlim_;
  double gamma_ = 0, damping_ = 0, mj_ = 0, eps_abs_ = 1e-9, orientation_weight_ = 0;
  int max_iter_ = 50;
  bool polish_ = true, m_ok_ = false, ready_ = false;
  bool last_ok_ = false;  // act_, up_, lo_ hold the last polished solve's active set (ProxQP._last)
  // per-tick buffers (preallocated in finish)
  Eigen::MatrixX3d P_, Pm_;
  std::vector<Mat> J_;
  RMat G_;
  Vec D_, h_, hm_, L_;
  Mat H_;
  Vec g_, u_, ub_, lb_, l_;
  double dtr_ = 0, low_now_ = Inf;
  bool dtr_ok_ = false, safe_ = false, static_ok_ = false, deep_ = false;
  Vec samples_;                 // the path check's samples, (PATH_PIECES + 1) × pairs
  std::vector<char> have_;      // which of them this path check has computed
  Vec c0_;                      // recovery: the true clearances now
  std::vector<char> ok0_;       // recovery: which of them are ≥ 0
  // recovery (set_recovery; buffers made there)
  bool recovery_ready_ = false;
  double curvature_ = 0.0;                  // K = Σ w_i (qpsafe.qpmode.curvature_bound)
  int recovery_halvings_ = 0, retreat_bisections_ = 0;
  double push_room_ = 0.0;                  // qpsafe.qpmode.PUSH_ROOM
  std::vector<std::string> labels_;         // the face rows' labels (BarrierRows.labels)
  std::vector<char> zero_ok_;               // per row: q̇ = 0 accepted
  Vec hmr_;                                 // the recovery rows' right sides
  Mat Hr_;                                  // the retreat's cost diag(w² + λ²); its g: gr_ = 0
  Vec gr_, u2_, ub2_, lb2_, u3_, xq_, x2_, push_, pushb_, rvs_;
  Mat A_;                                   // the push away's violated rows (zero-padded)
  Eigen::JacobiSVD<Mat> svd_;               // their least-norm solve
  std::string status0_, why_;               // recovery's strings (capacity kept)
  std::array<Vec, 4> cv_;                   // the candidates (the retreat's blends in cv_[0..1])
  std::array<const char*, 4> cname_{};
  std::array<std::string, 4> cstatus_;
  std::array<int, 4> citers_{};
  std::array<int, 4> short_{};
  int nc_ = 0, nshort_ = 0, best_c_ = 0;
  double best_s_ = 0.0, best_climb_ = -Inf;
  bool have_best_ = false;
  Vec qs_, x_, xs_, xp_, Cx_;  // a path sample's q, the answer, a scaled answer, polish's
  Mat Gc_;
  KMat K_;   // the KKT systems (face_point): fixed capacity
  std::vector<int> act_, up_, lo_, S_;  // an active set, and continue_set's stacked working set
  std::vector<double> lam_;              // continue_set's multipliers
  Vec dir_, xg_;                         // continue_set's a_p and its point
  Eigen::LLT<Mat> llt_;
  Eigen::PartialPivLU<KMat> lu_;
  KVec rhs_, sol_;
  std::unique_ptr<ProxSolver> solver_;
  bool prof_ = false;
  std::array<std::int64_t, ST_N> prof_ns_{}, prof_calls_{};
};

static bool row_holds_py(std::vector<double> g, std::vector<double> qdot, double dt, double d, double m, double gamma,
                         double eps) {
  if (g.size() != qdot.size()) throw std::invalid_argument("row_holds: g and qdot differ in length");
  return row_holds(g.data(), qdot.data(), int(g.size()), dt, d, m, gamma, eps);
}

void bind_check(nb::module_& m);   // check.cpp: the fuzz checker's helpers

NB_MODULE(_native, m) {
  m.doc() = "qpsafe's compiled QP tick (docs/native.md): qpsafe.native wraps it";
  m.def("row_holds", &row_holds_py, "qpsafe.monitor.row_holds in C++ (the same operations, in order)");
  bind_check(m);
  m.attr("QP") = int(QP);
  m.attr("FALLBACK") = int(FALLBACK);
  m.attr("RECOVERY") = int(RECOVERY);
  m.attr("STOP") = int(STOP);
  m.attr("REFUSED") = int(REFUSED);
  nb::class_<Constants>(m, "Constants")
      .def(nb::init<>())
      .def_rw("eps", &Constants::eps)
      .def_rw("max_terms", &Constants::max_terms)
      .def_rw("g_abs_max", &Constants::g_abs_max)
      .def_rw("qdot_abs_max", &Constants::qdot_abs_max)
      .def_rw("dt_min", &Constants::dt_min)
      .def_rw("dt_max", &Constants::dt_max)
      .def_rw("d_abs_max", &Constants::d_abs_max)
      .def_rw("m_min", &Constants::m_min)
      .def_rw("m_max", &Constants::m_max)
      .def_rw("gamma_min", &Constants::gamma_min)
      .def_rw("gamma_max", &Constants::gamma_max);
  nb::class_<Tick>(m, "Tick")
      .def(nb::init<int, Constants>())
      .def("add_joint", &Tick::add_joint)
      .def("add_frame", &Tick::add_frame)
      .def("add_workspace", &Tick::add_workspace)
      .def("add_keepout", &Tick::add_keepout)
      .def("add_capsules", &Tick::add_capsules)
      .def("finish", &Tick::finish)
      .def_prop_ro("rows", &Tick::rows)
      .def_prop_ro("pairs", &Tick::pairs)
      .def("set_planes", &Tick::set_planes)
      .def_prop_ro("out_size", &Tick::out_size)
      .def("tick", &Tick::tick)
      .def("tick_intent", &Tick::tick_intent)
      .def("set_paper", &Tick::set_paper)
      .def("paper", &Tick::paper)
      .def("rollout", &Tick::rollout)
      .def("solver_setting", &Tick::solver_setting)
      .def("set_recovery", &Tick::set_recovery)
      .def("set_profile", &Tick::set_profile)
      .def("profile", &Tick::profile)
      .def("rows_at", &Tick::rows_at)
      .def("holds", &Tick::holds)
      .def("accepts", &Tick::accepts_py)
      .def("first_failing", &Tick::first_failing_py)
      .def("clearances_at", &Tick::clearances_at)
      .def("clear", &Tick::clear_py)
      .def("clear_c0", &Tick::clear_c0_py)
      .def("largest_scale", &Tick::largest_scale_py);
}
