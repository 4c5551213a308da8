#!/bin/sh
# CTest wrapper of deploy/build-image.sh (test deploy_image_build, label `image`): skips (77)
# without buildah, or unless asked for (WALKGEN_IMAGE_TEST=1, or -DWALKGEN_IMAGE_TEST=ON),
# since a build from scratch takes ~25-30 minutes. Arguments: the script and its options.
set -eu
if ! command -v buildah >/dev/null 2>&1; then
  echo "SKIP: buildah is not installed (apt-get install buildah skopeo debootstrap)"
  exit 77
fi
want="${WALKGEN_IMAGE_TEST:-${WALKGEN_IMAGE_TEST_DEFAULT:-0}}"
if [ "$want" != 1 ]; then
  echo "SKIP: the image test runs on request: WALKGEN_IMAGE_TEST=1 ctest -L image (or -DWALKGEN_IMAGE_TEST=ON)"
  exit 77
fi
if [ "$(id -u)" != 0 ] && ! buildah info >/dev/null 2>&1; then
  echo "SKIP: buildah does not work for this user (rootless buildah needs subuids)"
  exit 77
fi
exec "$@"
