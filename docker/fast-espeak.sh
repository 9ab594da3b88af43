#!/bin/sh
# Voice's entry: espeak-ng's data on a tmpfs, then exec the command (`fast-espeak.sh wayguide voice`).
#
# espeak-ng is a new process per sentence and reads ~470 files of its data each time (the voice
# list, phoneme tables, dictionaries). Where the engine stores image layers on fuse-overlayfs
# (this CI machine: `docker info` says "Storage Driver: fuse-overlayfs") each of those opens is a
# round trip to a user-space daemon: measured 55-90 ms to the first sample in the container vs
# 25 ms on the host, and far worse when the 2 cores are busy. A copy on the tmpfs compose mounts
# at $WAYGUIDE_ESPEAK_DIR (13 MB, well under a second at start) takes the image's file system out of
# the speech path; espeak-ng finds it through ESPEAK_DATA_PATH. On overlay2 it changes little.
# Without the tmpfs (or if the copy fails) espeak-ng reads its data from the image as usual.
set -eu
dir="${WAYGUIDE_ESPEAK_DIR:-/run/voice}"
# "Data at: /usr/lib/<arch>/espeak-ng-data" (the path depends on the architecture)
src="$(espeak-ng --version 2>/dev/null | sed -n 's/.*Data at: *//p')"
if [ -n "$src" ] && [ -d "$src" ] && [ -d "$dir" ] && [ -w "$dir" ]; then
  if cp -a "$src" "$dir/" 2>/dev/null; then
    ESPEAK_DATA_PATH="$dir"
    export ESPEAK_DATA_PATH
  else
    echo "fast-espeak: could not copy $src to $dir; espeak-ng reads the image's copy" >&2
  fi
fi
exec "$@"
