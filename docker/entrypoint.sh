#!/bin/sh
# Entrypoint of the microstage-console image, as the official database images do it:
# started as root (the image's default), it gives the data directory to the runtime user
# (a fresh Docker volume or a bind mount Docker created is root-owned) and re-executes
# itself without root; started as any other user (docker run --user, Kubernetes
# runAsUser) it checks the data directory is writable and, if not, stops at once naming
# the path and the fix instead of failing later inside SQLite.
# A command that is not `microstage ...` (a debugging shell) runs unchanged.
set -eu

STAGE_UID=${STAGE_UID:-1000}
STAGE_GID=${STAGE_GID:-1000}

# The subcommand: the first argument after `microstage` that is not an option.
subcommand() {
  shift
  for arg in "$@"; do
    case $arg in
      -*) ;;
      *) echo "$arg"; return ;;
    esac
  done
}

# The data directory `microstage serve` will use: --data-dir, else MICROSTAGE_DATA_DIR.
data_dir() {
  dir=${MICROSTAGE_DATA_DIR:-data}
  while [ $# -gt 0 ]; do
    case $1 in
      --data-dir) [ $# -gt 1 ] && dir=$2 ;;
      --data-dir=*) dir=${1#--data-dir=} ;;
    esac
    shift
  done
  echo "$dir"
}

# Root only: create the directory and chown what is not the runtime user's yet (a large
# store already owned is not rewritten at every start), never following a link: a link in
# a root-owned volume to /etc/passwd must not hand its target over (own_data_dir.py, which
# refuses, naming it, a directory it cannot own safely). A chown the kernel denies
# (root-squashed NFS, rootless engine) is left for the unprivileged check below to explain.
own_data_dir() {
  python3 -I -S "$(dirname "$0")/own_data_dir.py" "$1" "$STAGE_UID" "$STAGE_GID" || exit 1
}

refuse_unwritable() {
  dir=$1
  [ -d "$dir" ] || mkdir -p "$dir" 2>/dev/null || true
  if [ -d "$dir" ] && [ -w "$dir" ] && [ -x "$dir" ]; then
    return 0
  fi
  me="uid $(id -u) gid $(id -g)"
  cat >&2 <<EOF
microstage: the data directory $dir is not writable by $me, so the console cannot open its database.
Fix one of:
  - start the container as root (the image's default): the entrypoint then chowns $dir and drops root;
  - give the host directory to that user: chown -R $(id -u):$(id -g) <host directory mounted at $dir>;
  - in Kubernetes, set securityContext.fsGroup to $(id -g) (or runAsUser/runAsGroup $STAGE_UID);
  - or mount a writable directory elsewhere and pass --data-dir (or MICROSTAGE_DATA_DIR).
EOF
  exit 1
}

if [ "${1:-}" != microstage ]; then
  exec "$@"
fi

# An empty MICROSTAGE_TOKEN (compose's `${MICROSTAGE_TOKEN:-}`) means none was chosen:
# let the console generate and print one rather than require an empty token.
if [ "${MICROSTAGE_TOKEN+set}" = set ] && [ -z "$MICROSTAGE_TOKEN" ]; then
  unset MICROSTAGE_TOKEN
fi

serving=false
[ "$(subcommand "$@")" = serve ] && serving=true

if [ "$(id -u)" = 0 ]; then
  if $serving; then
    own_data_dir "$(data_dir "$@")"
  fi
  HOME=$(getent passwd "$STAGE_UID" | cut -d: -f6)
  export HOME="${HOME:-/tmp}"
  exec setpriv --reuid="$STAGE_UID" --regid="$STAGE_GID" --clear-groups --inh-caps=-all \
    -- "$0" "$@"
fi

if $serving; then
  refuse_unwritable "$(data_dir "$@")"
fi
exec "$@"
