"""The closed bus: routers over mutual TLS with an access-control list (docker/zenoh/*.json5.in).

A Python zenoh router runs in a subprocess with the headset config that ``wayguide certs`` renders,
on loopback endpoints: plain tcp for the device's own services (its loopback) and TLS for
everything else. Shown here:

- without a certificate (or with one from another CA) a client gets no session: it can neither
  subscribe nor publish;
- the observer certificate may subscribe but not publish ("cross now" can not be injected);
- the device's own services publish, and the belt-pack router (its certificate) carries their
  messages to the headset over TLS;
- the default one-host bus stays open (plain tcp, no certificates).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from schemas.messages import CrossingState, Header, SpeechRequest
from wayguide.bus import BusConfig, ZenohBus
from wayguide.certs import make_device_certs

pytestmark = pytest.mark.integration
zenoh = pytest.importorskip("zenoh")

DEVICE = "wg0"

ROUTER = textwrap.dedent("""
    import json, sys, time, zenoh
    cfg = zenoh.Config.from_file(sys.argv[1])
    cfg.insert_json5("listen/endpoints", json.dumps(json.loads(sys.argv[2])))
    cfg.insert_json5("connect/endpoints", json.dumps(json.loads(sys.argv[3])))
    session = zenoh.open(cfg)
    print("ready", flush=True)
    sys.stdin.read()  # until the test closes our stdin
    session.close()
""")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return bool(pred())


def start_router(config: Path, listen: list[str], connect: list[str]) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", ROUTER, str(config), json.dumps(listen), json.dumps(connect)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.kill()
        raise AssertionError(f"router did not start: {line!r} {proc.stderr.read()[-2000:]}")
    return proc


def stop(proc: subprocess.Popen) -> None:
    try:
        proc.stdin.close()
        proc.wait(5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def tls_client_config(path: Path, certs: Path, endpoint: str, cert: str | None, ca: Path | None = None) -> Path:
    tls = {"root_ca_certificate": str(ca or certs / "ca.pem"), "verify_name_on_connect": True, "enable_mtls": True}
    if cert:
        tls.update(connect_certificate=str(certs / f"{cert}.pem"), connect_private_key=str(certs / f"{cert}.key"))
    path.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [endpoint]},
                                "scouting": {"multicast": {"enabled": False}},
                                "transport": {"link": {"tls": tls}}}))
    return path


def request(seq: int, text: str = "Cross now") -> SpeechRequest:
    return SpeechRequest(Header(seq, time.time_ns(), "test"), f"r{seq}", text, "urgent", "crossing",
                         "crossing:cross", 2.0, source="intruder")


def crossing(seq: int) -> CrossingState:
    return CrossingState(Header(seq, time.time_ns(), "test"), "WAIT", "test", True, "right", 9.0, 8.0, 120.0, 80.0)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    base = tmp_path_factory.mktemp("pki")
    certs = base / "wg0"
    make_device_certs(DEVICE, certs, certs_dir=str(certs))
    rogue = base / "rogue"
    make_device_certs(DEVICE, rogue, certs_dir=str(rogue))  # same names, another CA
    return certs, rogue


@pytest.fixture(scope="module")
def headset(pki):
    certs, _ = pki
    tcp, tls = free_port(), free_port()
    proc = start_router(certs / "router-headset.json5", [f"tcp/127.0.0.1:{tcp}", f"tls/127.0.0.1:{tls}"], [])
    yield {"tcp": f"tcp/127.0.0.1:{tcp}", "tls": f"tls/127.0.0.1:{tls}", "tls_port": tls}
    stop(proc)


def local_bus(endpoint: str) -> ZenohBus:
    """A service of the device: plain tcp client on the router's loopback."""
    return ZenohBus(BusConfig(device=DEVICE, mode="client", connect=[endpoint]))


def tls_bus(tmp_path: Path, certs: Path, endpoint: str, cert: str | None, ca: Path | None = None) -> ZenohBus:
    cfg = tls_client_config(tmp_path / f"client-{cert}.json5", certs, endpoint, cert, ca)
    return ZenohBus(BusConfig(device=DEVICE, mode="client", zenoh_config=str(cfg)))


