"""Scenes: ROS parameter files (``node_name: ros__parameters: ...``) that state only what differs
from the defaults, read the same way by `ros2 run ... --params-file`, `tdrive sim` and the tests.

The device's facts sit in the ``/**:`` section, which ROS applies to every node (each takes the
names it declares); a node's own section overrides it, so a mismatch between the plant (the device)
and the control nodes (its model) is an explicit override. The plant's parameters are flat: the
scene's `PlantParams`, `RunParams` and `SensorParams` under ``sensors.`` (`scene_declarations`),
and the plant node's own `tdrive_sim.plant_loop.PlantNodeParams`, which offline runs do not take.
`--set NAME=VALUE` sets the plant's (the device alone), ``NODE.NAME=VALUE`` another node's,
``/**.NAME=VALUE`` every node's.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tdrive_control.parameters import ParameterError, build, declarations, param
from tdrive_sim.physics.params import PlantParams
from tdrive_sim.physics.sensors import SensorParams
from tdrive_sim.physics.simulator import INTEGRATORS

PLANT_NODE = 'plant'
EVERY_NODE = '/**'
"""The params-file section ROS applies to every node."""
OTHER_NODES = ('stage_detector', 'preload_controller', 'recorder')
"""Nodes whose parameters a scene (or --set NODE.NAME=VALUE) may carry besides the plant's."""
SENSOR_PREFIX = 'sensors.'
REPO_CONFIG = Path(__file__).resolve().parents[1] / 'config'


@dataclass(frozen=True)
class RunParams:
    """How a scene runs: its length, rate, integrator and (without a controller) its thrust."""

    duration: float = param(30.0, 's', 1e-3, 86400.0, 'sim time the scene runs for')
    rate: float = param(250.0, 'Hz', 1.0, 20000.0,
                        'sensor sample and control rate (the default argued in docs/control-rate.md)')
    integrator: str = param('ros2', '', doc='plant integrator', choices=INTEGRATORS)
    control: str = param('closed-loop', '', doc='closed-loop: the stage detector and the preload controller drive '
                         'the thrust; open-loop: the thrust profile below does, the detector only watches',
                         choices=('closed-loop', 'open-loop'))
    integration_step: float = param(1e-3, 's', 1e-6, 1.0,
                                    "the plant integrator's largest step: a control period is cut into as few "
                                    "equal steps as keep each within it (ROS2 at 1 ms: docs/bench/integrators.md)")
    thrust_times: tuple = param((), 's', 0.0, 86400.0,
                                'open-loop thrust profile: times (used when no controller runs)')
    thrust_values: tuple = param((), 'N', 0.0, 1e5, 'open-loop thrust profile: thrust at thrust_times')

    def check(self) -> None:
        """The fields together: the thrust profile has a value per time, and its times increase."""
        if len(self.thrust_times) != len(self.thrust_values):
            raise ParameterError(f'thrust_values: must have as many entries as thrust_times '
                                 f'({len(self.thrust_times)}), got {len(self.thrust_values)}')
        if any(b <= a for a, b in zip(self.thrust_times, self.thrust_times[1:])):
            raise ParameterError('thrust_times: must increase strictly')

    @property
    def period(self) -> float:
        """The control period 1 / rate (s)."""
        return 1.0 / self.rate

    @property
    def substeps(self) -> int:
        """Integrator steps per control period: the fewest that keep each within `integration_step`."""
        return max(1, math.ceil(self.period / self.integration_step - 1e-9))

    def open_loop_thrust(self, t: float) -> float:
        """The open-loop thrust at a time.

        Parameters
        ----------
        t : float
            Sim time (s).

        Returns
        -------
        float
            The profile's thrust (N): linear between its points, constant beyond them, 0 without one.

        """
        times, values = self.thrust_times, self.thrust_values
        if not times:
            return 0.0
        if t <= times[0]:
            return values[0]
        for (t0, v0), (t1, v1) in zip(zip(times, values), zip(times[1:], values[1:])):
            if t <= t1:
                return v0 + (v1 - v0) * (t - t0) / (t1 - t0)
        return values[-1]


