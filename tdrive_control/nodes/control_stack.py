"""`tdrive_control_stack`: the stage detector and the preload controller as two nodes of one process.

Run it the standard way::

    ros2 run tdrive tdrive_control_stack --ros-args -p use_sim_time:=true [--params-file FILE]

The two nodes are the ones `stage_detector` and `preload_controller` start, under the same names
(so a params file's sections apply as they do to the separate processes), spun by one executor on
one thread, as the device's own computer would run its control. Their messages still go through
the middleware: rclpy has no intra-process transport. Why and what it costs: docs/design.md.
"""
from __future__ import annotations

import argparse
import sys

from tdrive_control.nodes.control_node import run_node
from tdrive_control.nodes.preload_controller import PreloadControllerNode
from tdrive_control.nodes.stage_detector import StageDetectorNode

EXECUTABLE = 'tdrive_control_stack'


def make_nodes() -> tuple[PreloadControllerNode, StageDetectorNode]:
    """Both control nodes, for one executor; the controller first: its answer is the loop's critical
    path, and it answers a sample with the regime of the one before (docs/loop.md), not its own."""
    return PreloadControllerNode(), StageDetectorNode()


def build_arg_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=EXECUTABLE,
        usage=f'{EXECUTABLE} [-h] [--ros-args [--params-file FILE] [-p NAME:=VALUE ...]]',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The tdrive control stack in one process: the stage_detector and preload_controller\n'
                    'nodes on one executor (tdrive/sensors in; tdrive/regime and tdrive/thrust_cmd out).',
        epilog='Examples:\n'
               f'  ros2 run tdrive {EXECUTABLE} --ros-args -p use_sim_time:=true\n'
               f'  ros2 run tdrive {EXECUTABLE} --ros-args --params-file SCENE.yaml -p use_sim_time:=true\n'
               'A params file section per node name (stage_detector:, preload_controller:) applies to that node.\n'
               'Bad parameters: a one-line reason on stderr and exit status 2.')


def main(args: list[str] | None = None) -> int:
    return run_node(make_nodes, build_arg_parser(), args)


if __name__ == '__main__':
    sys.exit(main())
