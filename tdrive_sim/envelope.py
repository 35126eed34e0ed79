"""The operating envelope the controller and the detector must hold in, and seeded draws from it.

A case is a device that differs from the model the control nodes carry: plant-only overrides
(`tdrive sim --set NAME=VALUE` sets the plant's parameter alone), on a base scene whose shared facts
all nodes read. `sample(count, seed)` draws every axis at once (the combinations); the tuning draws
(`TUNING_SEED`) and the held-out draws (`HELD_OUT_SEED`) never share a seed. docs/envelope.md says
which cases tuned what.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

from tdrive_sim.physics.params import PlantParams

DEG = math.pi / 180.0
TUNING_SEED = 7
"""Seed of the draws the controller's and the detector's settings were chosen on."""
HELD_OUT_SEED = 2027
"""Seed of the held-out draws: never used to choose a setting."""
FEASIBILITY_PRELOADS = (60.0, 80.0, 100.0)
"""A case is feasible when a constant preload of one of these (N) deploys it."""
TRAVEL_PAST_LAST_STEP = 0.025
"""m of travel after the last step's edge, as the prototype's 0.13 m after its third at 0.105 m."""
TIME_PER_TRAVEL = 1.8 / PlantParams().drive_speed
"""s of sim time per m of travel: 1.8 times the drive's set speed, room for slow steps and a retry."""
MAX_TOTAL_DROP = 0.012
"""m: the deepest wall the hub can follow. The rod's 23 mm stroke takes the hub from 10 mm inside the
first wall (retracted) to 13 mm outside it, so the walls of all stages lie within 12 mm of the first
(the prototype's 3 x 4 mm): a step height is drawn up to this over the step count."""
BASE_SCENES = ('prototype', 'orbit')
RATES = (250.0, 400.0, 500.0, 1000.0)


@dataclass(frozen=True)
class Axis:
    """One parameter of the envelope: drawn uniformly in [low, high] (log-uniformly if `log`), as a
    factor of the plant's nominal value when `factor`, rounded to an integer when `integer`."""

    name: str
    low: float
    high: float
    factor: bool = False
    log: bool = False
    integer: bool = False

    def draw(self, rng) -> float:
        if self.integer:
            return float(rng.integers(int(self.low), int(self.high) + 1))
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))


AXES = (
    Axis('step_angle', 30 * DEG, 90 * DEG),
    Axis('step_count', 1, 5, integer=True),
    Axis('step_height', 0.002, 0.006),
    Axis('contact_modulus', 0.6, 1.6, factor=True),
    Axis('relaxation_time', 0.5, 2.0, factor=True, log=True),
    Axis('friction_scale', 0.6, 1.3),
    Axis('static_pressure_exponent', 0.25, 0.45),
    Axis('load', 1.0, 1.5, factor=True),
    Axis('carriage_mass', 1.0, 2.0, factor=True),
)
"""The envelope: step face 30-90 deg, 1-5 steps of 2-6 mm (all within `MAX_TOTAL_DROP`), rubber
0.6-1.6 times the model's stiffness, relaxation time half to twice, friction 0.6-1.3 times, the static law's
pressure exponent 0.25-0.45 (the model's 1/3: a law of another form), up to 50 % more load than the
nodes are told and up to twice the carriage mass; on the ground or in orbit, at 250 Hz to 1 kHz."""


@dataclass(frozen=True)
class Case:
    """One device of the envelope: a base scene and the plant's overrides."""

    scene: str
    overrides: tuple[str, ...]
    values: dict = field(default_factory=dict, compare=False)
    """The drawn values by axis name (factors as factors), and `rate` and `scene`."""

    @property
    def key(self) -> str:
        text = '\n'.join((self.scene, *self.overrides))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def travel_for(step_count: int, first_step: float | None = None, spacing: float | None = None) -> float:
    """The travel that takes the wheel past the last of `step_count` steps (m)."""
    nominal = PlantParams()
    first = nominal.first_step if first_step is None else first_step
    spacing = nominal.step_spacing if spacing is None else spacing
    return first + max(step_count - 1, 0) * spacing + TRAVEL_PAST_LAST_STEP


def duration_for(travel: float) -> float:
    """Sim time that leaves the slowest feasible case room to finish its travel (s)."""
    nominal = PlantParams()
    return math.ceil(nominal.drive_start + nominal.drive_ramp + travel * TIME_PER_TRAVEL)


def told_load(scene: str) -> float:
    """The load the scene tells every node (N)."""
    from tdrive_sim.scene import load_scene
    return load_scene(scene).plant.load


def sample(count: int, seed: int) -> list[Case]:
    """`count` cases drawing every axis at once, with their own sensor-noise seeds."""
    import numpy as np

    rng = np.random.default_rng(seed)
    nominal = PlantParams()
    loads = {scene: told_load(scene) for scene in BASE_SCENES}
    cases = []
    for k in range(count):
        scene = BASE_SCENES[int(rng.integers(len(BASE_SCENES)))]
        rate = RATES[int(rng.integers(len(RATES)))]
        values: dict = {'scene': scene, 'rate': rate}
        overrides = []
        for axis in AXES:
            value = axis.draw(rng)
            if axis.name == 'step_height':  # the same share of the range the stroke allows
                high = min(axis.high, MAX_TOTAL_DROP / int(values['step_count']))
                value = axis.low + (high - axis.low) * (value - axis.low) / (axis.high - axis.low)
            values[axis.name] = value
            if axis.name == 'load':
                value *= loads[scene]
            elif axis.factor:
                value *= getattr(nominal, axis.name)
            overrides.append(f'{axis.name}={int(value) if axis.integer else value:.6g}')
        travel = travel_for(int(values['step_count']))
        overrides += [f'travel={travel:.6g}', f'duration={duration_for(travel):g}', f'rate={rate:g}',
                      f'sensors.seed={seed * 1000 + k}']
        cases.append(Case(scene, tuple(overrides), values))
    return cases


def tuning_cases(count: int = 24) -> list[Case]:
    """The draws the settings were chosen on."""
    return sample(count, TUNING_SEED)


def held_out_cases(count: int = 200) -> list[Case]:
    """The held-out draws the benchmarks score (never used to choose a setting)."""
    return sample(count, HELD_OUT_SEED)
