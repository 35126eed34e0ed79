"""Scenes (`tdrive_sim.scene`): the shipped files, `--set` overrides, validation and its errors.

The shipped scenes are read here with PyYAML directly and compared with the parameter
declarations, independently of `load_scene`'s own flattening.
"""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings, strategies as st

from tdrive_control.parameters import ParameterError, declarations
from tdrive_sim.physics.params import PlantParams
from tdrive_sim.physics.sensors import SensorParams
from tdrive_sim.plant_loop import PlantNodeParams
from tdrive_sim.scene import RunParams, load_scene, plant_declarations, scene_declarations

SCENE_DIR = Path(__file__).resolve().parents[1] / 'config' / 'scenes'
SHIPPED = sorted(path.stem for path in SCENE_DIR.glob('*.yaml'))


def flat_items(mapping, prefix=''):
    for key, value in mapping.items():
        if isinstance(value, dict):
            yield from flat_items(value, f'{prefix}{key}.')
        else:
            yield f'{prefix}{key}', value


def declared_value(decl, value):
    """A YAML value as the declaration's type holds it (lists as tuples of floats)."""
    if decl.kind is tuple:
        return tuple(float(v) for v in value)
    if decl.kind is float:
        return float(value)
    return value


def scene_attribute(scene, name):
    if name.startswith('sensors.'):
        return getattr(scene.sensors, name[len('sensors.'):])
    if name in declarations(RunParams):
        return getattr(scene.run, name)
    if name in declarations(PlantNodeParams):
        return getattr(scene.plant_node, name)
    return getattr(scene.plant, name)


README = Path(__file__).resolve().parents[1] / 'README.md'


def test_the_shipped_scenes_are_the_readmes_table():
    rows = re.findall(r'^\| `(\w+)` \|', README.read_text().split('### Scenes', 1)[1].split('\n#', 1)[0], re.MULTILINE)
    assert sorted(rows) == SHIPPED == ['breakaway', 'continuous', 'orbit', 'prototype', 'stiff']


def test_the_prototype_is_the_defaults_one_component_on_the_ground():
    plant, run = load_scene('prototype').plant, load_scene('prototype').run
    assert (plant.gravity, plant.load, plant.load_share) == (9.81, 60.0, pytest.approx(1 / 6))
    assert (plant.step_count, plant.step_height, plant.step_angle) == (3, 0.004, pytest.approx(math.radians(60)))
    assert run.control == 'closed-loop'


def test_orbit_has_no_gravity_and_100_n_for_every_node():
    scene = load_scene('orbit')
    assert (scene.plant.gravity, scene.plant.load) == (0.0, 100.0)
    for node in ('stage_detector', 'preload_controller'):
        values = scene.node_values(node)
        assert values.get('gravity', 0.0) == 0.0 and values.get('load', 100.0) == 100.0
    assert scene.node_values('preload_controller')['gravity'] == 0.0


def test_continuous_is_one_tube_of_60_mm_in_14_s():
    scene = load_scene('continuous')
    assert (scene.plant.step_count, scene.plant.travel, scene.run.duration) == (0, 0.06, 14.0)


def test_breakaway_holds_14_n_open_loop_until_4_s():
    scene = load_scene('breakaway')
    assert scene.run.control == 'open-loop' and scene.plant.step_count == 0
    assert scene.run.open_loop_thrust(1.0) == scene.run.open_loop_thrust(3.9) == 14.0
    assert scene.run.open_loop_thrust(5.0) == 60.0


def test_stiff_is_100_times_stiffer_and_100_times_quicker_to_relax():
    stiff, prototype = load_scene('stiff').plant, load_scene('prototype').plant
    assert stiff.contact_modulus / prototype.contact_modulus == pytest.approx(100.0, rel=1e-4)
    assert prototype.relaxation_time / stiff.relaxation_time == pytest.approx(100.0)


@pytest.mark.parametrize('name', SHIPPED)
def test_shipped_scene_loads_and_states_only_what_differs_from_the_defaults(name):
    path = SCENE_DIR / f'{name}.yaml'
    document = yaml.safe_load(path.read_text())
    assert set(document['plant']) == {'ros__parameters'}
    shared = dict(flat_items(document.get('/**', {}).get('ros__parameters', {})))
    stated = {**{k: v for k, v in shared.items() if k in plant_declarations()},
              **dict(flat_items(document['plant']['ros__parameters']))}
    assert stated, 'a scene that changes nothing is the defaults'
    decls = plant_declarations()
    scene = load_scene(name)
    by_path = load_scene(str(path))
    assert scene.name == name and by_path.name == name
    assert (scene.plant, scene.run, scene.sensors) == (by_path.plant, by_path.run, by_path.sensors)
    for key, value in stated.items():
        assert key in decls, f'{name}: {key} is not a plant parameter'
        decl = decls[key]
        assert declared_value(decl, value) != decl.default, f'{name}: {key} states its default {decl.default!r}'
        assert scene_attribute(scene, key) == declared_value(decl, value)
    # everything not stated is the default
    for key, decl in decls.items():
        if key not in stated:
            assert scene_attribute(scene, key) == decl.default, key
    # other nodes' sections are kept for those nodes, and the shared facts reach the control nodes
    assert set(scene.node_parameters) == set(document) - {'plant', '/**'}
    for node in ('stage_detector', 'preload_controller'):
        values = scene.node_values(node)
        assert all(values[k] == v for k, v in shared.items() if k in values)
    assert set(shared) <= set(plant_declarations()) | set(scene.node_values('preload_controller'))


