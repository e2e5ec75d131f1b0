// Bindings of the native engine: thin — the C++ owns the loop, Python configures it and sees arrays.
//
// Python force elements and Python controllers are ForceElement / ControllerKernel implementations that call
// back into Python (the documented slow path); the loop itself runs with the GIL released and each callback
// takes it back.
#include <algorithm>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/function.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include "element_registry.hpp"
#include "fbmm/engine.hpp"
#include "fbmm/equilibrium.hpp"
#include "fbmm/model.hpp"
#include "fbmm/trajectory.hpp"
#include "fbmm/vector_env.hpp"

namespace nb = nanobind;
using namespace nb::literals;

nb::dict fbmm_summary_dict(const fbmm::ModelSummary& s);  // module.cpp: shared with _engine.model_summary

namespace {

using fbmm::Vec;
using fbmm::Vec3;

using F64 = nb::ndarray<double, nb::c_contig, nb::device::cpu>;
using Bool = nb::ndarray<bool, nb::c_contig, nb::device::cpu>;

/// A force element written in Python: callback(t, q, v) -> generalised force (nv,); with memory (memory0 not
/// empty: its initial memory), callback(t, q, v, memory) -> (generalised force (nv,), next memory).
class PyForceElement final : public fbmm::ForceElement {
 public:
  PyForceElement(std::string name, nb::callable callback, Vec memory0 = Vec())
      : ForceElement(std::move(name)), cb_(std::move(callback)), memory0_(std::move(memory0)),
        scratch_(memory0_.size()) {}
  void compute(const fbmm::StepContext& ctx, Vec& tau) override {
    if (memory0_.size() > 0) {  // outside a step: with the initial memory
      compute_with_memory(ctx, memory0_.data(), scratch_.data(), tau);
      return;
    }
    nb::gil_scoped_acquire gil;
    add(nb::cast<Vec>(cb_(ctx.t, ctx.q, ctx.v)), tau);
  }
  int memory_size() const override { return static_cast<int>(memory0_.size()); }
  void initial_memory(double* out) const override { std::copy(memory0_.data(), memory0_.data() + memory0_.size(), out); }
  void compute_with_memory(const fbmm::StepContext& ctx, const double* memory, double* memory_next,
                           Vec& tau) override {
    nb::gil_scoped_acquire gil;
    const Vec now = Eigen::Map<const Vec>(memory, memory0_.size());  // the callback gets its own copy
    auto out = nb::cast<std::pair<Vec, Vec>>(cb_(ctx.t, ctx.q, ctx.v, now));
    if (out.second.size() != memory0_.size())
      throw std::length_error("Python force element '" + name() + "' returned a memory of " +
                              std::to_string(out.second.size()) + " values, expected its memory_size " +
                              std::to_string(memory0_.size()));
    add(out.first, tau);
    std::copy(out.second.data(), out.second.data() + out.second.size(), memory_next);
  }
  std::vector<fbmm::Channel> channels() const override { return {}; }  // recorded by the Python hook
  const double* values() const override { return nullptr; }
  bool calls_python() const override { return true; }

 private:
  void add(const Vec& f, Vec& tau) const {
    if (f.size() != tau.size())
      throw std::length_error("Python force element '" + name() + "' returned " + std::to_string(f.size()) +
                              " values, expected nv = " + std::to_string(tau.size()));
    tau += f;
  }
  nb::callable cb_;
  Vec memory0_, scratch_;
};

/// A controller written in Python: callback(owner, first, t, q, v, ee_force, in_contact, accel, surface_forces,
/// surface_contacts) -> (tau (nv,), active (n_active,)); `owner` is the Python object of the State being stepped
/// (State::owner), `first` asks it to reset before its first command.
class PyController final : public fbmm::ControllerKernel {
 public:
  explicit PyController(nb::callable callback) : cb_(std::move(callback)) {}
  void reset(const fbmm::StepContext&, const fbmm::Measurement&, fbmm::State&) override { first_ = true; }
  void compute(const fbmm::StepContext&, const fbmm::Measurement& m, fbmm::State& state, fbmm::Command& out) override {
    nb::gil_scoped_acquire gil;
    std::vector<bool> contacts(m.surface_contacts.begin(), m.surface_contacts.end());
    nb::handle owner = state.owner != nullptr ? nb::handle(static_cast<PyObject*>(state.owner)) : nb::none();
    nb::object r = cb_(owner, first_, m.t, m.q, m.v, m.ee_force, m.in_contact, m.accel, m.surface_forces, contacts);
    auto pair = nb::cast<std::pair<Vec, Vec>>(r);
    if (pair.first.size() != out.tau.size() || pair.second.size() != out.active.size())
      throw std::length_error("Python controller callback returned arrays of the wrong size");
    first_ = false;  // only once the call succeeded: a retry after an exception resets the controller again
    out.tau = std::move(pair.first);
    out.active = std::move(pair.second);
  }
  bool calls_python() const override { return true; }

 private:
  nb::callable cb_;
  bool first_ = false;
};

/// The static equilibrium of a robot's flexible coordinates for many configurations (fbmm.Robot.static_equilibria).
/// Its Data is a workspace: one call at a time (others wait on the mutex).
struct EquilibriumSolver {
  fbmm::Model model;
  fbmm::Data data;
  std::mutex mutex;
  std::vector<std::shared_ptr<fbmm::ForceElement>> elements;
  std::vector<int> flexible;
  int ee_frame;
  EquilibriumSolver(fbmm::Model m, std::vector<std::shared_ptr<fbmm::ForceElement>> els, std::vector<int> flex,
                    int ee)
      : model(std::move(m)), data(model), elements(std::move(els)), flexible(std::move(flex)), ee_frame(ee) {}
};

/// A robot's model on the native side, for batch kinematics (fbmm.Robot.frame_positions).
struct Kinematics {
  fbmm::Model model;
  fbmm::Data data;
  std::mutex mutex;  ///< its Data is a workspace: one call at a time
  explicit Kinematics(fbmm::Model m) : model(std::move(m)), data(model) {}
};

/// The output buffers of one run, and the Python arrays they point into (kept alive here).
struct PyRecorder {
  fbmm::Recorder rec;
  std::vector<nb::object> keep;

