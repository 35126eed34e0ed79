"""`tdrive sim SCENE [--set name=value ...] [--json FILE]`: a scene in one process, without ROS."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('scene', nargs='?', help='scene file or shipped scene name (e.g. prototype)')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='override a scene parameter (repeatable); sensors.NAME for a sensor parameter')
    parser.add_argument('--json', metavar='FILE', help='write the summary as JSON to FILE')
    parser.add_argument('--list-parameters', action='store_true',
                        help="list the scene's plant parameters (not the plant node's own) and exit")
    parser.add_argument('--mode', choices=('closed-loop', 'open-loop'), default=None,
                        help="closed-loop (detector and controller) or open-loop (the scene's thrust profile); "
                             "default: the scene's control parameter")
    parser.add_argument('--regime-source', choices=('detector', 'truth'), default='detector',
                        help="where the controller's regime comes from: the detector, or the plant's truth")
    parser.add_argument('--constant-preload', type=float, metavar='N',
                        help='baseline: hold this preload target in every regime (closed loop)')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from tdrive_control.parameters import ParameterError
    from tdrive_sim.cli import UsageError
    from tdrive_sim.offline import run_scene, stderr_progress
    from tdrive_sim.scene import load_scene, scene_declarations

    if args.list_parameters:
        for name, decl in scene_declarations().items():
            print(f'{name:32} {decl.default!s:>14}  {decl.describe_range():32} {decl.doc}')
        return 0
    if not args.scene:
        raise UsageError('a scene is required (a file, or one of the shipped names)')
    try:
        scene = load_scene(args.scene, args.set, plant_node=False)
    except ParameterError as error:
        raise UsageError(str(error)) from None
    if args.constant_preload is not None and not (0.0 <= args.constant_preload <= 1e4):
        raise UsageError(f'--constant-preload: must be in [0, 10000] N, got {args.constant_preload!r}')
    summary, _record = run_scene(scene, None if args.quiet else stderr_progress(f'tdrive sim {scene.name}'),
                                 mode=args.mode, regime_source=args.regime_source,
                                 constant_preload=args.constant_preload)
    if not args.quiet:
        print(file=sys.stderr)
    print(format_summary(summary))
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(summary, stream, indent=2)
    return 0 if summary['status'] != 'error' else 1


def format_summary(summary: dict) -> str:
    lines = [f"scene {summary['scene']} ({summary.get('mode', '')}): {summary['status']} "
             f"after {summary['sim_time_s']:.2f} s of sim time "
             f"in {summary['wall_time_s']:.2f} s ({summary['sim_time_s'] / max(summary['wall_time_s'], 1e-9):.0f}x "
             f"real time); progress {summary['progress']:.0%}",
             f"slip events {summary['slip_events']}, jam events {summary['jam_events']}, thrust mean "
             f"{summary['thrust_mean_N']:.1f} N, max {summary['thrust_max_N']:.1f} N"]
    if 'regime_accuracy' in summary:
        lines.append(f"detector accuracy {summary['regime_accuracy']:.2%} against the plant's truth")
    if summary.get('failure'):
        lines.append(f"failure: {summary['failure']}")
    for k, tr in enumerate(summary['transitions'], 1):
        lines.append(f"transition {k}: from {tr['t_s']:.2f} s to {tr['end_s']:.2f} s, preload peak "
                     f"{tr['preload_peak_N']:.1f} N, speed {tr['speed_min_mm_s']:.2f} "
                     f"to {tr['speed_max_mm_s']:.2f} mm/s")
    lines.append('Table 1 (extreme per stage): ours / paper')
    for stage, row in summary['table1'].items():
        if row is None:
            lines.append(f'  stage {stage}: not reached')
            continue
        cells = ', '.join(f"{key.split('_')[0]} {cell['value']:.3f} / {cell['paper']:.3f} "
                          f"({cell['relative_error']:+.0%})"
                          for key, cell in row.items())
        lines.append(f'  stage {stage}: {cells}')
    return '\n'.join(lines)
