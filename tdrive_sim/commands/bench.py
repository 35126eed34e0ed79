"""`tdrive bench NAME`: the benchmarks of `tdrive_sim.bench.BENCHES`, or `all` of them but the on-demand ones."""
from __future__ import annotations

import argparse
import importlib

from tdrive_sim.bench import BENCHES, ON_DEMAND


def _parser(name: str) -> argparse.ArgumentParser:
    module_name, help_text = BENCHES[name]
    parser = argparse.ArgumentParser(prog=f'tdrive bench {name}', description=help_text)
    importlib.import_module(module_name).add_arguments(parser)
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest='bench', required=True, metavar='NAME')
    for name, (module_name, help_text) in BENCHES.items():
        bench = sub.add_parser(name, help=help_text, description=help_text)
        bench.set_defaults(_bench_module=module_name)
        importlib.import_module(module_name).add_arguments(bench)
    sub.add_parser('all', help='every benchmark above but ' + ', '.join(ON_DEMAND) +
                   ', with its default settings, one after the other')


def run(args: argparse.Namespace) -> int:
    if args.bench == 'all':
        status = 0
        for name, (module_name, _help) in BENCHES.items():
            if name in ON_DEMAND:
                continue
            print(f'== tdrive bench {name}', flush=True)
            status = max(status, int(importlib.import_module(module_name).run(_parser(name).parse_args([])) or 0))
        return status
    return importlib.import_module(args._bench_module).run(args)
