add_executable(walkgen-data data_main.cc)
target_link_libraries(walkgen-data PRIVATE walkgen::motion absl::str_format)

add_executable(walkgen-train train_main.cc)
target_link_libraries(walkgen-train PRIVATE walkgen::diffusion absl::flags absl::flags_parse absl::flags_usage absl::flags_config absl::str_format)

add_executable(walkgen-sample sample_main.cc)
target_link_libraries(walkgen-sample PRIVATE walkgen::diffusion absl::flags absl::flags_parse absl::flags_usage absl::flags_config absl::str_format)
