add_executable(walkgen-data data_main.cc)
target_link_libraries(walkgen-data PRIVATE walkgen::motion absl::str_format)
