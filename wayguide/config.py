"""Typed configuration: dataclass sections filled from a TOML file, then environment variables.

Each service defines its own section as a dataclass (``services/<name>/config.py``) and loads it
with :func:`load_section`. Precedence: defaults < file (``[section]`` table) < environment
(``WAYGUIDE_<SECTION>_<FIELD>``, e.g. ``WAYGUIDE_OBSTACLES_CORRIDOR_WIDTH_M=1.2``) < explicit
overrides (command-line flags). Unknown keys and wrong types are errors that say which key,
expected vs actual. :func:`write_effective` writes what was used next to a recording or result.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tomllib
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from wayguide.errors import ConfigError

ENV_PREFIX = "WAYGUIDE_"
CONFIG_ENV = "WAYGUIDE_CONFIG"

T = TypeVar("T")


def config_path(explicit: str | os.PathLike | None = None) -> Path | None:
    """The config file in use: the explicit one, else $WAYGUIDE_CONFIG, else none."""
    chosen = explicit or os.environ.get(CONFIG_ENV)
    if not chosen:
        return None
    path = Path(chosen)
    if not path.is_file():
        raise ConfigError(f"config file: expected an existing TOML file, got {str(path)!r}")
    return path


def read_file(path: Path | None) -> dict[str, Any]:
    if path is None:
        return {}
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path}: not valid TOML ({exc})") from None



def _finite(where: str, number: float) -> float:
    """A number from a file or the environment must be finite: ``nan`` compares false with
    everything, so a threshold of nan switches its check off (a stale_s of nan never calls
    frames stale); ``inf`` does the same to a "too old" test."""
    if not math.isfinite(number):
        raise ConfigError(f"{where}: expected a finite number, got {number!r}")
    return number

def _coerce(where: str, tp: Any, value: Any, from_env: bool) -> Any:
    origin = get_origin(tp)
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None or (from_env and str(value).lower() in ("", "none", "null")):
            return None
        return _coerce(where, args[0], value, from_env)
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{where}: expected one of {list(allowed)}, got {value!r}")
        return value
    if origin in (list, tuple):
        (item_tp, *_) = get_args(tp) or (str,)
        if from_env and isinstance(value, str):
            text = value.strip()
            value = json.loads(text) if text.startswith("[") else [v for v in text.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__} {value!r}")
        return [_coerce(f"{where}[{i}]", item_tp, v, from_env) for i, v in enumerate(value)]
    if tp is bool:
        if from_env and isinstance(value, str):
            low = value.strip().lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if from_env and isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                raise ConfigError(f"{where}: expected an integer, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if from_env and isinstance(value, str):
            try:
                number = float(value)
            except ValueError:
                raise ConfigError(f"{where}: expected a number, got {value!r}") from None
            return _finite(where, number)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return _finite(where, float(value))
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported config type {tp}")


def load_section(
    cls: type[T],
    section: str,
    path: Path | None = None,
    overrides: dict[str, Any] | None = None,
    env: dict[str, str] | None = None,
) -> T:
    """Build ``cls`` (a dataclass) from defaults, file section, environment and overrides."""
    env = os.environ if env is None else env
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    table = read_file(path).get(section, {})
    if not isinstance(table, dict):
        raise ConfigError(f"config [{section}]: expected a table, got {type(table).__name__}")
    unknown = set(table) - names
    if unknown:
        raise ConfigError(f"config [{section}]: unknown key(s) {sorted(unknown)}; expected some of {sorted(names)}")
    for name, value in table.items():
        values[name] = _coerce(f"config [{section}].{name}", hints[name], value, from_env=False)
    prefix = f"{ENV_PREFIX}{section.upper()}_"
    for env_name, raw in env.items():
        if not env_name.startswith(prefix):
            continue
        name = env_name[len(prefix):].lower()
        if name not in names:
            raise ConfigError(f"environment {env_name}: unknown key {name!r}; expected some of {sorted(names)}")
        values[name] = _coerce(f"environment {env_name}", hints[name], raw, from_env=True)
    for name, value in (overrides or {}).items():
        if value is None:
            continue
        if name not in names:
            raise ConfigError(f"override {name!r}: unknown key for [{section}]")
        values[name] = _coerce(f"option --{name.replace('_', '-')}", hints[name], value, from_env=isinstance(value, str))
    try:
        obj = cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"config [{section}]: {exc}") from None
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj


def as_dict(*sections: tuple[str, Any]) -> dict[str, Any]:
    return {name: dataclasses.asdict(obj) for name, obj in sections}


def write_effective(path: str | os.PathLike, sections: dict[str, Any]) -> Path:
    """Write the effective configuration (JSON, one object per section) to ``path``."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    plain = {k: (dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v) for k, v in sections.items()}
    out.write_text(json.dumps(plain, indent=2, sort_keys=True, default=str) + "\n")
    return out


def effective_path_for(result: str | os.PathLike) -> Path:
    """``walk.mcap`` -> ``walk.config.json`` beside it."""
    p = Path(result)
    return p.with_name(p.stem + ".config.json")
