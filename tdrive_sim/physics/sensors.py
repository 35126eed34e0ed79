"""The prototype's sensors (paper section 4, Fig. 18): what the control nodes see of the plant.

`SensorModel.read` turns the true channel values (in `CHANNELS` order) into one `SensorSample`:
white noise of each channel's standard deviation, then rounding to its resolution, as a converter
does. The noise comes from a seeded Generator, so a run is reproducible; with the noise off or every
level zero no generator is made. `SensorParams` holds the levels; the default of each channel, the
instrument it stands for, and why the noise is drawn a block at a time (`NormalStream`):
docs/model.md, "The sensors".
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tdrive_control.parameters import param

CHANNELS = ('axial_position', 'axial_velocity', 'wheel_position', 'wheel_velocity', 'arm_angle', 'embedment',
            'preload')


@dataclass(frozen=True)
class SensorParams:
    noise: bool = param(True, '', doc='add sensor noise (false: exact readings, rounded to the resolution)')
    seed: int = param(1, '1', 0, 2 ** 31 - 1, 'seed of the noise generator')
    axial_position_noise: float = param(0.5e-6, 'm', 0.0, 1.0, 'axial position noise, standard deviation')
    axial_velocity_noise: float = param(20e-6, 'm/s', 0.0, 1.0, 'axial speed noise, standard deviation')
    wheel_position_noise: float = param(0.0, 'rad', 0.0, 10.0, 'wheel angle noise, standard deviation')
    wheel_velocity_noise: float = param(2e-3, 'rad/s', 0.0, 100.0, 'wheel speed noise, standard deviation')
    arm_angle_noise: float = param(0.2e-3, 'rad', 0.0, 1.0, 'arm angle noise, standard deviation')
    embedment_noise: float = param(2e-6, 'm', 0.0, 0.01, 'embedment noise, standard deviation')
    preload_noise: float = param(0.2, 'N', 0.0, 1e3, 'preload noise, standard deviation')
    axial_position_resolution: float = param(1e-6, 'm', 0.0, 0.01, 'axial position resolution')
    axial_velocity_resolution: float = param(1e-6, 'm/s', 0.0, 0.01, 'axial speed resolution')
    wheel_position_resolution: float = param(1e-4, 'rad', 0.0, 1.0, 'wheel angle resolution')
    wheel_velocity_resolution: float = param(1e-4, 'rad/s', 0.0, 1.0, 'wheel speed resolution')
    arm_angle_resolution: float = param(2 * math.pi / 16384, 'rad', 0.0, 0.1, 'arm angle resolution')
    embedment_resolution: float = param(1e-6, 'm', 0.0, 0.001, 'embedment resolution')
    preload_resolution: float = param(0.01, 'N', 0.0, 10.0, 'preload resolution')


class SensorSample(NamedTuple):
    """One atomic sample of every channel (SI units), as published on tdrive/sensors."""

    stamp: float
    axial_position: float
    axial_velocity: float
    wheel_position: float
    wheel_velocity: float
    arm_angle: float
    embedment: float
    preload: float

    def values(self) -> tuple[float, ...]:
        return tuple(self[1:])


class NormalStream:
    """Standard normals of a seeded Generator, `width` a row, drawn `block` rows at a time.

    A Generator's normals do not depend on how they are asked for, so the rows are those of one
    ``standard_normal(width)`` draw a sample, at a fifth of the cost (docs/model.md, "The sensors").
    """

    def __init__(self, seed: int, width: int, block: int = 1024):
        self.generator = np.random.default_rng(seed)
        self.width, self.block = width, block
        self._rows: list = []
        self._next = 0

    def row(self) -> list[float]:
        if self._next == len(self._rows):
            self._rows = self.generator.standard_normal((self.block, self.width)).tolist()
            self._next = 0
        self._next += 1
        return self._rows[self._next - 1]


class SensorModel:
    """The readings of true channel values: noise, then the resolution's rounding."""

    def __init__(self, params: SensorParams):
        self.params = params
        self.noise = np.array([getattr(params, f'{c}_noise') for c in CHANNELS]) if params.noise else None
        if self.noise is not None and not np.any(self.noise > 0.0):
            self.noise = None
        self.generator = NormalStream(params.seed, len(CHANNELS)) if self.noise is not None else None
        self.resolution = [getattr(params, f'{c}_resolution') for c in CHANNELS]
        self._noise = self.noise.tolist() if self.noise is not None else None

    def read(self, stamp: float, true_values: tuple[float, ...]) -> SensorSample:
        """The sensors' reading of the true channel values (in CHANNELS order)."""
        if self.generator is not None:
            values = [v + n * sd for v, n, sd in zip(true_values, self.generator.row(), self._noise)]
        else:
            values = true_values
        return SensorSample(stamp, *[round(v / step) * step if step > 0.0 else v
                                     for v, step in zip(values, self.resolution)])
