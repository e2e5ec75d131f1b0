// The binding of fbmm::Maxwell (fbmm/elements/maxwell.hpp), registered with the element bindings.
#include <string>

#include <nanobind/nanobind.h>
#include <nanobind/stl/string.h>

#include "element_registry.hpp"
#include "fbmm/elements/maxwell.hpp"

namespace nb = nanobind;
using namespace nb::literals;

FBMM_ELEMENT_BINDING(maxwell, m) {
  nb::class_<fbmm::Maxwell, fbmm::ForceElement>(m, "Maxwell")
      .def(nb::init<std::string, int, int, double, double, double, double, int>(), "name"_a, "frame_a"_a,
           "frame_b"_a, "k"_a, "c"_a, "rest"_a, "x0"_a, "nv"_a);
}
