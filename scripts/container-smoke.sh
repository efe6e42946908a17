#!/usr/bin/env bash
# Build the Dockerfile and run the demo container without a Docker engine, as this
# workplace requires (DESIGN.md, "Containers on this machine"): buildah + podman + runc,
# vfs storage, chroot isolation, cgroupfs. The real base image cannot be pulled here, so a
# stand-in for python:3.11-slim-bookworm is made with debootstrap and `podman import`.
# Needs root and Debian's buildah podman runc debootstrap. Usage: scripts/container-smoke.sh
set -euo pipefail
cd "$(dirname "$0")/.."

BASE_TAG=docker.io/library/python:3.11-slim-bookworm
IMAGE=localhost/microstage-console:dev
ROOTFS=${ROOTFS:-/var/tmp/microstage-standin-rootfs}
PORT=${PORT:-18000}
TOKEN=smoke-$RANDOM$RANDOM
MIRROR=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)
MIRROR=${MIRROR:-http://deb.debian.org/debian}
PODMAN=(podman --storage-driver vfs --cgroup-manager cgroupfs --runtime runc)

if ! "${PODMAN[@]}" image exists "$BASE_TAG"; then
  if [ ! -x "$ROOTFS/usr/bin/python3" ]; then
    echo "== debootstrap a bookworm stand-in for $BASE_TAG (the real image is not pulled here)"
    debootstrap --variant=minbase --include=python3,python3-pip,python3-venv,ca-certificates \
      bookworm "$ROOTFS" "$MIRROR" >/dev/null
  fi
  # Make the stand-in behave like the official image: `python` on PATH, pip may install.
  ln -sf python3 "$ROOTFS/usr/bin/python"
  rm -f "$ROOTFS"/usr/lib/python3.*/EXTERNALLY-MANAGED
  tar -C "$ROOTFS" -c . | "${PODMAN[@]}" import - "$BASE_TAG" >/dev/null
fi

echo "== build $IMAGE"
buildah --storage-driver vfs bud --format docker --pull=never --isolation chroot \
  -v /etc/ssl/certs/ca-certificates.crt:/etc/ssl/certs/ca-certificates.crt:ro \
  -t "$IMAGE" . >/tmp/microstage-container-build.log 2>&1 \
  || { tail -30 /tmp/microstage-container-build.log; exit 1; }

echo "== run it on 127.0.0.1:$PORT"
cid=$("${PODMAN[@]}" run -d --ulimit nofile=1024:1024 --ulimit nproc=4096:4096 -e MICROSTAGE_TOKEN="$TOKEN" \
  -p "127.0.0.1:$PORT:8000" "$IMAGE")
trap '"${PODMAN[@]}" rm -f "$cid" >/dev/null 2>&1 || true' EXIT
for _ in $(seq 60); do
  if curl -fsS -H "Authorization: Bearer $TOKEN" "http://127.0.0.1:$PORT/api/health" >/tmp/microstage-health.json 2>/dev/null; then
    break
  fi
  sleep 1
done
"${PODMAN[@]}" logs "$cid" 2>&1 | tail -5
cat /tmp/microstage-health.json; echo
status=$(curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:$PORT/api/state")
echo "unauthenticated /api/state -> $status (expected 401)"
curl -fsS -H "Authorization: Bearer $TOKEN" -H 'content-type: application/json' \
  -d '{"x_um": 2, "y_um": 1, "gamma_urad": -300, "wait": true}' "http://127.0.0.1:$PORT/api/move"
echo
[ "$status" = 401 ] && grep -q '"ok"' /tmp/microstage-health.json && echo "container smoke: OK"
