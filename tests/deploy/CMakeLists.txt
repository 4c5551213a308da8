# Integration test of the deployment: deploy/local-cluster.sh (replicas + nginx on loopback).
# It runs the real walkgen-server and walkgen binaries of this build tree, so build them first.
if(TARGET walkgen-server AND TARGET walkgen AND TARGET walkgen_client)
  walkgen_test(NAME deploy_local_cluster_test LABEL integration TIMEOUT 300
    SOURCES local_cluster_test.cc
    LIBS walkgen::client walkgen::diffusion walkgen::motion
         absl::status absl::statusor absl::strings absl::synchronization absl::time)
  add_dependencies(deploy_local_cluster_test walkgen-server walkgen)
endif()
