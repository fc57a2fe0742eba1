"""
Frozen-dataclass configuration: defaults in code, overrides from YAML, unknown keys rejected.

Every tool and artifact uses one config dataclass (nested dataclasses allowed). `from_dict`
merges a (partial) mapping onto the defaults; `load_config` reads YAML; `dump_config` writes the
fully resolved config so it can be stored next to the artifact that it produced.

`param` declares a field together with its description and inclusive range, the one place they
live: `check_ranges` validates them, and the node's parameter descriptors, the generated node
YAML, the parameter tables and the command-line help all read them from the field.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from rewag_ros.base.errors import ConfigError

T = TypeVar('T')


def param(default: Any = dataclasses.MISSING, description: str = '',
          range: tuple[float | None, float | None] | None = None, *,
          factory: Any = None) -> Any:
    """Return a dataclass field with ``description`` and inclusive ``range`` in its metadata."""
    meta = {'description': description, 'range': range}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def field_range(f: dataclasses.Field) -> tuple[float | None, float | None] | None:
    """Return the inclusive ``(lo, hi)`` range of a `param` field (None: unchecked/open end)."""
    return f.metadata.get('range')


def in_range(value: float, rng: tuple[float | None, float | None]) -> bool:
    """Return whether ``value`` lies in the inclusive `param` range ``rng`` (None: open end)."""
    lo, hi = rng
    return (lo is None or lo <= value) and (hi is None or value <= hi)


def check_ranges(cfg: Any) -> None:
    """Raise `ConfigError` naming the first field of ``cfg`` outside its `param` range."""
    for f in dataclasses.fields(cfg):
        rng, value = field_range(f), getattr(cfg, f.name)
        if rng is None or value is None or isinstance(value, (tuple, list)):
            continue
        if not in_range(value, rng):
            raise ConfigError(f'{type(cfg).__name__}.{f.name} must be in '
                              f'{range_text(rng)}, got {value!r}')


def range_text(rng: tuple[float | None, float | None]) -> str:
    """Return ``'[lo, hi]'`` of a `param` range (an open end, None, is written as an infinity)."""
    lo = '-inf' if rng[0] is None else f'{rng[0]:g}'
    hi = 'inf' if rng[1] is None else f'{rng[1]:g}'
    return f'[{lo}, {hi}]'


def _field_types(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Convert a YAML value to the annotated type, or raise `ConfigError` saying where."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f'{where}: {value!r} matches none of {tp}')
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f'{where}: expected a mapping for {tp.__name__}, got {value!r}')
        return from_dict(tp, value, _where=where)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f'{where}: {value!r} is not one of {list(args)}')
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f'{where}: expected a sequence, got {value!r}')
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f'{where}: expected {len(args)} items, got {len(value)}')
            return tuple(_coerce(v, a, f'{where}[{i}]') for i, (v, a) in
                         enumerate(zip(value, args)))
        item = args[0] if args else Any
        out = [_coerce(v, item, f'{where}[{i}]') for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f'{where}: expected a mapping, got {value!r}')
        return dict(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{where}: expected a number, got {value!r}')
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f'{where}: expected an integer, got {value!r}')
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f'{where}: expected true/false, got {value!r}')
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f'{where}: expected a string, got {value!r}')
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(f'{where}: expected {tp.__name__}, got {value!r}')
    return value


def from_dict(cls: type[T], data: Mapping[str, Any] | None = None, *, _where: str = '') -> T:
    """Build ``cls`` from its defaults overridden by ``data``; unknown keys raise `ConfigError`."""
    data = dict(data or {})
    types_ = _field_types(cls)
    unknown = sorted(set(data) - set(types_))
    if unknown:
        prefix = f'{_where}: ' if _where else ''
        raise ConfigError(f'{prefix}unknown key(s) {unknown} for {cls.__name__}; '
                          f'valid keys: {sorted(types_)}')
    kwargs = {}
    for name, value in data.items():
        where = f'{_where}.{name}' if _where else name
        tp = types_[name]
        if dataclasses.is_dataclass(tp) and isinstance(value, Mapping):
            # Nested sections merge onto their own defaults, so partial overrides work.
            kwargs[name] = from_dict(tp, value, _where=where)
        else:
            kwargs[name] = _coerce(value, tp, where)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f'{cls.__name__}: {exc}') from exc


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``over`` onto ``base``: nested mappings merge key by key, other values win."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def replace(cfg: T, **changes: Any) -> T:
    """Return a copy of a frozen config with ``changes`` applied (validated like YAML)."""
    merged = to_dict(cfg)
    merged.update(changes)
    return from_dict(type(cfg), merged)


def to_dict(cfg: Any) -> dict[str, Any]:
    """Return a plain (YAML/JSON-safe) dict of a config dataclass, nested sections included."""
    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, Path):
            return str(v)
        return v
    return plain(cfg)


def read_yaml(path: str | Path | None, section: str | None = None) -> dict[str, Any]:
    """Return the mapping in a YAML file (or in its top-level ``section``); {} without a path."""
    if not path:
        return {}
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f'config file {path} does not exist')
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {exc}') from exc
    if section is not None and isinstance(data, Mapping):
        data = data.get(section, {}) or {}
    if not isinstance(data, Mapping):
        raise ConfigError(f'{path}: expected a mapping at the top level')
    return dict(data)


def load_config(cls: type[T], path: str | Path | None, section: str | None = None) -> T:
    """Load ``cls`` from a YAML file (optionally one top-level ``section`` of it)."""
    return from_dict(cls, read_yaml(path, section))


def dump_config(cfg: Any, path: str | Path) -> Path:
    """Write the resolved config as YAML and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    return path


def config_hash(cfg: Any) -> str:
    """Return a short stable hash of a resolved config (ties artifacts to their config)."""
    blob = json.dumps(to_dict(cfg), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
