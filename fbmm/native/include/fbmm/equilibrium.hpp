// The static equilibrium of the flexible coordinates (the C++ twin of fbmm.Robot.static_equilibrium).
#pragma once

#include <memory>
#include <vector>

#include "fbmm/engine.hpp"

namespace fbmm {

/// The configuration where the flexible coordinates (v indices `flexible`) balance gravity against the
/// passive elements at rest, the other coordinates held at q_ref:  G(q)[f] = (tau_passive(q, 0) + J_ee^T f_ee)[f],
/// moving only the flexible coordinates through pinocchio::integrate from q_ref, to the root's rounding (the
/// Python method polishes its root the same way, so the two agree to rounding). `ee_force` may be null.
/// Newton's method with a central-difference Jacobian. For many nearby configurations (the rows of a run) two
/// hints make it cheaper without changing the root: `jacobian` (n x n, the one the previous solve left there) is
/// used as a chord with Broyden's updates while each step at least halves the residual, and recomputed where a
/// step does not; `near` (a configuration, e.g. the previous root) gives the start of the flexible coordinates.
/// If the hinted solve fails it is redone from q_ref without them. Throws std::runtime_error if it does not converge.
Vec static_equilibrium(const Model& model, Data& data, const std::vector<std::shared_ptr<ForceElement>>& elements,
                       const Vec& q_ref, const std::vector<int>& flexible, const Vec3* ee_force, int ee_frame,
                       Mat* jacobian = nullptr, const Vec* near = nullptr);

/// The stiffness the flexible coordinates feel at q: d r / d q (n_f x nv) of their static residual
/// r(q) = G(q)[f] - tau_passive(q, 0)[f], by central differences of `step` on the configuration manifold
/// (pinocchio::integrate), the twin of controllers.arm_damping.static_stiffness. `data` is overwritten.
Mat static_stiffness(const Model& model, Data& data, const std::vector<std::shared_ptr<ForceElement>>& elements,
                     const std::vector<int>& flexible, const Vec& q, double step = 1e-6);

}  // namespace fbmm
