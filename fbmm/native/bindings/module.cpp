// fbmm._engine: the native engine's Python module. Import it through fbmm.core.extension, which imports pinocchio
// first and checks that the runtime pin is the release this module was compiled against.
#include <string>
#include <utility>
#include <vector>

#include <boost/version.hpp>
#include <Eigen/Core>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>
#include <pinocchio/config.hpp>

#include "fbmm/model.hpp"

namespace nb = nanobind;

namespace {

#define FBMM_STR2(x) #x
#define FBMM_STR(x) FBMM_STR2(x)

nb::dict build_info() {
  nb::dict info;
  info["pinocchio_version"] = std::string(PINOCCHIO_VERSION);
  info["eigen_version"] = std::string(FBMM_STR(EIGEN_WORLD_VERSION) "." FBMM_STR(EIGEN_MAJOR_VERSION) "." FBMM_STR(
      EIGEN_MINOR_VERSION));
  info["boost_version"] = std::to_string(BOOST_VERSION / 100000) + "." + std::to_string(BOOST_VERSION / 100 % 1000) +
                          "." + std::to_string(BOOST_VERSION % 100);
  info["nanobind_version"] =
      std::string(FBMM_STR(NB_VERSION_MAJOR) "." FBMM_STR(NB_VERSION_MINOR) "." FBMM_STR(NB_VERSION_PATCH));
  info["compiler_id"] = std::string(FBMM_CXX_COMPILER_ID);
  info["compiler_version"] = std::string(FBMM_CXX_COMPILER_VERSION);
  info["build_type"] = std::string(FBMM_BUILD_TYPE);
  info["cxx_flags"] = std::string(FBMM_CXX_FLAGS);
  info["cxx_standard"] = static_cast<long>(__cplusplus);
  return info;
}

// A float64 array that owns a copy of `values`, with the given shape.
nb::ndarray<nb::numpy, double> to_array(std::vector<double> values, std::vector<size_t> shape) {
  auto* data = new std::vector<double>(std::move(values));
  nb::capsule owner(data, [](void* p) noexcept { delete static_cast<std::vector<double>*>(p); });
  return nb::ndarray<nb::numpy, double>(data->data(), shape.size(), shape.data(), owner);
}

}  // namespace

// A model summary as the Python dict both `model_summary(text)` and `Engine.model_summary()` return
// (declared in engine_bindings.cpp).
nb::dict fbmm_summary_dict(const fbmm::ModelSummary& s) {
  nb::dict out;
  out["name"] = s.name;
  out["nq"] = s.nq;
  out["nv"] = s.nv;
  out["njoints"] = s.njoints;
  out["nframes"] = s.nframes;
  out["joint_names"] = s.joint_names;
  out["frame_names"] = s.frame_names;
  out["body_masses"] = to_array(s.body_masses, {s.body_masses.size()});
  out["frame_placements"] = to_array(s.frame_placements, {static_cast<size_t>(s.nframes), 4, 4});
  return out;
}

namespace {

nb::dict model_summary(const std::string& text) { return fbmm_summary_dict(fbmm::summarize(fbmm::load_model(text))); }

}  // namespace

void fbmm_bind_engine(nb::module_& m);  // engine_bindings.cpp: the engine, its state, elements and trajectories

NB_MODULE(_engine, m) {
  m.doc() = "fbmm's native engine (C++17 on Pinocchio's C++ API). Import it through fbmm.core.extension.";
  fbmm_bind_engine(m);
  m.def("build_info", &build_info,
        "What this module was compiled with: pinocchio, Eigen, Boost and nanobind versions, compiler, build type "
        "and C++ flags.");
  m.def("model_summary", &model_summary, nb::arg("text"),
        "Rebuild a pinocchio::Model from the text archive of pinocchio.Model.saveToString() and summarise it: "
        "name, nq, nv, njoints, nframes, joint_names, frame_names, body_masses [kg] (one per joint), "
        "frame_placements (nframes x 4 x 4, homogeneous, in the parent joint's frame).");
}
