"""The package as `colcon build` installs it, checked for what `ros2 run tdrive NAME` relies on.

There is no `ros2` command line here, so the tests check its ingredients directly: colcon identifies
the package as `ros.ament_python` (otherwise no ament index hook is installed); after
`. install/setup.bash` the ament index finds the package's prefix and share directory; every console
script of setup.py is an executable in `<prefix>/lib/tdrive/` (where `ros2 run` looks) that starts;
and the Python packages are imported from the install tree, not from the repo.

The workspace is a copy of the repo's tracked and untracked-but-not-ignored files (see
conftest.py), built once per session; "the repo" below means that snapshot.
"""
from __future__ import annotations

import ast
import configparser
import json
import os
import stat
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'tdrive'
HELP_TIMEOUT_S = 60


def _literal(node: ast.AST, assignments: dict[str, ast.AST]):
    """Evaluate a literal expression of setup.py, resolving module-level names it refers to."""
    if isinstance(node, ast.Name) and node.id in assignments:
        return _literal(assignments[node.id], assignments)
    if isinstance(node, ast.Dict):
        return {_literal(k, assignments): _literal(v, assignments) for k, v in zip(node.keys, node.values)}
    if isinstance(node, (ast.List, ast.Tuple)):
        return [_literal(element, assignments) for element in node.elts]
    return ast.literal_eval(node)


def declared_console_scripts(setup_py: Path = REPO_ROOT / 'setup.py') -> dict[str, str]:
    """The name -> 'module:function' map from setup.py's entry_points['console_scripts'], read with ast
    (neither setup.py nor the package is run or imported)."""
    tree = ast.parse(setup_py.read_text(), filename=str(setup_py))
    assignments = {
        target.id: statement.value
        for statement in tree.body if isinstance(statement, ast.Assign)
        for target in statement.targets if isinstance(target, ast.Name)
    }
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)
             and getattr(node.func, 'id', getattr(node.func, 'attr', None)) == 'setup']
    assert len(calls) == 1, f'expected one setup(...) call in {setup_py}, found {len(calls)}'
    keywords = {keyword.arg: keyword.value for keyword in calls[0].keywords}
    entry_points = _literal(keywords['entry_points'], assignments) if 'entry_points' in keywords else {}
    scripts = {}
    for spec in entry_points.get('console_scripts', []):
        name, _, target = spec.partition('=')
        scripts[name.strip()] = target.strip()
    return scripts


def package_version(package_xml: Path) -> str:
    return ElementTree.parse(package_xml).getroot().findtext('version').strip()


CONSOLE_SCRIPTS = declared_console_scripts()


def run_python(workspace, code: str) -> dict:
    """Run Python code in the sourced workspace (from an empty directory); return its JSON output."""
    result = workspace.run([sys.executable, '-c', code], timeout=HELP_TIMEOUT_S)
    assert result.returncode == 0, f'python failed in the sourced workspace:\n{result.stderr}'
    return json.loads(result.stdout.strip().splitlines()[-1])


def is_within(path: str | Path, directory: Path) -> bool:
    return Path(path).resolve().is_relative_to(directory.resolve())


# --- the build -------------------------------------------------------------------------------------

def test_colcon_builds_package_as_ros_ament_python(colcon_workspace):
    """`colcon` must see a ROS package: as a plain Python package it installs no ament index hook and
    `ros2 run` cannot find it (a package.xml without a valid maintainer e-mail causes that)."""
    log = (colcon_workspace.log / 'latest_build' / 'logger_all.log').read_text()
    assert f"with type 'ros.ament_python' and name '{PACKAGE}'" in log, (
        f"colcon did not identify src/{PACKAGE} as ros.ament_python; its identification said:\n"
        + '\n'.join(line for line in log.splitlines() if 'package_identification' in line))
    hook = colcon_workspace.prefix / 'share' / PACKAGE / 'hook' / 'ament_prefix_path.dsv'
    assert hook.is_file(), f'no AMENT_PREFIX_PATH hook installed at {hook}'
    marker = colcon_workspace.prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file(), f'no ament index marker at {marker} (resource/{PACKAGE} not installed)'
    print(f'colcon build took {colcon_workspace.build_seconds:.1f} s')


