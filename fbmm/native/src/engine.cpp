// The step of the native engine; fbmm/core/reference.py states the same physics in Python, in the same order.
#include "fbmm/engine.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <thread>

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/energy.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>

namespace fbmm {
namespace {

constexpr auto kLWA = pinocchio::LOCAL_WORLD_ALIGNED;

/// Pseudo-inverse of a symmetric positive semi-definite 2x2 matrix (eigenvalues below rcond·max dropped),
/// as fbmm.linalg.pinv_symmetric.
Eigen::Matrix2d pinv_symmetric(const Eigen::Matrix2d& a, double rcond = 1e-10) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(a);
  const Eigen::Vector2d w = eig.eigenvalues();
  const double cut = rcond * std::max(w.cwiseAbs().maxCoeff(), 0.0);
  Eigen::Vector2d inv = Eigen::Vector2d::Zero();
  for (int i = 0; i < 2; ++i)
    if (std::abs(w[i]) > cut) inv[i] = 1.0 / w[i];
  return eig.eigenvectors() * inv.asDiagonal() * eig.eigenvectors().transpose();
}

constexpr double kFrictionTol = 1e-13;  // as fbmm.forces.friction.FRICTION_TOL
constexpr int kFrictionMaxSweeps = 200;

}  // namespace

Engine::Engine(Model model, double dt, int ctrl_every)
    : model_(std::move(model)), data_(model_), dt_(dt), ctrl_every_(ctrl_every) {
  const int nv = model_.nv;
  tau_p_ = Vec::Zero(nv);
  applied_ = Vec::Zero(nv);
  tau_total_ = Vec::Zero(nv);
  a_ = Vec::Zero(nv);
  minv_ = RowMat::Zero(nv, nv);
  mask_ = Vec::Zero(nv);
  jac_ = Jacobian::Zero(6, nv);
  cmd_.tau = Vec::Zero(nv);
  v_next_ = Vec::Zero(nv);
  dq_ = Vec::Zero(nv);
  zero_a_ = Vec::Zero(nv);
  q_next_ = Vec::Zero(model_.nq);
}

void Engine::add_element(std::shared_ptr<ForceElement> element) {
  python_elements_ = python_elements_ || element->calls_python();
  const int size = element->memory_size();
  if (size < 0) throw std::invalid_argument("element '" + element->name() + "': a negative memory size");
  memory_offset_.push_back(size > 0 ? static_cast<int>(memory0_.size()) : -1);
  if (size > 0) {  // the memory of a fresh State, element after element
    const Eigen::Index offset = memory0_.size();
    memory0_.conservativeResize(offset + size);
    element->initial_memory(memory0_.data() + offset);
    memory_next_ = memory0_;
  }
  elements_.push_back(std::move(element));
}

PlaneContact* Engine::add_contact(std::shared_ptr<PlaneContact> contact) {
  PlaneContact* raw = contact.get();
  contacts_.push_back(raw);
  memory_offset_.push_back(-1);
  elements_.push_back(std::move(contact));
  return raw;
}

void Engine::add_actuator(std::shared_ptr<Actuator> actuator, bool sensed) {
  if (sensed) {
    const auto* point = dynamic_cast<const PointActuator*>(actuator.get());
    if (point == nullptr)
      throw std::invalid_argument("actuator '" + actuator->name() + "': only a point actuator can act at the EE "
                                  "force sensor");
    sensed_.push_back(point);
  }
  actuator_offset_.push_back(n_active_);
  n_active_ += actuator->size();
  actuators_.push_back(std::move(actuator));
  cmd_.active = Vec::Zero(n_active_);
}

Vec3 Engine::sensed_force() const {
  Vec3 f = Vec3::Zero();
  for (const PointActuator* a : sensed_) f += a->world_force();
  return f;
}

void Engine::set_controller(std::shared_ptr<ControllerKernel> controller) {
  controller_ = std::move(controller);
  ctrl_size_ = controller_ != nullptr ? controller_->state_size() : 0;
  ctrl_info_size_ = 0;
  if (controller_ != nullptr)
    for (const auto& c : controller_->info_channels()) ctrl_info_size_ += c.size;  // read once: channels() allocates
}

