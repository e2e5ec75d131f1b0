// AVEE and AVCB: the twins of controllers/avee.py and avcb.py.
#include <stdexcept>
#include <string>

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>

#include "controllers/kernels.hpp"
#include "fbmm/equilibrium.hpp"

namespace controllers {
namespace {

constexpr auto kLWA = pinocchio::LOCAL_WORLD_ALIGNED;

}  // namespace

AVEE::AVEE(RobotSpec robot, Vec3 normal, std::shared_ptr<fbmm::Trajectory> trajectory, std::vector<int> rows,
           double K_I, double K_D, double K_P, int actuator_offset)
    : robot_(std::move(robot)), normal_(std::move(normal)), trajectory_(std::move(trajectory)), rows_(std::move(rows)),
      K_I_(K_I), K_D_(K_D), K_P_(K_P), offset_(actuator_offset) {}

namespace {

/// AVEE's law (controllers.avee.AVEE, eq. 15): the force along the normal, zero out of contact; y: the EE's
/// normal offset from its contact equilibrium.
double avee_law(const Kinematics& k, const fbmm::Measurement& m, int ee_frame, const Vec3& normal,
                const fbmm::Trajectory& trajectory, const std::vector<int>& rows, double K_I, double K_D, double K_P,
                double& y) {
  const auto ee = static_cast<pinocchio::FrameIndex>(ee_frame);
  const Vec3 p = k.data.oMf[ee].translation();
  Vec3 p_eq = p;
  Vec xd, xd_dot, xd_ddot;
  trajectory.eval(m.t, xd, xd_dot, xd_ddot);
  for (std::size_t r = 0; r < rows.size(); ++r) p_eq[rows[r]] = xd[static_cast<Eigen::Index>(r)];
  y = normal.dot(p - p_eq);
  const double y_dot = normal.dot(pinocchio::getFrameVelocity(k.model, k.data, ee, kLWA).linear());
  double f = 0.0;
  if (m.in_contact) {
    const double y_ddot = normal.dot(m.accel.row(0).transpose());
    f = -(K_I * y_ddot + K_D * y_dot + K_P * y);
  }
  return f;
}

}  // namespace

void AVEE::compute(const Kinematics& k, const fbmm::Measurement& m, double*, fbmm::Command& out, double* info) {
  double y = 0.0;
  out.active[offset_] = avee_law(k, m, robot_.ee_frame, normal_, *trajectory_, rows_, K_I_, K_D_, K_P_, y);
  info[0] = y;
}

Agent::Agent(RobotSpec robot, int mode, int actuator_offset, int n_points, Vec3 normal,
             std::shared_ptr<fbmm::Trajectory> trajectory, std::vector<int> rows)
    : robot_(std::move(robot)), mode_(mode), offset_(actuator_offset), n_points_(n_points), normal_(std::move(normal)),
      trajectory_(std::move(trajectory)), rows_(std::move(rows)) {
  if (mode_ < kForce || mode_ > kGains) throw std::invalid_argument("agent: mode is 0 (force), 1 (residual) or 2 (gains)");
  if (mode_ != kResidual && actuator_offset < 0) throw std::invalid_argument("agent: the AVEE actuator is needed");
  if (mode_ == kGains && trajectory_ == nullptr) throw std::invalid_argument("agent: gains mode needs the trajectory");
  if (n_points_ < 1) throw std::invalid_argument("agent: at least the EE accelerometer");
  for (int i : robot_.arm)
    if (i < 0 || i >= robot_.nv) throw std::invalid_argument("agent: an arm index outside nv");
  action_size_ = mode_ == kForce ? 1 : mode_ == kResidual ? static_cast<int>(robot_.arm.size()) : 3;
  observation_size_ = 1 + robot_.nq + robot_.nv + 3 + 1 + 3 * n_points_;
}

void Agent::compute(const Kinematics& k, const fbmm::Measurement& m, double* state, fbmm::Command& out,
                    double* info) {
  // The observation: sims.gym.FbmmEnv._observation's layout, from this call's measurement.
  if (m.q.size() != robot_.nq || m.v.size() != robot_.nv || m.accel.rows() != n_points_)
    throw std::length_error("agent: the measurement does not have the robot's sizes");
  const double* action = state;
  double* obs = state + action_size_;
  obs[0] = m.t;
  std::copy(m.q.data(), m.q.data() + robot_.nq, obs + 1);
  std::copy(m.v.data(), m.v.data() + robot_.nv, obs + 1 + robot_.nq);
  double* rest = obs + 1 + robot_.nq + robot_.nv;
  for (int i = 0; i < 3; ++i) rest[i] = m.ee_force[i];
  rest[3] = m.in_contact ? 1.0 : 0.0;
  for (int p = 0; p < n_points_; ++p)
    for (int c = 0; c < 3; ++c) rest[4 + 3 * p + c] = m.accel(p, c);
  if (mode_ == kForce) {
    out.active[offset_] += action[0];
  } else if (mode_ == kResidual) {
    for (std::size_t j = 0; j < robot_.arm.size(); ++j) out.tau[robot_.arm[j]] += action[j];
  } else {
    double y = 0.0;
    out.active[offset_] +=
        avee_law(k, m, robot_.ee_frame, normal_, *trajectory_, rows_, action[0], action[1], action[2], y);
    info[0] = y;
  }
}

AVCB::AVCB(RobotSpec robot, double K_I, double K_D, double K_P, int actuator_offset, bool has_reference,
           Vec reference_q)
    : robot_(std::move(robot)), K_I_(K_I), K_D_(K_D), K_P_(K_P), offset_(actuator_offset),
      has_reference_(has_reference), reference_q_(std::move(reference_q)), own_(fbmm::Model()) {}

void AVCB::reset(const Kinematics& k, const fbmm::Measurement& m, double* state) {
  remake_data(own_, k.model);
  const Vec q_ref = has_reference_ ? reference_q_
                                   : fbmm::static_equilibrium(k.model, own_, robot_.passive, m.q, robot_.flexible,
                                                              nullptr, robot_.ee_frame);
  pinocchio::framesForwardKinematics(k.model, own_, q_ref);
  for (std::size_t i = 0; i < robot_.suspension_frames.size(); ++i)
    state[i] = own_.oMf[static_cast<std::size_t>(robot_.suspension_frames[i])].translation()[2];
}

void AVCB::compute(const Kinematics& k, const fbmm::Measurement& m, double* state, fbmm::Command& out,
                   double* info) {
  for (std::size_t i = 0; i < robot_.suspension_frames.size(); ++i) {
    const auto f = static_cast<pinocchio::FrameIndex>(robot_.suspension_frames[i]);
    const double y = k.data.oMf[f].translation()[2] - state[i];
    const double y_dot = pinocchio::getFrameVelocity(k.model, k.data, f, kLWA).linear()[2];
    const double y_ddot = m.accel(static_cast<Eigen::Index>(i) + 1, 2);
    out.active[offset_ + static_cast<int>(i)] = -(K_I_ * y_ddot + K_D_ * y_dot + K_P_ * y);
    info[i] = y;
  }
}

}  // namespace controllers
