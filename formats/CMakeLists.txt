# File formats for game engines and browsers: glTF 2.0 export (tinygltf, Debian's shared
# build) and the self-contained three.js viewer page. Pure: bytes in, bytes out; writing
# files stays with the caller (client/pose_io.h writes atomically).
find_package(TinyGLTF REQUIRED)
find_package(nlohmann_json REQUIRED)

add_library(walkgen_formats gltf.cc)
add_library(walkgen::formats ALIAS walkgen_formats)
walkgen_component(walkgen_formats formats)
target_link_libraries(walkgen_formats
  PUBLIC walkgen::motion absl::status absl::statusor
  PRIVATE walkgen::base TinyGLTF::TinyGLTF nlohmann_json::nlohmann_json absl::strings)
