"""Loading the vehicle config: the file given, or the shipped simulated vehicle when none is."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import msgspec
import msgspec.inspect as mi
import tomli_w

from edge.config.schema import Config
from edge.config.semantics import check_semantics
from edge.config.validate import Problem, check_value

SIM_VEHICLE = "sim-vehicle.toml"


class ConfigError(ValueError):
    """A config that cannot be used; ``problems`` lists every key at fault and why."""

    def __init__(self, source: str, problems: list[Problem]) -> None:
        self.source = source
        self.problems = problems
        lines = "\n".join(f"  {p}" for p in problems)
        super().__init__(f"invalid config {source}:\n{lines}")


def shipped_config_path() -> Path:
    """The complete config of the simulated vehicle, shipped as package data."""
    return Path(str(resources.files("edge") / "data" / SIM_VEHICLE))


def parse_toml(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, [Problem("", f"not valid TOML: {exc}")]) from None


def from_dict(raw: dict[str, Any], source: str = "<dict>") -> Config:
    """A typed config from a TOML tree, or ConfigError with every problem found."""
    problems: list[Problem] = []
    check_value(mi.type_info(Config), raw, "", problems)
    if problems:
        raise ConfigError(source, problems)
    try:
        cfg = msgspec.convert(raw, Config, strict=False)
    except msgspec.ValidationError as exc:  # the walker should have caught it; keep the message clear anyway
        raise ConfigError(source, [Problem("", str(exc))]) from None
    problems = check_semantics(cfg)
    if problems:
        raise ConfigError(source, problems)
    return cfg


def load_config(path: str | Path | None = None) -> Config:
    """The config at ``path``; the shipped simulated vehicle only when ``path`` is None.

    A path given but missing is an error, never a fallback.
    """
    file = shipped_config_path() if path is None else Path(path)
    source = str(file)
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(source, [Problem("", "file not found")]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(source, [Problem("", f"cannot read: {exc}")]) from None
    return from_dict(parse_toml(text, source), source)


def to_dict(cfg: Config) -> dict[str, Any]:
    """The effective config (defaults filled in) as a TOML-ready tree (no None values)."""

    def strip(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if x is not None}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    tree: dict[str, Any] = strip(msgspec.to_builtins(cfg))
    return tree


def to_toml(cfg: Config) -> str:
    return tomli_w.dumps(to_dict(cfg))
