#!/usr/bin/env bash
# Builds walkgen, starts walkgen-server with the shipped model on localhost:50051 (metrics
# on :9090), waits until it is healthy, generates one demo walk with the CLI and keeps
# serving in the foreground until Ctrl-C.
#
#   scripts/run.sh              build, serve, demo, keep serving
#   scripts/run.sh --demo-only  build, serve, demo, stop the server and exit
#
# Environment: BUILD_DIR (default build), JOBS (default 2), PORT (50051), METRICS_PORT (9090),
# MODEL (models/walkgen.pt), DEMO_TIMEOUT (seconds for the demo request, default 900).
set -euo pipefail

cd "$(dirname "$0")/.."
ROOT=$(pwd)
BUILD_DIR=${BUILD_DIR:-build}
JOBS=${JOBS:-2}
PORT=${PORT:-50051}
METRICS_PORT=${METRICS_PORT:-9090}
MODEL=${MODEL:-models/walkgen.pt}
DEMO_ONLY=0
for arg in "$@"; do
  case "$arg" in
    --demo-only) DEMO_ONLY=1 ;;
    -h|--help) sed -n '2,11p' "$0"; exit 0 ;;
    *) echo "run.sh: unknown argument '$arg' (try --help)" >&2; exit 2 ;;
  esac
done

log() { echo "run.sh: $*" >&2; }

log "installing dependencies (no-op when present)"
scripts/install-deps.sh

if [ ! -f "$MODEL" ]; then
  log "model '$MODEL' not found; train one (see README) or set MODEL=path"
  exit 1
fi

log "configuring and building $BUILD_DIR (Release, -j$JOBS): walkgen-server walkgen"
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release >/dev/null
targets=(--target walkgen-server)
# The CLI is optional for serving; build it when the tree has it.
if [ -f client/CMakeLists.txt ]; then targets+=(--target walkgen); fi
cmake --build "$BUILD_DIR" -j"$JOBS" "${targets[@]}"

SERVER_BIN="$BUILD_DIR/server/walkgen-server"
CLI_BIN="$BUILD_DIR/client/walkgen"

log "starting $SERVER_BIN on localhost:$PORT (metrics :$METRICS_PORT)"
"$SERVER_BIN" --listen "localhost:$PORT" --model "$MODEL" --metrics_port "$METRICS_PORT" &
SERVER_PID=$!

stop_server() {
  if kill -0 "$SERVER_PID" 2>/dev/null; then
    log "stopping the server (graceful)"
    kill -TERM "$SERVER_PID" 2>/dev/null || true
    wait "$SERVER_PID" 2>/dev/null || true
  fi
}
trap stop_server EXIT
trap 'exit 130' INT TERM

healthy() {
  if command -v curl >/dev/null 2>&1; then
    curl -sf "http://localhost:$METRICS_PORT/healthz" >/dev/null 2>&1 && return 0
  fi
  if [ -x "$CLI_BIN" ]; then
    "$CLI_BIN" --server "localhost:$PORT" health >/dev/null 2>&1 && return 0
  fi
  return 1
}

log "waiting for the server to report SERVING"
for _ in $(seq 1 600); do
  if ! kill -0 "$SERVER_PID" 2>/dev/null; then
    log "the server exited during start-up (see its messages above)"
    exit 1
  fi
  if healthy; then break; fi
  sleep 0.2
done
if ! healthy; then
  log "the server did not become healthy within 120 s"
  exit 1
fi
log "server is healthy"

OUT="$ROOT/demo.bvh"
if [ -x "$CLI_BIN" ]; then
  log "demo: walkgen synth --content walk-turn-left --style elderly --seconds 4 --seed 42 -o demo.bvh"
  # DDPM runs all T steps; on a busy 2-core machine that can take minutes, hence the long
  # deadline (the CLI's default is 120 s).
  "$CLI_BIN" --server "localhost:$PORT" --timeout "${DEMO_TIMEOUT:-900}" \
    synth --content walk-turn-left --style elderly --seconds 4 --seed 42 -o "$OUT"
  log "demo walk written to $OUT"
elif command -v grpcurl >/dev/null 2>&1; then
  OUT="$ROOT/demo.json"
  log "demo (grpcurl, the CLI is not built): streaming responses to $OUT"
  grpcurl -plaintext -d '{"content":"walk-turn-left","style":"elderly","seconds":4,"seed":42,"format":{"include_bvh":true}}' \
    "localhost:$PORT" walkgen.v1.WalkGen/Synthesize >"$OUT"
  log "demo responses written to $OUT (the last message's final.bvh is the walk)"
else
  log "note: neither $CLI_BIN nor grpcurl is available; skipping the demo request"
fi

if [ "$DEMO_ONLY" = 1 ]; then
  exit 0
fi
log "serving on localhost:$PORT (metrics: http://localhost:$METRICS_PORT/metrics); Ctrl-C to stop"
wait "$SERVER_PID"
