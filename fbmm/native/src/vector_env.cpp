// Many environments stepped one control period at a time (see fbmm/vector_env.hpp). The reward is the twin of
// sims.gym's _World.at and FbmmEnv._step_costs, in the same order of operations; numpy's small dot products and
// norms (BLAS) may round differently, so the two agree to rounding (tested at 1e-12), not bit for bit.
#include "fbmm/vector_env.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <string>

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>

namespace fbmm {
namespace {

constexpr auto kLWA = pinocchio::LOCAL_WORLD_ALIGNED;

/// Holds a State claimed for this thread while it is reset (InUse: a State is changed by one thread at a time).
class ClaimedState {
 public:
  explicit ClaimedState(State& s) : s_(s) {
    if (!s_.in_use.try_claim())
      throw ConcurrentUse("an environment's state is being stepped elsewhere (by another thread, or from a callback)");
  }
  ~ClaimedState() { s_.in_use.release(); }
  ClaimedState(const ClaimedState&) = delete;
  ClaimedState& operator=(const ClaimedState&) = delete;

 private:
  State& s_;
};

/// The rows [row0, row0 + rows) of base, as a recorder of `rows` rows whose step i is row i.
void shift_recorder(const Recorder& base, std::int64_t row0, std::int64_t rows, Recorder& out) {
  auto shifted = [row0](const Out& o) {
    return o.data != nullptr ? Out{o.data + row0 * o.width, o.width} : Out{nullptr, o.width};
  };
  out.n_rows = rows;
  out.n_steps = rows;
  out.every = 1;
  out.filled = 0;
  out.t = shifted(base.t);
  out.q = shifted(base.q);
  out.v = shifted(base.v);
  out.a = shifted(base.a);
  out.tau = shifted(base.tau);
  out.ee_position = shifted(base.ee_position);
  out.ee_velocity = shifted(base.ee_velocity);
  out.ee_force_sensor = shifted(base.ee_force_sensor);
  out.elements.resize(base.elements.size());
  for (std::size_t e = 0; e < base.elements.size(); ++e) {
    out.elements[e].resize(base.elements[e].size());
    for (std::size_t c = 0; c < base.elements[e].size(); ++c) out.elements[e][c] = shifted(base.elements[e][c]);
  }
  out.contacts.resize(base.contacts.size());
  for (std::size_t e = 0; e < base.contacts.size(); ++e) {
    out.contacts[e].resize(base.contacts[e].size());
    for (std::size_t c = 0; c < base.contacts[e].size(); ++c) out.contacts[e][c] = shifted(base.contacts[e][c]);
  }
  out.contact_in.resize(base.contact_in.size());
  for (std::size_t c = 0; c < base.contact_in.size(); ++c)
    out.contact_in[c] = base.contact_in[c] != nullptr ? base.contact_in[c] + row0 : nullptr;
  out.actuators.resize(base.actuators.size());
  for (std::size_t a = 0; a < base.actuators.size(); ++a) out.actuators[a] = shifted(base.actuators[a]);
  out.info.resize(base.info.size());
  for (std::size_t c = 0; c < base.info.size(); ++c) out.info[c] = shifted(base.info[c]);
}

}  // namespace

// -- WorkerPool ---------------------------------------------------------------------------------------------------

WorkerPool::~WorkerPool() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    quit_ = true;
  }
  wake_.notify_all();
  for (auto& w : workers_) w.join();
}

void WorkerPool::grow(int threads) {
  while (size() < threads) {
    const int index = size();
    workers_.emplace_back([this, index]() { loop(index); });
  }
}

void WorkerPool::loop(int index) {
  using Clock = std::chrono::steady_clock;
  std::uint64_t seen = 0;
  for (;;) {
    // Spin a little first: the next job (the next step) usually comes within microseconds.
    const auto until = Clock::now() + std::chrono::microseconds(kSpinMicroseconds);
    for (int i = 0; generation_.load(std::memory_order_acquire) == seen; ++i) {
      if ((i & 63) == 63 && Clock::now() >= until) break;
      std::this_thread::yield();
    }
    const std::function<void(int)>* job = nullptr;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [&]() { return quit_ || generation_.load(std::memory_order_relaxed) != seen; });
      if (quit_) return;
      seen = generation_.load(std::memory_order_relaxed);
      if (!open_ || index >= job_threads_) continue;  // closed before this worker woke, or not needed
      ++active_;
      job = job_;
    }
    (*job)(index);
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (--active_ == 0) done_.notify_one();
    }
  }
}

