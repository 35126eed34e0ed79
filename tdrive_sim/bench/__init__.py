"""`tdrive bench NAME`: the benchmarks. Each writes its report under docs/bench/ (or --out)."""
from __future__ import annotations

import argparse
import importlib

# name -> (module, one-line help); each module provides add_arguments(parser) and run(args).
BENCHES = {
    'solver': ('tdrive_sim.bench.solver', 'radial-preload solver: closed form against brentq and fixed point'),
    'detector': ('tdrive_sim.bench.detector', 'stage detector in the closed loop against the threshold classifier'),
    'control': ('tdrive_sim.bench.control', 'model controller against constant-preload baselines; robustness sweep'),
    'integrators': ('tdrive_sim.bench.integrators', "plant integrators: error against run time, ROS2 and solve_ivp's"),
    'loop': ('tdrive_sim.bench.loop', 'the ROS loop as processes: rate held, latency, drops, CPU per node; lockstep'),
    'soak': ('tdrive_sim.bench.soak', 'the stack at 1 kHz with the recorder for minutes: no drops, no memory growth'),
}
ON_DEMAND = ('soak',)
"""Benchmarks `tdrive bench all` leaves out: run them by name when wanted (the soak takes minutes)."""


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
