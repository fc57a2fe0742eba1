"""``rewag bench <name>``: benchmarks of the simulator, the network and the filter."""

from __future__ import annotations

import argparse
import importlib

from rewag_ros.base.errors import check_registry

HELP = ('benchmarks: sim (render rates), model (backbone/head/satellite), filter (update time), '
        'field (warp-field table scores per update), '
        'node (malformed-message fuzz against a live geolocalizer)')

# name -> module defining add_arguments(parser) and run(ns) -> int
BENCHES: dict[str, str] = {
    'sim': 'rewag_ros.tools.sim_benchmark',
    'model': 'rewag_ros.tools.model_benchmark',
    'filter': 'rewag_ros.tools.filter_benchmark',
    'field': 'rewag_ros.tools.field_benchmark',
    'node': 'rewag_ros.tools.fuzz_benchmark',
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest='bench', metavar='BENCH', required=True)
    for name, module_name in BENCHES.items():
        p = sub.add_parser(name, help=f'benchmark: {name}')
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            p.set_defaults(_bench_error=str(exc))
            continue
        module.add_arguments(p)
        p.set_defaults(_bench_run=module.run)


def run(ns: argparse.Namespace) -> int:
    check_registry(BENCHES, ns.bench, 'benchmark')
    if getattr(ns, '_bench_error', None):
        print(f'benchmark {ns.bench} unavailable: {ns._bench_error}')
        return 1
    return ns._bench_run(ns)
