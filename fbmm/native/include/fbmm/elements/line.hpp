// The line between two frames' origins, for the elements that act along it (SpringDamper, Maxwell): one home for
// its geometry, as fbmm.forces.base.line_between is in Python.
#pragma once

#include <pinocchio/algorithm/frames.hpp>

#include "fbmm/engine.hpp"

namespace fbmm {

/// The unit vector u = (p_b - p_a) / L (zero at L = 0) and the distance L.
struct Line {
  Vec3 u;
  double length;
};

/// The line from frame a's origin to frame b's at the kinematics in ctx.data; jac_a and jac_b (6 x nv) get the
/// frames' LOCAL_WORLD_ALIGNED Jacobians (their top rows: the points' translational Jacobians).
inline Line line_between(const StepContext& ctx, int frame_a, int frame_b, Jacobian& jac_a, Jacobian& jac_b) {
  constexpr auto kLWA = pinocchio::LOCAL_WORLD_ALIGNED;
  jac_a.setZero();
  jac_b.setZero();
  pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_a, kLWA, jac_a);
  pinocchio::getFrameJacobian(ctx.model, ctx.data, frame_b, kLWA, jac_b);
  const Vec3 d = ctx.data.oMf[frame_b].translation() - ctx.data.oMf[frame_a].translation();
  const double length = d.norm();
  return Line{length > 0.0 ? Vec3(d / length) : Vec3::Zero(), length};
}

/// Add the generalised force of `force` acting on b and -`force` on a: (J_b - J_a)^T force.
inline void add_line_force(const Jacobian& jac_a, const Jacobian& jac_b, const Vec3& force, Vec& tau) {
  tau += jac_b.topRows<3>().transpose() * force - jac_a.topRows<3>().transpose() * force;
}

}  // namespace fbmm
