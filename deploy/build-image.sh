#!/usr/bin/env bash
# Builds deploy/Dockerfile's image with buildah (no container runtime needed), checks its
# runtime stage from inside the image filesystem as the image's user, exports it and inspects
# the archive. Exits non-zero on any failure (77: buildah is not installed).
#
#   deploy/build-image.sh [--tag NAME] [--worktree | --rev REV] [--jobs N] [--out DIR]
#                         [--base IMAGE | --runtime-base IMAGE --build-base IMAGE]
#                         [--no-check] [--no-export] [--check-only] [--base-only] [--reproduce]
#
# Steps (each logs to OUT/<step>.log; OUT defaults to build/image/ in the repository):
#   base    the base images, pinned by digest: debian:bookworm (builder) and
#           debian:bookworm-slim (runtime) when they are in local storage or can be pulled,
#           else one Debian minbase made with debootstrap from deb.debian.org and imported as
#           localhost/walkgen-base:bookworm (made once, then reused). --base IMAGE uses one
#           image for both stages; the refs used are written to OUT/base-images.txt.
#   build   buildah bud --isolation chroot --network host --layers --format docker
#           (docker format: OCI images have no HEALTHCHECK), --timestamp = the commit time,
#           so unchanged inputs give the same layers. Context: `git archive REV` (default
#           HEAD, i.e. the committed tree, unaffected by uncommitted edits) or --worktree (the
#           working tree as it is, filtered by .dockerignore, like `docker build .`).
#   check   a throwaway container of the image, `buildah run --isolation chroot` as uid 10001
#           with deploy/image-check.sh: ldd of every ELF binary, no build tools, server
#           --help, HEALTHCHECK fails before the server runs, the image's ENTRYPOINT starts
#           the server with the image's environment (loads the shipped model), HEALTHCHECK
#           passes, catalog, one DDIM Synthesize over loopback with the CLI (and one with
#           --sampler fast when models/walkgen-fast.pt is in the image), /metrics from the
#           host, SIGTERM drains and exits 0.
#   export  buildah push to OUT/walkgen-image.tar (docker-archive: `docker load -i`,
#           `podman load -i`), skopeo inspect of the archive (entrypoint, user, ports,
#           healthcheck, stop signal must be as documented), and a load back into storage
#           whose image id must equal the built one.
#   reproduce (--reproduce) builds twice with --no-cache (same bases, context and
#           timestamp; the second into TAG-repro) and compares the two images' layers.
# Summary: OUT/summary.txt (sizes, times, digests).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "${here}/.." && pwd)"

tag="localhost/walkgen:latest"
rev="HEAD"
worktree=0
jobs=""
out="${repo}/build/image"
base=""
build_base=""
runtime_base=""
do_build=1
do_check=1
do_export=1
base_only=0
reproduce=0
local_base="localhost/walkgen-base:bookworm"

die() { echo "build-image: FAIL: $*" >&2; exit 1; }
log() { echo "build-image: $*" >&2; }
usage() { sed -n '2,34p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }

while [ $# -gt 0 ]; do
  case "$1" in
    --tag) tag="$2"; shift 2 ;;
    --rev) rev="$2"; worktree=0; shift 2 ;;
    --worktree) worktree=1; shift ;;
    --jobs) jobs="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --base) base="$2"; shift 2 ;;
    --build-base) build_base="$2"; shift 2 ;;
    --runtime-base) runtime_base="$2"; shift 2 ;;
    --no-check) do_check=0; shift ;;
    --no-export) do_export=0; shift ;;
    --check-only) do_build=0; shift ;;
    --base-only) base_only=1; shift ;;
    --reproduce) reproduce=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) usage >&2; exit 2 ;;
  esac
done

if ! command -v buildah >/dev/null 2>&1; then
  echo "build-image: buildah is not installed (apt-get install buildah skopeo debootstrap); skipping" >&2
  exit 77
fi
for t in git jq curl; do command -v "$t" >/dev/null 2>&1 || die "$t is needed"; done
mkdir -p "$out"
out="$(cd "$out" && pwd)"
summary="${out}/summary.txt"
scratch="$(mktemp -d "${TMPDIR:-/var/tmp}/walkgen-image.XXXXXX")"
ctr=""
cleanup() {
  if [ -n "$ctr" ]; then buildah rm "$ctr" >/dev/null 2>&1 || true; fi
  rm -rf "$scratch"
}
trap cleanup EXIT

now() { date +%s; }
note() { echo "$*" | tee -a "$summary" >&2; }