  fbmm::Out out_of(const F64& a, nb::handle owner) {
    keep.emplace_back(nb::borrow(owner));
    const auto width = a.ndim() == 1 ? 1 : static_cast<int>(a.size() / a.shape(0));
    if (static_cast<std::int64_t>(a.shape(0)) != rec.n_rows)
      throw std::invalid_argument("recorder array with " + std::to_string(a.shape(0)) + " rows, expected " +
                                  std::to_string(rec.n_rows));
    return fbmm::Out{a.data(), width};
  }
};

nb::tuple status_tuple(const fbmm::Status& s) { return nb::make_tuple(s.code, s.step, s.time, s.index, s.value); }

// Ctrl-C: Python runs its signal handlers only when asked, with the GIL. A native loop asks through this (between
// two steps, every Engine::kInterruptPoll of wall time); the handler's exception (KeyboardInterrupt, or whatever a
// user's handler raised) is kept in `raised`, for the binding to raise once the loop has stopped at that step.
std::function<bool()> interrupt_check(std::optional<nb::python_error>& raised) {
  return [&raised]() {
    nb::gil_scoped_acquire gil;
    if (PyErr_CheckSignals() == 0) return false;
    raised.emplace();  // takes the error indicator the handler set
    return true;
  };
}

/// The parameters of a linearisation as Python passes them: (element indices, attribute) pairs.
using ParamList = std::vector<std::pair<std::vector<int>, std::string>>;
std::vector<fbmm::StepParam> step_params(const ParamList& params) {
  std::vector<fbmm::StepParam> out;
  for (const auto& p : params) out.push_back(fbmm::StepParam{p.first, p.second});
  return out;
}

using ReadOnly = nb::ndarray<nb::numpy, const double, nb::c_contig>;

/// A State's vector `name`: a read-only view, and a write copied into the same memory (same size only).
void bind_vector(nb::class_<fbmm::State>& cls, const char* name, Vec fbmm::State::*member) {
  std::string field(name);
  cls.def_prop_rw(
      name,
      [member](nb::handle self) {
        fbmm::State& s = nb::cast<fbmm::State&>(self);
        const std::size_t shape[1] = {static_cast<std::size_t>((s.*member).size())};
        return ReadOnly((s.*member).data(), 1, shape, self);
      },
      [member, field](fbmm::State& s, const Vec& value) {
        if (value.size() != (s.*member).size())
          throw fbmm::StateError("state." + field + " = an array of " + std::to_string(value.size()) +
                                 " values; this state's has " + std::to_string((s.*member).size()) +
                                 " (its size is fixed when the state is made)");
        s.*member = value;
      });
}

/// A State's (n, 3) array `name`, as bind_vector.
void bind_points(nb::class_<fbmm::State>& cls, const char* name, fbmm::Points fbmm::State::*member) {
  std::string field(name);
  cls.def_prop_rw(
      name,
      [member](nb::handle self) {
        fbmm::State& s = nb::cast<fbmm::State&>(self);
        const std::size_t shape[2] = {static_cast<std::size_t>((s.*member).rows()), 3};
        return ReadOnly((s.*member).data(), 2, shape, self);
      },
      [member, field](fbmm::State& s, const fbmm::Points& value) {
        if (value.rows() != (s.*member).rows())
          throw fbmm::StateError("state." + field + " has shape (" + std::to_string(value.rows()) +
                                 ", 3); this state's has shape (" + std::to_string((s.*member).rows()) +
                                 ", 3) (its size is fixed when the state is made)");
        s.*member = value;
      });
}

// One State field bound by its kind (FBMM_STATE_FIELDS): scalars read and written as numbers, fixed-size arrays as
// read-only views written by copying (bind_vector, bind_points), kernel-sized vectors copied both ways, the noise
// generator as its words.
template <class Member>
void bind_field(nb::class_<fbmm::State>& cls, const char* name, Member member, fbmm::state_kind::Index) {
  cls.def_rw(name, member);
}
template <class Member>
void bind_field(nb::class_<fbmm::State>& cls, const char* name, Member member, fbmm::state_kind::Flag) {
  cls.def_rw(name, member);
}
void bind_field(nb::class_<fbmm::State>& cls, const char* name, Vec fbmm::State::*member, fbmm::state_kind::Vector) {
  bind_vector(cls, name, member);
}
void bind_field(nb::class_<fbmm::State>& cls, const char* name, fbmm::Points fbmm::State::*member,
                fbmm::state_kind::Points) {
  bind_points(cls, name, member);
}
void bind_field(nb::class_<fbmm::State>& cls, const char* name, Vec fbmm::State::*member, fbmm::state_kind::Dynamic) {
  cls.def_rw(name, member);
}
void bind_field(nb::class_<fbmm::State>& cls, const char* name, Vec3 fbmm::State::*member, fbmm::state_kind::Vector3) {
  cls.def_prop_rw(
      name,
      [member](nb::handle self) {
        fbmm::State& s = nb::cast<fbmm::State&>(self);
        const std::size_t shape[1] = {3};
        return ReadOnly((s.*member).data(), 1, shape, self);
      },
      [member](fbmm::State& s, const Vec3& value) { s.*member = value; });
}
void bind_field(nb::class_<fbmm::State>& cls, const char* name, fbmm::NoiseGenerator fbmm::State::*member,
                fbmm::state_kind::Generator) {
  cls.def_prop_rw(
      name,
      [member](const fbmm::State& s) {
        const auto w = (s.*member).words();
        return nb::make_tuple(w[0], w[1], w[2], w[3], (s.*member).has_spare(), (s.*member).spare());
      },
      [member](fbmm::State& s, const std::tuple<std::uint64_t, std::uint64_t, std::uint64_t, std::uint64_t, bool,
                                                double>& t) {
        (s.*member).set({std::get<0>(t), std::get<1>(t), std::get<2>(t), std::get<3>(t)}, std::get<4>(t),
                        std::get<5>(t));
      },
      "The noise generator: (s0, s1, s2, s3, has_spare, spare).");
}

}  // namespace

