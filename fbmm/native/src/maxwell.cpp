// fbmm::Maxwell (fbmm/elements/maxwell.hpp).
#include "fbmm/elements/maxwell.hpp"

#include <cmath>

#include "fbmm/elements/line.hpp"

namespace fbmm {

Maxwell::Maxwell(std::string name, int frame_a, int frame_b, double k, double c, double rest, double x0, int nv)
    : ForceElement(std::move(name)), frame_a_(frame_a), frame_b_(frame_b), k_(k), c_(c), rest_(rest), x0_(x0),
      jac_a_(Jacobian::Zero(6, nv)), jac_b_(Jacobian::Zero(6, nv)) {}

void Maxwell::compute(const StepContext& ctx, Vec& tau) {
  double next = 0.0;
  compute_with_memory(ctx, &x0_, &next, tau);
}

void Maxwell::compute_with_memory(const StepContext& ctx, const double* memory, double* memory_next, Vec& tau) {
  const Line line = line_between(ctx, frame_a_, frame_b_, jac_a_, jac_b_);
  const double x = memory[0];
  const double extension = line.length - rest_;
  const double f = -k_ * (extension - x);
  add_line_force(jac_a_, jac_b_, f * line.u, tau);
  memory_next[0] = extension + (x - extension) * std::exp(-ctx.dt * k_ / c_);
  values_[0] = f;
  values_[1] = line.length;
  values_[2] = x;
}

}  // namespace fbmm
