from dataclasses import dataclass, field
import json

import pytest

from wayguide.bus import BusConfig
from wayguide.config import load_section, write_effective
from wayguide.errors import ConfigError


@dataclass
class Demo:
    height_m: float = 1.6
    name: str = "x"
    enabled: bool = False
    count: int = 3
    items: list[str] = field(default_factory=list)


def test_precedence_file_env_override(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[demo]\nheight_m = 1.7\nname = "file"\ncount = 5\n')
    env = {"WAYGUIDE_DEMO_NAME": "env", "WAYGUIDE_DEMO_ENABLED": "true", "WAYGUIDE_DEMO_ITEMS": "a,b"}
    cfg = load_section(Demo, "demo", f, overrides={"count": 9}, env=env)
    assert cfg == Demo(1.7, "env", True, 9, ["a", "b"])


def test_errors_say_expected_vs_actual(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[demo]\nheight_m = "tall"\n')
    with pytest.raises(ConfigError, match=r"\[demo\].height_m: expected a number, got 'tall'"):
        load_section(Demo, "demo", f, env={})
    f.write_text('[demo]\nheigth_m = 1.0\n')
    with pytest.raises(ConfigError, match="unknown key"):
        load_section(Demo, "demo", f, env={})
    with pytest.raises(ConfigError, match="WAYGUIDE_DEMO_COUNT: expected an integer"):
        load_section(Demo, "demo", None, env={"WAYGUIDE_DEMO_COUNT": "many"})
    f.write_text("[demo\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_section(Demo, "demo", f, env={})


def test_bus_config_validation():
    with pytest.raises(ConfigError, match="mode"):
        load_section(BusConfig, "bus", None, env={"WAYGUIDE_BUS_MODE": "mesh"})
    with pytest.raises(ConfigError, match="client needs"):
        load_section(BusConfig, "bus", None, env={"WAYGUIDE_BUS_MODE": "client"})


def test_write_effective(tmp_path):
    out = write_effective(tmp_path / "r.config.json", {"demo": Demo()})
    assert json.loads(out.read_text())["demo"]["height_m"] == 1.6


@pytest.mark.parametrize("raw", ["nan", "inf", "-inf", "NaN"])
def test_a_threshold_of_nan_or_inf_is_refused(raw):
    """nan compares false with everything: a stale_s of nan would never call frames stale (the
    crossroad could then say CROSS on frozen data)."""
    from services.crossroad.config import CrossroadConfig
    from wayguide.config import load_section

    with pytest.raises(ConfigError, match="finite"):
        load_section(CrossroadConfig, "crossroad", None, env={"WAYGUIDE_CROSSROAD_STALE_S": raw})


def test_a_nan_in_a_config_file_is_refused(tmp_path):
    from services.crossroad.config import CrossroadConfig
    from wayguide.config import load_section

    p = tmp_path / "wayguide.toml"
    p.write_text("[crossroad]\nstale_s = nan\n")
    with pytest.raises(ConfigError, match="finite"):
        load_section(CrossroadConfig, "crossroad", p)
