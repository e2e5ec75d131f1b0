// controllers._kernels: the native controller kernels, built from the Python controller classes.
#include <memory>
#include <string>
#include <vector>

#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include "controllers/kernels.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using controllers::Mat;
using controllers::Vec;

namespace {

template <typename T>
T get(const nb::dict& d, const char* key) {
  if (!d.contains(key)) throw std::invalid_argument(std::string("missing key ") + key);
  return nb::cast<T>(d[key]);
}

controllers::RobotSpec robot_spec(const nb::dict& d) {
  controllers::RobotSpec r;
  r.nq = get<int>(d, "nq");
  r.nv = get<int>(d, "nv");
  r.free_flyer = get<bool>(d, "free_flyer");
  r.flexible = get<std::vector<int>>(d, "flexible");
  r.base = get<std::vector<int>>(d, "base");
  r.arm = get<std::vector<int>>(d, "arm");
  r.arm_iq = get<std::vector<int>>(d, "arm_iq");
  r.flex_iq = get<std::vector<int>>(d, "flex_iq");
  r.base_iq = get<std::vector<int>>(d, "base_iq");
  r.ee_frame = get<int>(d, "ee_frame");
  r.suspension_frames = get<std::vector<int>>(d, "suspension_frames");
  r.passive = get<std::vector<std::shared_ptr<fbmm::ForceElement>>>(d, "passive");
  return r;
}

controllers::TaskOptions task_options(const nb::dict& d) {
  controllers::TaskOptions o;
  o.rows = get<std::vector<int>>(d, "rows");
  o.trajectory = get<std::shared_ptr<fbmm::Trajectory>>(d, "trajectory");
  o.force = get<std::shared_ptr<fbmm::ForceProfile>>(d, "force");
  if (!d["base_path"].is_none()) o.base_path = get<std::shared_ptr<fbmm::Trajectory>>(d, "base_path");
  o.base_kp = get<double>(d, "base_kp");
  o.base_kd = get<double>(d, "base_kd");
  o.posture_kp = get<double>(d, "posture_kp");
  o.posture_kd = get<double>(d, "posture_kd");
  o.singular_threshold = get<double>(d, "singular_threshold");
  o.max_damping = get<double>(d, "max_damping");
  o.force_feedforward = get<bool>(d, "force_feedforward");
  o.flexible_dynamics = get<bool>(d, "flexible_dynamics");
  o.slow_feedback = get<bool>(d, "slow_feedback");
  o.equilibrium_period = get<double>(d, "equilibrium_period");
  o.measured_rows = get<std::vector<int>>(d, "measured_rows");
  if (!d["arm_damping"].is_none()) {  // controllers.kernels._arm_damping_options
    const auto a = nb::cast<nb::dict>(d["arm_damping"]);
    o.arm_damping = true;
    o.damping.zeta = get<Vec>(a, "zeta");
    o.damping.actuated = get<std::vector<int>>(a, "actuated");
    o.damping.reaction_threshold = get<double>(a, "reaction_threshold");
    o.damping.max_damping = get<double>(a, "max_damping");
    o.damping.washout_omega = get<double>(a, "washout_omega");
    o.damping.highpass = get<double>(a, "highpass");
    o.damping.refresh_period = get<double>(a, "refresh_period");
  }
  if (!d["endpoint"].is_none()) {
    const auto e = nb::cast<nb::dict>(d["endpoint"]);
    o.endpoint_correction = true;
    o.endpoint.omega = get<double>(e, "omega");
    o.endpoint.gain = get<double>(e, "gain");
    o.endpoint.ramp = get<double>(e, "ramp");
    o.endpoint.contact_only = get<bool>(e, "contact_only");
  }
  return o;
}

}  // namespace

