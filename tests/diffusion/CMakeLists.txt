walkgen_test(NAME diffusion_test LABEL unit TIMEOUT 600
  SOURCES motion_model_test.cc trainer_test.cc
  LIBS walkgen::diffusion absl::strings)
