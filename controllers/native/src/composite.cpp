// The composition of native parts (and at most one Python part): the twin of controllers/composite.py.
#include <algorithm>
#include <memory>
#include <stdexcept>
#include <string>

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>

#include "controllers/kernels.hpp"

namespace controllers {

Composite::Composite(std::vector<std::shared_ptr<Part>> parts, std::vector<std::string> info_names, int nv,
                     int n_active, std::shared_ptr<fbmm::ControllerKernel> python_part)
    : parts_(std::move(parts)), prefixes_(std::move(info_names)), nv_(nv), n_active_(n_active),
      python_part_(std::move(python_part)) {
  for (std::size_t i = 0; i < parts_.size(); ++i) {
    state_offset_.push_back(state_size_);
    int dyn = parts_[i]->dynamic_states();
    for (const auto& c : parts_[i]->state_layout()) {
      slots_.push_back({static_cast<int>(i), c.name, c.size, state_size_, dyn > 0});
      if (dyn > 0) --dyn;
      state_size_ += c.size;
    }
    info_offset_.push_back(info_size_);
    for (const auto& c : parts_[i]->info_layout()) info_size_ += c.size;
  }
  part_cmd_.tau = Vec::Zero(nv);
  part_cmd_.active = Vec::Zero(n_active);
}

bool Composite::wants_drift() const {
  return std::any_of(parts_.begin(), parts_.end(), [](const auto& p) { return p->needs_drift(); });
}

void Composite::check_state(const fbmm::Model& model, const fbmm::State& state) const {
  for (std::size_t i = 0; i < parts_.size(); ++i)
    parts_[i]->check_run_state(model, state.ctrl.data() + state_offset_[i]);
}

std::vector<fbmm::Channel> Composite::info_channels() const {
  std::vector<fbmm::Channel> out;
  std::size_t n = 0;
  for (const auto& p : parts_)
    for (const auto& c : p->info_layout())
      out.push_back({n < prefixes_.size() ? prefixes_[n++] : c.name, c.size, c.scalar});
  return out;
}

Kinematics Composite::shared(const fbmm::StepContext& ctx, const fbmm::Measurement& m) {
  // The engine's pass is the measured state's when the encoders are noise-free (and it has the drift).
  if (ctx.drift && m.q == ctx.q && m.v == ctx.v) return Kinematics{ctx.model, ctx.data, m.q, m.v, m.t};
  if (!own_) own_ = std::make_unique<fbmm::Data>(ctx.model);
  const Vec zeros = Vec::Zero(ctx.model.nv);
  pinocchio::forwardKinematics(ctx.model, *own_, m.q, m.v, zeros);
  pinocchio::computeJointJacobians(ctx.model, *own_);
  pinocchio::updateFramePlacements(ctx.model, *own_);
  return Kinematics{ctx.model, *own_, m.q, m.v, m.t};
}

void Composite::reset(const fbmm::StepContext& ctx, const fbmm::Measurement& m, fbmm::State& state) {
  state.ctrl = Vec::Zero(state_size_);
  state.ctrl_info = Vec::Zero(info_size_);
  const Kinematics k = shared(ctx, m);
  for (std::size_t i = 0; i < parts_.size(); ++i) parts_[i]->reset(k, m, state.ctrl.data() + state_offset_[i]);
  if (python_part_) python_part_->reset(ctx, m, state);
}

void Composite::compute(const fbmm::StepContext& ctx, const fbmm::Measurement& m, fbmm::State& state,
                        fbmm::Command& out) {
  // Engine::check_fits has checked both sizes when the state was given to the engine; this is the kernel's own guard.
  if (state.ctrl.size() != state_size_)
    throw fbmm::StateError("state.ctrl (the native controller's run state) has " + std::to_string(state.ctrl.size()) +
                           " values; this kernel keeps " + std::to_string(state_size_) +
                           " (a state of another controller?)");
  if (state.ctrl_info.size() != info_size_)
    throw fbmm::StateError("state.ctrl_info (the native controller's logged signals) has " +
                           std::to_string(state.ctrl_info.size()) + " values; this kernel logs " +
                           std::to_string(info_size_) + " (a state of another controller?)");
  const Kinematics k = shared(ctx, m);
  for (std::size_t i = 0; i < parts_.size(); ++i)
    parts_[i]->compute(k, m, state.ctrl.data() + state_offset_[i], out, state.ctrl_info.data() + info_offset_[i]);
  if (python_part_) {
    part_cmd_.tau.setZero(nv_);
    part_cmd_.active.setZero(n_active_);
    python_part_->compute(ctx, m, state, part_cmd_);
    out.tau += part_cmd_.tau;
    out.active += part_cmd_.active;
  }
}

}  // namespace controllers
