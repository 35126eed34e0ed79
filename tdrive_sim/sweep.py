"""Sweeps: many cases of the offline closed loop, on this machine's cores or on a dask cluster.

A sweep file (YAML; `config/sweeps/example.yaml`) names a base `scene`, `fixed` overrides of every
case, a `grid` (every combination of the listed values), seeded `random` draws within `ranges`
(uniform; each draw with every grid point) and `replicates` (sensor seeds: the scene's
`sensors.seed`, then +1, +2, ...). `load_sweep` validates it against the scene's parameters;
`sweep_cases` expands it into flat case dicts (`key`, `scene`, `replicate` and the overrides), the
key a hash of the scene and the overrides.

`run_cases` calls an importable top-level function on each case: in this process (`workers=1`), on
a dask LocalCluster (one process per worker, one thread each) or on a running scheduler. Each row
goes into the results table, one Parquet file rewritten atomically as rows arrive (a killed client
leaves the table as of its last write; Ctrl-C writes every finished row). Cases whose key has a row
that is not status `error` are skipped, so a rerun resumes. A case that raises, or whose worker died
more often than dask allows (KilledWorker), is a row with status `error` and the message.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib
import itertools
import json
import os
import signal
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from tdrive_control.parameters import ParameterError

CASE_FIELDS = ('key', 'scene', 'replicate')
"""Fields of a case dict that are not scene overrides."""
FIGURES = ('status', 'message', 'slip_events', 'jam_events', 'thrust_mean_N', 'thrust_max_N', 'regime_accuracy',
           'progress', 'sim_time_s', 'wall_time_s')
"""What `run_case` adds to a case: the summary's key figures (message: the plant's failure, if any)."""
ROW_FIELDS = ('worker',)
"""What `run_cases` adds to every row: the host and process id that ran it."""
SWEEP_FIELDS = ('scene', 'fixed', 'grid', 'random', 'replicates')
RANDOM_FIELDS = ('draws', 'seed', 'ranges')
SEED = 'sensors.seed'
INTERRUPT_POLL_S = 0.1
"""Wall seconds between looks for a Ctrl-C while no case has finished."""
WORKER_ENVIRONMENT = {'OMP_NUM_THREADS': '1', 'OPENBLAS_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'}
"""Set in every worker process before it starts, so that numpy does not run threads a core each."""


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file."""

    name: str
    scene: str
    fixed: dict[str, Any]
    grid: dict[str, list]
    ranges: dict[str, tuple[float, float]]
    draws: int
    seed: int
    replicates: int
    seed_base: int
    integer: frozenset[str] = frozenset()
    """Parameters in `ranges` drawn as integers (their declarations are integers)."""


# ---- the sweep file -------------------------------------------------------------------------------

def load_sweep(name_or_path: str) -> SweepSpec:
    """Read and validate a sweep file.

    Parameters
    ----------
    name_or_path : str
        A sweep file, or the name of a shipped one.

    Returns
    -------
    SweepSpec
        The sweep, every parameter name and value checked against the scene's declarations.

    """
    import yaml

    from tdrive_sim.scene import resolve_config

    path = resolve_config('sweeps', name_or_path)
    try:
        document = yaml.safe_load(path.read_text(encoding='utf-8'))
    except yaml.YAMLError as error:
        raise ParameterError(f'sweep {path}: not valid YAML ({str(error).splitlines()[0]})') from None
    return parse_sweep(document, name=path.stem, base_dir=path.parent)


