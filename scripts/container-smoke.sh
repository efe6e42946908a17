#!/usr/bin/env bash
# Build the image and run it as a Docker user would, without a Docker engine, the way this
# workplace requires (DESIGN.md, "Containers on this machine"): buildah and podman with runc,
# vfs storage, chroot isolation, cgroupfs and ulimits below the hard limits, all set in a
# private containers.conf / storage.conf so that podman-compose inherits them.
#   1. builds localhost/microstage-console:dev (the real base image cannot be pulled here:
#      a debootstrap stand-in for python:3.11-slim-bookworm is tagged in its place, slimmed
#      as Debian's slim images are), prints its size and checks that its runtime holds the
#      compiled plant kernel and no numba, llvmlite, SciPy or C compiler;
#   2. runs it on the simulator with a fresh root-owned bind-mounted data directory holding
#      links to /etc/passwd and /usr/local/bin, checks that the entrypoint gave the directory
#      to uid 1000 and neither link's target, and that --user 1000 on a root-owned one is
#      refused with a message naming the path; the time from `podman run` to healthy is
#      printed;
#   3. runs compose.yaml under podman-compose: the console on the GCS emulator, then the
#      `sim` profile.
# Each console is checked for health, token enforcement, a move through the published
# port, the page, the /ws handshake and the proxied 3D view /viser/. Any failure prints the
# log tail and exits 1. Needs root and Debian's buildah podman runc debootstrap.
# Usage: scripts/container-smoke.sh    (SMOKE_SKIP_GCS=1 skips the emulator pair,
#        SMOKE_NO_CACHE=1 builds without the layer cache, to time a cold build)
set -euo pipefail
cd "$(dirname "$0")/.."

