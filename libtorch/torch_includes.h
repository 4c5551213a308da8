// The one place walkgen includes LibTorch, with the diagnostics its headers trigger under
// -Wall -Wextra silenced. Reached only through the walkgen::torch target, which diffusion
// (the network, model, trainer), eval (the classifier) and the bench (the matmul peak) link
// privately, and only from .cc files or internal headers: a translation unit with
// <torch/torch.h> costs ~30 s to compile here.
#pragma once

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#pragma GCC diagnostic ignored "-Wsign-compare"
#include <torch/torch.h>
#pragma GCC diagnostic pop