def parse_sweep(document: Any, *, name: str = 'sweep', base_dir: Path | None = None) -> SweepSpec:
    """Validate a parsed sweep file (see the module docstring for its fields).

    Parameters
    ----------
    document : Any
        The file's YAML content.
    name : str
        The sweep's name (the file's stem), for the results' default path.
    base_dir : Path, optional
        Where a relative scene path is looked up first (the sweep file's directory).

    Returns
    -------
    SweepSpec
        The validated sweep.

    """
    if not isinstance(document, dict):
        raise ParameterError(f'sweep: expected a map with the fields {", ".join(SWEEP_FIELDS)}')
    for field in document:
        if field not in SWEEP_FIELDS:
            raise ParameterError(f'sweep: unknown field {field!r} (fields: {", ".join(SWEEP_FIELDS)})')
    scene = _scene_name(document.get('scene'), base_dir)
    fixed = _mapping(document.get('fixed', {}), 'fixed')
    grid = {name_: _grid_values(name_, values) for name_, values in _mapping(document.get('grid', {}), 'grid').items()}
    draws, seed, ranges = _random_part(document.get('random'))
    replicates = document.get('replicates', 1)
    if isinstance(replicates, bool) or not isinstance(replicates, int) or not 1 <= replicates <= 10000:
        raise ParameterError(f'replicates: must be an integer in [1, 10000], got {replicates!r}')
    _check_disjoint(fixed, grid, ranges, replicates)
    seed_base = _check_against_scene(scene, fixed, grid, ranges)
    integer = frozenset(name_ for name_ in ranges if _is_integer(name_))
    return SweepSpec(name, scene, fixed, grid, ranges, draws, seed, replicates, seed_base, integer)


def _check_against_scene(scene: str, fixed: dict, grid: dict, ranges: dict) -> int:
    """Load the scene with the fixed overrides and each grid value and range end in turn; its sensor seed."""
    base = _checked_scene(scene, 'fixed', fixed, {})
    for field, part in (('grid', grid), ('random.ranges', ranges)):
        for name, values in part.items():
            for value in values:
                _checked_scene(scene, field, fixed, {name: value})
    return base.sensors.seed


def _scene_name(scene: Any, base_dir: Path | None) -> str:
    if not isinstance(scene, str) or not scene:
        raise ParameterError('scene: required, a shipped scene name (e.g. prototype) or a scene file')
    if base_dir is not None and (base_dir / scene).is_file():
        return str((base_dir / scene).resolve())
    return scene


def _mapping(value: Any, field: str) -> dict[str, Any]:
    if not isinstance(value, dict) or not all(isinstance(key, str) for key in value):
        raise ParameterError(f'{field}: must be a map of parameter names to values')
    return dict(value)


def _scalar(value: Any) -> bool:
    return isinstance(value, (bool, int, float, str))


def _grid_values(name: str, values: Any) -> list:
    if not isinstance(values, list) or not values or not all(_scalar(v) for v in values):
        raise ParameterError(f'grid.{name}: must be a non-empty list of values (numbers, strings or booleans)')
    if len({json.dumps(v) for v in values}) != len(values):
        raise ParameterError(f'grid.{name}: lists a value twice')
    return values


def _random_part(random: Any) -> tuple[int, int, dict[str, tuple[float, float]]]:
    if random is None:
        return 0, 0, {}
    random = _mapping(random, 'random')
    for field in random:
        if field not in RANDOM_FIELDS:
            raise ParameterError(f'random: unknown field {field!r} (fields: {", ".join(RANDOM_FIELDS)})')
    draws, seed = random.get('draws'), random.get('seed')
    if isinstance(draws, bool) or not isinstance(draws, int) or not 1 <= draws <= 1_000_000:
        raise ParameterError(f'random.draws: must be an integer in [1, 1000000], got {draws!r}')
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ParameterError(f'random.seed: required, an integer in [0, 2^63), got {seed!r}')
    ranges = {}
    for name, bounds in _mapping(random.get('ranges'), 'random.ranges').items():
        numbers = isinstance(bounds, list) and len(bounds) == 2 and all(
            isinstance(b, (int, float)) and not isinstance(b, bool) for b in bounds)
        if not numbers or not bounds[0] < bounds[1]:
            raise ParameterError(f'random.ranges.{name}: must be [LOW, HIGH], two numbers with LOW < HIGH, '
                                 f'got {bounds!r}')
        ranges[name] = (bounds[0], bounds[1])
    if not ranges:
        raise ParameterError('random.ranges: must name at least one parameter')
    return draws, seed, ranges


