# The real headset's devices, on top of compose.yaml (run on the headset computer):
#
#   docker-compose -f compose.yaml -f docker/compose.hardware.yaml up -d headset router-headset capture voice
#
# Works with docker compose v2 and docker-compose 1.29. Adjust the /dev/video* nodes to your side
# webcams (`v4l2-ctl --list-devices`), and the group ids to the host's (`getent group plugdev video audio`):
# group_add takes names resolved *inside* the image, so numeric host gids are the safe choice.
services:
  capture:
    devices:
      # RealSense D455 over USB (librealsense uses libusb directly; the whole bus so a re-plug,
      # which changes the device number, keeps working).
      - /dev/bus/usb:/dev/bus/usb
      # Side webcams (UVC).
      - /dev/video0:/dev/video0
      - /dev/video2:/dev/video2
    # USB (189) and video4linux (81) character devices appearing after start (re-plugs).
    device_cgroup_rules:
      - "c 189:* rmw"
      - "c 81:* rmw"
    group_add:
      - "${WG_GID_PLUGDEV:-46}"
      - "${WG_GID_VIDEO:-44}"
  voice:
    devices:
      - /dev/snd:/dev/snd
    group_add:
      - "${WG_GID_AUDIO:-29}"
    environment:
      WAYGUIDE_VOICE_OUTPUT: device
