"""Helpers shared by every benchmark: the machine a run was made on, timing, and the report files.

A benchmark compares figures as ratios within one run (README.md, "Measured figures"): absolute times
depend on the machine and on what else runs on it, so every report records the machine and its load
next to them.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tdrive_sim.cli import UsageError

REPO_ROOT = Path(__file__).resolve().parents[2]


def source_fingerprint(roots: list[Path] | None = None) -> str:
    """A digest of the code that makes a bench's figures (the Python and scene files under `roots`, by
    default the two packages'): results kept for a resumed run are valid only for the code that made them."""
    import hashlib
    import importlib

    if roots is None:
        roots = [Path(importlib.import_module(name).__file__).parent for name in ('tdrive_control', 'tdrive_sim')]
    digest = hashlib.sha256()
    for root in roots:
        for path in sorted(p for p in root.rglob('*') if p.suffix in ('.py', '.yaml') and p.is_file()):
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def results_for_this_code(results: Path) -> Path:
    """`results`, resumable only by the code that wrote it: a table another code made (its fingerprint
    beside it differs) is moved aside to ``*.old`` and the run starts afresh. Returns `results`."""
    stamp = results.with_suffix('.source')
    fingerprint = source_fingerprint()
    if results.exists() and (not stamp.is_file() or stamp.read_text().strip() != fingerprint):
        results.replace(results.with_name(results.name + '.old'))
        print(f'{results}: made by other code, moved to {results.name}.old; running every case', file=sys.stderr)
    results.parent.mkdir(parents=True, exist_ok=True)
    stamp.write_text(fingerprint + '\n')
    return results


def default_out_dir() -> Path:
    """docs/bench at the repo root when running from a checkout (the editable install), else
    docs/bench under the working directory (an installed package has no repo around it)."""
    root = REPO_ROOT if (REPO_ROOT / 'package.xml').is_file() else Path.cwd()
    return root / 'docs' / 'bench'


def _cpu_model() -> str:
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as cpuinfo:
            for line in cpuinfo:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict:
    """What a figure ran on: CPU model and cores, OS, Python, numpy and scipy versions, load, date."""
    import numpy
    import scipy

    usable = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()
    info = {
        'cpu': _cpu_model(),
        'cores': os.cpu_count(),
        'cores_usable': usable,
        'platform': platform.platform(),
        'python': f'{platform.python_implementation()} {platform.python_version()}',
        'numpy': numpy.__version__,
        'scipy': scipy.__version__,
        'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
    }
    if hasattr(os, 'getloadavg'):
        # The machine may be shared: the load at the start says how much to trust absolute times.
        info['load_average_1min'] = round(os.getloadavg()[0], 2)
    return info


def output_options(args) -> list[str]:
    """The command line's `--out` and `--json`, as given (for the report's "Made by" line)."""
    return [f'--{name} {value}' for name, value in (('out', args.out), ('json', args.json)) if value is not None]


def add_report_arguments(parser, name: str, files: str | None = None) -> None:
    """The options every bench takes: `--out DIR`, `--json FILE` and `--from FILE` (report a kept summary).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The bench's parser.
    name : str
        The bench's name, the stem of its report files.
    files : str, optional
        What `--out` holds, for the help; default the markdown and the JSON.

    """
    files = files or f'{name}.md and {name}.json'
    parser.add_argument('--out', type=Path, default=None,
                        help=f'directory of {files} (default docs/bench at the repo root)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE', help='also write the summary dict to FILE')
    parser.add_argument('--from', dest='from_json', type=Path, default=None, metavar='FILE',
                        help=f'no runs: report the measured summary FILE (a {name}.json) again')


def check_out_dir(out: Path | None) -> None:
    """`--out` names a directory (made if missing), never a file."""
    if out is not None and out.exists() and not out.is_dir():
        raise UsageError(f'--out must be a directory; {out} is a file')


def read_measured(path: Path, out: Path | None) -> dict:
    """A bench's `--from FILE`: the measured summary it kept, and `--out` checked, for a report again.

    Parameters
    ----------
    path : Path
        The kept JSON summary.
    out : Path or None
        The report directory asked for.

    Returns
    -------
    dict
        The summary.

    Raises
    ------
    UsageError
        The file cannot be read as JSON, or `out` is a file.

    """
    try:
        summary = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError) as error:
        raise UsageError(f'--from: cannot read a measured summary from {path}: {error}') from None
    check_out_dir(out)
    return summary


