# One image for every wayguide service: `wayguide <service>` is the command (see compose.yaml).
#
#   docker/build.sh                       # this machine: base from debootstrap, wheels from the host
#   BASE_IMAGE=python:3.11-slim docker/build.sh   # with a registry
#
# docker/build.sh first puts the dependency wheels in .build/wheels and the wayguide wheel (with
# the crossroad model) in .build/app, so the image installs offline and the dependency layer is
# cached until pyproject.toml's dependencies change.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# libusb-1.0-0: pyrealsense2; espeak-ng: offline speech; tini: PID 1 forwarding SIGTERM.
# The locally built base already has them (no apt in the build); python:3.11-slim gets them here.
RUN set -eu; pkgs="libusb-1.0-0 espeak-ng tini"; \
    if ! dpkg -s $pkgs >/dev/null 2>&1; then \
      apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $pkgs \
      && rm -rf /var/lib/apt/lists/*; \
    fi; \
    # audio: ALSA/Pulse devices; video: /dev/video*; plugdev: /dev/bus/usb (RealSense) on Debian hosts
    getent group plugdev >/dev/null || groupadd --system plugdev; \
    useradd --uid 1000 --create-home --shell /bin/bash --groups audio,video,plugdev wayguide; \
    mkdir -p /opt/wayguide /data /config /certs /out /recordings; \
    chown wayguide:wayguide /opt/wayguide /data /out /recordings; \
    su wayguide -s /bin/sh -c "python3 -m venv /opt/wayguide"

# Everything that is not a file goes before the copies: on a slow daemon each step costs seconds.
ENV PATH=/opt/wayguide/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    WAYGUIDE_SHARED_DIR=/data/shared \
    HOME=/home/wayguide
USER wayguide
WORKDIR /home/wayguide
ENTRYPOINT ["tini", "--", "wayguide"]
CMD ["--help"]

# Dependencies first (a cached layer while pyproject's dependencies stay the same).
COPY .build/wheels/ /tmp/wheels/
RUN pip install --no-cache-dir --no-index --find-links /tmp/wheels -r /tmp/wheels/requirements.txt

# Then wayguide itself (services, schemas, the crossroad model as package data).
COPY .build/app/ /tmp/app/
RUN pip install --no-cache-dir --no-index --no-deps /tmp/app/*.whl

# Voice's entry: espeak-ng's data on a tmpfs (docker/fast-espeak.sh says why). Last: it changes rarely
# but must not invalidate the layers above.
COPY docker/fast-espeak.sh /usr/local/bin/fast-espeak
