#!/bin/sh
# Entrypoint of the walkgen image.
#
#   (no arguments) or --flag=... : runs walkgen-server with flags from the environment,
#                                  then the given flags (absl: a later flag wins)
#   healthcheck                  : exits 0 when the local server reports SERVING
#   any other command            : runs it (e.g. `walkgen --server host:port catalog`)
#
# Environment -> flag (unset or empty: the server's default):
#   WALKGEN_LISTEN      --listen         WALKGEN_MODEL      --model
#   WALKGEN_METRICS_PORT --metrics_port  WALKGEN_THREADS    --threads
#   WALKGEN_MAX_BATCH   --max_batch      WALKGEN_MAX_QUEUE  --max_queue
#   WALKGEN_MAX_WAIT_MS --max_wait_ms    WALKGEN_GRACE_S    --grace_s
#   WALKGEN_TLS_CERT    --tls_cert       WALKGEN_TLS_KEY    --tls_key
#   WALKGEN_LOG_LEVEL   --log_level      WALKGEN_MAX_BVH_BYTES --max_bvh_bytes
#   WALKGEN_LANES       --lanes          WALKGEN_DEFAULT_SAMPLER --default_sampler
set -eu

case "${1:-}" in
  healthcheck)
    # Probe the port the server listens on, over loopback. With TLS on, the server's own
    # certificate is the trust root, which works when it is valid for 127.0.0.1 (else
    # override HEALTHCHECK, see deploy/README.md).
    listen="${WALKGEN_LISTEN:-0.0.0.0:50051}"
    probe=catalog
    if walkgen --help 2>&1 | grep -qw health; then probe=health; fi
    if [ -n "${WALKGEN_TLS_CERT:-}" ]; then
      exec walkgen --server "127.0.0.1:${listen##*:}" --timeout 4 --quiet \
        --tls-roots "$WALKGEN_TLS_CERT" "$probe" >/dev/null
    fi
    exec walkgen --server "127.0.0.1:${listen##*:}" --timeout 4 --quiet "$probe" >/dev/null
    ;;
  "" | -*) ;;
  *) exec "$@" ;;
esac

# Prepend the environment's flags in reverse so they keep this order and the command
# line's own flags stay last. Values pass through as single arguments (spaces are safe).
for pair in max_bvh_bytes:WALKGEN_MAX_BVH_BYTES log_level:WALKGEN_LOG_LEVEL tls_key:WALKGEN_TLS_KEY tls_cert:WALKGEN_TLS_CERT \
    grace_s:WALKGEN_GRACE_S default_sampler:WALKGEN_DEFAULT_SAMPLER lanes:WALKGEN_LANES threads:WALKGEN_THREADS max_wait_ms:WALKGEN_MAX_WAIT_MS \
    max_queue:WALKGEN_MAX_QUEUE max_batch:WALKGEN_MAX_BATCH \
    metrics_port:WALKGEN_METRICS_PORT model:WALKGEN_MODEL listen:WALKGEN_LISTEN; do
  eval "value=\${${pair#*:}:-}"
  if [ -n "$value" ]; then set -- "--${pair%%:*}=${value}" "$@"; fi
done
exec walkgen-server "$@"
