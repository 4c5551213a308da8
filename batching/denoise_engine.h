// The contract between the batch scheduler and whatever runs the denoiser. The scheduler
// sees only these two interfaces: it knows nothing about tensors, models or gRPC.
#pragma once

#include "absl/status/status.h"
#include "absl/types/span.h"

namespace walkgen {

// One request's sampling state (noisy motion, its own random generator, its step schedule).
// Owned by the scheduler while the request is active; touched only by its lane's thread.
class DenoiseJob {
 public:
  virtual ~DenoiseJob() = default;
  // Reverse-diffusion steps this job runs in all, and how many are done (0 at creation).
  virtual int total_steps() const = 0;
  virtual int steps_done() const = 0;
  bool done() const { return steps_done() >= total_steps(); }
  // Which of the engine's networks the job's next step runs on (0: its main one; the
  // few-step sampler's first step runs on a student). One forward cannot serve two
  // networks, so the scheduler gives each Step call the jobs of one network.
  virtual int network() const { return 0; }
};

// Runs denoising passes. Step() must advance every job by exactly one step, using one
// forward for the whole batch (each job at its own timestep and length) when the jobs share
// a network(); an engine may accept a mix and run one forward per network. Each job's
// result must not depend on its batch mates beyond float rounding.
// A non-OK status fails every job of the pass. A scheduler with several lanes calls Step from
// each lane's thread at once, each call with jobs of its own.
class DenoiseEngine {
 public:
  virtual ~DenoiseEngine() = default;
  virtual absl::Status Step(absl::Span<DenoiseJob* const> jobs) = 0;
};

}  // namespace walkgen
