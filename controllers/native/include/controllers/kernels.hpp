// Native kernels of the built-in controllers: the C++ twins of controllers/*.py (docs/controllers.md).
//
// They implement the engine's fbmm::ControllerKernel interface (fbmm/engine.hpp); the engine never includes
// this file. The Python classes stay the user-facing objects (construction, validation, gains algebra) and
// build these with every number already derived, so a kernel only evaluates the control law.
//
// One kinematic pass of the measured state per controller tick is shared by every part of a Composite: with
// noise-free encoders the engine's own pass is used as is (the engine runs it with zero joint accelerations
// for the EE drift); otherwise the Composite computes one pass on the measured (q, v).
#pragma once

#include <Eigen/LU>
#include <Eigen/SVD>
#include <array>
#include <memory>
#include <new>
#include <string>
#include <vector>

#include "fbmm/engine.hpp"
#include "fbmm/trajectory.hpp"

namespace controllers {

using fbmm::Mat;
using fbmm::Vec;
using fbmm::Vec3;

/// Rebuild `d` for `model` in its own storage. A move-assignment from a new Data would copy the Eigen LLT members
/// whose status Eigen leaves unset until compute() (UndefinedBehaviorSanitizer: the load of an invalid enum value),
/// so the old Data is destroyed and the new one constructed where it was.
inline void remake_data(fbmm::Data& d, const fbmm::Model& model) {
  std::destroy_at(&d);
  ::new (static_cast<void*>(&d)) fbmm::Data(model);
}

/// What every kernel needs to know of the robot (from fbmm.Robot; v and q indices).
struct RobotSpec {
  int nq = 0, nv = 0;
  bool free_flyer = false;
  std::vector<int> flexible, base, arm;  ///< v indices
  std::vector<int> arm_iq, flex_iq, base_iq;
  int ee_frame = 0;
  std::vector<int> suspension_frames;
  std::vector<std::shared_ptr<fbmm::ForceElement>> passive;  ///< the controller's own copies of the model
};

/// The measured state's kinematics, computed once per tick (forwardKinematics with zero accelerations,
/// updateFramePlacements, computeJointJacobians) and shared by every part.
struct Kinematics {
  const fbmm::Model& model;
  fbmm::Data& data;
  const Vec& q;
  const Vec& v;
  double t;
};

/// A controller part: its command is added into out (tau and active), its logged signals written in info.
class Part {
 public:
  virtual ~Part() = default;
  virtual void reset(const Kinematics& k, const fbmm::Measurement& m, double* state) = 0;
  virtual void compute(const Kinematics& k, const fbmm::Measurement& m, double* state, fbmm::Command& out,
                       double* info) = 0;
  /// Run-state layout: (name, size) in order; the first dynamic_states() of them are the continuous states
  /// a linearisation perturbs.
  virtual std::vector<fbmm::Channel> state_layout() const = 0;
  virtual int dynamic_states() const = 0;
  virtual std::vector<fbmm::Channel> info_layout() const = 0;
  /// Whether the part reads the EE drift from the shared pass (accelerations in data).
  virtual bool needs_drift() const { return false; }
  /// Throws fbmm::StateError unless `state` (its run state, finite) can be this part's (ControllerKernel::check_state).
  virtual void check_run_state(const fbmm::Model& model, const double* state) const {
    (void)model;
    (void)state;
  }
};

/// The task-space options of controllers.task.TaskSpaceController.
struct TaskOptions {
  std::vector<int> rows;  ///< world rows of the EE task
  std::shared_ptr<fbmm::Trajectory> trajectory;
  std::shared_ptr<fbmm::ForceProfile> force;
  std::shared_ptr<fbmm::Trajectory> base_path;  ///< null: hold the start
  double base_kp = 100.0, base_kd = 20.0, posture_kp = 25.0, posture_kd = 10.0;
  double singular_threshold = 0.05, max_damping = 0.05;
  bool force_feedforward = true;
  bool flexible_dynamics = false;  ///< dynamics = "flexible"
  bool slow_feedback = false;      ///< task_feedback = "slow"
  double equilibrium_period = 0.05;
  std::vector<int> measured_rows;
  /// controllers.arm_damping.ArmDamping (with `arm_damping`): the damping reaction put on the base in the task's
  /// null space, and the washout shift the base-path and posture PDs regulate about.
  struct ArmDamping {
    Vec zeta;                   ///< the damping ratio of each flexible coordinate (robot.flexible order)
    std::vector<int> actuated;  ///< robot.actuated (sorted v indices): the columns of the quasi-static rate map
    double reaction_threshold = 0.5, max_damping = 0.5, washout_omega = 0.0, highpass = 0.0, refresh_period = 0.05;
  };
  bool arm_damping = false;
  ArmDamping damping;
  /// controllers.endpoint.EndpointCorrection (with `endpoint_correction`, slow feedback only).
  struct Endpoint {
    double omega = 0.0, gain = 1.0, ramp = 0.0;
    bool contact_only = true;
  };
  bool endpoint_correction = false;
  Endpoint endpoint;
};

/// SMIC (law = 0) or the impedance baseline (law = 1) with the redundancy resolution and torque map of
/// TaskSpaceController.
class TaskSpace final : public Part {
 public:
  struct SMICGains {
    Mat F1, F2, F2_inv, A, K1, K2, K3;
    Vec k, alpha, beta, phi;
    bool has_z0 = false;
    Vec z0;
  };
  struct ImpedanceGains {
    Mat M, B, K, Kf;
  };
  TaskSpace(RobotSpec robot, TaskOptions options, SMICGains gains);
  TaskSpace(RobotSpec robot, TaskOptions options, ImpedanceGains gains);

