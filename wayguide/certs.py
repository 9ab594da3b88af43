"""``wayguide certs``: the certificates (and router configs) that close a device's bus.

    wayguide certs --device wg0 --out certs/wg0 [--san 192.168.4.1] [--san beltpack.local]

makes, in ``--out``:

- ``ca.pem`` / ``ca.key``: the device's own certificate authority (keep ``ca.key`` off the device);
- ``router-headset.pem|key``, ``router-beltpack.pem|key``: the two routers (server and client use,
  common name ``<device>-router-<role>``): they talk mutual TLS to each other;
- ``observer.pem|key``: a read-only client (a phone app, a test), common name ``<device>-observer``;
  ``--client NAME`` adds more clients named ``<device>-NAME`` (read-only unless the ACL says more);
- ``router-headset.json5`` / ``router-beltpack.json5``: zenoh router configs rendered from
  ``docker/zenoh/*.json5.in`` with these certificates and an access-control list that lets only the
  device's own services (on the router's loopback) and its two routers publish on
  ``wayguide/<device>/**``; everyone else with a certificate of this CA may only subscribe, and
  nobody without one gets a TLS session at all.

Implementation: the ``openssl`` command line (``cryptography`` is not a dependency of wayguide);
ECDSA P-256 keys in PKCS#8 PEM, X.509 v3 with subjectAltName (rustls checks names there, not in
the common name) and extendedKeyUsage.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from wayguide.errors import ConfigError, WayguideError
from wayguide.node import entry_point

log = logging.getLogger(__name__)

#: Ten years for the CA, two for the leaves: a device is re-keyed with ``wayguide certs --force``.
CA_DAYS = 3650
LEAF_DAYS = 730
ROLES = ("headset", "beltpack")
#: Names a router is reached by: compose service/host names and loopback (tests, one-host runs).
DEFAULT_ROUTER_NAMES = ("localhost", "127.0.0.1")
TEMPLATE_DIR = Path(__file__).resolve().parents[1] / "docker" / "zenoh"
#: Where compose mounts the certificate directory (the rendered configs point there).
CONTAINER_CERTS_DIR = "/certs"


class CertError(WayguideError):
    """openssl failed or the output directory is not usable."""


@dataclass(frozen=True)
class Leaf:
    name: str  # file stem
    common_name: str
    server: bool
    sans: tuple[str, ...] = ()


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("certs: expected the openssl command on PATH, found none (apt-get install openssl)")
    proc = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CertError(f"certs: openssl {args[0]} failed (exit {proc.returncode}): {proc.stderr.strip()[-400:]}")


def _san_entry(name: str) -> str:
    try:
        ipaddress.ip_address(name)
        return f"IP:{name}"
    except ValueError:
        return f"DNS:{name}"


def _new_key(path: Path, cwd: Path) -> None:
    _openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(path), cwd=cwd)
    os.chmod(path, 0o600)


def make_ca(out: Path, device: str) -> None:
    _new_key(out / "ca.key", out)
    _openssl("req", "-new", "-x509", "-key", "ca.key", "-out", "ca.pem", "-days", str(CA_DAYS), "-sha256",
             "-subj", f"/O=wayguide/CN={device}-ca", "-extensions", "v3", "-config", str(_req_config(out)),
             cwd=out)


def _req_config(out: Path) -> Path:
    """A minimal openssl config (the system one may be missing or odd)."""
    cfg = out / ".openssl.cnf"
    if not cfg.exists():
        cfg.write_text(
            "[req]\ndistinguished_name=dn\nprompt=no\n[dn]\n"
            "[v3]\nbasicConstraints=critical,CA:TRUE,pathlen:0\nkeyUsage=critical,keyCertSign,cRLSign\n"
            "subjectKeyIdentifier=hash\n"
        )
    return cfg


def make_leaf(out: Path, leaf: Leaf, days: int) -> None:
    key, csr, pem = out / f"{leaf.name}.key", out / f"{leaf.name}.csr", out / f"{leaf.name}.pem"
    _new_key(key, out)
    _openssl("req", "-new", "-key", key.name, "-out", csr.name, "-subj", f"/O=wayguide/CN={leaf.common_name}",
             "-config", str(_req_config(out)), cwd=out)
    usage = "serverAuth,clientAuth" if leaf.server else "clientAuth"
    sans = leaf.sans or (leaf.common_name,)
    ext = out / f".{leaf.name}.ext"
    ext.write_text(
        "basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\n"
        f"extendedKeyUsage={usage}\nsubjectAltName={','.join(_san_entry(s) for s in sans)}\n"
        "authorityKeyIdentifier=keyid\nsubjectKeyIdentifier=hash\n"
    )
    _openssl("x509", "-req", "-in", csr.name, "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-out", pem.name, "-days", str(days), "-sha256", "-extfile", ext.name, cwd=out)
    csr.unlink()
    ext.unlink()


def render_router_config(template: Path, device: str, role: str, certs_dir: str) -> str:
    other = [r for r in ROLES if r != role][0]
    text = template.read_text()
    for k, v in {"@DEVICE@": device, "@ROLE@": role, "@PEER_ROLE@": other, "@CERTS@": certs_dir}.items():
        text = text.replace(k, v)
    return text


def make_device_certs(device: str, out: Path, sans: list[str] | None = None, clients: list[str] | None = None,
                      days: int = LEAF_DAYS, force: bool = False, certs_dir: str = CONTAINER_CERTS_DIR,
                      template_dir: Path = TEMPLATE_DIR) -> list[Path]:
    """Make the CA, router and client certificates of ``device`` in ``out``; returns the files made."""
    if not device or "/" in device or "*" in device:
        raise ConfigError(f"certs --device: expected one key segment, got {device!r}")
    out = Path(out)
    if (out / "ca.key").exists() and not force:
        raise CertError(f"certs: {out}/ca.key exists; expected an empty directory (or --force to re-key)")
    out.mkdir(parents=True, exist_ok=True)
    extra = list(sans or [])
    leaves = [
        Leaf(f"router-{role}", f"{device}-router-{role}", True,
             (f"router-{role}", role, f"{device}-router-{role}", *DEFAULT_ROUTER_NAMES, *extra))
        for role in ROLES
    ]
    leaves.append(Leaf("observer", f"{device}-observer", False))
    for name in clients or []:
        if not name.replace("-", "").replace("_", "").isalnum():
            raise ConfigError(f"certs --client: expected letters, digits, '-' or '_', got {name!r}")
        leaves.append(Leaf(name, f"{device}-{name}", False))
    make_ca(out, device)
    for leaf in leaves:
        make_leaf(out, leaf, days)
    for junk in (".openssl.cnf", "ca.srl"):
        (out / junk).unlink(missing_ok=True)
    made = [out / "ca.pem", out / "ca.key"]
    made += [out / f"{leaf.name}.{ext}" for leaf in leaves for ext in ("pem", "key")]
    for role in ROLES:
        template = template_dir / f"router-{role}.json5.in"
        if not template.is_file():
            log.warning("certs: no template %s; router configs not written", template)
            continue
        cfg = out / f"router-{role}.json5"
        cfg.write_text(render_router_config(template, device, role, certs_dir))
        made.append(cfg)
    # The keys are readable by their owner only: chown the directory to the containers' user
    # (uid 1000) or copy it (docs/deployment.md).
    return made


@entry_point
def main(argv: list[str] | None = None) -> int:
    from wayguide.logs import setup_logging

    p = argparse.ArgumentParser(prog="wayguide certs", description=__doc__.split("\n\n")[0])
    p.add_argument("--device", required=True, help="device name (the <device> of wayguide/<device>/...)")
    p.add_argument("--out", required=True, help="directory for the certificates and router configs")
    p.add_argument("--san", action="append", default=[], help="extra router name or IP (repeatable)")
    p.add_argument("--client", action="append", default=[], help="extra client certificate NAME (repeatable)")
    p.add_argument("--days", type=int, default=LEAF_DAYS, help=f"leaf validity in days (default {LEAF_DAYS})")
    p.add_argument("--certs-dir", default=CONTAINER_CERTS_DIR,
                   help="where the routers will read the files (default /certs, the compose mount); "
                        "'.' writes the output directory's absolute path")
    p.add_argument("--force", action="store_true", help="overwrite an existing CA (re-key the device)")
    args = p.parse_args(argv)
    setup_logging()
    out = Path(args.out)
    certs_dir = str(out.resolve()) if args.certs_dir == "." else args.certs_dir
    made = make_device_certs(args.device, out, args.san, args.client, args.days, args.force, certs_dir)
    for path in made:
        print(path)
    return 0
