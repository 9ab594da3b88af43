import pytest

from services.voice.config import DEFAULT_WATCHED, VoiceConfig
from services.voice.node import build_parser, config_from_args
from wayguide.config import load_section
from wayguide.errors import ConfigError


def test_defaults_watch_the_services_the_user_relies_on():
    cfg = load_section(VoiceConfig, "voice", None, env={})
    assert cfg.backend == "espeak" and cfg.language == "en"
    assert set(DEFAULT_WATCHED) == {"obstacles", "crossroad", "odometry", "capture"}


def test_file_env_and_flags(tmp_path, monkeypatch):
    f = tmp_path / "w.toml"
    f.write_text('[voice]\nlanguage = "de"\ncooldown_s = 2.0\nwatched = ["obstacles"]\n')
    cfg = load_section(VoiceConfig, "voice", f, env={"WAYGUIDE_VOICE_RATE_WPM": "200"})
    assert (cfg.language, cfg.cooldown_s, cfg.watched, cfg.rate_wpm) == ("de", 2.0, ["obstacles"], 200)
    monkeypatch.delenv("WAYGUIDE_CONFIG", raising=False)
    args = build_parser().parse_args(["--watched", "", "--output", "null", "--cooldown-s", "1"])
    cfg = config_from_args(args)
    assert cfg.watched == [] and cfg.output == "null" and cfg.cooldown_s == 1.0
    args = build_parser().parse_args(["--watched", "obstacles,crossroad"])
    assert config_from_args(args).watched == ["obstacles", "crossroad"]


@pytest.mark.parametrize("field,value", [("backend", "festival"), ("output", "speaker"), ("language", "xx"),
                                         ("rate_wpm", 20), ("max_pending", 0), ("cooldown_s", -1.0)])
def test_bad_values_say_what_was_expected(field, value):
    with pytest.raises(ConfigError, match="expected"):
        VoiceConfig(**{field: value}).validate()
