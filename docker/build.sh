#!/usr/bin/env bash
# Build the wayguide image (one image, every service): prints the image tag on stdout.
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

# Skip everything when the image was built from exactly these sources (tests call this often).
src_hash="$( { echo "$BASE_IMAGE"; cat docker/Dockerfile pyproject.toml; find wayguide services schemas -type f \
  ! -name '*.pyc' ! -path '*/__pycache__/*' -print0 | sort -z | xargs -0 sha256sum; } | sha256sum | cut -c1-16)"
if [ "${WAYGUIDE_REBUILD:-0}" != 1 ] && [ "$(docker image inspect -f '{{ index .Config.Labels "wayguide.source" }}' "$IMAGE" 2>/dev/null)" = "$src_hash" ]; then
  log "$IMAGE is up to date ($src_hash)"
  echo "$IMAGE"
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

log "docker build $IMAGE from $BASE_IMAGE"
docker build -q -f docker/Dockerfile --build-arg "BASE_IMAGE=$BASE_IMAGE" --label "wayguide.source=$src_hash" \
  -t "$IMAGE" . >&2
echo "$IMAGE"
