"""compose.yaml's hosts and link: two pods, two routers over mutual TLS, the link cut and restored,
and the closed bus as seen from the link network (no certificate, no session)."""

from __future__ import annotations

import json
import time

import pytest

from tests.compose.conftest import DEVICE, ONE_OFF_LABEL, wait_exit

pytestmark = pytest.mark.compose

#: The routers' lease (docker/zenoh/router-*.json5.in): a dead link is noticed after it.
LINK_LEASE_S = 3.0


def health_from(stack, pod: str, service: str) -> tuple[int, str]:
    c = stack.one_off("health", ["health", service, "--timeout-s", "2"], entrypoint=["python", "-m", "wayguide.deploy"],
                      pod=pod)
    rc = wait_exit(c, 60)
    return rc, c.logs().decode(errors="replace").strip()


def test_routers_link_over_mtls_and_survive_a_cut(stack):
    # Each router sees the other one's liveliness token: the TLS link carries the device's keys.
    assert health_from(stack, "headset", "router-beltpack")[0] == 0
    assert health_from(stack, "beltpack", "router-headset")[0] == 0

    stack.cut_link()
    try:
        time.sleep(LINK_LEASE_S + 1.5)
        rc, out = health_from(stack, "headset", "router-beltpack")
        assert rc == 1 and "no liveliness token" in out, out
        # each host keeps working on its own: the headset router still answers locally
        assert health_from(stack, "headset", "router-headset")[0] == 0
    finally:
        stack.restore_link()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if health_from(stack, "headset", "router-beltpack")[0] == 0:
            break
        time.sleep(1.0)
    else:
        pytest.fail("the link did not come back by itself within 20 s of being restored")


OUTSIDER = """
import json, sys, zenoh
cfg = zenoh.Config()
cfg.insert_json5("mode", '"client"')
cfg.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
cfg.insert_json5("scouting/multicast/enabled", "false")
if sys.argv[1].startswith("tls/"):
    cfg.insert_json5("transport/link/tls/root_ca_certificate", '"/certs/ca.pem"')
try:
    zenoh.open(cfg)
    print("OPENED")
except Exception as exc:
    print("REFUSED", exc)
"""


def test_link_network_outsider_gets_no_session(stack, docker_client):
    """Someone on the link network (the Wi-Fi): the routers' plain tcp ports are loopback only, and
    the TLS port wants a client certificate of the device's CA."""
    net = stack.link_net
    for endpoint in ("tcp/headset:7447", "tcp/beltpack:7447", "tls/headset:7448"):
        c = docker_client.containers.run(
            stack.image, ["-c", OUTSIDER, endpoint], entrypoint=["python"], detach=True,
            network=net.name, volumes={str(stack.certs / "ca.pem"): {"bind": "/certs/ca.pem", "mode": "ro"}},
            labels={ONE_OFF_LABEL: stack.project})
        stack.one_offs.append(c)
        assert wait_exit(c, 60) == 0
        out = c.logs().decode(errors="replace")
        assert "REFUSED" in out and "OPENED" not in out, f"{endpoint}: {out[-800:]}"


def test_image_carries_every_service_and_the_model(docker_client, image):
    """The image imports every service node (a dependency missing from pyproject shows here, not as
    a restart loop) and carries the crossroad model; it runs as the non-root user."""
    code = ("import importlib, importlib.resources as r, os, shutil\n"
            "mods = ['services.capture.node', 'services.odometry.node', 'services.obstacles.node',\n"
            "        'services.crossroad.node', 'services.voice.node', 'wayguide.deploy']\n"
            "bad = []\n"
            "for m in mods:\n"
            "    try:\n"
            "        importlib.import_module(m)\n"
            "    except ModuleNotFoundError as e:\n"
            "        bad.append(f'{m}: {e}')\n"
            "models = [p.name for p in r.files('services.crossroad').joinpath('models').iterdir()]\n"
            "print('BAD', bad); print('MODELS', models); print('UID', os.getuid())\n"
            "print('ESPEAK', bool(shutil.which('espeak-ng')))\n")
    out = docker_client.containers.run(image, ["-c", code], entrypoint=["python"], remove=True).decode()
    assert "BAD []" in out, out
    assert "yolox_nano.onnx" in out, out
    assert "UID 1000" in out and "ESPEAK True" in out, out