void WorkerPool::run(int threads, const std::function<void(int)>& work) {
  if (threads <= 1) {
    work(0);
    return;
  }
  grow(threads);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    job_ = &work;
    job_threads_ = threads;
    open_ = true;
    generation_.fetch_add(1, std::memory_order_release);
  }
  wake_.notify_all();
  work(0);
  std::unique_lock<std::mutex> lock(mutex_);
  open_ = false;  // a worker that wakes from now on finds the job closed
  done_.wait(lock, [&]() { return active_ == 0; });
  job_ = nullptr;
}

// -- VectorEnv ----------------------------------------------------------------------------------------------------

VectorEnv::VectorEnv(EnvTask task, std::vector<Engine*> engines, std::vector<std::shared_ptr<Trajectory>> trajectories,
                     std::vector<State*> states, Vec q0, Vec v0)
    : task_(std::move(task)), engines_(std::move(engines)), states_(std::move(states)), q0_(std::move(q0)),
      v0_(std::move(v0)) {
  if (states_.empty()) throw std::invalid_argument("a vector environment needs at least one environment");
  if (engines_.empty() || engines_.size() > states_.size())
    throw std::invalid_argument("a vector environment needs between 1 and num_envs engines (one per thread)");
  for (const Engine* e : engines_)
    if (e == nullptr) throw std::invalid_argument("a vector environment's engine is null");
  for (const State* s : states_)
    if (s == nullptr) throw std::invalid_argument("a vector environment's state is null");
  const Model& model = engines_.front()->model();
  for (const Engine* e : engines_)
    if (e->model().nq != model.nq || e->model().nv != model.nv || e->model().nframes != model.nframes ||
        e->n_contacts() != engines_.front()->n_contacts())
      throw std::invalid_argument("a vector environment's engines are of different setups");
  if (q0_.size() != model.nq || v0_.size() != model.nv)
    throw StateError("q0 / v0 have " + std::to_string(q0_.size()) + " / " + std::to_string(v0_.size()) +
                     " values; valid: nq = " + std::to_string(model.nq) + ", nv = " + std::to_string(model.nv));
  if (task_.ctrl_every < 1 || task_.low.size() != task_.high.size() || task_.action_offset < 0 ||
      task_.observation_offset < 0 || task_.observation_size < 1 || task_.horizon < 1)
    throw std::invalid_argument("a vector environment's task has a bad size (action box, slots, horizon)");
  if (task_.push.size() != static_cast<Eigen::Index>(task_.rows.size()))
    throw std::invalid_argument("the task's pushing direction has another size than its rows");
  if (trajectories.size() != engines_.size())
    throw std::invalid_argument("a vector environment needs one trajectory per engine (thread)");
  for (const auto& tr : trajectories)
    if (tr == nullptr || tr->dim() != static_cast<int>(task_.rows.size()))
      throw std::invalid_argument("the task's trajectory is missing or has another dimension than its rows");
  for (int r : task_.rows)
    if (r < 0 || r > 2) throw std::invalid_argument("a task row is not 0, 1 or 2 (x, y, z)");
  auto frame_ok = [&model](int f) { return f >= 0 && f < static_cast<int>(model.nframes); };
  if (!frame_ok(task_.ee_frame) ||
      !std::all_of(task_.suspension_frames.begin(), task_.suspension_frames.end(), frame_ok))
    throw std::invalid_argument("a frame index of the task is not a frame of the model");
  const std::size_t n = states_.size();
  contact_made_.assign(n, 0);
  recorders_.assign(n, nullptr);
  recorded_.assign(n, 0);
  shifted_.resize(n);
  outcomes_.resize(n);
  for (std::size_t t = 0; t < engines_.size(); ++t)
    scratch_.push_back(std::make_unique<Scratch>(model, std::move(trajectories[t])));
  // The reward's own copy of the first surface (as sims.gym's _World copies the simulator's): its law, evaluated
  // without touching the engine's element, whose values are that engine's workspace.
  if (engines_.front()->n_contacts() > 0) contact_ = std::make_unique<PlaneContact>(*engines_.front()->contacts().front());
}