  void reset(const Kinematics& k, const fbmm::Measurement& m, double* state) override;
  void compute(const Kinematics& k, const fbmm::Measurement& m, double* state, fbmm::Command& out,
               double* info) override;
  std::vector<fbmm::Channel> state_layout() const override;
  int dynamic_states() const override { return dynamic_; }
  std::vector<fbmm::Channel> info_layout() const override;
  bool needs_drift() const override { return true; }
  void check_run_state(const fbmm::Model& model, const double* state) const override;

 private:
  struct TaskKin {
    Vec x, x_dot, drift;
    Mat jac;  ///< task rows x nv
  };
  // run-state views into the flat state vector
  struct View;
  View view(double* state) const;
  void kinematics(const fbmm::Model& model, fbmm::Data& data, const Vec& q, const Vec& v, TaskKin& out, bool pass);
  void with_flexible_of(const Vec& q, const Vec& q_flex, Vec& q_s) const;
  void base_coordinates(const Vec& q, Vec& b) const;
  void base_accelerations(double t, const Vec& q, const Vec& v, const View& s, Vec& out) const;
  void solve_arm(const Vec& q, const Vec& v, const Mat& j_arm, const Vec& rhs, const View& s, Vec& out) const;
  void errors(const TaskKin& kin, const Vec& xd, const Vec& xd_dot, const fbmm::Measurement& m, double t, Vec& e,
              Vec& e_dot, Vec& e_f) const;
  void error_acceleration(double dt, const Vec& e, const Vec& e_dot, const Vec& e_f, View& s, Vec& out) const;
  void reset_law(const Vec& e, const Vec& e_dot, View& s) const;
  void ensure_data(const fbmm::Model& model);
  void build_layout();
  void mass_blocks(const fbmm::Model& model, const Vec& q);  ///< w_.mass, w_.m_ff, w_.m_fa at q (CRBA in own_)
  void advance_washout(const Vec& q, double dt, View& s) const;
  void damping_correction(const fbmm::Model& model, const Vec& q, const Vec& v, double t, const Mat& j_task,
                          const Mat& m_ff, const Mat& m_fa, View& s, Vec& a_d);
  void endpoint_gain_update(double dt, bool in_contact, View& s) const;
  double endpoint_gain(const View& s) const;
  void damped_pinv(const Mat& mat, double eps, double max_damping, Eigen::JacobiSVD<Mat>& svd, Mat& out) const;
  // The parts of compute(), as TaskSpaceController.__call__'s (each leaves its results in w_).
  void refresh_equilibrium(const fbmm::Model& model, const Vec& q, double t, View& s);
  void task_state(const Kinematics& k, const Vec& q, const Vec& v, const View& s);  ///< w_.kin, kin_m, jf_mask
  void corrected_reference(double t, double dt, bool in_contact, View& s);          ///< w_.xd, xd_dot, xd_ddot
  std::array<Eigen::Index, 3> sizes() const;  ///< the numbers of base, arm and flexible coordinates
  void base_part(const fbmm::Model& model, double t, const Vec& q, const Vec& v, const View& s);  ///< w_.a base
  void flexible_inverse(const Kinematics& k, const Vec& q, const Vec& v, double t, View& s);      ///< w_.a, tau
  void joint_accelerations(const fbmm::Model& model, const Vec& q, const Vec& v, double t, View& s);  ///< w_.a
  void write_info(const View& s, double* info) const;

