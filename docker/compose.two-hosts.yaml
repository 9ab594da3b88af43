# Two real computers on one network (the belt-pack reaches the headset at $WG_HEADSET_ADDR):
#
#   headset:   docker-compose -f compose.yaml -f docker/compose.hardware.yaml -f docker/compose.two-hosts.yaml \
#                up -d headset router-headset capture voice
#   belt-pack: WG_HEADSET_ADDR=192.168.4.1 docker-compose -f compose.yaml -f docker/compose.two-hosts.yaml \
#                up -d beltpack router-beltpack odometry obstacles crossroad
#
# Only the headset router's TLS port is published; it wants a client certificate of the device's
# CA (mutual TLS), and its access-control list lets only the device's routers and services publish.
services:
  headset:
    ports:
      - "7448:7448"
  beltpack:
    extra_hosts:
      # The name the belt-pack router dials (tls/headset:7448) and its certificate carries.
      - "headset:${WG_HEADSET_ADDR:-192.168.4.1}"
