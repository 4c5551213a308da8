#!/usr/bin/env bash
# A walkgen cluster on loopback: N walkgen-server replicas behind nginx, configured from the
# same deploy/nginx.conf.template that the compose file uses. For trying the load balancer
# without a container engine, and for the integration test in tests/deploy/.
#
#   local-cluster.sh start [--replicas N] [--model PATH] [--bin BUILD_DIR] [--dir STATEDIR]
#                          [--base-port P] [--threads T] [--grace-s S] [--timeout S]
#                          [--nginx PATH] [--server-arg ARG]...
#   local-cluster.sh stop   --dir STATEDIR [--grace-s S]
#   local-cluster.sh status --dir STATEDIR
#
# start: launches the replicas on 127.0.0.1 (ports from --base-port upwards: nginx on P,
#   replicas on P+1..P+N, their metrics on P+N+1..P+2N; without --base-port free ports are
#   picked), waits until every replica answers through the CLI and then until nginx does,
#   and writes STATEDIR/env (shell syntax, lists comma separated):
#     STATE_DIR NGINX_PORT NGINX_PID REPLICAS REPLICA_PORTS REPLICA_PIDS METRICS_PORTS PIDS
#   Logs: STATEDIR/replica-<i>.log, STATEDIR/nginx.log. On failure everything it started is
#   stopped again and it exits non-zero with the log tails. Works as root and as a normal user
#   (nginx gets its own prefix, pid file and temp folders under STATEDIR/nginx).
# stop: SIGTERM to every pid in STATEDIR/env (the servers drain for --grace-s), SIGKILL to
#   whatever is still alive after grace + 5 s; only pids whose command line is still
#   walkgen-server or nginx are signalled, so a stale env file cannot hit a reused pid.
# Defaults: --replicas 2, --model models/walkgen.pt, --bin build (relative to the repository
#   root), --dir a new mktemp folder, --threads 1, --grace-s 5, --timeout 180. The readiness
#   probe is `walkgen health` when the CLI has it, else `walkgen catalog`.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "${here}/.." && pwd)"

die() { echo "local-cluster: $*" >&2; exit 2; }
log() { echo "local-cluster: $*" >&2; }

usage() { sed -n '2,25p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }

# --- helpers ---------------------------------------------------------------------------

is_uint() { [[ "$1" =~ ^[0-9]+$ ]]; }

# A port nothing listens on right now. Binding port 0 asks the kernel; there is a small race
# until the server binds it, acceptable for a local cluster.
free_port() {
  if command -v python3 >/dev/null 2>&1; then
    python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
    return
  fi
  local p
  for _ in $(seq 1 100); do
    p=$((20000 + RANDOM % 40000))
    if ! (exec 3<>"/dev/tcp/127.0.0.1/${p}") 2>/dev/null; then echo "$p"; return; fi
  done
  die "no free port found"
}

port_in_use() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }

alive() { kill -0 "$1" 2>/dev/null; }

# True if pid $1 still runs one of our programs (guards against pid reuse).
ours() {
  local cmd
  cmd="$(tr '\0' ' ' <"/proc/$1/cmdline" 2>/dev/null || true)"
  [[ "$cmd" == *walkgen-server* || "$cmd" == *nginx* ]]
}

# Runs the CLI's readiness probe against 127.0.0.1:$1 once.
probe() {
  local port="$1"
  timeout 10 "$cli" --server "127.0.0.1:${port}" --timeout 3 "$probe_cmd" >/dev/null 2>&1
}

tail_logs() {
  local f
  for f in "$dir"/replica-*.log "$dir"/nginx.log; do
    [ -f "$f" ] || continue
    echo "----- ${f} (last 20 lines)" >&2
    tail -n 20 "$f" >&2
  done
}

join_by_comma() { local IFS=,; echo "$*"; }

write_env() {
  local tmp="${dir}/env.tmp"
  {
    echo "STATE_DIR=${dir}"
    echo "NGINX_PORT=${nginx_port}"
    echo "NGINX_PID=${nginx_pid}"
    echo "REPLICAS=${replicas}"
    echo "REPLICA_PORTS=$(join_by_comma "${replica_ports[@]}")"
    echo "REPLICA_PIDS=$(join_by_comma "${replica_pids[@]}")"
    echo "METRICS_PORTS=$(join_by_comma "${metrics_ports[@]}")"
    local all=("${replica_pids[@]}")
    [ -n "$nginx_pid" ] && all=("$nginx_pid" "${all[@]}")
    echo "PIDS=$(join_by_comma "${all[@]}")"
  } >"$tmp"
  mv "$tmp" "${dir}/env"
}

read_env() {
  [ -f "${dir}/env" ] || die "no ${dir}/env: no cluster started there (or already stopped)"
  # shellcheck disable=SC1091
  . "${dir}/env"
}

