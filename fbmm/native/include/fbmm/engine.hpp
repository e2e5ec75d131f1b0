// The native engine: one closed-loop step of fbmm in C++ on Pinocchio (docs/design.md §8).
//
// The engine is the fast path of the Python toolkit; fbmm/core/reference.py is its plain-Python statement and the
// oracle it is tested against, and this file follows it step for step. Layers point down: this header knows
// force elements and the *interface* of a controller (ControllerKernel); controller code (controllers/native/)
// implements that interface and is never included here. Python force elements and Python controllers are
// ForceElement / ControllerKernel implementations that live in the bindings and call back into Python.
#pragma once

#include <Eigen/Core>
#include <atomic>
#include <cstdint>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <pinocchio/multibody.hpp>

#include "fbmm/linearise.hpp"
#include "fbmm/noise.hpp"

namespace fbmm {

using Model = pinocchio::Model;
using Data = pinocchio::Data;
using Vec = Eigen::VectorXd;
using Vec3 = Eigen::Vector3d;
using Mat = Eigen::MatrixXd;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Points = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;  // (n, 3), numpy's C order
using Jacobian = Data::Matrix6x;

/// A State whose numbers do not fit the engine that steps it (a size, a non-finite value, a non-unit quaternion,
/// a negative step index): fbmm.errors.StateError in Python. Raised before anything is read.
class StateError : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

/// A State stepped by two threads at once, or stepped again from a callback of its own step:
/// fbmm.errors.ConcurrentUseError in Python.
class ConcurrentUse : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Marks an object as being stepped, by which thread (not copied: a copy of a State is not in use).
class InUse {
 public:
  InUse() = default;
  InUse(const InUse&) noexcept {}
  InUse& operator=(const InUse&) noexcept { return *this; }
  /// Claim it for this thread; false (and nothing changed) if some thread holds it.
  bool try_claim() noexcept {
    bool expected = false;
    if (!held_.compare_exchange_strong(expected, true, std::memory_order_acquire)) return false;
    owner_.store(std::this_thread::get_id(), std::memory_order_relaxed);
    return true;
  }
  void release() noexcept {
    owner_.store(std::thread::id(), std::memory_order_relaxed);
    held_.store(false, std::memory_order_release);
  }
  /// Whether this thread holds it (a re-entrant call from one of its own callbacks).
  bool held_here() const noexcept {
    return held_.load(std::memory_order_acquire) && owner_.load(std::memory_order_relaxed) == std::this_thread::get_id();
  }

 private:
  std::atomic<bool> held_{false};
  std::atomic<std::thread::id> owner_{};
};

/// Releases an InUse claimed (try_claim) when the scope ends, however it ends.
class ClaimedBy {
 public:
  explicit ClaimedBy(InUse& flag) : flag_(flag) {}
  ~ClaimedBy() { flag_.release(); }
  ClaimedBy(const ClaimedBy&) = delete;
  ClaimedBy& operator=(const ClaimedBy&) = delete;

