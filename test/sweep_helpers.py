"""Cheap case functions for the sweep tests, importable by every worker process (tasks are pickled by
reference): a case sleeps a little, writes a marker naming its process, and can fail on purpose."""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

CALLS: list[str] = []
"""Keys of the cases `counted_case` ran in this process (the serial runs)."""


def marked_case(case: dict) -> dict:
    """Mark the start (`<marker_dir>/<key>.<pid>`), sleep `sleep` s, then fail if `fail`, else return x * x."""
    Path(case['marker_dir'], f"{case['key']}.{os.getpid()}").touch()
    time.sleep(case.get('sleep', 0.0))
    if case.get('fail'):
        raise RuntimeError(f"case x={case['x']} fails on purpose")
    if case.get('die'):
        os.kill(os.getpid(), signal.SIGKILL)
    return {**case, 'status': 'ok', 'square': case['x'] * case['x'], 'pid': os.getpid()}


def counted_case(case: dict) -> dict:
    """Record the case's key in CALLS, then return x * x."""
    CALLS.append(case['key'])
    return {**case, 'status': 'ok', 'square': case['x'] * case['x']}


def started_pids(marker_dir: Path, key: str) -> list[int]:
    """The processes that started the case `key`, from its markers."""
    return sorted(int(path.suffix[1:]) for path in Path(marker_dir).glob(f'{key}.*'))