void Engine::set_sensors(std::vector<int> accel_frames, double alpha, NoiseLevels noise) {
  accel_frames_ = std::move(accel_frames);
  alpha_ = alpha;
  noise_ = noise;
  point_vel_ = Points::Zero(static_cast<Eigen::Index>(accel_frames_.size()), 3);
}

void Engine::set_ee(int ee_frame, std::vector<int> ee_surfaces) {
  ee_frame_ = ee_frame;
  ee_surfaces_ = std::move(ee_surfaces);
}

void Engine::set_mask(const Vec& mask) {
  if (mask.size() != model_.nv) throw std::invalid_argument("mask: nv values expected");
  mask_ = mask;
}

State Engine::new_state(const Vec& q, const Vec& v, std::uint64_t seed) const {
  State s;
  s.q = q;
  s.v = v;
  s.tau_cmd = Vec::Zero(model_.nv);
  s.active_cmd = Vec::Zero(n_active_);
  s.sensor_prev = Points::Zero(n_points(), 3);
  s.sensor_acc = Points::Zero(n_points(), 3);
  s.rng = NoiseGenerator(seed);
  s.friction_prev = Points::Zero(n_contacts(), 3);
  s.element_memory = memory0_;
  return s;
}

namespace {

template <class Derived>
bool all_finite(const Eigen::MatrixBase<Derived>& x) {
  for (Eigen::Index i = 0; i < x.size(); ++i)
    if (!std::isfinite(x.derived().data()[i])) return false;
  return true;
}

std::string shape_of(Eigen::Index rows, Eigen::Index cols) {
  return "(" + std::to_string(rows) + ", " + std::to_string(cols) + ")";
}

}  // namespace

void Engine::check_fits(const State& s) const {
  const auto nq = static_cast<Eigen::Index>(model_.nq), nv = static_cast<Eigen::Index>(model_.nv);
  auto vector = [](const char* name, const Vec& x, Eigen::Index size, bool finite) {
    if (x.size() != size)
      throw StateError(std::string("state.") + name + " has " + std::to_string(x.size()) + " values; this simulator's " +
                       "states have " + std::to_string(size));
    if (finite && !all_finite(x)) throw StateError(std::string("state.") + name + " is not finite");
  };
  auto points = [](const char* name, const Points& x, Eigen::Index rows, const char* what, bool finite) {
    if (x.rows() != rows)
      throw StateError(std::string("state.") + name + " has shape " + shape_of(x.rows(), 3) +
                       "; this simulator's states have shape " + shape_of(rows, 3) + " (one row per " + what + ")");
    if (finite && !all_finite(x)) throw StateError(std::string("state.") + name + " is not finite");
  };
  if (s.k < 0 || s.k > kMaxStepIndex)
    throw StateError("state.k = " + std::to_string(s.k) + " is invalid; valid: a step index in [0, 2**53]");
  vector("q", s.q, nq, true);
  vector("v", s.v, nv, true);
  if (!pinocchio::isNormalized(model_, s.q, 1e-6))
    throw StateError("state.q holds a quaternion that is not of unit norm (within 1e-6); valid: unit quaternions, as "
                     "Simulator.reset requires");
  vector("tau_cmd", s.tau_cmd, nv, true);
  vector("active_cmd", s.active_cmd, n_active_, true);
  points("sensor_prev", s.sensor_prev, n_points(), "accelerometer point", true);
  points("sensor_acc", s.sensor_acc, n_points(), "accelerometer point", true);
  points("friction_prev", s.friction_prev, n_contacts(), "surface", true);
  if (!all_finite(s.actuator_force_prev)) throw StateError("state.actuator_force_prev is not finite");
  vector("element_memory", s.element_memory, memory0_.size(), true);
  const auto w = s.rng.words();
  if (w[0] == 0 && w[1] == 0 && w[2] == 0 && w[3] == 0)
    throw StateError("state.rng has all four generator words zero (xoshiro256++ would return zeros forever); valid: "
                     "a state from Simulator.reset or State.to_dict");
  if (s.ctrl_ready && controller_ != nullptr) {
    const auto want = static_cast<Eigen::Index>(ctrl_size_);
    const auto info = static_cast<Eigen::Index>(ctrl_info_size_);
    if (s.ctrl.size() != want)
      throw StateError("state.ctrl (the native controller's run state) has " + std::to_string(s.ctrl.size()) +
                       " values; this simulator's controller keeps " + std::to_string(want) +
                       " (a state of another controller?)");
    if (s.ctrl_info.size() != info)
      throw StateError("state.ctrl_info (the native controller's logged signals) has " +
                       std::to_string(s.ctrl_info.size()) + " values; this simulator's controller logs " +
                       std::to_string(info) + " (a state of another controller?)");
    if (!all_finite(s.ctrl)) throw StateError("state.ctrl (the native controller's run state) is not finite");
    controller_->check_state(model_, s);
  }
}

