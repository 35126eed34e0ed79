"""Running the stack as separate processes, launch-free: what `tdrive run` and the process tests use.

The installed executables (`plant`, `stage_detector`, `preload_controller`, `recorder`) are found
where `ros2 run tdrive NAME` finds them: under the package prefix's `lib/tdrive/` from the ament index
of a sourced workspace, else under this Python environment's `lib/tdrive/` (the virtual environment
installs them there too). Each run gets its own ROS domain id, reserved with a lock file so that
concurrent runs on one machine never share one, and DDS discovery kept on this machine.

Stopping is ordered and escalates: SIGINT, then SIGTERM, then SIGKILL, each after a grace period; every
child is started in its own session (the terminal's Ctrl-C reaches only the orchestrator, which stops
the children in order: the recorder last, so it keeps what the others said) and is asked by the
kernel to terminate should the orchestrator itself die (PR_SET_PDEATHSIG), so no process is left
behind.
"""
from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE = 'tdrive'
COMPOSED = 'tdrive_control_stack'
"""The executable running the stage detector and the preload controller as two nodes of one process."""
EXECUTABLES = ('plant', 'stage_detector', 'preload_controller', 'recorder')
"""The stack's processes as `tdrive run` starts them by default (one node each)."""
STOP_ORDER = ('plant', 'preload_controller', COMPOSED, 'stage_detector', 'recorder')
"""The plant first (no new samples), the recorder last (it keeps what the others said at the end)."""
DOMAIN_IDS = range(1, 102)
"""Domain ids whose DDS ports stay clear of ephemeral ports on Linux (ROS 2 docs: 0-101)."""
_PR_SET_PDEATHSIG = 1
LOCKSTEP_PATIENCE = 10.0
"""Wall seconds a lockstep run's plant waits for each answer (its command_timeout, at least this) and
half of it the controller for a regime (regime_wait): a process stalled by a loaded machine for
longer than that would be stepped past, and the run would not be deterministic. A lockstep run
wants the same numbers, not a deadline, so this is far above any stall a loaded machine makes."""
LOOP_NICE = -10
"""Scheduling priority (nice value) of the stack's processes: above the rest of the machine, as a
device runs its control, so that other work on the cores delays the loop less (docs/loop.md). A
process that may not raise its priority (not root, no CAP_SYS_NICE) keeps its own; 0 leaves it."""
LOCKSTEP_SIDE = ('stage_detector', 'recorder')
"""Lockstep: the processes off the critical path (the controller answers a sample with the regime of
the sample before, so the detector has a whole sample's time; the recorder only keeps). They run
`LOCKSTEP_SIDE_NICE` below the others, so that the plant and the controller, whose hops each step
waits on, get a core first (docs/loop.md, "Lockstep")."""
LOCKSTEP_SIDE_NICE = 10


def executable(name: str) -> Path:
    """Path of an installed tdrive executable, as `ros2 run tdrive NAME` would resolve it."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_prefix
        candidates.append(Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / name)
    except (ImportError, LookupError, OSError):
        pass
    candidates.append(Path(sys.prefix) / 'lib' / PACKAGE / name)
    for path in candidates:
        if path.is_file() and os.access(path, os.X_OK):
            return path
    raise FileNotFoundError(f'executable {name!r} of package {PACKAGE!r} not found in '
                            f'{", ".join(str(c.parent) for c in candidates)}')


@contextlib.contextmanager
def reserved_domain_id(preferred: int | None = None):
    """A ROS domain id no other tdrive run on this machine holds while the context is open."""
    ids = [preferred] if preferred is not None else random.sample(list(DOMAIN_IDS), len(DOMAIN_IDS))
    lock_dir = Path(tempfile.gettempdir())
    for domain in ids:
        handle = open(lock_dir / f'tdrive-domain-{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        try:
            yield domain
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
        return
    raise RuntimeError('no free ROS domain id: every id from 1 to 101 is held by another run')


def ros_environment(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def _die_with_parent() -> None:
    """In the child, before exec: a session of its own, and SIGTERM when the orchestrator dies."""
    os.setsid()
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def child_setup(nice: int = 0):
    """The preexec function of a child: `_die_with_parent`, and its nice value changed by `nice` if allowed."""
    def setup() -> None:
        _die_with_parent()
        if nice:
            with contextlib.suppress(OSError):
                os.nice(nice)
    return setup


def nice_of(pid: int) -> int | None:
    """The nice value of a live process (None when it is gone)."""
    try:
        return os.getpriority(os.PRIO_PROCESS, pid)
    except OSError:
        return None


@dataclass
class Child:
    name: str
    process: subprocess.Popen
    log_path: Path
    stop_signals: list[str] = field(default_factory=list)

    @property
    def returncode(self) -> int | None:
        return self.process.poll()

    def log_tail(self, lines: int = 20) -> str:
        try:
            return '\n'.join(self.log_path.read_text(errors='replace').splitlines()[-lines:])
        except OSError:
            return ''


class Stack:
    """The stack's processes: start them, watch them, stop them in order."""

    def __init__(self, domain_id: int, log_dir: Path, nice: int = 0, lockstep: bool = False):
        self.domain_id = domain_id
        self.log_dir = log_dir
        self.nice = nice
        self.lockstep = lockstep
        self.children: dict[str, Child] = {}

    def nice_of(self, name: str) -> int:
        """The nice change of process `name`: the stack's, and in lockstep less for `LOCKSTEP_SIDE`."""
        return self.nice + (LOCKSTEP_SIDE_NICE if self.lockstep and name in LOCKSTEP_SIDE else 0)

    def start(self, name: str, ros_args: list[str]) -> Child:
        log_dir = self.log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        log_path = log_dir / f'{name}.log'
        log = open(log_path, 'wb')
        try:
            process = subprocess.Popen([str(executable(name)), '--ros-args', *ros_args], stdin=subprocess.DEVNULL,
                                       stdout=log, stderr=subprocess.STDOUT, env=ros_environment(self.domain_id),
                                       preexec_fn=child_setup(self.nice_of(name)))
        finally:
            log.close()
        child = self.children[name] = Child(name, process, log_path)
        return child

    def failed(self) -> list[Child]:
        return [c for c in self.children.values() if c.returncode not in (None, 0)]

    def stop(self, name: str, grace: float = 5.0) -> int | None:
        """Stop one child: SIGINT, then SIGTERM, then SIGKILL, each after `grace` seconds."""
        child = self.children.get(name)
        if child is None:
            return None
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, grace / 2), (signal.SIGKILL, grace)):
            if child.process.poll() is not None:
                break
            child.stop_signals.append(sig.name)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.process.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(timeout=wait)
        return child.process.poll()

    def stop_all(self, order: tuple[str, ...] = STOP_ORDER, grace: float = 5.0) -> dict[str, int | None]:
        codes = {}
        for name in list(order) + [n for n in self.children if n not in order]:
            if name in self.children:
                codes[name] = self.stop(name, grace)
        return codes

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, *_exc) -> None:
        self.stop_all()


