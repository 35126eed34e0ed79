"""The sensor model's contract (docs/model.md, "The sensors"): noise, then rounding, from one stream."""
import dataclasses

import numpy as np
import pytest

from tdrive_sim.physics.sensors import CHANNELS, NormalStream, SensorModel, SensorParams

TRUE_VALUES = (0.0123456789, 0.00601234, 1.23456789, 0.24012345, 0.4012345, 0.00355571, 38.642137)


def test_block_draws_are_the_numbers_of_one_draw_a_sample():
    stream, generator = NormalStream(seed=7, width=len(CHANNELS), block=4), np.random.default_rng(7)
    rows = [stream.row() for _ in range(10)]  # across two block boundaries
    assert rows == [generator.standard_normal(len(CHANNELS)).tolist() for _ in range(10)]


def test_without_noise_a_reading_is_the_true_value_rounded_to_the_resolution():
    params = SensorParams(noise=False)
    sample = SensorModel(params).read(0.5, TRUE_VALUES)
    for channel, true, read in zip(CHANNELS, TRUE_VALUES, sample.values()):
        step = getattr(params, f'{channel}_resolution')
        assert read == round(true / step) * step
        assert abs(read - true) <= 0.5 * step
    assert sample.stamp == 0.5


def test_noise_is_added_before_the_rounding_and_the_same_seed_reads_the_same():
    params = SensorParams(preload_noise=1.0, preload_resolution=0.25)
    first, second = SensorModel(params), SensorModel(params)
    readings = [first.read(k * 1e-3, TRUE_VALUES).preload for k in range(400)]
    assert readings == [second.read(k * 1e-3, TRUE_VALUES).preload for k in range(400)]
    assert all(value / 0.25 == round(value / 0.25) for value in readings)  # rounded after the noise
    assert np.std(readings) == pytest.approx(1.0, rel=0.15)


def test_no_generator_where_every_level_is_zero():
    levels = {f'{channel}_noise': 0.0 for channel in CHANNELS}
    model = SensorModel(dataclasses.replace(SensorParams(), **levels))
    assert model.generator is None
    assert model.read(0.0, TRUE_VALUES) == SensorModel(SensorParams(noise=False)).read(0.0, TRUE_VALUES)
