"""
One config path for every ``rewag`` subcommand: dataclass defaults < ``--config`` YAML < flags.

A subcommand declares each flag that sets a config field with `option` (the field's dotted path
in the config dataclass); the flag's type, choices, ``nargs``, help text and shown default come
from the field, and the flag has no argparse default, so the namespace holds it only when the
user gave it. `resolve` then builds the config from the dataclass defaults, the ``--config``
YAML (unknown keys refused) and, on top, exactly the flags that were given: a YAML value is never
overwritten by a flag the user did not type. The resolved config is what the subcommand runs and
what it saves next to its artifacts.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar

T = TypeVar('T')
DEST = 'config_field:'   # namespace attribute prefix of the flags that set config fields


def _unwrap(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def field_of(cls: type, path: str) -> tuple[dataclasses.Field, Any, Any]:
    """Return ``(field, annotation, default)`` of the dotted ``path`` in dataclass ``cls``."""
    obj: Any = cls()
    parts = path.split('.')
    for i, name in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(type(obj))}
        if name not in fields:
            raise KeyError(f'{type(obj).__name__} has no field {name!r} ({path})')
        hint = typing.get_type_hints(type(obj))[name]
        if i == len(parts) - 1:
            return fields[name], _unwrap(hint), getattr(obj, name)
        obj = getattr(obj, name)
    raise KeyError(path)


def _infer(tp: Any, kw: dict) -> None:
    """Fill ``type``/``choices``/``nargs`` of an argparse option from a field annotation."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        kw.setdefault('choices', list(args))
        kw.setdefault('type', type(args[0]))
    elif origin in (tuple, list):
        item = args[0] if args else str
        kw.setdefault('type', item)
        if origin is tuple and args and args[-1] is not Ellipsis:
            kw.setdefault('nargs', len(args))
        else:
            kw.setdefault('nargs', '*')
    elif tp in (int, float, str):
        kw.setdefault('type', tp)
    elif tp is bool:
        raise TypeError('a bool field needs action=store_true or store_false')


def _shown(value: Any) -> str:
    if isinstance(value, (tuple, list)):
        return ' '.join(map(str, value)) or 'none'
    return 'unset' if value is None or value == '' else str(value)


def option(parser, flags: str | tuple[str, ...], cls: type | None, path: str,
           **kw: Any) -> None:
    """
    Add a flag that sets field ``path`` (dotted) of config ``cls``, present only when given.

    ``kw`` goes to ``add_argument``; ``help`` defaults to the field's description and the
    field's default is appended. ``parser`` may be a parser or an argument group. With ``cls``
    None (a config class too costly to import for ``--help``) ``kw`` must give type and help.
    """
    flags = (flags,) if isinstance(flags, str) else tuple(flags)
    if cls is None:
        parser.add_argument(*flags, dest=DEST + path, default=argparse.SUPPRESS, **kw)
        return
    f, tp, default = field_of(cls, path)
    if kw.get('action') not in ('store_true', 'store_false'):
        _infer(tp, kw)
        text = kw.pop('help', None) or f.metadata.get('description') or path
        text = f'{text} (default: {_shown(default)})'
    else:
        text = kw.pop('help', None) or f.metadata.get('description') or path
    kw['help'] = text.replace('%', '%%')
    if 'choices' not in kw and kw.get('action') is None:
        kw.setdefault('metavar', flags[0].lstrip('-').upper().replace('-', '_'))
    parser.add_argument(*flags, dest=DEST + path, default=argparse.SUPPRESS, **kw)


def add_config(parser, cls: type, section: str | None = None) -> None:
    """Add ``--config YAML`` (fields of ``cls``; the flags given on the command line win)."""
    where = f'a {section}: section of ' if section else ''
    parser.add_argument('--config', type=Path, default=None, metavar='YAML',
                        help=f'YAML with {where}{cls.__name__} fields (unknown keys are '
                             f'refused); flags given on the command line override it')


def given(ns: argparse.Namespace) -> dict[str, Any]:
    """Return the nested mapping of the config fields whose flags were given."""
    out: dict[str, Any] = {}
    for key, value in vars(ns).items():
        if not key.startswith(DEST):
            continue
        parts = key[len(DEST):].split('.')
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = value
    return out


def resolve(cls: type[T], ns: argparse.Namespace, extra: Mapping | None = None,
            section: str | None = None) -> T:
    """
    Build config ``cls``: its defaults, the ``--config`` YAML, then the flags given.

    ``extra`` (nested, applied last) holds values a subcommand derives from flags that are not
    one field each.
    """
    from rewag_ros.base.config import from_dict, merge, read_yaml
    data = merge(read_yaml(getattr(ns, 'config', None), section), given(ns))
    return from_dict(cls, merge(data, extra or {}))


__all__ = ['add_config', 'field_of', 'given', 'option', 'resolve']
