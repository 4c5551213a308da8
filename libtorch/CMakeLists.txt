# walkgen::torch: LibTorch behind one target. Linking it (PRIVATE, from diffusion, eval and
# the bench) gives the include view for libtorch/torch_includes.h, the one header with the
# diagnostic pragmas around the LibTorch includes, and LibTorch's own usage requirements
# (include folders, defines, libraries). No other target sees LibTorch.
add_library(walkgen_torch INTERFACE)
add_library(walkgen::torch ALIAS walkgen_torch)
walkgen_component(walkgen_torch libtorch)
target_link_libraries(walkgen_torch INTERFACE ${TORCH_LIBRARIES} OpenMP::OpenMP_CXX ${CMAKE_DL_LIBS})