Status Engine::advance(State& state, std::int64_t n, Recorder* rec, bool final_record, const Hooks& hooks,
                       void* owner) {
  if (stepping_.held_here())
    throw ConcurrentUse("a Simulator was stepped from a callback of its own step (a controller, force element, "
                        "observer or progress hook); step it after the call returns");
  if (!state.in_use.try_claim())
    throw ConcurrentUse(state.in_use.held_here()
                            ? "this state is already being stepped by this thread (a step from a callback of its own step)"
                            : "this state is being stepped by another thread; a State is stepped by one thread at a "
                              "time (copy it: state.copy())");
  ClaimedBy state_claim(state.in_use);
  std::unique_lock<std::mutex> lock(mutex_);  // another thread stepping another state of this engine: wait
  if (!stepping_.try_claim()) throw ConcurrentUse("the engine is already being stepped");
  ClaimedBy engine_claim(stepping_);
  check_fits(state);
  if (n < 0) throw std::invalid_argument("n = " + std::to_string(n) + " steps; valid: n >= 0");
  if (n > kMaxStepIndex - state.k)
    throw StateError("state.k = " + std::to_string(state.k) + " cannot advance " + std::to_string(n) +
                     " steps; valid: a step index that stays within 2**53");
  struct Owner {  // State::owner for this call only
    State& s;
    ~Owner() { s.owner = nullptr; }
  } owned{state};
  state.owner = owner;
  return advance_locked(state, n, rec, final_record, hooks);
}

Status Engine::advance_locked(State& state, std::int64_t n, Recorder* rec, bool final_record, const Hooks& hooks) {
  using Clock = std::chrono::steady_clock;
  const std::int64_t total = n + (final_record ? 1 : 0);
  const std::int64_t progress_every = std::max<std::int64_t>(1, n / 100);
  // A step that calls into Python can raise half-way: keep the state it started from (sizes do not change,
  // so the copy allocates only on the first step).
  const bool undoable = python_elements_ || (controller_ != nullptr && controller_->calls_python()) ||
                        static_cast<bool>(hooks.record);
  const auto poll = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(kInterruptPoll));
  auto next_poll = Clock::now() + poll;
  for (std::int64_t i = 0; i < total; ++i) {
    if (hooks.interrupted && (i & 15) == 0 && Clock::now() >= next_poll) {
      if (hooks.interrupted()) {
        Status st;
        st.code = Status::kInterrupted;
        st.step = state.k;
        st.time = static_cast<double>(state.k) * dt_;
        return st;
      }
      next_poll = Clock::now() + poll;
    }
    const bool last = final_record && i == n;
    const std::int64_t row = rec != nullptr ? rec->row_for(i) : -1;
    Status st;
    if (undoable) {
      undo_ = state;
      const std::int64_t filled = rec != nullptr ? rec->filled : 0;
      try {
        st = process_step(state, rec, row, !last, hooks);
      } catch (...) {
        state = undo_;
        if (rec != nullptr) rec->filled = filled;
        throw;
      }
    } else {
      st = process_step(state, rec, row, !last, hooks);
    }
    if (st.code != Status::kOk) return st;
    if (row >= 0 && hooks.observer) {
      if (last) {
        hooks.observer(static_cast<double>(state.k) * dt_, state.q);
      } else {
        const Eigen::Map<const Vec> q_row(rec->q.data + row * rec->q.width, rec->q.width);
        hooks.observer(static_cast<double>(state.k - 1) * dt_, q_row);
      }
    }
    if (hooks.progress && (i % progress_every == 0 || i == total - 1))
      hooks.progress(n != 0 ? std::min(1.0, static_cast<double>(i) / static_cast<double>(n)) : 1.0);
  }
  return Status{};
}

