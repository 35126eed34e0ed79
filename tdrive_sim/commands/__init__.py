"""The `tdrive` sub-commands, one module each (registered in `tdrive_sim.cli.COMMANDS`).

Each module provides `add_arguments(parser)` and `run(args) -> int`, and imports its heavy
dependencies (rclpy, matplotlib, the plant, dask) inside `run`.
"""
