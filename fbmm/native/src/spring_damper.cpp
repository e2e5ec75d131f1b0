// fbmm::SpringDamper (fbmm/elements/spring_damper.hpp).
#include "fbmm/elements/spring_damper.hpp"

#include <pinocchio/algorithm/frames.hpp>

namespace fbmm {

SpringDamper::SpringDamper(std::string name, int frame_a, int frame_b, double k, double c, double rest, int nv)
    : ForceElement(std::move(name)), frame_a_(frame_a), frame_b_(frame_b), k_(k), c_(c), rest_(rest),
      jac_a_(Jacobian::Zero(6, nv)), jac_b_(Jacobian::Zero(6, nv)) {}

void SpringDamper::compute(const StepContext& ctx, Vec& tau) {
  constexpr auto kLWA = pinocchio::LOCAL_WORLD_ALIGNED;
  jac_a_.setZero();
  jac_b_.setZero();
  pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_a_, kLWA, jac_a_);
  pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_b_, kLWA, jac_b_);
  const Vec3 d = ctx.data.oMf[frame_b_].translation() - ctx.data.oMf[frame_a_].translation();
  const double length = d.norm();
  const Vec3 u = length > 0.0 ? Vec3(d / length) : Vec3::Zero();
  const Vec3 rate = jac_b_.topRows<3>() * ctx.v - jac_a_.topRows<3>() * ctx.v;
  const double f = -k_ * (length - rest_) - c_ * u.dot(rate);
  const Vec3 force = f * u;
  tau += jac_b_.topRows<3>().transpose() * force - jac_a_.topRows<3>().transpose() * force;
  values_[0] = f;
  values_[1] = length;
}

}  // namespace fbmm