Engine::Exclusive::Exclusive(Engine& engine, const char* what) {
  if (engine.stepping_.held_here())
    throw ConcurrentUse(std::string(what) + " was called from a callback of this engine's step");
  lock_ = std::unique_lock<std::mutex>(engine.mutex_);
  if (!engine.stepping_.try_claim()) throw ConcurrentUse("the engine is already being stepped");
  claim_ = std::make_unique<ClaimedBy>(engine.stepping_);
}

Vec Engine::passive_forces(const Vec& q, const Vec& v, double t) {
  const Exclusive exclusive(*this, "passive_forces");
  if (q.size() != model_.nq || v.size() != model_.nv)
    throw StateError("passive_forces: q has " + std::to_string(q.size()) + " values and v " + std::to_string(v.size()) +
                     "; valid: nq = " + std::to_string(model_.nq) + " and nv = " + std::to_string(model_.nv));
  pinocchio::forwardKinematics(model_, data_, q, v);
  pinocchio::updateFramePlacements(model_, data_);
  pinocchio::computeJointJacobians(model_, data_);
  const StepContext ctx{model_, data_, q, v, t, dt_};
  Vec tau = Vec::Zero(model_.nv);
  for (auto& el : elements_) el->compute(ctx, tau);
  return tau;
}

Status Engine::check_state(const State& state, std::int64_t k, double t) {
  if (k == 0 && !state.sensor_has_prev) return Status{};  // the initial state was validated by reset()
  const double kinetic = pinocchio::computeKineticEnergy(model_, data_);
  if (!(kinetic <= limits_.max_kinetic_energy)) {
    Eigen::Index fastest = 0;
    state.v.cwiseAbs().maxCoeff(&fastest);
    return Status{Status::kKineticEnergy, k, t, static_cast<int>(fastest), kinetic};
  }
  // No point of a mobile manipulator moves at 50 m/s: a state that does has left the physics the model holds
  // (an element far too stiff for dt throws the robot), even when its kinetic energy is still below the bound.
  // The origins of the joint frames, then the EE (index -1).
  for (pinocchio::JointIndex j = 1; j < static_cast<pinocchio::JointIndex>(model_.njoints); ++j) {
    const double speed = data_.v[j].linear().norm();
    if (!(speed <= limits_.max_speed)) return Status{Status::kSpeed, k, t, static_cast<int>(j), speed};
  }
  const double ee_speed = pinocchio::getFrameVelocity(model_, data_, ee_frame_, pinocchio::LOCAL).linear().norm();
  if (!(ee_speed <= limits_.max_speed)) return Status{Status::kSpeed, k, t, -1, ee_speed};
  for (std::size_t i = 0; i < contacts_.size(); ++i) {
    const double depth = contacts_[i]->penetration(data_.oMf[contacts_[i]->frame_id()].translation());
    if (depth > limits_.max_penetration) return Status{Status::kPenetration, k, t, static_cast<int>(i), depth};
  }
  return Status{};
}

// One step, stage by stage: the stages of fbmm/core/reference.py (ReferenceEngine._kinematics ... _integrate) under the
// same names, in the same order (docs/design.md §4, "The step").
Status Engine::process_step(State& state, Recorder* rec, std::int64_t row, bool integrate, const Hooks& hooks) {
  const std::int64_t k = state.k;
  const double t = static_cast<double>(k) * dt_;
  Status st = stage_kinematics(state, k, t);
  if (st.code != Status::kOk) return st;
  const StepContext ctx{model_, data_, state.q, state.v, t, dt_, drift_};
  stage_forces(ctx, state);
  if (!state.sensed) {
    stage_sensors(state);
    if (controller_ && k % ctrl_every_ == 0) stage_controller(state, t);
  }
  state.sensed = false;
  stage_actuation(ctx, state);
  stage_dynamics(state);
  if (row >= 0 && rec != nullptr) {
    stage_record(state, *rec, row, t);
    if (hooks.record) hooks.record(row);
  }
  if (!integrate) {
    state.sensed = true;
    return Status{};
  }
  return stage_integrate(state, k, t);
}