 private:
  InUse& flag_;
};

/// What an element or a controller may read during a step: the kinematics of (q, v) are in data.
struct StepContext {
  const Model& model;
  Data& data;
  const Vec& q;
  const Vec& v;
  double t;
  double dt;
  bool drift = false;  ///< data also holds the accelerations of (q, v) with zero joint accelerations
  /// The frames' point Jacobians and Hessians at data's state (a derivative's context; null: computed each time).
  PointJacobianCache* points = nullptr;
};

/// The point Jacobians of a frame at ctx: ctx.points' (computed once for ctx.data's state), or computed into
/// `scratch` where ctx has no cache; the reference is to one of the two.
const PointJacobians& point_jacobians(const StepContext& ctx, int frame_id, PointJacobians& scratch);

/// A named logged channel of an element: `size` doubles in its values buffer.
struct Channel {
  std::string name;
  int size;
  bool scalar = false;  ///< a number (size 1), recorded with shape () rather than (1,)
};

/// A force the rigid-body dynamics does not have. compute() adds its generalised force into tau [v order] and
/// leaves what it reports in values() (the layout channels() describes).
///
/// An element with memory (memory_size() > 0: a Maxwell damper's extension, a tyre's relaxation) keeps it in the
/// State (State::element_memory, its memory_size() doubles at the offset the engine gives it, in element order),
/// never in itself: the step calls compute_with_memory() with the memory of step k and the element writes the
/// value of step k + 1, which the engine keeps apart and commits with q and v in stage_integrate (docs/design.md
/// §4, "Force elements"). compute() alone, outside a step (the controller kernels' model, the equilibrium solver,
/// passive_forces), acts with the element's initial memory.
class ForceElement {
 public:
  explicit ForceElement(std::string name) : name_(std::move(name)) {}
  virtual ~ForceElement() = default;
  virtual void compute(const StepContext& ctx, Vec& tau) = 0;
  /// How many doubles the element keeps from step to step (0: none).
  virtual int memory_size() const { return 0; }
  /// Its memory in a fresh State (memory_size() doubles into out).
  virtual void initial_memory(double* out) const { (void)out; }
  /// The step's call: add the force at (q, v, t) with `memory` (of step k) into tau and write the memory of step
  /// k + 1 into `memory_next` (memory_size() doubles each; they do not alias). Default: compute(), memory kept.
  virtual void compute_with_memory(const StepContext& ctx, const double* memory, double* memory_next, Vec& tau) {
    compute(ctx, tau);
    for (int i = 0; i < memory_size(); ++i) memory_next[i] = memory[i];
  }
  virtual std::vector<Channel> channels() const = 0;
  virtual const double* values() const = 0;
  /// Whether compute() calls back into Python (its exceptions can stop a step half-way; see Engine::advance).
  virtual bool calls_python() const { return false; }
  const std::string& name() const { return name_; }

  // -- derivatives (Engine::linearise; each the twin of its Python class's tau_derivatives / param_derivatives) --
  /// Whether add_derivatives() is this element's own (an element without one makes Engine::linearise refuse).
  virtual bool has_derivatives(const Model& model) const {
    (void)model;
    return false;
  }
  /// Add ∂τ/∂δq and ∂τ/∂v of compute() into kq and kv (nv x nv), at the kinematics in ctx.data: compute()'s plus
  /// the kinematic Hessians (computeJointKinematicHessians).
  virtual void add_derivatives(const StepContext& ctx, Mat& kq, Mat& kv) const {
    (void)ctx;
    (void)kq;
    (void)kv;
  }
  /// Add ∂τ/∂p of the element's parameter `attr` into out (nv); false: not one of its parameters.
  virtual bool add_param_derivative(const StepContext& ctx, const std::string& attr, Vec& out) const {
    (void)ctx;
    (void)attr;
    (void)out;
    return false;
  }

 private:
  std::string name_;
};

/// Linear spring-damper on a one-DOF joint: f = -k (q_j - rest) - c qdot_j.
class LinearSuspension final : public ForceElement {
 public:
  LinearSuspension(std::string name, int iq, int iv, double k, double c, double rest);
  void compute(const StepContext& ctx, Vec& tau) override;
  bool has_derivatives(const Model& model) const override;
  void add_derivatives(const StepContext& ctx, Mat& kq, Mat& kv) const override;
  bool add_param_derivative(const StepContext& ctx, const std::string& attr, Vec& out) const override;
  std::vector<Channel> channels() const override { return {{"force", 1}, {"deflection", 1}}; }
  const double* values() const override { return values_; }

 private:
  int iq_, iv_;
  double k_, c_, rest_;
  double values_[2] = {0.0, 0.0};
};

/// Vertical tyre at an operational frame: f = (K1 d + K2) d + c ddot, d = z0 - z (unilateral: no pull, no lift).
class Tyre final : public ForceElement {
 public:
  Tyre(std::string name, int frame_id, double K1, double K2, double c, double z0, bool unilateral, int nv);
  void compute(const StepContext& ctx, Vec& tau) override;
  bool has_derivatives(const Model&) const override { return true; }
  void add_derivatives(const StepContext& ctx, Mat& kq, Mat& kv) const override;
  bool add_param_derivative(const StepContext& ctx, const std::string& attr, Vec& out) const override;
  std::vector<Channel> channels() const override { return {{"force", 1}, {"compression", 1}}; }
  const double* values() const override { return values_; }
  double force_law(double delta, double delta_dot) const;

