// The derivatives of one native step (the twin of fbmm/step_jacobian.py's StepLinearisation; docs/design.md §10).
//
// The plant state z = (δq, v, p, α): a tangent perturbation of the configuration (q ⊕ δq, Pinocchio's convention),
// the velocity, the accelerometer points' world velocities of the previous step and the filtered accelerations
// (n_points × 3 each, row-major); the input u = (tau_cmd, active_cmd). Engine::linearise gives A = ∂z⁺/∂z,
// B = ∂z⁺/∂u, the derivatives in chosen model parameters (P) and those of the latency forces the force sensor
// reads one step later (each surface's friction, then the sensed actuators' force). Everything comes from
// Pinocchio's analytical derivatives (computeABADerivatives, the kinematic Hessians, computeRNEADerivatives of the
// gravity-free model for ∂(M x)/∂q) and each element's own derivative (ForceElement::add_derivatives); the joint
// Coulomb solve is differentiated by the implicit-function theorem at its fixed point, as the Python twin does.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <deque>
#include <string>
#include <utility>
#include <vector>

#include <pinocchio/multibody.hpp>

namespace fbmm {

/// A model parameter to differentiate in: `attr` of the engine elements `elements` (indices in the engine's
/// element order, passive elements then contacts), one value shared by all of them (the four tyres' K1).
struct StepParam {
  std::vector<int> elements;
  std::string attr;
};

/// One step's derivatives (see the file comment); matrices column-major, numpy takes them as they are.
struct StepDerivatives {
  Eigen::VectorXd q_next, v_next;
  Eigen::MatrixXd A, B, P;            ///< (nz, nz), (nz, nu), (nz, n_params)
  Eigen::MatrixXd latency_z, latency_u, latency_p;  ///< (n_latency, nz / nu / n_params)
  Eigen::VectorXd latency;            ///< (n_latency): the latency forces themselves
  bool friction = false;              ///< a contact with friction was active
};

/// One planning node: n steps with the command held, z = (δq, v) only: F_x = A_n ⋯ A_1,
/// F_u = Σ_i A_n ⋯ A_{i+1} B_i.
struct NodeDerivatives {
  Eigen::VectorXd q_next, v_next;
  Eigen::MatrixXd Fx, Fu;  ///< (2 nv, 2 nv), (2 nv, nv + n_active)
  bool friction = false;
};

/// The sensor channels of an open-loop replay (Engine::channel_pass), one row per sample from the start state, and
/// with a start sensitivity S_0 their forward sensitivities S_{k+1} = A_k S_k + [P_k 0] (the twin of
/// fbmm/identify.py's _Problem.sensitivities; docs/design.md §12). Row-major: row i of a derivative block is the
/// (rows, n_th) matrix of sample i flattened, numpy's reshape(n, rows, n_th).
struct ChannelPass {
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> q, v;  ///< (n, nq), (n, nv) the state
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> accel;  ///< (n, 3 n_points) filtered
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> force;  ///< (n, 3) the EE force sensor, noise-free
  /// With derivatives: ∂δq (n, nv·n_th), ∂accel (n, 3 n_points·n_th), ∂force (n, 3·n_th); else empty.
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> d_q, d_accel, d_force;
  std::int64_t rows = 0;  ///< the samples written (n, or fewer when the replay diverged or was interrupted)
};

/// The translational LOCAL_WORLD_ALIGNED Jacobian of a frame's origin J (3, nv) and its configuration derivative
/// H[a](i, k) = ∂J(a, i)/∂δq_k (getFrameKinematicHessian), from a data holding forwardKinematics,
/// updateFramePlacements, computeJointJacobians and computeJointKinematicHessians of the same q.
struct PointJacobians {
  Eigen::Matrix<double, 3, Eigen::Dynamic> J;
  std::array<Eigen::MatrixXd, 3> H;
};
PointJacobians point_jacobians(const pinocchio::Model& model, pinocchio::Data& data, int frame_id);

/// The PointJacobians of frames at one state of a data, each computed once: one linearised step asks the same frame
/// of several parts (a contact's normal force for its τ, the friction solve and the force sensor; a tyre and the
/// accelerometer at its suspension point). clear() when the data's state changes; the storage is kept, and a
/// reference get() returned stays valid until then.
class PointJacobianCache {
 public:
  const PointJacobians& get(const pinocchio::Model& model, pinocchio::Data& data, int frame_id);
  void clear() { used_ = 0; }

 private:
  std::deque<std::pair<int, PointJacobians>> items_;
  std::size_t used_ = 0;
};

/// Σ_i H[a](i, ·) x_i for each a: ∂(J x)/∂δq (3, nv) for a fixed x.
Eigen::Matrix<double, 3, Eigen::Dynamic> contract_velocity(const PointJacobians& pj, const Eigen::VectorXd& x);

/// Σ_a w_a H[a]: ∂(Jᵀ w)/∂δq (nv, nv) for a fixed world vector w.
Eigen::MatrixXd contract_force(const PointJacobians& pj, const Eigen::Vector3d& w);

}  // namespace fbmm