void VectorEnv::set_recorder(int i, Recorder* rec, std::int64_t filled) {
  if (!stepping_.try_claim()) throw ConcurrentUse("this vector environment is being stepped (set its recorder after)");
  struct Release {
    InUse& flag;
    ~Release() { flag.release(); }
  } release{stepping_};
  if (i < 0 || i >= num_envs()) throw std::out_of_range("environment index " + std::to_string(i));
  if (rec != nullptr && (rec->every != 1 || filled < 0 || filled > rec->n_rows))
    throw std::invalid_argument("an episode recorder records every step (every = 1), from a row inside it");
  recorders_[static_cast<std::size_t>(i)] = rec;
  recorded_[static_cast<std::size_t>(i)] = rec != nullptr ? filled : 0;
}

const std::vector<EnvOutcome>& VectorEnv::step(const double* actions, const std::uint8_t* reset,
                                               const std::uint64_t* seeds, double* observation, double* reward,
                                               std::uint8_t* terminated, std::uint8_t* truncated, double* costs) {
  if (!stepping_.try_claim()) throw ConcurrentUse("this vector environment is already being stepped");
  struct Release {
    InUse& flag;
    ~Release() { flag.release(); }
  } release{stepping_};
  const int n = num_envs();
  const int threads = this->threads();
  const int na = action_size();
  const int no = task_.observation_size;
  std::atomic<int> next{0};
  const std::function<void(int)> work = [&](int t) {
    for (int i = next.fetch_add(1, std::memory_order_relaxed); i < n; i = next.fetch_add(1, std::memory_order_relaxed)) {
      const auto k = static_cast<std::size_t>(i);
      EnvOutcome& o = outcomes_[k];
      o.status = Status{};
      o.error = nullptr;
      try {
        step_env(i, t, actions + static_cast<std::ptrdiff_t>(i) * na, reset[k] != 0, seeds[k],
                 observation + static_cast<std::ptrdiff_t>(i) * no, reward[k], terminated[k], truncated[k],
                 costs + static_cast<std::ptrdiff_t>(i) * 4);
      } catch (...) {
        o.error = std::current_exception();
      }
    }
  };
  pool_.run(threads, work);
  return outcomes_;
}

void VectorEnv::step_env(int i, int thread, const double* action, bool reset, std::uint64_t seed,
                         double* observation, double& reward, std::uint8_t& terminated, std::uint8_t& truncated,
                         double* costs) {
  const auto k = static_cast<std::size_t>(i);
  Engine& engine = *engines_[static_cast<std::size_t>(thread)];
  State& state = *states_[k];
  EnvOutcome& outcome = outcomes_[k];
  const int na = action_size();
  for (int c = 0; c < 4; ++c) costs[c] = 0.0;
  reward = 0.0;
  terminated = 0;
  truncated = 0;
  double remaining = 0.0;
  if (reset) {
    State fresh = engine.new_state(q0_, v0_, seed);
    {
      ClaimedState claim(state);
      state = fresh;  // a copy into the state's own buffers (Python's views of q and v stay valid)
    }
    contact_made_[k] = 0;
    recorded_[k] = 0;
    // The first period runs with the neutral action: the controller's run state (the held action with it) is
    // sized and zeroed by its reset at the period's first controller call.
  } else {
    const auto need = static_cast<Eigen::Index>(std::max(task_.action_offset + na,
                                                         task_.observation_offset + task_.observation_size));
    if (!state.ctrl_ready || state.ctrl.size() < need)
      throw StateError("an environment's controller has not started (state.ctrl has " +
                       std::to_string(state.ctrl.size()) + " values, the agent's slots need " + std::to_string(need) +
                       "): reset the environment first");
    for (int j = 0; j < na; ++j)
      state.ctrl[task_.action_offset + j] = std::min(std::max(action[j], task_.low[j]), task_.high[j]);
    remaining = task_.duration - static_cast<double>(state.k) * task_.dt;
  }
  Recorder* rec = recorders_[k];
  Recorder* shifted = nullptr;
  if (rec != nullptr) {
    if (recorded_[k] + task_.ctrl_every > rec->n_rows)
      throw StateError("an environment's episode recorder is full (" + std::to_string(rec->n_rows) +
                       " rows): the episode went past its horizon without a reset");
    shift_recorder(*rec, recorded_[k], task_.ctrl_every, shifted_[k]);
    shifted = &shifted_[k];
  }
  const Hooks none;
  outcome.status = engine.advance(state, task_.ctrl_every, shifted, false, none, nullptr);
  if (rec != nullptr) {
    recorded_[k] += shifted->filled;
    rec->filled = recorded_[k];
  }
  const auto need = static_cast<Eigen::Index>(task_.observation_offset + task_.observation_size);
  if (state.ctrl.size() < need)
    throw StateError("an environment's controller keeps " + std::to_string(state.ctrl.size()) +
                     " run-state values; the observation slot needs " + std::to_string(need));
  std::copy(state.ctrl.data() + task_.observation_offset, state.ctrl.data() + need, observation);
  if (outcome.status.code != Status::kOk) {
    terminated = 1;
    if (!reset) reward = -task_.divergence_cost_rate * std::max(remaining, 0.0);
    return;
  }
  if (!reset) {
    bool made = contact_made_[k] != 0;
    reward = rewarded(state, state.ctrl.data() + task_.action_offset, *scratch_[static_cast<std::size_t>(thread)],
                      made, costs);
    contact_made_[k] = made ? 1 : 0;
  }
  truncated = state.k >= task_.horizon ? 1 : 0;
}

