"""Shared fixtures of the tdrive tests.

`colcon_workspace` builds the package with colcon, as a ROS 2 workspace would, once per test session
and only for the tests that ask for it; `ColconWorkspace.run` runs a command in a shell that sourced
the workspace, which is what `ros2 run tdrive NAME` relies on. `ros_domain_id` gives a test its own
ROS domain, and `ros_graphs` makes its ROS graphs there (`ros_graph.RosGraph`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

# DDS discovery stays on this machine (loopback only) in every test and every process it starts.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'tdrive'
# The colcon of the virtual environment that runs the tests (the same Python builds the package).
COLCON = Path(sys.executable).parent / 'colcon'
BUILD_TIMEOUT_S = 300

# What a sourced ROS workspace sets or chains from. Cleared before building and before sourcing, so
# a test proves that the workspace sets them itself (and colcon chains no other prefix into it).
WORKSPACE_ENV_VARS = (
    'AMENT_PREFIX_PATH',
    'AMENT_CURRENT_PREFIX',
    'COLCON_PREFIX_PATH',
    'COLCON_CURRENT_PREFIX',
    'CMAKE_PREFIX_PATH',
    'ROS_PACKAGE_PATH',
    'PYTHONPATH',
    'BASH_ENV',
    'ENV',
)


def clean_env() -> dict[str, str]:
    """The test process's environment without any workspace variables."""
    return {key: value for key, value in os.environ.items() if key not in WORKSPACE_ENV_VARS}


def repo_files(repo: Path = REPO_ROOT) -> list[str]:
    """Tracked and untracked-but-not-ignored files (what a fresh clone plus local work holds)."""
    out = subprocess.run(
        ['git', 'ls-files', '-z', '--cached', '--others', '--exclude-standard'],
        cwd=repo, capture_output=True, check=True, timeout=60,
    ).stdout
    return sorted({name for name in out.decode().split('\0') if name})


def copy_sources(destination: Path, repo: Path = REPO_ROOT) -> list[str]:
    """Copy the repo's files (never .venv, build/, install/) to `destination`; return what was copied."""
    copied = []
    for name in repo_files(repo):
        source = repo / name
        # --cached also lists files deleted in the working tree but not yet in the index.
        if not (source.is_file() or source.is_symlink()):
            continue
        target = destination / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target, follow_symlinks=False)
        copied.append(name)
    return copied


@dataclasses.dataclass(frozen=True)
class ColconWorkspace:
    root: Path           # the workspace: src/, build/, install/, log/
    source: Path         # src/tdrive, the snapshot of the repo that was built
    install: Path        # the install base (setup.bash lives here)
    prefix: Path         # the package's install prefix (isolated layout: install/tdrive)
    log: Path            # colcon's log base
    run_dir: Path        # an empty directory to run commands from (neither the repo nor src/)
    symlink_install: bool
    build_seconds: float
    build_output: str

    def run(self, argv: list[str | os.PathLike], timeout: float = 60, sourced: bool = True,
            **kwargs) -> subprocess.CompletedProcess:
        """Run argv in bash after `. install/setup.bash`, from `run_dir`, with no workspace variables
        inherited: everything ROS-related in its environment comes from the workspace.
        sourced=False runs it the same way without sourcing (a control)."""
        command = shlex.join(str(arg) for arg in argv)
        setup = shlex.quote(str(self.install / 'setup.bash'))
        script = f'. {setup} && exec {command}' if sourced else f'exec {command}'
        return subprocess.run(
            ['bash', '--noprofile', '--norc', '-c', script], cwd=self.run_dir, env=clean_env(),
            capture_output=True, text=True, timeout=timeout, **kwargs)


