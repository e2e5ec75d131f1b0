// Many environments stepped one control period at a time, their observation, reward and episode end computed
// natively (docs/design.md §8, "Vector environments"; the Python side is fbmm/vector.py, used by sims.gym).
//
// Layers: this unit knows the engine (Engine, State, Recorder) and its trajectories, never a controller. The agent's
// action reaches the loop through the native controller's run state: the Python side says where in State::ctrl the
// controller keeps the held action and the last measurement (the observation), and this unit writes the one and
// reads the other there, so the controller stays the controllers/ layer's business.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "fbmm/engine.hpp"
#include "fbmm/trajectory.hpp"

namespace fbmm {

/// A fixed set of worker threads that share one job at a time: run(threads, work) calls work(t) on the calling
/// thread (t = 0) and on each worker t = 1 … threads − 1 that wakes while the job is open, and returns once every
/// call has returned. A job is open until the calling thread's work(0) returns, so work should share its items
/// through a counter (a late worker then finds nothing left and the caller never waits for it to wake). Between
/// jobs a worker spins for Spin microseconds (a next step usually follows within that) and then sleeps on a
/// condition variable. Exceptions must not leave work (the caller catches them per item).
class WorkerPool {
 public:
  static constexpr int kSpinMicroseconds = 50;
  WorkerPool() = default;
  ~WorkerPool();
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;
  void run(int threads, const std::function<void(int)>& work);
  int size() const { return static_cast<int>(workers_.size()) + 1; }

 private:
  void grow(int threads);
  void loop(int index);
  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable wake_, done_;
  const std::function<void(int)>* job_ = nullptr;  ///< guarded by mutex_
  int job_threads_ = 0;                            ///< guarded by mutex_
  bool open_ = false;                              ///< guarded by mutex_: workers may still join the job
  int active_ = 0;                                 ///< guarded by mutex_: workers inside the job
  std::atomic<std::uint64_t> generation_{0};       ///< bumped (under mutex_) when a job opens
  bool quit_ = false;                              ///< guarded by mutex_
};

/// The numbers of one environment's episode, observation and reward (sims.gym.FbmmEnv's; fbmm.vector.EnvTask).
struct EnvTask {
  int ctrl_every = 1;            ///< integration steps per env step (one control period)
  double dt = 1e-3;              ///< integration step [s]
  std::int64_t horizon = 0;      ///< truncated once State::k >= horizon (n_periods · ctrl_every)
  double duration = 0.0;         ///< the episode's length [s] (the divergence penalty's time left)
  int action_offset = 0;         ///< the held action in State::ctrl
  Vec low, high;                 ///< the action box (actions are clipped to it)
  int observation_offset = 0;    ///< the last measurement in State::ctrl
  int observation_size = 0;
  // The reward (r = -T · Σ (c_i / s_i)²), from the true state at the end of the period.
  int ee_frame = 0;
  std::vector<int> suspension_frames;  ///< c_base: RMS of their vertical velocities
  double f_d = 0.0;                    ///< c_force: the first surface's normal force minus this [N]
  std::vector<int> rows;               ///< c_track: task rows of the EE position
  Vec push;                            ///< pushing direction in task coordinates (unit, or zero)
  bool effort_residual = false;        ///< c_effort: |action| (residual torques) or |AVEE force along avee_direction|
  bool has_avee = false;
  Vec3 avee_direction = Vec3::Zero();
  double period = 1e-3;                ///< T [s]
  double scale_base = 1.0, scale_force = 1.0, scale_track = 1.0, scale_effort = 1.0;  ///< s_i (force: in N)
  double divergence_cost_rate = 0.0;   ///< reward lost per remaining second when an episode diverges [1/s]
};

/// How one env's last step ended (VectorEnv::step's per-env outputs are written from it).
struct EnvOutcome {
  Status status;            ///< the engine's (kOk unless the period diverged)
  std::exception_ptr error; ///< an exception the period raised (a StateError, ConcurrentUse)
};

/// N environments over N States: the threads take environments from a shared counter, thread t stepping them with
/// engines[t] and trajectories[t] (its copy of the task trajectory: a trajectory's eval has scratch); an
/// environment's numbers depend only on the setup and its own State (an engine is a workspace), so which thread
/// steps it changes nothing. Each State is owned by the caller and kept at a fixed address. Recorders (optional, per env) record
/// every integration step of an episode into one Recorder, continued from step to step.
class VectorEnv {
 public:
  VectorEnv(EnvTask task, std::vector<Engine*> engines, std::vector<std::shared_ptr<Trajectory>> trajectories,
            std::vector<State*> states, Vec q0, Vec v0);

  int num_envs() const { return static_cast<int>(states_.size()); }
  int threads() const { return static_cast<int>(engines_.size()); }
  int action_size() const { return static_cast<int>(task_.low.size()); }
  const EnvTask& task() const { return task_; }

  /// Record env i's episode into rec (null: stop recording); its rows are continued from `filled` on.
  void set_recorder(int i, Recorder* rec, std::int64_t filled);
  std::int64_t recorded(int i) const { return recorded_.at(static_cast<std::size_t>(i)); }

  /// One step of every env. Env i with reset[i] != 0 starts a new episode: its State is made afresh at (q0, v0)
  /// with the noise generator seeded with seeds[i], and its first period runs with the neutral action (zeros); its
  /// reward is 0. Otherwise its action (row i of actions, clipped to the box) is held for one period. Then
  /// observation[i] is the measurement of the period's controller call, reward[i] the period's reward (the
  /// divergence penalty when it diverged), terminated[i] whether it diverged, truncated[i] whether the episode
  /// reached its horizon, costs[i] the four costs (base, force, track, effort). Sizes are the caller's
  /// (fbmm/vector.py allocates them once); the binding checks them. Returns the per-env outcomes.
  const std::vector<EnvOutcome>& step(const double* actions, const std::uint8_t* reset, const std::uint64_t* seeds,
                                      double* observation, double* reward, std::uint8_t* terminated,
                                      std::uint8_t* truncated, double* costs);

 private:
  struct Scratch {  // one per thread: the reward's kinematics, trajectory and their outputs
    Data data;
    std::shared_ptr<Trajectory> trajectory;
    Vec xd, xd_dot, xd_ddot, e;
    Scratch(const Model& model, std::shared_ptr<Trajectory> traj) : data(model), trajectory(std::move(traj)) {}
  };
  void step_env(int i, int thread, const double* action, bool reset, std::uint64_t seed, double* observation,
                double& reward, std::uint8_t& terminated, std::uint8_t& truncated, double* costs);
  double rewarded(const State& state, const double* action, Scratch& w, bool& contact_made, double* costs) const;

  EnvTask task_;
  std::vector<Engine*> engines_;
  std::vector<State*> states_;
  Vec q0_, v0_;
  std::vector<std::uint8_t> contact_made_;
  std::vector<Recorder*> recorders_;
  std::vector<std::int64_t> recorded_;
  std::vector<Recorder> shifted_;  ///< per env: the rows of its recorder the next period writes
  std::vector<std::unique_ptr<Scratch>> scratch_;
  std::unique_ptr<PlaneContact> contact_;  ///< the reward's copy of the first surface (its law, not its workspace)
  std::vector<EnvOutcome> outcomes_;
  WorkerPool pool_;
  InUse stepping_;  ///< one step call at a time
};

}  // namespace fbmm