Status Engine::stage_kinematics(const State& state, std::int64_t k, double t) {
  drift_ = controller_ != nullptr && controller_->wants_drift();
  if (drift_)
    pinocchio::forwardKinematics(model_, data_, state.q, state.v, zero_a_);  // the EE drift for the controller
  else
    pinocchio::forwardKinematics(model_, data_, state.q, state.v);
  pinocchio::updateFramePlacements(model_, data_);
  pinocchio::computeJointJacobians(model_, data_);
  return check_state(state, k, t);
}

void Engine::stage_forces(const StepContext& ctx, const State& state) {
  // An element with memory reads that of step k from the State and writes that of step k + 1 into memory_next_:
  // the State is left as it was until stage_integrate commits it with q and v.
  tau_p_.setZero();
  for (std::size_t i = 0; i < elements_.size(); ++i) {
    const int offset = memory_offset_[i];
    if (offset < 0)
      elements_[i]->compute(ctx, tau_p_);
    else
      elements_[i]->compute_with_memory(ctx, state.element_memory.data() + offset, memory_next_.data() + offset,
                                        tau_p_);
  }
}

void Engine::stage_sensors(State& state) {
  for (std::size_t i = 0; i < accel_frames_.size(); ++i)
    point_vel_.row(static_cast<Eigen::Index>(i)) =
        pinocchio::getFrameVelocity(model_, data_, accel_frames_[i], kLWA).linear().transpose();
  if (state.sensor_has_prev) {
    // raw = (v_k - v_{k-1}) / dt; acc += alpha (raw - acc)
    state.sensor_acc += alpha_ * ((point_vel_ - state.sensor_prev) / dt_ - state.sensor_acc);
  }
  state.sensor_prev = point_vel_;
  state.sensor_has_prev = true;
}

void Engine::stage_actuation(const StepContext& ctx, const State& state) {
  for (Eigen::Index i = 0; i < applied_.size(); ++i) applied_[i] = mask_[i] > 0.0 ? state.tau_cmd[i] : 0.0;
  tau_total_ = tau_p_ + applied_;
  for (std::size_t i = 0; i < actuators_.size(); ++i)
    actuators_[i]->compute(ctx, state.active_cmd.data() + actuator_offset_[i], tau_total_);
}

void Engine::stage_dynamics(State& state) {
  {
    // Eigen::Ref arguments: the signature libpinocchio_default instantiates (nothing recompiled here). The WORLD
    // convention leaves in data what computeMinverse(model, data) needs, so M^-1 costs no further pass when a
    // contact has friction (Python's LOCAL-convention ABA gives the same accelerations to rounding).
    const Eigen::Ref<const Vec> qr(state.q), vr(state.v), tr(tau_total_);
    a_ = pinocchio::aba(model_, data_, qr, vr, tr, pinocchio::Convention::WORLD);
  }
  state.friction_prev.setZero();
  solve_friction(state);
  state.actuator_force_prev = sensed_force();
}

Status Engine::stage_integrate(State& state, std::int64_t k, double t) {
  v_next_ = state.v + dt_ * a_;
  dq_ = v_next_ * dt_;
  pinocchio::integrate(model_, state.q, dq_, q_next_);
  // Copied, not swapped: a State's buffers never move, so the views Python holds of them stay valid.
  state.q = q_next_;
  state.v = v_next_;
  state.element_memory = memory_next_;  // same size: a copy into the State's own buffer
  state.k = k + 1;
  for (Eigen::Index i = 0; i < state.v.size(); ++i)
    if (!std::isfinite(state.v[i])) return Status{Status::kNonFiniteV, k + 1, t + dt_, static_cast<int>(i), 0.0};
  for (Eigen::Index i = 0; i < state.q.size(); ++i)
    if (!std::isfinite(state.q[i])) return Status{Status::kNonFiniteQ, k + 1, t + dt_, static_cast<int>(i), 0.0};
  for (Eigen::Index i = 0; i < state.element_memory.size(); ++i)
    if (!std::isfinite(state.element_memory[i]))
      return Status{Status::kNonFiniteMemory, k + 1, t + dt_, static_cast<int>(i), 0.0};
  return Status{};
}

