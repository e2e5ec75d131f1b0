// A Maxwell element (a spring in series with a damper) between two points, the twin of fbmm.forces.Maxwell
// (fbmm/forces/maxwell.py): the worked example of a force element with memory (docs/design.md §4).
#pragma once

#include <string>
#include <vector>

#include "fbmm/engine.hpp"

namespace fbmm {

/// With L = |p_b - p_a|, u = (p_b - p_a) / L and the damper's extension x (the element's memory), the spring
/// carries f = -k (L - rest - x) along u (f u on b, -f u on a; no force at L = 0). Over a step the extension
/// L - rest is held and the damper relaxes exactly: x+ = e + (x - e) exp(-dt k / c), e = L - rest.
class Maxwell final : public ForceElement {
 public:
  Maxwell(std::string name, int frame_a, int frame_b, double k, double c, double rest, double x0, int nv);
  void compute(const StepContext& ctx, Vec& tau) override;
  int memory_size() const override { return 1; }
  void initial_memory(double* out) const override { out[0] = x0_; }
  void compute_with_memory(const StepContext& ctx, const double* memory, double* memory_next, Vec& tau) override;
  std::vector<Channel> channels() const override { return {{"force", 1}, {"length", 1}, {"damper_extension", 1}}; }
  const double* values() const override { return values_; }

 private:
  int frame_a_, frame_b_;
  double k_, c_, rest_, x0_;
  Jacobian jac_a_, jac_b_;
  double values_[3] = {0.0, 0.0, 0.0};
};

}  // namespace fbmm
