"""The benchmarks: each writes its report under docs/bench/ (or --out); `tdrive bench NAME` runs one
(`tdrive_sim.commands.bench`). NAME.py measures, to JSON (the loop's in-process profile in
`loop_profile`, the detector's learned peer in `learned`), and NAME_report.py turns the JSON into the
markdown and figures, its targets kept as data; ``--from FILE`` runs the report alone on a kept summary.
Shared helpers: `common` (the machine, timing, writing the files), `report_common` (figures to text)."""
from __future__ import annotations

# name -> (module, one-line help); each module provides add_arguments(parser) and run(args).
BENCHES = {
    'solver': ('tdrive_sim.bench.solver', 'radial-preload solver: closed form against brentq and fixed point'),
    'detector': ('tdrive_sim.bench.detector', 'stage detector against a learned peer and the threshold classifier'),
    'control': ('tdrive_sim.bench.control', 'model controller against constant-preload baselines; robustness sweep'),
    'integrators': ('tdrive_sim.bench.integrators', "plant integrators: error against run time, ROS2 and solve_ivp's"),
    'loop': ('tdrive_sim.bench.loop', 'the ROS loop as processes: rate held, latency, drops, CPU per node; lockstep'),
    'soak': ('tdrive_sim.bench.soak', 'the stack at 1 kHz with the recorder for minutes: no drops, no memory growth'),
    'sweep': ('tdrive_sim.bench.sweep', 'sweep engine: cases per minute, serial against a 2-worker LocalCluster'),
    'exit': ('tdrive_sim.bench.exit', "stage detector's step exit law: fitted on the training crossings, its errors"),
    'sensitivity': ('tdrive_sim.bench.sensitivity', 'Table 1 cells against the controller settings and the step share'),
}
ON_DEMAND = ('soak',)
"""Benchmarks `tdrive bench all` leaves out: run them by name when wanted (the soak takes minutes)."""
