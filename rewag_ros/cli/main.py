"""
``rewag`` entry point: an explicit registry of subcommands, each in its own module.

A subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(ns) -> int``. Modules are imported lazily so ``rewag --help`` stays fast and a
missing optional dependency only breaks the subcommand that needs it.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from rewag_ros.base.errors import RewagError

# name -> module path; the order is the order shown by --help.
COMMANDS: dict[str, str] = {
    'info': 'rewag_ros.cli.info',
    'sim': 'rewag_ros.cli.sim',
    'train': 'rewag_ros.cli.train',
    'eval-pairs': 'rewag_ros.cli.eval_pairs',
    'eval-tour': 'rewag_ros.cli.eval_tour',
    'pairs': 'rewag_ros.cli.pairs',
    'warp-field': 'rewag_ros.cli.warp_field',
    'db': 'rewag_ros.cli.db',
    'calibrate': 'rewag_ros.cli.calibrate',
    'eval': 'rewag_ros.cli.eval',
    'params': 'rewag_ros.cli.params',
    'bench': 'rewag_ros.cli.bench',
    'demo': 'rewag_ros.cli.demo',
}


def _load(name: str):
    return importlib.import_module(COMMANDS[name])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='rewag',
        description='ReWAG wide-area geolocalization: simulate drives, train the pose-aware '
                    'Siamese network, build tile databases, evaluate and benchmark.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name in COMMANDS:
        try:
            module = _load(name)
        except ImportError as exc:
            sub.add_parser(name, help=f'(unavailable: {exc})')
            continue
        # argparse %-formats help strings; a literal '%' (as in 'R@1%') must be escaped.
        text = module.HELP.replace('%', '%%')
        p = sub.add_parser(name, help=text, description=text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``rewag`` with ``argv`` (default: ``sys.argv[1:]``); return the exit code."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    parser = build_parser()
    ns = parser.parse_args(argv)
    if not getattr(ns, '_run', None):
        parser.print_help()
        return 0 if ns.command is None else 2
    try:
        return int(ns._run(ns) or 0)
    except RewagError as exc:
        print(f'rewag {ns.command}: error: {exc}', file=sys.stderr)
        return 1
    except BrokenPipeError:
        # the reader went away (`rewag db info DB | head`): no traceback, and none again when
        # the interpreter flushes stdout at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141                      # 128 + SIGPIPE, as a shell tool killed by it


if __name__ == '__main__':
    sys.exit(main())