@dataclass(frozen=True)
class Scene:
    """A loaded scene: the plant's parameters (device, run, sensors, and the plant node's own)
    validated, the other nodes' sections as stated, the shared ``/**:`` facts, and where it came
    from (`load_scene`)."""

    name: str
    path: Path | None
    plant: PlantParams
    sensors: SensorParams
    run: RunParams
    plant_node: Any
    """The plant node's `tdrive_sim.plant_loop.PlantNodeParams` (`tdrive run`; offline runs ignore it)."""
    node_parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    """ros__parameters of the other nodes, by node name, as their sections (and overrides) state them."""
    shared: dict[str, Any] = field(default_factory=dict)
    """The ``/**:`` section: the device's facts, for every node that declares them."""
    plant_section: dict[str, Any] = field(default_factory=dict)
    """The plant's own section with its overrides (flat names), as stated (defaults left out)."""

    def node_values(self, node: str) -> dict[str, Any]:
        """A node's parameters from the scene: the shared facts it declares, then its own section,
        less those every ROS node has (use_sim_time)."""
        classes = _node_parameter_classes()
        declared = declarations(classes[node]) if node in classes else {}
        values = {k: v for k, v in self.shared.items() if k in declared}
        values.update(self.node_parameters.get(node, {}))
        return {k: v for k, v in values.items() if k not in ROS_NODE_PARAMETERS}

    def params_document(self) -> dict[str, dict[str, Any]]:
        """The scene as a params file (``/**:`` first), overrides included, for `--params-file`."""
        kinds = {name: d.kind for name, d in _every_declaration().items()}

        def section(values: dict[str, Any]) -> dict[str, Any]:
            # ROS takes no integer for a double, and YAML no tuple
            return {'ros__parameters': {k: float(v) if kinds.get(k) is float and isinstance(v, int) else
                                        list(v) if isinstance(v, tuple) else v for k, v in values.items()}}

        document = {EVERY_NODE: section(self.shared)} if self.shared else {}
        document[PLANT_NODE] = section(self.plant_section)
        for node, values in self.node_parameters.items():
            document[node] = section(values)
        return document

    def plant_parameters(self) -> dict[str, Any]:
        """The plant node's parameters as flat ROS names (all of them, defaults included)."""
        out = {name: getattr(self.plant, name) for name in declarations(PlantParams)}
        out.update({name: getattr(self.run, name) for name in declarations(RunParams)})
        out.update({name: getattr(self.plant_node, name) for name in declarations(type(self.plant_node))})
        out.update({SENSOR_PREFIX + name: getattr(self.sensors, name) for name in declarations(SensorParams)})
        return out


ROS_NODE_PARAMETERS = ('use_sim_time',)
"""Parameters every ROS node has, which a scene may set for any node."""


def _node_parameter_classes() -> dict[str, type]:
    from tdrive_control.controller import ControllerParams
    from tdrive_control.detector import DetectorParams
    return {'stage_detector': DetectorParams, 'preload_controller': ControllerParams}


def _plant_node_class() -> type:
    from tdrive_sim.plant_loop import PlantNodeParams  # which imports this module
    return PlantNodeParams


def scene_declarations():
    """The declarations of the scene's plant parameters: those an offline run takes too.

    Returns
    -------
    dict of str to Declaration
        By flat ROS name: `PlantParams`', `RunParams`' and ``sensors.`` + `SensorParams`'.

    """
    out = dict(declarations(PlantParams))
    out.update(declarations(RunParams))
    # under their flat names, so that a rejection names the parameter as the user wrote it
    out.update({SENSOR_PREFIX + name: dataclasses.replace(d, name=SENSOR_PREFIX + name)
                for name, d in declarations(SensorParams).items()})
    return out


def plant_declarations():
    """Every plant-node parameter's declaration.

    Returns
    -------
    dict of str to Declaration
        By flat ROS name: the scene's (`scene_declarations`), then the node's own (`PlantNodeParams`').

    """
    return {**scene_declarations(), **declarations(_plant_node_class())}


def _every_declaration() -> dict:
    """Every node's parameter declarations by name: the plant's and the control nodes'."""
    out = plant_declarations()
    for cls in _node_parameter_classes().values():
        out.update(declarations(cls))
    return out


def _check_shared(shared: dict[str, Any]) -> None:
    """Every name of the ``/**:`` section must be some node's parameter (a typo would reach none)."""
    names = set(_every_declaration()) | set(ROS_NODE_PARAMETERS)
    for name in shared:
        if name not in names:
            raise ParameterError(f'{EVERY_NODE}.{name}: no node has this parameter (plant: `tdrive sim '
                                 f'--list-parameters`; {", ".join(_node_parameter_classes())}: their sections)')


def available_scenes() -> list[str]:
    """The names of the shipped scenes, sorted."""
    return sorted({path.stem for directory in config_dirs('scenes') for path in directory.glob('*.yaml')})


def config_dirs(kind: str) -> list[Path]:
    """Where shipped config files of a kind live.

    Parameters
    ----------
    kind : str
        The folder under config/: ``scenes`` or ``sweeps``.

    Returns
    -------
    list of Path
        Those that exist of: the source tree's, and the share directory of a sourced ROS workspace
        (found through the ament index, as ``ros2 run`` finds the package).

    """
    dirs = [REPO_CONFIG / kind]
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(Path(get_package_share_directory('tdrive')) / 'config' / kind)
    except (ImportError, LookupError, OSError):  # no ament index, or the package is not in it
        pass
    return [d for d in dirs if d.is_dir()]


