walkgen_test(NAME diffusion_test LABEL unit TIMEOUT 600
  SOURCES channels_last_conv_test.cc energy_distance_test.cc group_norm_test.cc motion_model_test.cc outliers_test.cc trainer_test.cc
  LIBS walkgen::diffusion absl::strings)
# The walkgen-speeds test runs the built tool.
if(TARGET walkgen-speeds)
  add_dependencies(diffusion_test walkgen-speeds)
endif()
