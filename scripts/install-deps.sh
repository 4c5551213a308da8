#!/usr/bin/env bash
# Installs walkgen's build and runtime dependencies from Debian packages.
# Idempotent: when everything is present it only runs dpkg-query and exits.
# glTF export: libtinygltf-dev, nlohmann-json3-dev; the viewer embeds libjs-three (three.js);
# chromium runs the viewer test headless. Blender (optional, heavy) is not installed: its
# import test skips without it.
#
#   --no-test-tools (or WALKGEN_NO_TEST_TOOLS=1): only what building the binaries needs, without
#   the test-only tools (GoogleTest, benchmark, nginx, chromium); deploy/Dockerfile uses it.
set -euo pipefail

PACKAGES=(
  build-essential cmake pkg-config
  libtorch-dev libopenblas0-pthread libdnnl-dev
  # dnnl-config.cmake finds OpenCL; libdnnl-dev only recommends it, and recommends are not installed.
  ocl-icd-opencl-dev
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libabsl-dev libspdlog-dev libfmt-dev
  # tcmalloc for the binaries that run the model (CMakeLists.txt, walkgen_fast_malloc).
  libgoogle-perftools-dev
  libcairo2-dev
  prometheus-cpp-dev libmicrohttpd-dev
  libtinygltf-dev nlohmann-json3-dev libjs-three
)
# Only the tests use these.
TEST_TOOLS=(
  libgtest-dev libgmock-dev libbenchmark-dev
  nginx-light
  chromium
)
if [ "${1:-}" = "--no-test-tools" ]; then WALKGEN_NO_TEST_TOOLS=1; fi
if [ "${WALKGEN_NO_TEST_TOOLS:-0}" != 1 ]; then PACKAGES+=("${TEST_TOOLS[@]}"); fi

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
