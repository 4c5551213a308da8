# The ground floor: project-wide helpers every library may use (status macros, quoting of
# untrusted text). Header-only and Abseil-only, so linking it costs nothing.
add_library(walkgen_base INTERFACE)
add_library(walkgen::base ALIAS walkgen_base)
walkgen_component(walkgen_base base)
target_link_libraries(walkgen_base INTERFACE absl::status absl::statusor absl::strings)