def build_workspace(root: Path, *, symlink_install: bool = False) -> ColconWorkspace:
    """Copy the repo into root/src/tdrive and `colcon build` it; pytest.fail with colcon's output."""
    if not COLCON.is_file():
        pytest.fail(f'colcon is not installed next to {sys.executable} (expected {COLCON})')
    source = root / 'src' / PACKAGE
    copied = copy_sources(source)
    if 'package.xml' not in copied or 'setup.py' not in copied:
        pytest.fail(f'the repo copy in {source} lacks package.xml or setup.py: {copied}')
    run_dir = root / 'run'
    run_dir.mkdir()
    command = [
        str(COLCON), '--log-base', 'log', 'build',
        '--base-paths', 'src', '--build-base', 'build', '--install-base', 'install',
        # console_direct passes the build's own output through, so a failure shows why.
        '--event-handlers', 'console_direct+', 'console_start_end+', 'compile_commands-',
    ]
    if symlink_install:
        command.append('--symlink-install')
    started = time.monotonic()
    try:
        result = subprocess.run(
            command, cwd=root, env=clean_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, timeout=BUILD_TIMEOUT_S)
    except subprocess.TimeoutExpired as error:
        output = error.stdout.decode(errors='replace') if isinstance(error.stdout, bytes) else error.stdout
        pytest.fail(f'colcon build did not finish within {BUILD_TIMEOUT_S} s:\n{output or ""}')
    elapsed = time.monotonic() - started
    if result.returncode != 0:
        pytest.fail(f'{shlex.join(command)} failed with exit status {result.returncode} '
                    f'(in {root}):\n{result.stdout}', pytrace=False)
    return ColconWorkspace(
        root=root, source=source, install=root / 'install', prefix=root / 'install' / PACKAGE,
        log=root / 'log', run_dir=run_dir, symlink_install=symlink_install,
        build_seconds=elapsed, build_output=result.stdout)


@pytest.fixture(scope='session')
def colcon_workspace(tmp_path_factory) -> ColconWorkspace:
    """The package built by `colcon build` (copying install) into a temporary workspace, once."""
    return build_workspace(tmp_path_factory.mktemp('colcon_ws'))


@pytest.fixture(scope='session')
def colcon_symlink_workspace(tmp_path_factory) -> ColconWorkspace:
    """The package built by `colcon build --symlink-install` (a develop install), once."""
    return build_workspace(tmp_path_factory.mktemp('colcon_ws_symlink'), symlink_install=True)


# --- ROS 2 graph isolation (plant node tests and other in-process node tests) --------------------

_ROS_DOMAIN_COUNTER = iter(range(1 << 30))
ROS_DOMAIN_IDS = 101
"""Tests use ROS domain ids 1..101 (within the range every RMW supports on one host)."""


@pytest.fixture
def ros_domain_id() -> int:
    """A ROS domain id for this test alone: distinct from every other test of this process (until
    101 tests have run), and offset by the pid so concurrent pytest processes mostly differ too."""
    return 1 + (os.getpid() * 37 + next(_ROS_DOMAIN_COUNTER)) % ROS_DOMAIN_IDS


@pytest.fixture
def reserved_domain(ros_domain_id):
    """This test's domain id, reserved against concurrent `tdrive run`s until its graphs are closed
    (another free one if a run holds it)."""
    from tdrive_sim.orchestrate import reserved_domain_id

    with contextlib.ExitStack() as held:
        try:
            domain = held.enter_context(reserved_domain_id(ros_domain_id))
        except RuntimeError:
            domain = held.enter_context(reserved_domain_id())
        yield domain


@pytest.fixture
def ros_graphs(ros_domain_id):
    """Make `ros_graph.RosGraph`s (or a test's subclass: ``make(Graph, ...)``) on this test's domain
    (or ``domain_id=``); all closed at the end, and no Python thread may be left running."""
    from ros_graph import RosGraph

    threads_before = set(threading.enumerate())
    made: list = []

    def make(cls=RosGraph, *args, domain_id: int | None = None, **kwargs):
        graph = cls(ros_domain_id if domain_id is None else domain_id, *args, **kwargs)
        made.append(graph)
        return graph

    yield make
    stopped = [graph.close() for graph in made]
    assert all(stopped), 'an executor or a context did not shut down'
    left = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
    assert not left, f'threads left behind: {left}'
