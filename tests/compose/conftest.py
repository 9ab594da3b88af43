"""The compose stack under test: build the image, make certificates, bring compose.yaml up, faults.

Driven with the ``docker`` Python package (containers, networks, health, logs) and the compose
command line for up/down: ``$WAYGUIDE_COMPOSE`` if set (e.g. ``docker compose``, ``docker-compose``,
a path to a v2 binary), else ``docker compose`` (v2) if it answers, else ``docker-compose`` (1.29 or
v2). Every test session uses its own compose project (``wgtest<pid>``), so a developer's running
stack is never touched; what a killed earlier session left (its pytest process gone) is removed at
the start, and the teardown removes this session's containers and networks by their compose
labels even when ``compose down`` fails. With no Docker engine (or no compose command) every test
here is skipped, with the reason.

What runs where (compose.yaml): headset pod = router-headset, capture, voice; belt-pack pod =
router-beltpack, odometry, obstacles, crossroad; the link between the pods is ``link_net`` over
mutual TLS. The tests add two one-off containers in the headset's network namespace: the
*feeder* (``wayguide capture --source replay``: capture replaying a recording) and the *observer*
(``python -m wayguide.deploy observe``: JSON lines of what the headset hears).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DEVICE = "wg0"
#: Generous: a cold image build (debootstrap + wheels) takes ~3 min on these 2-core machines.
BUILD_TIMEOUT_S = 900
#: Services up and their healthchecks green (crossroad loads YOLO; 2 shared cores).
HEALTHY_TIMEOUT_S = 120
BELTPACK_SERVICES = ("odometry", "obstacles", "crossroad")
HEADSET_SERVICES = ("voice",)
ROUTERS = ("router-headset", "router-beltpack")
PODS = ("headset", "beltpack")


def _engine():
    try:
        import docker
    except ImportError as exc:
        return None, f"the docker Python package is not installed ({exc})"
    try:
        client = docker.from_env(timeout=30)
        client.ping()
        return client, ""
    except Exception as exc:  # docker raises several kinds; any of them means "no engine here"
        return None, f"no Docker engine answers ({type(exc).__name__}: {str(exc)[:160]})"


def _compose_command() -> list[str] | None:
    """The compose command line (wayguide.deploy.compose_command); a broken $WAYGUIDE_COMPOSE fails."""
    from wayguide.deploy import compose_command
    from wayguide.errors import ConfigError

    try:
        cc = compose_command()
    except ConfigError as exc:
        pytest.fail(str(exc))
    return None if cc is None else list(cc.argv)


#: Compose projects the compose tests and bench/e2e.py make: <prefix><pid of the pytest/bench process>.
TEST_PROJECT_PREFIXES = ("wgtest", "wge2e")
#: One-off containers of a test session carry this label (value: the project).
ONE_OFF_LABEL = "wayguide.test"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def _stale_projects(client) -> set[str]:
    """Test projects on this engine whose process is gone (a session killed before its teardown)."""
    projects: set[str] = set()
    for c in client.containers.list(all=True, filters={"label": "com.docker.compose.project"}):
        projects.add(c.labels.get("com.docker.compose.project", ""))
    for c in client.containers.list(all=True, filters={"label": ONE_OFF_LABEL}):
        projects.add(c.labels.get(ONE_OFF_LABEL, ""))
    for n in client.networks.list(filters={"label": "com.docker.compose.project"}):
        projects.add((n.attrs.get("Labels") or {}).get("com.docker.compose.project", ""))
    stale = set()
    for p in projects:
        for prefix in TEST_PROJECT_PREFIXES:
            pid = p[len(prefix):]
            if p.startswith(prefix) and pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                stale.add(p)
    return stale


def purge_project(client, project: str) -> list[str]:
    """Remove every container (compose's and one-offs) and network of ``project``; returns their names."""
    import docker.errors

    gone = []
    filters = [{"label": f"com.docker.compose.project={project}"}, {"label": f"{ONE_OFF_LABEL}={project}"}]
    for f in filters:
        for c in client.containers.list(all=True, filters=f):
            try:
                c.remove(force=True, v=True)
                gone.append(c.name)
            except docker.errors.NotFound:
                continue  # removed meanwhile
            except docker.errors.APIError as exc:
                print(f"purge {project}: container {c.name}: {exc}")
    for n in client.networks.list(filters={"label": f"com.docker.compose.project={project}"}):
        try:
            n.remove()
            gone.append(n.name)
        except docker.errors.NotFound:
            continue
        except docker.errors.APIError as exc:
            print(f"purge {project}: network {n.name}: {exc}")
    return gone


def missing_services(names) -> list[str]:
    """Services whose node module is not in the tree yet (the image would fail to start them)."""
    return [n for n in names if importlib.util.find_spec(f"services.{n}.node") is None]


def require_services(*names: str) -> None:
    missing = missing_services(names)
    if missing:
        pytest.skip(f"waits on services not written yet: {', '.join(f'services.{m}.node' for m in missing)}")


@pytest.fixture(scope="session")
def docker_client():
    client, why = _engine()
    if client is None:
        pytest.skip(why)
    compose = _compose_command()
    if compose is None:
        pytest.skip("no compose command (neither `docker compose` nor `docker-compose` works; "
                    "or set WAYGUIDE_COMPOSE)")
    for project in sorted(_stale_projects(client)):
        print(f"removing what a killed test session left: {project}: {purge_project(client, project)}")
    print(f"compose: {' '.join(compose)}")
    return client


@pytest.fixture(scope="session")
def walk_render(request):
    """The simulated walk's render, started in the background before the image build when a
    selected test replays it and it is not cached (tests/compose/recordings.py); None otherwise."""
    from tests.compose.recordings import start_render

    if not any("walk" in getattr(item, "fixturenames", ()) for item in request.session.items):
        yield None
        return
    if importlib.util.find_spec("services.capture.sim.cli") is None:
        yield None  # the walk fixture skips with the reason
        return
    proc = start_render()
    yield proc
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="session")
def image(docker_client, walk_render) -> str:
    """docker/build.sh: the base from debootstrap (once per machine), the image when sources changed.

    Returns the content tag (<repo>:src-<hash of the sources>): it keeps naming this tree's image
    even if another checkout on the engine rebuilds the moving tag meanwhile."""
    tag = os.environ.get("WG_IMAGE", "wayguide/wayguide:dev")
    t0 = time.monotonic()
    proc = subprocess.run(["bash", str(REPO / "docker" / "build.sh")], cwd=REPO, capture_output=True, text=True,
                          timeout=BUILD_TIMEOUT_S, env={**os.environ, "WAYGUIDE_IMAGE": tag})
    if proc.returncode != 0:
        pytest.fail(f"docker/build.sh failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    built = proc.stdout.strip().splitlines()[-1]
    print(f"image {built} ready in {time.monotonic() - t0:.0f} s")
    return built


def make_readable_by_container(path: Path) -> None:
    """The containers run as uid 1000: give it the test PKI (as root) or make it world-readable."""
    for p in [path, *path.rglob("*")]:
        if os.geteuid() == 0:
            os.chown(p, 1000, 1000)
        else:  # throw-away test keys in a temporary directory
            p.chmod(0o755 if p.is_dir() else 0o644)


@pytest.fixture(scope="session")
def certs(tmp_path_factory) -> Path:
    from wayguide.certs import make_device_certs

    out = tmp_path_factory.mktemp("certs") / DEVICE
    make_device_certs(DEVICE, out)  # configs point at /certs, the compose mount
    make_readable_by_container(out)
    return out


@dataclass
class Stack:
    client: object
    image: str
    project: str
    certs: Path
    recordings: Path
    compose: list[str]
    extra_env: dict[str, str] = field(default_factory=dict)
    one_offs: list = field(default_factory=list)

    # -- compose ------------------------------------------------------------------------------
    def env(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("WG_", "COMPOSE_"))}
        env.update({"COMPOSE_PROJECT_NAME": self.project, "WG_IMAGE": self.image, "WG_DEVICE": DEVICE,
                    "WG_CERTS": str(self.certs), "WG_RECORDINGS": str(self.recordings), "WG_VOICE_OUTPUT": "null",
                    **self.extra_env})
        return env

    def run_compose(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        proc = subprocess.run([*self.compose, "-f", str(REPO / "compose.yaml"), *args], cwd=REPO, env=self.env(),
                              capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0:
            raise AssertionError(f"{' '.join(self.compose)} {' '.join(args)} failed:\n{proc.stderr[-3000:]}")
        return proc

    def up(self, *services: str) -> None:
        self.run_compose("up", "-d", "--no-build", *services)

    def down(self) -> None:
        """compose down; whatever it leaves (or all, if it fails) goes by the project's labels."""
        failure = None
        try:
            self.run_compose("down", "-v", "-t", "2", timeout=180)
        except (AssertionError, subprocess.TimeoutExpired) as exc:
            failure = exc
        left = purge_project(self.client, self.project)
        if failure is not None:
            raise AssertionError(f"compose down failed (removed by label instead: {left}): {failure}")

    # -- containers ---------------------------------------------------------------------------
    def container(self, service: str):
        found = self.client.containers.list(all=True, filters={
            "label": [f"com.docker.compose.project={self.project}", f"com.docker.compose.service={service}"]})
        if not found:
            raise AssertionError(f"no container for service {service} in project {self.project}")
        return found[0]

    def health(self, service: str) -> str:
        c = self.container(service)
        c.reload()
        return (c.attrs["State"].get("Health") or {}).get("Status", c.status)

    def wait_healthy(self, services, timeout_s: float = HEALTHY_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        status = {}
        while time.monotonic() < deadline:
            status = {s: self.health(s) for s in services}
            if all(v == "healthy" for v in status.values()):
                return
            time.sleep(1.0)
        logs = {s: self.logs(s)[-1500:] for s, v in status.items() if v != "healthy"}
        raise AssertionError(f"not healthy within {timeout_s:.0f} s: {status}\n{logs}")

    def logs(self, service: str) -> str:
        return self.container(service).logs().decode(errors="replace")

    def restarts(self, service: str) -> int:
        c = self.container(service)
        c.reload()
        return int(c.attrs.get("RestartCount", 0))

    # -- faults -------------------------------------------------------------------------------
    @property
    def link_net(self):
        return self.client.networks.get(f"{self.project}_link_net")

    def cut_link(self) -> float:
        """Disconnect the headset from the link; returns the time (time.time()) the cut is in."""
        self.link_net.disconnect(self.container("headset"), force=True)
        return time.time()

    def restore_link(self) -> float:
        """Reconnect the headset; returns the time (time.time()) the reconnect was asked for. On two
        busy cores the Docker call can take a second or more, and the link can be up, and a service
        heard again, before it returns."""
        t_asked = time.time()
        self.link_net.connect(self.container("headset"), aliases=["headset", "router-headset"])
        return t_asked

    def crash(self, service: str) -> float:
        """Kill every process of the service (SIGKILL, like a crash): its restart policy brings it back.

        (``docker kill`` would count as a manual stop, which restart policies leave alone.)
        """
        self.container(service).exec_run(["sh", "-c", "kill -9 -1"], user="wayguide")
        return time.time()

    # -- one-off containers in the headset's network namespace --------------------------------
    def _bus_env(self) -> dict[str, str]:
        return {"WAYGUIDE_BUS_DEVICE": DEVICE, "WAYGUIDE_BUS_MODE": "client",
                "WAYGUIDE_BUS_CONNECT": "tcp/127.0.0.1:7447", "PYTHONUNBUFFERED": "1"}

    def one_off(self, name: str, command: list[str], entrypoint: list[str] | None = None, pod: str = "headset",
                volumes: dict | None = None):
        c = self.client.containers.run(
            self.image, command, entrypoint=entrypoint, name=f"{self.project}_{name}_{len(self.one_offs)}",
            network_mode=f"container:{self.container(pod).id}", environment=self._bus_env(), detach=True,
            volumes={str(self.recordings): {"bind": "/recordings", "mode": "ro"}, **(volumes or {})},
            labels={ONE_OFF_LABEL: self.project})
        self.one_offs.append(c)
        return c

    def start_observer(self, topics: list[str] | None = None):
        args = ["observe"] + [a for t in (topics or []) for a in ("--topic", t)]
        c = self.one_off("observer", args, entrypoint=["python", "-m", "wayguide.deploy"])
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if b'"observer": "ready"' in c.logs():
                return c
            time.sleep(0.2)
        raise AssertionError(f"observer did not start: {c.logs()[-2000:]!r}")

    def replay(self, recording_name: str, speed: float = 1.0, start_delay_s: float = 0.5):
        """capture itself, replaying a recording (side cameras only while crossroad enables them);
        it exits when the file ends."""
        return self.one_off("capture", ["capture", "--source", "replay", "--file", f"/recordings/{recording_name}",
                                        "--speed", str(speed), "--start-delay", f"{start_delay_s:.2f}"])


def observed(container) -> list[dict]:
    """The observer's JSON lines (other lines, e.g. warnings, are left out)."""
    out = []
    for line in container.logs(stdout=True, stderr=False).decode(errors="replace").splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out


def wait_exit(container, timeout_s: float) -> int:
    result = container.wait(timeout=timeout_s)
    return int(result.get("StatusCode", -1))


@pytest.fixture(scope="session")
def stack(docker_client, image, certs, tmp_path_factory):
    """compose.yaml up with the closed bus (mutual TLS between the pods), once for all the compose
    tests (each up/down costs ~20-30 s on 2 cores); down afterwards."""
    compose = _compose_command()
    recordings = tmp_path_factory.mktemp("recordings")
    recordings.chmod(0o755)
    st = Stack(docker_client, image, f"wgtest{os.getpid()}", certs, recordings, compose)
    t0 = time.monotonic()
    try:
        st.up(*PODS, *ROUTERS)
        st.wait_healthy(ROUTERS, 60)
        print(f"pods and routers healthy in {time.monotonic() - t0:.0f} s")
        yield st
    finally:
        st.down()
