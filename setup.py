"""Build script of the tdrive ament_python package.

The version lives in package.xml alone (as in every ROS package); this file reads it from there.
"""
import glob
import re
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = 'tdrive'
HERE = Path(__file__).resolve().parent


def package_version() -> str:
    match = re.search(r'<version>([^<]+)</version>', (HERE / 'package.xml').read_text())
    if match is None:
        raise RuntimeError('package.xml has no <version> element')
    return match.group(1).strip()


# Console scripts: the ROS executables (run with `ros2 run tdrive NAME`) and the offline tool.
CONSOLE_SCRIPTS = [
    'tdrive = tdrive_sim.cli:main',
    'recorder = tdrive_sim.nodes.recorder:main',
    'plant = tdrive_sim.nodes.plant:main',
    'stage_detector = tdrive_control.nodes.stage_detector:main',
    'preload_controller = tdrive_control.nodes.preload_controller:main',
    'tdrive_control_stack = tdrive_control.nodes.control_stack:main',
]

setup(
    name=PACKAGE,
    version=package_version(),
    packages=find_packages(include=['tdrive_control', 'tdrive_control.*', 'tdrive_sim', 'tdrive_sim.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config/scenes', sorted(glob.glob('config/scenes/*.yaml'))),
        ('share/' + PACKAGE + '/config/sweeps', sorted(glob.glob('config/sweeps/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='tdrive developers',
    maintainer_email='tdrive@example.com',
    description='Friction-regime detection and radial-preload control for a telescopic-mast internal drive.',
    license='Apache-2.0',
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
    # the benchmarks' own dependency (pinned in requirements.txt): `pip install .[bench]`
    extras_require={'bench': ['scikit-learn==1.9.1']},
)