def resolve_config(kind: str, name_or_path: str) -> Path:
    """A configuration file from a path, or from a bare name among the shipped ones of its kind.

    Parameters
    ----------
    kind : str
        The configuration's kind and folder under config/: 'scenes' or 'sweeps'.
    name_or_path : str
        A file's path, or a shipped file's name (without .yaml).

    Returns
    -------
    Path
        The file.

    Raises
    ------
    ParameterError
        Neither a file nor a shipped one; the message lists the shipped ones.

    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    for directory in config_dirs(kind):
        candidate = directory / f'{name_or_path}.yaml'
        if candidate.is_file():
            return candidate
    shipped = sorted({p.stem for d in config_dirs(kind) for p in d.glob('*.yaml')})
    singular = kind.rstrip('s')
    raise ParameterError(f'{singular}: no file {name_or_path!r} and no shipped {singular} of that name '
                         f'(shipped: {", ".join(shipped) or "none"})')


def resolve_scene(name_or_path: str) -> Path:
    """`resolve_config('scenes', name_or_path)`: a scene file from a path or a shipped scene's name."""
    return resolve_config('scenes', name_or_path)


def _number(value: Any) -> Any:
    """YAML 1.1 reads 2e6 as a string; ROS's parameter parser (strtod) and a user mean the number."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    if isinstance(value, list):
        return tuple(_number(item) for item in value)
    return value


def _flatten(prefix: str, mapping: dict) -> dict[str, Any]:
    out = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(_flatten(name + '.', value))
        else:
            out[name] = _number(value)
    return out


def parse_override(text: str) -> tuple[str, Any]:
    """One ``--set`` override.

    Parameters
    ----------
    text : str
        'name=value', the value read as YAML (numbers, including 2e6; true/false; [lists]; strings).

    Returns
    -------
    tuple of (str, Any)
        The name and the value.

    Raises
    ------
    ParameterError
        No '=' in `text`, or a value YAML cannot read.

    """
    if '=' not in text:
        raise ParameterError(f'--set: expected name=value, got {text!r}')
    name, raw = text.split('=', 1)
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise ParameterError(f'--set {name}: cannot read the value {raw!r}') from None
    return name.strip(), _number(value)


def load_scene(name_or_path: str, overrides: list[str] | tuple[str, ...] = (), *, plant_node: bool = True) -> Scene:
    """Read and validate a scene.

    Parameters
    ----------
    name_or_path : str
        A shipped scene's name or a scene file (`resolve_scene`).
    overrides : sequence of str
        'NAME=VALUE' for the plant, 'NODE.NAME=VALUE' for another node, '/**.NAME=VALUE' for every
        node (module docstring).
    plant_node : bool
        Whether a plant node will run (`tdrive run`); if not (`tdrive sim`), an override of one of
        its own parameters is an error, since nothing would take it.

    Returns
    -------
    Scene
        The scene with its overrides, every plant value validated.

    Raises
    ------
    ParameterError
        A file that is not a params file, an unknown name or a value outside its range; one line.

    """
    path = resolve_scene(name_or_path)
    try:
        document = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise ParameterError(f'scene {path}: not valid YAML ({str(error).splitlines()[0]})') from None
    if not isinstance(document, dict):
        raise ParameterError(f'scene {path}: expected a map of node names to ros__parameters')
    sections: dict[str, dict[str, Any]] = {}
    for node, body in document.items():
        if (not isinstance(body, dict) or set(body) != {'ros__parameters'}
                or not isinstance(body['ros__parameters'], dict)):
            raise ParameterError(f'scene {path}: section {node!r} must hold exactly one ros__parameters map')
        sections[node] = _flatten('', body['ros__parameters'])
    shared = sections.pop(EVERY_NODE, {})
    plant_section = sections.pop(PLANT_NODE, {})
    known = plant_declarations()
    for text in overrides:
        name, value = parse_override(text)
        if not plant_node and name in declarations(_plant_node_class()):
            raise ParameterError(f'{name}: a plant-node parameter (tdrive run, ros2 run tdrive plant); an offline '
                                 f'run has no plant node (its parameters: `tdrive sim --list-parameters`)')
        if name.startswith(EVERY_NODE + '.'):
            shared[name[len(EVERY_NODE) + 1:]] = value
            continue
        node, _, short = name.partition('.')
        if name in known or node not in OTHER_NODES + tuple(sections):
            plant_section[name] = value  # an unknown name is reported below
        else:
            sections.setdefault(node, {})[short] = value
    _check_shared(shared)
    for name in plant_section:
        if name not in known:
            raise ParameterError(f'{name}: unknown parameter (plant parameters: `tdrive sim --list-parameters`; '
                                 f'another node\'s: NODE.NAME with NODE one of {", ".join(OTHER_NODES)}; '
                                 f'every node\'s: {EVERY_NODE}.NAME)')
    plant_values = {k: v for k, v in shared.items() if k in known}
    plant_values.update(plant_section)
    from tdrive_sim.plant_loop import build_params  # which imports this module
    plant, run, node, sensors = build_params(plant_values)
    scene = Scene(path.stem, path, plant, sensors, run, node, sections, shared, plant_section)
    for node, cls in _node_parameter_classes().items():
        build(cls, scene.node_values(node), prefix=f'{node}.')  # as the offline loop and the node will
    return scene
