# Thin executables over the libraries; each sees tools/ and the folders it links.
add_executable(walkgen-data data_main.cc)
walkgen_component(walkgen-data tools)
target_link_libraries(walkgen-data PRIVATE walkgen::motion walkgen::base absl::str_format)

add_executable(walkgen-train train_main.cc)
walkgen_fast_malloc(walkgen-train)
walkgen_component(walkgen-train tools)
target_link_libraries(walkgen-train PRIVATE walkgen::diffusion walkgen::motion walkgen::base absl::flags absl::flags_parse absl::flags_usage absl::flags_config absl::str_format)

add_executable(walkgen-sample sample_main.cc)
walkgen_fast_malloc(walkgen-sample)
walkgen_component(walkgen-sample tools)
target_link_libraries(walkgen-sample PRIVATE walkgen::diffusion walkgen::motion walkgen::base absl::flags absl::flags_parse absl::flags_usage absl::flags_config absl::str_format)

add_executable(walkgen-speeds speeds_main.cc)
walkgen_fast_malloc(walkgen-speeds)
walkgen_component(walkgen-speeds tools)
target_link_libraries(walkgen-speeds PRIVATE walkgen::diffusion walkgen::motion walkgen::base absl::flags absl::flags_parse absl::flags_usage absl::flags_config absl::str_format)