def wait_for(predicate, timeout: float, poll: float = 0.05) -> bool:
    """Poll `predicate` on the monotonic clock until it is true or `timeout` seconds pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return bool(predicate())


def start_order(scene, composed: bool = False) -> tuple[str, ...]:
    """The executables of a run of `scene`, in the order they start: the recorder first, the plant last
    (it waits for the others). Composed: detector and controller in one process (`COMPOSED`); an
    open-loop scene has no controller, so there the detector runs alone either way."""
    if scene.run.control != 'closed-loop':
        return 'recorder', 'stage_detector', 'plant'
    return ('recorder', COMPOSED, 'plant') if composed else ('recorder', 'stage_detector', 'preload_controller',
                                                             'plant')


def write_stack_params(scene, bag: Path, metrics: Path, path: Path) -> Path:
    """The params file the stack runs with (`tdrive run`, the loop bench): the scene as loaded, every
    override in its node's section (``/**:`` for the shared facts), and what a run adds - every node
    waiting until its outputs' readers have matched (the loop starts with every hop matched), the
    plant exiting when done with its loop figures in `metrics`, sim time for the other nodes when the
    plant publishes /clock, the recorder's `bag`, and for lockstep the controller's regime_wait with
    regime_pairing previous (every command from the regime of the sample before its own,
    deterministically, without waiting for the detector's hop) and the plant's command_timeout at
    least `LOCKSTEP_PATIENCE`."""
    import yaml

    document = scene.params_document()
    plant = document['plant']['ros__parameters']
    closed = scene.run.control == 'closed-loop'
    # every hop matched before the first sample: the plant waits for its sensor readers (detector,
    # controller, recorder) and its truth reader (the recorder); the detector, before it takes
    # samples, for its regime readers (controller and recorder), the controller for its command
    # readers (plant and recorder). Open loop: no controller.
    plant.update({'wait_for_subscribers': 3 if closed else 2, 'wait_for_truth_subscribers': 1,
                  'exit_when_done': True, 'metrics_file': str(metrics.resolve())})
    waits = {'stage_detector': 2 if closed else 1, **({'preload_controller': 2} if closed else {})}
    for node in ('stage_detector', *(('preload_controller',) if closed else ()), 'recorder'):
        section = document.setdefault(node, {'ros__parameters': {}})['ros__parameters']
        section['use_sim_time'] = bool(scene.plant_node.publish_clock)
        if node in waits:
            section['wait_for_subscribers'] = waits[node]
    document['recorder']['ros__parameters']['bag'] = str(bag.resolve())
    if scene.plant_node.lockstep and closed:
        controller = document['preload_controller']['ros__parameters']
        controller.setdefault('regime_wait', LOCKSTEP_PATIENCE / 2)
        controller.setdefault('regime_pairing', 'previous')
        plant['command_timeout'] = max(scene.plant_node.command_timeout, LOCKSTEP_PATIENCE)
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path
