"""The prototype's sensors (paper section 4, Fig. 18): what the control nodes see of the plant.

Each channel has a white-noise standard deviation and a resolution (the reading is rounded to a
multiple of it after the noise is added, as a converter does). Noise is drawn from a seeded numpy
Generator, so a run is reproducible; where every noise level is zero no generator is built at all.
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


@dataclass(frozen=True)
class SensorSample:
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
        return tuple(getattr(self, name) for name in CHANNELS)


class SensorModel:
    def __init__(self, params: SensorParams):
        self.params = params
        self.noise = np.array([getattr(params, f'{c}_noise') for c in CHANNELS]) if params.noise else None
        if self.noise is not None and not np.any(self.noise > 0.0):
            self.noise = None
        self.generator = np.random.default_rng(params.seed) if self.noise is not None else None
        self.resolution = [getattr(params, f'{c}_resolution') for c in CHANNELS]

    def read(self, stamp: float, true_values: tuple[float, ...]) -> SensorSample:
        """The sensors' reading of the true channel values (in CHANNELS order)."""
        values = list(true_values)
        if self.generator is not None:
            drawn = self.generator.standard_normal(len(values)) * self.noise
            values = [v + float(n) for v, n in zip(values, drawn)]
        values = [round(v / step) * step if step > 0.0 else v for v, step in zip(values, self.resolution)]
        return SensorSample(stamp, *values)
