"""``rewag info``: where the package, its share directory and its default files are."""

from __future__ import annotations

import argparse

HELP = 'print package version, share directory and the default config/model/DB paths'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    del parser


def run(ns: argparse.Namespace) -> int:
    del ns
    from rewag_ros import __version__
    from rewag_ros.base.paths import default_paths, share_dir
    print(f'rewag_ros {__version__}')
    print(f'share dir: {share_dir()}')
    for name, path in default_paths().items():
        print(f'{name}: {path} ({"present" if path.exists() else "missing"})')
    return 0