def test_list_parameters_names_every_field():
    expected = ({f.name for f in dataclasses.fields(PlantParams)} | {f.name for f in dataclasses.fields(RunParams)}
                | {f'sensors.{f.name}' for f in dataclasses.fields(SensorParams)})
    node = {f.name for f in dataclasses.fields(PlantNodeParams)}
    assert set(scene_declarations()) == expected and not expected & node
    assert set(plant_declarations()) == expected | node
    assert set(load_scene('prototype').plant_parameters()) == expected | node


def test_the_plant_nodes_parameters_are_taken_for_a_node_and_refused_offline(tmp_path):
    scene = load_scene('prototype', ['real_time_factor=0', 'lockstep=true'])
    assert scene.plant_node.real_time_factor == 0.0 and scene.plant_node.lockstep
    assert scene.plant_parameters()['lockstep'] is True
    assert load_scene('prototype', ['duration=3'], plant_node=False).run.duration == 3.0
    with pytest.raises(ParameterError, match=r'^real_time_factor: a plant-node parameter .*`tdrive sim '
                                             r'--list-parameters`\)$'):
        load_scene('prototype', ['duration=3', 'real_time_factor=0'], plant_node=False)
    # a scene file may state them (for tdrive run); offline they are read and left alone
    path = tmp_path / 'paced.yaml'
    path.write_text('plant:\n  ros__parameters:\n    lockstep: true\n    command_timeout: 2.0\n')
    offline = load_scene(str(path), plant_node=False)
    assert offline.plant_node.lockstep and offline.plant_node.command_timeout == 2.0
    assert offline.params_document()['plant']['ros__parameters'] == {'lockstep': True, 'command_timeout': 2.0}


# --- overrides ------------------------------------------------------------------------------------

@pytest.mark.parametrize('text,name,expected', [
    ('contact_modulus=2e6', 'contact_modulus', 2e6),           # YAML 1.1 reads 2e6 as a string
    ('contact_modulus=2.5E+6', 'contact_modulus', 2.5e6),
    ('contact_modulus=1500000', 'contact_modulus', 1.5e6),    # an integer for a float parameter
    ('step_count=2', 'step_count', 2),
    ('step_count=2.0', 'step_count', 2),                      # an integral float for an integer
    ('duration=3', 'duration', 3.0),
    ('sensors.noise=false', 'sensors.noise', False),
    ('sensors.noise=true', 'sensors.noise', True),
    ('sensors.seed=42', 'sensors.seed', 42),
    ('integrator=Radau', 'integrator', 'Radau'),
    ('thrust_times=[0.1, 0.2]', 'thrust_times', (0.1, 0.2)),
    ('thrust_values=[0, 60]', 'thrust_values', (0.0, 60.0)),
    ('publish_clock=false', 'publish_clock', False),
])
def test_set_override(text, name, expected):
    scene = load_scene('prototype', [text])
    value = scene_attribute(scene, name)
    assert value == expected and type(value) is type(expected)
    # everything else is as the scene file has it
    base = load_scene('prototype')
    for other in plant_declarations():
        if other != name:
            assert scene_attribute(scene, other) == scene_attribute(base, other), other


def test_set_numbers_in_exponent_form_inside_lists():
    """BUG (scene.py, parse_override): the YAML 1.1 fix-up that turns '1e4' into a number is applied
    only to a whole value, not to list items, so `--set thrust_values=[0, 1e4]` is rejected with
    "got (0, '1e4')" while `--set thrust_max=1e4` is accepted."""
    scene = load_scene('prototype', ['thrust_max=1e4', 'thrust_values=[0, 1e4]'])
    assert scene.run.thrust_values == (0.0, 1e4)


