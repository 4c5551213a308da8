# Client tests: pose_io and preview (no server), the client library against a scripted
# in-process service, and the CLI end to end against a real WalkGenServer.
walkgen_test(NAME client_pose_io_test LABEL unit
  SOURCES pose_io_test.cc
  LIBS walkgen::client walkgen::client_preview PkgConfig::CAIRO absl::strings)

find_package(TinyGLTF REQUIRED)
walkgen_test(NAME client_gltf_io_test LABEL unit
  SOURCES gltf_io_test.cc
  LIBS walkgen::client TinyGLTF::TinyGLTF)

walkgen_test(NAME client_cli_args_test LABEL unit
  SOURCES cli_args_test.cc
  LIBS walkgen::cli)

walkgen_test(NAME client_library_test LABEL unit
  SOURCES client_test.cc steer_test.cc
  LIBS walkgen::client)

if(TARGET walkgen_service)
  walkgen_test(NAME client_cli_test LABEL integration TIMEOUT 600
    SOURCES cli_test.cc
    LIBS walkgen::service walkgen::client walkgen::client_preview PkgConfig::CAIRO util)
  add_dependencies(client_cli_test walkgen)
endif()
