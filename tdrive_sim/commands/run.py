"""`tdrive run SCENE [--duration S] [--bag DIR] [--composed] [--json FILE]`: the whole stack over real topics.

Starts the installed executables as separate processes (with ``--composed`` the detector and the
controller as one, `tdrive_control_stack`) on a reserved ROS domain with the scene's
parameter file (plus what the run adds: the bag path, sim time for the nodes that follow /clock, the
plant's wait for the graph and its exit at the end), waits until the plant has stepped the scene
through, stops every process in order (SIGINT, then SIGTERM, then SIGKILL) and writes the report from
the bag. Ctrl-C at any time stops the stack the same way and still reports what the bag holds.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('scene', help='scene file or shipped scene name (e.g. prototype)')
    parser.add_argument('--duration', type=float, metavar='S', help='sim time to run (default: the scene\'s)')
    parser.add_argument('--bag', metavar='DIR', help='bag directory to write (must not exist; default under out/runs)')
    parser.add_argument('--json', metavar='FILE', help='write the summary as JSON to FILE')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='override a scene parameter (as for tdrive sim)')
    parser.add_argument('--real-time-factor', type=float, metavar='F',
                        help="plant speed over wall-clock speed (default: the scene's, 1; 0 runs free)")
    parser.add_argument('--lockstep', action='store_true',
                        help='the plant steps only when the answer to its last sample has arrived (deterministic)')
    parser.add_argument('--composed', action='store_true',
                        help='the stage detector and the preload controller as two nodes of one process '
                             '(tdrive_control_stack), as the device would run them')
    parser.add_argument('--nice', type=int, default=None, metavar='N',
                        help='change every process\'s nice value by N (default -10: the loop above the rest of '
                             'the machine, where allowed; 0 leaves it)')
    parser.add_argument('--domain-id', type=int, help='ROS domain id (default: a free one, reserved)')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')


def run(args: argparse.Namespace) -> int:
    import sys

    from tdrive_control.parameters import ParameterError
    from tdrive_sim.cli import UsageError
    from tdrive_sim.orchestrate import (DOMAIN_IDS, LOOP_NICE, Stack, nice_of, reserved_domain_id, start_order,
                                        wait_for, write_stack_params)
    from tdrive_sim.scene import load_scene

    overrides = list(args.set)
    if args.duration is not None:
        overrides.append(f'duration={args.duration}')
    if args.real_time_factor is not None:
        overrides.append(f'real_time_factor={args.real_time_factor}')
    if args.lockstep:
        overrides.append('lockstep=true')
    try:
        scene = load_scene(args.scene, overrides)
    except ParameterError as error:
        raise UsageError(str(error)) from None
    nice = LOOP_NICE if args.nice is None else args.nice
    if not -20 <= nice <= 19:
        raise UsageError(f'--nice: must be in [-20, 19], got {nice}')
    if args.domain_id is not None and args.domain_id not in DOMAIN_IDS:
        raise UsageError(f'--domain-id: must be in [{DOMAIN_IDS.start}, {DOMAIN_IDS.stop - 1}], got {args.domain_id}')
    stamp = time.strftime('%Y%m%d-%H%M%S')
    bag = Path(args.bag) if args.bag else Path('out') / 'runs' / f'{scene.name}-{stamp}' / 'bag'
    if bag.exists():
        raise UsageError(f'--bag: {bag} exists already; give a new directory')
    run_dir = bag.parent
    run_dir.mkdir(parents=True, exist_ok=True)

    metrics = run_dir / 'plant_metrics.json'
    params_file = write_stack_params(scene, bag, metrics, run_dir / 'params.yaml')

    rtf = scene.plant_node.real_time_factor
    wall_limit = scene.run.duration / rtf * 3 + 60 if rtf else scene.run.duration * 50 + 60
    interrupted = False
    started = time.monotonic()
    niceness = {}
    with reserved_domain_id(args.domain_id) as domain, \
            Stack(domain, run_dir / 'logs', nice, scene.plant_node.lockstep) as stack:
        try:
            for name in start_order(scene, args.composed):
                niceness[name] = nice_of(stack.start(name, ['--params-file', str(params_file)]).process.pid)
            plant_child = stack.children['plant']
            if not args.quiet:
                print(f'tdrive run {scene.name}: domain {domain}, logs in {run_dir / "logs"}', file=sys.stderr)
            wait_for(lambda: plant_child.returncode is not None or stack.failed(), wall_limit, poll=0.1)
        except KeyboardInterrupt:
            interrupted = True
        codes = stack.stop_all()
        failed = [c for c in stack.children.values() if codes.get(c.name) not in (0, None)
                  and c.stop_signals[-1:] != ['SIGKILL']]
    wall = time.monotonic() - started
    report = _report(bag, run_dir, scene, wall)
    report['process_exit_codes'] = codes
    report['process_nice'] = niceness
    if metrics.exists():
        import json
        loop = json.loads(metrics.read_text())
        report['loop'] = loop
        report['rate_hz'] = loop['sample_rate_hz']
        report['latency_ms'] = {'p50': loop['latency_ms']['p50'], 'p99': loop['latency_ms']['p99'],
                                'basis': 'plant: sample published to its thrust command received (steady clock)'}
        report['unanswered_samples'] = loop['samples_published'] - loop['samples_answered']
    report['interrupted'] = interrupted
    for child in failed:
        print(f'tdrive run: {child.name} exited with {codes[child.name]}; its log ends:\n{child.log_tail()}',
              file=sys.stderr)
    if args.json:
        import json
        Path(args.json).write_text(json.dumps(report, indent=2))
    print(f"scene {scene.name}: {report.get('status', 'error')} in {wall:.1f} s of wall time; bag {bag}")
    return 130 if interrupted else (1 if report.get('status') in (None, 'error') else 0)


def _report(bag: Path, run_dir: Path, scene, wall: float) -> dict:
    """The bag's report (tdrive report's), or the reason there is none."""
    from tdrive_sim.report import report_bag

    try:
        summary = report_bag(bag, run_dir / 'report', scene=scene)
    except (OSError, ValueError) as error:
        return {'scene': scene.name, 'status': 'error', 'failure': f'no readable bag: {error}', 'wall_time_s': wall}
    summary['wall_time_s'] = wall
    return summary