 private:
  /// Whether force_law takes its zero branch (a unilateral tyre lifted off, or whose law would pull): no force
  /// and no derivative there.
  bool exerts_nothing(double delta, double delta_dot) const {
    return unilateral_ && (delta < 0.0 || (K1_ * delta + K2_) * delta + c_ * delta_dot < 0.0);
  }
  int frame_id_;
  double K1_, K2_, c_, z0_;
  bool unilateral_;
  Jacobian jac_;
  double values_[2] = {0.0, 0.0};
};

/// Compliant plane with Coulomb friction (the friction itself is solved jointly by the engine).
class PlaneContact final : public ForceElement {
 public:
  PlaneContact(std::string name, int frame_id, const Vec3& point, const Vec3& normal,
               const Eigen::Matrix<double, 2, 3>& tangents, double stiffness, double damping, double mu,
               double slip_velocity, int nv);
  void compute(const StepContext& ctx, Vec& tau) override;
  bool has_derivatives(const Model&) const override { return true; }
  void add_derivatives(const StepContext& ctx, Mat& kq, Mat& kv) const override;
  /// stiffness, damping (the normal penalty); mu: a parameter whose τ here is zero (it acts through the solve).
  bool add_param_derivative(const StepContext& ctx, const std::string& attr, Vec& out) const override;
  /// The normal force of compute() at ctx.data (with its kinematic Hessians) and its derivatives ∂f_n/∂δq,
  /// ∂f_n/∂v (zero out of contact); the twin of PlaneContact.normal_force_derivatives.
  double normal_force_derivatives(const StepContext& ctx, Vec& dq, Vec& dv) const;
  /// The same with the contact frame's point Jacobians `pj` at ctx.data already taken.
  double normal_force_derivatives(const StepContext& ctx, const PointJacobians& pj, Vec& dq, Vec& dv) const;
  /// ∂f_n/∂attr (stiffness: δ, damping: −nᵀJ v; zero out of contact or for mu) at ctx.data.
  double normal_force_param(const StepContext& ctx, const std::string& attr) const;
  // values: normal_force, penetration, friction (3), force (3), sticking
  std::vector<Channel> channels() const override {
    return {{"normal_force", 1}, {"penetration", 1}, {"friction", 3}, {"force", 3}, {"sticking", 1}};
  }
  const double* values() const override { return values_; }
  double penetration(const Vec3& p) const { return normal_.dot(point_ - p); }
  /// The normal force of compute() at the frame placements and joint velocities in data (forwardKinematics with
  /// v, updateFramePlacements), without changing this element; delta_out (if given) gets the penetration [m].
  double normal_force_at(const Model& model, const Data& data, double* delta_out = nullptr) const;

  bool in_contact = false;
  Eigen::Matrix<double, 3, Eigen::Dynamic> jacobian;  ///< linear rows of the frame Jacobian (in contact)

  int frame_id() const { return frame_id_; }
  double mu() const { return mu_; }
  double slip_velocity() const { return slip_velocity_; }
  double normal_force() const { return values_[0]; }
  const Vec3& normal() const { return normal_; }
  const Eigen::Matrix<double, 2, 3>& tangents() const { return tangents_; }
  void set_friction(const Vec3& f, bool sticking);
  Vec3 force() const { return Vec3(values_[5], values_[6], values_[7]); }

 private:
  int frame_id_;
  Vec3 point_, normal_;
  Eigen::Matrix<double, 2, 3> tangents_;
  double stiffness_, damping_, mu_, slip_velocity_;
  Jacobian jac_;
  double values_[9] = {0.0};
};

/// A commanded force element: joint forces (AVCB on a joint) or point forces along a direction (AVEE, AVCB at
/// the tyres), optionally gated by a contact (acts only while that contact is in contact).
class Actuator {
 public:
  virtual ~Actuator() = default;
  virtual void compute(const StepContext& ctx, const double* command, Vec& tau) = 0;
  virtual int size() const = 0;
  /// Whether add_derivatives() is the actuator's own (one without makes Engine::linearise refuse).
  virtual bool has_derivatives() const { return false; }
  /// Add ∂τ/∂δq of compute() at `command` into kq (nv x nv; ∂τ/∂v is zero) and ∂τ/∂command into du (nv x size()),
  /// at the kinematics of ctx.data (with the kinematic Hessians; a gate's compute at this state has run).
  virtual void add_derivatives(const StepContext& ctx, const double* command, Mat& kq,
                               Eigen::Ref<Mat> du) const {
    (void)ctx;
    (void)command;
    (void)kq;
    (void)du;
  }
  const Vec& force() const { return force_; }
  const std::string& name() const { return name_; }

