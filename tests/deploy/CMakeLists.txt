# Integration test of the deployment: deploy/local-cluster.sh (replicas + nginx on loopback).
# It runs the real walkgen-server and walkgen binaries of this build tree, so build them first.
if(TARGET walkgen-server AND TARGET walkgen AND TARGET walkgen_client)
  walkgen_test(NAME deploy_local_cluster_test LABEL integration TIMEOUT 300
    SOURCES local_cluster_test.cc
    LIBS walkgen::client walkgen::diffusion walkgen::motion
         absl::status absl::statusor absl::strings absl::synchronization absl::time)
  add_dependencies(deploy_local_cluster_test walkgen-server walkgen)
endif()

# The container image (deploy/build-image.sh): buildah builds deploy/Dockerfile from the
# committed tree, checks the runtime stage as the image's user and exports it to
# <build>/image/. Label `image`. A full build takes ~25-30 min on 2 cores (minutes with
# buildah's layer cache), so it only runs when asked for, and skips without buildah:
#   WALKGEN_IMAGE_TEST=1 ctest --test-dir build -L image --output-on-failure
# (or configure with -DWALKGEN_IMAGE_TEST=ON).
option(WALKGEN_IMAGE_TEST "Run the image test (deploy/build-image.sh) in every ctest run" OFF)
if(WALKGEN_IMAGE_TEST)
  set(walkgen_image_test_default 1)
else()
  set(walkgen_image_test_default 0)
endif()
add_test(NAME deploy_image_build
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/image_test.sh ${CMAKE_SOURCE_DIR}/deploy/build-image.sh
          --out ${CMAKE_BINARY_DIR}/image)
set_tests_properties(deploy_image_build PROPERTIES LABELS image TIMEOUT 5400 RUN_SERIAL TRUE
  SKIP_RETURN_CODE 77 ENVIRONMENT "WALKGEN_IMAGE_TEST_DEFAULT=${walkgen_image_test_default}")