def _check_disjoint(fixed: dict, grid: dict, ranges: dict, replicates: int) -> None:
    for name in set(fixed) | set(grid) | set(ranges):
        fields = [field for field, part in (('fixed', fixed), ('grid', grid), ('random.ranges', ranges))
                  if name in part]
        if len(fields) > 1:
            raise ParameterError(f'{name}: set in {" and ".join(fields)}; a parameter goes in one of them')
        if name in CASE_FIELDS + FIGURES + ROW_FIELDS:
            raise ParameterError(f'{name}: not a scene parameter (a column of the results)')
    varied = [field for field, part in (('grid', grid), ('random.ranges', ranges)) if SEED in part]
    if replicates > 1 and (varied or SEED in fixed):
        raise ParameterError(f'replicates: vary {SEED} themselves; with replicates > 1 leave it out of '
                             f'{(varied or ["fixed"])[0]}')


def _overrides(values: dict[str, Any]) -> list[str]:
    """'name=value' strings as `load_scene` reads them (the values as YAML)."""
    return [f'{name}={json.dumps(value)}' for name, value in values.items()]


def _checked_scene(scene: str, field: str, fixed: dict, extra: dict):
    from tdrive_sim.scene import load_scene

    try:
        return load_scene(scene, _overrides({**fixed, **extra}), plant_node=False)  # cases run offline
    except ParameterError as error:
        raise ParameterError(f'{field}: {error}') from None


def _is_integer(name: str) -> bool:
    from tdrive_control.controller import ControllerParams
    from tdrive_control.detector import DetectorParams
    from tdrive_control.parameters import declarations
    from tdrive_sim.scene import plant_declarations

    node, _, short = name.partition('.')
    nodes = {'stage_detector': DetectorParams, 'preload_controller': ControllerParams}
    decl = plant_declarations().get(name) or (declarations(nodes[node]).get(short) if node in nodes else None)
    return decl is not None and decl.kind is int


# ---- cases ----------------------------------------------------------------------------------------

def case_key(scene: str, overrides: dict[str, Any]) -> str:
    """A stable key for a case.

    Parameters
    ----------
    scene : str
        The case's scene.
    overrides : dict of str to Any
        Its overrides (JSON-serializable); their order does not matter.

    Returns
    -------
    str
        16 hex digits of the SHA-256 of both.

    """
    text = json.dumps({'scene': scene, 'overrides': overrides}, sort_keys=True)
    return hashlib.sha256(text.encode('utf-8')).hexdigest()[:16]


def _draws(spec: SweepSpec) -> list[dict[str, Any]]:
    import numpy as np

    if not spec.draws:
        return [{}]
    rng = np.random.default_rng(spec.seed)
    out = []
    for _ in range(spec.draws):
        draw = {}
        for name, (low, high) in spec.ranges.items():
            if name in spec.integer:
                draw[name] = int(rng.integers(int(low), int(high), endpoint=True))
            else:
                # six significant digits: readable columns, and the same values on every machine
                draw[name] = min(max(float(f'{rng.uniform(low, high):.6g}'), low), high)
        out.append(draw)
    return out


def sweep_cases(spec: SweepSpec) -> list[dict[str, Any]]:
    """The sweep's cases: every grid point with every random draw, each replicated.

    Parameters
    ----------
    spec : SweepSpec
        A validated sweep (`load_sweep`, `parse_sweep`).

    Returns
    -------
    list of dict
        Flat case dicts: `key`, `scene`, `replicate`, then the overrides (fixed, grid, draws, and
        `sensors.seed` = the scene's seed + replicate); the same keys on every expansion.

    """
    names = list(spec.grid)
    cases = []
    for point in itertools.product(*(spec.grid[name] for name in names)):
        for draw in _draws(spec):
            for replicate in range(spec.replicates):
                overrides = {**spec.fixed, **dict(zip(names, point)), **draw}
                overrides.setdefault(SEED, spec.seed_base + replicate)
                cases.append({'key': case_key(spec.scene, overrides), 'scene': spec.scene,
                              'replicate': replicate, **overrides})
    return cases


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    """The default case function: the case's scene through the offline closed loop.

    Parameters
    ----------
    case : dict
        A case of `sweep_cases`.

    Returns
    -------
    dict
        The case, then the summary's key figures (`FIGURES`).

    """
    from tdrive_sim.offline import run_scene
    from tdrive_sim.scene import load_scene

    scene = load_scene(case['scene'], _overrides({k: v for k, v in case.items() if k not in CASE_FIELDS}),
                       plant_node=False)
    summary, _record = run_scene(scene)
    figures = {name: summary.get(name) for name in FIGURES}
    figures['message'] = summary.get('failure')
    return {**case, **figures}