NB_MODULE(_kernels, m) {
  m.doc() = "Native kernels of fbmm's built-in controllers (C++17 on Pinocchio). Built by the Python classes.";
  nb::module_::import_("fbmm._engine");  // the engine's interface types (ControllerKernel, Trajectory, ...)

  nb::class_<controllers::Part>(m, "Part", "A native controller part (SMIC, impedance, AVEE, AVCB).")
      .def(
          "info_layout",
          [](const controllers::Part& p) {
            std::vector<std::tuple<std::string, int, bool>> out;
            for (const auto& c : p.info_layout()) out.emplace_back(c.name, c.size, c.scalar);
            return out;
          },
          "The signals the part logs, in order: (name, size, scalar); the names recorded as info.<name>.");

  m.def(
      "smic",
      [](const nb::dict& robot, const nb::dict& options, const nb::dict& g) -> std::shared_ptr<controllers::Part> {
        controllers::TaskSpace::SMICGains gains;
        gains.F1 = get<Mat>(g, "F1");
        gains.F2 = get<Mat>(g, "F2");
        gains.F2_inv = get<Mat>(g, "F2_inv");
        gains.A = get<Mat>(g, "A");
        gains.K1 = get<Mat>(g, "K1");
        gains.K2 = get<Mat>(g, "K2");
        gains.K3 = get<Mat>(g, "K3");
        gains.k = get<Vec>(g, "k");
        gains.alpha = get<Vec>(g, "alpha");
        gains.beta = get<Vec>(g, "beta");
        gains.phi = get<Vec>(g, "phi");
        gains.has_z0 = !g["z0"].is_none();
        if (gains.has_z0) gains.z0 = get<Vec>(g, "z0");
        return std::make_shared<controllers::TaskSpace>(robot_spec(robot), task_options(options), std::move(gains));
      },
      "robot"_a, "options"_a, "gains"_a);
  m.def(
      "impedance",
      [](const nb::dict& robot, const nb::dict& options, const nb::dict& g) -> std::shared_ptr<controllers::Part> {
        controllers::TaskSpace::ImpedanceGains gains{get<Mat>(g, "M_m"), get<Mat>(g, "B_m"), get<Mat>(g, "K_m"),
                                                     get<Mat>(g, "K_f")};
        return std::make_shared<controllers::TaskSpace>(robot_spec(robot), task_options(options), std::move(gains));
      },
      "robot"_a, "options"_a, "gains"_a);
  m.def(
      "avee",
      [](const nb::dict& robot, const fbmm::Vec3& normal, std::shared_ptr<fbmm::Trajectory> trajectory,
         std::vector<int> rows, double K_I, double K_D, double K_P,
         int offset) -> std::shared_ptr<controllers::Part> {
        return std::make_shared<controllers::AVEE>(robot_spec(robot), normal, std::move(trajectory), std::move(rows),
                                                   K_I, K_D, K_P, offset);
      },
      "robot"_a, "normal"_a, "trajectory"_a, "rows"_a, "K_I"_a, "K_D"_a, "K_P"_a, "offset"_a);
  m.def(
      "agent",
      [](const nb::dict& robot, int mode, int offset, int n_points, const fbmm::Vec3& normal,
         std::shared_ptr<fbmm::Trajectory> trajectory, std::vector<int> rows) -> std::shared_ptr<controllers::Part> {
        return std::make_shared<controllers::Agent>(robot_spec(robot), mode, offset, n_points, normal,
                                                    std::move(trajectory), std::move(rows));
      },
      "robot"_a, "mode"_a, "offset"_a, "n_points"_a, "normal"_a, "trajectory"_a.none(), "rows"_a,
      "sims.gym_control.AgentPart's kernel: mode 0 force, 1 residual, 2 gains; offset: the AVEE actuator's command "
      "(-1: none); n_points: the accelerometer points.");
  m.def(
      "avcb",
      [](const nb::dict& robot, double K_I, double K_D, double K_P, int offset,
         nb::object reference_q) -> std::shared_ptr<controllers::Part> {
        const bool has_ref = !reference_q.is_none();
        return std::make_shared<controllers::AVCB>(robot_spec(robot), K_I, K_D, K_P, offset, has_ref,
                                                   has_ref ? nb::cast<Vec>(reference_q) : Vec());
      },
      "robot"_a, "K_I"_a, "K_D"_a, "K_P"_a, "offset"_a, "reference_q"_a.none());

  nb::class_<controllers::Composite, fbmm::ControllerKernel>(m, "Composite",
                                                             "The native composition of controller parts.")
      .def(nb::init<std::vector<std::shared_ptr<controllers::Part>>, std::vector<std::string>, int, int,
                    std::shared_ptr<fbmm::ControllerKernel>>(),
           "parts"_a, "info_names"_a, "nv"_a, "n_active"_a, "python_part"_a.none())
      .def(
          "slots",
          [](const controllers::Composite& c) {
            std::vector<std::tuple<int, std::string, int, int, bool>> out;
            for (const auto& s : c.slots()) out.emplace_back(s.part, s.name, s.size, s.offset, s.dynamic);
            return out;
          },
          "The run-state layout in State.ctrl: (part, name, size, offset, dynamic).")
      .def_prop_ro("state_size", &controllers::Composite::state_size);
}