def test_setup_py_itself_installs_index_marker_and_manifest(colcon_workspace):
    """colcon-ros quietly adds the ament index marker and package.xml when setup.py forgets them (with
    a deprecation warning); other builders (pip, bloom) do not. setup.py's own install record must
    list both."""
    record = (colcon_workspace.root / 'build' / PACKAGE / 'install.log').read_text().splitlines()
    installed = {Path(line).resolve() for line in record if line.strip()}
    share = colcon_workspace.prefix / 'share'
    for wanted in (share / 'ament_index' / 'resource_index' / 'packages' / PACKAGE,
                   share / PACKAGE / 'package.xml'):
        assert wanted.resolve() in installed, f'setup.py data_files do not install {wanted}'


def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    """ros2 run executes <prefix>/lib/<package>/NAME: setup.cfg must send both the copying install and
    the develop install (--symlink-install) there, not to <prefix>/bin."""
    config = configparser.ConfigParser()
    config.read(REPO_ROOT / 'setup.cfg')
    assert config.get('install', 'install_scripts', fallback=None) == f'$base/lib/{PACKAGE}'
    assert config.get('develop', 'script_dir', fallback=None) == f'$base/lib/{PACKAGE}'


# --- the sourced workspace and the ament index --------------------------------------------------------

AMENT_INDEX_PROBE = '''
import json, os
from ament_index_python.packages import get_package_prefix, get_package_share_directory
print(json.dumps({
    "AMENT_PREFIX_PATH": os.environ.get("AMENT_PREFIX_PATH"),
    "prefix": get_package_prefix("tdrive"),
    "share": get_package_share_directory("tdrive"),
}))
'''


def test_sourced_workspace_lets_ament_index_find_package(colcon_workspace):
    # Guard: without sourcing, nothing in this environment may already point at a tdrive prefix.
    unsourced = colcon_workspace.run([sys.executable, '-c', AMENT_INDEX_PROBE], sourced=False,
                                     timeout=HELP_TIMEOUT_S)
    assert unsourced.returncode != 0, (
        f'tdrive is found without sourcing the workspace - the test proves nothing:\n{unsourced.stdout}')

    found = run_python(colcon_workspace, AMENT_INDEX_PROBE)
    assert found['AMENT_PREFIX_PATH'], 'sourcing install/setup.bash did not set AMENT_PREFIX_PATH'
    assert Path(found['prefix']).resolve() == colcon_workspace.prefix.resolve()
    assert Path(found['share']).resolve() == (colcon_workspace.prefix / 'share' / PACKAGE).resolve()


def test_installed_package_xml_is_the_repos(colcon_workspace):
    installed = colcon_workspace.prefix / 'share' / PACKAGE / 'package.xml'
    assert installed.is_file(), f'{installed} missing: ros2 pkg and rosdep need share/{PACKAGE}/package.xml'
    assert installed.read_bytes() == (colcon_workspace.source / 'package.xml').read_bytes()


def test_every_scene_file_is_installed(colcon_workspace):
    """Every config/scenes/*.yaml of the repo is in share/tdrive/config/scenes, unchanged, and
    nothing else is (a stale or misplaced file there would be offered as a scene)."""
    repo_scenes = {path.name: path for path in (colcon_workspace.source / 'config' / 'scenes').glob('*.yaml')}
    installed_dir = colcon_workspace.prefix / 'share' / PACKAGE / 'config' / 'scenes'
    if not repo_scenes and not installed_dir.exists():
        return  # no scenes yet, and none expected
    assert installed_dir.is_dir(), f'scenes exist in the repo but {installed_dir} was not installed'
    installed = {path.name: path for path in installed_dir.iterdir()}
    assert sorted(installed) == sorted(repo_scenes)
    for name, source in repo_scenes.items():
        assert installed[name].read_bytes() == source.read_bytes(), f'installed scene {name} differs'


# --- the executables ros2 run starts -----------------------------------------------------------------

def test_console_scripts_are_declared():
    assert CONSOLE_SCRIPTS, 'setup.py declares no console_scripts'
    assert PACKAGE in CONSOLE_SCRIPTS, f'setup.py does not declare the `{PACKAGE}` tool'
    for name, target in CONSOLE_SCRIPTS.items():
        module, _, function = target.partition(':')
        assert module and function, f'console script {name} = {target!r} is not module:function'


def test_the_composed_control_stack_is_an_executable():
    # `ros2 run tdrive tdrive_control_stack`: the detector and the controller in one process
    assert CONSOLE_SCRIPTS['tdrive_control_stack'] == 'tdrive_control.nodes.control_stack:main'
    assert {'plant', 'stage_detector', 'preload_controller', 'recorder'} <= set(CONSOLE_SCRIPTS)