# ---- the results table ----------------------------------------------------------------------------

def read_results(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of a results table.

    Parameters
    ----------
    path : path-like
        The Parquet file `run_cases` writes.

    Returns
    -------
    list of dict
        One dict per row, by column name.

    """
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


class ResultsTable:
    """The rows by key, written to one Parquet file (tmp file, then an atomic rename).

    A write costs time that grows with the table, so writes come at most every ten times the last
    write's duration: about every row while the table is small, and never more than a tenth of the
    client's time.
    """

    def __init__(self, path: Path | None):
        self.path = path
        self.rows: dict[str, dict[str, Any]] = {}
        if path is not None and path.exists():
            self.rows = {row['key']: row for row in read_results(path)}
        self._pending = False
        self._last_write_end = 0.0
        self._write_s = 0.0

    def done(self) -> set[str]:
        """Keys whose rows need no rerun (every status but `error`)."""
        return {key for key, row in self.rows.items() if row.get('status') != 'error'}

    def add(self, row: dict[str, Any]) -> None:
        """Keep a row (replacing one of its key), and write the table if a write is due."""
        self.rows[row['key']] = row
        self._pending = True
        if time.monotonic() - self._last_write_end >= 10 * self._write_s:
            self.write()

    def write(self) -> None:
        """Write the table now, if a row came since the last write."""
        if self.path is None or not self._pending:
            return
        import pyarrow.parquet as pq

        started = time.monotonic()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        temporary = self.path.with_name(f'.{self.path.name}.{os.getpid()}.tmp')
        pq.write_table(_arrow_table(list(self.rows.values())), temporary)
        os.replace(temporary, self.path)
        first = self._last_write_end == 0.0
        self._pending = False
        self._last_write_end = time.monotonic()
        # the first write pays pyarrow's start-up (0.3 s), not the table's cost
        self._write_s = 0.0 if first else self._last_write_end - started


def _arrow_table(rows: list[dict[str, Any]]):
    """Rows with possibly different columns (an error row has no figures) as one table."""
    import pyarrow as pa

    columns = list(dict.fromkeys(name for row in rows for name in row))
    arrays = {}
    for name in columns:
        values = [row.get(name) for row in rows]
        try:
            arrays[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds in one column: keep them as text
            arrays[name] = pa.array([None if v is None else str(v) for v in values], pa.string())
    return pa.table(arrays)


# ---- running cases --------------------------------------------------------------------------------

@dataclasses.dataclass
class Progress:
    """Where a run of cases is: `done` counts this run's rows, `failed` those with status error."""

    total: int
    skipped: int
    done: int = 0
    failed: int = 0
    started: float = dataclasses.field(default_factory=time.monotonic)

    @property
    def elapsed_s(self) -> float:
        """Wall time since the run started (s)."""
        return time.monotonic() - self.started

    @property
    def remaining(self) -> int:
        """Cases still to run."""
        return self.total - self.skipped - self.done

    @property
    def rate_per_min(self) -> float:
        """Cases finished per minute of this run."""
        return 60.0 * self.done / max(self.elapsed_s, 1e-9)

    @property
    def eta_s(self) -> float | None:
        """Wall time left at the rate so far (s); None before the first case finishes."""
        return self.remaining * 60.0 / self.rate_per_min if self.done else None

    def line(self) -> str:
        """The progress as one line of text."""
        left = '?' if self.eta_s is None else f'{self.eta_s:.0f} s'
        return (f'{self.skipped + self.done}/{self.total} done ({self.skipped} before), {self.failed} failed, '
                f'{self.rate_per_min:.1f} cases/min, {left} left')


def _check_importable(function: Callable) -> None:
    """Tasks are pickled by reference: a worker must import the function by its module and name."""
    module, name = getattr(function, '__module__', None), getattr(function, '__qualname__', '')
    found = None
    if module and module != '__main__' and '<' not in name:
        found = getattr(importlib.import_module(module), name, None)
    if found is not function:
        raise ValueError(f'function: must be a top-level function of an importable module, got {function!r}')


def _error_row(case: dict[str, Any], error: BaseException) -> dict[str, Any]:
    message = f'{type(error).__name__}: {error}'.splitlines()[0]
    return {**case, 'status': 'error', 'message': message}


def call_case(function: Callable[[dict], dict], case: dict[str, Any]) -> dict[str, Any]:
    """One case, as a worker runs it.

    Parameters
    ----------
    function : callable
        case -> row (a dict).
    case : dict of str to Any
        The case, with its ``key``.

    Returns
    -------
    dict of str to Any
        The function's row, or an error row (status ``error`` and a one-line message) if it raised or
        returned something else; with the case's ``key`` and the ``worker`` (host:pid).

    """
    try:
        row = function(case)
        if not isinstance(row, dict):
            raise TypeError(f'the case function returned {type(row).__name__}, not a dict')
    except Exception as error:  # a failing case is a result of the sweep, not the end of it
        row = _error_row(case, error)
    return {**row, 'key': case['key'], 'worker': f'{socket.gethostname()}:{os.getpid()}'}


def run_cases(function: Callable[[dict], dict], cases: Iterable[dict[str, Any]], *,
              results: str | os.PathLike | None = None, workers: int | None = None, scheduler: str | None = None,
              progress: Callable[[Progress], None] | None = None) -> list[dict[str, Any]]:
    """Run function(case) for each case not yet in the results table; keep every row.

    Parameters
    ----------
    function : callable
        A top-level function of an importable module: case dict -> flat row dict.
    cases : iterable of dict
        Flat case dicts, each with a unique string `key`.
    results : path, optional
        The results table (Parquet); its rows are kept and their cases skipped, unless status error.
    workers : int, optional
        Worker processes of a LocalCluster; 1 runs the cases in this process, without dask. Default:
        one per usable core.
    scheduler : str, optional
        Address of a running dask scheduler (tcp://HOST:PORT), instead of a LocalCluster.
    progress : callable, optional
        Called with a `Progress` at the start and after each row.

    Returns
    -------
    list of dict
        The row of each case, in the order of `cases` (rows from before included).

    """
    cases = list(cases)
    _check_importable(function)
    keys = [case.get('key') for case in cases]
    if not all(isinstance(key, str) for key in keys) or len(set(keys)) != len(keys):
        raise ValueError('cases: every case needs a unique string key')
    if scheduler is not None and workers is not None:
        raise ValueError('workers: not with scheduler (the cluster has its own workers)')
    workers = workers if workers is not None else len(os.sched_getaffinity(0))
    if scheduler is None and not 1 <= workers <= 1024:
        raise ValueError(f'workers: must be in [1, 1024], got {workers}')
    table = ResultsTable(Path(results) if results is not None else None)
    done = table.done()
    todo = [case for case in cases if case['key'] not in done]
    state = Progress(total=len(cases), skipped=len(cases) - len(todo))

    def finished(row: dict[str, Any]) -> None:
        table.add(row)
        state.done += 1
        state.failed += row.get('status') == 'error'
        if progress is not None:
            progress(state)

    if progress is not None:
        progress(state)
    try:
        if scheduler is None and workers == 1:
            for case in todo:
                finished(call_case(function, case))
        elif todo:
            _run_on_dask(function, todo, finished, workers=workers, scheduler=scheduler)
    finally:
        table.write()  # also on Ctrl-C: every finished row
    return [table.rows[key] for key in keys if key in table.rows]


def _run_on_dask(function: Callable, todo: list[dict], finished: Callable[[dict], None], *,
                 workers: int, scheduler: str | None) -> None:
    from distributed import Client

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout='10s')
        except (OSError, TimeoutError, ValueError) as error:
            raise ParameterError(f'scheduler: cannot connect to {scheduler} ({str(error).splitlines()[0]})') from None
        try:
            _gather(client, function, todo, finished)
        finally:
            client.close()
        return
    cluster = local_cluster(workers)
    client = Client(cluster)
    try:
        _gather(client, function, todo, finished)
    finally:
        cluster.close()  # first: its workers stop before its scheduler does
        client.close()


