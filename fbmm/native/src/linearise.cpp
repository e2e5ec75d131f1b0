// The derivatives of one native step: Engine::linearise, the twin of fbmm/step_jacobian.py's
// StepLinearisation.jacobian (same z, u, parameters and latency forces; tests/test_native_linearise.py holds the
// two equal, and both against central differences of the engine's step).
#include <Eigen/Dense>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics-derivatives.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea-derivatives.hpp>

#include "fbmm/engine.hpp"

namespace fbmm {
namespace {

using Mat2 = Eigen::Matrix2d;
using Vec2 = Eigen::Vector2d;
using Rows2 = Eigen::Matrix<double, 2, Eigen::Dynamic>;

/// As engine.cpp's: the pseudo-inverse of a symmetric positive semi-definite 2x2 matrix (fbmm.linalg).
Mat2 pinv2(const Mat2& a, double rcond = 1e-10) {
  Eigen::SelfAdjointEigenSolver<Mat2> eig(a);
  const Vec2 w = eig.eigenvalues();
  const double cut = rcond * std::max(w.cwiseAbs().maxCoeff(), 0.0);
  Vec2 inv = Vec2::Zero();
  for (int i = 0; i < 2; ++i)
    if (std::abs(w[i]) > cut) inv[i] = 1.0 / w[i];
  return eig.eigenvectors() * inv.asDiagonal() * eig.eigenvectors().transpose();
}

/// S⁺ = A S + [P 0] and the latency forces' L = A_lat S + [P_lat 0], by the blocks of linearise_locked's A that are
/// not zero: the (δq, v) rows, the latency forces and the accelerometer points' velocity rows read (δq, v) only
/// (nx = 2 nv columns); the filtered accelerations' rows read the points' previous velocities and themselves too.
void chain(const StepDerivatives& d, Eigen::Index nx, Eigen::Index n3, Mat& s, Mat& next, Mat& lat) {
  const Eigen::Index n_par = d.P.cols();
  const auto x = s.topRows(nx);
  lat.noalias() = d.latency_z.leftCols(nx) * x;
  lat.leftCols(n_par) += d.latency_p;
  next.topRows(nx + n3).noalias() = d.A.topLeftCorner(nx + n3, nx) * x;
  next.bottomRows(n3).noalias() = d.A.bottomLeftCorner(n3, nx) * x;
  next.bottomRows(n3).noalias() += d.A.bottomRightCorner(n3, 2 * n3) * s.bottomRows(2 * n3);
  next.leftCols(n_par) += d.P;
  s.swap(next);
}

}  // namespace

/// The workspace: its own data for the derivative kinematics and the ABA derivatives, and the gravity-free model
/// whose RNEA derivatives at zero velocity give ∂(M x)/∂q.
struct Engine::Linearisation {
  // data0 is sized from the model (a Data is never copy-assigned: its Cholesky member's status is uninitialised
  // until first used, and copying it is undefined behaviour, which UBSan reports); the algorithms read the
  // gravity from model0 itself.
  explicit Linearisation(const Model& model) : model0(model), data(model), dyn(model), data0(model) {
    model0.gravity.setZero();
  }
  Model model0;
  Data data, dyn, data0;
  PointJacobianCache points;  ///< of data's state, cleared at each linearised step
  State state;
  bool has_state = false;
};

std::vector<std::string> Engine::without_derivatives() const {
  std::vector<std::string> out;
  for (std::size_t i = 0; i < elements_.size(); ++i)
    if (!elements_[i]->has_derivatives(model_) || elements_[i]->memory_size() > 0) out.push_back(elements_[i]->name());
  for (const auto& act : actuators_)
    if (!act->has_derivatives()) out.push_back(act->name());
  return out;
}

void Engine::check_linearisable(const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd) const {
  const auto missing = without_derivatives();
  if (!missing.empty()) {
    std::string names;
    for (const auto& n : missing) names += (names.empty() ? "'" : ", '") + n + "'";
    throw std::invalid_argument("the native linearisation has no derivative of " + names +
                                " (a native element without one, or with a memory)");
  }
  auto check = [](const char* name, const Vec& x, Eigen::Index size) {
    if (x.size() != size)
      throw StateError(std::string(name) + " has " + std::to_string(x.size()) + " values; valid: " +
                       std::to_string(size));
    if (!x.allFinite()) throw StateError(std::string(name) + " is not finite");
  };
  check("q", q, model_.nq);
  check("v", v, model_.nv);
  check("tau_cmd", tau_cmd, model_.nv);
  check("active_cmd", active_cmd, n_active_);
  if (!pinocchio::isNormalized(model_, q, 1e-6))
    throw StateError("q holds a quaternion that is not of unit norm (within 1e-6)");
}

StepDerivatives Engine::linearise(const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd, double t,
                                  bool has_prev, const std::vector<StepParam>& params) {
  const Exclusive exclusive(*this, "linearise");
  check_linearisable(q, v, tau_cmd, active_cmd);
  for (const auto& p : params)
    for (int e : p.elements)
      if (e < 0 || e >= static_cast<int>(elements_.size()))
        throw std::invalid_argument("parameter '" + p.attr + "': element index " + std::to_string(e) +
                                    " out of range; valid: 0 <= index < " + std::to_string(elements_.size()));
  StepDerivatives out;
  linearise_locked(q, v, tau_cmd, active_cmd, t, has_prev, params, true, out);
  return out;
}

NodeDerivatives Engine::linearise_node(const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd,
                                       double t, int n_steps) {
  const Exclusive exclusive(*this, "linearise_node");
  check_linearisable(q, v, tau_cmd, active_cmd);
  if (n_steps < 1) throw std::invalid_argument("n_steps = " + std::to_string(n_steps) + "; valid: n_steps >= 1");
  const Eigen::Index nv = model_.nv, nx = 2 * nv;
  NodeDerivatives node;
  node.Fx = Mat::Identity(nx, nx);
  node.Fu = Mat::Zero(nx, nv + n_active_);
  Vec qk = q, vk = v;
  StepDerivatives step;
  const std::vector<StepParam> none;
  for (int i = 0; i < n_steps; ++i) {
    linearise_locked(qk, vk, tau_cmd, active_cmd, t + i * dt_, true, none, false, step);
    const auto a = step.A.topLeftCorner(nx, nx);
    node.Fx = a * node.Fx;
    node.Fu = a * node.Fu + step.B.topRows(nx);
    node.friction = node.friction || step.friction;
    qk = step.q_next;
    vk = step.v_next;
    if (!qk.allFinite() || !vk.allFinite())
      throw std::runtime_error("the planning step became non-finite at step " + std::to_string(i));
  }
  node.q_next = qk;
  node.v_next = vk;
  return node;
}

void Engine::linearise_locked(const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd, double t,
                              bool has_prev, const std::vector<StepParam>& params, bool sensors,
                              StepDerivatives& out) {
  if (!lin_) lin_ = std::make_shared<Linearisation>(model_);
  Linearisation& w = *lin_;
  const Eigen::Index nv = model_.nv, n3 = 3 * static_cast<Eigen::Index>(accel_frames_.size());
  const Eigen::Index nz = 2 * nv + 2 * n3, nu = nv + n_active_;
  const Eigen::Index n_par = static_cast<Eigen::Index>(params.size());
  const Eigen::Index n_lat = 3 * static_cast<Eigen::Index>(contacts_.size()) + 3;
  // -- the step itself, by the engine's own stages (so q_next, v_next are the engine's to the bit) --------------
  if (!w.has_state) {
    w.state = new_state(q, v, 1);
    w.has_state = true;
  }
  State& s = w.state;
  s.q = q;
  s.v = v;
  s.tau_cmd = tau_cmd;
  s.active_cmd = active_cmd;
  pinocchio::forwardKinematics(model_, data_, s.q, s.v);
  pinocchio::updateFramePlacements(model_, data_);
  pinocchio::computeJointJacobians(model_, data_);
  const StepContext ctx{model_, data_, s.q, s.v, t, dt_};
  stage_forces(ctx, s);
  stage_actuation(ctx, s);
  {
    const Eigen::Ref<const Vec> qr(s.q), vr(s.v), tr(tau_total_);
    a_ = pinocchio::aba(model_, data_, qr, vr, tr, pinocchio::Convention::WORLD);
  }
  const Vec a_free = a_;
  s.friction_prev.setZero();
  solve_friction(s);  // a_ = a_free + the friction's Δa; the contacts hold their friction
  // -- derivative kinematics and the ABA derivatives at the same point -----------------------------------------
  Data& d = w.data;
  pinocchio::forwardKinematics(model_, d, q, v);
  pinocchio::updateFramePlacements(model_, d);
  pinocchio::computeJointJacobians(model_, d);
  pinocchio::computeJointKinematicHessians(model_, d);
  w.points.clear();
  const StepContext dctx{model_, d, q, v, t, dt_, false, &w.points};
  PointJacobians scratch;
  Mat kq = Mat::Zero(nv, nv), kv = Mat::Zero(nv, nv);
  for (const auto& el : elements_) el->add_derivatives(dctx, kq, kv);
  Mat dtau_p = Mat::Zero(nv, n_par);
  for (Eigen::Index j = 0; j < n_par; ++j) {
    const StepParam& p = params[static_cast<std::size_t>(j)];
    if (p.attr == "mu") continue;  // through the friction solve below
    Vec col = Vec::Zero(nv);
    for (int e : p.elements)
      if (!elements_[static_cast<std::size_t>(e)]->add_param_derivative(dctx, p.attr, col))
        throw std::invalid_argument("element '" + elements_[static_cast<std::size_t>(e)]->name() +
                                    "' has no native derivative in '" + p.attr + "'");
    dtau_p.col(j) = col;
  }
  Mat bu = Mat::Zero(nv, nu);
  for (Eigen::Index i = 0; i < nv; ++i) bu(i, i) = mask_[i] > 0.0 ? 1.0 : 0.0;
  for (std::size_t i = 0; i < actuators_.size(); ++i)
    actuators_[i]->add_derivatives(dctx, active_cmd.data() + actuator_offset_[i], kq,
                                   bu.middleCols(nv + actuator_offset_[i], actuators_[i]->size()));
  pinocchio::computeABADerivatives(model_, w.dyn, q, v, tau_total_);
  Mat minv = w.dyn.Minv;
  minv.triangularView<Eigen::StrictlyLower>() = minv.transpose().triangularView<Eigen::StrictlyLower>();
  Mat da_z = Mat::Zero(nv, nz);
  da_z.leftCols(nv) = w.dyn.ddq_dq + minv * kq;
  da_z.middleCols(nv, nv) = w.dyn.ddq_dv + minv * kv;
  Mat da_u = minv * bu;
  Mat da_p = minv * dtau_p;
  out.latency_z = Mat::Zero(n_lat, nz);
  out.latency_u = Mat::Zero(n_lat, nu);
  out.latency_p = Mat::Zero(n_lat, n_par);
  out.latency = Vec::Zero(n_lat);
  // -- the joint Coulomb solve, by the implicit-function theorem at its fixed point (StepLinearisation's
  //    _friction_analytic; docs/design.md §12) ---------------------------------------------------------------
  std::vector<int> active;
  for (std::size_t i = 0; i < contacts_.size(); ++i)
    if (contacts_[i]->in_contact && contacts_[i]->mu() > 0.0) active.push_back(static_cast<int>(i));
  out.friction = !active.empty();
  if (!active.empty()) {
    const std::size_t n = active.size();
    const Eigen::Index n2 = 2 * static_cast<Eigen::Index>(n);
    const Vec wv = v + dt_ * a_free;  // the slip input w
    const Vec delta_a = a_ - a_free;
    const Mat& mi = minv_;             // the engine's symmetrised M⁻¹ of this step
    std::vector<Rows2> tr(n), y_t(n);  // T_i (2, nv); y_i = (M⁻¹T_iᵀ)ᵀ (2, nv)
    std::vector<std::array<Mat, 2>> dT(n);  // dT[i][a](j, k) = ∂T_i(a, j)/∂δq_k
    std::vector<Vec2> f(n);
    std::vector<Vec> fn_dq(n), fn_dv(n);
    Vec fn(static_cast<Eigen::Index>(n));
    for (std::size_t i = 0; i < n; ++i) {
      const PlaneContact* c = contacts_[static_cast<std::size_t>(active[i])];
      const auto& e = c->tangents();
      const PointJacobians& pj = point_jacobians(dctx, c->frame_id(), scratch);
      tr[i] = e * pj.J;
      for (int a = 0; a < 2; ++a) dT[i][a] = e(a, 0) * pj.H[0] + e(a, 1) * pj.H[1] + e(a, 2) * pj.H[2];
      const Vec3 fw(c->values()[2], c->values()[3], c->values()[4]);
      f[i] = e * fw;
      y_t[i] = (mi * tr[i].transpose()).transpose();
      fn[static_cast<Eigen::Index>(i)] = c->normal_force();
      c->normal_force_derivatives(dctx, pj, fn_dq[i], fn_dv[i]);
    }
    std::vector<std::vector<Mat2>> gram(n, std::vector<Mat2>(n));
    for (std::size_t i = 0; i < n; ++i)
      for (std::size_t j = 0; j < n; ++j) gram[i][j] = tr[i] * y_t[j].transpose();
    // ∂(M x)/∂q for x = each column of M⁻¹T_jᵀ and x = Δa
    const Vec zero = Vec::Zero(nv);
    auto dmx = [&](const Vec& x) -> Mat {
      pinocchio::computeRNEADerivatives(w.model0, w.data0, q, zero, x);
      return w.data0.dtau_dq;
    };
    std::vector<std::array<Mat, 2>> zy(n);
    for (std::size_t j = 0; j < n; ++j)
      for (int b = 0; b < 2; ++b) zy[j][b] = dmx(y_t[j].row(b).transpose());
    const Mat za = dmx(delta_a);
    // ∂G_ij/∂δq as dg[a][b] (1, nv) rows: (∂T_i[a]) y_j[b] + y_i[a]ᵀ ∂T_j[b] − y_i[a]ᵀ ∂(M y_j[b])
    auto d_gram = [&](std::size_t i, std::size_t j) {
      std::array<std::array<Eigen::RowVectorXd, 2>, 2> g;
      for (int a = 0; a < 2; ++a)
        for (int b = 0; b < 2; ++b)
          g[a][b] = y_t[j].row(b) * dT[i][a] + y_t[i].row(a) * dT[j][b] - y_t[i].row(a) * zy[j][b];
      return g;
    };
    const Eigen::Index n_dir = 2 * nv + n2;  // columns: δq, w, f_n, μ
    Mat rhs = Mat::Zero(n2, n_dir);
    Mat coupling = Mat::Identity(n2, n2);
    for (std::size_t i = 0; i < n; ++i) {
      const PlaneContact* c = contacts_[static_cast<std::size_t>(active[i])];
      const Mat2 g_inv = pinv2(gram[i][i]);
      const Mat2 null = Mat2::Identity() - gram[i][i] * g_inv;
      Vec2 r = tr[i] * wv;
      for (std::size_t j = 0; j < n; ++j)
        if (j != i) r += dt_ * (gram[i][j] * f[j]);
      const Vec2 f_star = -g_inv * r / dt_;
      const double limit = c->mu() * fn[static_cast<Eigen::Index>(i)];
      const double mag = f_star.norm();
      Mat2 proj = Mat2::Identity();
      Vec2 unit = Vec2::Zero();
      if (mag > limit) {
        unit = f_star / mag;
        proj = (limit / mag) * (Mat2::Identity() - unit * unit.transpose());
      }
      const auto dg = d_gram(i, i);
      const Mat2 g2 = g_inv * g_inv;
      Rows2 dginv_r(2, nv);  // column k: ∂(G⁺)/∂δq_k · r
      for (Eigen::Index k = 0; k < nv; ++k) {
        Mat2 dgk;
        dgk << dg[0][0][k], dg[0][1][k], dg[1][0][k], dg[1][1][k];
        const Mat2 dgi = -g_inv * dgk * g_inv + g2 * dgk * null + null * dgk * g2;
        dginv_r.col(k) = dgi * r;
      }
      Rows2 ds_q(2, nv);
      for (int a = 0; a < 2; ++a) ds_q.row(a) = wv.transpose() * dT[i][a];
      for (std::size_t j = 0; j < n; ++j) {
        if (j == i) continue;
        const auto dgij = d_gram(i, j);
        for (int a = 0; a < 2; ++a) ds_q.row(a) += dt_ * (dgij[a][0] * f[j][0] + dgij[a][1] * f[j][1]);
        coupling.block<2, 2>(2 * static_cast<Eigen::Index>(i), 2 * static_cast<Eigen::Index>(j)) =
            proj * g_inv * gram[i][j];
      }
      const Eigen::Index row = 2 * static_cast<Eigen::Index>(i);
      rhs.block(row, 0, 2, nv) = proj * (-dginv_r - g_inv * ds_q) / dt_;
      rhs.block(row, nv, 2, nv) = -proj * g_inv * tr[i] / dt_;
      rhs.block<2, 1>(row, 2 * nv + static_cast<Eigen::Index>(i)) = unit * c->mu();
      rhs.block<2, 1>(row, 2 * nv + static_cast<Eigen::Index>(n + i)) = unit * fn[static_cast<Eigen::Index>(i)];
    }
    const Mat df = n == 1 ? rhs : Mat(coupling.partialPivLu().solve(rhs));
    // Δa = Σ M⁻¹T_iᵀ f_i; the world forces E_iᵀ f_i
    const Eigen::Index nrow = nv + 3 * static_cast<Eigen::Index>(n);
    Mat val_d = Mat::Zero(nrow, n_dir);
    val_d.topLeftCorner(nv, nv) = -mi * za;
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Index row = 2 * static_cast<Eigen::Index>(i);
      val_d.topLeftCorner(nv, nv) += mi * (f[i][0] * dT[i][0] + f[i][1] * dT[i][1]);
      val_d.topRows(nv) += y_t[i].transpose() * df.middleRows(row, 2);
      val_d.middleRows(nv + 3 * static_cast<Eigen::Index>(i), 3) =
          contacts_[static_cast<std::size_t>(active[i])]->tangents().transpose() * df.middleRows(row, 2);
    }
    const Mat d_q = val_d.leftCols(nv), d_w = val_d.middleCols(nv, nv);
    const Mat d_fn = val_d.middleCols(2 * nv, static_cast<Eigen::Index>(n));
    const Mat d_mu = val_d.middleCols(2 * nv + static_cast<Eigen::Index>(n), static_cast<Eigen::Index>(n));
    Mat dw_z = dt_ * da_z;
    dw_z.middleCols(nv, nv) += Mat::Identity(nv, nv);
    Mat dfn_z = Mat::Zero(static_cast<Eigen::Index>(n), nz);
    for (std::size_t i = 0; i < n; ++i) {
      dfn_z.block(static_cast<Eigen::Index>(i), 0, 1, nv) = fn_dq[i].transpose();
      dfn_z.block(static_cast<Eigen::Index>(i), nv, 1, nv) = fn_dv[i].transpose();
    }
    std::vector<int> element_of(n);  // each active contact's place in the element order (StepParam::elements)
    for (std::size_t i = 0; i < n; ++i)
      for (std::size_t e = 0; e < elements_.size(); ++e)
        if (elements_[e].get() == contacts_[static_cast<std::size_t>(active[i])]) element_of[i] = static_cast<int>(e);
    Mat dfr_z = d_w * dw_z + d_fn * dfn_z;
    dfr_z.leftCols(nv) += d_q;
    const Mat dfr_u = d_w * (dt_ * da_u);
    Mat dfr_p = d_w * (dt_ * da_p);
    for (Eigen::Index j = 0; j < n_par; ++j) {
      const StepParam& p = params[static_cast<std::size_t>(j)];
      for (std::size_t i = 0; i < n; ++i) {
        if (std::find(p.elements.begin(), p.elements.end(), element_of[i]) == p.elements.end()) continue;
        if (p.attr == "mu")
          dfr_p.col(j) += d_mu.col(static_cast<Eigen::Index>(i));
        else
          dfr_p.col(j) += d_fn.col(static_cast<Eigen::Index>(i)) *
                          contacts_[static_cast<std::size_t>(active[i])]->normal_force_param(dctx, p.attr);
      }
    }
    da_z += dfr_z.topRows(nv);
    da_u += dfr_u.topRows(nv);
    da_p += dfr_p.topRows(nv);
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Index lj = 3 * active[i], rows = nv + 3 * static_cast<Eigen::Index>(i);
      out.latency_z.middleRows(lj, 3) = dfr_z.middleRows(rows, 3);
      out.latency_u.middleRows(lj, 3) = dfr_u.middleRows(rows, 3);
      out.latency_p.middleRows(lj, 3) = dfr_p.middleRows(rows, 3);
      const PlaneContact* c = contacts_[static_cast<std::size_t>(active[i])];
      out.latency.segment<3>(lj) = Vec3(c->values()[2], c->values()[3], c->values()[4]);
    }
  }
  for (const PointActuator* act : sensed_) {
    if (!act->active()) continue;
    for (std::size_t i = 0; i < actuators_.size(); ++i)
      if (actuators_[i].get() == act) out.latency_u.block<3, 1>(n_lat - 3, nv + actuator_offset_[i]) += act->direction();
    out.latency.tail<3>() += act->force()[0] * act->direction();
  }
  // -- semi-implicit Euler: v⁺ = v + dt a, q⁺ = q ⊕ dt v⁺ --------------------------------------------------------
  out.v_next = v + dt_ * a_;
  const Vec step = dt_ * out.v_next;
  out.q_next = Vec::Zero(model_.nq);
  pinocchio::integrate(model_, q, step, out.q_next);
  Mat d0 = Mat::Zero(nv, nv), d1 = Mat::Zero(nv, nv);
  pinocchio::dIntegrate(model_, q, step, d0, pinocchio::ARG0);
  pinocchio::dIntegrate(model_, q, step, d1, pinocchio::ARG1);
  Mat dv_z = dt_ * da_z;
  dv_z.middleCols(nv, nv) += Mat::Identity(nv, nv);
  const Mat dv_u = dt_ * da_u;
  out.A = Mat::Zero(nz, nz);
  out.B = Mat::Zero(nz, nu);
  out.A.topRows(nv) = dt_ * d1 * dv_z;
  out.A.topLeftCorner(nv, nv) += d0;
  out.B.topRows(nv) = dt_ * d1 * dv_u;
  out.A.middleRows(nv, nv) = dv_z;
  out.B.middleRows(nv, nv) = dv_u;
  out.P = Mat::Zero(nz, n_par);
  if (n_par > 0) {
    const Mat dv_p = dt_ * da_p;
    out.P.topRows(nv) = dt_ * d1 * dv_p;
    out.P.middleRows(nv, nv) = dv_p;
  }
  // -- the accelerometers: p⁺ = J_p v, α⁺ = α + a_f ((p⁺ − p)/dt − α) once a previous velocity exists --------
  if (sensors && n3 > 0) {
    Mat dp = Mat::Zero(n3, nz);
    for (std::size_t i = 0; i < accel_frames_.size(); ++i) {
      const PointJacobians& pj = point_jacobians(dctx, accel_frames_[i], scratch);
      const Eigen::Index r = 3 * static_cast<Eigen::Index>(i);
      dp.block(r, 0, 3, nv) = contract_velocity(pj, v);
      dp.block(r, nv, 3, nv) = pj.J;
    }
    const Eigen::Index prev = 2 * nv, acc = 2 * nv + n3;
    out.A.middleRows(prev, n3) = dp;
    if (has_prev) {
      out.A.middleRows(acc, n3) = (alpha_ / dt_) * dp;
      out.A.block(acc, prev, n3, n3) -= (alpha_ / dt_) * Mat::Identity(n3, n3);
      out.A.block(acc, acc, n3, n3) += (1.0 - alpha_) * Mat::Identity(n3, n3);
    } else {
      out.A.block(acc, acc, n3, n3) = Mat::Identity(n3, n3);
    }
  }
}

