"""Configuration: one dataclass per component with defaults in code; a TOML file and
``--set a.b.c=value`` overrides on top; unknown keys refused with a "did you mean"."""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
import typing
from pathlib import Path

from .errors import GloProError

BUNDLED_CONFIGS = Path(__file__).parent / "configs"


def resolve_config(config: str | Path | None) -> Path:
    """A training config: ``None`` gives the bundled ``default.toml``; a path that exists is
    itself; a bare name such as ``hmr`` or ``hmr.toml`` that is not a file here is the bundled
    config of that name (``glopro_cli/configs/``), so `glopro train` runs from any directory."""
    if config is None:
        return BUNDLED_CONFIGS / "default.toml"
    path = Path(config)
    if path.exists() or len(path.parts) > 1:
        return path
    bundled = BUNDLED_CONFIGS / (path.name if path.suffix == ".toml" else f"{path.name}.toml")
    return bundled if bundled.is_file() else path


def parse_overrides(items: list[str]) -> dict:
    """``["a.b=1", "c=x"]`` -> ``{"a": {"b": 1}, "c": "x"}`` (TOML value syntax; bare words are
    strings)."""
    out: dict = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise GloProError(f"--set expects key=value or a.b.key=value, got {item!r}")
        try:
            value = tomllib.loads(f"x = {raw}")["x"]
        except tomllib.TOMLDecodeError:
            value = raw
        node = out
        *parents, last = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise GloProError(f"--set {key}: {p} is given both as a value and as a table")
        node[last] = value
    return out


def merge(base: dict, top: dict) -> dict:
    """``top`` over ``base``, tables merged key by key."""
    out = dict(base)
    for k, v in top.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


_SCALARS = {
    bool: lambda v: isinstance(v, bool),
    int: lambda v: isinstance(v, int) and not isinstance(v, bool),
    float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    str: lambda v: isinstance(v, str),
}


def build(cls, d: dict, source: str | Path | None = None, prefix: str = ""):
    """The dataclass ``cls`` from a (nested) dict; nested dataclass fields are built from their
    tables. An unknown key is a GloProError naming the dotted key and the closest known one."""
    if not isinstance(d, dict):
        raise GloProError(f"{prefix.rstrip('.') or 'the config'} must be a table, got {d!r}", source)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in d.items():
        if key not in fields:
            near = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean {prefix}{near[0]}?)" if near else f" (known: {', '.join(fields)})"
            raise GloProError(f"unknown config key {prefix}{key}{hint}", source)
        sub = hints.get(key)
        if dataclasses.is_dataclass(sub):
            value = build(sub, value, source, f"{prefix}{key}.")
        elif sub in _SCALARS and not _SCALARS[sub](value):
            raise GloProError(f"config key {prefix}{key} expects {sub.__name__}, got {value!r}", source)
        elif sub is float:
            value = float(value)
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise GloProError(f"bad config {prefix.rstrip('.') or 'value'}: {e}", source) from None
