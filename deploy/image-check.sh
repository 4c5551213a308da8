#!/bin/sh
# Runs inside the walkgen image (deploy/build-image.sh copies it into a throwaway container
# and starts it with `buildah run --isolation chroot --user 10001:10001`), so only what the
# image has: POSIX sh, coreutils, the two binaries and the entrypoint.
#
#   walkgen-image-check N ENTRYPOINT_WORD_1..N HEALTHCHECK_WORDS...
#
# WALKGEN_LISTEN must be a loopback address with a free port (WALKGEN_METRICS_PORT too);
# every other setting is the image's own environment. Prints "RESULT ..." lines for the
# summary; exits non-zero at the first failure.
set -eu

fail() { echo "FAIL: $*" >&2; [ -n "${server_pid:-}" ] && kill -9 "$server_pid" 2>/dev/null; exit 1; }
ms() { date +%s%3N; }

n="$1"; shift
entrypoint=""
i=0
while [ "$i" -lt "$n" ]; do entrypoint="${entrypoint} $1"; shift; i=$((i + 1)); done
# What is left is the HEALTHCHECK command (no word in it has spaces).
health="$*"
port="${WALKGEN_LISTEN##*:}"
work="$(mktemp -d /tmp/walkgen-check.XXXXXX)"

echo "== user: $(id)"
[ "$(id -u)" = 10001 ] || fail "running as uid $(id -u), not 10001"
if touch /opt/walkgen/.write-probe 2>/dev/null; then fail "/opt/walkgen is writable by the image user"; fi
if touch /usr/local/bin/.write-probe 2>/dev/null; then fail "/usr/local/bin is writable by the image user"; fi

echo "== ldd of every ELF file in /usr/local/bin, /usr/local/lib and /opt/walkgen"
elves=0
libs=0
# shellcheck disable=SC2044  # no spaces in these paths
for f in $(find /usr/local/bin /usr/local/lib /opt/walkgen -type f 2>/dev/null); do
  [ "$(head -c 4 "$f" | od -An -c | tr -d ' ')" = '177ELF' ] || continue
  elves=$((elves + 1))
  ldd "$f" >"$work/ldd" 2>&1 || fail "ldd $f: $(cat "$work/ldd")"
  if grep -q 'not found' "$work/ldd"; then grep 'not found' "$work/ldd" >&2; fail "ldd $f: missing libraries"; fi
  c=$(grep -c '=> /' "$work/ldd" || true)
  echo "$f: $c shared libraries, all found"
  libs=$((libs + c))
done
[ "$elves" -ge 2 ] || fail "expected walkgen-server and walkgen, found $elves ELF files"
echo "RESULT ldd: $elves binaries, $libs library references, none missing"

echo "== no build tools in the runtime image"
for t in gcc g++ cc c++ clang cmake make ld as protoc; do
  if command -v "$t" >/dev/null 2>&1; then fail "build tool in the image: $(command -v "$t")"; fi
done
dev="$(dpkg-query -W -f='${Package}\n' | grep -E -- '-dev(:|$)' || true)"
[ -z "$dev" ] || fail "-dev packages in the image: $(echo "$dev" | tr '\n' ' ')"
echo "RESULT packages: $(dpkg-query -W -f='${Package}\n' | wc -l) installed, $(dpkg-query -W -f='${Installed-Size}\n' | awk '{s += $1} END {printf "%.0f", s / 1024}') MiB by dpkg, no -dev package, no compiler"
echo "largest packages (MiB):"
dpkg-query -W -f='${Installed-Size} ${Package}\n' | sort -rn | head -n 12 | awk '{printf "  %6.1f %s\n", $1 / 1024, $2}'
echo "on disk: $(du -sh /usr/lib /usr/share /usr/local/bin /opt/walkgen 2>/dev/null | awk '{printf "%s %s  ", $2, $1}')"

echo "== walkgen-server --help"
# absl's --help exits 1 by design; the text is what matters.
walkgen-server --help >"$work/help" 2>&1 || true
for flag in --model --fast_model --listen --metrics_port --threads --grace_s; do
  grep -q -- "$flag" "$work/help" || fail "walkgen-server --help does not list $flag"