void Engine::stage_controller(State& state, double t) {
  Measurement& m = meas_;
  const auto n_surf = static_cast<Eigen::Index>(contacts_.size());
  m.surface_forces.resize(n_surf, 3);
  m.surface_contacts.assign(contacts_.size(), 0);
  Vec3 ee_force = Vec3::Zero();
  bool in_contact = false;
  for (Eigen::Index i = 0; i < n_surf; ++i) {
    const PlaneContact* c = contacts_[static_cast<std::size_t>(i)];
    const Vec3 f = c->force() + state.friction_prev.row(i).transpose();
    m.surface_forces.row(i) = f.transpose();
    m.surface_contacts[static_cast<std::size_t>(i)] = c->in_contact ? 1 : 0;
    if (std::find(ee_surfaces_.begin(), ee_surfaces_.end(), static_cast<int>(i)) != ee_surfaces_.end()) {
      ee_force = (static_cast<int>(i) == ee_surfaces_.front()) ? f : Vec3(ee_force + f);
      in_contact = in_contact || c->in_contact;
    }
  }
  ee_force = ee_force + state.actuator_force_prev;
  // Noise, in fbmm.sensors.Sensors.measure's order: q (tangent), v, EE force, accelerometers, surface forces.
  m.t = t;
  m.q = state.q;
  m.v = state.v;
  m.ee_force = ee_force;
  m.in_contact = in_contact;
  m.accel = state.sensor_acc;
  if (noise_.any()) {
    NoiseGenerator& rng = state.rng;
    if (noise_.q != 0.0) {
      Vec dq(model_.nv);
      for (Eigen::Index i = 0; i < dq.size(); ++i) dq[i] = noise_.q * rng.normal();
      pinocchio::integrate(model_, state.q, dq, m.q);
    }
    if (noise_.v != 0.0)
      for (Eigen::Index i = 0; i < m.v.size(); ++i) m.v[i] = m.v[i] + noise_.v * rng.normal();
    if (noise_.force != 0.0)
      for (int i = 0; i < 3; ++i) m.ee_force[i] = m.ee_force[i] + noise_.force * rng.normal();
    if (noise_.accel != 0.0)
      for (Eigen::Index r = 0; r < m.accel.rows(); ++r)
        for (int c = 0; c < 3; ++c) m.accel(r, c) = m.accel(r, c) + noise_.accel * rng.normal();
    if (noise_.force != 0.0)
      for (Eigen::Index r = 0; r < n_surf; ++r)
        for (int c = 0; c < 3; ++c)
          m.surface_forces(r, c) = m.surface_forces(r, c) + noise_.force * rng.normal();
  }
  const StepContext ctx{model_, data_, state.q, state.v, t, dt_, drift_};
  if (!state.ctrl_ready) {
    controller_->reset(ctx, m, state);
    state.ctrl_ready = true;
  }
  cmd_.tau.setZero();
  cmd_.active.setZero(n_active_);
  controller_->compute(ctx, m, state, cmd_);
  state.tau_cmd = cmd_.tau;
  state.active_cmd = cmd_.active;
}

