"""wayguide.deploy.compose_command: $WAYGUIDE_COMPOSE first, else the v2 plugin, else docker-compose."""

from __future__ import annotations

import stat

import pytest

from wayguide import deploy
from wayguide.deploy import ComposeCommand, compose_command
from wayguide.errors import ConfigError


def fake_compose(tmp_path, name: str, version: str, rc: int = 0) -> str:
    """A stand-in compose binary answering `version --short`."""
    path = tmp_path / name
    path.write_text(f"#!/bin/sh\n[ \"$1\" = version ] && echo '{version}' && exit {rc}\nexit 1\n")
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return str(path)


def test_env_names_the_command(tmp_path):
    exe = fake_compose(tmp_path, "compose-v2", "v2.26.1")
    cc = compose_command({deploy.COMPOSE_ENV: exe})
    assert cc == ComposeCommand((exe,), "2.26.1") and cc.major == 2


def test_a_broken_env_command_is_an_error_not_a_fallback(tmp_path):
    exe = fake_compose(tmp_path, "broken", "", rc=1)
    with pytest.raises(ConfigError, match=deploy.COMPOSE_ENV):
        compose_command({deploy.COMPOSE_ENV: exe})


def test_auto_detect_takes_the_first_that_answers(tmp_path, monkeypatch):
    v1 = fake_compose(tmp_path, "docker-compose", "1.29.2")
    monkeypatch.setattr(deploy, "COMPOSE_CANDIDATES", (("/nonexistent/docker", "compose"), (v1,)))
    assert compose_command({}) == ComposeCommand((v1,), "1.29.2")


def test_docker_without_the_plugin_does_not_count(tmp_path, monkeypatch):
    # `docker compose` with no plugin prints docker's usage (exit 0 on some versions), not a version
    docker = tmp_path / "docker"
    docker.write_text("#!/bin/sh\necho 'Usage:  docker [OPTIONS] COMMAND'\nexit 0\n")
    docker.chmod(0o755)
    docker = str(docker)
    monkeypatch.setattr(deploy, "COMPOSE_CANDIDATES", ((docker, "compose"),))
    assert compose_command({}) is None


def test_container_names_differ_between_v1_and_v2():
    assert ComposeCommand(("docker-compose",), "1.29.2").container_name("p", "voice") == "p_voice_1"
    assert ComposeCommand(("docker", "compose"), "2.26.1").container_name("p", "voice") == "p-voice-1"
