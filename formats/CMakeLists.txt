# File formats for game engines and browsers: glTF 2.0 export (tinygltf, Debian's shared
# build), the CLI's JSON motion read back, and the self-contained three.js viewer page.
# Pure: bytes in, bytes out; writing files stays with the caller (client/pose_io.h writes
# atomically).
find_package(TinyGLTF REQUIRED)
find_package(nlohmann_json REQUIRED)

# three.js from Debian's libjs-three, embedded into the binary (formats/embed.cmake) so
# `walkgen view` needs nothing installed beside it.
find_file(WALKGEN_THREE_JS three.min.js PATHS /usr/share/javascript/three/build NO_DEFAULT_PATH)
find_file(WALKGEN_ORBIT_CONTROLS_JS OrbitControls.js PATHS /usr/share/javascript/three/examples/js/controls
          NO_DEFAULT_PATH)
if(NOT WALKGEN_THREE_JS OR NOT WALKGEN_ORBIT_CONTROLS_JS)
  message(FATAL_ERROR "three.js not found (the viewer embeds it): apt-get install libjs-three, "
                      "or run scripts/install-deps.sh")
endif()
set(assets ${CMAKE_CURRENT_BINARY_DIR}/viewer_assets.cc)
add_custom_command(OUTPUT ${assets}
  COMMAND ${CMAKE_COMMAND} -DOUT=${assets} -DNAMES=kThreeJs|kOrbitControlsJs|kViewerPage
          "-DFILES=${WALKGEN_THREE_JS}|${WALKGEN_ORBIT_CONTROLS_JS}|${CMAKE_CURRENT_SOURCE_DIR}/viewer_page.html"
          -P ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake ${CMAKE_CURRENT_SOURCE_DIR}/viewer_page.html
          ${WALKGEN_THREE_JS} ${WALKGEN_ORBIT_CONTROLS_JS}
  COMMENT "Embedding three.js and the viewer page"
  VERBATIM)

add_library(walkgen_formats gltf.cc motion_json.cc viewer.cc ${assets})
add_library(walkgen::formats ALIAS walkgen_formats)
walkgen_component(walkgen_formats formats)
target_link_libraries(walkgen_formats
  PUBLIC walkgen::motion absl::status absl::statusor absl::strings
  PRIVATE walkgen::base TinyGLTF::TinyGLTF nlohmann_json::nlohmann_json)