void Engine::solve_friction(State& state) {
  // The joint Gauss-Seidel solve of fbmm.forces.friction.solve_friction over the active contacts, then
  // a = a_free + M^-1 sum_i J_i^T f_i.
  std::vector<int>& active = fr_.active;
  active.clear();
  for (std::size_t i = 0; i < contacts_.size(); ++i)
    if (contacts_[i]->in_contact && contacts_[i]->mu() > 0.0) active.push_back(static_cast<int>(i));
  if (active.empty()) return;
  const std::size_t n = active.size();
  pinocchio::computeMinverse(model_, data_);  // after the WORLD-convention ABA of this step (see process_step)
  minv_ = data_.Minv;
  minv_.triangularView<Eigen::StrictlyLower>() = minv_.transpose().triangularView<Eigen::StrictlyLower>();
  // The scratch arrays keep their capacity from step to step (resize to n never frees).
  auto& jac_t = fr_.jac_t;
  auto& slip_next = fr_.slip_next;
  auto& f = fr_.f;
  auto& inv_diag = fr_.inv_diag;
  auto& limit = fr_.limit;
  auto& gram = fr_.gram;
  jac_t.resize(n);
  slip_next.resize(n);
  f.assign(n, Eigen::Vector2d::Zero());
  inv_diag.resize(n);
  limit.resize(n);
  gram.resize(n);
  for (auto& row : gram) row.resize(n);
  Vec& v_free = fr_.v_free;
  v_free = state.v + dt_ * a_;
  for (std::size_t i = 0; i < n; ++i) {
    const PlaneContact* c = contacts_[static_cast<std::size_t>(active[i])];
    jac_t[i].noalias() = c->tangents() * c->jacobian;
    slip_next[i].noalias() = jac_t[i] * v_free;
    limit[i] = c->mu() * c->normal_force();
  }
  for (std::size_t i = 0; i < n; ++i) {
    Eigen::Matrix<double, 2, Eigen::Dynamic>& jm = fr_.jm;
    jm.noalias() = jac_t[i] * minv_;
    for (std::size_t j = 0; j < n; ++j) gram[i][j] = jm * jac_t[j].transpose();
    inv_diag[i] = pinv_symmetric(gram[i][i]);
  }
  for (int sweep = 0; sweep < kFrictionMaxSweeps; ++sweep) {
    double change = 0.0;
    for (std::size_t i = 0; i < n; ++i) {
      Eigen::Vector2d r = slip_next[i];
      for (std::size_t j = 0; j < n; ++j)
        if (j != i) r = r + dt_ * (gram[i][j] * f[j]);
      const Eigen::Vector2d f_stick = -(inv_diag[i] * r) / dt_;
      const double mag = f_stick.norm();
      const Eigen::Vector2d f_new = mag <= limit[i] ? f_stick : Eigen::Vector2d(f_stick * (limit[i] / mag));
      change = std::max(change, (f_new - f[i]).cwiseAbs().maxCoeff());
      f[i] = f_new;
    }
    double largest = 0.0;
    for (const auto& x : f) largest = std::max(largest, x.cwiseAbs().maxCoeff());
    if (n == 1 || change <= kFrictionTol * (1.0 + largest)) break;
  }
  for (std::size_t i = 0; i < n; ++i) {
    PlaneContact* c = contacts_[static_cast<std::size_t>(active[i])];
    Eigen::Vector2d slip_after = slip_next[i];
    for (std::size_t j = 0; j < n; ++j) slip_after = slip_after + dt_ * (gram[i][j] * f[j]);
    const Vec3 f_world = c->tangents().transpose() * f[i];
    c->set_friction(f_world, slip_after.norm() < c->slip_velocity());
    state.friction_prev.row(active[i]) = f_world.transpose();
  }
  for (std::size_t i = 0; i < n; ++i) {
    const PlaneContact* c = contacts_[static_cast<std::size_t>(active[i])];
    const Vec3 f_world(c->values()[2], c->values()[3], c->values()[4]);
    a_ = a_ + minv_ * (c->jacobian.transpose() * f_world);
  }
}