def test_installed_entry_points_match_setup_py(colcon_workspace):
    site_packages = colcon_workspace.prefix / 'lib'
    egg_infos = sorted(site_packages.glob(f'python3*/site-packages/{PACKAGE}-*.egg-info'))
    assert len(egg_infos) == 1, f'expected one installed {PACKAGE} egg-info, found {egg_infos}'
    entry_points = configparser.ConfigParser(delimiters=('=',))
    entry_points.optionxform = str  # keep names as they are
    entry_points.read(egg_infos[0] / 'entry_points.txt')
    installed = dict(entry_points['console_scripts']) if entry_points.has_section('console_scripts') else {}
    assert {name: target.strip() for name, target in installed.items()} == CONSOLE_SCRIPTS


def test_ros2_run_finds_exactly_the_declared_executables(colcon_workspace):
    """ros2 run lists and runs the executable files under <prefix>/lib/<package>: they must be the
    console scripts of setup.py, no more and no fewer."""
    executables_dir = colcon_workspace.prefix / 'lib' / PACKAGE
    assert executables_dir.is_dir(), f'{executables_dir} missing: check install_scripts in setup.cfg'
    found = {
        path.name for path in executables_dir.rglob('*')
        if path.is_file() and os.access(path, os.X_OK)
    }
    assert found == set(CONSOLE_SCRIPTS)


def _check_help(workspace, name: str) -> None:
    executable = workspace.prefix / 'lib' / PACKAGE / name
    assert executable.is_file(), f'{executable} not installed'
    assert executable.stat().st_mode & stat.S_IXUSR, f'{executable} is not executable'
    shebang = executable.read_text().splitlines()[0]
    assert shebang.startswith('#!/'), f'{executable} has no absolute shebang: {shebang!r}'
    # Run it the way ros2 run does: the file itself, with its own shebang.
    result = workspace.run([executable, '--help'], timeout=HELP_TIMEOUT_S)
    assert result.returncode == 0, (
        f'`{name} --help` exited {result.returncode}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr}')
    assert 'usage:' in result.stdout.lower(), f'`{name} --help` printed no usage:\n{result.stdout}'
    assert 'Traceback' not in result.stderr, result.stderr


@pytest.mark.parametrize('name', sorted(CONSOLE_SCRIPTS))
def test_console_script_starts_with_help(colcon_workspace, name):
    _check_help(colcon_workspace, name)


# --- the installed Python packages ------------------------------------------------------------------

IMPORT_PROBE = '''
import json, sys
from importlib.metadata import distribution
import tdrive_control, tdrive_sim
print(json.dumps({
    "tdrive_control": tdrive_control.__file__,
    "tdrive_sim": tdrive_sim.__file__,
    "version": tdrive_control.__version__,
    "distribution": str(distribution("tdrive").locate_file("")),
}))
'''


def test_python_packages_import_from_install_tree(colcon_workspace):
    """In the sourced workspace, run from an empty directory, the packages and their metadata come
    from the install tree (not the repo, not the venv's editable install), at package.xml's version."""
    found = run_python(colcon_workspace, IMPORT_PROBE)
    for key in ('tdrive_control', 'tdrive_sim', 'distribution'):
        assert is_within(found[key], colcon_workspace.prefix), (
            f'{key} comes from {found[key]}, not from {colcon_workspace.prefix}')
    assert found['version'] == package_version(colcon_workspace.source / 'package.xml')


def test_every_source_module_is_installed(colcon_workspace):
    """find_packages() silently skips a directory without __init__.py: every .py file of the two
    packages in the repo must be in the install tree."""
    [site_packages] = (colcon_workspace.prefix / 'lib').glob('python3*/site-packages')
    for top in ('tdrive_control', 'tdrive_sim'):
        source = {p.relative_to(colcon_workspace.source) for p in (colcon_workspace.source / top).rglob('*.py')}
        installed = {p.relative_to(site_packages) for p in (site_packages / top).rglob('*.py')}
        assert source, f'no sources found under {top}/'
        assert sorted(map(str, source - installed)) == [], f'modules of {top} not installed'


# --- colcon build --symlink-install (a develop install, as ROS developers often build) ---------------

def test_symlink_install_is_found_and_its_scripts_start(colcon_symlink_workspace):
    found = run_python(colcon_symlink_workspace, AMENT_INDEX_PROBE)
    assert Path(found['prefix']).resolve() == colcon_symlink_workspace.prefix.resolve()
    assert (Path(found['share']) / 'package.xml').is_file()
    assert CONSOLE_SCRIPTS
    for name in sorted(CONSOLE_SCRIPTS):
        _check_help(colcon_symlink_workspace, name)