# "name@sha256:..." for a local image (pinning by digest; works for imported images too).
pinned() {
  local ref="$1" digest
  digest="$(buildah images --format '{{.Digest}}' "$ref" 2>/dev/null | head -n1)"
  [ -n "$digest" ] || return 1
  echo "${ref%:*}@${digest}"
}

have_image() { buildah images -q "$1" >/dev/null 2>&1; }

# A Debian bookworm minbase from the Debian mirror, for machines without registry access.
make_local_base() {
  command -v debootstrap >/dev/null 2>&1 \
    || die "no base image and no debootstrap (apt-get install debootstrap, or pass --base IMAGE)"
  local root="${scratch}/rootfs" c
  log "base: debootstrap --variant=minbase bookworm (log: ${out}/base.log)"
  debootstrap --variant=minbase bookworm "$root" http://deb.debian.org/debian >"${out}/base.log" 2>&1 \
    || { tail -n 20 "${out}/base.log" >&2; die "debootstrap failed"; }
  # The sources of Docker Hub's debian image (updates and security too), no caches or logs.
  rm -f "${root}/etc/apt/sources.list"
  cat >"${root}/etc/apt/sources.list.d/debian.sources" <<'EOF'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm bookworm-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg

Types: deb
URIs: http://deb.debian.org/debian-security
Suites: bookworm-security
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
  rm -rf "${root}"/var/cache/apt/*.bin "${root}"/var/cache/apt/archives/*.deb \
         "${root}"/var/lib/apt/lists/* "${root}"/var/log/* "${root}"/tmp/* "${root}/etc/machine-id"
  : >"${root}/etc/machine-id"
  tar -C "$root" --numeric-owner --sort=name -cf "${scratch}/rootfs.tar" .
  c="$(buildah from scratch)"
  buildah add -q "$c" "${scratch}/rootfs.tar" / >/dev/null
  buildah config --cmd '["bash"]' --env PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    --label org.opencontainers.image.description="Debian bookworm minbase (debootstrap, deb.debian.org)" "$c"
  buildah commit -q --format docker --rm "$c" "$local_base" >/dev/null
  rm -rf "$root" "${scratch}/rootfs.tar"
}

# Resolves one stage's base to name@digest: local storage, else a pull, else the local base.
resolve_base() {
  local want="$1"
  if have_image "$want" || timeout 120 buildah pull -q "$want" >/dev/null 2>&1; then
    pinned "$want"
    return
  fi
  have_image "$local_base" || make_local_base >&2
  pinned "$local_base"
}

# --- base -------------------------------------------------------------------------------
if [ "$do_build" = 1 ]; then
  : >"$summary"
  t0="$(now)"
  if [ -n "$base" ]; then build_base="$base"; runtime_base="$base"; fi
  if [ -n "$build_base" ]; then
    have_image "$build_base" || buildah pull -q "$build_base" >/dev/null || die "cannot pull ${build_base}"
    [[ "$build_base" == *@sha256:* ]] || build_base="$(pinned "$build_base")"
  else
    build_base="$(resolve_base docker.io/library/debian:bookworm)"
  fi
  if [ -n "$runtime_base" ]; then
    have_image "$runtime_base" || buildah pull -q "$runtime_base" >/dev/null || die "cannot pull ${runtime_base}"
    [[ "$runtime_base" == *@sha256:* ]] || runtime_base="$(pinned "$runtime_base")"
  else
    runtime_base="$(resolve_base docker.io/library/debian:bookworm-slim)"
  fi
  if [ -z "$build_base" ] || [ -z "$runtime_base" ]; then die "base images not resolved"; fi
  printf 'BUILD_IMAGE=%s\nRUNTIME_IMAGE=%s\n' "$build_base" "$runtime_base" >"${out}/base-images.txt"
  note "base: builder ${build_base}"
  note "base: runtime ${runtime_base} ($(( $(now) - t0 )) s)"
  if [ "$base_only" = 1 ]; then exit 0; fi

  # --- context ----------------------------------------------------------------------------
  if [ "$worktree" = 1 ]; then
    ctx="$repo"
    epoch="$(git -C "$repo" log -1 --format=%ct)"
    note "context: working tree of ${repo} (.dockerignore applies)"
  else
    commit="$(git -C "$repo" rev-parse --verify "${rev}^{commit}")" || die "no commit ${rev}"
    epoch="$(git -C "$repo" log -1 --format=%ct "$commit")"
    ctx="${scratch}/context"
    mkdir -p "$ctx"
    git -C "$repo" archive --format=tar "$commit" | tar -C "$ctx" -xf -
    note "context: git archive ${commit} ($(du -sh "$ctx" | cut -f1))"
  fi
  if [ -e "${ctx}/models/walkgen-fast.pt" ]; then fast="present"; else fast="absent"; fi
  note "context: models/walkgen.pt $( [ -e "${ctx}/models/walkgen.pt" ] && echo present || echo ABSENT), models/walkgen-fast.pt ${fast}"
  [ -e "${ctx}/models/walkgen.pt" ] || die "models/walkgen.pt is not in the context"

  # --- build ------------------------------------------------------------------------------
  args=(--isolation chroot --network host --layers --format docker --timestamp "$epoch"
        --build-arg "BUILD_IMAGE=${build_base}" --build-arg "RUNTIME_IMAGE=${runtime_base}"
        -f "${repo}/deploy/Dockerfile")
  if [ -n "$jobs" ]; then args+=(--build-arg "BUILD_JOBS=${jobs}"); fi
  log "build: buildah bud ${args[*]} -t ${tag} ${ctx} (log: ${out}/build.log)"
  t0="$(now)"
  if [ "$reproduce" = 1 ]; then args+=(--no-cache); fi
  if ! buildah bud "${args[@]}" -t "$tag" "$ctx" >"${out}/build.log" 2>&1; then
    tail -n 40 "${out}/build.log" >&2
    die "buildah bud failed (${out}/build.log)"
  fi
  note "build: $(( $(now) - t0 )) s (cached layers reused: $(grep -c 'Using cache' "${out}/build.log" || true))"

  if [ "$reproduce" = 1 ]; then
    log "reproduce: buildah bud --no-cache ... -t ${tag}-repro (log: ${out}/build-repro.log)"
    t0="$(now)"
    if ! buildah bud "${args[@]}" -t "${tag}-repro" "$ctx" >"${out}/build-repro.log" 2>&1; then
      tail -n 40 "${out}/build-repro.log" >&2
      die "the second build failed (${out}/build-repro.log)"
    fi
    diff_ids() { buildah inspect --type image "$1" | jq -r '.Docker.rootfs.diff_ids[]'; }
    diff_ids "$tag" >"${scratch}/a"
    diff_ids "${tag}-repro" >"${scratch}/b"
    same="$(paste "${scratch}/a" "${scratch}/b" | awk '$1 == $2' | wc -l)"
    note "reproduce: second build from scratch $(( $(now) - t0 )) s; ${same} of $(wc -l <"${scratch}/a") layers identical"
    paste "${scratch}/a" "${scratch}/b" | awk '{print ($1 == $2 ? "same     " : "DIFFERENT"), $1, $2}' >"${out}/reproduce.txt"
    buildah inspect --type image "$tag" | jq -r '.Docker.history[] | select(.empty_layer != true) | .created_by[0:100]' \
      | paste "${out}/reproduce.txt" - >"${scratch}/r" && mv "${scratch}/r" "${out}/reproduce.txt"
  fi
fi

have_image "$tag" || die "no image ${tag}"
image_id="$(buildah images -q --no-trunc "$tag" | head -n1)"
note "image: ${tag} id ${image_id}"
note "image: size $(buildah images --format '{{.Size}}' "$tag" | head -n1)"
buildah inspect --type image "$tag" | jq '.Docker.config' >"${out}/config.json"

# --- check ------------------------------------------------------------------------------
if [ "$do_check" = 1 ]; then
  port_in_use() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
  free_port() {
    local p
    for _ in $(seq 1 200); do
      p=$((20000 + RANDOM % 40000))
      if ! port_in_use "$p" && [ "$p" != "${1:-}" ]; then echo "$p"; return; fi
    done
    die "no free port"
  }
  grpc_port="$(free_port)"
  metrics_port="$(free_port "$grpc_port")"
  mapfile -t health_cmd < <(jq -r '.Healthcheck.Test[1:][]' "${out}/config.json")
  [ "$(jq -r '.Healthcheck.Test[0]' "${out}/config.json")" = CMD ] || die "HEALTHCHECK is not a CMD form"
  mapfile -t entrypoint < <(jq -r '.Entrypoint[]' "${out}/config.json")
  user="$(jq -r '.User' "${out}/config.json")"
  [ "${user%%:*}" = 10001 ] || die "image user is '${user}', expected 10001"

  ctr="$(buildah from --pull=never "$tag")"
  buildah copy --chmod 0755 "$ctr" "${repo}/deploy/image-check.sh" /usr/local/libexec/walkgen-image-check >/dev/null
  log "check: as ${user}, gRPC 127.0.0.1:${grpc_port}, metrics ${metrics_port} (log: ${out}/check.log)"
  t0="$(now)"
  # The server's metrics endpoint is checked from outside, over the shared loopback.
  (
    for _ in $(seq 1 1500); do
      # /healthz answers 503 until the model is warm, then 200 "ok".
      if curl -fsS "http://127.0.0.1:${metrics_port}/metrics" -o "${scratch}/metrics.txt" 2>/dev/null \
         && grep -q '^walkgen_' "${scratch}/metrics.txt" \
         && curl -fsS "http://127.0.0.1:${metrics_port}/healthz" -o "${scratch}/healthz.txt" 2>/dev/null; then
        exit 0
      fi
      sleep 0.2
    done
    exit 1
  ) &
  metrics_pid=$!
  set +e
  buildah run --isolation chroot --network host --user "$user" \
    -e "WALKGEN_LISTEN=127.0.0.1:${grpc_port}" -e "WALKGEN_METRICS_PORT=${metrics_port}" \
    "$ctr" -- /usr/local/libexec/walkgen-image-check "${#entrypoint[@]}" "${entrypoint[@]}" "${health_cmd[@]}" \
    >"${out}/check.log" 2>&1
  rc=$?
  if [ "$rc" != 0 ]; then kill "$metrics_pid" 2>/dev/null || true; fi
  wait "$metrics_pid"
  mrc=$?
  set -e
  cat "${out}/check.log" >&2
  [ "$rc" = 0 ] || die "image check failed (exit ${rc}, ${out}/check.log)"
  [ "$mrc" = 0 ] || die "GET /metrics + /healthz on 127.0.0.1:${metrics_port} did not answer (walkgen_ metrics, 200)"
  note "check: GET /metrics answered ($(grep -c '^walkgen_' "${scratch}/metrics.txt") walkgen_ samples), GET /healthz: 200 $(head -c 60 "${scratch}/healthz.txt" | tr -d '\n')"
  grep '^RESULT' "${out}/check.log" | sed 's/^RESULT /check: /' | tee -a "$summary" >&2
  note "check: $(( $(now) - t0 )) s"
  buildah rm "$ctr" >/dev/null; ctr=""
fi

# --- export -----------------------------------------------------------------------------
if [ "$do_export" = 1 ]; then
  archive="${out}/walkgen-image.tar"
  t0="$(now)"
  rm -f "$archive"
  buildah push --quiet "$tag" "docker-archive:${archive}:walkgen:latest" >"${out}/export.log" 2>&1 \
    || { cat "${out}/export.log" >&2; die "buildah push to ${archive} failed"; }
  note "export: ${archive} $(du -h "$archive" | cut -f1) ($(stat -c %s "$archive") bytes, $(( $(now) - t0 )) s)"
  skopeo inspect --config --raw "docker-archive:${archive}" >"${out}/archive-config.json" \
    || die "skopeo cannot read ${archive}"
  skopeo inspect "docker-archive:${archive}" >"${out}/archive-inspect.json"
  cfg=".config"
  expect() {  # jq expression, expected value (compact JSON)
    local got
    got="$(jq -c "$1" "${out}/archive-config.json")"
    [ "$got" = "$2" ] || die "archive: $1 is ${got}, expected $2"
    note "archive: $1 = ${got}"
  }
  expect "${cfg}.Entrypoint" '["/usr/local/bin/walkgen-entrypoint"]'
  expect "${cfg}.User" '"10001:10001"'
  expect "${cfg}.ExposedPorts|keys" '["50051/tcp","9090/tcp"]'
  expect "${cfg}.Healthcheck.Test" '["CMD","/usr/local/bin/walkgen-entrypoint","healthcheck"]'
  expect "${cfg}.Healthcheck.StartPeriod" '60000000000'
  expect "${cfg}.StopSignal" '"SIGTERM"'
  expect "${cfg}.WorkingDir" '"/opt/walkgen"'
  note "archive: $(jq '.Layers|length' "${out}/archive-inspect.json") layers, created $(jq -r .Created "${out}/archive-inspect.json")"
  # Load it back, as `docker load` would: the same image id.
  loaded="$(buildah pull -q "docker-archive:${archive}" 2>/dev/null | tail -n1)" \
    || die "the archive does not load back"
  [ "sha256:${loaded#sha256:}" = "sha256:${image_id#sha256:}" ] \
    || die "loaded image id ${loaded} differs from the built ${image_id}"
  note "archive: loads back as image id ${loaded} (= the built image)"
fi
log "OK (summary: ${summary})"