void Engine::stage_record(const State& state, Recorder& rec, std::int64_t row, double t) {
  auto put = [row](const Out& o, const double* src) {
    if (o.data != nullptr) std::copy(src, src + o.width, o.data + row * o.width);
  };
  if (rec.t.data != nullptr) rec.t.data[row] = t;
  put(rec.q, state.q.data());
  put(rec.v, state.v.data());
  put(rec.a, a_.data());
  put(rec.tau, applied_.data());
  put(rec.ee_position, data_.oMf[ee_frame_].translation().data());
  const Vec3 ee_vel = pinocchio::getFrameVelocity(model_, data_, ee_frame_, kLWA).linear();
  put(rec.ee_velocity, ee_vel.data());
  if (!contacts_.empty()) {
    const Vec3 sensor = contacts_.front()->force() + sensed_force();
    put(rec.ee_force_sensor, sensor.data());
  }
  if (contact_widths_.size() != contacts_.size() || element_widths_.size() != elements_.size()) {
    // The channel widths of every element, read once (channels() builds a vector of names each call).
    auto widths = [](const ForceElement& el) {
      std::vector<int> w;
      for (const auto& c : el.channels()) w.push_back(c.size);
      return w;
    };
    contact_widths_.clear();
    for (const auto* c : contacts_) contact_widths_.push_back(widths(*c));
    element_widths_.clear();
    element_is_contact_.clear();
    for (const auto& el : elements_) {
      element_widths_.push_back(widths(*el));
      element_is_contact_.push_back(dynamic_cast<const PlaneContact*>(el.get()) != nullptr);
    }
  }
  for (std::size_t i = 0; i < contacts_.size() && i < rec.contacts.size(); ++i) {
    const double* vals = contacts_[i]->values();
    int offset = 0;
    const std::vector<int>& chans = contact_widths_[i];
    for (std::size_t c = 0; c < chans.size() && c < rec.contacts[i].size(); ++c) {
      put(rec.contacts[i][c], vals + offset);
      offset += chans[c];
    }
    if (rec.contact_in[i] != nullptr) rec.contact_in[i][row] = contacts_[i]->in_contact ? 1 : 0;
  }
  std::size_t passive = 0;
  for (std::size_t e = 0; e < elements_.size(); ++e) {
    const auto& el = elements_[e];
    if (element_is_contact_[e]) continue;
    if (passive < rec.elements.size()) {
      const double* vals = el->values();
      int offset = 0;
      const std::vector<int>& chans = element_widths_[e];
      for (std::size_t c = 0; c < chans.size() && c < rec.elements[passive].size(); ++c) {
        put(rec.elements[passive][c], vals + offset);
        offset += chans[c];
      }
    }
    ++passive;
  }
  for (std::size_t i = 0; i < actuators_.size() && i < rec.actuators.size(); ++i)
    put(rec.actuators[i], actuators_[i]->force().data());
  if (!rec.info.empty() && state.ctrl_info.size() > 0) {
    const double* src = state.ctrl_info.data();
    for (const Out& o : rec.info) {
      put(o, src);
      src += o.width;
    }
  }
  rec.filled = std::max(rec.filled, row + 1);
}

std::vector<RolloutOutcome> rollout(std::vector<RolloutTask>& tasks, std::int64_t n, int threads,
                                    const std::function<bool()>& interrupted) {
  const auto m = static_cast<std::ptrdiff_t>(tasks.size());
  std::vector<RolloutOutcome> out(tasks.size());
  if (m == 0) return out;
  const std::ptrdiff_t t_count = std::max<std::ptrdiff_t>(1, std::min<std::ptrdiff_t>(threads, m));
  std::atomic<bool> stop{false};
  auto work = [&](std::ptrdiff_t t) {
    Hooks hooks;
    if (t == 0 && interrupted) {
      hooks.interrupted = [&]() {
        if (stop.load(std::memory_order_relaxed)) return true;
        if (interrupted()) stop.store(true, std::memory_order_relaxed);
        return stop.load(std::memory_order_relaxed);
      };
    } else {
      hooks.interrupted = [&]() { return stop.load(std::memory_order_relaxed); };
    }
    for (std::ptrdiff_t i = t * m / t_count; i < (t + 1) * m / t_count; ++i) {
      if (stop.load(std::memory_order_relaxed)) return;
      RolloutTask& task = tasks[static_cast<std::size_t>(i)];
      RolloutOutcome& o = out[static_cast<std::size_t>(i)];
      Hooks member = hooks;
      member.record = task.record;
      o.ran = true;
      try {
        o.status = task.engine->advance(*task.state, n, task.recorder, task.final_record, member, task.owner);
      } catch (...) {
        o.error = std::current_exception();
      }
    }
  };
  std::atomic<std::ptrdiff_t> running{t_count - 1};
  std::vector<std::thread> pool;
  pool.reserve(static_cast<std::size_t>(t_count - 1));
  for (std::ptrdiff_t t = 1; t < t_count; ++t)
    pool.emplace_back([&, t]() {
      work(t);
      running.fetch_sub(1, std::memory_order_release);
    });
  work(0);
  // The calling thread's chunk is done: it keeps answering interrupts until the others are.
  while (running.load(std::memory_order_acquire) > 0) {
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
    if (interrupted && !stop.load(std::memory_order_relaxed) && interrupted()) stop.store(true);
  }
  for (auto& th : pool) th.join();
  return out;
}

}  // namespace fbmm
