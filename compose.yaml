# wayguide across its two computers: the headset (cameras, speech) and the belt-pack (odometry,
# obstacles, crossroad/YOLO), one Zenoh router per host, the link between them over mutual TLS.
#
#   docker/build.sh                                   # the image (once; no registry needed)
#   .venv/bin/wayguide certs --device wg0 --out certs/wg0 && sudo chown -R 1000 certs/wg0
#   docker-compose up -d                              # or: docker compose up -d
#
# Works with `docker compose` (v2) and `docker-compose` 1.29 (no `version:` key: the Compose
# Specification, which 1.27+ reads). docs/deployment.md: real devices, certificates, cameras, sound.
#
# Hosts. Each host is a network namespace owned by a tiny "pod" container (`headset`,
# `beltpack`, like a Kubernetes pod's pause container); its router and services join it with
# `network_mode: service:<pod>`, so services reach their router on the pod's loopback
# (tcp/127.0.0.1:7447, which the router's access-control list trusts: only processes of that
# host reach it) and a service restart never touches the network. The pods are on their own
# networks (headset_net, beltpack_net) and on `link_net`, the link between the computers:
# disconnecting a pod from link_net cuts the headset/belt-pack link (tests/compose do).
#
# Configuration: environment variables (WAYGUIDE_BUS_*, WAYGUIDE_<SECTION>_*) and one mounted
# TOML file (WAYGUIDE_CONFIG, from $WG_CONFIG_FILE). Variables read here (all optional):
#   WG_IMAGE            image (wayguide/wayguide:dev)
#   WG_DEVICE           device name, the <device> of wayguide/<device>/... (wg0)
#   WG_CERTS            directory made by `wayguide certs` (./certs/wg0), mounted at /certs
#   WG_ROUTER_HEADSET / WG_ROUTER_BELTPACK
#                       router configs (/certs/router-<role>.json5: closed bus, mutual TLS + ACL);
#                       /zenoh/router-open-<role>.json5: open bus, plain tcp, no certificates
#   WG_CONFIG_FILE      the wayguide TOML file (./docker/wayguide.toml)
#   WG_CAPTURE_COMMAND  what capture runs ("capture": the RealSense); e.g. a recording, kept up
#                       after its end: "capture --source replay --file /recordings/walk.mcap --hold"
#   WG_RECORDINGS       host directory mounted at /recordings (./out/recordings)
#   WG_LOG_LEVEL        INFO

x-bus-env: &bus-env
  WAYGUIDE_BUS_DEVICE: ${WG_DEVICE:-wg0}
  WAYGUIDE_BUS_MODE: client
  WAYGUIDE_BUS_CONNECT: tcp/127.0.0.1:7447
  WAYGUIDE_CONFIG: /config/wayguide.toml
  WAYGUIDE_LOG_LEVEL: ${WG_LOG_LEVEL:-INFO}

x-router-env: &router-env
  WAYGUIDE_BUS_DEVICE: ${WG_DEVICE:-wg0}
  WAYGUIDE_CONFIG: /config/wayguide.toml
  WAYGUIDE_LOG_LEVEL: ${WG_LOG_LEVEL:-INFO}

x-service: &service
  image: ${WG_IMAGE:-wayguide/wayguide:dev}
  # A crash (or a kill) is restarted; `docker stop` / `compose down` is not.
  restart: unless-stopped
  stop_grace_period: 5s
  environment:
    <<: *bus-env
  volumes:
    - ${WG_CONFIG_FILE:-./docker/wayguide.toml}:/config/wayguide.toml:ro

# Healthcheck timings: the check opens a zenoh client, queries the liveliness token and waits
# for a heartbeat (python -m wayguide.deploy health <service>); ~0.5 s of CPU each.
x-health: &health
  interval: 10s
  timeout: 8s
  retries: 3
  start_period: 60s

x-pod: &pod
  image: ${WG_IMAGE:-wayguide/wayguide:dev}
  entrypoint: ["tini", "--"]
  command: ["sleep", "infinity"]
  restart: unless-stopped
  stop_grace_period: 1s