 protected:
  Actuator(std::string name, int size) : force_(Vec::Zero(size)), name_(std::move(name)) {}
  Vec force_;

 private:
  std::string name_;
};

class JointActuator final : public Actuator {
 public:
  JointActuator(std::string name, std::vector<int> iv);
  void compute(const StepContext& ctx, const double* command, Vec& tau) override;
  int size() const override { return static_cast<int>(iv_.size()); }
  bool has_derivatives() const override { return true; }
  void add_derivatives(const StepContext& ctx, const double* command, Mat& kq, Eigen::Ref<Mat> du) const override;

 private:
  std::vector<int> iv_;
};

class PointActuator final : public Actuator {
 public:
  PointActuator(std::string name, std::vector<int> frame_ids, const Vec3& direction, const PlaneContact* gate,
                int nv);
  void compute(const StepContext& ctx, const double* command, Vec& tau) override;
  int size() const override { return static_cast<int>(frame_ids_.size()); }
  bool has_derivatives() const override { return true; }
  void add_derivatives(const StepContext& ctx, const double* command, Mat& kq, Eigen::Ref<Mat> du) const override;
  /// Whether it can act now (always, or while its gate is in contact).
  bool active() const { return gate_ == nullptr || gate_->in_contact; }
  const Vec3& direction() const { return direction_; }
  /// The world force it applied at its last compute, summed over its frames [N].
  Vec3 world_force() const;

