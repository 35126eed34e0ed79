"""The architecture's rules, read from the source: what may import what, and who reads the truth."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('tdrive_control', 'tdrive_sim')


def modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob('*.py'))


def imported(path: Path) -> set[str]:
    """Every module name a file imports (top level and inside functions)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_the_device_code_never_imports_the_lab():
    offenders = [str(p.relative_to(ROOT)) for p in modules('tdrive_control')
                 if any(name.split('.')[0] == 'tdrive_sim' for name in imported(p))]
    assert not offenders, offenders


MEASURES_RCLPY = ('tdrive_sim/bench/loop_profile.py',)
"""The loop bench times rclpy itself (its in-process profile of the nodes' steps): the one module
outside the nodes that imports it, named here so that no other can join it unnoticed."""


@pytest.mark.parametrize('package', PACKAGES)
def test_only_the_nodes_import_rclpy(package):
    offenders = [str(p.relative_to(ROOT)) for p in modules(package)
                 if 'nodes' not in p.relative_to(ROOT).parts
                 and any(name.split('.')[0] == 'rclpy' for name in imported(p))]
    assert sorted(set(offenders) - set(MEASURES_RCLPY)) == [], offenders


def test_no_control_node_reads_the_truth():
    """The truth topic is for scoring: the control nodes neither name it nor import its name."""
    for path in (ROOT / 'tdrive_control' / 'nodes').glob('*.py'):
        text = path.read_text()
        assert 'TRUTH_TOPIC' not in text and 'tdrive/sim/truth' not in text, path.name