IMAGE=localhost/microstage-console:dev
BASE_TAG=docker.io/library/python:3.11-slim-bookworm
ROOTFS=${ROOTFS:-/var/tmp/microstage-standin-rootfs}
PORT=${PORT:-18000}
TOKEN=smoke-$(od -An -N12 -tx1 /dev/urandom | tr -d ' \n')  # the console wants >= 16 characters
PROJECT=microstage-smoke
BUILD_LOG=/var/tmp/microstage-container-build.log
HEALTH_DEADLINE_S=${HEALTH_DEADLINE_S:-120}
BUILD_FLAGS=${SMOKE_NO_CACHE:+--no-cache}
COMPOSE_VENV=/var/tmp/microstage-compose-venv
MIRROR=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
MIRROR=${MIRROR:-http://deb.debian.org/debian}
WORK=$(mktemp -d /var/tmp/microstage-smoke.XXXXXX)
CONTAINERS=()
COMPOSE_UP=false

# --- engine configuration, shared by buildah, podman and podman-compose -------------------
cat >"$WORK/containers.conf" <<'EOF'
[containers]
default_ulimits = ["nofile=1024:1024", "nproc=4096:4096"]
[engine]
cgroup_manager = "cgroupfs"
runtime = "runc"
events_logger = "file"
EOF
cat >"$WORK/storage.conf" <<'EOF'
[storage]
driver = "vfs"
runroot = "/run/containers/storage"
graphroot = "/var/lib/containers/storage"
EOF
export CONTAINERS_CONF=$WORK/containers.conf CONTAINERS_STORAGE_CONF=$WORK/storage.conf

# Without systemd, podman logs an error for each health-check timer it cannot make; the
# script runs the checks itself (wait_healthy), so those lines are noise.
podman() {
  command podman "$@" 2> >(grep -v 'unable to get systemd connection' >&2)
}

log_tail() {
  local cid
  for cid in "$@"; do
    echo "---- log tail of $(podman inspect --format '{{.Name}}' "$cid" 2>/dev/null || echo "$cid")" >&2
    podman logs --tail 40 "$cid" 2>&1 | sed 's/^/    /' >&2 || true
  done
}

fail() {
  echo "container smoke: FAIL: $*" >&2
  exit 1
}

cleanup() {
  local cid
  if $COMPOSE_UP; then
    compose --profile sim down -v >/dev/null 2>&1 || true
  fi
  for cid in "${CONTAINERS[@]}"; do
    podman rm -f "$cid" >/dev/null 2>&1 || true
  done
  rm -rf "$WORK"
}
trap cleanup EXIT

compose() {
  "$COMPOSE" -p "$PROJECT" -f compose.yaml "$@"
}

# --- tools -------------------------------------------------------------------------------
find_compose() {
  if command -v podman-compose >/dev/null && podman-compose --help 2>&1 | grep -q -- --profile; then
    COMPOSE=$(command -v podman-compose)
  else
    if [ ! -x "$COMPOSE_VENV/bin/podman-compose" ]; then
      echo "== podman-compose from PyPI into $COMPOSE_VENV (Debian's 1.0.3 has no profiles)"
      python3 -m venv "$COMPOSE_VENV"
      "$COMPOSE_VENV/bin/pip" install --quiet 'podman-compose==1.6.0'
    fi
    COMPOSE=$COMPOSE_VENV/bin/podman-compose
  fi
}

standin_base() {
  podman image exists "$BASE_TAG" && return
  if [ ! -x "$ROOTFS/usr/bin/python3" ]; then
    echo "== debootstrap a bookworm stand-in for $BASE_TAG (the real image is not pulled here)"
    debootstrap --variant=minbase --include=python3,python3-pip,python3-venv,ca-certificates \
      bookworm "$ROOTFS" "$MIRROR" >/dev/null
  fi
  # Behave like the official image: `python` on PATH, and pip may install. Like Debian's
  # slim images it carries no package lists or archives, documentation or translations.
  ln -sf python3 "$ROOTFS/usr/bin/python"
  rm -f "$ROOTFS"/usr/lib/python3.*/EXTERNALLY-MANAGED
  rm -rf "$ROOTFS"/var/cache/apt/* "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/usr/share/doc/* \
    "$ROOTFS"/usr/share/man/* "$ROOTFS"/usr/share/info/*
  find "$ROOTFS/usr/share/locale" -mindepth 1 -maxdepth 1 ! -name locale.alias -exec rm -rf {} +
  tar -C "$ROOTFS" -c . | podman import - "$BASE_TAG" >/dev/null
}

build_image() {
  local t0=$SECONDS
  echo "== build $IMAGE (log: $BUILD_LOG)"
  # shellcheck disable=SC2086 # BUILD_FLAGS is a list of flags
  buildah bud --format docker --layers --pull=never --isolation chroot $BUILD_FLAGS \
    -v /etc/ssl/certs/ca-certificates.crt:/etc/ssl/certs/ca-certificates.crt:ro \
    -t "$IMAGE" . >"$BUILD_LOG" 2>&1 || { tail -30 "$BUILD_LOG" >&2; fail "build"; }
  echo "   built in $((SECONDS - t0)) s"
  local size base
  size=$(podman image inspect --format '{{.Size}}' "$IMAGE")
  base=$(podman image inspect --format '{{.Size}}' "$BASE_TAG")
  echo "   image size $((size / 1000000)) MB: the stand-in base $((base / 1000000)) MB," \
    "ours $(((size - base) / 1000000)) MB"
}

# The runtime imports the compiled kernel and carries nothing that would compile it.
check_runtime() {
  local out
  echo "== the runtime's contents"
  out=$(podman run --rm "$IMAGE" python -c '
import importlib.util as u, shutil
from sim.plant import SimulatedStage, bind
SimulatedStage()
extra = [m for m in ("numba", "llvmlite", "scipy") if u.find_spec(m)] + [
    c for c in ("cc", "gcc") if shutil.which(c)]
print(bind().backend, " ".join(extra) or "-")' 2>&1) || fail "the runtime cannot bind the kernel: $out"
  [ "$out" = "aot -" ] || fail "expected the compiled kernel and nothing to compile it; got: $out"
  echo "   plant kernel: ahead-of-time extension; numba, llvmlite, scipy, cc: absent"
}

# --- checks ------------------------------------------------------------------------------
# Wait until the image's own HEALTHCHECK passes (podman runs it on request: no systemd here).
# $2: when the container was started ($EPOCHREALTIME), for the time to healthy.
wait_healthy() {
  local cid=$1 started=${2:-$EPOCHREALTIME} t0=$SECONDS state
  while ((SECONDS - t0 < HEALTH_DEADLINE_S)); do
    state=$(podman inspect --format '{{.State.Status}}' "$cid")
    [ "$state" = running ] || { log_tail "$cid"; fail "container $cid is $state, not running"; }
    if podman healthcheck run "$cid" >/dev/null 2>&1; then
      echo "   healthy $(awk -v a="$started" -v b="$EPOCHREALTIME" 'BEGIN {printf "%.1f", b - a}') s after start"
      return
    fi
    sleep 0.2
  done
  log_tail "$cid"
  fail "health never came up within $HEALTH_DEADLINE_S s"
}

http_code() {
  curl -s -o "$WORK/body" -w '%{http_code}' --max-time 10 "$@" || true
}

expect_code() {
  local want=$1 what=$2 got
  shift 2
  got=$(http_code "$@")
  [ "$got" = "$want" ] || fail "$what: HTTP $got, expected $want: $(head -c 300 "$WORK/body")"
  echo "   $what: HTTP $got"
}

# The HTTP status of a websocket upgrade of $1 (101 when accepted).
ws_handshake() {
  curl -s -o /dev/null -D - --max-time 3 --http1.1 "$@" \
    -H 'Connection: Upgrade' -H 'Upgrade: websocket' -H 'Sec-WebSocket-Version: 13' \
    -H 'Sec-WebSocket-Key: c21va2UtdGVzdC1ub25jZQ==' 2>/dev/null | awk 'NR == 1 {print $2}' || true
}

check_console() {
  local base=$1 stage=$2 cid=$3 auth="Authorization: Bearer $TOKEN" code
  expect_code 200 "GET /api/health with the token" -H "$auth" "$base/api/health"
  grep -q '"status":"ok"' "$WORK/body" && grep -q "\"stage\":\"$stage\"" "$WORK/body" ||
    { log_tail "$cid"; fail "health is not ok on the $stage stage: $(cat "$WORK/body")"; }
  expect_code 401 "GET /api/state without it" "$base/api/state"
  expect_code 401 "GET /api/state with a wrong one" -H "Authorization: Bearer wrong" "$base/api/state"
  expect_code 200 "POST /api/move (2, 1 µm, -300 µrad)" -H "$auth" -H 'content-type: application/json' \
    -d '{"x_um": 2, "y_um": 1, "gamma_urad": -300, "wait": true}' "$base/api/move"
  echo "     $(head -c 160 "$WORK/body")"
  expect_code 200 "GET / (the page)" -H "$auth" "$base/"
  grep -qi '<html' "$WORK/body" || fail "/ is not an HTML page"
  expect_code 200 "GET /viser/ (the proxied 3D view)" -H "$auth" "$base/viser/"
  grep -qi '<html' "$WORK/body" || fail "/viser/ is not an HTML page"
  code=$(ws_handshake -H "$auth" "$base/ws")
  [ "$code" = 101 ] || fail "/ws handshake with the token: HTTP ${code:-none}, expected 101"
  echo "   /ws handshake with the token: HTTP $code"
  code=$(ws_handshake "$base/ws")
  [ -n "$code" ] && [ "$code" != 101 ] || fail "/ws without the token: HTTP ${code:-none}, expected a refusal"
  echo "   /ws handshake without it: HTTP $code (refused)"
}

# --- 1 and 2: a plain run -----------------------------------------------------------------
run_plain() {
  local data=$WORK/data refused=$WORK/refused cid t0 out rc owners
  mkdir -m 0755 "$data" "$refused"
  chown 0:0 "$data" "$refused"
  # The attack on the entrypoint: links, in a root-owned volume, to files of the container.
  ln -s /etc/passwd "$data/passwd"
  ln -s /usr/local/bin "$data/bin"
  echo "== run on the simulator, data bind-mounted from a root-owned $data, on 127.0.0.1:$PORT"
  t0=$EPOCHREALTIME
  cid=$(podman run -d -e MICROSTAGE_TOKEN="$TOKEN" -v "$data:/home/stage/data" \
    -p "127.0.0.1:$PORT:8000" "$IMAGE")
  CONTAINERS+=("$cid")
  wait_healthy "$cid" "$t0"
  check_console "http://127.0.0.1:$PORT" sim "$cid"
  [ "$(stat -c %u "$data")" = 1000 ] || fail "the entrypoint left $data owned by $(stat -c %u "$data")"
  owners=$(podman exec "$cid" stat -c %u /etc/passwd /usr/local/bin | tr '\n' ' ')
  [ "$owners" = "0 0 " ] || fail "links in the volume handed their targets over: uids $owners"
  echo "   /etc/passwd and /usr/local/bin, linked from the volume, still root's"
  [ -n "$(ls -A "$data")" ] || fail "nothing was written to the data directory"
  echo "   data directory now uid 1000, holds: $(ls "$data" | tr '\n' ' ')"
  ps_user=$(podman top "$cid" user | awk 'NR == 2 {print $1}')
  [ "$ps_user" != root ] || fail "the console runs as root"
  echo "   console process runs as: $ps_user"
  podman rm -f "$cid" >/dev/null

  echo "== run without MICROSTAGE_TOKEN: the console prints a generated one"
  cid=$(podman run -d -p "127.0.0.1:$PORT:8000" "$IMAGE")
  CONTAINERS+=("$cid")
  wait_healthy "$cid"  # the probe has no token: a 401 counts as alive
  generated=$(podman logs "$cid" 2>&1 | sed -n 's/.*?token=\([A-Za-z0-9_-]*\).*/\1/p' | head -1)
  [ -n "$generated" ] || { log_tail "$cid"; fail "no generated token in the log"; }
  expect_code 401 "GET /api/state without it" "http://127.0.0.1:$PORT/api/state"
  expect_code 200 "GET /api/state with the printed one (${#generated} characters)" \
    -H "Authorization: Bearer $generated" "http://127.0.0.1:$PORT/api/state"
  podman rm -f "$cid" >/dev/null

  echo "== run as --user 1000 on a root-owned data directory: refused at once"
  rc=0
  out=$(podman run --rm --user 1000:1000 -v "$refused:/home/stage/data" "$IMAGE" 2>&1) || rc=$?
  [ "$rc" = 1 ] && grep -q '/home/stage/data is not writable' <<<"$out" ||
    fail "expected exit 1 naming the path, got $rc: $out"
  echo "   exit $rc: $(grep -m1 '^microstage' <<<"$out")"
}

# --- 3: compose -----------------------------------------------------------------------------
compose_service() {
  podman ps -q --filter "label=io.podman.compose.project=$PROJECT" \
    --filter "label=com.docker.compose.service=$1"
}

run_compose() {
  local profile_args=("$@") service=console stage=gcs cid
  if [ "${profile_args[*]}" = "--profile sim" ]; then
    service=console-sim stage=sim
  fi
  echo "== ${COMPOSE##*/} ${profile_args[*]} up $service (port $((PORT + 1)))"
  COMPOSE_UP=true
  CONSOLE_PORT=$((PORT + 1)) MICROSTAGE_TOKEN=$TOKEN compose "${profile_args[@]}" up -d "$service" \
    >"$WORK/compose.log" 2>&1 || { tail -30 "$WORK/compose.log" >&2; fail "compose up"; }
  cid=$(compose_service "$service")
  [ -n "$cid" ] || { tail -30 "$WORK/compose.log" >&2; fail "no $service container"; }
  wait_healthy "$cid"
  check_console "http://127.0.0.1:$((PORT + 1))" "$stage" "$cid"
  compose --profile sim down -v >/dev/null 2>&1
  COMPOSE_UP=false
}

find_compose
standin_base
build_image
check_runtime
run_plain
if [ "${SMOKE_SKIP_GCS:-0}" = 1 ]; then
  echo "== SMOKE_SKIP_GCS=1: the emulator pair is not run"
else
  run_compose
fi
run_compose --profile sim
echo "container smoke: OK"
