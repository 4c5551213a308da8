# syntax=docker/dockerfile:1
# walkgen server image: build with the repository root as the context,
#   docker build -f deploy/Dockerfile -t walkgen:latest .
#   podman build -f deploy/Dockerfile -t walkgen:latest .
# The shipped model (models/walkgen.pt) must be in the context; see deploy/README.md.
# deploy/build-image.sh builds it with buildah, checks it as the image's user and exports it.
#
# The base images; pin them by digest for a reproducible build, e.g.
#   --build-arg BUILD_IMAGE=debian:bookworm@sha256:... --build-arg RUNTIME_IMAGE=debian:bookworm-slim@sha256:...
# (deploy/build-image.sh pins whatever it finds or imports; see deploy/README.md).
ARG BUILD_IMAGE=debian:bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

# --- builder: Debian's -dev packages, Release build, tests off ------------------------
FROM ${BUILD_IMAGE} AS build
ARG BUILD_JOBS=""
# The CMake targets the runtime image needs.
ARG WALKGEN_TARGETS="walkgen-server walkgen"

COPY scripts/install-deps.sh /src/scripts/install-deps.sh
# --no-test-tools: no chromium, GoogleTest, benchmark or nginx (the tests are not built here).
RUN /src/scripts/install-deps.sh --no-test-tools && rm -rf /var/lib/apt/lists/*

COPY . /src
RUN cmake -S /src -B /build -DCMAKE_BUILD_TYPE=Release -DWALKGEN_BUILD_TESTS=OFF \
 && cmake --build /build -j"${BUILD_JOBS:-$(nproc)}" --target ${WALKGEN_TARGETS} \
 && strip --strip-unneeded /build/server/walkgen-server /build/client/walkgen

# The runtime packages are exactly those owning the shared libraries the two binaries load,
# pinned to the versions they were built against. libopenblas0-pthread is named explicitly:
# libtorch reaches it through the libblas.so.3 alternative, and without it the reference
# BLAS runs matrix products ~25x slower.
# (~350 libraries: Debian's libtorch links OpenCV, GDAL, ...; one dpkg -S call for all, with
# each path as ldd prints it and fully resolved, since merged /usr makes only one form known.)
RUN set -eu; \
    ldd /build/server/walkgen-server /build/client/walkgen \
      | awk '$2 == "=>" && $3 ~ /^\// {print $3}' | sort -u > /tmp/libs; \
    { cat /tmp/libs; xargs -a /tmp/libs readlink -f; } | sort -u > /tmp/paths; \
    { xargs -a /tmp/paths dpkg -S 2>/dev/null || true; } | cut -d: -f1 | sort -u > /tmp/owners; \
    grep -qx libtorch1.13 /tmp/owners || { echo "libtorch1.13 not among the owners" >&2; exit 1; }; \
    { echo libopenblas0-pthread; cat /tmp/owners; } | sort -u \
      | xargs dpkg-query -W -f='${Package}=${Version}\n' > /build/runtime-packages.txt; \
    wc -l < /build/runtime-packages.txt

# --- runtime: only the shared libraries, the two binaries and the model ----------------
FROM ${RUNTIME_IMAGE} AS runtime
COPY --from=build /build/runtime-packages.txt /tmp/runtime-packages.txt
# No documentation, manual pages or translations (as Docker's debian:*-slim; kept here for a
# base that lacks it), copyright files kept. Then no apt lists, logs, backup files or fontconfig
# caches (they hold build times), and the user's password-change date left empty, so that the
# layer does not depend on when it was built (deploy/build-image.sh --reproduce checks it).
RUN printf '%s\n' 'path-exclude=/usr/share/doc/*' 'path-include=/usr/share/doc/*/copyright' \
      'path-exclude=/usr/share/man/*' 'path-exclude=/usr/share/groff/*' 'path-exclude=/usr/share/info/*' \
      'path-exclude=/usr/share/lintian/*' 'path-exclude=/usr/share/linda/*' 'path-exclude=/usr/share/locale/*' \
      > /etc/dpkg/dpkg.cfg.d/walkgen-slim \
 && apt-get update -qq \
 && xargs -a /tmp/runtime-packages.txt apt-get install -y -qq --no-install-recommends \
 && useradd --system --uid 10001 --user-group --home-dir /nonexistent --shell /usr/sbin/nologin walkgen \
 && sed -i 's/^\(walkgen:[^:]*\):[0-9]*:/\1::/' /etc/shadow \
 && rm -rf /var/lib/apt/lists/* /tmp/runtime-packages.txt /var/cache/apt/*.bin /var/log/apt /var/log/dpkg.log \
      /var/log/alternatives.log /var/cache/debconf/*-old /var/lib/dpkg/*-old /var/cache/ldconfig/aux-cache /etc/*- \
      /var/cache/fontconfig/*

COPY --from=build /build/server/walkgen-server /build/client/walkgen /usr/local/bin/
COPY deploy/docker-entrypoint.sh /usr/local/bin/walkgen-entrypoint
COPY models/ /opt/walkgen/models/
COPY proto/ /opt/walkgen/proto/

# Every server flag can also be set by environment (see deploy/docker-entrypoint.sh);
# command-line flags given to `docker run IMAGE --flag=...` come last and win.
ENV WALKGEN_LISTEN=0.0.0.0:50051 \
    WALKGEN_MODEL=/opt/walkgen/models/walkgen.pt \
    WALKGEN_METRICS_PORT=9090 \
    WALKGEN_THREADS=2 \
    WALKGEN_GRACE_S=10 \
    WALKGEN_LOG_LEVEL=info

LABEL org.opencontainers.image.title="walkgen" \
      org.opencontainers.image.description="walkgen-server (walkgen.v1.WalkGen over gRPC: styled walking motion from a diffusion model on the CPU), the walkgen CLI and the shipped model"
USER 10001:10001
WORKDIR /opt/walkgen
EXPOSE 50051 9090
# grpc.health.v1 through the bundled CLI (Debian has no grpc_health_probe). start-period
# covers loading and warming up the model.
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
  CMD ["/usr/local/bin/walkgen-entrypoint", "healthcheck"]
# The server handles SIGTERM itself (drain within --grace_s, exit 0); the entrypoint execs it
# so it is PID 1 and receives the signal directly.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/walkgen-entrypoint"]
