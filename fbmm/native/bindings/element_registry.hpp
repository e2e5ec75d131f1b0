// Element bindings that register themselves: a force element's binding lives in its own file and adds itself
// here, so a new native element needs no edit to engine_bindings.cpp (docs/design.md §4, "Adding a force
// element"). fbmm_bind_elements binds fbmm.ForceElement first, then calls every registered binding.
#pragma once

#include <nanobind/nanobind.h>

namespace fbmm_bindings {

using ElementBinding = void (*)(nanobind::module_&);

/// Record `bind` to be called by fbmm_bind_elements (at module import, after the base class is bound).
bool register_element_binding(ElementBinding bind);

/// Call every recorded binding (engine_bindings.cpp).
void bind_registered_elements(nanobind::module_& m);

}  // namespace fbmm_bindings

/// Define the binding function of one element and register it at load time:
/// FBMM_ELEMENT_BINDING(spring_damper, m) { nb::class_<...>(m, ...); }
#define FBMM_ELEMENT_BINDING(id, module_var)                                                               \
  static void fbmm_bind_element_##id(nanobind::module_& module_var);                                         \
  [[maybe_unused]] static const bool fbmm_element_registered_##id =                                          \
      fbmm_bindings::register_element_binding(&fbmm_bind_element_##id);                                      \
  static void fbmm_bind_element_##id(nanobind::module_& module_var)
