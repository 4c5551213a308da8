#!/usr/bin/env bash
# Builds walkgen (Release, in build/) and runs every test suite with CTest.
# Extra arguments go to ctest, e.g. `scripts/test.sh -L unit` or `scripts/test.sh -R Bvh`.
# Tests that need the dataset (../shared/data/bandai-namco, or WALKGEN_DATA) skip without it.
set -euo pipefail
cd "$(dirname "$0")/.."

jobs="${WALKGEN_JOBS:-2}"
scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release
cmake --build build -j"$jobs"
# Per-test timeouts come from walkgen_test() in tests/CMakeLists.txt.
ctest --test-dir build --output-on-failure -j"$jobs" "$@"