void fbmm_bind_trajectories(nb::module_& m) {
  using fbmm::Trajectory;
  nb::class_<Trajectory>(m, "Trajectory", "A native trajectory (the twin of an fbmm.trajectory.Trajectory).")
      .def_prop_ro("dim", &Trajectory::dim)
      .def(
          "eval",
          [](const Trajectory& tr, double t) {
            Vec p, v, a;
            tr.eval(t, p, v, a);
            return nb::make_tuple(p, v, a);
          },
          "t"_a, "(p, v, a) at t [s].");
  nb::class_<fbmm::Constant, Trajectory>(m, "Constant").def(nb::init<Vec>(), "p"_a);
  nb::class_<fbmm::MinimumJerk, Trajectory>(m, "MinimumJerk")
      .def(nb::init<Vec, Vec, double, double>(), "p0"_a, "p1"_a, "t0"_a, "t1"_a);
  nb::class_<fbmm::Line, Trajectory>(m, "Line")
      .def(nb::init<Vec, Vec, double, bool, double, double>(), "p0"_a, "velocity"_a, "t0"_a, "has_t1"_a, "t1"_a,
           "ramp"_a);
  nb::class_<fbmm::Circle, Trajectory>(m, "Circle")
      .def(nb::init<Vec, double, Vec, Vec, double, double, double, double>(), "centre"_a, "radius"_a, "u"_a, "v"_a,
           "omega"_a, "t0"_a, "phase"_a, "ramp"_a);
  nb::class_<fbmm::Piecewise, Trajectory>(m, "Piecewise")
      .def(nb::init<std::vector<double>, std::vector<std::shared_ptr<Trajectory>>>(), "starts"_a, "segments"_a);
  nb::class_<fbmm::Stack, Trajectory>(m, "Stack")
      .def(nb::init<std::vector<std::shared_ptr<Trajectory>>>(), "parts"_a);
  nb::class_<fbmm::Sum, Trajectory>(m, "Sum").def(nb::init<std::vector<std::shared_ptr<Trajectory>>>(), "parts"_a);
  nb::class_<fbmm::ForceProfile>(m, "ForceProfile", "A native force profile (the twin of fbmm.trajectory's).")
      .def_prop_ro("dim", &fbmm::ForceProfile::dim)
      .def(
          "eval",
          [](const fbmm::ForceProfile& fp, double t) {
            Vec f;
            fp.eval(t, f);
            return f;
          },
          "t"_a);
  nb::class_<fbmm::ConstantForce, fbmm::ForceProfile>(m, "ConstantForce").def(nb::init<Vec>(), "f"_a);
  nb::class_<fbmm::ForceRamp, fbmm::ForceProfile>(m, "ForceRamp")
      .def(nb::init<Vec, Vec, double, double>(), "f0"_a, "f1"_a, "t0"_a, "t1"_a);
}

namespace fbmm_bindings {
namespace {

std::vector<ElementBinding>& element_bindings() {
  static std::vector<ElementBinding> bindings;  // filled while the module loads, before NB_MODULE runs
  return bindings;
}

}  // namespace

bool register_element_binding(ElementBinding bind) {
  element_bindings().push_back(bind);
  return true;
}

void bind_registered_elements(nb::module_& m) {
  for (ElementBinding bind : element_bindings()) bind(m);
}

}  // namespace fbmm_bindings

void fbmm_bind_elements(nb::module_& m) {
  nb::class_<fbmm::ForceElement>(m, "ForceElement", "A native force element (the twin of an fbmm.ForceElement).")
      .def_prop_ro("name", &fbmm::ForceElement::name)
      .def_prop_ro("memory_size", &fbmm::ForceElement::memory_size)
      .def_prop_ro(
          "initial_memory",
          [](const fbmm::ForceElement& el) {
            Vec out = Vec::Zero(el.memory_size());
            el.initial_memory(out.data());
            return out;
          },
          "The element's memory in a fresh State (memory_size values).");
  nb::class_<PyForceElement, fbmm::ForceElement>(
      m, "PythonElement",
      "A force element written in Python, as the native kernels and the equilibrium solver take it: "
      "callback(t, q, v) -> generalised force (nv,), called with the GIL taken.")
      .def(nb::init<std::string, nb::callable>(), "name"_a, "callback"_a);
  fbmm_bindings::bind_registered_elements(m);  // the elements whose bindings live in their own files
  nb::class_<fbmm::LinearSuspension, fbmm::ForceElement>(m, "LinearSuspension")
      .def(nb::init<std::string, int, int, double, double, double>(), "name"_a, "iq"_a, "iv"_a, "k"_a, "c"_a,
           "rest"_a);
  nb::class_<fbmm::Tyre, fbmm::ForceElement>(m, "Tyre")
      .def(nb::init<std::string, int, double, double, double, double, bool, int>(), "name"_a, "frame_id"_a, "K1"_a,
           "K2"_a, "c"_a, "z0"_a, "unilateral"_a, "nv"_a);
}

PyObject* g_state_error = nullptr;     // fbmm.errors.StateError (set_error_types)
PyObject* g_concurrent_use = nullptr;  // fbmm.errors.ConcurrentUseError

/// The Python object of a member's exception (the Python exception it raised, or the C++ one translated).
nb::object exception_object(const std::exception_ptr& e) {
  try {
    std::rethrow_exception(e);
  } catch (nb::python_error& err) {
    return nb::borrow(err.value());
  } catch (const fbmm::StateError& err) {
    return nb::borrow(g_state_error != nullptr ? g_state_error : PyExc_ValueError)(err.what());
  } catch (const fbmm::ConcurrentUse& err) {
    return nb::borrow(g_concurrent_use != nullptr ? g_concurrent_use : PyExc_RuntimeError)(err.what());
  } catch (const std::exception& err) {
    return nb::borrow(PyExc_RuntimeError)(err.what());
  } catch (...) {
    return nb::borrow(PyExc_RuntimeError)("unknown C++ exception");
  }
}

/// A native vector environment and the Python objects it points into: the engines, the states, the trajectories,
/// the step's buffers (bound once: a step converts no argument) and the episode recorders.
struct PyVectorEnv {
  std::vector<nb::object> keep;      // engines, states, trajectories, buffers (declared first: destroyed last)
  std::vector<nb::object> recorders; // per env (None: not recorded)
  std::unique_ptr<fbmm::VectorEnv> env;
  const double* actions = nullptr;
  const std::uint8_t* reset = nullptr;
  const std::uint64_t* seeds = nullptr;
  double *observation = nullptr, *reward = nullptr, *costs = nullptr;
  std::uint8_t *terminated = nullptr, *truncated = nullptr;
};

using U8 = nb::ndarray<std::uint8_t, nb::c_contig, nb::device::cpu>;
using U64 = nb::ndarray<std::uint64_t, nb::c_contig, nb::device::cpu>;

template <class Array>
void check_buffer(const char* name, const Array& a, std::size_t rows, std::size_t cols) {
  const bool ok = cols == 0 ? (a.ndim() == 1 && a.shape(0) == rows)
                            : (a.ndim() == 2 && a.shape(0) == rows && a.shape(1) == cols);
  if (!ok)
    throw fbmm::StateError(std::string("vector environment buffer ") + name + ": expected shape (" +
                           std::to_string(rows) + (cols == 0 ? "," : ", " + std::to_string(cols)) + ")");
}

