// The binding of fbmm::SpringDamper (fbmm/elements/spring_damper.hpp), registered with the element bindings.
#include <string>

#include <nanobind/nanobind.h>
#include <nanobind/stl/string.h>

#include "element_registry.hpp"
#include "fbmm/elements/spring_damper.hpp"

namespace nb = nanobind;
using namespace nb::literals;

FBMM_ELEMENT_BINDING(spring_damper, m) {
  nb::class_<fbmm::SpringDamper, fbmm::ForceElement>(m, "SpringDamper")
      .def(nb::init<std::string, int, int, double, double, double, int>(), "name"_a, "frame_a"_a, "frame_b"_a,
           "k"_a, "c"_a, "rest"_a, "nv"_a);
}
