#!/usr/bin/env bash
# Fetch Docker Compose v2 from Debian's own packages, for machines whose Debian (bookworm) has only
# docker-compose 1.29: prints the path of a standalone v2 binary.
#
#   WAYGUIDE_COMPOSE="$(docker/get-compose-v2.sh)" make test-compose   # the compose tests under v2
#
# Debian trixie's `docker-compose` package is Compose v2 (2.26), statically linked Go apart from
# libc (>= 2.34; bookworm has 2.36), so its binary runs on bookworm. apt downloads the .deb with a
# private package list (the machine's apt sources and installed packages stay as they are); the
# binary is unpacked into .build/tools/ (cached there). Also a CLI plugin: copy it to
# ~/.docker/cli-plugins/docker-compose for `docker compose`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
log() { echo "get-compose-v2: $*" >&2; }

SUITE="${WAYGUIDE_COMPOSE_SUITE:-trixie}"
OUT=.build/tools/docker-compose-v2
if [ -x "$OUT" ] && "$OUT" version --short >/dev/null 2>&1; then
  echo "$PWD/$OUT"; exit 0
fi
# The mirror: as docker/build-base.sh finds it (this machine's apt sources), else Debian's.
MIRROR="${WAYGUIDE_DEBIAN_MIRROR:-$(sed -n -E 's/^[[:space:]]*URIs:[[:space:]]*([^[:space:]]+).*/\1/p; s/^[[:space:]]*deb[[:space:]]+(\[[^]]*\][[:space:]]+)?([a-z]+:\/\/[^[:space:]]+).*/\2/p' \
  /etc/apt/sources.list /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources 2>/dev/null \
  | grep -E '/debian/?$' | head -n1 || true)}"
[ -n "$MIRROR" ] || { log "no Debian mirror in /etc/apt; set WAYGUIDE_DEBIAN_MIRROR"; exit 1; }

work="$(mktemp -d "${TMPDIR:-/tmp}/wg-compose.XXXXXX")"
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/lists/partial" "$work/archives/partial"
echo "deb [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] $MIRROR $SUITE main" >"$work/sources.list"
apt_opts=(-o "Dir::Etc::SourceList=$work/sources.list" -o "Dir::Etc::SourceParts=/dev/null"
          -o "Dir::State::Lists=$work/lists" -o "Dir::Cache::Archives=$work/archives" -o "APT::Sandbox::User=root")
log "apt: docker-compose from $MIRROR $SUITE"
apt-get "${apt_opts[@]}" -qq update >&2
(cd "$work" && apt-get "${apt_opts[@]}" -qq download "docker-compose/$SUITE" >&2)
deb="$(ls "$work"/docker-compose_*.deb)"
dpkg-deb -x "$deb" "$work/x"
mkdir -p "$(dirname "$OUT")"
install -m 0755 "$work/x/usr/libexec/docker/cli-plugins/docker-compose" "$OUT"
log "$("$OUT" version) from $(basename "$deb")"
echo "$PWD/$OUT"
