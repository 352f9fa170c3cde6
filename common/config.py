"""Typed configuration: Structs decoded strictly from TOML files in ``deploy/``.

Unknown fields are errors and every error names the file and the field path (``$.a.b``).
Command-line flags override file values through :func:`override`.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import msgspec

from .errors import ConfigError

T = TypeVar("T")

def deploy_dir() -> Path:
    """The shipped ``deploy/`` folder (package data of ``mazebot.deploy``; in a source
    checkout, the repository's ``deploy/``)."""
    return Path(str(resources.files("mazebot.deploy")))


def deploy_path(name: str, *, config_dir: Path | None = None) -> Path:
    """A configuration file: ``config_dir/name`` when a config folder is given and holds it
    (users override the shipped files one by one), else the shipped ``deploy/name``."""
    if config_dir is not None:
        p = Path(config_dir) / name
        if p.exists():
            return p
    return deploy_dir() / name


def load_config(path: str | Path, typ: type[T], *, section: str | None = None) -> T:
    """Decode a TOML file (or one table of it) into ``typ``, strictly."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read config: {e.strerror}") from e
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not a TOML text file (byte {e.start} is not UTF-8)") from e
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: invalid TOML: {e}") from e
    if section is not None:
        if section not in raw:
            raise ConfigError(f"{p}: missing table [{section}]")
        raw = raw[section]
    return convert(raw, typ, source=str(p))


def convert(raw: Any, typ: type[T], *, source: str) -> T:
    try:
        return msgspec.convert(raw, typ, strict=True)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{source}: {e}") from e


def override(cfg: T, source: str = "command line", **changes: Any) -> T:
    """A copy of ``cfg`` with the non-None ``changes`` applied, validated again."""
    changes = {k: v for k, v in changes.items() if v is not None}
    if not changes:
        return cfg
    raw = msgspec.to_builtins(cfg)
    for k, v in changes.items():
        if k not in raw:
            raise ConfigError(f"{source}: unknown option {k!r} for {type(cfg).__name__}")
        raw[k] = msgspec.to_builtins(v)
    return convert(raw, type(cfg), source=source)