Status Engine::channel_pass(const Vec& q0, const Vec& v0, std::int64_t k0, const RowMat& tau, const RowMat& active,
                            const Mat& s0, const std::vector<StepParam>& params,
                            const std::function<bool()>& interrupted, ChannelPass& out) {
  const Exclusive exclusive(*this, "channel_pass");
  const Eigen::Index n = tau.rows(), nv = model_.nv;
  const Eigen::Index n3 = 3 * static_cast<Eigen::Index>(accel_frames_.size());
  const Eigen::Index nz = 2 * nv + 2 * n3;
  const bool derivatives = s0.size() > 0;
  const Eigen::Index n_th = s0.cols(), n_par = static_cast<Eigen::Index>(params.size());
  if (n < 1) throw std::invalid_argument("channel_pass: tau has no rows; valid: at least one sample");
  if (tau.cols() != nv)
    throw StateError("tau has " + std::to_string(tau.cols()) + " columns; valid: nv = " + std::to_string(nv));
  if (active.rows() != n || active.cols() != n_active_)
    throw StateError("active is (" + std::to_string(active.rows()) + ", " + std::to_string(active.cols()) +
                     "); valid: (" + std::to_string(n) + ", " + std::to_string(n_active_) + ")");
  if (k0 < 0 || k0 > kMaxStepIndex - n)
    throw StateError("k0 = " + std::to_string(k0) + "; valid: 0 <= k0 and k0 + n within 2**53");
  if (derivatives) {
    if (s0.rows() != nz || n_th < n_par)
      throw StateError("s0 is (" + std::to_string(s0.rows()) + ", " + std::to_string(n_th) + "); valid: (nz = " +
                       std::to_string(nz) + ", at least the " + std::to_string(n_par) + " parameters' columns)");
    if (!s0.allFinite()) throw StateError("s0 is not finite");
    for (const auto& p : params)
      for (int e : p.elements)
        if (e < 0 || e >= static_cast<int>(elements_.size()))
          throw std::invalid_argument("parameter '" + p.attr + "': element index " + std::to_string(e) +
                                      " out of range; valid: 0 <= index < " + std::to_string(elements_.size()));
  }
  State state = new_state(q0, v0, 1);
  state.k = k0;
  check_fits(state);  // q0, v0: sizes, finite, unit quaternions
  if (!tau.allFinite() || !active.allFinite()) throw StateError("the commands (tau, active) are not finite");
  out.q.resize(n, model_.nq);
  out.v.resize(n, nv);
  out.accel.resize(n, n3);
  out.force.resize(n, 3);
  out.d_q.resize(derivatives ? n : 0, nv * n_th);
  out.d_accel.resize(derivatives ? n : 0, n3 * n_th);
  out.d_force.resize(derivatives ? n : 0, 3 * n_th);
  out.rows = 0;
  Mat sens = s0, next(s0.rows(), n_th), lat_der;  // S_k; the latency forces' derivative left by the step before
  StepDerivatives d;
  const Eigen::Index n_lat = 3 * static_cast<Eigen::Index>(contacts_.size()) + 3;
  using Clock = std::chrono::steady_clock;
  const auto poll = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(kInterruptPoll));
  auto next_poll = Clock::now() + poll;
  for (Eigen::Index i = 0; i < n; ++i) {
    if (interrupted && (i & 15) == 0 && Clock::now() >= next_poll) {
      if (interrupted()) return Status{Status::kInterrupted, state.k, static_cast<double>(state.k) * dt_, -1, 0.0};
      next_poll = Clock::now() + poll;
    }
    const std::int64_t k = state.k;
    const double t = static_cast<double>(k) * dt_;
    state.tau_cmd = tau.row(i).transpose();
    state.active_cmd = active.row(i).transpose();
    if (derivatives) {  // first, on the linearisation's own workspace; the plain stages below start afresh
      linearise_locked(state.q, state.v, state.tau_cmd, state.active_cmd, t, i > 0, params, true, d);
      if (i == 0) lat_der = Mat::Zero(n_lat, n_th);
      const StepContext dctx{model_, lin_->data, state.q, state.v, t, dt_, false, &lin_->points};  // its state
      Eigen::Map<RowMat>(out.d_q.row(i).data(), nv, n_th) = sens.topRows(nv);
      Mat d_force = Mat::Zero(3, n_th);
      for (int j : ee_surfaces_) {
        const PlaneContact* c = contacts_[static_cast<std::size_t>(j)];
        Vec dq, dv;
        PointJacobians scratch;
        c->normal_force_derivatives(dctx, point_jacobians(dctx, c->frame_id(), scratch), dq, dv);
        Eigen::RowVectorXd d_fn = dq.transpose() * sens.topRows(nv) + dv.transpose() * sens.middleRows(nv, nv);
        for (Eigen::Index m = 0; m < n_par; ++m) {
          const StepParam& p = params[static_cast<std::size_t>(m)];
          for (int e : p.elements)
            if (elements_[static_cast<std::size_t>(e)].get() == c) d_fn[m] += c->normal_force_param(dctx, p.attr);
        }
        d_force += c->normal() * d_fn + lat_der.middleRows(3 * j, 3);
      }
      if (!sensed_.empty()) d_force += lat_der.bottomRows(3);
      Eigen::Map<RowMat>(out.d_force.row(i).data(), 3, n_th) = d_force;
      chain(d, 2 * nv, n3, sens, next, lat_der);
      Eigen::Map<RowMat>(out.d_accel.row(i).data(), n3, n_th) = sens.middleRows(2 * nv + n3, n3);
    }
    // the engine's own stages (process_step's, the controller left out: the command is the recorded one)
    // With derivatives, past the engine's limits (a penetration, a speed) as the Python step goes: a Jacobian is
    // asked of a state the plain replay refused (a least-squares start far off), and stops only where it is not
    // finite.
    Status st = stage_kinematics(state, k, t);
    if (st.code != Status::kOk && !derivatives) return st;
    const StepContext ctx{model_, data_, state.q, state.v, t, dt_, drift_};
    stage_forces(ctx, state);
    stage_sensors(state);
    out.q.row(i) = state.q.transpose();
    out.v.row(i) = state.v.transpose();
    out.accel.row(i) = Eigen::Map<const Eigen::RowVectorXd>(state.sensor_acc.data(), n3);
    Vec3 force = state.actuator_force_prev;
    for (int j : ee_surfaces_)
      force += contacts_[static_cast<std::size_t>(j)]->force() + state.friction_prev.row(j).transpose();
    out.force.row(i) = force.transpose();
    out.rows = i + 1;
    if (i + 1 == n) break;  // the last sample is read, not stepped
    stage_actuation(ctx, state);
    stage_dynamics(state);
    st = stage_integrate(state, k, t);
    if (st.code != Status::kOk) return st;
  }
  return Status{};
}

}  // namespace fbmm
