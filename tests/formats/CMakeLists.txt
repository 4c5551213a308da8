# Formats: glTF export read back with tinygltf (always), Blender's importer (skips without
# blender), and the viewer page.
find_package(TinyGLTF REQUIRED)
find_package(nlohmann_json REQUIRED)
walkgen_test(NAME formats_gltf_test LABEL unit
  SOURCES gltf_test.cc
  LIBS walkgen::formats walkgen::motion walkgen::testing TinyGLTF::TinyGLTF nlohmann_json::nlohmann_json absl::strings)
