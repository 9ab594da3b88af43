#!/usr/bin/env bash
# Build the wayguide image (one image, every service): prints its content tag
# (<repo>:src-<hash of the sources>) on stdout; $WAYGUIDE_IMAGE (wayguide/wayguide:dev) is set too.
#
#   docker/build.sh                               # base image from debootstrap (no registry needed)
#   BASE_IMAGE=python:3.11-slim docker/build.sh   # with a registry
#   WAYGUIDE_IMAGE=wayguide/wayguide:1.0 docker/build.sh
#
# Wheels are made on the host (pip here can reach PyPI; containers may not, or may not trust the
# network's TLS), so the image installs offline: .build/wheels (dependencies, rebuilt only when
# pyproject.toml's dependency list changes) and .build/app (wayguide itself with the model).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
log() { echo "build: $*" >&2; }

PY="${PY:-.venv/bin/python}"
[ -x "$PY" ] || PY=python3
IMAGE="${WAYGUIDE_IMAGE:-wayguide/wayguide:dev}"
BASE_IMAGE="${BASE_IMAGE:-$(docker/build-base.sh)}"

# The image is addressed by a hash of what goes into it: <repo>:src-<hash>. An unchanged tree is
# not rebuilt (tests call this often), and what this prints never changes under a caller's feet
# when another checkout on the same engine rebuilds $IMAGE (the moving tag, also set).
src_hash="$( { echo "$BASE_IMAGE"; cat docker/Dockerfile docker/fast-espeak.sh .dockerignore pyproject.toml; find wayguide services schemas -type f \
  ! -name '*.pyc' ! -path '*/__pycache__/*' -print0 | sort -z | xargs -0 sha256sum; } | sha256sum | cut -c1-16)"
repo="$IMAGE"
case "${IMAGE##*/}" in *:*) repo="${IMAGE%:*}";; esac   # strip the tag, not a registry's port
CONTENT_TAG="$repo:src-$src_hash"
#: Content-tagged images kept per repository (older ones are removed; their layers are mostly shared).
KEEP_IMAGES=3
if [ "${WAYGUIDE_REBUILD:-0}" != 1 ] && docker image inspect "$CONTENT_TAG" >/dev/null 2>&1; then
  docker tag "$CONTENT_TAG" "$IMAGE"
  log "$CONTENT_TAG is up to date"
  echo "$CONTENT_TAG"
  exit 0
fi

mkdir -p .build
"$PY" - >.build/requirements.new <<'PYEOF'
import tomllib
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
print("\n".join(sorted(deps)))
PYEOF
if ! cmp -s .build/requirements.new .build/wheels/requirements.txt; then
  log "dependency wheels (pip wheel, once per dependency change)"
  rm -rf .build/wheels && mkdir -p .build/wheels
  "$PY" -m pip wheel -q --disable-pip-version-check -w .build/wheels -r .build/requirements.new
  mv .build/requirements.new .build/wheels/requirements.txt
else
  rm -f .build/requirements.new
fi

rm -rf .build/app && mkdir -p .build/app
# In-tree build of our own wheel; no build isolation when the venv has setuptools (no download).
iso="--no-build-isolation"; "$PY" -c "import setuptools, wheel" 2>/dev/null || iso=""
"$PY" -m pip wheel -q --disable-pip-version-check --no-deps $iso -w .build/app . >&2
if [ -d services/crossroad/models ] && ls services/crossroad/models/*.onnx >/dev/null 2>&1; then
  "$PY" -c "import sys, zipfile; n=[f for f in zipfile.ZipFile(sys.argv[1]).namelist() if f.endswith('.onnx')]; \
sys.exit(0 if n else 'build: the wayguide wheel lacks the crossroad model (package-data)')" .build/app/*.whl
fi

log "docker build $CONTENT_TAG from $BASE_IMAGE"
docker build -q -f docker/Dockerfile --build-arg "BASE_IMAGE=$BASE_IMAGE" --label "wayguide.source=$src_hash" \
  -t "$CONTENT_TAG" -t "$IMAGE" . >&2
# Older content tags of this repository go (an image a container still uses stays: rmi refuses).
docker images --filter "reference=$repo:src-*" --format '{{.CreatedAt}}\t{{.Repository}}:{{.Tag}}' | sort -r \
  | tail -n +$((KEEP_IMAGES + 1)) | cut -f2 | while read -r old; do
    docker rmi "$old" >/dev/null 2>&1 && log "removed the old image $old" || log "kept $old (in use)"
  done
# ... and so do our untagged leftovers (a moving tag that moved on), unless a container uses them.
docker image prune -f --filter "label=wayguide.source" >/dev/null 2>&1 || true
echo "$CONTENT_TAG"
