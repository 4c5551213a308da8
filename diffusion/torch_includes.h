// The one place walkgen includes LibTorch. Only .cc files in diffusion/ and eval/ include
// this header: a translation unit with <torch/torch.h> costs ~30 s to compile here.
#pragma once

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#pragma GCC diagnostic ignored "-Wsign-compare"
#include <torch/torch.h>
#pragma GCC diagnostic pop
