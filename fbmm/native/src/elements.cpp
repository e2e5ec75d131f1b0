// The built-in force elements and actuators; each is the twin of its Python class in fbmm/forces/.
#include <algorithm>

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics-derivatives.hpp>

#include "fbmm/engine.hpp"

namespace fbmm {
namespace {

constexpr auto kLWA = pinocchio::LOCAL_WORLD_ALIGNED;

}  // namespace

namespace {

/// point_jacobians into `out` (its matrices reused when of the same size), the workspace one per thread.
void point_jacobians_into(const Model& model, Data& data, int frame_id, PointJacobians& out) {
  const Eigen::Index nv = model.nv;
  thread_local Jacobian jac;
  thread_local pinocchio::Tensor<double, 3> hess;
  jac.setZero(6, nv);
  if (hess.dimension(0) != 6 || hess.dimension(1) != nv || hess.dimension(2) != nv) hess.resize(6, nv, nv);
  hess.setZero();
  pinocchio::getFrameJacobian(model, data, static_cast<pinocchio::FrameIndex>(frame_id), kLWA, jac);
  out.J = jac.topRows<3>();
  pinocchio::getFrameKinematicHessian(model, data, static_cast<pinocchio::FrameIndex>(frame_id), kLWA, hess);
  for (int a = 0; a < 3; ++a) {
    out.H[static_cast<std::size_t>(a)].resize(nv, nv);
    for (Eigen::Index k = 0; k < nv; ++k)
      for (Eigen::Index i = 0; i < nv; ++i) out.H[static_cast<std::size_t>(a)](i, k) = hess(a, i, k);
  }
}

}  // namespace

PointJacobians point_jacobians(const Model& model, Data& data, int frame_id) {
  PointJacobians out;
  point_jacobians_into(model, data, frame_id, out);
  return out;
}

const PointJacobians& PointJacobianCache::get(const Model& model, Data& data, int frame_id) {
  for (std::size_t i = 0; i < used_; ++i)
    if (items_[i].first == frame_id) return items_[i].second;
  if (used_ == items_.size()) items_.emplace_back();  // a deque: the references given out stay valid
  auto& slot = items_[used_++];
  slot.first = frame_id;
  point_jacobians_into(model, data, frame_id, slot.second);
  return slot.second;
}

const PointJacobians& point_jacobians(const StepContext& ctx, int frame_id, PointJacobians& scratch) {
  if (ctx.points != nullptr) return ctx.points->get(ctx.model, ctx.data, frame_id);
  point_jacobians_into(ctx.model, ctx.data, frame_id, scratch);
  return scratch;
}

Eigen::Matrix<double, 3, Eigen::Dynamic> contract_velocity(const PointJacobians& pj, const Vec& x) {
  Eigen::Matrix<double, 3, Eigen::Dynamic> out(3, pj.J.cols());
  for (int a = 0; a < 3; ++a) out.row(a) = x.transpose() * pj.H[static_cast<std::size_t>(a)];
  return out;
}

Mat contract_force(const PointJacobians& pj, const Vec3& w) {
  return w[0] * pj.H[0] + w[1] * pj.H[1] + w[2] * pj.H[2];
}

LinearSuspension::LinearSuspension(std::string name, int iq, int iv, double k, double c, double rest)
    : ForceElement(std::move(name)), iq_(iq), iv_(iv), k_(k), c_(c), rest_(rest) {}

void LinearSuspension::compute(const StepContext& ctx, Vec& tau) {
  const double d = ctx.q[iq_] - rest_;
  const double f = -k_ * d - c_ * ctx.v[iv_];
  tau[iv_] += f;
  values_[0] = f;
  values_[1] = d;
}

bool LinearSuspension::has_derivatives(const Model& model) const {
  // the tangent perturbation moves q_j one for one only on a one-coordinate joint (as the Python twin)
  for (pinocchio::JointIndex j = 1; j < static_cast<pinocchio::JointIndex>(model.njoints); ++j)
    if (model.idx_vs[j] == iv_) return model.nqs[j] == 1 && model.idx_qs[j] == iq_;
  return false;
}

void LinearSuspension::add_derivatives(const StepContext&, Mat& kq, Mat& kv) const {
  kq(iv_, iv_) -= k_;
  kv(iv_, iv_) -= c_;
}

bool LinearSuspension::add_param_derivative(const StepContext& ctx, const std::string& attr, Vec& out) const {
  if (attr == "k") {
    out[iv_] -= ctx.q[iq_] - rest_;
  } else if (attr == "c") {
    out[iv_] -= ctx.v[iv_];
  } else {
    return false;
  }
  return true;
}

Tyre::Tyre(std::string name, int frame_id, double K1, double K2, double c, double z0, bool unilateral, int nv)
    : ForceElement(std::move(name)), frame_id_(frame_id), K1_(K1), K2_(K2), c_(c), z0_(z0), unilateral_(unilateral),
      jac_(Jacobian::Zero(6, nv)) {}

double Tyre::force_law(double delta, double delta_dot) const {
  if (unilateral_ && delta < 0.0) return 0.0;
  const double f = (K1_ * delta + K2_) * delta + c_ * delta_dot;
  return unilateral_ ? std::max(f, 0.0) : f;
}

void Tyre::compute(const StepContext& ctx, Vec& tau) {
  const double z = ctx.data.oMf[frame_id_].translation()[2];
  const double vz = pinocchio::getFrameVelocity(ctx.model, ctx.data, frame_id_, kLWA).linear()[2];
  const double delta = z0_ - z;
  const double f = force_law(delta, -vz);
  jac_.setZero();
  pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_id_, kLWA, jac_);
  tau += jac_.row(2).transpose() * f;
  values_[0] = f;
  values_[1] = delta;
}