def test_scene_file_numbers_in_exponent_form(tmp_path):
    """BUG (scene.py, load_scene/_flatten): a scene file is a ROS parameter file, and ROS's parameter
    parser (rcl_yaml_param_parser, get_value: strtod on a plain scalar) reads `2e6` as a double;
    PyYAML (YAML 1.1) reads it as a string, and load_scene rejects the file that
    `ros2 run --params-file` accepts."""
    path = tmp_path / 'soft.yaml'
    path.write_text('plant:\n  ros__parameters:\n    contact_modulus: 2e6\n')
    assert load_scene(str(path)).plant.contact_modulus == 2e6


def test_later_override_wins_and_overrides_beat_the_file():
    scene = load_scene('prototype', ['duration=3', 'duration=4'])
    assert scene.run.duration == 4.0
    assert load_scene('prototype').run.duration == 26.0  # the file's value, read again


def test_scene_from_a_path_with_a_nested_sensor_map(tmp_path):
    path = tmp_path / 'quiet_test.yaml'
    path.write_text('plant:\n  ros__parameters:\n    load: 30.0\n    sensors:\n      noise: false\n'
                    '      preload_resolution: 0.1\n')
    scene = load_scene(str(path), ['sensors.seed=9'])
    assert scene.name == 'quiet_test'
    assert scene.plant.load == 30.0
    assert (scene.sensors.noise, scene.sensors.preload_resolution, scene.sensors.seed) == (False, 0.1, 9)


@settings(max_examples=40, deadline=None)
@given(value=st.floats(0.005, 0.2))
def test_any_in_range_float_round_trips_through_set(value):
    scene = load_scene('prototype', [f'wheel_radius={value!r}'])
    assert scene.plant.wheel_radius == value


# --- errors ------------------------------------------------------------------------------------

BAD_OVERRIDES = [
    ('no_such_parameter=1', 'no_such_parameter'),
    ('sensors.no_such=1', 'sensors.no_such'),
    ('wheel_radius=1.0', 'wheel_radius'),            # above its range
    ('wheel_radius=-0.01', 'wheel_radius'),
    ('wheel_radius=abc', 'wheel_radius'),            # not a number
    ('wheel_radius=nan', 'wheel_radius'),
    ('wheel_radius=.inf', 'wheel_radius'),
    ('wheel_radius=[0.02]', 'wheel_radius'),
    ('wheel_radius=true', 'wheel_radius'),           # a boolean is not a number
    ('step_count=1.5', 'step_count'),
    ('step_count=11', 'step_count'),
    ('step_count=true', 'step_count'),
    ('rate=0', 'rate'),
    ('sensors.noise=3', 'sensors.noise'),
    ('sensors.noise=maybe', 'sensors.noise'),
    ('sensors.preload_noise=-1', 'sensors.preload_noise'),
    ('integrator=euler', 'integrator'),
    ('thrust_values=5', 'thrust_values'),            # not a list
    ('thrust_values=[0, abc]', 'thrust_values'),
    ('thrust_values=[0, -5]', 'thrust_values'),
    ('thrust_times=[0.2, 0.1]', 'thrust_times'),     # not increasing
    ('thrust_times=[0.1, 0.1]', 'thrust_times'),
    ('thrust_times=[0.1]', 'thrust_'),               # one time, two values: names either list
    ('thrust_values=[0, 1, 2]', 'thrust_'),
    ('rod_stroke_max=0.01', 'rod_stroke_max'),       # below rod_stroke_min: a relation, not a range
    ('hub_retracted=0.01', 'hub_retracted'),         # the hub cannot start past the wall
]


@pytest.mark.parametrize('text,name', BAD_OVERRIDES, ids=[t for t, _ in BAD_OVERRIDES])
def test_bad_override_raises_a_one_line_error_naming_the_parameter(text, name):
    with pytest.raises(ParameterError) as raised:
        load_scene('prototype', [text])
    message = str(raised.value)
    assert '\n' not in message and message.strip() == message and message
    assert message.startswith(name), message


def test_too_many_ticks_names_the_duration():
    with pytest.raises(ParameterError) as raised:
        load_scene('prototype', ['duration=86400', 'rate=20000'])
    assert str(raised.value).startswith('duration') and '\n' not in str(raised.value)


@pytest.mark.parametrize('text', ['duration', '=3', ''])
def test_malformed_override(text):
    with pytest.raises(ParameterError) as raised:
        load_scene('prototype', [text])
    assert '\n' not in str(raised.value)


@pytest.mark.parametrize('content,needle', [
    ('plant: [1, 2\n', 'scene'),                                        # not YAML
    ('- 1\n- 2\n', 'scene'),                                             # not a map
    ('plant:\n  wheel_radius: 0.03\n', 'scene'),                         # no ros__parameters
    ('plant:\n  ros__parameters:\n    wheel_radius: 0.3\n', 'wheel_radius'),
    ('plant:\n  ros__parameters:\n    wheel_raduis: 0.03\n', 'wheel_raduis'),
    ('plant:\n  ros__parameters:\n    sensors:\n      noise: 2\n', 'sensors.noise'),
])
def test_bad_scene_file(tmp_path, content, needle):
    path = tmp_path / 'bad.yaml'
    path.write_text(content)
    with pytest.raises(ParameterError) as raised:
        load_scene(str(path))
    message = str(raised.value)
    assert '\n' not in message and message.startswith(needle), message


