// fbmm::SpringDamper (fbmm/elements/spring_damper.hpp).
#include "fbmm/elements/spring_damper.hpp"

#include "fbmm/elements/line.hpp"

namespace fbmm {

SpringDamper::SpringDamper(std::string name, int frame_a, int frame_b, double k, double c, double rest, int nv)
    : ForceElement(std::move(name)), frame_a_(frame_a), frame_b_(frame_b), k_(k), c_(c), rest_(rest),
      jac_a_(Jacobian::Zero(6, nv)), jac_b_(Jacobian::Zero(6, nv)) {}

void SpringDamper::compute(const StepContext& ctx, Vec& tau) {
  const Line line = line_between(ctx, frame_a_, frame_b_, jac_a_, jac_b_);
  const Vec3 rate = jac_b_.topRows<3>() * ctx.v - jac_a_.topRows<3>() * ctx.v;
  const double f = -k_ * (line.length - rest_) - c_ * line.u.dot(rate);
  add_line_force(jac_a_, jac_b_, f * line.u, tau);
  values_[0] = f;
  values_[1] = line.length;
}

}  // namespace fbmm
