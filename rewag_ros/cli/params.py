"""``rewag params``: the geolocalizer's parameters, generated from the config dataclass fields."""

from __future__ import annotations

import argparse

HELP = ('node parameters from the config fields: print the table, regenerate '
        'config/geolocalizer.yaml and the doc/node.md table (--write), or check them (--check)')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``--write`` / ``--check`` / ``--root``."""
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument('--write', action='store_true',
                      help='rewrite the generated files that differ from the fields')
    mode.add_argument('--check', action='store_true',
                      help='exit 1 listing the generated files that differ from the fields')
    parser.add_argument('--root', default=None,
                        help='source tree holding config/ and doc/ (default: the package\'s)')


def run(ns: argparse.Namespace) -> int:
    """Print, write or check the generated parameter files."""
    from rewag_ros.base.paths import share_dir
    from rewag_ros.nodes import parameter_docs as docs
    root = ns.root or share_dir()
    if ns.write:
        for path in docs.write(root):
            print(f'wrote {path}')
        return 0
    if ns.check:
        stale = docs.stale(root)
        for path in stale:
            print(f'stale: {path} (regenerate with rewag params --write)')
        return 1 if stale else 0
    print(docs.table_markdown(docs.node_specs()), end='')
    return 0