def _gather(client, function: Callable, todo: list[dict], finished: Callable[[dict], None]) -> None:
    """Submit every case, and pass on each row as its case finishes; Ctrl-C (SIGINT) stops it
    between rows, with KeyboardInterrupt (`_sigint_flag`)."""
    from distributed import as_completed

    futures = {client.submit(call_case, function, case, key=f'case-{case["key"]}-{uuid.uuid4().hex[:8]}',
                             pure=False): case for case in todo}
    pending = as_completed(futures)
    with _sigint_flag() as interrupted:
        while not pending.is_empty():
            if interrupted.is_set():
                raise KeyboardInterrupt
            if not pending.has_ready():
                interrupted.wait(INTERRUPT_POLL_S)
                continue
            for future in pending.next_batch(block=False):
                try:
                    row = future.result()
                except Exception as error:  # KilledWorker, or a task the cluster lost: the case's error row
                    row = _error_row(futures[future], error)
                finished(row)
                future.release()


@contextlib.contextmanager
def _sigint_flag():
    """An Event that SIGINT sets, for the block; a second SIGINT raises KeyboardInterrupt at once.

    Why not Python's own KeyboardInterrupt: it is raised in whatever bytecode runs when the signal
    comes, and when that is a finalizer (a dask Future's __del__, run by the garbage collector) it
    is printed as "Exception ignored" and lost; a sweep then ran to its end and exited 0 after a
    Ctrl-C. Off the main thread (no signal handlers there) the Event is never set."""
    interrupted = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield interrupted
        return

    def on_sigint(signum, frame):  # noqa: ARG001
        if interrupted.is_set():
            raise KeyboardInterrupt
        interrupted.set()

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield interrupted
    finally:
        signal.signal(signal.SIGINT, previous)