void Tyre::add_derivatives(const StepContext& ctx, Mat& kq, Mat& kv) const {
  // τ = J_zᵀ f(δ, δ̇): ∂δ/∂q = −J_z, ∂δ̇/∂q = −vᵀH_z, ∂δ̇/∂v = −J_z (Tyre.tau_derivatives)
  PointJacobians scratch;
  const PointJacobians& pj = point_jacobians(ctx, frame_id_, scratch);
  const Vec jz = pj.J.row(2).transpose();
  const double delta = z0_ - ctx.data.oMf[frame_id_].translation()[2];
  const double delta_dot = -jz.dot(ctx.v);
  if (exerts_nothing(delta, delta_dot)) return;
  const double f = force_law(delta, delta_dot);
  const double df_ddelta = 2.0 * K1_ * delta + K2_;
  const Vec df_dq = -df_ddelta * jz - c_ * (ctx.v.transpose() * pj.H[2]).transpose();
  kq += jz * df_dq.transpose() + f * pj.H[2];
  kv += jz * (-c_ * jz).transpose();
}

bool Tyre::add_param_derivative(const StepContext& ctx, const std::string& attr, Vec& out) const {
  if (attr != "K1" && attr != "K2" && attr != "c") return false;
  Jacobian jac = Jacobian::Zero(6, ctx.model.nv);
  pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_id_, kLWA, jac);
  const Vec jz = jac.row(2).transpose();
  const double delta = z0_ - ctx.data.oMf[frame_id_].translation()[2];
  const double delta_dot = -jz.dot(ctx.v);
  if (exerts_nothing(delta, delta_dot)) return true;
  const double d = attr == "K1" ? delta * delta : (attr == "K2" ? delta : delta_dot);
  out += d * jz;
  return true;
}

PlaneContact::PlaneContact(std::string name, int frame_id, const Vec3& point, const Vec3& normal,
                           const Eigen::Matrix<double, 2, 3>& tangents, double stiffness, double damping, double mu,
                           double slip_velocity, int nv)
    : ForceElement(std::move(name)), jacobian(3, nv), frame_id_(frame_id), point_(point), normal_(normal),
      tangents_(tangents), stiffness_(stiffness), damping_(damping), mu_(mu), slip_velocity_(slip_velocity),
      jac_(Jacobian::Zero(6, nv)) {
  jacobian.setZero();
}

double PlaneContact::normal_force_at(const Model& model, const Data& data, double* delta_out) const {
  const Vec3 p = data.oMf[frame_id_].translation();
  const double delta = penetration(p);
  if (delta_out != nullptr) *delta_out = delta;
  double fn = 0.0;
  if (delta > 0.0) {
    const Vec3 vel = pinocchio::getFrameVelocity(model, data, frame_id_, kLWA).linear();
    fn = std::max(0.0, stiffness_ * delta - damping_ * normal_.dot(vel));
  }
  return fn;
}

void PlaneContact::compute(const StepContext& ctx, Vec& tau) {
  double delta = 0.0;
  const double fn = normal_force_at(ctx.model, ctx.data, &delta);
  values_[1] = delta;
  for (int i = 2; i < 5; ++i) values_[i] = 0.0;  // friction comes later (the engine's joint solve)
  values_[8] = 0.0;
  in_contact = fn > 0.0;
  values_[0] = fn;
  const Vec3 force = fn * normal_;
  for (int i = 0; i < 3; ++i) values_[5 + i] = force[i];
  if (in_contact) {
    jac_.setZero();
    pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_id_, kLWA, jac_);
    jacobian = jac_.topRows<3>();
    tau += jacobian.transpose() * force;
  }
}

double PlaneContact::normal_force_derivatives(const StepContext& ctx, Vec& dq, Vec& dv) const {
  PointJacobians scratch;
  return normal_force_derivatives(ctx, point_jacobians(ctx, frame_id_, scratch), dq, dv);
}

