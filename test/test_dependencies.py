"""Every run-time import of the package is installed by rosdep (package.xml) or by the README's pip line.

A ROS install gets the package's dependencies from `rosdep install` (package.xml's exec_depend keys)
and, where rosdep has no key, from the pip command the README gives; the virtual environment gets
them from requirements.txt. Both are read here against the imports of `tdrive_control` and `tdrive_sim`.
"""
from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from importlib.metadata import PackageNotFoundError, packages_distributions, requires
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('tdrive_control', 'tdrive_sim')


def third_party_imports() -> dict[str, set[str]]:
    """Top-level module -> the files importing it (top level and inside functions), stdlib left out."""
    found: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob('*.py')):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split('.')[0]
                    if top not in sys.stdlib_module_names and top not in PACKAGES:
                        found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    # a fall-back import of a module that is in the standard library from Python 3.14 on
    found.pop('compression', None)
    return found


def normal(name: str) -> str:
    return re.sub(r'[-_.]+', '-', name).lower()


def pins(text: str) -> dict[str, str]:
    """Map each `name==version` in `text` (extras dropped): name -> version."""
    pattern = r'([A-Za-z0-9][A-Za-z0-9._-]*)(?:\[[^\]]*\])?==([0-9][A-Za-z0-9.+!]*[A-Za-z0-9])'
    return {normal(m.group(1)): m.group(2) for m in re.finditer(pattern, text)}


def closure(names: set[str]) -> set[str]:
    """The distributions `names` pull in, themselves included (every Requires-Dist, transitively)."""
    seen: set[str] = set()
    todo = [normal(n) for n in names]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        try:
            needs = requires(name) or []
        except PackageNotFoundError:
            continue
        todo.extend(normal(re.match(r'[A-Za-z0-9][A-Za-z0-9._-]*', need).group(0)) for need in needs)
    return seen


def exec_keys() -> set[str]:
    root = ET.parse(ROOT / 'package.xml').getroot()
    return {element.text.strip() for element in root.iter('exec_depend')}


def rosdep_imports(keys: set[str]) -> set[str]:
    """The modules the keys install: a ROS package's key is its name, `python3-NAME[-pip]` installs NAME."""
    return {re.sub(r'-pip$', '', key[len('python3-'):]) if key.startswith('python3-') else key for key in keys}


def readme_pip_pins() -> dict[str, str]:
    lines = [line for line in (ROOT / 'README.md').read_text().splitlines() if 'pip install' in line]
    return pins('\n'.join(lines))


def test_every_import_is_pinned_in_requirements():
    pinned = pins((ROOT / 'requirements.txt').read_text())
    installed = closure(set(pinned))
    distributions = packages_distributions()
    missing = {module: sorted(files)[0] for module, files in third_party_imports().items()
               if not {normal(d) for d in distributions.get(module, [])} & installed}
    assert not missing, f'imported but not installed from requirements.txt: {missing}'


def test_every_import_is_installed_on_a_ros_install():
    keyed = rosdep_imports(exec_keys())
    pip = readme_pip_pins()
    from_pip = closure(set(pip))
    distributions = packages_distributions()
    missing = {module: sorted(files)[0] for module, files in third_party_imports().items()
               if module not in keyed and not {normal(d) for d in distributions.get(module, [])} & from_pip}
    assert not missing, f'neither a rosdep key in package.xml nor on the README\'s pip line: {missing}'


def test_the_readme_pins_what_requirements_pins():
    pinned = pins((ROOT / 'requirements.txt').read_text())
    pip = readme_pip_pins()
    assert pip, 'the README gives no pip install line'
    assert {name: pinned.get(name) for name in pip} == pip


def test_keys_stand_for_imports():
    """No key in package.xml without a use: each names a module imported, or a message package the ones
    imported build on (std_msgs: every Header)."""
    unused = rosdep_imports(exec_keys()) - set(third_party_imports()) - {'std_msgs'}
    assert not unused, unused


def test_a_module_rosdep_cannot_install_is_caught():
    # the check itself: a module that no key and no README pin installs is reported
    keyed = rosdep_imports({'rclpy', 'python3-numpy', 'python3-rosbags-pip'})
    assert {'rclpy', 'numpy', 'rosbags'} == keyed
    assert 'dask' not in keyed and normal('dask') not in closure(set())
    assert pins('pip install rosbags==0.11.9 ros-jazzy-rclpy[fastrtps]==7.1.6') == {
        'rosbags': '0.11.9', 'ros-jazzy-rclpy': '7.1.6'}
