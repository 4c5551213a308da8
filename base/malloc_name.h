// Which malloc this process runs on, for start-up logs and benchmark headers: the binaries
// that run the denoiser link gperftools' tcmalloc (CMakeLists.txt, walkgen_fast_malloc),
// which LibTorch's many small per-op allocations run faster on than glibc's.
#pragma once

#include <dlfcn.h>

namespace walkgen {

// "tcmalloc" when gperftools' allocator serves this process's malloc, else "glibc".
inline const char* MallocName() {
  // tc_version is exported by every tcmalloc build and by nothing else in the process.
  return dlsym(RTLD_DEFAULT, "tc_version") != nullptr ? "tcmalloc" : "glibc";
}

}  // namespace walkgen