  RobotSpec robot_;
  TaskOptions opt_;
  bool smic_;
  SMICGains smic_gains_;
  ImpedanceGains imp_gains_;
  int dim_;
  std::vector<int> act_;  ///< base then arm v indices
  fbmm::Data own_;        ///< scratch for the slow task state, the equilibrium and the dynamics
  fbmm::Data stiffness_data_;  ///< scratch of the arm damping's stiffness (its own, as the Python class's)
  std::vector<fbmm::Channel> layout_;
  std::vector<int> offset_;  ///< offset of each layout_ entry in the run state
  int dynamic_ = 0;
  /// layout_ index of each named run-state entry (-1: absent)
  struct Slots {
    int Z = -1, s_int = -1, z_dot = -1, s = -1, t_last = -1, has_t_last = -1, q_eq = -1, t_eq = -1, q_arm_ref = -1,
        base_ref = -1, shift = -1, shift_vel = -1, a_damp = -1, slow_rate = -1, rate_map = -1, damping = -1,
        t_map = -1, t_rate = -1, has_t_rate = -1, estimate = -1, engaged = -1;
  } slot_;
  fbmm::Jacobian jac6_;  ///< the full 6 x nv EE Jacobian (LOCAL_WORLD_ALIGNED) of the last kinematics() call
  /// The named intermediates of one call, kept between calls: once their sizes are known a control step
  /// allocates only Eigen's temporaries of products inside sums (the arithmetic is the same either way).
  struct Scratch {
    TaskKin kin, kin_m;
    Vec zeros, q_s, v_s, jf_mask, xd, xd_dot, xd_ddot, e, e_dot, e_f, e_ddot, x_ddot_des, tau_ext, a, tau, a_base,
        tau_pass, h, b_all, a_f0, rhs_task, a_arm, a_act, a_f, f_d, f_env, b, vel_world, bd, bd_dot, bd_ddot, err,
        acc_world, sv, sat, w, a_post;
    Vec rho_des, rho_arm, rate, a_d, w_d, x_d_task, deflection, deflection_rate;
    Mat mass, m_ff, rhs, gen, coupling, j_f, j_act, j_star, j_arm, j_base, inv;
    Mat m_fa, j_inv, null, ad_coupling, ad_inv, stiffness, k_ff, k_fa;
    Eigen::PartialPivLU<Mat> lu;
    Eigen::JacobiSVD<Mat> svd, svd_d;
    double coupling_sv_min = 0.0;
  };
  mutable Scratch w_;
};

/// controllers.avee.AVEE: a force between EE and surface along its normal, only in contact.
class AVEE final : public Part {
 public:
  AVEE(RobotSpec robot, Vec3 normal, std::shared_ptr<fbmm::Trajectory> trajectory, std::vector<int> rows,
       double K_I, double K_D, double K_P, int actuator_offset);
  void reset(const Kinematics&, const fbmm::Measurement&, double*) override {}
  void compute(const Kinematics& k, const fbmm::Measurement& m, double* state, fbmm::Command& out,
               double* info) override;
  std::vector<fbmm::Channel> state_layout() const override { return {}; }
  int dynamic_states() const override { return 0; }
  std::vector<fbmm::Channel> info_layout() const override { return {{"y_e", 1, true}}; }