double VectorEnv::rewarded(const State& state, const double* action, Scratch& w, bool& contact_made,
                           double* costs) const {
  // sims.gym._World.at and FbmmEnv._step_costs, from the true state at the end of the period.
  const Model& model = engines_.front()->model();
  Data& data = w.data;
  const double t = static_cast<double>(state.k) * task_.dt;
  pinocchio::forwardKinematics(model, data, state.q, state.v);
  pinocchio::updateFramePlacements(model, data);
  const Vec3 ee = data.oMf[static_cast<std::size_t>(task_.ee_frame)].translation();
  double base = 0.0;
  if (!task_.suspension_frames.empty()) {
    double sum = 0.0;
    for (int f : task_.suspension_frames) {
      const double vz = pinocchio::getFrameVelocity(model, data, f, kLWA).linear()[2];
      sum += vz * vz;
    }
    base = std::sqrt(sum / static_cast<double>(task_.suspension_frames.size()));
  }
  const double fn = contact_ != nullptr ? contact_->normal_force_at(model, data) : 0.0;
  w.trajectory->eval(t, w.xd, w.xd_dot, w.xd_ddot);
  const auto dim = static_cast<Eigen::Index>(task_.rows.size());
  w.e.resize(dim);
  for (Eigen::Index r = 0; r < dim; ++r) w.e[r] = ee[task_.rows[static_cast<std::size_t>(r)]] - w.xd[r];
  double along = 0.0;
  for (Eigen::Index r = 0; r < dim; ++r) along += w.e[r] * task_.push[r];
  double track_sq = 0.0;
  for (Eigen::Index r = 0; r < dim; ++r) {
    const double et = w.e[r] - along * task_.push[r];
    track_sq += et * et;
  }
  double effort = 0.0;
  if (task_.effort_residual) {
    double sq = 0.0;
    for (int j = 0; j < action_size(); ++j) sq += action[j] * action[j];
    effort = std::sqrt(sq);
  } else if (task_.has_avee) {
    effort = std::abs(state.actuator_force_prev.dot(task_.avee_direction));
  }
  contact_made = contact_made || fn > 0.0;
  costs[0] = base;
  costs[1] = contact_made ? fn - task_.f_d : 0.0;
  costs[2] = std::sqrt(track_sq);
  costs[3] = effort;
  const double scale[4] = {task_.scale_base, task_.scale_force, task_.scale_track, task_.scale_effort};
  double sum = 0.0;
  for (int c = 0; c < 4; ++c) {
    const double x = costs[c] / scale[c];
    sum += x * x;
  }
  return -task_.period * sum;
}

}  // namespace fbmm
