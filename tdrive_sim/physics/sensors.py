"""The prototype's sensors (paper section 4, Fig. 18): what the control nodes see of the plant.

Each channel has a white-noise standard deviation and a resolution (the reading is rounded to a
multiple of it after the noise is added, as a converter does). Noise is drawn from a seeded numpy
Generator, so a run is reproducible; where every noise level is zero no generator is built at all.
The normals are drawn a block of samples at a time (`NormalStream`): the same numbers, in the same
order, as one draw a sample.
The sample rate is the plant's publish rate (one sample per control tick).

Default levels, per channel (documented figures of typical parts for such a rig):

=============  ===========================  =========  ==========
channel        instrument                   noise      resolution
=============  ===========================  =========  ==========
axial          linear encoder, 1 um         0.5 um     1 um
axial speed    encoder, differentiated      20 um/s    1 um/s
wheel          motor encoder at the wheel   0          0.1 mrad
wheel speed    motor encoder, filtered      2 mrad/s   0.1 mrad/s
arm            14-bit absolute encoder      0.2 mrad   0.38 mrad
embedment      displacement sensor          2 um       1 um
preload        load cell                    0.2 N      0.01 N
=============  ===========================  =========  ==========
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
    ``standard_normal(width)`` draw a sample; one draw a block costs a hundredth as much a sample.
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
