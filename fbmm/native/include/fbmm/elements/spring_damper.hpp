// A linear spring-damper between two points (frames), the twin of fbmm.forces.SpringDamper
// (fbmm/forces/spring_damper.py). Added as the worked example of docs/design.md §4, "Adding a force element".
#pragma once

#include <string>
#include <vector>

#include "fbmm/engine.hpp"

namespace fbmm {

/// f = -k (L - rest) - c dL/dt along u = (p_b - p_a) / L, L = |p_b - p_a|: the force f u acts on b and -f u on a,
/// tau = (J_b - J_a)^T f u (J the frames' translational LOCAL_WORLD_ALIGNED Jacobians). At L = 0 the direction is
/// undefined and no force acts (f is still reported).
class SpringDamper final : public ForceElement {
 public:
  SpringDamper(std::string name, int frame_a, int frame_b, double k, double c, double rest, int nv);
  void compute(const StepContext& ctx, Vec& tau) override;
  std::vector<Channel> channels() const override { return {{"force", 1}, {"length", 1}}; }
  const double* values() const override { return values_; }

 private:
  int frame_a_, frame_b_;
  double k_, c_, rest_;
  Jacobian jac_a_, jac_b_;
  double values_[2] = {0.0, 0.0};
};

}  // namespace fbmm
