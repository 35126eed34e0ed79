"""`tdrive report BAG [--out DIR] [--json FILE] [--scene SCENE]`: tables, plots and a summary from a bag."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', help='a rosbag2 bag: its directory, or a .mcap or .db3 file')
    parser.add_argument('--out', metavar='DIR',
                        help='where to write report.md and the plots (default: BAG_report beside the bag)')
    parser.add_argument('--json', metavar='FILE', help='write the summary as JSON to FILE')
    parser.add_argument('--scene', metavar='SCENE',
                        help="the run's scene (file or shipped name): its travel and drive speed for the "
                             'status and the jam events')


def default_out(bag: str) -> str:
    from pathlib import Path

    path = Path(bag)
    return str(path.with_name((path.stem if path.is_file() else path.name) + '_report'))


def run(args: argparse.Namespace) -> int:
    import json

    from tdrive_sim.bag import BagError
    from tdrive_sim.cli import UsageError
    from tdrive_sim.report import write_report

    scene = None
    if args.scene:
        from tdrive_control.parameters import ParameterError
        from tdrive_sim.scene import load_scene

        try:
            scene = load_scene(args.scene)
        except ParameterError as error:
            raise UsageError(str(error)) from None
    out = args.out or default_out(args.bag)
    try:
        report = write_report(args.bag, out, scene)
    except BagError as error:
        raise UsageError(str(error)) from None
    s = report.summary
    print(f"tdrive report: {s.get('bag')}: " + ', '.join(
        part for part in (
            f"status {s['status']}" if 'status' in s else None,
            f"regime accuracy {s['regime_accuracy']:.1%}" if 'regime_accuracy' in s else None,
            (f"latency p50 {s['latency_ms']['p50']:.2f} ms, p99 {s['latency_ms']['p99']:.2f} ms"
             if 'latency_ms' in s else None),
            f"dropped {s.get('dropped', 0)}") if part))
    if 'paper' in s:
        table, peaks = s['paper']['table1'], s['paper']['peaks']
        print(f"  paper: {table['within_tolerance']} of {table['comparable']} comparable Table 1 cells within "
              f"{table['tolerance']:.0%}; peaks fall " + (', '.join(f'{r:.3f}' for r in peaks['fall_ratios']) or '-')
              + ' (ADAMS ' + ', '.join(f'{r:.3f}' for r in peaks['adams_fall_ratios']) + ')')
    for note in report.notes:
        print(f'  note: {note}')
    plots = ''.join(f', {path.name}' for key, path in report.files.items() if key != 'report')
    print(f"  wrote {report.files['report']}{plots}")
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(s, stream, indent=2)
    return 0
