# Formats: glTF export read back with tinygltf (always), Blender's importer (skips without
# blender), and the viewer page.
find_package(TinyGLTF REQUIRED)
find_package(nlohmann_json REQUIRED)
walkgen_test(NAME formats_gltf_test LABEL unit
  SOURCES gltf_test.cc
  LIBS walkgen::formats walkgen::motion walkgen::testing TinyGLTF::TinyGLTF nlohmann_json::nlohmann_json absl::strings)

# The viewer page, and the page in headless Chromium (skipped without a browser; CI installs
# Debian's chromium).
walkgen_test(NAME formats_viewer_test LABEL integration
  SOURCES viewer_test.cc
  LIBS walkgen::formats walkgen::motion walkgen::testing PkgConfig::CAIRO absl::strings)

# Blender's glTF importer (skipped without blender).
walkgen_test(NAME formats_blender_test LABEL integration TIMEOUT 600
  SOURCES blender_import_test.cc
  LIBS walkgen::formats walkgen::motion walkgen::testing nlohmann_json::nlohmann_json absl::strings)