 private:
  std::vector<int> frame_ids_;
  Vec3 direction_;
  const PlaneContact* gate_;
  Jacobian jac_;
};

/// What the controller sees (docs/design.md §4): measured state, EE force sensor, contact switch,
/// accelerometers, each surface's own reading.
struct Measurement {
  double t = 0.0;
  Vec q, v;
  Vec3 ee_force = Vec3::Zero();
  bool in_contact = false;
  Points accel;           ///< (n_points, 3): EE first, then the suspension points
  Points surface_forces;  ///< (n_surfaces, 3)
  std::vector<std::uint8_t> surface_contacts;
};

/// A controller's output: generalised forces (nv; unactuated entries ignored) and the active-actuator
/// commands, flat in the engine's actuator order.
struct Command {
  Vec tau;
  Vec active;
};

struct State;

/// The controller interface the engine defines. A kernel keeps its run state in State::ctrl (a flat vector it
/// sizes at reset), so a copied State continues exactly.
class ControllerKernel {
 public:
  virtual ~ControllerKernel() = default;
  /// Called before the first compute(); sizes State::ctrl and State::ctrl_info and fills them.
  virtual void reset(const StepContext& ctx, const Measurement& m, State& state) = 0;
  virtual void compute(const StepContext& ctx, const Measurement& m, State& state, Command& out) = 0;
  /// Whether the kernel reads the EE drift from the engine's pass: the engine then runs it with zero joint
  /// accelerations (ctx.data holds them when StepContext::drift is true).
  virtual bool wants_drift() const { return false; }
  /// The signals the kernel logs in State::ctrl_info, in order (recorded as info.<name>).
  virtual std::vector<Channel> info_channels() const { return {}; }
  /// The size of State::ctrl once the kernel has been reset (checked when a State is stepped).
  virtual int state_size() const { return 0; }
  /// Whether the kernel calls back into Python (its exceptions can stop a step half-way; see Engine::advance).
  virtual bool calls_python() const { return false; }
  /// Throws StateError unless state.ctrl (finite, of state_size()) can be this kernel's run state: a
  /// configuration kept in it must be one the model accepts (unit quaternions). Called by Engine::check_fits.
  virtual void check_state(const Model& model, const State& state) const {
    (void)model;
    (void)state;
  }
};

/// The kinds of a State's fields: each one's C++ type and its value in a fresh State. Their names, lower-cased,
/// are the kinds of fbmm.core.state.STATE_FIELDS.
namespace state_kind {
struct Index {  ///< the step index
  using type = std::int64_t;
  static type zero() { return 0; }
};
struct Flag {
  using type = bool;
  static type zero() { return false; }
};
struct Vector {  ///< a vector of a size fixed when the State is made (nq, nv, the actuators' values)
  using type = Vec;
  static type zero() { return Vec(); }
};
struct Points {  ///< (n, 3), n fixed when the State is made (accelerometer points, surfaces)
  using type = fbmm::Points;
  static type zero() { return type(); }
};
struct Vector3 {
  using type = Vec3;
  static type zero() { return Vec3::Zero(); }
};
struct Dynamic {  ///< a vector a native controller kernel sizes at its reset
  using type = Vec;
  static type zero() { return Vec(); }
};
struct Generator {  ///< the noise generator (xoshiro256++ and its spare normal)
  using type = NoiseGenerator;
  static type zero() { return NoiseGenerator(); }
};
}  // namespace state_kind

/// Everything a step reads that an earlier step wrote, declared once: X(kind, name) for each field, in the order
/// of fbmm.core.state.STATE_FIELDS (which documents each; tests/test_state_schema.py holds the two lists equal). The
/// struct below, the Python binding's properties and state_fields() all expand this list.
#define FBMM_STATE_FIELDS(X)  \
  X(Index, k)                 \
  X(Vector, q)                \
  X(Vector, v)                \
  X(Vector, tau_cmd)          \
  X(Vector, active_cmd)       \
  X(Flag, ctrl_ready)         \
  X(Flag, sensed)             \
  X(Points, sensor_prev)      \
  X(Points, sensor_acc)       \
  X(Flag, sensor_has_prev)    \
  X(Generator, rng)           \
  X(Points, friction_prev)    \
  X(Vector3, actuator_force_prev) \
  X(Dynamic, ctrl)            \
  X(Dynamic, ctrl_info)       \
  X(Vector, element_memory)

/// The fields of fbmm.State's core (FBMM_STATE_FIELDS). ctrl is a native controller kernel's run state and
/// ctrl_info its logged signals (held between controller calls); actuator_force_prev the world force of the
/// actuators the EE force sensor reads, applied over the previous step (Engine::add_actuator); element_memory the
/// memory of the force elements that keep one (ForceElement::memory_size), flat in element order.
struct State {
#define FBMM_STATE_MEMBER(kind, name) state_kind::kind::type name = state_kind::kind::zero();
  FBMM_STATE_FIELDS(FBMM_STATE_MEMBER)
#undef FBMM_STATE_MEMBER
  /// The Python object that owns this state while it is stepped (a borrowed handle given to Python callbacks;
  /// null outside Engine::advance). Not part of the state's numbers.
  void* owner = nullptr;
  InUse in_use;  ///< claimed by Engine::advance: two threads stepping one State is an error, not a race
};

/// Output buffers of one run: row-major arrays owned by Python (null pointer = channel not recorded).
struct Out {
  double* data = nullptr;
  int width = 0;
};

struct Recorder {
  std::int64_t n_rows = 0, n_steps = 0, every = 1, filled = 0;
  Out t, q, v, a, tau, ee_position, ee_velocity, ee_force_sensor;
  std::vector<std::vector<Out>> elements;  ///< per passive element (engine order), per channel
  std::vector<std::vector<Out>> contacts;  ///< per contact, per channel (PlaneContact::channels order)
  std::vector<std::uint8_t*> contact_in;   ///< per contact, bool channel
  std::vector<Out> actuators;              ///< per actuator
  std::vector<Out> info;                   ///< per info channel of a native controller
  std::int64_t row_for(std::int64_t i) const {
    if (i == n_steps) return n_rows - 1;
    return i % every == 0 ? i / every : -1;
  }
};

/// How a step ended.
struct Status {
  enum Code {
    kOk = 0,
    kNonFiniteV = 1,
    kNonFiniteQ = 2,
    kKineticEnergy = 3,
    kPenetration = 4,
    kSpeed = 5,        ///< a joint frame's origin or the EE faster than Limits::max_speed (index: the joint, -1
                       ///< the EE; value: the speed [m/s])
    kInterrupted = 6,  ///< Hooks::interrupted said stop (between two steps; the state is consistent)
    kNonFiniteMemory = 7,  ///< an element's next memory is not finite (index: its place in element_memory)
  };
  int code = kOk;
  std::int64_t step = 0;
  double time = 0.0;
  int index = -1;      ///< coordinate (v or q index) or surface index
  double value = 0.0;  ///< kinetic energy [J] or depth [m]
};

struct Limits {
  double max_penetration = 0.1;
  double max_kinetic_energy = 1e5;
  double max_speed = 50.0;  ///< [m/s], the speed of every joint frame's origin and of the EE
};

struct NoiseLevels {
  double q = 0.0, v = 0.0, force = 0.0, accel = 0.0;
  bool any() const { return q != 0.0 || v != 0.0 || force != 0.0 || accel != 0.0; }
};

/// Hooks into the caller (Python) around the loop: progress fraction, a recorded sample (t, q), a recorded row,
/// and `interrupted`, asked between two steps every Engine::kInterruptPoll of wall time (true: stop there).
struct Hooks {
  std::function<void(double)> progress;
  std::function<void(double, const Vec&)> observer;
  std::function<void(std::int64_t)> record;
  std::function<bool()> interrupted;
};

class Engine {
 public:
  /// The model (rebuilt from pinocchio.Model.saveToString() on the Python side), step, controller period.
  Engine(Model model, double dt, int ctrl_every);

