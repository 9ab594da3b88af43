#!/usr/bin/env bash
# Build the wayguide base image without a registry: debootstrap Debian bookworm (minbase) from the
# apt mirror this machine is configured with, add what every wayguide image needs, `docker import`.
#
#   docker/build-base.sh            # prints the image tag (builds it only if it is missing)
#   WAYGUIDE_DEBIAN_MIRROR=http://my.mirror/debian docker/build-base.sh
#
# The tag carries a hash of this script, so the image is built once per machine and rebuilt only
# when the script (its package list) changes: wayguide/base:bookworm-<hash>. Needs root (or sudo)
# and debootstrap. Takes about a minute on a fast mirror. Only the tag goes to stdout.
set -euo pipefail

SUITE=bookworm
# python3 + python3-venv: the interpreter and ensurepip for the venv (Debian bookworm: 3.11).
# libusb-1.0-0: pyrealsense2 loads it. espeak-ng: offline speech. ca-certificates: pip over TLS.
# tini: PID 1 that forwards SIGTERM so services flush and close devices on `docker stop`.
PACKAGES=python3,python3-venv,libusb-1.0-0,espeak-ng,ca-certificates,tini

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
hash="$(sha256sum "$here/build-base.sh" | cut -c1-12)"
TAG="${WAYGUIDE_BASE_TAG:-wayguide/base:${SUITE}-${hash}}"

log() { echo "build-base: $*" >&2; }

if docker image inspect "$TAG" >/dev/null 2>&1; then
  log "$TAG exists"
  echo "$TAG"
  exit 0
fi

# The Debian mirror: $WAYGUIDE_DEBIAN_MIRROR, else the first URI of this machine's apt sources
# that serves the "debian" archive (one-line sources.list and deb822 *.sources both).
find_mirror() {
  local f
  for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources; do
    [ -r "$f" ] || continue
    # one-line format: deb [opts] URI suite components
    sed -n -E 's/^[[:space:]]*deb[[:space:]]+(\[[^]]*\][[:space:]]+)?([a-z+]+:\/\/[^[:space:]]+)[[:space:]].*/\2/p' "$f"
    # deb822 format: URIs: a b c
    sed -n -E 's/^[[:space:]]*URIs:[[:space:]]*(.*)$/\1/p' "$f" | tr ' ' '\n'
  done | grep -E '/debian/?$' | grep -v -- '-security' | head -n1
}
MIRROR="${WAYGUIDE_DEBIAN_MIRROR:-$(find_mirror || true)}"
if [ -z "$MIRROR" ]; then
  log "no Debian mirror found in /etc/apt/sources.list*; set WAYGUIDE_DEBIAN_MIRROR=http://<mirror>/debian"
  exit 1
fi
command -v debootstrap >/dev/null || { log "debootstrap is not installed (apt-get install debootstrap)"; exit 1; }
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"

work="$(mktemp -d "${TMPDIR:-/tmp}/wayguide-base.XXXXXX")"
cleanup() { $SUDO rm -rf --one-file-system "$work"; }
trap cleanup EXIT
root="$work/rootfs"

log "debootstrap $SUITE minbase from $MIRROR (with $PACKAGES)"
start=$(date +%s)
$SUDO debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$root" "$MIRROR" >"$work/debootstrap.log" 2>&1 || {
  tail -n 30 "$work/debootstrap.log" >&2; log "debootstrap failed"; exit 1; }

# Slim it: no apt lists, caches, docs or man pages (the image never runs apt by itself).
$SUDO rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb \
  "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/* "$root"/var/log/*.log "$root"/tmp/*
# Point apt at the same mirror for derived images that want more packages.
echo "deb $MIRROR $SUITE main" | $SUDO tee "$root/etc/apt/sources.list" >/dev/null

$SUDO tar -C "$root" --numeric-owner -c . | docker import \
  -c 'ENV LANG=C.UTF-8 PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  -c 'CMD ["/bin/bash"]' \
  -m "wayguide base: debian $SUITE minbase + $PACKAGES" - "$TAG" >/dev/null
log "built $TAG in $(( $(date +%s) - start )) s"
echo "$TAG"
