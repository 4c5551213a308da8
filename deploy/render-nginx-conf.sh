#!/usr/bin/env bash
# Renders deploy/nginx.conf.template into a complete nginx.conf on stdout.
# Used by the compose load balancer and by deploy/local-cluster.sh, so both run the same
# configuration. Only the template's own placeholders are replaced (pure bash, no envsubst
# needed); nginx's $variables pass through.
#
#   render-nginx-conf.sh --upstream HOST:PORT [--upstream HOST:PORT ...]
#                        [--listen ADDR:PORT] [--state-dir DIR] [--workers N|auto]
#                        [--template FILE]
# Defaults come from the environment: NGINX_LISTEN (0.0.0.0:50051), NGINX_STATE_DIR
# (/tmp/nginx), NGINX_WORKERS (auto), WALKGEN_UPSTREAM_HOSTS (comma or space separated
# HOST:PORT list; used when no --upstream is given).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
template="${here}/nginx.conf.template"
listen="${NGINX_LISTEN:-0.0.0.0:50051}"
state_dir="${NGINX_STATE_DIR:-/tmp/nginx}"
workers="${NGINX_WORKERS:-auto}"
upstreams=()

die() { echo "render-nginx-conf: $*" >&2; exit 2; }

while [ $# -gt 0 ]; do
  case "$1" in
    --upstream) [ $# -ge 2 ] || die "--upstream needs HOST:PORT"; upstreams+=("$2"); shift 2 ;;
    --listen) [ $# -ge 2 ] || die "--listen needs a value"; listen="$2"; shift 2 ;;
    --state-dir) [ $# -ge 2 ] || die "--state-dir needs a value"; state_dir="$2"; shift 2 ;;
    --workers) [ $# -ge 2 ] || die "--workers needs a value"; workers="$2"; shift 2 ;;
    --template) [ $# -ge 2 ] || die "--template needs a value"; template="$2"; shift 2 ;;
    -h|--help) sed -n '2,14p' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) die "unknown argument '$1'" ;;
  esac
done

if [ ${#upstreams[@]} -eq 0 ] && [ -n "${WALKGEN_UPSTREAM_HOSTS:-}" ]; then
  read -r -a upstreams <<<"${WALKGEN_UPSTREAM_HOSTS//,/ }"
fi
[ ${#upstreams[@]} -gt 0 ] || die "no upstream given (--upstream HOST:PORT or WALKGEN_UPSTREAM_HOSTS)"
[ -r "$template" ] || die "template '$template' not readable"
[[ "$workers" =~ ^([1-9][0-9]*|auto)$ ]] || die "--workers must be a positive number or 'auto', got '$workers'"
re_listen='^([^[:space:];]+:)?[0-9]+$'
re_path='^/[^[:space:];]*$'
re_hostport='^[^[:space:];]+:[0-9]+$'
[[ "$listen" =~ $re_listen ]] || die "--listen must be PORT or ADDR:PORT, got '$listen'"
[[ "$state_dir" =~ $re_path ]] || die "--state-dir must be an absolute path without spaces, got '$state_dir'"

server_lines=""
for u in "${upstreams[@]}"; do
  [[ "$u" =~ $re_hostport ]] || die "upstream must be HOST:PORT, got '$u'"
  # Passive health: after one failed connect a replica sits out 5 s before nginx tries it
  # again (open-source nginx has no active health checks).
  server_lines+="server ${u} max_fails=1 fail_timeout=5s;"$'\n    '
done

server_lines="${server_lines%$'\n    '}"

# The single quotes are the point: these are literal placeholders, not expansions.
# shellcheck disable=SC2016
{
conf="$(<"$template")"
conf="${conf//'${NGINX_LISTEN}'/$listen}"
conf="${conf//'${NGINX_STATE_DIR}'/$state_dir}"
conf="${conf//'${NGINX_WORKERS}'/$workers}"
conf="${conf//'${WALKGEN_UPSTREAMS}'/$server_lines}"
}
re_left='[$][{](NGINX|WALKGEN)_[A-Z_]+[}]'
if [[ "$conf" =~ $re_left ]]; then
  die "template has a placeholder this script does not fill: ${BASH_REMATCH[0]}"
fi
printf '%s\n' "$conf"