 private:
  RobotSpec robot_;
  Vec3 normal_;
  std::shared_ptr<fbmm::Trajectory> trajectory_;
  std::vector<int> rows_;
  double K_I_, K_D_, K_P_;
  int offset_;
};

/// sims.gym_control.AgentPart: the agent's action, held in the run state ("action", written between control periods
/// by whoever steps the state, e.g. fbmm::VectorEnv), turned into a command at every call, and that call's
/// measurement kept in the run state ("observation": t, q, v, the EE force, the contact switch, every accelerometer)
/// as the agent's next observation. Modes: kForce, the AVEE force itself; kResidual, torques added on the arm joints;
/// kGains, the AVEE gains (K_eI, K_eD, K_eP) of AVEE's law (eq. 15, the same arithmetic as AVEE). Its command is
/// added into the composite's, as controllers.Composite sums its parts'.
class Agent final : public Part {
 public:
  enum Mode { kForce = 0, kResidual = 1, kGains = 2 };
  /// n_points: the accelerometer points (the EE and the suspension points); offset: the AVEE actuator's command
  /// (force and gains modes).
  Agent(RobotSpec robot, int mode, int actuator_offset, int n_points, Vec3 normal,
        std::shared_ptr<fbmm::Trajectory> trajectory, std::vector<int> rows);
  void reset(const Kinematics&, const fbmm::Measurement&, double*) override {}
  void compute(const Kinematics& k, const fbmm::Measurement& m, double* state, fbmm::Command& out,
               double* info) override;
  std::vector<fbmm::Channel> state_layout() const override {
    return {{"action", action_size_}, {"observation", observation_size_}};
  }
  int dynamic_states() const override { return 0; }
  std::vector<fbmm::Channel> info_layout() const override {
    if (mode_ == kGains) return {{"y_e", 1, true}};
    return {};
  }

 private:
  RobotSpec robot_;
  int mode_, offset_, n_points_, action_size_, observation_size_;
  Vec3 normal_;
  std::shared_ptr<fbmm::Trajectory> trajectory_;
  std::vector<int> rows_;
};

/// controllers.avcb.AVCB: forces at the suspension points about their equilibrium heights.
class AVCB final : public Part {
 public:
  /// has_reference: heights from reference_q (else the static equilibrium near the first measured q).
  AVCB(RobotSpec robot, double K_I, double K_D, double K_P, int actuator_offset, bool has_reference, Vec reference_q);
  void reset(const Kinematics& k, const fbmm::Measurement& m, double* state) override;
  void compute(const Kinematics& k, const fbmm::Measurement& m, double* state, fbmm::Command& out,
               double* info) override;
  std::vector<fbmm::Channel> state_layout() const override {
    return {{"z_ref", static_cast<int>(robot_.suspension_frames.size())}};
  }
  int dynamic_states() const override { return 0; }
  std::vector<fbmm::Channel> info_layout() const override {
    return {{"y_b", static_cast<int>(robot_.suspension_frames.size())}};
  }

 private:
  RobotSpec robot_;
  double K_I_, K_D_, K_P_;
  int offset_;
  bool has_reference_;
  Vec reference_q_;
  fbmm::Data own_;
};

/// A Python part called back from the native composite (the slow path): callback(first, t, q, v, ee_force,
/// in_contact, accel, surface_forces, surface_contacts) -> (tau, active); it records its own signals.
class Composite final : public fbmm::ControllerKernel {
 public:
  explicit Composite(std::vector<std::shared_ptr<Part>> parts, std::vector<std::string> prefixes, int nv, int n_active,
                     std::shared_ptr<fbmm::ControllerKernel> python_part = nullptr);
  void reset(const fbmm::StepContext& ctx, const fbmm::Measurement& m, fbmm::State& state) override;
  void compute(const fbmm::StepContext& ctx, const fbmm::Measurement& m, fbmm::State& state,
               fbmm::Command& out) override;
  bool wants_drift() const override;
  std::vector<fbmm::Channel> info_channels() const override;
  /// The run-state layout: (part index, name, size, offset, dynamic).
  struct Slot {
    int part;
    std::string name;
    int size, offset;
    bool dynamic;
  };
  const std::vector<Slot>& slots() const { return slots_; }
  int state_size() const override { return state_size_; }
  bool calls_python() const override { return python_part_ != nullptr && python_part_->calls_python(); }
  void check_state(const fbmm::Model& model, const fbmm::State& state) const override;

 private:
  Kinematics shared(const fbmm::StepContext& ctx, const fbmm::Measurement& m);
  std::vector<std::shared_ptr<Part>> parts_;
  std::vector<std::string> prefixes_;
  std::vector<Slot> slots_;
  std::vector<int> state_offset_, info_offset_;
  int state_size_ = 0, info_size_ = 0;
  int nv_, n_active_;
  std::shared_ptr<fbmm::ControllerKernel> python_part_;
  std::unique_ptr<fbmm::Data> own_;
  fbmm::Command part_cmd_;
};

}  // namespace controllers
