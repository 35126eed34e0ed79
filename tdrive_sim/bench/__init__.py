"""`tdrive bench NAME`: the benchmarks. Each writes its report under docs/bench/ (or --out)."""
from __future__ import annotations

import argparse
import importlib

# name -> (module, one-line help); each module provides add_arguments(parser) and run(args).
BENCHES = {
    'solver': ('tdrive_sim.bench.solver', 'radial-preload solver: closed form against brentq and fixed point'),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest='bench', required=True, metavar='NAME')
    for name, (module_name, help_text) in BENCHES.items():
        bench = sub.add_parser(name, help=help_text, description=help_text)
        bench.set_defaults(_bench_module=module_name)
        importlib.import_module(module_name).add_arguments(bench)


def run(args: argparse.Namespace) -> int:
    return importlib.import_module(args._bench_module).run(args)
