"""The `tdrive` command-line tool: offline work on the model, the plant and the stack.

Every sub-command lives in its own module of `tdrive_sim.commands`, which provides
`add_arguments(parser)` and `run(args) -> int`. A command module imports its heavy dependencies
(rclpy, matplotlib, the plant, dask) inside `run`, so `tdrive --help` stays fast and one command
does not make the others pay for them.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS = {
    'demo': ('tdrive_sim.commands.demo', 'fit the contact law to Table 1 and show what the model computes'),
    'sim': ('tdrive_sim.commands.sim', 'run a scene in one process, without ROS'),
    'run': ('tdrive_sim.commands.run',
            'run a scene through the whole stack over ROS 2 topics, with a bag and a report'),
    'bench': ('tdrive_sim.commands.bench', 'run a benchmark and write its report'),
    'report': ('tdrive_sim.commands.report', 'tables, plots and a summary from a rosbag2 bag'),
    'sweep': ('tdrive_sim.commands.sweep', 'many cases of the offline loop on local cores or a dask cluster; '
                                           '`sweep report` plots them'),
}


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    from tdrive_control import __version__

    parser = argparse.ArgumentParser(prog='tdrive', description=__doc__.splitlines()[0])
    parser.add_argument('--version', action='version', version=f'tdrive {__version__}')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    for name, (module_name, help_text) in COMMANDS.items():
        command = sub.add_parser(name, help=help_text, description=help_text)
        command.set_defaults(_module=module_name)
        importlib.import_module(module_name).add_arguments(command)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except UsageError as error:
        print(f'tdrive {args.command}: error: {error}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'tdrive {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    # Run as `python -m tdrive_sim.cli`, this file is `__main__`; the command modules import
    # `tdrive_sim.cli` (for UsageError), so call main through that module, not this copy.
    from tdrive_sim import cli
    sys.exit(cli.main())