void fbmm_bind_vector_env(nb::module_& m) {
  nb::class_<PyVectorEnv>(m, "VectorEnv",
                          "Many environments stepped one control period at a time, observation, reward and episode end "
                          "computed natively (fbmm/native/include/fbmm/vector_env.hpp; fbmm.vector is its Python side).")
      .def(
          "__init__",
          [](PyVectorEnv* self, const nb::dict& task, const std::vector<nb::object>& engines,
             const std::vector<nb::object>& trajectories, const std::vector<nb::object>& states, const Vec& q0,
             const Vec& v0) {
            fbmm::EnvTask t;
            auto get = [&task](const char* key) {
              if (!task.contains(key)) throw std::invalid_argument(std::string("vector environment task: missing ") + key);
              return task[key];
            };
            t.ctrl_every = nb::cast<int>(get("ctrl_every"));
            t.dt = nb::cast<double>(get("dt"));
            t.horizon = nb::cast<std::int64_t>(get("horizon"));
            t.duration = nb::cast<double>(get("duration"));
            t.action_offset = nb::cast<int>(get("action_offset"));
            t.low = nb::cast<Vec>(get("low"));
            t.high = nb::cast<Vec>(get("high"));
            t.observation_offset = nb::cast<int>(get("observation_offset"));
            t.observation_size = nb::cast<int>(get("observation_size"));
            t.ee_frame = nb::cast<int>(get("ee_frame"));
            t.suspension_frames = nb::cast<std::vector<int>>(get("suspension_frames"));
            t.f_d = nb::cast<double>(get("f_d"));
            t.rows = nb::cast<std::vector<int>>(get("rows"));
            t.push = nb::cast<Vec>(get("push"));
            t.effort_residual = nb::cast<bool>(get("effort_residual"));
            t.has_avee = nb::cast<bool>(get("has_avee"));
            t.avee_direction = nb::cast<Vec3>(get("avee_direction"));
            t.period = nb::cast<double>(get("period"));
            t.scale_base = nb::cast<double>(get("scale_base"));
            t.scale_force = nb::cast<double>(get("scale_force"));
            t.scale_track = nb::cast<double>(get("scale_track"));
            t.scale_effort = nb::cast<double>(get("scale_effort"));
            t.divergence_cost_rate = nb::cast<double>(get("divergence_cost_rate"));
            std::vector<fbmm::Engine*> eng;
            std::vector<std::shared_ptr<fbmm::Trajectory>> trajs;
            std::vector<fbmm::State*> st;
            PyVectorEnv made;  // built here, moved into self once nothing can throw
            for (const auto& e : engines) {
              eng.push_back(&nb::cast<fbmm::Engine&>(e));
              made.keep.push_back(e);
            }
            for (const auto& tr : trajectories) trajs.push_back(nb::cast<std::shared_ptr<fbmm::Trajectory>>(tr));
            for (const auto& s : states) {
              st.push_back(&nb::cast<fbmm::State&>(s));
              made.keep.push_back(s);
            }
            if (std::set<fbmm::State*>(st.begin(), st.end()).size() != st.size())
              throw std::invalid_argument("a vector environment's states must be distinct");
            made.recorders.assign(st.size(), nb::none());
            made.env = std::make_unique<fbmm::VectorEnv>(std::move(t), std::move(eng), std::move(trajs),
                                                         std::move(st), q0, v0);
            new (self) PyVectorEnv(std::move(made));
          },
          "task"_a, "engines"_a, "trajectories"_a, "states"_a, "q0"_a, "v0"_a,
          "task: the EnvTask's numbers by name; engines: one per thread; trajectories: the task trajectory's native "
          "twin, one per thread; states: one per environment (native State objects).")
      .def(
          "bind",
          [](PyVectorEnv& self, nb::object actions, nb::object reset, nb::object seeds, nb::object observation,
             nb::object reward, nb::object terminated, nb::object truncated, nb::object costs) {
            // No conversion: a buffer of another dtype or layout would be a temporary copy, written and lost.
            const auto a = nb::cast<F64>(actions, false);
            const auto r = nb::cast<U8>(reset, false);
            const auto sd = nb::cast<U64>(seeds, false);
            const auto ob = nb::cast<F64>(observation, false);
            const auto rw = nb::cast<F64>(reward, false);
            const auto te = nb::cast<Bool>(terminated, false);
            const auto tr = nb::cast<Bool>(truncated, false);
            const auto co = nb::cast<F64>(costs, false);
            const auto n = static_cast<std::size_t>(self.env->num_envs());
            check_buffer("actions", a, n, static_cast<std::size_t>(self.env->action_size()));
            check_buffer("reset", r, n, 0);
            check_buffer("seeds", sd, n, 0);
            check_buffer("observation", ob, n, static_cast<std::size_t>(self.env->task().observation_size));
            check_buffer("reward", rw, n, 0);
            check_buffer("terminated", te, n, 0);
            check_buffer("truncated", tr, n, 0);
            check_buffer("costs", co, n, 4);
            self.actions = a.data();
            self.reset = r.data();
            self.seeds = sd.data();
            self.observation = ob.data();
            self.reward = rw.data();
            self.terminated = reinterpret_cast<std::uint8_t*>(te.data());
            self.truncated = reinterpret_cast<std::uint8_t*>(tr.data());
            self.costs = co.data();
            for (const nb::object& h : {actions, reset, seeds, observation, reward, terminated, truncated, costs})
              self.keep.push_back(h);
          },
          "actions"_a, "reset"_a, "seeds"_a, "observation"_a, "reward"_a, "terminated"_a, "truncated"_a, "costs"_a,
          "The step's buffers, (n, n_action) float64, (n,) uint8, (n,) uint64, (n, n_obs) float64, (n,) float64, "
          "(n,) bool, (n,) bool, (n, 4) float64 (C order, exactly these dtypes), read and written in place by every "
          "step.")
      .def(
          "set_recorder",
          [](PyVectorEnv& self, int i, nb::object recorder, std::int64_t filled) {
            if (i < 0 || i >= self.env->num_envs()) throw std::out_of_range("environment index " + std::to_string(i));
            fbmm::Recorder* rec = recorder.is_none() ? nullptr : &nb::cast<PyRecorder&>(recorder).rec;
            self.env->set_recorder(i, rec, filled);
            self.recorders[static_cast<std::size_t>(i)] = recorder;
          },
          "index"_a, "recorder"_a.none(), "filled"_a,
          "Record environment `index`'s every integration step into `recorder` (a Recorder bound for every step, "
          "from row `filled` on); None stops.")
      .def(
          "recorded", [](const PyVectorEnv& self, int i) { return self.env->recorded(i); }, "index"_a,
          "The rows of environment `index`'s recorder filled so far.")
      .def_prop_ro("num_envs", [](const PyVectorEnv& self) { return self.env->num_envs(); })
      .def_prop_ro("threads", [](const PyVectorEnv& self) { return self.env->threads(); })
      .def(
          "step",
          [](PyVectorEnv& self) -> nb::object {
            if (self.actions == nullptr) throw fbmm::StateError("vector environment: bind() its buffers first");
            const std::vector<fbmm::EnvOutcome>* out = nullptr;
            {
              nb::gil_scoped_release release;
              out = &self.env->step(self.actions, self.reset, self.seeds, self.observation, self.reward,
                                    self.terminated, self.truncated, self.costs);
            }
            bool all_ok = true;
            for (std::size_t i = 0; i < out->size(); ++i) {
              const fbmm::EnvOutcome& o = (*out)[i];
              if (o.error) {
                const std::string where = "environment " + std::to_string(i) + ": ";
                try {
                  std::rethrow_exception(o.error);
                } catch (const fbmm::StateError& e) {
                  throw fbmm::StateError(where + e.what());
                } catch (const fbmm::ConcurrentUse& e) {
                  throw fbmm::ConcurrentUse(where + e.what());
                }
              }
              all_ok = all_ok && o.status.code == fbmm::Status::kOk;
            }
            if (all_ok) return nb::none();
            nb::list statuses;
            for (const auto& o : *out)
              statuses.append(o.status.code == fbmm::Status::kOk ? nb::object(nb::none()) : nb::object(status_tuple(o.status)));
            return statuses;
          },
          "Step every environment (see fbmm::VectorEnv::step) with the GIL released: None, or per environment the "
          "status tuple of a period that diverged (None for the others).");
}