double PlaneContact::normal_force_derivatives(const StepContext& ctx, const PointJacobians& pj, Vec& dq,
                                              Vec& dv) const {
  const Eigen::Index nv = ctx.model.nv;
  const double delta = penetration(ctx.data.oMf[frame_id_].translation());
  const Vec n_jac = pj.J.transpose() * normal_;
  const double fn = stiffness_ * delta - damping_ * n_jac.dot(ctx.v);
  dq = Vec::Zero(nv);
  dv = Vec::Zero(nv);
  if (!(delta > 0.0 && fn > 0.0)) return 0.0;
  const Mat n_hess = contract_force(pj, normal_);  // (i, k) = ∂(nᵀJ)_i/∂δq_k
  dq = -stiffness_ * n_jac - damping_ * (ctx.v.transpose() * n_hess).transpose();
  dv = -damping_ * n_jac;
  return fn;
}

void PlaneContact::add_derivatives(const StepContext& ctx, Mat& kq, Mat& kv) const {
  // τ = Jᵀn f_n (PlaneContact.tau_derivatives); friction is the engine's solve, differentiated there
  PointJacobians scratch;
  const PointJacobians& pj = point_jacobians(ctx, frame_id_, scratch);
  Vec dq, dv;
  const double fn = normal_force_derivatives(ctx, pj, dq, dv);
  if (fn == 0.0) return;
  const Vec n_jac = pj.J.transpose() * normal_;
  kq += n_jac * dq.transpose() + fn * contract_force(pj, normal_);
  kv += n_jac * dv.transpose();
}

double PlaneContact::normal_force_param(const StepContext& ctx, const std::string& attr) const {
  Jacobian jac = Jacobian::Zero(6, ctx.model.nv);
  pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_id_, kLWA, jac);
  const double delta = penetration(ctx.data.oMf[frame_id_].translation());
  const double n_vel = normal_.dot(jac.topRows<3>() * ctx.v);
  if (!(delta > 0.0 && stiffness_ * delta - damping_ * n_vel > 0.0)) return 0.0;
  if (attr == "stiffness") return delta;
  if (attr == "damping") return -n_vel;
  return 0.0;
}

bool PlaneContact::add_param_derivative(const StepContext& ctx, const std::string& attr, Vec& out) const {
  if (attr != "stiffness" && attr != "damping" && attr != "mu") return false;
  if (attr == "mu") return true;
  Jacobian jac = Jacobian::Zero(6, ctx.model.nv);
  pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_id_, kLWA, jac);
  out += normal_force_param(ctx, attr) * (jac.topRows<3>().transpose() * normal_);
  return true;
}

void PlaneContact::set_friction(const Vec3& f, bool sticking) {
  for (int i = 0; i < 3; ++i) {
    values_[2 + i] = f[i];
    values_[5 + i] += f[i];
  }
  values_[8] = sticking ? 1.0 : 0.0;
}

JointActuator::JointActuator(std::string name, std::vector<int> iv)
    : Actuator(std::move(name), static_cast<int>(iv.size())), iv_(std::move(iv)) {}

void JointActuator::compute(const StepContext&, const double* command, Vec& tau) {
  for (std::size_t i = 0; i < iv_.size(); ++i) {
    tau[iv_[i]] += command[i];
    force_[static_cast<Eigen::Index>(i)] = command[i];
  }
}

void JointActuator::add_derivatives(const StepContext&, const double*, Mat&, Eigen::Ref<Mat> du) const {
  for (std::size_t i = 0; i < iv_.size(); ++i) du(iv_[i], static_cast<Eigen::Index>(i)) += 1.0;
}

PointActuator::PointActuator(std::string name, std::vector<int> frame_ids, const Vec3& direction,
                             const PlaneContact* gate, int nv)
    : Actuator(std::move(name), static_cast<int>(frame_ids.size())), frame_ids_(std::move(frame_ids)),
      direction_(direction), gate_(gate), jac_(Jacobian::Zero(6, nv)) {}

void PointActuator::compute(const StepContext& ctx, const double* command, Vec& tau) {
  if (gate_ != nullptr && !gate_->in_contact) {
    force_.setZero();
    return;
  }
  for (std::size_t i = 0; i < frame_ids_.size(); ++i) {
    const double u = command[i];
    force_[static_cast<Eigen::Index>(i)] = u;
    if (u != 0.0) {
      jac_.setZero();
      pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_ids_[i], kLWA, jac_);
      tau += jac_.topRows<3>().transpose() * (u * direction_);
    }
  }
}

void PointActuator::add_derivatives(const StepContext& ctx, const double* command, Mat& kq,
                                    Eigen::Ref<Mat> du) const {
  if (!active()) return;
  PointJacobians scratch;
  for (std::size_t i = 0; i < frame_ids_.size(); ++i) {
    const PointJacobians& pj = point_jacobians(ctx, frame_ids_[i], scratch);
    if (command[i] != 0.0) kq += command[i] * contract_force(pj, direction_);
    du.col(static_cast<Eigen::Index>(i)) += pj.J.transpose() * direction_;
  }
}

Vec3 PointActuator::world_force() const {
  Vec3 f = Vec3::Zero();
  for (Eigen::Index i = 0; i < force_.size(); ++i) f += force_[i] * direction_;
  return f;
}

}  // namespace fbmm
