// The task-space kernels (SMIC, impedance): the twin of controllers/task.py, controllers/smic.py and
// controllers/impedance.py, in their order of operations.
#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/math/rpy.hpp>

#include "controllers/kernels.hpp"
#include "fbmm/equilibrium.hpp"

namespace controllers {
namespace {

constexpr auto kLWA = pinocchio::LOCAL_WORLD_ALIGNED;

Eigen::Matrix3d rotation_of(const Vec& q) {  // free-flyer quaternion (x, y, z, w) at q[3:7]
  const Eigen::Quaterniond quat(q[6], q[3], q[4], q[5]);
  return quat.toRotationMatrix();
}

double yaw_of(const Eigen::Matrix3d& r) { return pinocchio::rpy::matrixToRpy(r)[2]; }

}  // namespace

// The run state, in state_layout() order (build_layout): the continuous states first (SMIC's Z, s_int, z_dot, s;
// the arm damping's shift, shift_vel, a_damp and slow_rate; the end-point correction's estimate and engaged),
// then t_last, has_t_last, q_eq (nq), t_eq, q_arm_ref (arm size), base_ref (base size) and the arm damping's
// rate map, damping and refresh/filter clocks. The impedance law has no states: its Z..s entries stay after the
// continuous ones, unused, so that its layout without options is SMIC's.
struct TaskSpace::View {
  Eigen::Map<Vec> Z, s_int, z_dot, s;
  double& t_last;
  double& has_t_last;
  Eigen::Map<Vec> q_eq;
  double& t_eq;
  Eigen::Map<Vec> q_arm_ref, base_ref;
  Eigen::Map<Vec> shift, shift_vel, a_damp, slow_rate;
  Eigen::Map<Mat> rate_map;  ///< n_f x n_actuated
  Eigen::Map<Vec> damping;
  double* t_map;
  double* t_rate;
  double* has_t_rate;
  Eigen::Map<Vec> estimate;
  double* engaged;
};

TaskSpace::TaskSpace(RobotSpec robot, TaskOptions options, SMICGains gains)
    : robot_(std::move(robot)), opt_(std::move(options)), smic_(true), smic_gains_(std::move(gains)),
      dim_(static_cast<int>(opt_.rows.size())), own_(fbmm::Model()), stiffness_data_(fbmm::Model()) {
  act_ = robot_.base;
  act_.insert(act_.end(), robot_.arm.begin(), robot_.arm.end());
  build_layout();
}

TaskSpace::TaskSpace(RobotSpec robot, TaskOptions options, ImpedanceGains gains)
    : robot_(std::move(robot)), opt_(std::move(options)), smic_(false), imp_gains_(std::move(gains)),
      dim_(static_cast<int>(opt_.rows.size())), own_(fbmm::Model()), stiffness_data_(fbmm::Model()) {
  act_ = robot_.base;
  act_.insert(act_.end(), robot_.arm.begin(), robot_.arm.end());
  build_layout();
}

void TaskSpace::build_layout() {
  if (opt_.endpoint_correction && !opt_.slow_feedback)
    throw std::invalid_argument("the end-point correction needs the slow task feedback");
  const int nact = static_cast<int>(act_.size());
  const int nf = static_cast<int>(robot_.flexible.size());
  if (opt_.arm_damping && (static_cast<int>(opt_.damping.zeta.size()) != nf ||
                           static_cast<int>(opt_.damping.actuated.size()) != nact))
    throw std::invalid_argument("arm damping: one zeta per flexible coordinate and the actuated v indices");
  layout_.clear();
  auto add = [this](const char* name, int size, int& slot) {
    slot = static_cast<int>(layout_.size());
    layout_.push_back({name, size});
  };
  auto law = [&] {
    add("Z", dim_, slot_.Z);
    add("s_int", dim_, slot_.s_int);
    add("z_dot", dim_, slot_.z_dot);
    add("s", dim_, slot_.s);
  };
  if (smic_) law();
  if (opt_.arm_damping) {  // the keys of TaskSpaceController.state()
    add("arm_damping.shift", nact, slot_.shift);
    add("arm_damping.shift_vel", nact, slot_.shift_vel);
    add("arm_damping.a_damp", nact, slot_.a_damp);
    if (opt_.damping.highpass > 0.0) add("arm_damping.slow_rate", nf, slot_.slow_rate);
  }
  if (opt_.endpoint_correction) {
    add("endpoint.estimate", dim_, slot_.estimate);
    add("endpoint.engaged", 1, slot_.engaged);
  }
  dynamic_ = static_cast<int>(layout_.size());
  if (!smic_) law();
  add("t_last", 1, slot_.t_last);
  add("has_t_last", 1, slot_.has_t_last);
  add("q_eq", robot_.nq, slot_.q_eq);
  add("t_eq", 1, slot_.t_eq);
  add("q_arm_ref", static_cast<int>(robot_.arm.size()), slot_.q_arm_ref);
  add("base_ref", robot_.free_flyer ? 3 : static_cast<int>(robot_.base.size()), slot_.base_ref);
  if (opt_.arm_damping) {
    add("arm_damping.rate_map", nf * nact, slot_.rate_map);
    add("arm_damping.damping", nf, slot_.damping);
    add("arm_damping.t_map", 1, slot_.t_map);
    add("arm_damping.t_rate", 1, slot_.t_rate);
    add("arm_damping.has_t_rate", 1, slot_.has_t_rate);
  }
  offset_.assign(layout_.size(), 0);
  for (std::size_t i = 1; i < layout_.size(); ++i) offset_[i] = offset_[i - 1] + layout_[i - 1].size;
}

std::vector<fbmm::Channel> TaskSpace::state_layout() const { return layout_; }

std::vector<fbmm::Channel> TaskSpace::info_layout() const {
  std::vector<fbmm::Channel> out = {{"x", dim_}, {"x_d", dim_}, {"e", dim_}, {"e_f", dim_}, {"F_d", dim_}};
  if (opt_.arm_damping) {
    const int nf = static_cast<int>(robot_.flexible.size());
    out.push_back({"rho_des", nf});
    out.push_back({"rho_arm", nf});
    out.push_back({"coupling_sv_min", 1, true});
  }
  if (opt_.endpoint_correction) out.push_back({"x_ref", dim_});
  if (smic_) {
    out.push_back({"s", dim_});
    out.push_back({"Z", dim_});
  }
  return out;
}

void TaskSpace::check_run_state(const fbmm::Model& model, const double* state) const {
  if (slot_.q_eq < 0) return;
  const Eigen::Map<const Vec> q_eq(state + offset_[static_cast<std::size_t>(slot_.q_eq)], robot_.nq);
  if (!pinocchio::isNormalized(model, q_eq, 1e-6))
    throw fbmm::StateError("state.ctrl holds the controller's equilibrium configuration (q_eq) with a quaternion "
                           "that is not of unit norm (within 1e-06); valid: the run state the kernel wrote");
}

TaskSpace::View TaskSpace::view(double* p) const {
  auto at = [&](int slot) { return slot < 0 ? nullptr : p + offset_[static_cast<std::size_t>(slot)]; };
  auto vec = [&](int slot) {
    return Eigen::Map<Vec>(at(slot), slot < 0 ? 0 : layout_[static_cast<std::size_t>(slot)].size);
  };
  const auto nf = static_cast<Eigen::Index>(robot_.flexible.size());
  const auto nact = static_cast<Eigen::Index>(act_.size());
  return View{vec(slot_.Z),
              vec(slot_.s_int),
              vec(slot_.z_dot),
              vec(slot_.s),
              *at(slot_.t_last),
              *at(slot_.has_t_last),
              vec(slot_.q_eq),
              *at(slot_.t_eq),
              vec(slot_.q_arm_ref),
              vec(slot_.base_ref),
              vec(slot_.shift),
              vec(slot_.shift_vel),
              vec(slot_.a_damp),
              vec(slot_.slow_rate),
              Eigen::Map<Mat>(at(slot_.rate_map), slot_.rate_map < 0 ? 0 : nf, slot_.rate_map < 0 ? 0 : nact),
              vec(slot_.damping),
              at(slot_.t_map),
              at(slot_.t_rate),
              at(slot_.has_t_rate),
              vec(slot_.estimate),
              at(slot_.engaged)};
}

void TaskSpace::kinematics(const fbmm::Model& model, fbmm::Data& data, const Vec& q, const Vec& v, TaskKin& out,
                           bool pass) {
  if (pass) {
    w_.zeros.setZero(model.nv);
    pinocchio::forwardKinematics(model, data, q, v, w_.zeros);
    pinocchio::computeJointJacobians(model, data);
    pinocchio::updateFramePlacements(model, data);
  }
  jac6_.setZero(6, model.nv);
  pinocchio::getFrameJacobian(model, data, static_cast<pinocchio::FrameIndex>(robot_.ee_frame), kLWA, jac6_);
  const Vec3 acc =
      pinocchio::getFrameClassicalAcceleration(model, data, static_cast<pinocchio::FrameIndex>(robot_.ee_frame), kLWA)
          .linear();
  const Vec3 pos = data.oMf[static_cast<std::size_t>(robot_.ee_frame)].translation();
  out.jac.resize(dim_, model.nv);
  out.drift.resize(dim_);
  out.x.resize(dim_);
  for (int r = 0; r < dim_; ++r) {
    out.jac.row(r) = jac6_.row(opt_.rows[static_cast<std::size_t>(r)]);
    out.drift[r] = acc[opt_.rows[static_cast<std::size_t>(r)]];
    out.x[r] = pos[opt_.rows[static_cast<std::size_t>(r)]];
  }
  out.x_dot.noalias() = out.jac * v;
}

void TaskSpace::with_flexible_of(const Vec& q, const Vec& q_flex, Vec& q_s) const {
  q_s = q;
  if (robot_.free_flyer) {
    const Eigen::Matrix3d rot_flex = rotation_of(q_flex);
    const double yaw = yaw_of(rotation_of(q));
    const double yaw_flex = yaw_of(rot_flex);
    const Eigen::Matrix3d rot = pinocchio::rpy::rpyToMatrix(0.0, 0.0, yaw - yaw_flex) * rot_flex;
    const Eigen::Quaterniond quat(rot);
    q_s[2] = q_flex[2];
    q_s[3] = quat.x();
    q_s[4] = quat.y();
    q_s[5] = quat.z();
    q_s[6] = quat.w();
  } else {
    for (int i : robot_.flex_iq) q_s[i] = q_flex[i];
  }
}

void TaskSpace::base_coordinates(const Vec& q, Vec& b) const {
  if (robot_.free_flyer) {
    b.resize(3);
    b << q[0], q[1], yaw_of(rotation_of(q));
    return;
  }
  b.resize(static_cast<Eigen::Index>(robot_.base_iq.size()));
  for (std::size_t i = 0; i < robot_.base_iq.size(); ++i) b[static_cast<Eigen::Index>(i)] = q[robot_.base_iq[i]];
}

void TaskSpace::base_accelerations(double t, const Vec& q, const Vec& v, const View& s, Vec& out) const {
  Vec& b = w_.b;
  base_coordinates(q, b);
  Vec& vel_world = w_.vel_world;
  vel_world.resize(b.size());
  // set on every path (the identity without a free-flyer base, where it is not used): the wheel's optimised
  // build otherwise warns that the free-flyer branch below may read it uninitialised (-Wmaybe-uninitialized)
  Eigen::Matrix3d rot = Eigen::Matrix3d::Identity();
  if (robot_.free_flyer) {
    rot = rotation_of(q);
    const Vec3 lin = rot * v.segment<3>(0);
    const Vec3 ang = rot * v.segment<3>(3);
    vel_world << lin[0], lin[1], ang[2];
  } else {
    for (std::size_t i = 0; i < robot_.base.size(); ++i) vel_world[static_cast<Eigen::Index>(i)] = v[robot_.base[i]];
  }
  Vec &bd = w_.bd, &bd_dot = w_.bd_dot, &bd_ddot = w_.bd_ddot;
  if (opt_.base_path) {
    opt_.base_path->eval(t, bd, bd_dot, bd_ddot);
  } else {
    bd = s.base_ref;
    bd_dot.setZero(b.size());
    bd_ddot.setZero(b.size());
  }
  Vec& err = w_.err;
  err = b - bd;
  if (robot_.free_flyer) {
    // Python's (x + pi) % (2 pi) - pi: fmod with the divisor's sign
    const double two_pi = 2.0 * M_PI;
    double r = std::fmod(err[2] + M_PI, two_pi);
    if (r < 0.0) r += two_pi;
    err[2] = r - M_PI;
  }
  if (opt_.arm_damping) {  // the path PD does not undo the damping motion (washout shift)
    const auto nb = static_cast<Eigen::Index>(robot_.base.size());
    err -= s.shift.head(nb);
    vel_world -= s.shift_vel.head(nb);
  }
  Vec& acc_world = w_.acc_world;
  acc_world = bd_ddot - opt_.base_kp * err - opt_.base_kd * (vel_world - bd_dot);
  if (robot_.free_flyer) {
    const Vec3 lin = rot.transpose() * Vec3(acc_world[0], acc_world[1], 0.0);
    out.resize(3);
    out << lin[0], lin[1], acc_world[2];
    return;
  }
  out = acc_world;
}

void TaskSpace::solve_arm(const Vec& q, const Vec& v, const Mat& j_arm, const Vec& rhs, const View& s,
                          Vec& a_arm) const {
  Eigen::JacobiSVD<Mat>& svd = w_.svd;
  svd.compute(j_arm, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Vec& sv = svd.singularValues();
  const double eps = opt_.singular_threshold;
  const double smin = sv[sv.size() - 1];
  const double lam2 = smin >= eps ? 0.0 : (1.0 - (smin / eps) * (smin / eps)) * opt_.max_damping * opt_.max_damping;
  Vec& w = w_.w;
  w = sv.array() / (sv.array().square() + lam2);
  Mat& inv = w_.inv;
  inv = svd.matrixV() * w.asDiagonal() * svd.matrixU().transpose();
  a_arm.noalias() = inv * rhs;
  if (j_arm.cols() > j_arm.rows()) {
    const auto n = static_cast<Eigen::Index>(robot_.arm.size());
    Vec& a_post = w_.a_post;
    a_post.resize(n);
    const auto nb = static_cast<Eigen::Index>(robot_.base.size());
    for (Eigen::Index i = 0; i < n; ++i) {
      const double qa = q[robot_.arm_iq[static_cast<std::size_t>(i)]];
      double err = qa - s.q_arm_ref[i];
      double vel = v[robot_.arm[static_cast<std::size_t>(i)]];
      if (opt_.arm_damping) {  // the posture PD does not undo the damping motion (washout shift)
        err -= s.shift[nb + i];
        vel -= s.shift_vel[nb + i];
      }
      a_post[i] = -opt_.posture_kp * err - opt_.posture_kd * vel;
    }
    a_arm += (Mat::Identity(j_arm.cols(), j_arm.cols()) - inv * j_arm) * a_post;
  }
}

void TaskSpace::errors(const TaskKin& kin, const Vec& xd, const Vec& xd_dot, const fbmm::Measurement& m, double t,
                       Vec& e, Vec& e_dot, Vec& e_f) const {
  Vec& f_d = w_.f_d;
  opt_.force->eval(t, f_d);
  Vec& f_env = w_.f_env;
  f_env.resize(dim_);
  for (int r = 0; r < dim_; ++r) f_env[r] = -m.ee_force[opt_.rows[static_cast<std::size_t>(r)]];
  e = kin.x - xd;
  e_dot = kin.x_dot - xd_dot;
  e_f = f_env - f_d;
}

void TaskSpace::reset_law(const Vec& e, const Vec& e_dot, View& s) const {
  if (!smic_) return;
  const SMICGains& g = smic_gains_;
  s.Z = g.has_z0 ? g.z0 : Vec(-(g.F2_inv * (e_dot + g.F1 * e)));
  s.s_int.setZero();
  s.s = e_dot + g.F1 * e + g.F2 * s.Z;
  s.z_dot.setZero();
}

void TaskSpace::error_acceleration(double dt, const Vec& e, const Vec& e_dot, const Vec& e_f, View& s,
                                   Vec& out) const {
  if (!smic_) {
    const ImpedanceGains& g = imp_gains_;
    out = g.M.llt().solve(-g.B * e_dot - g.K * e - g.Kf * e_f);
    return;
  }
  const SMICGains& g = smic_gains_;
  s.Z = s.Z + dt * s.z_dot;
  s.s_int = s.s_int + dt * s.s;
  Vec& sv = w_.sv;
  sv = e_dot + g.F1 * e + g.F2 * s.Z;
  s.s = sv;
  s.z_dot = g.A * s.Z + g.K1 * e + g.K2 * e_dot + g.K3 * e_f;
  Vec& sat = w_.sat;
  sat = (sv.array() / g.phi.array()).max(-1.0).min(1.0);
  // s_dot_des - F1 e_dot - F2 z_dot, with s_dot_des = -k sat(s / phi) - alpha s - beta int(s)
  out = (-(g.k.array() * sat.array()) - g.alpha.array() * sv.array() - g.beta.array() * s.s_int.array()).matrix();
  out = out - g.F1 * e_dot - g.F2 * s.z_dot;
}

void TaskSpace::ensure_data(const fbmm::Model& model) {
  // Scratch only (a state reset by another kernel instance of the same controller continues here).
  if (own_.oMi.size() != static_cast<std::size_t>(model.njoints)) remake_data(own_, model);
  if (opt_.arm_damping && stiffness_data_.oMi.size() != static_cast<std::size_t>(model.njoints))
    remake_data(stiffness_data_, model);
}

void TaskSpace::mass_blocks(const fbmm::Model& model, const Vec& q) {
  // CRBA's upper triangle mirrored, and its flexible rows: M_ff and M_fa (columns in act_ order)
  pinocchio::crba(model, own_, Eigen::Ref<const Vec>(q), pinocchio::Convention::WORLD);
  Mat& mass = w_.mass;
  mass = own_.M;
  mass.triangularView<Eigen::StrictlyLower>() = mass.transpose().triangularView<Eigen::StrictlyLower>();
  const auto nf = static_cast<Eigen::Index>(robot_.flexible.size());
  const auto nact = static_cast<Eigen::Index>(act_.size());
  Mat &m_ff = w_.m_ff, &m_fa = w_.m_fa;
  m_ff.resize(nf, nf);
  m_fa.resize(nf, nact);
  for (Eigen::Index i = 0; i < nf; ++i) {
    const int fi = robot_.flexible[static_cast<std::size_t>(i)];
    for (Eigen::Index j = 0; j < nf; ++j) m_ff(i, j) = mass(fi, robot_.flexible[static_cast<std::size_t>(j)]);
    for (Eigen::Index j = 0; j < nact; ++j) m_fa(i, j) = mass(fi, act_[static_cast<std::size_t>(j)]);
  }
}

void TaskSpace::damped_pinv(const Mat& mat, double eps, double max_damping, Eigen::JacobiSVD<Mat>& svd,
                            Mat& out) const {
  // TaskSpaceController._damped_pinv: damped when the smallest singular value is below eps
  svd.compute(mat, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Vec& sv = svd.singularValues();
  const double smin = sv[sv.size() - 1];
  const double lam2 = smin >= eps ? 0.0 : (1.0 - (smin / eps) * (smin / eps)) * max_damping * max_damping;
  Vec& w = w_.w_d;
  w = sv.array() / (sv.array().square() + lam2).max(1e-300);
  out = svd.matrixV() * w.asDiagonal() * svd.matrixU().transpose();
}

void TaskSpace::advance_washout(const Vec& q, double dt, View& s) const {
  // TaskSpaceController._advance_washout: the loops' reference shift follows the last period's damping motion
  Vec& a_d = w_.a_d;
  a_d = s.a_damp;
  if (robot_.free_flyer && !robot_.base.empty()) {
    const Vec3 world = rotation_of(q) * Vec3(a_d[0], a_d[1], 0.0);
    a_d[0] = world[0];
    a_d[1] = world[1];
  }
  const double w = opt_.damping.washout_omega;
  s.shift_vel = s.shift_vel + dt * (a_d - 2.0 * w * s.shift_vel - w * w * s.shift);
  s.shift = s.shift + dt * s.shift_vel;
}

void TaskSpace::damping_correction(const fbmm::Model& model, const Vec& q, const Vec& v, double t, const Mat& j_task,
                                   const Mat& m_ff, const Mat& m_fa, View& s, Vec& a_d) {
  // ArmDamping.reaction: rho_des = -D HP(v_f - S v_a), D and S refreshed every refresh_period
  const TaskOptions::ArmDamping& ad = opt_.damping;
  const auto nf = static_cast<Eigen::Index>(robot_.flexible.size());
  const auto nact = static_cast<Eigen::Index>(act_.size());
  if (t - *s.t_map >= ad.refresh_period) {
    Mat& k = w_.stiffness;
    k = fbmm::static_stiffness(model, stiffness_data_, robot_.passive, robot_.flexible, q);
    Mat &k_ff = w_.k_ff, &k_fa = w_.k_fa;
    k_ff.resize(nf, nf);
    k_fa.resize(nf, nact);
    for (Eigen::Index j = 0; j < nf; ++j) k_ff.col(j) = k.col(robot_.flexible[static_cast<std::size_t>(j)]);
    for (Eigen::Index j = 0; j < nact; ++j) k_fa.col(j) = k.col(ad.actuated[static_cast<std::size_t>(j)]);
    s.rate_map = -(k_ff.partialPivLu().solve(k_fa));
    for (Eigen::Index j = 0; j < nf; ++j) s.damping[j] = 2.0 * ad.zeta[j] * std::sqrt(std::max(k_ff(j, j), 0.0) * m_ff(j, j));
    *s.t_map = t;
  }
  Vec& rate = w_.rate;
  rate.resize(nf);
  Vec& v_a = w_.a_act;  // scratch: the actuated velocities, robot.actuated order
  v_a.resize(nact);
  for (Eigen::Index j = 0; j < nact; ++j) v_a[j] = v[ad.actuated[static_cast<std::size_t>(j)]];
  for (Eigen::Index i = 0; i < nf; ++i) rate[i] = v[robot_.flexible[static_cast<std::size_t>(i)]];
  rate = rate - s.rate_map * v_a;
  if (ad.highpass > 0.0) {
    if (*s.has_t_rate == 0.0)
      s.slow_rate = rate;  // start with no high-passed rate
    else
      s.slow_rate = s.slow_rate + (t - *s.t_rate) * 2.0 * M_PI * ad.highpass * (rate - s.slow_rate);
    rate = rate - s.slow_rate;
  }
  *s.t_rate = t;
  *s.has_t_rate = 1.0;
  Vec& rho_des = w_.rho_des;
  rho_des = (-s.damping.array() * rate.array()).matrix();
  // a_d = N (M_fa N)^+ (-rho_des), N = I - J^+ J: J a_d = 0 and -M_fa a_d = rho_des (damped pseudo-inverses)
  Mat& j_inv = w_.j_inv;
  damped_pinv(j_task, opt_.singular_threshold, opt_.max_damping, w_.svd_d, j_inv);
  Mat& null = w_.null;
  null = Mat::Identity(nact, nact) - j_inv * j_task;
  Mat& coupling = w_.ad_coupling;
  coupling = m_fa * null;
  Mat& inv = w_.ad_inv;
  damped_pinv(coupling, ad.reaction_threshold, ad.max_damping, w_.svd_d, inv);
  w_.coupling_sv_min = w_.svd_d.singularValues()[w_.svd_d.singularValues().size() - 1];
  a_d = null * (inv * -rho_des);
  s.a_damp = a_d;
  w_.rho_arm = -m_fa * a_d;
}

double TaskSpace::endpoint_gain(const View& s) const {
  const TaskOptions::Endpoint& ep = opt_.endpoint;
  if (*s.engaged < 0.0) return 0.0;
  return ep.gain * (ep.ramp > 0.0 ? std::min(1.0, *s.engaged / ep.ramp) : 1.0);
}

void TaskSpace::endpoint_gain_update(double dt, bool in_contact, View& s) const {
  if (*s.engaged >= 0.0)
    *s.engaged += dt;
  else if (in_contact)
    *s.engaged = 0.0;
}

void TaskSpace::reset(const Kinematics& k, const fbmm::Measurement& m, double* state) {
  ensure_data(k.model);
  View s = view(state);
  for (std::size_t i = 0; i < robot_.arm_iq.size(); ++i) s.q_arm_ref[static_cast<Eigen::Index>(i)] = m.q[robot_.arm_iq[i]];
  base_coordinates(m.q, w_.b);
  s.base_ref = w_.b;
  s.t_last = 0.0;
  s.has_t_last = 0.0;
  if (opt_.arm_damping) {  // ArmDamping.bind and TaskSpaceController.reset
    s.shift.setZero();
    s.shift_vel.setZero();
    s.a_damp.setZero();
    s.slow_rate.setZero();
    s.rate_map.setZero();
    s.damping.setZero();
    *s.t_map = -std::numeric_limits<double>::infinity();
    *s.t_rate = 0.0;
    *s.has_t_rate = 0.0;
  }
  if (opt_.slow_feedback)
    s.q_eq = fbmm::static_equilibrium(k.model, own_, robot_.passive, m.q, robot_.flexible, nullptr, robot_.ee_frame);
  else
    s.q_eq = m.q;
  s.t_eq = m.t;
  TaskKin& kin = w_.kin;
  Vec &xd = w_.xd, &xd_dot = w_.xd_dot, &xd_ddot = w_.xd_ddot;
  opt_.trajectory->eval(m.t, xd, xd_dot, xd_ddot);
  if (opt_.slow_feedback) {
    Vec& v_s = w_.v_s;
    v_s = m.v;
    for (int i : robot_.flexible) v_s[i] = 0.0;
    with_flexible_of(m.q, s.q_eq, w_.q_s);
    kinematics(k.model, own_, w_.q_s, v_s, kin, true);
  } else {
    kinematics(k.model, own_, m.q, m.v, kin, true);
  }
  if (opt_.endpoint_correction) {
    // EndpointCorrection.reset: from g * delta (the EE error the deflection causes, zero on the measured rows)
    TaskKin& kin_m = w_.kin_m;
    kinematics(k.model, own_, m.q, m.v, kin_m, true);
    Vec& deflection = w_.deflection;
    deflection = kin_m.x - kin.x;
    for (int r : opt_.measured_rows) deflection[r] = 0.0;
    *s.engaged = opt_.endpoint.contact_only ? -1.0 : opt_.endpoint.ramp;
    s.estimate = endpoint_gain(s) * deflection;
    xd = xd - s.estimate;  // the corrected reference before the first step
  }
  Vec &e = w_.e, &e_dot = w_.e_dot, &e_f = w_.e_f;
  errors(kin, xd, xd_dot, m, m.t, e, e_dot, e_f);
  reset_law(e, e_dot, s);
}

// TaskSpaceController.__call__, split as it is (controllers/task.py): the task state (the slow model's, or the
// measured one), the corrected reference, the errors and the law's error acceleration, then the torques of the
// flexible model (_flexible_inverse) or of the slow one (_joint_accelerations, then RNEA), and the logged signals.
void TaskSpace::compute(const Kinematics& k, const fbmm::Measurement& m, double* state, fbmm::Command& out,
                        double* info) {
  const fbmm::Model& model = k.model;
  ensure_data(model);
  View s = view(state);
  const double t = m.t;
  const double dt = s.has_t_last != 0.0 ? t - s.t_last : 0.0;
  s.t_last = t;
  s.has_t_last = 1.0;
  const Vec& q = m.q;
  const Vec& v = m.v;
  if (opt_.arm_damping) advance_washout(q, dt, s);
  if (opt_.slow_feedback && t - s.t_eq >= opt_.equilibrium_period) refresh_equilibrium(model, q, t, s);
  task_state(k, q, v, s);
  corrected_reference(t, dt, m.in_contact, s);
  Vec &e = w_.e, &e_dot = w_.e_dot, &e_f = w_.e_f;
  errors(w_.kin, w_.xd, w_.xd_dot, m, t, e, e_dot, e_f);
  Vec& e_ddot = w_.e_ddot;
  error_acceleration(dt, e, e_dot, e_f, s, e_ddot);
  Vec& x_ddot_des = w_.x_ddot_des;
  x_ddot_des = w_.xd_ddot + e_ddot;
  // jac6_ holds the full EE Jacobian of the measured state: both branches of task_state end with kinematics() of
  // the shared pass (k.data), which left it there.
  Vec& tau_ext = w_.tau_ext;
  if (opt_.force_feedforward)
    tau_ext.noalias() = jac6_.topRows<3>().transpose() * m.ee_force;
  else
    tau_ext.setZero(model.nv);
  if (opt_.flexible_dynamics) {
    flexible_inverse(k, q, v, t, s);
  } else {
    joint_accelerations(model, q, v, t, s);
    const Eigen::Ref<const Vec> qr(q), vr(v), ar(w_.a);
    w_.tau = pinocchio::rnea(model, own_, qr, vr, ar) - tau_ext;
  }
  out.tau += w_.tau;
  write_info(s, info);
}

void TaskSpace::refresh_equilibrium(const fbmm::Model& model, const Vec& q, double t, View& s) {
  // The equilibrium moves with the arm: refreshed at a slow rate (warm-started root solve).
  with_flexible_of(q, s.q_eq, w_.q_s);
  s.q_eq = fbmm::static_equilibrium(model, own_, robot_.passive, w_.q_s, robot_.flexible, nullptr, robot_.ee_frame);
  s.t_eq = t;
}

void TaskSpace::task_state(const Kinematics& k, const Vec& q, const Vec& v, const View& s) {
  const fbmm::Model& model = k.model;
  TaskKin &kin = w_.kin, &kin_m = w_.kin_m;
  Vec& jf_mask = w_.jf_mask;
  jf_mask.setConstant(dim_, opt_.slow_feedback ? 0.0 : 1.0);
  if (opt_.slow_feedback) {
    // Forces and torques need the measured state's kinematics; the measured rows replace the slow ones.
    Vec& v_s = w_.v_s;
    v_s = v;
    for (int i : robot_.flexible) v_s[i] = 0.0;
    with_flexible_of(q, s.q_eq, w_.q_s);
    kinematics(model, own_, w_.q_s, v_s, kin, true);
    kinematics(model, k.data, q, v, kin_m, false);  // the shared pass of the measured state
    for (int r : opt_.measured_rows) {
      kin.x[r] = kin_m.x[r];
      kin.x_dot[r] = kin_m.x_dot[r];
      kin.jac.row(r) = kin_m.jac.row(r);
      kin.drift[r] = kin_m.drift[r];
      jf_mask[r] = 1.0;
    }
  } else {
    kinematics(model, k.data, q, v, kin, false);
  }
}

void TaskSpace::corrected_reference(double t, double dt, bool in_contact, View& s) {
  Vec &xd = w_.xd, &xd_dot = w_.xd_dot, &xd_ddot = w_.xd_ddot;
  opt_.trajectory->eval(t, xd, xd_dot, xd_ddot);
  if (!opt_.endpoint_correction) return;
  // slow feedback only: kin_m is the measured state's. EndpointCorrection.update: the low-passed EE error the
  // deflection causes shifts the reference.
  const TaskKin &kin = w_.kin, &kin_m = w_.kin_m;
  w_.x_d_task = xd;
  endpoint_gain_update(dt, in_contact, s);
  const double w = opt_.endpoint.omega, g = endpoint_gain(s);
  Vec &deflection = w_.deflection, &deflection_rate = w_.deflection_rate;
  deflection = kin_m.x - kin.x;
  deflection_rate = kin_m.x_dot - kin.x_dot;
  s.estimate = s.estimate + dt * w * (g * deflection - s.estimate);
  Vec& rate = w_.rate;
  rate = w * (g * deflection - s.estimate);
  xd = xd - s.estimate;
  xd_dot = xd_dot - rate;
  xd_ddot = xd_ddot - w * (g * deflection_rate - rate);
}

std::array<Eigen::Index, 3> TaskSpace::sizes() const {
  return {static_cast<Eigen::Index>(robot_.base.size()), static_cast<Eigen::Index>(robot_.arm.size()),
          static_cast<Eigen::Index>(robot_.flexible.size())};
}

void TaskSpace::base_part(const fbmm::Model& model, double t, const Vec& q, const Vec& v, const View& s) {
  Vec& a = w_.a;
  a.setZero(model.nv);
  const auto nb = static_cast<Eigen::Index>(robot_.base.size());
  Vec& a_base = w_.a_base;
  if (nb > 0)
    base_accelerations(t, q, v, s, a_base);
  else
    a_base.resize(0);
  for (Eigen::Index i = 0; i < nb; ++i) a[robot_.base[static_cast<std::size_t>(i)]] = a_base[i];
}

void TaskSpace::flexible_inverse(const Kinematics& k, const Vec& q, const Vec& v, double t, View& s) {
  const fbmm::Model& model = k.model;
  base_part(model, t, q, v, s);
  const TaskKin& kin = w_.kin;
  const Vec& a_base = w_.a_base;
  Vec& a = w_.a;
  const auto [nb, na, nf] = sizes();
  // Passive forces of the controller's model at the measured state (the shared pass has its kinematics).
  Vec& tau_pass = w_.tau_pass;
  tau_pass.setZero(model.nv);
  const fbmm::StepContext ctx{model, k.data, q, v, t, 0.0};
  for (const auto& el : robot_.passive) el->compute(ctx, tau_pass);
  const Eigen::Ref<const Vec> qr(q), vr(v);
  mass_blocks(model, q);
  const Mat &mass = w_.mass, &m_ff = w_.m_ff, &m_fa = w_.m_fa;
  Vec& h = w_.h;
  h = pinocchio::nonLinearEffects(model, own_, qr, vr);
  Vec& b_all = w_.b_all;
  b_all = tau_pass + w_.tau_ext - h;
  const auto nact = static_cast<Eigen::Index>(act_.size());
  Mat& rhs = w_.rhs;
  rhs.resize(nf, nact + 1);
  rhs.leftCols(nact) = m_fa;
  for (Eigen::Index i = 0; i < nf; ++i) rhs(i, nact) = b_all[robot_.flexible[static_cast<std::size_t>(i)]];
  w_.lu.compute(m_ff);
  Mat& gen = w_.gen;
  gen = w_.lu.solve(rhs);
  Mat& coupling = w_.coupling;
  coupling = gen.leftCols(nact);
  Vec& a_f0 = w_.a_f0;
  a_f0 = gen.col(nact);
  Mat &j_f = w_.j_f, &j_act = w_.j_act;
  j_f.resize(dim_, nf);
  j_act.resize(dim_, nact);
  for (Eigen::Index i = 0; i < nf; ++i) j_f.col(i) = kin.jac.col(robot_.flexible[static_cast<std::size_t>(i)]);
  for (int r = 0; r < dim_; ++r) j_f.row(r) *= w_.jf_mask[r];
  for (Eigen::Index j = 0; j < nact; ++j) j_act.col(j) = kin.jac.col(act_[static_cast<std::size_t>(j)]);
  Mat& j_star = w_.j_star;
  j_star = j_act - j_f * coupling;
  Vec& rhs_task = w_.rhs_task;
  rhs_task = w_.x_ddot_des - kin.drift - j_f * a_f0 - j_star.leftCols(nb) * a_base;
  Mat& j_arm = w_.j_arm;
  j_arm = j_star.rightCols(na);
  Vec& a_arm = w_.a_arm;
  solve_arm(q, v, j_arm, rhs_task, s, a_arm);
  for (Eigen::Index i = 0; i < na; ++i) a[robot_.arm[static_cast<std::size_t>(i)]] = a_arm[i];
  if (opt_.arm_damping) {
    damping_correction(model, q, v, t, j_star, m_ff, m_fa, s, w_.a_d);
    for (Eigen::Index j = 0; j < nact; ++j) a[act_[static_cast<std::size_t>(j)]] += w_.a_d[j];
  }
  Vec& a_act = w_.a_act;
  a_act.resize(nact);
  for (Eigen::Index j = 0; j < nact; ++j) a_act[j] = a[act_[static_cast<std::size_t>(j)]];
  Vec& a_f = w_.a_f;
  a_f = a_f0 - coupling * a_act;
  for (Eigen::Index i = 0; i < nf; ++i) a[robot_.flexible[static_cast<std::size_t>(i)]] = a_f[i];
  w_.tau = mass * a + h - tau_pass - w_.tau_ext;
}

void TaskSpace::joint_accelerations(const fbmm::Model& model, const Vec& q, const Vec& v, double t, View& s) {
  base_part(model, t, q, v, s);
  const TaskKin& kin = w_.kin;
  Vec& a = w_.a;
  const auto [nb, na, nf] = sizes();
  (void)nf;
  Mat &j_arm = w_.j_arm, &j_base = w_.j_base;
  j_arm.resize(dim_, na);
  j_base.resize(dim_, nb);
  for (Eigen::Index i = 0; i < na; ++i) j_arm.col(i) = kin.jac.col(robot_.arm[static_cast<std::size_t>(i)]);
  for (Eigen::Index i = 0; i < nb; ++i) j_base.col(i) = kin.jac.col(robot_.base[static_cast<std::size_t>(i)]);
  Vec& rhs_task = w_.rhs_task;
  rhs_task = w_.x_ddot_des - kin.drift - (nb > 0 ? Vec(j_base * w_.a_base) : Vec::Zero(dim_));
  Vec& a_arm = w_.a_arm;
  solve_arm(q, v, j_arm, rhs_task, s, a_arm);
  for (Eigen::Index i = 0; i < na; ++i) a[robot_.arm[static_cast<std::size_t>(i)]] = a_arm[i];
  if (opt_.arm_damping) {
    // the slow model (no flexible accelerations) for the task; the reaction on the base from the full mass
    const auto nact = static_cast<Eigen::Index>(act_.size());
    mass_blocks(model, q);
    Mat& j_act = w_.j_act;
    j_act.resize(dim_, nact);
    for (Eigen::Index j = 0; j < nact; ++j) j_act.col(j) = kin.jac.col(act_[static_cast<std::size_t>(j)]);
    damping_correction(model, q, v, t, j_act, w_.m_ff, w_.m_fa, s, w_.a_d);
    for (Eigen::Index j = 0; j < nact; ++j) a[act_[static_cast<std::size_t>(j)]] += w_.a_d[j];
  }
}

void TaskSpace::write_info(const View& s, double* info) const {
  // info: x, x_d, e, e_f, F_d (, rho_des, rho_arm, coupling_sv_min) (, x_ref) (, s, Z): info_layout()'s order
  double* p = info;
  auto put = [&p](const Vec& x) {
    for (Eigen::Index i = 0; i < x.size(); ++i) *p++ = x[i];
  };
  put(w_.kin.x);
  put(opt_.endpoint_correction ? w_.x_d_task : w_.xd);  // x_d: the task's desired position (x_ref: corrected)
  put(w_.e);
  put(w_.e_f);
  put(w_.f_d);  // the desired force at t, as errors() evaluated it for this call
  if (opt_.arm_damping) {
    put(w_.rho_des);
    put(w_.rho_arm);
    *p++ = w_.coupling_sv_min;
  }
  if (opt_.endpoint_correction) put(w_.xd);
  if (smic_) {
    put(s.s);
    put(s.Z);
  }
}

}  // namespace controllers