void fbmm_bind_engine(nb::module_& m) {
  // The engine's boundary errors are fbmm's own exception types: fbmm.core.extension (the loader) hands them over with
  // set_error_types once the module is loaded (the module itself imports nothing of fbmm's, so that it loads on its
  // own); until then they are ValueError and RuntimeError.
  m.def(
      "set_error_types",
      [](nb::handle state_error, nb::handle concurrent_use) {
        Py_XDECREF(g_state_error);
        Py_XDECREF(g_concurrent_use);
        g_state_error = state_error.inc_ref().ptr();  // held for the process's life, as the module is
        g_concurrent_use = concurrent_use.inc_ref().ptr();
      },
      "state_error"_a, "concurrent_use"_a,
      "The Python exception types raised for fbmm::StateError and fbmm::ConcurrentUse (fbmm.errors').");
  nb::register_exception_translator([](const std::exception_ptr& p, void*) {
    try {
      std::rethrow_exception(p);
    } catch (const fbmm::StateError& e) {
      PyErr_SetString(g_state_error != nullptr ? g_state_error : PyExc_ValueError, e.what());
    } catch (const fbmm::ConcurrentUse& e) {
      PyErr_SetString(g_concurrent_use != nullptr ? g_concurrent_use : PyExc_RuntimeError, e.what());
    }
  });
  fbmm_bind_trajectories(m);
  fbmm_bind_elements(m);
  m.def("det_log", &fbmm::det_log, "x"_a, "The noise generator's logarithm (the twin of fbmm.noise.det_log).");
  m.def(
      "noise_normals",
      [](std::uint64_t seed, int n) {
        fbmm::NoiseGenerator g(seed);
        std::vector<double> out(static_cast<std::size_t>(n));
        for (auto& x : out) x = g.normal();
        return out;
      },
      "seed"_a, "n"_a, "n standard normals from a generator seeded with seed (the twin of fbmm.noise).");

  nb::class_<fbmm::ControllerKernel>(m, "ControllerKernel",
                                     "The controller interface the engine defines (native kernels implement it).")
      .def(
          "info_channels",
          [](const fbmm::ControllerKernel& k) {
            std::vector<std::pair<std::string, int>> out;
            for (const auto& c : k.info_channels()) out.emplace_back(c.name, c.size);
            return out;
          },
          "The logged signals (name, size) in State.ctrl_info order.");

  m.def(
      "python_kernel", [](nb::callable cb) -> std::shared_ptr<fbmm::ControllerKernel> {
        return std::make_shared<PyController>(std::move(cb));
      },
      "callback"_a, "A controller kernel that calls back into Python (a Python part of a native Composite).");

  nb::class_<EquilibriumSolver>(m, "EquilibriumSolver",
                                 "Newton's method on the flexible coordinates (the twin of Robot.static_equilibrium).")
      .def(
          "__init__",
          [](EquilibriumSolver* self, const std::string& model_text,
             std::vector<std::shared_ptr<fbmm::ForceElement>> elements, std::vector<int> flexible, int ee_frame) {
            new (self) EquilibriumSolver(fbmm::load_model(model_text), std::move(elements), std::move(flexible),
                                         ee_frame);
          },
          "model_text"_a, "elements"_a, "flexible"_a, "ee_frame"_a)
      .def(
          "solve_many",
          [](EquilibriumSolver& e, const fbmm::RowMat& qs, nb::object forces) {
            const bool loaded = !forces.is_none();
            const fbmm::Points f = loaded ? nb::cast<fbmm::Points>(forces) : fbmm::Points();
            if (qs.cols() != e.model.nq)
              throw fbmm::StateError("qs has " + std::to_string(qs.cols()) + " columns; valid: nq = " +
                                     std::to_string(e.model.nq) + " (one configuration per row)");
            if (loaded && f.rows() != qs.rows())
              throw fbmm::StateError("ee_forces has " + std::to_string(f.rows()) + " rows for " +
                                     std::to_string(qs.rows()) + " configurations; valid: one (3,) force per row of qs");
            for (Eigen::Index i = 0; i < qs.size(); ++i)
              if (!std::isfinite(qs.data()[i])) throw fbmm::StateError("qs is not finite");
            for (Eigen::Index i = 0; i < f.size(); ++i)
              if (!std::isfinite(f.data()[i])) throw fbmm::StateError("ee_forces is not finite");
            fbmm::RowMat out(qs.rows(), qs.cols());
            {
              nb::gil_scoped_release release;
              std::lock_guard<std::mutex> lock(e.mutex);
              fbmm::Mat jacobian;  // handed from row to row with the root: nearby rows, nearby roots
              Vec previous;
              for (Eigen::Index i = 0; i < qs.rows(); ++i) {
                const Vec q = qs.row(i).transpose();
                const Vec3 fi = loaded ? Vec3(f.row(i).transpose()) : Vec3::Zero();
                previous = fbmm::static_equilibrium(e.model, e.data, e.elements, q, e.flexible,
                                                    loaded ? &fi : nullptr, e.ee_frame, &jacobian,
                                                    i > 0 ? &previous : nullptr);
                out.row(i) = previous.transpose();
              }
            }
            return out;
          },
          "qs"_a, "forces"_a.none(),
          "The equilibrium near each row of qs (the other coordinates held), under the world force on the EE of "
          "the same row of forces (None: no load). Raises RuntimeError when one does not converge.");

  nb::class_<Kinematics>(m, "Kinematics", "A model for batch forward kinematics (fbmm.Robot.frame_positions).")
      .def(
          "__init__",
          [](Kinematics* self, const std::string& model_text) {
            new (self) Kinematics(fbmm::load_model(model_text));
          },
          "model_text"_a)
      .def(
          "frame_translations",
          [](Kinematics& k, const std::vector<int>& frames, const fbmm::RowMat& qs) {
            if (qs.cols() != k.model.nq)
              throw fbmm::StateError("qs has " + std::to_string(qs.cols()) + " columns; valid: nq = " +
                                     std::to_string(k.model.nq) + " (one configuration per row)");
            for (const int f : frames)
              if (f < 0 || f >= static_cast<int>(k.model.nframes))
                throw fbmm::StateError("frame index " + std::to_string(f) + " is not a frame of the model; valid: 0 to " +
                                       std::to_string(k.model.nframes - 1));
            nb::gil_scoped_release release;
            std::lock_guard<std::mutex> lock(k.mutex);
            return fbmm::RowMat(fbmm::frame_translations(k.model, k.data, frames, qs));
          },
          "frames"_a, "qs"_a,
          "World positions of the frames at every row of qs: shape (rows, 3 * len(frames)), frame by frame.");

  // The fixed-size arrays of a State are read as read-only views of its own memory (no copy; the view keeps the
  // State alive and follows it as it is stepped) and written by copying into that memory: their size is fixed
  // when the State is made, so a write of another size is a StateError and the memory never moves. ctrl and
  // ctrl_info (sized by a native kernel at its reset) are copied both ways.
  nb::class_<fbmm::State> state_class(m, "State", "The numbers of a run state (the core of fbmm.State).");
  state_class.def(nb::init<>()).def("copy", [](const fbmm::State& s) { return fbmm::State(s); }, "An independent copy.");
#define FBMM_BIND_STATE_FIELD(kind, name) bind_field(state_class, #name, &fbmm::State::name, fbmm::state_kind::kind{});
  FBMM_STATE_FIELDS(FBMM_BIND_STATE_FIELD)
#undef FBMM_BIND_STATE_FIELD
  m.def(
      "state_fields",
      []() {
        std::vector<std::pair<std::string, std::string>> out;
#define FBMM_STATE_FIELD_NAME(kind, name) out.emplace_back(#name, #kind);
        FBMM_STATE_FIELDS(FBMM_STATE_FIELD_NAME)
#undef FBMM_STATE_FIELD_NAME
        return out;
      },
      "The State's fields as the C++ declares them (FBMM_STATE_FIELDS): (name, kind) in order.");

  m.def(
      "rollout",
      [](const std::vector<nb::tuple>& members, std::int64_t n, int threads) {
        // members: (engine, state, recorder or None, final_record, record_hook or None, owner)
        std::vector<fbmm::RolloutTask> tasks(members.size());
        for (std::size_t i = 0; i < members.size(); ++i) {
          const nb::tuple& t = members[i];
          if (t.size() != 6) throw std::invalid_argument("rollout: a member is (engine, state, recorder, ...)");
          fbmm::RolloutTask& task = tasks[i];
          task.engine = &nb::cast<fbmm::Engine&>(t[0]);
          task.state = &nb::cast<fbmm::State&>(t[1]);
          task.recorder = t[2].is_none() ? nullptr : &nb::cast<PyRecorder&>(t[2]).rec;
          task.final_record = nb::cast<bool>(t[3]);
          if (!t[4].is_none()) {
            nb::object hook = nb::borrow(t[4]);
            task.record = [hook](std::int64_t row) {
              nb::gil_scoped_acquire gil;
              hook(row);
            };
          }
          task.owner = t[5].ptr();
        }
        std::optional<nb::python_error> raised;
        const std::function<bool()> interrupted = interrupt_check(raised);
        std::vector<fbmm::RolloutOutcome> out;
        {
          nb::gil_scoped_release release;
          out = fbmm::rollout(tasks, n, threads, interrupted);
        }
        for (auto& task : tasks) task.record = nullptr;  // drop the hooks' references with the GIL held
        if (raised) throw std::move(*raised);
        nb::list result;
        for (const auto& o : out) {
          if (o.error) result.append(nb::make_tuple(nb::none(), exception_object(o.error)));
          else if (!o.ran) result.append(nb::make_tuple(nb::none(), nb::none()));
          else result.append(nb::make_tuple(status_tuple(o.status), nb::none()));
        }
        return result;
      },
      "members"_a, "n"_a, "threads"_a,
      "Advance every member (engine, state, recorder or None, final_record, record_hook or None, owner) by n steps "
      "on `threads` threads (see fbmm::rollout); per member (status tuple or None, exception or None).");

  nb::class_<PyRecorder>(m, "Recorder", "Output buffers of one run (numpy arrays written in place).")
      .def(
          "__init__",
          [](PyRecorder* self, std::int64_t n_steps, std::int64_t every, std::int64_t n_rows, int n_elements,
             int n_contacts, int n_actuators) {
            new (self) PyRecorder();
            self->rec.n_steps = n_steps;
            self->rec.every = every;
            self->rec.n_rows = n_rows;
            self->rec.elements.resize(static_cast<std::size_t>(n_elements));
            self->rec.contacts.resize(static_cast<std::size_t>(n_contacts));
            self->rec.contact_in.assign(static_cast<std::size_t>(n_contacts), nullptr);
            self->rec.actuators.resize(static_cast<std::size_t>(n_actuators));
          },
          "n_steps"_a, "every"_a, "n_rows"_a, "n_elements"_a, "n_contacts"_a, "n_actuators"_a)
      .def(
          "bind",
          [](PyRecorder& r, const std::string& name, F64 a, nb::handle owner) {
            fbmm::Out o = r.out_of(a, owner);
            fbmm::Recorder& rec = r.rec;
            if (name == "t") rec.t = o;
            else if (name == "q") rec.q = o;
            else if (name == "v") rec.v = o;
            else if (name == "a") rec.a = o;
            else if (name == "tau") rec.tau = o;
            else if (name == "ee_position") rec.ee_position = o;
            else if (name == "ee_velocity") rec.ee_velocity = o;
            else if (name == "ee_force_sensor") rec.ee_force_sensor = o;
            else throw std::invalid_argument("unknown channel " + name);
          },
          "name"_a, "array"_a, "owner"_a)
      .def(
          "bind_element",
          [](PyRecorder& r, int index, F64 a, nb::handle owner) {
            r.rec.elements.at(static_cast<std::size_t>(index)).push_back(r.out_of(a, owner));
          },
          "index"_a, "array"_a, "owner"_a, "Append a channel of native passive element `index` (its channel order).")
      .def(
          "bind_contact",
          [](PyRecorder& r, int index, F64 a, nb::handle owner) {
            r.rec.contacts.at(static_cast<std::size_t>(index)).push_back(r.out_of(a, owner));
          },
          "index"_a, "array"_a, "owner"_a)
      .def(
          "bind_contact_in",
          [](PyRecorder& r, int index, Bool a, nb::handle owner) {
            r.keep.emplace_back(nb::borrow(owner));
            r.rec.contact_in.at(static_cast<std::size_t>(index)) = reinterpret_cast<std::uint8_t*>(a.data());
          },
          "index"_a, "array"_a, "owner"_a)
      .def(
          "bind_info",
          [](PyRecorder& r, F64 a, nb::handle owner) { r.rec.info.push_back(r.out_of(a, owner)); }, "array"_a,
          "owner"_a, "Append the next info channel of the native controller (its info_channels order).")
      .def(
          "bind_actuator",
          [](PyRecorder& r, int index, F64 a, nb::handle owner) {
            r.rec.actuators.at(static_cast<std::size_t>(index)) = r.out_of(a, owner);
          },
          "index"_a, "array"_a, "owner"_a)
      .def_prop_ro("filled", [](const PyRecorder& r) { return r.rec.filled; });

  nb::class_<fbmm::Engine>(m, "Engine", "The native closed-loop step (see fbmm/native/include/fbmm/engine.hpp).")
      .def(
          "__init__",
          [](fbmm::Engine* self, const std::string& model_text, double dt, int ctrl_every) {
            new (self) fbmm::Engine(fbmm::load_model(model_text), dt, ctrl_every);
          },
          "model_text"_a, "dt"_a, "ctrl_every"_a)
      .def(
          "model_summary",
          [](const fbmm::Engine& e) { return fbmm_summary_dict(fbmm::summarize(e.model())); },
          "The engine's own model, summarised as _engine.model_summary(text) does.")
      .def("add_element", &fbmm::Engine::add_element, "element"_a, "A native passive element (engine order).")
      .def(
          "add_python_element",
          [](fbmm::Engine& e, const std::string& name, nb::callable cb, const Vec& memory0) {
            e.add_element(std::make_shared<PyForceElement>(name, std::move(cb), memory0));
          },
          "name"_a, "callback"_a, "memory0"_a = Vec(),
          "A Python force element: callback(t, q, v) -> generalised force (nv,); with memory (memory0, its initial "
          "value, not empty) callback(t, q, v, memory) -> (generalised force (nv,), next memory).")
      .def(
          "add_contact",
          [](fbmm::Engine& e, const std::string& name, int frame_id, const Vec3& point, const Vec3& normal,
             const Eigen::Matrix<double, 2, 3>& tangents, double stiffness, double damping, double mu,
             double slip_velocity) {
            e.add_contact(std::make_shared<fbmm::PlaneContact>(name, frame_id, point, normal, tangents, stiffness,
                                                               damping, mu, slip_velocity, e.model().nv));
            return e.n_contacts() - 1;
          },
          "name"_a, "frame_id"_a, "point"_a, "normal"_a, "tangents"_a, "stiffness"_a, "damping"_a, "mu"_a,
          "slip_velocity"_a)
      .def(
          "add_joint_actuator",
          [](fbmm::Engine& e, const std::string& name, std::vector<int> iv) {
            e.add_actuator(std::make_shared<fbmm::JointActuator>(name, std::move(iv)), false);
          },
          "name"_a, "iv"_a)
      .def(
          "add_point_actuator",
          [](fbmm::Engine& e, const std::string& name, std::vector<int> frame_ids, const Vec3& direction, int gate,
             bool sensed) {
            const fbmm::PlaneContact* g = gate >= 0 ? e.contacts().at(static_cast<std::size_t>(gate)) : nullptr;
            e.add_actuator(
                std::make_shared<fbmm::PointActuator>(name, std::move(frame_ids), direction, g, e.model().nv),
                sensed);
          },
          "name"_a, "frame_ids"_a, "direction"_a, "gate"_a, "sensed"_a,
          "A point actuator; sensed: it acts at the EE force sensor's frame and the sensor reads its force.")
      .def(
          "set_sensors",
          [](fbmm::Engine& e, std::vector<int> frames, double alpha, double q, double v, double force, double accel) {
            e.set_sensors(std::move(frames), alpha, fbmm::NoiseLevels{q, v, force, accel});
          },
          "frames"_a, "alpha"_a, "noise_q"_a, "noise_v"_a, "noise_force"_a, "noise_accel"_a)
      .def("set_ee", &fbmm::Engine::set_ee, "frame"_a, "surfaces"_a)
      .def("set_mask", &fbmm::Engine::set_mask, "mask"_a)
      .def(
          "set_limits",
          [](fbmm::Engine& e, double max_penetration, double max_kinetic_energy, double max_speed) {
            e.set_limits(fbmm::Limits{max_penetration, max_kinetic_energy, max_speed});
          },
          "max_penetration"_a, "max_kinetic_energy"_a, "max_speed"_a)
      .def(
          "set_python_controller",
          [](fbmm::Engine& e, nb::callable cb) { e.set_controller(std::make_shared<PyController>(std::move(cb))); },
          "callback"_a)
      .def("set_controller", &fbmm::Engine::set_controller, "kernel"_a, "A native controller kernel.")
      .def("new_state", &fbmm::Engine::new_state, "q"_a, "v"_a, "seed"_a)
      .def(
          "passive_forces",
          [](fbmm::Engine& e, const Vec& q, const Vec& v, double t) {
            Vec tau;
            std::vector<std::vector<double>> values;
            {
              nb::gil_scoped_release release;  // Python elements take the GIL back
              tau = e.passive_forces(q, v, t);
            }
            for (const auto& el : e.elements()) {
              int n = 0;
              for (const auto& c : el->channels()) n += c.size;
              const double* vals = el->values();
              values.emplace_back(vals, vals + n);
            }
            return std::make_pair(tau, values);
          },
          "q"_a, "v"_a, "t"_a,
          "The passive elements' and contacts' generalised force at (q, v, t) and each element's values (tests).")
      .def("without_derivatives", &fbmm::Engine::without_derivatives,
           "The elements and actuators linearise cannot differentiate (empty: it can).")
      .def(
          "linearise",
          [](fbmm::Engine& e, const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd, double t,
             bool has_prev, const ParamList& params) {
            const std::vector<fbmm::StepParam> ps = step_params(params);
            fbmm::StepDerivatives d;
            {
              nb::gil_scoped_release release;
              d = e.linearise(q, v, tau_cmd, active_cmd, t, has_prev, ps);
            }
            nb::dict out;
            out["q_next"] = d.q_next;
            out["v_next"] = d.v_next;
            out["A"] = d.A;
            out["B"] = d.B;
            out["P"] = d.P;
            out["latency_z"] = d.latency_z;
            out["latency_u"] = d.latency_u;
            out["latency_p"] = d.latency_p;
            out["latency"] = d.latency;
            out["friction"] = d.friction;
            return out;
          },
          "q"_a, "v"_a, "tau_cmd"_a, "active_cmd"_a, "t"_a, "has_prev"_a, "params"_a,
          "The derivatives of one step (fbmm/native/include/fbmm/linearise.hpp): a dict of q_next, v_next, A, B, P, "
          "latency_z, latency_u, latency_p, latency, friction; params: (element indices, attribute) pairs.")
      .def(
          "linearise_node",
          [](fbmm::Engine& e, const Vec& q, const Vec& v, const Vec& tau_cmd, const Vec& active_cmd, double t,
             int n_steps) {
            fbmm::NodeDerivatives d;
            {
              nb::gil_scoped_release release;
              d = e.linearise_node(q, v, tau_cmd, active_cmd, t, n_steps);
            }
            return nb::make_tuple(d.q_next, d.v_next, d.Fx, d.Fu, d.friction);
          },
          "q"_a, "v"_a, "tau_cmd"_a, "active_cmd"_a, "t"_a, "n_steps"_a,
          "n_steps steps with the command held and the chained derivatives of (dq, v): (q_next, v_next, Fx, Fu "
          "(2 nv, nv + n_active), friction).")
      .def(
          "channel_pass",
          [](fbmm::Engine& e, const Vec& q0, const Vec& v0, std::int64_t k0, const fbmm::RowMat& tau,
             const fbmm::RowMat& active, const fbmm::Mat& s0,
             const ParamList& params) {
            const std::vector<fbmm::StepParam> ps = step_params(params);
            std::optional<nb::python_error> raised;
            const std::function<bool()> interrupted = interrupt_check(raised);
            fbmm::ChannelPass out;
            fbmm::Status st;
            {
              nb::gil_scoped_release release;
              st = e.channel_pass(q0, v0, k0, tau, active, s0, ps, interrupted, out);
            }
            if (raised) throw std::move(*raised);
            nb::dict d;
            d["status"] = st.code == fbmm::Status::kOk ? nb::object(nb::none()) : nb::object(status_tuple(st));
            d["rows"] = out.rows;
            d["q"] = std::move(out.q);
            d["v"] = std::move(out.v);
            d["accel"] = std::move(out.accel);
            d["force"] = std::move(out.force);
            d["d_q"] = std::move(out.d_q);
            d["d_accel"] = std::move(out.d_accel);
            d["d_force"] = std::move(out.d_force);
            return d;
          },
          "q0"_a, "v0"_a, "k0"_a, "tau"_a, "active"_a, "s0"_a, "params"_a,
          "The sensor channels of the commands replayed open loop, and with s0 (nz, n_th) not empty their "
          "sensitivities (Engine::channel_pass): a dict of status (None, or advance's status tuple), rows, q, v, "
          "accel, force, d_q, d_accel, d_force (row-major; a derivative row is (rows, n_th) flattened).")
      .def_prop_ro("n_active", &fbmm::Engine::n_actuator_values)
      .def_prop_ro("n_memory", &fbmm::Engine::n_memory, "The size of State.element_memory.")
      .def(
          "step",
          [](fbmm::Engine& e, fbmm::State& state, std::int64_t n, nb::handle owner) {
            // The fast path of Simulator.step: no recorder, no Python hooks but the interrupt check.
            fbmm::Hooks hooks;
            std::optional<nb::python_error> raised;
            hooks.interrupted = interrupt_check(raised);
            fbmm::Status st;
            {
              nb::gil_scoped_release release;
              st = e.advance(state, n, nullptr, false, hooks, owner.ptr());
            }
            if (raised) throw std::move(*raised);
            if (st.code == fbmm::Status::kOk) return nb::object(nb::none());
            return nb::object(status_tuple(st));
          },
          "state"_a, "n"_a, "owner"_a,
          "Process n steps of state with no recorder and no hooks: None, or the status tuple of advance when the "
          "steps stopped early (a divergence).")
      .def(
          "advance",
          [](fbmm::Engine& e, fbmm::State& state, std::int64_t n, PyRecorder* rec, bool final_record,
             nb::object progress, nb::object observer, nb::object record_hook, nb::handle owner) {
            fbmm::Hooks hooks;
            if (!progress.is_none()) {
              hooks.progress = [progress](double f) {
                nb::gil_scoped_acquire gil;
                progress(f);
              };
            }
            if (!observer.is_none()) {
              hooks.observer = [observer](double t, const Vec& q) {
                nb::gil_scoped_acquire gil;
                observer(t, q);
              };
            }
            if (!record_hook.is_none()) {
              hooks.record = [record_hook](std::int64_t row) {
                nb::gil_scoped_acquire gil;
                record_hook(row);
              };
            }
            std::optional<nb::python_error> raised;  // Ctrl-C (interrupt_check)
            hooks.interrupted = interrupt_check(raised);
            fbmm::Status st;
            {
              nb::gil_scoped_release release;
              st = e.advance(state, n, rec != nullptr ? &rec->rec : nullptr, final_record, hooks,
                             owner.is_none() ? nullptr : owner.ptr());
            }
            if (raised) throw std::move(*raised);
            return status_tuple(st);
          },
          "state"_a, "n"_a, "recorder"_a.none(), "final_record"_a, "progress"_a.none(), "observer"_a.none(),
          "record_hook"_a.none(), "owner"_a.none(),
          "Process n steps of state (see Engine::advance); returns (code, step, time, index, value). owner: the "
          "Python object a Python controller's callback receives first (the fbmm.State).");
  fbmm_bind_vector_env(m);
}