stop_pids() {  # stop_pids GRACE PID...
  local grace="$1"; shift
  local p pids=()
  for p in "$@"; do
    [ -n "$p" ] || continue
    if alive "$p" && ours "$p"; then kill -TERM "$p" 2>/dev/null || true; pids+=("$p"); fi
  done
  local deadline=$((SECONDS + grace + 5))
  for p in "${pids[@]}"; do
    while alive "$p" && [ $SECONDS -lt $deadline ]; do sleep 0.1; done
    if alive "$p" && ours "$p"; then
      log "pid ${p} still running after $((grace + 5)) s, sending SIGKILL"
      kill -KILL "$p" 2>/dev/null || true
    fi
  done
  # Reap our own children so they do not linger as zombies while this shell lives.
  wait "${pids[@]}" 2>/dev/null || true
}

# --- subcommands -----------------------------------------------------------------------

cmd_start() {
  replicas=2
  model="${repo}/models/walkgen.pt"
  bin="${repo}/build"
  dir=""
  base_port=""
  threads=1
  grace=5
  ready_timeout=180
  nginx_bin=""
  server_args=()
  while [ $# -gt 0 ]; do
    case "$1" in
      --replicas) replicas="${2:?--replicas needs a value}"; shift 2 ;;
      --model) model="${2:?--model needs a path}"; shift 2 ;;
      --bin) bin="${2:?--bin needs a build folder}"; shift 2 ;;
      --dir) dir="${2:?--dir needs a folder}"; shift 2 ;;
      --base-port) base_port="${2:?--base-port needs a value}"; shift 2 ;;
      --threads) threads="${2:?--threads needs a value}"; shift 2 ;;
      --grace-s) grace="${2:?--grace-s needs a value}"; shift 2 ;;
      --timeout) ready_timeout="${2:?--timeout needs a value}"; shift 2 ;;
      --nginx) nginx_bin="${2:?--nginx needs a path}"; shift 2 ;;
      --server-arg) server_args+=("${2:?--server-arg needs a value}"); shift 2 ;;
      -h|--help) usage; exit 0 ;;
      *) die "start: unknown argument '$1' (see --help)" ;;
    esac
  done

  if ! is_uint "$replicas" || [ "$replicas" -lt 1 ]; then
    die "--replicas must be a positive number, got '$replicas'"
  fi
  if ! is_uint "$threads" || [ "$threads" -lt 1 ]; then
    die "--threads must be a positive number, got '$threads'"
  fi
  is_uint "$grace" || die "--grace-s must be a number of seconds, got '$grace'"
  is_uint "$ready_timeout" || die "--timeout must be a number of seconds, got '$ready_timeout'"
  if [ -n "$base_port" ]; then
    if ! is_uint "$base_port" || [ "$base_port" -lt 1 ] || [ $((base_port + 2 * replicas)) -gt 65535 ]; then
      die "--base-port must leave room for $((2 * replicas + 1)) ports below 65536, got '$base_port'"
    fi
  fi
  [ -r "$model" ] || die "--model '${model}' is not a readable file"
  model="$(cd "$(dirname "$model")" && pwd)/$(basename "$model")"
  server="${bin}/server/walkgen-server"
  cli="${bin}/client/walkgen"
  [ -x "$server" ] || die "no server binary at ${server} (build it or pass --bin BUILD_DIR)"
  [ -x "$cli" ] || die "no CLI binary at ${cli} (build it or pass --bin BUILD_DIR)"
  if [ -z "$nginx_bin" ]; then
    nginx_bin="$(command -v nginx || true)"
    [ -n "$nginx_bin" ] || { [ -x /usr/sbin/nginx ] && nginx_bin=/usr/sbin/nginx; }
  fi
  if [ -z "$nginx_bin" ] || [ ! -x "$nginx_bin" ]; then
    die "nginx not found (apt-get install nginx-light, or --nginx PATH)"
  fi

  # The CLI's `health` subcommand checks grpc.health.v1 (SERVING only after warm-up);
  # older CLIs only have `catalog`.
  probe_cmd=catalog
  if "$cli" --help 2>&1 | grep -qE '(^|[^-[:alnum:]])health([^-[:alnum:]]|$)'; then probe_cmd=health; fi

  if [ -z "$dir" ]; then
    dir="$(mktemp -d "${TMPDIR:-/tmp}/walkgen-cluster.XXXXXX")"
  else
    mkdir -p "$dir"
    dir="$(cd "$dir" && pwd)"
    if [ -f "${dir}/env" ]; then
      # shellcheck disable=SC1091,SC2153
      (. "${dir}/env"; IFS=,; for p in $PIDS; do alive "$p" && ours "$p" && exit 1; done; exit 0) ||
        die "${dir} already holds a running cluster; stop it first"
      rm -f "${dir}/env"
    fi
  fi
  # As root, nginx workers run as nobody and must be able to reach their temp folders.
  chmod 755 "$dir"

  replica_ports=(); metrics_ports=(); replica_pids=()
  nginx_pid=""
  if [ -n "$base_port" ]; then
    nginx_port="$base_port"
    for i in $(seq 1 "$replicas"); do
      replica_ports+=($((base_port + i)))
      metrics_ports+=($((base_port + replicas + i)))
    done
    for p in "$nginx_port" "${replica_ports[@]}" "${metrics_ports[@]}"; do
      port_in_use "$p" && die "port ${p} (from --base-port ${base_port}) is already in use"
    done
  else
    nginx_port="$(free_port)"
    for _ in $(seq 1 "$replicas"); do
      replica_ports+=("$(free_port)")
      metrics_ports+=("$(free_port)")
    done
  fi

  # From here on, anything that goes wrong stops what was started.
  trap 'log "start failed; stopping what was started"; tail_logs; stop_pids "$grace" "$nginx_pid" "${replica_pids[@]}"; rm -f "${dir}/env"' ERR
  set -E

  for i in $(seq 1 "$replicas"); do
    local port="${replica_ports[$((i - 1))]}" mport="${metrics_ports[$((i - 1))]}"
    "$server" --listen="127.0.0.1:${port}" --model="$model" --metrics_port="$mport" \
      --threads="$threads" --grace_s="$grace" "${server_args[@]}" \
      </dev/null >"${dir}/replica-${i}.log" 2>&1 &
    replica_pids+=($!)
  done
  write_env

  local deadline=$((SECONDS + ready_timeout))
  for i in $(seq 1 "$replicas"); do
    local port="${replica_ports[$((i - 1))]}" pid="${replica_pids[$((i - 1))]}"
    until probe "$port"; do
      alive "$pid" || { log "replica ${i} (pid ${pid}) exited during start-up"; false; }
      [ $SECONDS -lt $deadline ] || { log "replica ${i} not ready after ${ready_timeout} s"; false; }
      sleep 0.5
    done
  done

  mkdir -p "${dir}/nginx"
  chmod 755 "${dir}/nginx"
  upstream_args=()
  for port in "${replica_ports[@]}"; do upstream_args+=(--upstream "127.0.0.1:${port}"); done
  "${here}/render-nginx-conf.sh" "${upstream_args[@]}" --listen "127.0.0.1:${nginx_port}" \
    --state-dir "${dir}/nginx" --workers 1 >"${dir}/nginx/nginx.conf"
  "$nginx_bin" -t -q -p "${dir}/nginx" -c "${dir}/nginx/nginx.conf" -e stderr \
    >"${dir}/nginx.log" 2>&1 || { log "nginx rejected ${dir}/nginx/nginx.conf"; false; }
  "$nginx_bin" -p "${dir}/nginx" -c "${dir}/nginx/nginx.conf" -e stderr \
    </dev/null >>"${dir}/nginx.log" 2>&1 &
  nginx_pid=$!
  write_env
  until probe "$nginx_port"; do
    alive "$nginx_pid" || { log "nginx (pid ${nginx_pid}) exited during start-up"; false; }
    [ $SECONDS -lt $deadline ] || { log "nginx not answering after ${ready_timeout} s"; false; }
    sleep 0.2
  done
  trap - ERR

  echo "walkgen local cluster ready (state: ${dir})"
  echo "  nginx      127.0.0.1:${nginx_port}  pid ${nginx_pid}"
  for i in $(seq 1 "$replicas"); do
    echo "  replica ${i}  127.0.0.1:${replica_ports[$((i - 1))]}  pid ${replica_pids[$((i - 1))]}  metrics :${metrics_ports[$((i - 1))]}"
  done
  echo "  try: ${cli} --server 127.0.0.1:${nginx_port} catalog"
  echo "  stop: $0 stop --dir ${dir}"
}