services:
  # ----------------------------------------------------------------------------- headset
  headset:
    <<: *pod
    hostname: headset
    networks:
      headset_net: {}
      link_net:
        aliases: [router-headset]

  router-headset:
    <<: *service
    network_mode: "service:headset"
    depends_on: [headset]
    entrypoint: ["tini", "--", "python", "-m", "wayguide.deploy"]
    # The router takes its endpoints from its zenoh config, not from the services' client settings.
    environment: *router-env
    command: ["router", "--name", "router-headset", "--device", "${WG_DEVICE:-wg0}",
              "--zenoh-config", "${WG_ROUTER_HEADSET:-/certs/router-headset.json5}"]
    volumes:
      - ${WG_CONFIG_FILE:-./docker/wayguide.toml}:/config/wayguide.toml:ro
      - ${WG_CERTS:-./certs/wg0}:/certs:ro
      - ./docker/zenoh:/zenoh:ro
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "wayguide.deploy", "health", "router-headset", "--mode", "client",
             "--connect", "tcp/127.0.0.1:7447", "--timeout-s", "3"]
      start_period: 20s

  capture:
    <<: *service
    network_mode: "service:headset"
    depends_on: [router-headset]
    command: ${WG_CAPTURE_COMMAND:-capture}
    environment:
      <<: *bus-env
      # Compress colour (JPEG) and depth (PNG) for the link to the belt-pack.
      WAYGUIDE_BUS_COMPRESS_IMAGES: ${WG_COMPRESS_IMAGES:-true}
    volumes:
      - ${WG_CONFIG_FILE:-./docker/wayguide.toml}:/config/wayguide.toml:ro
      - ${WG_RECORDINGS:-./out/recordings}:/recordings
    # The real cameras (RealSense D455 over USB, side webcams): docker/compose.hardware.yaml
    # adds them; by hand it is
    #   devices: ["/dev/bus/usb:/dev/bus/usb", "/dev/video0:/dev/video0", "/dev/video2:/dev/video2"]
    #   device_cgroup_rules: ["c 189:* rmw", "c 81:* rmw"]   # USB and video re-plugs
    #   group_add: ["plugdev", "video"]                       # host gids owning the device nodes
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "wayguide.deploy", "health", "capture", "--timeout-s", "3"]

  voice:
    <<: *service
    network_mode: "service:headset"
    depends_on: [router-headset]
    # espeak-ng (a process per sentence) reads its data from a tmpfs, not from the image's file
    # system: on an engine with fuse-overlayfs (this CI machine) that is most of the time to the
    # first word of a warning (docker/fast-espeak.sh).
    entrypoint: ["tini", "--", "fast-espeak", "wayguide"]
    command: ["voice"]
    tmpfs:
      - /run/voice:uid=1000,gid=1000,mode=0700,size=64m
    environment:
      <<: *bus-env
      # auto: the sound device if there is one, else WAV files; null: say nothing (tests, benches).
      WAYGUIDE_VOICE_OUTPUT: ${WG_VOICE_OUTPUT:-auto}
      WAYGUIDE_ESPEAK_DIR: /run/voice
    # Sound: docker/compose.hardware.yaml adds /dev/snd (ALSA) and the audio group; for
    # PulseAudio/PipeWire mount the user's socket instead (docs/deployment.md).
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "wayguide.deploy", "health", "voice", "--timeout-s", "3"]

  # ---------------------------------------------------------------------------- belt-pack
  beltpack:
    <<: *pod
    hostname: beltpack
    networks:
      beltpack_net: {}
      link_net:
        aliases: [router-beltpack]

  router-beltpack:
    <<: *service
    network_mode: "service:beltpack"
    depends_on: [beltpack]
    entrypoint: ["tini", "--", "python", "-m", "wayguide.deploy"]
    # The router takes its endpoints from its zenoh config, not from the services' client settings.
    environment: *router-env
    command: ["router", "--name", "router-beltpack", "--device", "${WG_DEVICE:-wg0}",
              "--zenoh-config", "${WG_ROUTER_BELTPACK:-/certs/router-beltpack.json5}"]
    volumes:
      - ${WG_CONFIG_FILE:-./docker/wayguide.toml}:/config/wayguide.toml:ro
      - ${WG_CERTS:-./certs/wg0}:/certs:ro
      - ./docker/zenoh:/zenoh:ro
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "wayguide.deploy", "health", "router-beltpack", "--mode", "client",
             "--connect", "tcp/127.0.0.1:7447", "--timeout-s", "3"]
      start_period: 20s

  odometry:
    <<: *service
    network_mode: "service:beltpack"
    depends_on: [router-beltpack]
    command: ["odometry"]
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "wayguide.deploy", "health", "odometry", "--timeout-s", "3"]

  obstacles:
    <<: *service
    network_mode: "service:beltpack"
    depends_on: [router-beltpack]
    command: ["obstacles"]
    environment:
      <<: *bus-env
      # The user's camera height above the floor in metres (0: use the calibrated or assumed one).
      WAYGUIDE_OBSTACLES_CAMERA_HEIGHT_M: ${WG_CAMERA_HEIGHT_M:-0}
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "wayguide.deploy", "health", "obstacles", "--timeout-s", "3"]

  crossroad:
    <<: *service
    network_mode: "service:beltpack"
    depends_on: [router-beltpack]
    command: ["crossroad"]
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "wayguide.deploy", "health", "crossroad", "--timeout-s", "3"]

networks:
  headset_net: {}
  beltpack_net: {}
  # The headset <-> belt-pack link (Wi-Fi or a USB/Ethernet cable on the real devices).
  link_net: {}
