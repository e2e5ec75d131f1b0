// The built-in force elements and actuators; each is the twin of its Python class in fbmm/forces/.
#include <algorithm>

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>

#include "fbmm/engine.hpp"

namespace fbmm {
namespace {

constexpr auto kLWA = pinocchio::LOCAL_WORLD_ALIGNED;

}  // namespace

LinearSuspension::LinearSuspension(std::string name, int iq, int iv, double k, double c, double rest)
    : ForceElement(std::move(name)), iq_(iq), iv_(iv), k_(k), c_(c), rest_(rest) {}

void LinearSuspension::compute(const StepContext& ctx, Vec& tau) {
  const double d = ctx.q[iq_] - rest_;
  const double f = -k_ * d - c_ * ctx.v[iv_];
  tau[iv_] += f;
  values_[0] = f;
  values_[1] = d;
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

Vec3 PointActuator::world_force() const {
  Vec3 f = Vec3::Zero();
  for (Eigen::Index i = 0; i < force_.size(); ++i) f += force_[i] * direction_;
  return f;
}

}  // namespace fbmm