  // -- setup (in the order the Python Setup lists things) -----------------------------------------
  void add_element(std::shared_ptr<ForceElement> element);  ///< passive elements, then contacts
  PlaneContact* add_contact(std::shared_ptr<PlaneContact> contact);
  /// An active actuator; `sensed`: it acts at the EE force sensor's frame, between the sensor and the tool, so the
  /// sensor reads its force (with one step of latency, as the friction): a PointActuator only.
  void add_actuator(std::shared_ptr<Actuator> actuator, bool sensed);
  void set_sensors(std::vector<int> accel_frames, double alpha, NoiseLevels noise);
  void set_ee(int ee_frame, std::vector<int> ee_surfaces);
  void set_mask(const Vec& mask);
  void set_limits(Limits limits) { limits_ = limits; }
  void set_controller(std::shared_ptr<ControllerKernel> controller);

  const Model& model() const { return model_; }
  int n_actuator_values() const { return n_active_; }
  int n_points() const { return static_cast<int>(accel_frames_.size()); }
  int n_contacts() const { return static_cast<int>(contacts_.size()); }
  /// The size of State::element_memory: the memory of every element that keeps one, in element order.
  int n_memory() const { return static_cast<int>(memory0_.size()); }
  const std::vector<std::shared_ptr<ForceElement>>& elements() const { return elements_; }
  const std::vector<std::shared_ptr<Actuator>>& actuators() const { return actuators_; }
  const std::vector<PlaneContact*>& contacts() const { return contacts_; }

  /// A fresh state at (q, v) with the noise generator seeded.
  State new_state(const Vec& q, const Vec& v, std::uint64_t seed) const;

  /// The largest step index a State may hold (t = k dt is exact in a double up to here; k + 1 never overflows).
  static constexpr std::int64_t kMaxStepIndex = std::int64_t(1) << 53;

  /// Wall time between two calls of Hooks::interrupted [s] (a Ctrl-C is answered within about this).
  static constexpr double kInterruptPoll = 0.01;

  /// Process n steps of state; with final_record, also evaluate and record step k0 + n without integrating
  /// it (the state is left with that step sensed). Returns how it ended; divergence leaves the state where it
  /// was found and rec->filled at the rows written, an interrupt (kInterrupted) at the last completed step.
  ///
  /// The state is checked first (check_fits: StateError). One engine steps one state at a time (a second
  /// thread waits for the first; the engine's workspace is shared); a state already being stepped, by another
  /// thread or from a callback of its own step, is a ConcurrentUse error. An exception from a callback
  /// (a Python element, controller or record hook) leaves the state at the last completed step: the step it
  /// interrupted is undone, so that stepping again continues exactly as an uninterrupted run.
  /// `owner` is set as State::owner for the call (the Python object callbacks receive).
  Status advance(State& state, std::int64_t n, Recorder* rec, bool final_record, const Hooks& hooks,
                 void* owner = nullptr);