def test_unknown_scene_name():
    with pytest.raises(ParameterError) as raised:
        load_scene('no_such_scene_anywhere')
    message = str(raised.value)
    assert message.startswith('scene') and '\n' not in message
    assert 'prototype' in message  # it lists the shipped ones


def test_an_error_leaves_nothing_half_applied():
    """load_scene is functional: a failed load (a good override followed by a bad one) changes
    nothing that a later load sees - not the file, not the declarations, not the override list."""
    before = load_scene('prototype')
    file_text = (SCENE_DIR / 'prototype.yaml').read_text()
    defaults = {name: decl.default for name, decl in plant_declarations().items()}
    overrides = ['duration=3', 'contact_modulus=2e6', 'wheel_radius=1.0']
    with pytest.raises(ParameterError):
        load_scene('prototype', overrides)
    assert overrides == ['duration=3', 'contact_modulus=2e6', 'wheel_radius=1.0']
    after = load_scene('prototype')
    assert (after.plant, after.run, after.sensors, after.node_parameters) == \
        (before.plant, before.run, before.sensors, before.node_parameters)
    assert after.run.duration == 26.0 and after.plant.contact_modulus != 2e6
    assert (SCENE_DIR / 'prototype.yaml').read_text() == file_text
    assert {name: decl.default for name, decl in plant_declarations().items()} == defaults
    # and a good load right after a bad one gets exactly what it asked for
    good = load_scene('prototype', ['duration=3'])
    assert good.run.duration == 3.0 and good.plant == before.plant
    assert PlantParams() == dataclasses.replace(PlantParams())
    assert math.isclose(PlantParams().wheel_radius, defaults['wheel_radius'])


def test_the_device_facts_reach_every_node_and_a_node_section_overrides_them(tmp_path):
    """One description of the device: /** for all, a node's own section for a deliberate mismatch."""
    from tdrive_sim.offline import controller_params, detector_params
    path = tmp_path / 'mismatch.yaml'
    path.write_text('/**:\n  ros__parameters: {load: 100.0, gravity: 0.0, wheel_radius: 0.03}\n'
                    'preload_controller:\n  ros__parameters: {load: 80.0}\n')
    scene = load_scene(str(path))
    controller, detector = controller_params(scene), detector_params(scene)
    assert (scene.plant.load, scene.plant.gravity, scene.plant.wheel_radius) == (100.0, 0.0, 0.03)
    assert (controller.load, controller.gravity, controller.wheel_radius) == (80.0, 0.0, 0.03)
    assert detector.wheel_radius == 0.03
    # --set: NAME is the plant's alone, /**.NAME every node's
    scene = load_scene(str(path), ['load=120', '/**.gravity=1.5'])
    assert (scene.plant.load, controller_params(scene).load) == (120.0, 80.0)
    assert scene.plant.gravity == controller_params(scene).gravity == 1.5


def test_a_shared_name_no_node_has_is_refused(tmp_path):
    path = tmp_path / 'typo.yaml'
    path.write_text('/**:\n  ros__parameters: {lode: 100.0}\n')
    with pytest.raises(ParameterError, match=r'^/\*\*\.lode: no node has this parameter'):
        load_scene(str(path))


def test_the_stack_params_file_keeps_every_override_in_its_node_section(tmp_path):
    """`tdrive run --set stage_detector.NAME=... --set preload_controller.NAME=...` reach the nodes, and
    the file ROS reads gives each node what the offline loop gives it."""
    from tdrive_sim.orchestrate import write_stack_params
    scene = load_scene('orbit', ['stage_detector.dwell_time=0.004', 'preload_controller.traction_margin=2.2',
                                 'friction_scale=0.7', 'sensors.seed=9', '/**.load=90'])
    document = yaml.safe_load(write_stack_params(scene, tmp_path / 'bag', tmp_path / 'm.json',
                                                 tmp_path / 'params.yaml').read_text())
    assert document['stage_detector']['ros__parameters']['dwell_time'] == 0.004
    assert document['preload_controller']['ros__parameters']['traction_margin'] == 2.2
    assert document['plant']['ros__parameters']['friction_scale'] == 0.7
    assert document['plant']['ros__parameters']['sensors.seed'] == 9
    assert document['/**']['ros__parameters'] == {'gravity': 0.0, 'load': 90.0}
    assert isinstance(document['/**']['ros__parameters']['load'], float)  # ROS takes no int for a double