def test_certs_have_names_and_usages(pki):
    certs, _ = pki
    out = subprocess.run(["openssl", "x509", "-in", str(certs / "router-headset.pem"), "-noout", "-text"],
                         capture_output=True, text=True, check=True).stdout
    assert "CN = wg0-router-headset" in out or "CN=wg0-router-headset" in out
    assert "DNS:headset" in out and "IP Address:127.0.0.1" in out
    assert "TLS Web Server Authentication" in out and "TLS Web Client Authentication" in out
    for name in ("router-headset", "router-beltpack", "observer"):
        subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.pem"), str(certs / f"{name}.pem")],
                       check=True, capture_output=True)
        assert (certs / f"{name}.key").stat().st_mode & 0o077 == 0, "private keys must be owner-only"
    assert (certs / "ca.key").stat().st_mode & 0o077 == 0


@pytest.mark.parametrize("who", ["no-certificate", "other-ca"])
def test_client_without_a_device_certificate_gets_no_session(headset, pki, tmp_path, who):
    certs, rogue = pki
    if who == "no-certificate":
        cfg = tls_client_config(tmp_path / "c.json5", certs, headset["tls"], None)
    else:  # a certificate named like ours, from another CA; it trusts our CA to get past the server check
        cfg = tls_client_config(tmp_path / "c.json5", rogue, headset["tls"], "router-beltpack", ca=certs / "ca.pem")
    # zenoh in client mode refuses to open when no endpoint accepts it: no subscribe, no publish.
    with pytest.raises(Exception) as err:
        ZenohBus(BusConfig(device=DEVICE, mode="client", zenoh_config=str(cfg)))
    assert "could not open" in str(err.value) or "connect" in str(err.value).lower()

    # As a peer it opens (peers need no one), but nothing crosses: nothing it publishes arrives, and
    # its subscription gets nothing of what the device publishes.
    cfg_peer = json.loads(cfg.read_text())
    cfg_peer["mode"] = "peer"
    cfg.write_text(json.dumps(cfg_peer))
    device = local_bus(headset["tcp"])
    outsider = ZenohBus(BusConfig(device=DEVICE, mode="peer", zenoh_config=str(cfg)))
    try:
        seen_by_device, seen_by_outsider = [], []
        device.subscribe("voice/request", lambda k, m: seen_by_device.append(m))
        outsider.subscribe("crossroad/state", lambda k, m: seen_by_outsider.append(m))
        time.sleep(0.5)
        for i in range(10):
            outsider.publish("voice/request", request(i))
            device.publish("crossroad/state", crossing(i))
            time.sleep(0.05)
        time.sleep(0.5)
        assert seen_by_device == [] and seen_by_outsider == []
    finally:
        outsider.close()
        device.close()


def test_observer_may_subscribe_but_not_publish(headset, pki, tmp_path):
    certs, _ = pki
    device = local_bus(headset["tcp"])
    observer = tls_bus(tmp_path, certs, headset["tls"], "observer")
    try:
        seen_by_device, seen_by_observer = [], []
        device.subscribe("voice/request", lambda k, m: seen_by_device.append(m))
        observer.subscribe("crossroad/state", lambda k, m: seen_by_observer.append(m))
        time.sleep(0.5)
        for i in range(10):
            device.publish("crossroad/state", crossing(i))
            observer.publish("voice/request", request(i))
            time.sleep(0.05)
        assert wait_for(lambda: len(seen_by_observer) >= 5, 3.0), "the observer must read the device's topics"
        time.sleep(0.3)
        assert seen_by_device == [], "the ACL must drop what the observer publishes"
        # and the local service itself is heard (the ACL lets the device's own services publish)
        device2 = local_bus(headset["tcp"])
        try:
            time.sleep(0.3)
            device2.publish("voice/request", request(99, "Obstacle ahead"))
            assert wait_for(lambda: len(seen_by_device) == 1, 3.0)
        finally:
            device2.close()
    finally:
        observer.close()
        device.close()


