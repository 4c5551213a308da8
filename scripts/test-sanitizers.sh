#!/usr/bin/env bash
# Builds walkgen with AddressSanitizer + UndefinedBehaviorSanitizer (in build-asan/) and runs
# the unit suites, or the ctest selection given as arguments (e.g. `-R Fuzz`, `-L integration`). Slow on 2
# cores (a full build is ~20 minutes), so it is a CI option, not part of scripts/test.sh.
# Leak checking is off: LibTorch and gRPC keep process-lifetime allocations on purpose.
set -euo pipefail
cd "$(dirname "$0")/.."

jobs="${WALKGEN_JOBS:-2}"
scripts/install-deps.sh
cmake -S . -B build-asan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DWALKGEN_SANITIZE=ON
cmake --build build-asan -j"$jobs"
export ASAN_OPTIONS="detect_leaks=0:abort_on_error=1:strict_string_checks=1"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
if [ $# -eq 0 ]; then set -- -L unit; fi
ctest --test-dir build-asan --output-on-failure -j"$jobs" --timeout 1200 "$@"