def local_cluster(workers: int):
    """A dask LocalCluster for sweeps (close it, or use it as a context manager).

    Parameters
    ----------
    workers : int
        Worker processes, of one thread each (`WORKER_ENVIRONMENT` set); each
        holds one case at a time, so that a worker's death touches no queued case; they ignore
        SIGINT, which this process acts on.

    Returns
    -------
    distributed.LocalCluster
        The running cluster; its `scheduler_address` serves `run_cases(..., scheduler=...)`.

    """
    import dask
    from distributed import LocalCluster

    environment = {**dask.config.get('distributed.nanny.pre-spawn-environ', {}), **WORKER_ENVIRONMENT}
    settings = {'distributed.nanny.pre-spawn-environ': environment, 'distributed.scheduler.worker-saturation': 1.0}
    with dask.config.set(settings), _sigint_ignored():
        # the scheduler's HTTP server (health, metrics; no dashboard without bokeh) on a free port, not 8787
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=':0')


@contextlib.contextmanager
def _sigint_ignored():
    """Start processes that ignore SIGINT (a disposition they keep across exec): Ctrl-C in a terminal
    reaches the whole process group, and only this process is to act on it (write the rows, stop the
    workers). A Ctrl-C in the second or two the cluster takes to start is lost; blocking SIGINT
    instead would keep it pending for this process, but the workers would not inherit the block
    (multiprocessing's spawn resets the signal mask: measured in /proc, SigBlk 0)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def stderr_progress(label: str) -> Callable[[Progress], None]:
    """A progress callback that rewrites one line on stderr.

    Parameters
    ----------
    label : str
        Put before the progress.

    Returns
    -------
    callable
        Progress -> None, for `run_cases`.

    """
    def show(state: Progress) -> None:
        print(f'\r{label}: {state.line()}   ', end='', file=sys.stderr, flush=True)
    return show