def test_control_without_the_acl_the_observer_would_be_heard(pki, tmp_path):
    """The same router config with access_control disabled: the observer's publication arrives.

    Shows that the test above fails for the right reason (the ACL), not for timing or routing.
    """
    certs, _ = pki
    text = (certs / "router-headset.json5").read_text().replace("enabled: true", "enabled: false", 1)
    assert "enabled: false" in text
    open_cfg = tmp_path / "router-no-acl.json5"
    open_cfg.write_text(text)
    tcp, tls = free_port(), free_port()
    proc = start_router(open_cfg, [f"tcp/127.0.0.1:{tcp}", f"tls/127.0.0.1:{tls}"], [])
    try:
        device = local_bus(f"tcp/127.0.0.1:{tcp}")
        observer = tls_bus(tmp_path, certs, f"tls/127.0.0.1:{tls}", "observer")
        try:
            seen = []
            device.subscribe("voice/request", lambda k, m: seen.append(m))
            time.sleep(0.5)
            for i in range(10):
                observer.publish("voice/request", request(i))
                time.sleep(0.05)
            assert wait_for(lambda: len(seen) >= 5, 3.0)
        finally:
            observer.close()
            device.close()
    finally:
        stop(proc)


def test_beltpack_router_carries_services_over_mtls(headset, pki, tmp_path):
    certs, _ = pki
    bp_tcp = free_port()
    beltpack = start_router(certs / "router-beltpack.json5", [f"tcp/127.0.0.1:{bp_tcp}"], [headset["tls"]])
    try:
        on_headset = local_bus(headset["tcp"])
        on_beltpack = local_bus(f"tcp/127.0.0.1:{bp_tcp}")
        try:
            got = []
            on_headset.subscribe("crossroad/state", lambda k, m: got.append(m))
            alive = []
            on_headset.watch_alive(lambda s, a: alive.append((s, a)))
            on_beltpack.declare_alive("crossroad")
            deadline = time.monotonic() + 5.0
            i = 0
            while time.monotonic() < deadline and len(got) < 3:
                on_beltpack.publish("crossroad/state", crossing(i))
                i += 1
                time.sleep(0.05)
            assert len(got) >= 3, "belt-pack -> headset over mutual TLS must carry the device's topics"
            assert wait_for(lambda: ("crossroad", True) in alive, 3.0), "liveliness crosses the TLS link"
        finally:
            on_beltpack.close()
            on_headset.close()
    finally:
        stop(beltpack)


def test_loopback_development_stays_open():
    """No certificates, no ACL: the plain one-host bus still works (explicit loopback endpoint)."""
    port = free_port()
    a = ZenohBus(BusConfig(device=DEVICE, listen=[f"tcp/127.0.0.1:{port}"]))
    b = ZenohBus(BusConfig(device=DEVICE, connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        got = []
        a.subscribe("voice/request", lambda k, m: got.append(m))
        time.sleep(0.3)
        for i in range(5):
            b.publish("voice/request", request(i, "hello"))
            time.sleep(0.02)
        assert wait_for(lambda: len(got) == 5, 3.0)
    finally:
        b.close()
        a.close()


def test_rendered_router_configs_parse_for_any_device(tmp_path):
    """`wayguide certs` renders both router configs: no placeholder left, zenoh accepts them, and the
    ACL names this device's key space and certificate names only."""
    out = tmp_path / "wg7"
    made = make_device_certs("wg7", out)
    for role in ("headset", "beltpack"):
        cfg = out / f"router-{role}.json5"
        assert cfg in made
        text = cfg.read_text()
        assert "@" not in text.replace("@zenoh", ""), "unrendered placeholder"
        assert "wayguide/wg7/**" in text and "wg7-router-beltpack" in text and "wg0" not in text
        assert f"/certs/router-{role}.pem" in text
        zenoh.Config.from_file(str(cfg))  # raises on an unknown key or a bad value