  /// Throws StateError unless every array of state has this engine's size, q, v and the held commands are
  /// finite, q's quaternions are unit (within 1e-6), 0 <= k <= kMaxStepIndex, the noise generator's words are not all zero,
  /// and a started native controller's run state has the kernel's size.
  void check_fits(const State& state) const;

  /// The kinematics pass and every element's compute at (q, v, t): their summed generalised force.
  Vec passive_forces(const Vec& q, const Vec& v, double t);

  /// One step (see fbmm/core/reference.py); row < 0: not recorded.
  Status process_step(State& state, Recorder* rec, std::int64_t row, bool integrate, const Hooks& hooks);

  // -- linearisation (src/linearise.cpp; fbmm/native/include/fbmm/linearise.hpp) ---------------------
  /// The elements and actuators Engine::linearise cannot differentiate (no native derivative, or a memory):
  /// their names; empty when the setup can be linearised.
  std::vector<std::string> without_derivatives() const;
  /// The derivatives of the step from (q, v) at time t with the command (tau_cmd, active_cmd) held, in the
  /// parameters `params` too; has_prev: the accelerometers have a previous velocity. Throws StateError for
  /// arrays of the wrong size or not finite, std::invalid_argument for a setup without_derivatives() or a
  /// parameter an element does not have. The engine's controller is not called (the command is the input).
  StepDerivatives linearise(const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd, double t,
                            bool has_prev, const std::vector<StepParam>& params);
  /// n_steps steps from (q, v) with the command held, and the chained derivatives of (δq, v) (NodeDerivatives).
  NodeDerivatives linearise_node(const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd, double t,
                                 int n_steps);
  /// The sensor channels (ChannelPass) of the commands tau (n, nv) and active (n, n_active) replayed open loop
  /// from (q0, v0) at step index k0, no controller called: row i is read before step i, as the engine's sensors read
  /// it (the filtered accelerometers, the EE force sensor: its surfaces' normal forces, the friction and sensed
  /// actuators of the step before); n - 1 steps are taken. With s0 (nz, n_th) not empty, also the rows'
  /// derivatives along S_k, S_0 = s0, in the parameters `params` in s0's first columns (Engine::linearise at every
  /// sample; past the engine's limits, as the Python step goes, to a state that is not finite). Returns how the
  /// replay ended (out.rows samples written): divergence as advance reports it, kInterrupted when `interrupted`
  /// (asked every kInterruptPoll) said stop. Throws as linearise does (with
  /// derivatives) and StateError for arrays of the wrong size or not finite.
  Status channel_pass(const Vec& q0, const Vec& v0, std::int64_t k0, const RowMat& tau, const RowMat& active,
                      const Mat& s0, const std::vector<StepParam>& params, const std::function<bool()>& interrupted,
                      ChannelPass& out);

 private:
  /// The engine's workspace held by this thread for one call outside advance (passive_forces, linearise): its
  /// lock and its stepping claim, released when the scope ends. Throws ConcurrentUse, naming `what`, when called
  /// from a callback of this engine's own step.
  class Exclusive {
   public:
    Exclusive(Engine& engine, const char* what);

   private:
    std::unique_lock<std::mutex> lock_;
    std::unique_ptr<ClaimedBy> claim_;
  };
  struct Linearisation;  ///< the linearisation's workspace (src/linearise.cpp)
  void linearise_locked(const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd, double t,
                        bool has_prev, const std::vector<StepParam>& params, bool sensors, StepDerivatives& out);
  void check_linearisable(const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd) const;
  std::shared_ptr<Linearisation> lin_;

  Status check_state(const State& state, std::int64_t k, double t);
  Status advance_locked(State& state, std::int64_t n, Recorder* rec, bool final_record, const Hooks& hooks);
  // The stages of process_step, in order (fbmm/core/reference.py has the same ones under the same names).
  Status stage_kinematics(const State& state, std::int64_t k, double t);  ///< one pass, then check_state
  void stage_forces(const StepContext& ctx, const State& state);          ///< elements and contacts: tau_p, memory_next_
  void stage_sensors(State& state);                                       ///< the accelerometers' filter
  void stage_controller(State& state, double t);                          ///< measure, call, hold the command
  void stage_actuation(const StepContext& ctx, const State& state);       ///< held command + actuators: tau_total
  void stage_dynamics(State& state);                                      ///< ABA, joint friction, latency forces
  void stage_record(const State& state, Recorder& rec, std::int64_t row, double t);
  Status stage_integrate(State& state, std::int64_t k, double t);         ///< semi-implicit Euler
  void solve_friction(State& state);