done
head -n 3 "$work/help"
walkgen --help >/dev/null || fail "walkgen --help failed"
echo "RESULT help: walkgen-server --help lists --model, --fast_model, --listen, ...; walkgen --help exits 0"

echo "== models"
ls -l /opt/walkgen/models/
[ -r "$WALKGEN_MODEL" ] || fail "WALKGEN_MODEL=$WALKGEN_MODEL is not readable"
fast_model="$(dirname "$WALKGEN_MODEL")/walkgen-fast.pt"
if [ -r "$fast_model" ]; then fast=1; else fast=0; fi

echo "== HEALTHCHECK ($health) with no server: must fail"
if $health; then fail "the HEALTHCHECK passed with no server running"; fi

echo "== ENTRYPOINT ($entrypoint) with the image's environment"
env | grep '^WALKGEN_' | sort
t0=$(ms)
# shellcheck disable=SC2086
$entrypoint >"$work/server.log" 2>&1 &
server_pid=$!
healthy=""
deadline=$(( $(date +%s) + 180 ))
while [ "$(date +%s)" -lt "$deadline" ]; do
  kill -0 "$server_pid" 2>/dev/null || { cat "$work/server.log" >&2; fail "the server exited during start-up"; }
  if $health; then healthy=1; break; fi
  sleep 0.2
done
[ -n "$healthy" ] || { cat "$work/server.log" >&2; fail "the HEALTHCHECK did not pass within 180 s"; }
t_healthy=$(( $(ms) - t0 ))
cat "$work/server.log"
grep -qi 'model' "$work/server.log" || fail "the server log does not mention the model"
echo "RESULT start: HEALTHCHECK passes $t_healthy ms after the ENTRYPOINT started (model loaded, warmed up)"

cli="walkgen --server 127.0.0.1:$port --timeout 60"
echo "== catalog"
$cli catalog >"$work/catalog" || fail "walkgen catalog failed"
head -n 12 "$work/catalog"

synth() {  # sampler steps out
  t0=$(ms)
  $cli synth --content walk --style elderly --seconds 2 --seed 42 --sampler "$1" --steps "$2" \
    -o "$3" >"$work/synth.log" 2>&1 || { cat "$work/synth.log" >&2; fail "synth --sampler $1 failed"; }
  took=$(( $(ms) - t0 ))
  cat "$work/synth.log"
  head -n 1 "$3" | grep -q '^HIERARCHY' || fail "$3 is not a BVH file"
  frames="$(sed -n 's/^Frames:[[:space:]]*//p' "$3" | tr -d '\r')"
  [ "$frames" = 60 ] || fail "$3 has '$frames' frames, expected 60 (2 s at 30 fps)"
  joints=$(grep -cE '^[[:space:]]*(ROOT|JOINT)' "$3")
  echo "RESULT synth: --sampler $1 --steps $2, 2 s walk: $frames frames, $joints joints, $(wc -c <"$3") bytes BVH, $took ms"
}
echo "== Synthesize (DDIM, 5 steps) over loopback"
synth ddim 5 "$work/ddim.bvh"
if [ "$fast" = 1 ]; then
  echo "== Synthesize (fast, 3 passes: the default)"
  synth fast 3 "$work/fast.bvh"
else
  echo "RESULT synth: --sampler fast not tried: no $fast_model in the image"
fi

# deploy/build-image.sh scrapes /metrics and /healthz from the host meanwhile (no curl here).
sleep 2
echo "== SIGTERM: drain and exit 0"
t0=$(ms)
kill -TERM "$server_pid"
rc=0
wait "$server_pid" || rc=$?
server_pid=""
[ "$rc" = 0 ] || { tail -n 20 "$work/server.log" >&2; fail "the server exited $rc after SIGTERM"; }
echo "RESULT stop: SIGTERM -> exit 0 in $(( $(ms) - t0 )) ms"
if $health; then fail "the HEALTHCHECK still passes after the server stopped"; fi
rm -rf "$work"
echo "OK"