@dataclasses.dataclass(frozen=True)
class Timing:
    """Per-call times (s) of `repeats` runs of `number` calls each."""

    min_s: float
    median_s: float
    number: int
    repeats: int

    def as_dict(self) -> dict:
        """The timing as a dict, for the report's JSON."""
        return dataclasses.asdict(self)


def _calls_lasting(function: Callable[[], object], min_time_s: float) -> int:
    """The smallest power of two of calls whose run lasts min_time_s (timeit's autorange)."""
    number = 1
    while True:
        started = time.perf_counter()
        for _ in range(number):
            function()
        if time.perf_counter() - started >= min_time_s:
            return number
        number *= 2


def time_calls(functions: dict[str, Callable[[], object]], *, repeats: int = 7,
               min_time_s: float = 0.05, number: int | None = None) -> dict[str, Timing]:
    """Time each function() with time.perf_counter, the repeats interleaved.

    One repeat of each in turn, so that load from elsewhere on a shared machine falls on all of them
    alike and their ratios hold.

    Parameters
    ----------
    functions : dict of str to callable
        The functions to time, by name; each is called without arguments.
    repeats : int
        Repeats of each, >= 1.
    min_time_s : float
        Without `number`: each repeat makes the smallest power of two of calls that lasts this long.
    number : int, optional
        Calls per repeat.

    Returns
    -------
    dict of str to Timing
        Per function: the minimum per call (the least disturbed figure) and the median (the typical one).

    Raises
    ------
    ValueError
        `repeats` < 1.

    """
    if repeats < 1:
        raise ValueError(f'repeats must be >= 1; got {repeats}')
    numbers = {name: number or _calls_lasting(function, min_time_s) for name, function in functions.items()}
    per_call: dict[str, list[float]] = {name: [] for name in functions}
    for _ in range(repeats):
        for name, function in functions.items():
            started = time.perf_counter()
            for _ in range(numbers[name]):
                function()
            per_call[name].append((time.perf_counter() - started) / numbers[name])
    return {name: Timing(min(times), statistics.median(times), numbers[name], repeats)
            for name, times in per_call.items()}


def time_call(function: Callable[[], object], *, repeats: int = 7, min_time_s: float = 0.05,
              number: int | None = None) -> Timing:
    """`time_calls` for one function."""
    return time_calls({'function': function}, repeats=repeats, min_time_s=min_time_s,
                      number=number)['function']


def progress(bench: str, message: str) -> None:
    """One line per phase on stderr, so a long run shows where it is (stdout stays the summary)."""
    print(f'tdrive bench {bench}: {message}', file=sys.stderr, flush=True)


def rounded(value, digits: int = 6):
    """Floats to `digits` significant digits and NaN or infinity to None, in nested dicts and lists
    too (the JSON is strict and compact; no timing is that precise)."""
    if isinstance(value, float):
        return float(f'{value:.{digits}g}') if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): rounded(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [rounded(v, digits) for v in value]
    return value


def write_report(name: str, markdown_text: str, data_dict: dict, out_dir: str | os.PathLike | None = None, *,
                 json_copy: Path | None = None, json_text: str | None = None) -> tuple[Path, Path]:
    """Write a benchmark's report, <out_dir>/<name>.md and <out_dir>/<name>.json.

    Parameters
    ----------
    name : str
        The benchmark's name, the files' stem.
    markdown_text : str
        The report.
    data_dict : dict
        The figures, written as strict JSON (no NaN or infinity) so that any reader can load them.
    out_dir : path-like, optional
        Default: `default_out_dir()`.
    json_copy : Path, optional
        A second file of the same JSON (the bench's `--json FILE`).
    json_text : str, optional
        The JSON as written, when the bench lays it out itself; default `data_dict` indented by 2.

    Returns
    -------
    tuple of Path
        The markdown file and the JSON file.

    """
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    out.mkdir(parents=True, exist_ok=True)
    markdown_path, json_path = out / f'{name}.md', out / f'{name}.json'
    markdown_path.write_text(markdown_text if markdown_text.endswith('\n') else markdown_text + '\n',
                             encoding='utf-8')
    text = (json_text if json_text is not None else json.dumps(data_dict, indent=2, allow_nan=False)) + '\n'
    for path in (json_path, json_copy) if json_copy is not None else (json_path,):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding='utf-8')
    return markdown_path, json_path