  Model model_;
  Data data_;
  double dt_;
  int ctrl_every_;
  std::vector<std::shared_ptr<ForceElement>> elements_;
  std::vector<PlaneContact*> contacts_;
  std::vector<std::shared_ptr<Actuator>> actuators_;
  std::vector<int> actuator_offset_;
  int n_active_ = 0;
  std::vector<const PointActuator*> sensed_;  ///< the actuators the EE force sensor reads (add_actuator)
  Vec3 sensed_force() const;                  ///< their world force now
  std::vector<int> accel_frames_;
  double alpha_ = 1.0;
  NoiseLevels noise_;
  int ee_frame_ = 0;
  std::vector<int> ee_surfaces_;
  Vec mask_;
  Limits limits_;
  std::shared_ptr<ControllerKernel> controller_;
  bool python_elements_ = false;  ///< some element calls back into Python
  std::vector<int> memory_offset_;  ///< per element: its offset in State::element_memory, -1 without memory
  Vec memory0_;                     ///< State::element_memory of a fresh State (each element's initial_memory)
  Vec memory_next_;                 ///< the memory of step k + 1, written by stage_forces, committed by stage_integrate
  int ctrl_size_ = 0, ctrl_info_size_ = 0;  ///< the controller's State::ctrl and State::ctrl_info sizes

  std::mutex mutex_;  ///< held by advance and passive_forces: the workspace below is one per engine
  InUse stepping_;    ///< which thread holds mutex_ (a re-entrant advance from a callback is refused)
  State undo_;        ///< the state before the current step, when a callback may throw half-way

  // workspace (no allocation in the loop)
  Vec tau_p_, applied_, tau_total_, a_, v_next_, dq_, q_next_, zero_a_;
  bool drift_ = false;
  RowMat minv_;
  struct FrictionScratch {  // solve_friction's per-contact arrays, sized on the first step in contact
    std::vector<int> active;
    std::vector<Eigen::Matrix<double, 2, Eigen::Dynamic>> jac_t;
    std::vector<Eigen::Vector2d> slip_next, f;
    std::vector<Eigen::Matrix2d> inv_diag;
    std::vector<double> limit;
    std::vector<std::vector<Eigen::Matrix2d>> gram;
    Eigen::Matrix<double, 2, Eigen::Dynamic> jm;
    Vec v_free;
  } fr_;
  Points point_vel_;
  std::vector<std::vector<int>> element_widths_, contact_widths_;  ///< channel widths, read at the first record
  std::vector<bool> element_is_contact_;                           ///< contacts are recorded apart
  Measurement meas_;
  Command cmd_;
  Jacobian jac_;
};

/// One member of a batch (fbmm.rollout): the engine that steps it (at most one thread uses an engine at a time, or
/// they take turns on its mutex), its state, its recorder (null: not recorded) and the Python hook of its recorded
/// rows (empty: none), and the Python object of its State (State::owner).
struct RolloutTask {
  Engine* engine = nullptr;
  State* state = nullptr;
  Recorder* recorder = nullptr;
  bool final_record = false;
  std::function<void(std::int64_t)> record;
  void* owner = nullptr;
};

/// How a member ended: its status (kInterrupted if the batch was stopped before or during it) or the exception it
/// raised (the state left at its last completed step, as Engine::advance leaves it).
struct RolloutOutcome {
  Status status;
  std::exception_ptr error;
  bool ran = false;
};

/// Advance every task's state by n steps on `threads` threads (the calling thread is the first). Thread t takes
/// the tasks of its contiguous chunk in order; a member's result depends only on its own engine setup and state,
/// never on the thread count or the order. A member that diverges or raises is recorded in its outcome and the
/// others go on. `interrupted` is polled by the calling thread between steps (as Hooks::interrupted); when it says
/// stop, every thread stops at its member's next step boundary and the members not started are not run.
std::vector<RolloutOutcome> rollout(std::vector<RolloutTask>& tasks, std::int64_t n, int threads,
                                    const std::function<bool()>& interrupted);

}  // namespace fbmm