cmd_stop() {
  dir=""
  grace=10
  while [ $# -gt 0 ]; do
    case "$1" in
      --dir) dir="${2:?--dir needs a folder}"; shift 2 ;;
      --grace-s) grace="${2:?--grace-s needs a value}"; shift 2 ;;
      -h|--help) usage; exit 0 ;;
      *) die "stop: unknown argument '$1'" ;;
    esac
  done
  [ -n "$dir" ] || die "stop needs --dir STATEDIR"
  is_uint "$grace" || die "--grace-s must be a number of seconds, got '$grace'"
  read_env
  local pids
  IFS=, read -r -a pids <<<"$PIDS"
  stop_pids "$grace" "${pids[@]}"
  mv "${dir}/env" "${dir}/env.stopped"
  echo "walkgen local cluster in ${dir} stopped"
}

cmd_status() {
  dir=""
  while [ $# -gt 0 ]; do
    case "$1" in
      --dir) dir="${2:?--dir needs a folder}"; shift 2 ;;
      *) die "status: unknown argument '$1'" ;;
    esac
  done
  [ -n "$dir" ] || die "status needs --dir STATEDIR"
  read_env
  cat "${dir}/env"
  local pids p down=0
  IFS=, read -r -a pids <<<"$PIDS"
  for p in "${pids[@]}"; do
    if alive "$p" && ours "$p"; then echo "pid ${p}: running"; else echo "pid ${p}: not running"; down=1; fi
  done
  return $down
}

[ $# -ge 1 ] || { usage; exit 2; }
sub="$1"; shift
case "$sub" in
  start) cmd_start "$@" ;;
  stop) cmd_stop "$@" ;;
  status) cmd_status "$@" ;;
  -h|--help|help) usage ;;
  *) die "unknown subcommand '${sub}' (start, stop, status)" ;;
esac
