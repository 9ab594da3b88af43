#!/usr/bin/env bash
# Install the system packages wayguide needs (Debian/Ubuntu). Skips what is present.
# libusb-1.0-0: pyrealsense2 loads it; espeak-ng: offline speech; sox: sound checks;
# debootstrap: builds the Docker base image where no registry can be reached.
set -euo pipefail
PKGS=(libusb-1.0-0 espeak-ng sox debootstrap)
missing=()
for p in "${PKGS[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null; then
  echo "system-deps: please install ${missing[*]} with your package manager" >&2; exit 1
fi
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
echo "system-deps: installing ${missing[*]}"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
