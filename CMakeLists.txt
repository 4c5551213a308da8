cmake_minimum_required(VERSION 3.22)
project(walkgen LANGUAGES CXX VERSION 0.1.0)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(WALKGEN_BUILD_TESTS "Build the GoogleTest suites" ON)
set(WALKGEN_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data/bandai-namco" CACHE PATH
    "Bandai-Namco walking clips (tests that need them skip when absent)")

find_package(absl CONFIG REQUIRED)
find_package(Torch REQUIRED)
# LibTorch runs its intra-op work on OpenMP; at::parallel_for in our own code is only parallel
# when compiled with OpenMP too (without it the header falls back to a plain loop).
find_package(OpenMP REQUIRED COMPONENTS CXX)
# oneDNN, the library LibTorch's convolutions already run on, called directly for the
# channels-last ones (diffusion/channels_last_conv.h).
find_package(dnnl CONFIG REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(spdlog REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(CAIRO REQUIRED IMPORTED_TARGET cairo)

# gperftools' tcmalloc for the binaries that run the denoiser (walkgen_fast_malloc below):
# LibTorch allocates every op's outputs, and on glibc's malloc a lone walk's pass took 2.5 ms
# against 2.0 (bench/README.md, twelfth session). Not with the sanitizers, which bring their own.
option(WALKGEN_TCMALLOC "Link the binaries that run the model with tcmalloc (libgoogle-perftools-dev)" ON)
# (pkg_check_modules caches what it found, so the switch is decided here, not by TCMALLOC_FOUND.)
set(WALKGEN_HAVE_TCMALLOC OFF)  # the tests check that the binaries run on it
if(WALKGEN_TCMALLOC AND NOT WALKGEN_SANITIZE)
  pkg_check_modules(TCMALLOC libtcmalloc_minimal)
  if(TCMALLOC_FOUND)
    set(WALKGEN_HAVE_TCMALLOC ON)
  else()
    message(WARNING "libtcmalloc_minimal not found (scripts/install-deps.sh installs it): the server runs on glibc's malloc")
  endif()
endif()
# Links `target` with tcmalloc where it was found. No symbol of it is referenced, so it is
# linked --no-as-needed (LibTorch's CMake turns --as-needed on): what replaces malloc is the
# library's presence before libc. One linker item, so that CMake cannot move the library
# away from its flags.
function(walkgen_fast_malloc target)
  if(WALKGEN_HAVE_TCMALLOC)
    find_library(WALKGEN_TCMALLOC_LIBRARY NAMES tcmalloc_minimal HINTS ${TCMALLOC_LIBRARY_DIRS} REQUIRED)
    target_link_libraries(${target} PRIVATE "-Wl,--push-state,--no-as-needed,${WALKGEN_TCMALLOC_LIBRARY},--pop-state")
  endif()
endfunction()

list(APPEND CMAKE_MODULE_PATH ${CMAKE_SOURCE_DIR}/cmake)
include(WalkgenComponent)

add_compile_options(-Wall -Wextra -Wno-unused-parameter)

# scripts/test-sanitizers.sh: every target under AddressSanitizer and UBSan.
option(WALKGEN_SANITIZE "Build with -fsanitize=address,undefined" OFF)
if(WALKGEN_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

# Components land one folder at a time; each folder is one library target (plus thin tools),
# declared with walkgen_component() so that it sees only the folders it links.
foreach(component base libtorch motion retarget formats batching diffusion eval proto server client tools bench)
  if(EXISTS ${CMAKE_SOURCE_DIR}/${component}/CMakeLists.txt)
    add_subdirectory(${component})
  endif()
endforeach()
# cmake/layers.txt and the walkgen:: links must agree (see cmake/WalkgenComponent.cmake).
walkgen_check_layers()

if(WALKGEN_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()
